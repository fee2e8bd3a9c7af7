//! Running statistics for the periodic stats line: fps, iterations, latency, misses, drops.

use super::sync::{DropReason, Stream};
use graft_schemas::ResultStatus;
use std::time::{Duration, Instant};

/// Frames remembered for percentiles (a ring; preallocated so recording never allocates).
const WINDOW: usize = 1024;

/// Why an input was rejected before it reached the sync; its [`Rejection::name`] is the
/// stats line's counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "snake_case")]
pub enum Rejection {
    /// Header invalid or disagreeing with the payload (dims, encoding, counts, limits).
    Malformed,
    /// Receiving from iceoryx2 failed.
    Receive,
    /// A capture stamp later than now + `sync.future_tolerance_ms` (another clock, or hostile).
    FutureStamp,
}

impl Rejection {
    pub const ALL: &'static [Rejection] = <Self as strum::VariantArray>::VARIANTS;

    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// Counters since start plus a window of recent frames.
#[derive(Debug)]
pub struct Stats {
    last_report: Instant,
    frames_at_last_report: u64,
    /// Results published.
    pub published: u64,
    /// Results published after their deadline.
    pub deadline_misses: u64,
    /// Frames run without LiDAR.
    pub missing_lidar: u64,
    /// Frames run without a calibration (published with f = 0, T = 0, unguided).
    pub missing_calibration: u64,
    /// Frames whose engine run failed (published flagged, or not at all).
    pub engine_errors: u64,
    /// Results in which non-finite values were replaced by 0 (flagged `NON_FINITE_OUTPUT`).
    pub non_finite_outputs: u64,
    /// Calibration samples refused (invalid or implausible); the previous one stays.
    pub calibrations_rejected: u64,
    /// Calibration samples ignored: pinned by the config, or sent by another publisher while
    /// the one that set it is connected.
    pub calibrations_ignored: u64,
    /// Dead peers' iceoryx2 resources graftd removed.
    pub dead_nodes_cleaned: u64,
    /// Results published without the configured local match because it did not fit.
    pub local_match_skipped: u64,
    /// Guided results published without the local match because the LiDAR check rejected it
    /// on the frames before (`local_match.rest`): the network's answer, with the time.
    pub local_match_rested: u64,
    /// Results matched by the cheaper census method because the configured semi-global match
    /// did not fit.
    pub local_match_fallback: u64,
    /// Results whose local match the frame's LiDAR points rejected (the network's answer
    /// agreed with as many of them: it is published instead; `local_match.arbitration`).
    pub local_match_rejected: u64,
    /// Frames whose encoder ran past the time that keeps the fallback on time and was
    /// stopped (published as the pre-fill, on time).
    pub encoder_stopped: u64,
    /// Frames whose first step, tried where only its likely cost fitted, ran long and was
    /// stopped (published as the pre-fill, on time).
    pub first_step_stopped: u64,
    /// Whether the network fits the budget on this machine, as measured at start (false:
    /// results are the pre-fill alone, see `Engine::network_fit`).
    pub network_fits: bool,
    /// Dropped parts by stream and reason.
    drops: [[u64; DropReason::ALL.len()]; Stream::ALL.len()],
    /// Rejected inputs by stream and reason.
    rejected: [[u64; Rejection::ALL.len()]; Stream::ALL.len()],
    /// Frame ids skipped per stream: frames lost before reaching graftd (a subscriber buffer
    /// overflowed while graftd was busy) or never sent by the producer.
    gaps: [u64; Stream::ALL.len()],
    latencies_us: Box<[u32; WINDOW]>,
    iterations: Box<[u32; WINDOW]>,
    window_len: usize,
    window_next: usize,
    scratch: Box<[u32; WINDOW]>,
}

impl Default for Stats {
    fn default() -> Self {
        let now = Instant::now();
        Self {
            last_report: now,
            frames_at_last_report: 0,
            published: 0,
            deadline_misses: 0,
            missing_lidar: 0,
            missing_calibration: 0,
            engine_errors: 0,
            network_fits: true,
            non_finite_outputs: 0,
            calibrations_rejected: 0,
            calibrations_ignored: 0,
            dead_nodes_cleaned: 0,
            local_match_skipped: 0,
            local_match_rested: 0,
            local_match_fallback: 0,
            local_match_rejected: 0,
            encoder_stopped: 0,
            first_step_stopped: 0,
            drops: Default::default(),
            rejected: Default::default(),
            gaps: Default::default(),
            latencies_us: Box::new([0; WINDOW]),
            iterations: Box::new([0; WINDOW]),
            window_len: 0,
            window_next: 0,
            scratch: Box::new([0; WINDOW]),
        }
    }
}

/// A snapshot for the stats line.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub fps: f64,
    pub published: u64,
    pub iterations_p50: u32,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub deadline_misses: u64,
    pub missing_lidar: u64,
    pub missing_calibration: u64,
    pub engine_errors: u64,
    pub network_fits: bool,
    pub non_finite_outputs: u64,
    pub calibrations_rejected: u64,
    pub calibrations_ignored: u64,
    pub dead_nodes_cleaned: u64,
    pub local_match_skipped: u64,
    pub local_match_rested: u64,
    pub local_match_fallback: u64,
    pub local_match_rejected: u64,
    pub encoder_stopped: u64,
    pub first_step_stopped: u64,
    pub dropped: u64,
    pub rejected: u64,
    /// Frame ids skipped, all streams.
    pub gaps: u64,
    /// `stream:reason=count` for every non-zero drop, gap or rejection counter.
    pub drop_detail: String,
}

impl Stats {
    pub fn record_drop(&mut self, stream: Stream, reason: DropReason) {
        self.drops[stream as usize][reason as usize] += 1;
    }

    pub fn record_rejection(&mut self, stream: Stream, reason: Rejection) {
        self.rejected[stream as usize][reason as usize] += 1;
    }

    pub fn record_gap(&mut self, stream: Stream, skipped: u64) {
        self.gaps[stream as usize] += skipped;
    }

    pub fn gaps(&self, stream: Stream) -> u64 {
        self.gaps[stream as usize]
    }

    pub fn drops(&self, stream: Stream, reason: DropReason) -> u64 {
        self.drops[stream as usize][reason as usize]
    }

    pub fn rejections(&self, stream: Stream, reason: Rejection) -> u64 {
        self.rejected[stream as usize][reason as usize]
    }

    /// Records one published result (`missed`: after its deadline; `status`: the flags it
    /// was published with).
    pub fn record_result(&mut self, latency: Duration, iterations: u32, missed: bool, status: ResultStatus) {
        self.published += 1;
        self.deadline_misses += missed as u64;
        self.missing_lidar += status.contains(ResultStatus::MISSING_LIDAR) as u64;
        self.missing_calibration += status.contains(ResultStatus::MISSING_CALIBRATION) as u64;
        self.latencies_us[self.window_next] = latency.as_micros().min(u32::MAX as u128) as u32;
        self.iterations[self.window_next] = iterations;
        self.window_next = (self.window_next + 1) % WINDOW;
        self.window_len = (self.window_len + 1).min(WINDOW);
    }

    /// Whether `interval` has passed since the last summary.
    pub fn due(&self, interval: Duration) -> bool {
        self.last_report.elapsed() >= interval
    }

    /// Summarises the recent window and restarts the fps interval.
    pub fn summarize(&mut self) -> Summary {
        let now = Instant::now();
        let secs = now.duration_since(self.last_report).as_secs_f64().max(1e-9);
        let fps = (self.published - self.frames_at_last_report) as f64 / secs;
        self.last_report = now;
        self.frames_at_last_report = self.published;
        let n = self.window_len;
        let latency_p50 = percentile(&self.latencies_us[..n], &mut self.scratch[..n], 0.50);
        let latency_p99 = percentile(&self.latencies_us[..n], &mut self.scratch[..n], 0.99);
        let iterations_p50 = percentile(&self.iterations[..n], &mut self.scratch[..n], 0.50);
        let mut detail = Vec::new();
        for &stream in Stream::ALL {
            for &reason in DropReason::ALL {
                let c = self.drops(stream, reason);
                if c > 0 {
                    detail.push(format!("{}:{}={c}", stream.name(), reason.name()));
                }
            }
            if self.gaps(stream) > 0 {
                detail.push(format!("{}:gap={}", stream.name(), self.gaps(stream)));
            }
            for &reason in Rejection::ALL {
                let c = self.rejections(stream, reason);
                if c > 0 {
                    detail.push(format!("{}:{}={c}", stream.name(), reason.name()));
                }
            }
        }
        Summary {
            fps,
            published: self.published,
            iterations_p50,
            latency_p50_ms: latency_p50 as f64 / 1e3,
            latency_p99_ms: latency_p99 as f64 / 1e3,
            deadline_misses: self.deadline_misses,
            missing_lidar: self.missing_lidar,
            missing_calibration: self.missing_calibration,
            engine_errors: self.engine_errors,
            network_fits: self.network_fits,
            non_finite_outputs: self.non_finite_outputs,
            calibrations_rejected: self.calibrations_rejected,
            calibrations_ignored: self.calibrations_ignored,
            dead_nodes_cleaned: self.dead_nodes_cleaned,
            local_match_skipped: self.local_match_skipped,
            local_match_rested: self.local_match_rested,
            local_match_fallback: self.local_match_fallback,
            local_match_rejected: self.local_match_rejected,
            encoder_stopped: self.encoder_stopped,
            first_step_stopped: self.first_step_stopped,
            dropped: self.drops.iter().flatten().sum(),
            rejected: self.rejected.iter().flatten().sum(),
            gaps: self.gaps.iter().sum(),
            drop_detail: detail.join(" "),
        }
    }
}

/// Nearest-rank percentile of `values`, sorted in `scratch` (same length); 0 when empty.
fn percentile(values: &[u32], scratch: &mut [u32], q: f64) -> u32 {
    if values.is_empty() {
        return 0;
    }
    scratch.copy_from_slice(values);
    scratch.sort_unstable();
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    scratch[rank - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_reason_and_rejection_names_are_the_stats_lines() {
        let names = |v: &[&'static str]| v.join(",");
        assert_eq!(names(&Stream::ALL.iter().map(|s| s.name()).collect::<Vec<_>>()), "left,right,lidar");
        assert_eq!(
            names(&DropReason::ALL.iter().map(|r| r.name()).collect::<Vec<_>>()),
            "superseded,stale,overflow,expired"
        );
        assert_eq!(
            names(&Rejection::ALL.iter().map(|r| r.name()).collect::<Vec<_>>()),
            "malformed,receive,future_stamp"
        );
    }

    #[test]
    fn percentiles_and_counters() {
        let mut stats = Stats::default();
        for i in 1..=100u64 {
            let mut status = ResultStatus::empty();
            if i % 50 == 0 {
                status.insert(ResultStatus::MISSING_LIDAR);
            }
            if i % 25 == 1 {
                status.insert(ResultStatus::MISSING_CALIBRATION);
            }
            stats.record_result(Duration::from_millis(i), 8, i > 98, status);
        }
        stats.record_drop(Stream::Left, DropReason::Superseded);
        stats.record_drop(Stream::Lidar, DropReason::Stale);
        stats.record_rejection(Stream::Right, Rejection::Malformed);
        stats.record_gap(Stream::Right, 2);
        let s = stats.summarize();
        assert_eq!(s.published, 100);
        assert_eq!(s.latency_p50_ms, 50.0);
        assert_eq!(s.latency_p99_ms, 99.0);
        assert_eq!(s.iterations_p50, 8);
        assert_eq!((s.deadline_misses, s.missing_lidar, s.dropped, s.rejected), (2, 2, 2, 1));
        assert_eq!(s.missing_calibration, 4);
        assert_eq!(s.gaps, 2);
        assert_eq!(s.drop_detail, "left:superseded=1 right:gap=2 right:malformed=1 lidar:stale=1");
    }

    #[test]
    fn the_window_is_a_ring() {
        let mut stats = Stats::default();
        for _ in 0..WINDOW {
            stats.record_result(Duration::from_millis(500), 1, false, ResultStatus::empty());
        }
        for _ in 0..WINDOW {
            stats.record_result(Duration::from_millis(5), 1, false, ResultStatus::empty());
        }
        assert_eq!(stats.summarize().latency_p99_ms, 5.0);
    }
}
