//! The LiDAR check ([`Arbitration::Lidar`](super::Arbitration::Lidar)): the frame's guiding points judge between the
//! network's answer and the match; [`RejectionMemory`] rests a match the check keeps rejecting.

use super::{LocalMatcher, RestConfig};

/// The LiDAR check's recent verdicts on guided frames ([`RestConfig`]): whether the next
/// guided frame runs the match or rests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectionMemory {
    /// Guided frames in a row whose match the check rejected.
    rejected_in_a_row: u32,
    /// Frames rested since the last probe.
    rested: u32,
}

impl RejectionMemory {
    /// Whether the next guided frame rests (counted as rested when it does); after
    /// `probe_every - 1` rested frames one probes.
    pub fn rest_next(&mut self, config: &RestConfig) -> bool {
        let resting = config.after_rejections > 0 && self.rejected_in_a_row >= config.after_rejections;
        if resting && self.rested + 1 < config.probe_every {
            self.rested += 1;
            true
        } else {
            self.rested = 0;
            false
        }
    }

    /// Learns a guided frame's verdict: a rejection lengthens the streak, a kept match ends
    /// it (and the rest).
    pub fn record(&mut self, verdict: LidarVerdict) {
        match verdict {
            LidarVerdict::Network(_) => self.rejected_in_a_row = self.rejected_in_a_row.saturating_add(1),
            LidarVerdict::Match(_) | LidarVerdict::TooFewPoints(_) => *self = Self::default(),
        }
    }
}

/// Fewer usable guiding points than this cannot judge a frame (a 1-point difference in 15
/// is noise): the match is kept.
pub const MIN_GUIDE_POINTS: usize = 16;

/// The LiDAR check of one frame's match ([`Arbitration::Lidar`](super::Arbitration::Lidar)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarVerdict {
    /// The match agreed with more points: it is the answer.
    Match(GuideAgreement),
    /// The network's answer agreed with as many or more: it is the answer again.
    Network(GuideAgreement),
    /// Fewer than [`MIN_GUIDE_POINTS`] usable points (this many): the match is kept.
    TooFewPoints(usize),
}

/// How many of a frame's guiding points each answer missed by more than 1 px.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuideAgreement {
    /// Points inside the frame where the network had an answer.
    pub points: usize,
    /// Of those, where the network's answer missed by more than 1 px.
    pub network_off: usize,
    /// Of those, where the local match's answer missed by more than 1 px.
    pub match_off: usize,
}

impl LocalMatcher {
    /// [`Arbitration::Lidar`](super::Arbitration::Lidar) after [`Self::refine_until`]: `answer` is the match, `guides` the
    /// frame's LiDAR points as (pixel index, disparity px). Where the network's answer (kept
    /// from the refine) missed no more of them by over 1 px than the match did, it is put back.
    /// Points outside the frame, or where the network had no answer, are not counted.
    pub fn arbitrate(
        &self,
        answer: &mut [f32],
        guides: impl IntoIterator<Item = (usize, f32)>,
    ) -> LidarVerdict {
        assert_eq!(answer.len(), self.source.len(), "the matcher was made for another size");
        let mut agreement = GuideAgreement { points: 0, network_off: 0, match_off: 0 };
        for (pixel, truth) in guides {
            let (Some(&network), Some(&matched)) = (self.source.get(pixel), answer.get(pixel)) else {
                continue;
            };
            if !(network > 0.0 && truth.is_finite() && truth > 0.0) {
                continue;
            }
            agreement.points += 1;
            agreement.network_off += usize::from((network - truth).abs() > 1.0);
            // A non-finite match counts as off.
            let within = (matched - truth).abs() <= 1.0;
            agreement.match_off += usize::from(!within);
        }
        if agreement.points < MIN_GUIDE_POINTS {
            LidarVerdict::TooFewPoints(agreement.points)
        } else if agreement.match_off < agreement.network_off {
            LidarVerdict::Match(agreement)
        } else {
            answer.copy_from_slice(&self.source);
            LidarVerdict::Network(agreement)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{census_config, matcher, pair};
    use super::super::*;

    #[test]
    fn the_lidar_check_keeps_the_answer_that_more_points_agree_with() {
        let (w, h) = (64, 16);
        let (left, right) = pair(w, h, 10.0);
        let mut m = matcher(census_config(), w, h, &left, &right);
        // The refine keeps the network's answer (here: 10 everywhere) for the check.
        let mut network = vec![10.0f32; w * h];
        m.refine(&mut network);
        let source = m.source.clone();
        let matched: Vec<f32> = source.iter().map(|v| v + 0.5).collect();
        let points = |truth: f32, n: usize| -> Vec<(usize, f32)> {
            (0..n).map(|i| (i * 37 % (w * h), truth)).collect()
        };
        let exact = |i: usize, t: f32| (i, t);

        // The match is within 1 px of points at its value + 0.2, the network is not.
        let mut answer = matched.clone();
        let far: Vec<(usize, f32)> =
            points(0.0, 20).into_iter().map(|(i, _)| exact(i, matched[i] + 0.2)).collect();
        let shifted: Vec<(usize, f32)> = far.iter().map(|&(i, t)| (i, t + 0.6)).collect();
        match m.arbitrate(&mut answer, shifted.iter().copied()) {
            LidarVerdict::Match(a) => {
                assert!(a.points == 20 && a.match_off == 0 && a.network_off == 20, "{a:?}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(answer, matched);

        // Points at the network's values: the network's answer is put back.
        let on_network: Vec<(usize, f32)> = far.iter().map(|&(i, _)| (i, source[i] - 0.9)).collect();
        match m.arbitrate(&mut answer, on_network.iter().copied()) {
            LidarVerdict::Network(a) => assert!(a.network_off == 0 && a.match_off == 20, "{a:?}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(answer, source);

        // A tie goes to the network; too few points (or none usable) keep the match.
        let mut answer = matched.clone();
        let tie: Vec<(usize, f32)> = far.iter().map(|&(i, _)| (i, source[i] + 0.25)).collect();
        assert!(matches!(m.arbitrate(&mut answer, tie.iter().copied()), LidarVerdict::Network(_)));
        let mut answer = matched.clone();
        let hostile = [(usize::MAX, 3.0), (0, f32::NAN), (1, -2.0), (2, 0.0), (3, f32::INFINITY)];
        let few = far.iter().take(MIN_GUIDE_POINTS - 1).copied().chain(hostile);
        assert_eq!(m.arbitrate(&mut answer, few), LidarVerdict::TooFewPoints(MIN_GUIDE_POINTS - 1));
        assert_eq!(answer, matched);
    }

    /// Three rejections in a row rest the match; one frame in ten probes; a kept match (or
    /// too few points to judge) ends the rest; 0 never rests.
    #[test]
    fn a_match_the_check_keeps_rejecting_rests_and_probes() {
        let a = GuideAgreement { points: 100, network_off: 10, match_off: 20 };
        let (rejected, kept) = (LidarVerdict::Network(a), LidarVerdict::Match(a));
        let config = RestConfig { after_rejections: 3, probe_every: 10 };
        let mut memory = RejectionMemory::default();
        for _ in 0..3 {
            assert!(!memory.rest_next(&config));
            memory.record(rejected);
        }
        // Nine rest, the tenth probes; rejected again, nine more rest.
        for round in 0..2 {
            for i in 0..9 {
                assert!(memory.rest_next(&config), "round {round}, frame {i}");
            }
            assert!(!memory.rest_next(&config), "round {round}: the probe");
            memory.record(rejected);
        }
        assert!(memory.rest_next(&config));
        // A probe the check keeps ends the rest at once.
        for _ in 0..8 {
            memory.rest_next(&config);
        }
        assert!(!memory.rest_next(&config));
        memory.record(kept);
        assert!(!memory.rest_next(&config));
        // Too few points keep the match: no rest either.
        for _ in 0..3 {
            memory.record(rejected);
        }
        memory.record(LidarVerdict::TooFewPoints(3));
        assert!(!memory.rest_next(&config));
        // Turned off: never.
        let mut memory = RejectionMemory::default();
        for config in [
            RestConfig { after_rejections: 0, probe_every: 10 },
            RestConfig { after_rejections: 3, probe_every: 1 },
        ] {
            for _ in 0..20 {
                memory.record(rejected);
                assert!(!memory.rest_next(&config), "{config:?}");
            }
        }
        let bad = LocalMatchConfig {
            rest: RestConfig { after_rejections: 3, probe_every: 0 },
            ..Default::default()
        };
        assert_eq!(bad.check(), Err(LocalMatchConfigError::ProbeEvery(0)));
    }
}
