//! The fit report: whether the network fits the frame budget on this machine, from the
//! measured costs and the planner's margins ([`Engine::network_fit`](super::Engine::network_fit)).

use std::time::Duration;

/// What [`Engine::network_fit`](super::Engine::network_fit) found: the measured means and the plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkFit {
    /// The measured mean cost of the encoder.
    pub encoder: Duration,
    /// The measured mean cost of one update step.
    pub step: Duration,
    /// The measured mean cost of the upsampling.
    pub upsample: Duration,
    /// The local match after upsampling (None when it is off).
    pub local_match: Option<Duration>,
    /// What the planner needs from the start of refinement to run the network
    /// ([`StopPolicy::network_needs`](super::anytime::StopPolicy::network_needs): a slow
    /// encoder and the fallback pre-fill with the policy's margin, one step and the upsampling
    /// likely, the local match when on with the full margin), reserve included.
    pub planned: Duration,
    /// What runs before the network, as given (ingest, camera input, projection, its start).
    pub before_network: Duration,
    /// The frame budget planned for.
    pub budget: Duration,
    /// Iterations an idle frame should get (0: the pre-fill alone is published).
    pub expected_iterations: u32,
    /// With the local match on: the same plan without it, and its iterations (the planner
    /// drops the local match alone when only that does not fit).
    pub without_local_match: Option<(Duration, u32)>,
}

impl NetworkFit {
    /// Whether the network runs at all (with or without the local match).
    pub fn fits(&self) -> bool {
        self.expected_iterations > 0 || self.without_local_match.is_some_and(|(_, n)| n > 0)
    }

    /// The smallest budget the network fits in (whole milliseconds; without the local match
    /// when that is what fits first).
    pub fn budget_that_fits_ms(&self) -> f64 {
        let planned = self.without_local_match.map_or(self.planned, |(p, _)| p);
        ((planned + self.before_network).as_secs_f64() * 1e3).ceil()
    }

    /// The smallest budget the whole configured pipeline fits in (whole milliseconds).
    pub fn budget_that_fits_all_ms(&self) -> f64 {
        ((self.planned + self.before_network).as_secs_f64() * 1e3).ceil()
    }
}

impl std::fmt::Display for NetworkFit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        write!(
            f,
            "measured encoder {:.1} ms, step {:.1} ms, upsampling {:.1} ms",
            ms(self.encoder),
            ms(self.step),
            ms(self.upsample)
        )?;
        if let Some(local) = self.local_match {
            write!(f, ", local match {:.1} ms", ms(local))?;
        }
        write!(
            f,
            "; planned with margin {:.1} ms + {:.1} ms before the network, budget {:.1} ms: ",
            ms(self.planned),
            ms(self.before_network),
            ms(self.budget)
        )?;
        match self.without_local_match {
            _ if self.expected_iterations > 0 => {
                write!(f, "fits, about {} iterations per idle frame", self.expected_iterations)
            }
            Some((_, n)) if n > 0 => write!(
                f,
                "fits only without the local match (about {n} iterations per idle frame, published \
                 without it); a budget of {} ms would fit both",
                self.budget_that_fits_all_ms()
            ),
            _ => write!(
                f,
                "does not fit (results will be the pre-fill alone); a budget of {} ms would",
                self.budget_that_fits_ms()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The three verdicts, from the plans' numbers (what graftd logs at start and
    /// `check-runtime --fit` prints).
    #[test]
    fn the_fit_says_what_runs() {
        let ms = Duration::from_millis;
        let fit = |expected, without: Option<(Duration, u32)>| NetworkFit {
            encoder: ms(17),
            step: ms(6),
            upsample: ms(3),
            local_match: Some(ms(7)),
            planned: ms(40),
            before_network: ms(6),
            budget: ms(44),
            expected_iterations: expected,
            without_local_match: without,
        };
        let all = fit(3, Some((ms(32), 4)));
        assert!(all.fits() && all.to_string().contains("fits, about 3 iterations"), "{all}");
        let partly = fit(0, Some((ms(32), 1)));
        assert!(partly.fits(), "{partly}");
        assert!(partly.to_string().contains("fits only without the local match"), "{partly}");
        assert_eq!((partly.budget_that_fits_all_ms(), partly.budget_that_fits_ms()), (46.0, 38.0));
        let none = fit(0, Some((ms(50), 0)));
        assert!(!none.fits() && none.to_string().contains("a budget of 56 ms would"), "{none}");
        let off = NetworkFit { local_match: None, without_local_match: None, ..fit(0, None) };
        assert!(!off.fits() && off.to_string().contains("a budget of 46 ms would"), "{off}");
    }
}
