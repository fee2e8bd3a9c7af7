//! The anytime loop, split as in copper-rs's `CuAnytimeTask`: a [`RefinementStep`] does exactly
//! one bounded refinement; a [`StopPolicy`] decides from config and measured costs whether
//! another one fits before the deadline. The state always holds the best answer so far, so
//! stopping at any point publishes a valid result (at zero steps: the LiDAR pre-fill).

use std::time::{Duration, Instant};

/// One bounded unit of refinement work.
pub trait RefinementStep {
    /// The error a step can fail with.
    type Error;
    /// Runs one refinement, stopped once `stop_at` has passed if given; returns the mean
    /// absolute update it made (for convergence).
    fn step(&mut self, stop_at: Option<Instant>) -> Result<StepEnd, Self::Error>;
}

/// How one [`RefinementStep::step`] ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepEnd {
    /// It ran; the mean absolute update it made.
    Done(f32),
    /// It was stopped at its stop time and changed nothing.
    Stopped,
}

/// When to stop iterating. Loaded from the daemon's config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopPolicy {
    /// Never run more iterations than this. Unset (graftd's default): the model's own
    /// `anytime.max_iters`, the iterations its held-out anytime curve supports
    /// ([`super::model::AnytimeSpec`]), resolved when the engine loads the model.
    pub max_iters: Option<u32>,
    /// Stop once the mean |ΔD| of a step (feature pixels, as the loop added it: damped past a
    /// model's `anytime.damping`) falls below this; 0 disables. 0.002 (0.03 frame px at
    /// stride 16): the default model's damped steps get there 4-5 steps past t = 8, where the
    /// rest of the damped tail adds under 0.005 feature px and the held-out curve is flat
    /// (MODEL_CARD.md); running them anyway kept frames near their deadline for nothing
    /// (end-to-end bench `--load`, cap 16: 1 late in 300).
    pub converge_threshold: f32,
    /// Safety margin on the step estimate, in standard deviations of the observed step time.
    pub margin_sigmas: f32,
    /// Time kept free after the last step for upsampling and publishing, on top of its
    /// running estimate, in milliseconds. 5 ms: with the census model a frame runs up to its
    /// deadline, and with the other core busy publishing and waking the subscriber takes up
    /// to ~4 ms more (the end-to-end bench's `--load` run, where nearly every frame runs to
    /// its deadline, still had a few late frames in a thousand with 3-4 ms). The local match
    /// stops at the deadline less this reserve.
    pub reserve_ms: f32,
    /// A skipped stage is not measured, so a cost estimate inflated by a load spike would
    /// keep it skipped forever: each frame that skips a stage moves its estimate this
    /// fraction of the way back to the idle cost measured at warm-up, until the stage fits
    /// again and is re-measured (0 = never).
    pub relax_rate: f32,
}

impl Default for StopPolicy {
    fn default() -> Self {
        Self {
            max_iters: None,
            converge_threshold: 0.002,
            margin_sigmas: 3.0,
            reserve_ms: 5.0,
            relax_rate: 0.05,
        }
    }
}

/// Why the loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The next step would not have fit before the deadline.
    Deadline,
    /// `max_iters` reached.
    MaxIterations,
    /// The updates fell below the convergence threshold.
    Converged,
}

/// A running estimate of a duration: exponentially weighted mean and variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostEstimate {
    mean_s: f64,
    var_s2: f64,
    samples: u64,
    /// The recent worst overrun of the mean (s), decaying by [`Self::EXCESS_DECAY`] per
    /// observation: a spike (a preempted ONNX Runtime thread on a loaded machine) lies in the
    /// tail that mean + k sigma of an EWMA underestimates, and one such spike per frame is what
    /// the plan must absorb.
    excess_s: f64,
}

impl CostEstimate {
    /// Weight of a new observation.
    const ALPHA: f64 = 0.1;
    const EXCESS_DECAY: f64 = 0.97;

    /// An estimate seeded with a prior guess (used until real observations arrive).
    pub fn with_prior(prior: Duration) -> Self {
        let mean = prior.as_secs_f64();
        // An unmeasured cost is uncertain; the first observation replaces the prior outright.
        Self { mean_s: mean, var_s2: (mean * 0.1).powi(2), samples: 0, excess_s: 0.0 }
    }

    /// Adds one measured cost (the first replaces the prior).
    pub fn observe(&mut self, cost: Duration) {
        let x = cost.as_secs_f64();
        if self.samples == 0 {
            self.mean_s = x;
            // One observation says nothing about the spread: assume 10% until more arrive.
            self.var_s2 = (x * 0.1).powi(2);
        } else {
            // West's incremental EWMA variance.
            let diff = x - self.mean_s;
            self.excess_s = diff.max(self.excess_s * Self::EXCESS_DECAY).max(0.0);
            let incr = Self::ALPHA * diff;
            self.mean_s += incr;
            self.var_s2 = (1.0 - Self::ALPHA) * (self.var_s2 + diff * incr);
        }
        self.samples += 1;
    }

    /// The estimated mean cost.
    pub fn mean(&self) -> Duration {
        Duration::from_secs_f64(self.mean_s.max(0.0))
    }

    /// The estimated standard deviation of the cost.
    pub fn std_dev(&self) -> Duration {
        Duration::from_secs_f64(self.var_s2.max(0.0).sqrt())
    }

    /// Mean plus `sigmas` standard deviations: the cost to plan with.
    pub fn upper(&self, sigmas: f32) -> Duration {
        Duration::from_secs_f64((self.mean_s + sigmas as f64 * self.var_s2.max(0.0).sqrt()).max(0.0))
    }

    /// The recent worst overrun of the mean (decaying).
    pub fn excess(&self) -> Duration {
        Duration::from_secs_f64(self.excess_s.clamp(0.0, 3600.0))
    }

    /// This estimate with a recent worst overrun of at least `excess` (a planning copy).
    pub fn with_excess_at_least(mut self, excess: Duration) -> Self {
        self.excess_s = self.excess_s.max(excess.as_secs_f64());
        self
    }

    /// How many costs were observed.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The estimate of this stage followed by `next`, planned as one: means and variances
    /// add, the recent worst overrun is the larger.
    pub fn then(&self, next: &CostEstimate) -> CostEstimate {
        CostEstimate {
            mean_s: self.mean_s + next.mean_s,
            var_s2: self.var_s2.max(0.0) + next.var_s2.max(0.0),
            samples: self.samples.min(next.samples),
            excess_s: self.excess_s.max(next.excess_s),
        }
    }

    /// The cost to plan with for stages run one after the other: their means added, plus
    /// `sigmas` standard deviations of the sum (variances add). Adding each stage's own
    /// `upper` instead would count the spread `sigmas` times per stage, which on a slow or
    /// noisy machine plans far more time than the stages take together.
    pub fn upper_of_sum(stages: &[&CostEstimate], sigmas: f32) -> Duration {
        let mean: f64 = stages.iter().map(|s| s.mean_s).sum();
        let var: f64 = stages.iter().map(|s| s.var_s2.max(0.0)).sum();
        let sigmas = f64::from(sigmas.max(0.0));
        // The spread of the sum, or one stage at its recent worst, whichever is more.
        let spike = stages.iter().map(|s| s.excess_s).fold(0.0, f64::max);
        let margin = if sigmas > 0.0 { (sigmas * var.sqrt()).max(spike) } else { 0.0 };
        planned_duration(mean + margin)
    }

    /// Stages run one after the other at their summed means plus one standard deviation of
    /// the sum (no spike margin): what they *likely* take.
    pub fn likely_sum(stages: &[&CostEstimate]) -> Duration {
        let mean: f64 = stages.iter().map(|s| s.mean_s).sum();
        let var: f64 = stages.iter().map(|s| s.var_s2.max(0.0)).sum();
        planned_duration(mean + var.sqrt())
    }

    /// Moves mean and variance the fraction `rate` of the way to `baseline`'s (for a stage
    /// that was skipped, see [`StopPolicy::relax_rate`]).
    pub fn relax_towards(&mut self, baseline: &CostEstimate, rate: f32) {
        let rate = f64::from(rate.clamp(0.0, 1.0));
        self.mean_s += rate * (baseline.mean_s - self.mean_s);
        self.var_s2 += rate * (baseline.var_s2 - self.var_s2);
        self.excess_s += rate * (baseline.excess_s - self.excess_s);
    }
}

/// [`StopPolicy::plan_network`]'s answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetworkPlan {
    /// Run the encoder and the loop, with or without the local match after upsampling.
    /// Run the encoder and the loop.
    Run {
        /// Whether the local match runs after upsampling.
        local_match: bool,
    },
    /// Publish the pre-fill.
    Skip(SkipReason),
}

/// Why the network was skipped on a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// An encoder at its planned worst would leave no time to publish the pre-fill.
    FallbackWouldBeLate,
    /// One step and the upsampling are unlikely to fit after the encoder.
    NoStepLikely,
    /// The encoder ran past the time that still leaves the fallback pre-fill on time and was
    /// stopped there (a stall of the machine beyond the plan's margin).
    EncoderStopped,
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::FallbackWouldBeLate => {
                "the encoder and the pre-fill fallback do not fit before the deadline"
            }
            Self::NoStepLikely => "encoder + one step + upsampling are unlikely to fit before the deadline",
            Self::EncoderStopped => {
                "the encoder ran past the time that leaves the pre-fill fallback on time and was stopped"
            }
        })
    }
}

/// A planned time in seconds as a duration: finite config and observations give a finite
/// plan; anything else plans "never fits" (an hour).
fn planned_duration(secs: f64) -> Duration {
    if secs.is_finite() {
        Duration::from_secs_f64(secs.clamp(0.0, 3600.0))
    } else {
        Duration::from_secs(3600)
    }
}

/// What one run of the loop did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunReport {
    /// Update steps run.
    pub iterations: u32,
    /// Why the loop stopped.
    pub stop: StopReason,
    /// A first step tried at its likely cost was stopped (see [`StopPolicy::run`]).
    pub first_step_stopped: bool,
    /// Wall time of all steps together.
    pub steps_time: Duration,
    /// Mean |ΔD| of the last step (0 when none ran).
    pub last_update: f32,
}

/// Decides, before each step, whether it fits.
impl StopPolicy {
    /// The iteration cap in force (unset: [`AnytimeSpec::UNDECLARED_MAX_ITERS`]; an engine
    /// sets it from its model first).
    ///
    /// [`AnytimeSpec::UNDECLARED_MAX_ITERS`]: super::model::AnytimeSpec::UNDECLARED_MAX_ITERS
    pub fn max_iters(&self) -> u32 {
        self.max_iters.unwrap_or(super::model::AnytimeSpec::UNDECLARED_MAX_ITERS)
    }

    /// Whether one more step plus the finishing work (planned together, see
    /// [`CostEstimate::upper_of_sum`]) and the reserve fits between `now` and `deadline`.
    pub fn step_fits(
        &self,
        now: Instant,
        deadline: Instant,
        step: &CostEstimate,
        finish: &CostEstimate,
    ) -> bool {
        self.fits(now, deadline, &[step, finish])
    }

    /// Whether `stages`, run one after the other, plus the reserve fit before `deadline`.
    pub fn fits(&self, now: Instant, deadline: Instant, stages: &[&CostEstimate]) -> bool {
        self.latest_start(deadline, stages).is_some_and(|latest| now <= latest)
    }

    /// The latest time from which `stages` plus the reserve still fit before `deadline`
    /// ([`Self::fits`] holds from `now` exactly when `now` is not after it); None when they
    /// cannot fit at all. The time an encoder run is stopped at, so that the fallback is on
    /// time whatever the machine does during the run.
    pub fn latest_start(&self, deadline: Instant, stages: &[&CostEstimate]) -> Option<Instant> {
        let need = CostEstimate::upper_of_sum(stages, self.margin_sigmas) + self.reserve();
        deadline.checked_sub(need)
    }

    /// Whether `stages` plus the reserve *likely* fit before `deadline`: their summed means
    /// plus one standard deviation of the sum, no spike margin. For a decision whose miss
    /// costs only wasted work, never the deadline (see [`NetworkPlan`]).
    pub fn likely_fits(&self, now: Instant, deadline: Instant, stages: &[&CostEstimate]) -> bool {
        let need = CostEstimate::likely_sum(stages) + self.reserve();
        now.checked_add(need).is_some_and(|end| end <= deadline)
    }

    /// The time from the start of refinement that [`Self::plan_network`] needs to run the
    /// network (reserve included): with the local match planned in, or without it.
    pub fn network_needs(
        &self,
        encoder: &CostEstimate,
        step: &CostEstimate,
        finish: &CostEstimate,
        local: Option<&CostEstimate>,
        fallback: &CostEstimate,
    ) -> Duration {
        let sigmas = self.margin_sigmas;
        let safe = CostEstimate::upper_of_sum(&[encoder, fallback], sigmas);
        let worth = match local {
            Some(local) => CostEstimate::upper_of_sum(&[encoder, step, &finish.then(local)], sigmas),
            None => CostEstimate::likely_sum(&[encoder, step, finish]),
        };
        safe.max(worth) + self.reserve()
    }

    /// Whether the network should run on this frame, and with the local match planned in.
    ///
    /// Running the encoder must never make the frame late: if it runs long and no step fits
    /// after it, the pre-fill is published instead, so the encoder and that fallback
    /// (`fallback`: the deferred full-resolution pre-fill, zero when it is ready) must fit
    /// with the full margin. Whether a step and the upsampling then fit is only a question
    /// of wasted work (each step is planned with the full margin before it runs), so that is
    /// asked at mean plus one sigma. (Before: the encoder, one step and the upsampling at
    /// mean plus three sigma, and the fallback unplanned, which on a slow, noisy VM was both
    /// stricter and late when the encoder ran long.) The local match is planned in only
    /// where it fits with the full margin beside the encoder, one step and the upsampling.
    #[allow(clippy::too_many_arguments)]
    pub fn plan_network(
        &self,
        now: Instant,
        deadline: Instant,
        encoder: &CostEstimate,
        step: &CostEstimate,
        finish: &CostEstimate,
        local: Option<&CostEstimate>,
        fallback: &CostEstimate,
    ) -> NetworkPlan {
        if !self.fits(now, deadline, &[encoder, fallback]) {
            return NetworkPlan::Skip(SkipReason::FallbackWouldBeLate);
        }
        if let Some(local) = local {
            let with_local = finish.then(local);
            if self.fits(now, deadline, &[encoder, step, &with_local]) {
                return NetworkPlan::Run { local_match: true };
            }
        }
        if self.likely_fits(now, deadline, &[encoder, step, finish]) {
            NetworkPlan::Run { local_match: false }
        } else {
            NetworkPlan::Skip(SkipReason::NoStepLikely)
        }
    }

    /// `reserve_ms` as a duration (0 unless finite and positive; at most a second).
    pub fn reserve(&self) -> Duration {
        let ms = if self.reserve_ms.is_finite() { self.reserve_ms.clamp(0.0, 1000.0) } else { 0.0 };
        Duration::from_secs_f32(ms / 1000.0)
    }

    /// Runs steps until the policy says stop. `step_cost` learns from every step; `finish`
    /// is the running estimate of the work after the loop (upsampling, publishing);
    /// `fallback`, of the work that replaces a loop without a step (the deferred pre-fill).
    ///
    /// Each step runs where it fits with the full margin. The first one decides between the
    /// network's answer and the pre-fill (on the real KITTI frames Bad1 ~42 % after one step
    /// without the local match, ~60 % for the pre-fill), so where only its likely cost fits it
    /// is tried anyway, stopped by a watchdog at the latest time from which both the finish
    /// and the fallback still fit with the full margin: an overrun costs the step, never the
    /// deadline. (Before: a frame whose encoder ran a little long published the pre-fill; at
    /// a tight budget 4-22 % of the frames, end-to-end bench.)
    pub fn run<S: RefinementStep>(
        &self,
        task: &mut S,
        deadline: Instant,
        step_cost: &mut CostEstimate,
        finish: &CostEstimate,
        fallback: &CostEstimate,
    ) -> Result<RunReport, S::Error> {
        let mut report = RunReport {
            iterations: 0,
            stop: StopReason::MaxIterations,
            first_step_stopped: false,
            steps_time: Duration::ZERO,
            last_update: 0.0,
        };
        loop {
            if report.iterations >= self.max_iters() {
                report.stop = StopReason::MaxIterations;
                return Ok(report);
            }
            let start = Instant::now();
            let stop_at = if self.step_fits(start, deadline, step_cost, finish) {
                None
            } else {
                let tried = (report.iterations == 0)
                    .then(|| {
                        self.latest_start(deadline, &[finish]).min(self.latest_start(deadline, &[fallback]))
                    })
                    .flatten()
                    .filter(|&stop| start.checked_add(step_cost.upper(1.0)).is_some_and(|end| end <= stop));
                match tried {
                    Some(stop) => Some(stop),
                    None => {
                        report.stop = StopReason::Deadline;
                        return Ok(report);
                    }
                }
            };
            let update = task.step(stop_at)?;
            let took = start.elapsed();
            let StepEnd::Done(update) = update else {
                report.first_step_stopped = true;
                report.steps_time += took;
                report.stop = StopReason::Deadline;
                return Ok(report);
            };
            report.last_update = update;
            step_cost.observe(took);
            report.steps_time += took;
            report.iterations += 1;
            if self.converge_threshold > 0.0 && report.last_update < self.converge_threshold {
                report.stop = StopReason::Converged;
                return Ok(report);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_then_another_plans_like_both_listed() {
        let mut upsample = CostEstimate::with_prior(Duration::from_millis(3));
        let mut local = CostEstimate::with_prior(Duration::from_millis(6));
        for i in 0..20u64 {
            upsample.observe(Duration::from_micros(3000 + 100 * (i % 3)));
            local.observe(Duration::from_micros(6000 + 400 * (i % 4)));
        }
        local.observe(Duration::from_millis(9)); // a spike
        let step = CostEstimate::with_prior(Duration::from_millis(5));
        let both = upsample.then(&local);
        assert_eq!(
            CostEstimate::upper_of_sum(&[&step, &both], 3.0),
            CostEstimate::upper_of_sum(&[&step, &upsample, &local], 3.0)
        );
        assert_eq!(both.excess(), local.excess());
        assert!(both.mean() > local.mean() + upsample.mean() - Duration::from_micros(1));
    }

    #[test]
    fn stages_in_sequence_plan_their_spread_once() {
        let mut a = CostEstimate::with_prior(Duration::from_millis(30));
        let mut b = CostEstimate::with_prior(Duration::from_millis(10));
        for i in 0..200 {
            a.observe(Duration::from_micros(30_000 + (i % 2) * 4_000)); // sd ~2 ms
            b.observe(Duration::from_micros(10_000 + (i % 2) * 4_000));
        }
        let together = CostEstimate::upper_of_sum(&[&a, &b], 3.0);
        let separately = a.upper(3.0) + b.upper(3.0);
        let means = a.mean() + b.mean();
        // sqrt(2) sigma of the sum instead of 2 sigmas: 3·2·(2 - √2) ≈ 3.5 ms less planned.
        assert!(together < separately && together > means, "{together:?} {separately:?} {means:?}");
        let saved = (separately - together).as_secs_f64() * 1e3;
        assert!((saved - 3.0 * 2.0 * (2.0 - 2f64.sqrt())).abs() < 0.5, "{saved} ms");
        // Hostile config values never panic and never fit.
        let hostile = StopPolicy { margin_sigmas: f32::INFINITY, reserve_ms: f32::NAN, ..Default::default() };
        let now = Instant::now();
        assert!(!hostile.fits(now, now + Duration::from_secs(1), &[&a, &b]));
    }

    #[test]
    fn a_recent_spike_widens_the_plan_then_fades() {
        let mut step = CostEstimate::with_prior(Duration::from_millis(6));
        let mut finish = CostEstimate::with_prior(Duration::from_millis(4));
        for i in 0..100 {
            step.observe(Duration::from_micros(6_000 + (i % 2) * 200));
            finish.observe(Duration::from_micros(4_000 + (i % 2) * 200));
        }
        let calm = CostEstimate::upper_of_sum(&[&step, &finish], 3.0);
        step.observe(Duration::from_millis(14)); // one preempted step
        let after = CostEstimate::upper_of_sum(&[&step, &finish], 3.0);
        // The 8 ms overrun is planned for (mean + 3 sigma alone would add ~2.4 ms).
        assert!(after >= step.mean() + finish.mean() + Duration::from_millis(7), "{after:?}");
        for i in 0..200 {
            step.observe(Duration::from_micros(6_000 + (i % 2) * 200));
        }
        let faded = CostEstimate::upper_of_sum(&[&step, &finish], 3.0);
        assert!(faded < calm + Duration::from_micros(300), "{faded:?} vs {calm:?}");
    }

    /// A step that sleeps a fixed time and halves its update each call.
    struct Sleeper {
        cost: Duration,
        update: f32,
        calls: u32,
        /// The stop time the last step was given.
        stop_at: Option<Instant>,
    }

    impl RefinementStep for Sleeper {
        type Error = ();
        fn step(&mut self, stop_at: Option<Instant>) -> Result<StepEnd, ()> {
            self.calls += 1;
            self.stop_at = stop_at;
            let end = Instant::now() + self.cost;
            if let Some(stop) = stop_at.filter(|&stop| stop < end) {
                std::thread::sleep(stop.saturating_duration_since(Instant::now()));
                return Ok(StepEnd::Stopped);
            }
            std::thread::sleep(self.cost);
            self.update *= 0.5;
            Ok(StepEnd::Done(self.update))
        }
    }

    fn sleeper(ms: u64) -> Sleeper {
        Sleeper { cost: Duration::from_millis(ms), update: 1.0, calls: 0, stop_at: None }
    }

    #[test]
    fn a_skipped_stage_relaxes_back_to_its_idle_cost() {
        let mut idle = CostEstimate::with_prior(Duration::ZERO);
        for _ in 0..5 {
            idle.observe(Duration::from_millis(30));
        }
        let mut loaded = idle;
        loaded.observe(Duration::from_millis(300)); // one spike
        let spiked = loaded.upper(3.0);
        assert!(spiked > Duration::from_millis(150));
        let frames_to_fit = (1..200)
            .find(|_| {
                loaded.relax_towards(&idle, 0.05);
                loaded.upper(3.0) < Duration::from_millis(60)
            })
            .expect("relaxes");
        assert!((10..100).contains(&frames_to_fit), "{frames_to_fit} frames");
        loaded.relax_towards(&idle, 0.0);
        let before = loaded;
        loaded.relax_towards(&idle, 0.0);
        assert_eq!(loaded, before, "rate 0 never relaxes");
    }

    fn estimate(mean_ms: f64, sd_ms: f64) -> CostEstimate {
        CostEstimate { mean_s: mean_ms / 1e3, var_s2: (sd_ms / 1e3).powi(2), samples: 10, excess_s: 0.0 }
    }

    #[test]
    fn the_network_plan_keeps_the_fallback_on_time_and_asks_only_likely_for_a_step() {
        let policy = StopPolicy { reserve_ms: 4.0, margin_sigmas: 3.0, ..StopPolicy::default() };
        let now = Instant::now();
        let in_ms = |ms: u64| now + Duration::from_millis(ms);
        // A slow, noisy machine: encoder 45 ± 10, step 12 ± 1, upsampling 10 ± 1 ms.
        let (encoder, step, finish) = (estimate(45.0, 10.0), estimate(12.0, 1.0), estimate(10.0, 1.0));
        let (local, fallback) = (estimate(10.0, 1.0), estimate(7.0, 1.0));
        let plan = |window: u64, fallback: &CostEstimate| {
            policy.plan_network(now, in_ms(window), &encoder, &step, &finish, Some(&local), fallback)
        };
        // 90 ms: mean + 3 sigma of encoder + step + upsampling (97 ms + reserve) would not
        // fit; the encoder + fallback at 3 sigma (82 ms + 4) and the step at 1 sigma do.
        assert!(!policy.fits(now, in_ms(90), &[&encoder, &step, &finish]));
        assert_eq!(plan(90, &fallback), NetworkPlan::Run { local_match: false });
        // ... but not when the fallback itself would be late after a slow encoder.
        assert_eq!(plan(90, &estimate(12.0, 1.0)), NetworkPlan::Skip(SkipReason::FallbackWouldBeLate));
        // A ready pre-fill (no fallback work: the encoder alone at 3 sigma, 79 ms, fits) and
        // a window too short for a likely step (81 ms).
        assert_eq!(plan(80, &estimate(0.0, 0.0)), NetworkPlan::Skip(SkipReason::NoStepLikely));
        // Room for everything at the full margin: the local match is planned in.
        assert_eq!(plan(130, &fallback), NetworkPlan::Run { local_match: true });
        assert_eq!(
            policy.plan_network(now, in_ms(130), &encoder, &step, &finish, None, &fallback),
            NetworkPlan::Run { local_match: false },
            "no local match configured"
        );
        // What check-runtime reports is the least window plan_network runs in.
        for local in [None, Some(&local)] {
            let need = policy.network_needs(&encoder, &step, &finish, local, &fallback);
            let runs = |window: Duration| {
                let plan = policy.plan_network(now, now + window, &encoder, &step, &finish, local, &fallback);
                plan == NetworkPlan::Run { local_match: local.is_some() }
            };
            assert!(runs(need) && !runs(need - Duration::from_micros(10)), "{local:?}: {need:?}");
        }
    }

    #[test]
    fn the_latest_start_is_where_fits_ends() {
        let policy = StopPolicy { reserve_ms: 4.0, margin_sigmas: 3.0, ..StopPolicy::default() };
        let now = Instant::now();
        let deadline = now + Duration::from_millis(100);
        let fallback = estimate(7.0, 1.0);
        // 7 ms + 3 sigma + 4 ms reserve = 14 ms before the deadline
        let latest = policy.latest_start(deadline, &[&fallback]).expect("fits in 100 ms");
        assert_eq!(deadline - latest, Duration::from_millis(14));
        assert!(policy.fits(latest, deadline, &[&fallback]));
        assert!(!policy.fits(latest + Duration::from_micros(1), deadline, &[&fallback]));
        // a plan is at most an hour (planned_duration), plus the reserve
        let never = estimate(1e9, 0.0);
        assert_eq!(policy.latest_start(now, &[&never]), now.checked_sub(Duration::from_millis(3_600_004)));
    }

    #[test]
    fn no_step_runs_when_none_fits() {
        let policy = StopPolicy::default();
        let mut task = sleeper(1);
        let mut cost = CostEstimate::with_prior(Duration::from_millis(10));
        let finish = CostEstimate::with_prior(Duration::from_millis(1));
        let deadline = Instant::now() + Duration::from_millis(5);
        let report = policy.run(&mut task, deadline, &mut cost, &finish, &finish).unwrap();
        assert_eq!((report.iterations, report.stop), (0, StopReason::Deadline));
        assert_eq!(task.calls, 0);
    }

    #[test]
    fn a_first_step_that_only_likely_fits_is_tried_and_stopped_if_it_runs_long() {
        let policy = StopPolicy { max_iters: Some(100), reserve_ms: 0.0, ..Default::default() };
        // A 5 ms step with a recent 40 ms spike: at the full margin it does not fit 40 ms.
        let spiked = CostEstimate { excess_s: 0.040, ..estimate(5.0, 0.2) };
        let (finish, fallback) = (estimate(1.0, 0.0), estimate(2.0, 0.0));
        let run = |cost_ms: u64| {
            let deadline = Instant::now() + Duration::from_millis(40);
            assert!(!policy.step_fits(Instant::now(), deadline, &spiked, &finish));
            let mut task = sleeper(cost_ms);
            let report = policy.run(&mut task, deadline, &mut spiked.clone(), &finish, &fallback).unwrap();
            // Where the step was told to stop, not when the sleep ended (a loaded machine
            // oversleeps): the policy's decision, free of the scheduler.
            (report, task.calls, task.stop_at.map(|s| deadline.saturating_duration_since(s)))
        };
        // It runs long: stopped where the fallback (2 ms) still fits, before the deadline.
        let (report, calls, left) = run(100);
        assert_eq!(
            (report.iterations, report.stop, report.first_step_stopped, calls),
            (0, StopReason::Deadline, true, 1)
        );
        assert!(left >= Some(Duration::from_millis(2)), "{report:?}, {left:?} left at the stop");
        // It takes its usual time: it counts; the second step is held to the full margin.
        let (report, calls, _) = run(3);
        assert_eq!(
            (report.iterations, report.stop, report.first_step_stopped, calls),
            (1, StopReason::Deadline, false, 1)
        );
    }

    #[test]
    fn a_generous_budget_stops_at_max_iters() {
        let policy = StopPolicy { max_iters: Some(4), ..Default::default() };
        let mut task = sleeper(0);
        let mut cost = CostEstimate::with_prior(Duration::from_micros(10));
        let finish = CostEstimate::with_prior(Duration::from_micros(10));
        let deadline = Instant::now() + Duration::from_secs(60);
        let report = policy.run(&mut task, deadline, &mut cost, &finish, &finish).unwrap();
        assert_eq!((report.iterations, report.stop), (4, StopReason::MaxIterations));
        assert_eq!(cost.samples(), 4);
    }

    #[test]
    fn convergence_stops_early() {
        let policy = StopPolicy { max_iters: Some(32), converge_threshold: 0.1, ..Default::default() };
        let mut task = sleeper(0);
        let mut cost = CostEstimate::with_prior(Duration::from_micros(10));
        let finish = CostEstimate::with_prior(Duration::ZERO);
        let report = policy
            .run(&mut task, Instant::now() + Duration::from_secs(60), &mut cost, &finish, &finish)
            .unwrap();
        // Updates 0.5, 0.25, 0.125, 0.0625: the fourth is below 0.1.
        assert_eq!((report.iterations, report.stop), (4, StopReason::Converged));
    }

    #[test]
    fn the_loop_stops_before_the_deadline_not_after() {
        let policy = StopPolicy {
            max_iters: Some(1000),
            converge_threshold: 0.0,
            margin_sigmas: 3.0,
            reserve_ms: 0.0,
            ..Default::default()
        };
        let mut task = sleeper(2);
        let mut cost = CostEstimate::with_prior(Duration::from_millis(2));
        let finish = CostEstimate::with_prior(Duration::ZERO);
        let start = Instant::now();
        let deadline = start + Duration::from_millis(60);
        let report = policy.run(&mut task, deadline, &mut cost, &finish, &finish).unwrap();
        assert_eq!(report.stop, StopReason::Deadline);
        assert!(report.iterations >= 1, "{report:?}");
        // Without the policy, 1000 steps would take 2 s; the slack only absorbs a noisy machine.
        assert!(Instant::now() <= deadline + Duration::from_millis(250), "overran: {:?}", start.elapsed());
    }

    #[test]
    fn the_estimate_tracks_mean_and_spread() {
        let mut e = CostEstimate::with_prior(Duration::from_millis(50));
        for ms in [5, 7, 5, 7, 5, 7, 5, 7, 5, 7, 5, 7, 5, 7, 5, 7, 5, 7, 5, 7] {
            e.observe(Duration::from_millis(ms));
        }
        let mean = e.mean().as_secs_f64() * 1e3;
        let sd = e.std_dev().as_secs_f64() * 1e3;
        assert!((5.5..6.5).contains(&mean), "{mean}");
        assert!((0.5..1.5).contains(&sd), "{sd}");
        assert!(e.upper(3.0) > e.mean());
    }
}
