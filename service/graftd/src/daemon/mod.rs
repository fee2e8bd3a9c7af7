//! The daemon around the engine: iceoryx2 ingest, frame sync, deadlines, publishing.
//!
//! One thread does everything (iceoryx2 `ipc` ports are `!Send`): it sleeps on a WaitSet over
//! the input event services, drains every pending sample into the [`sync::FrameSync`], takes
//! the newest complete set, loads it into the engine (the only read of the shared-memory
//! frames), releases the samples, refines until the frame's deadline and publishes.
//! Frames arriving meanwhile wait in iceoryx2's bounded buffers; newer ones supersede older.

pub mod config;
pub mod ingest;
pub mod publish;
pub mod registration;
pub mod shm;
pub mod stats;
pub mod sync;

use config::GraftdConfig;
use graft_engine::{Engine, EngineError, LidarVerdict};
use graft_schemas::time::monotonic_ns;
use graft_schemas::transport::ConnectError;
use graft_schemas::transport::ErrorChain;
use graft_schemas::{
    ConfidenceKind, DisparityHeader, Guidance, ResultStatus, ServiceNames, StageTimings, StereoCalibration,
    ValidWindow,
};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use ingest::{Ingest, Input, ReceivedCalibration};
use publish::ResultPublisher;
use registration::RegistrationWatch;
use stats::Stats;
use std::time::{Duration, Instant};
use sync::{FrameSet, FrameSync, Poll};

/// Why the daemon could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error("engine: {0}")]
    Engine(#[from] EngineError),
    #[error("config: {0}")]
    Config(#[from] config::ConfigError),
    #[error("shared memory: {0}")]
    SharedMemory(#[from] shm::ShmTooSmall),
    #[error("wait set")]
    WaitSet(#[source] graft_schemas::transport::Cause),
}

/// How the daemon ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// SIGINT.
    Interrupted,
    /// SIGTERM.
    Terminated,
    /// `max_frames` results were published.
    FrameLimit,
}

/// The running daemon.
pub struct Daemon {
    ingest: Ingest,
    core: Core,
}

/// Everything but the input ports (which the WaitSet borrows while the daemon runs).
struct Core {
    config: GraftdConfig,
    node: Node<ipc::Service>,
    publisher: ResultPublisher,
    engine: Engine,
    /// What each result carries beside the disparity (the engine's confidence model's).
    confidence: ConfidenceKind,
    sync: FrameSync<Input>,
    calibration: Option<StereoCalibration>,
    /// Who may set the calibration.
    calibration_owner: CalibrationOwner,
    stats: Stats,
    /// Stop after this many published results (tests, benches); `None` = run until a signal.
    max_frames: Option<u64>,
    /// When graftd last warned that it runs without a calibration.
    missing_calibration_warned: Option<Instant>,
    /// Whether the LiDAR lands where the images put it, for the calibration in use.
    registration: RegistrationWatch,
}

/// How often graftd repeats that it runs without a calibration.
const MISSING_CALIBRATION_WARNING_EVERY: Duration = Duration::from_secs(5);

/// Why a received calibration was not used.
#[derive(Debug, thiserror::Error)]
enum CalibrationRejected {
    #[error("the calibration sample is invalid")]
    Invalid(#[source] graft_schemas::calib::KittiCalibError),
    #[error("the engine refused the calibration")]
    Engine(#[source] graft_engine::EngineError),
}

/// Who may set the calibration: any same-user process can publish on the
/// calibration service, so the first one to do so owns it while it stays connected, and a
/// calibration in graftd.toml pins it for good.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CalibrationOwner {
    /// Nothing set yet: the first valid sample wins.
    Unset,
    /// graftd.toml's: samples from the wire are ignored (and counted).
    Config,
    /// This publisher's (iceoryx2 unique id): others are ignored while it is connected.
    Publisher(u128),
}

fn ns_to_instant(ns: u64, now_ns: u64, now: Instant) -> Instant {
    if ns >= now_ns {
        now + Duration::from_nanos(ns - now_ns)
    } else {
        now.checked_sub(Duration::from_nanos(now_ns - ns)).unwrap_or(now)
    }
}

fn micros(d: Duration) -> u32 {
    d.as_micros().min(u32::MAX as u128) as u32
}

impl Daemon {
    /// Opens every service and loads the model.
    pub fn new(config: GraftdConfig) -> Result<Self, DaemonError> {
        config.check()?; // command-line overrides bypass the file's checks
        check_shared_memory(&config)?;
        let mut ice = iceoryx2::config::Config::default();
        if let Some(prefix) = &config.service.shm_prefix {
            ice.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| ConnectError::InvalidName {
                name: prefix.clone(),
                source: graft_schemas::transport::cause(e),
            })?;
        }
        let node_name = NodeName::new(&config.service.node_name).map_err(|e| ConnectError::InvalidName {
            name: config.service.node_name.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        let node = NodeBuilder::new()
            .config(&ice)
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| ConnectError::Node(graft_schemas::transport::cause(e)))?;
        // A crashed graftd's ports would otherwise count against the one result publisher.
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 {
            tracing::info!(cleaned = cleaned.cleanups, "cleaned up the resources of dead nodes");
        }
        let names = ServiceNames::new(config.service.prefix.clone());
        let limits = config.limits.limits();
        let future_tolerance = Duration::from_secs_f64(config.sync.future_tolerance_ms / 1e3);
        let ingest = Ingest::open(&node, &names, limits, future_tolerance)?;
        let mut engine = Engine::new(config.engine.clone())?;
        let confidence = match engine.confidence_model() {
            Some(_) => ConfidenceKind::WithinOnePx,
            None => ConfidenceKind::None,
        };
        let [w, h] = warm_up_or_kitti(config.engine.warm_up_size);
        let initial_len = w as usize * h as usize * confidence.planes();
        let publisher = ResultPublisher::open(&node, &names, &limits, initial_len)?;
        let [w, h] = config.engine.warm_up_size;
        engine.warm_up_for(w, h)?;
        let network_fits = report_network_fit(&engine, config.deadline.budget_ms);
        let calibration = config.calibration.load()?;
        engine.set_calibration(calibration.as_ref())?;
        let sync = FrameSync::new(
            config.sync.match_by,
            Duration::from_secs_f64(config.sync.lidar_wait_ms / 1e3),
            Duration::from_secs_f64(config.sync.max_age_ms / 1e3),
        );
        tracing::info!(
            prefix = %names.prefix(),
            model = %engine.spec().name,
            guidance = engine.guidance().name(),
            max_iters = engine.config().policy.max_iters(),
            budget_ms = config.deadline.budget_ms,
            confidence = confidence != ConfidenceKind::None,
            calibration = if calibration.is_some() { "config" } else { "service" },
            "graftd ready"
        );
        let config_registration = config.registration.check;
        let mut core = Core {
            config,
            node,
            publisher,
            engine,
            confidence,
            sync,
            calibration_owner: if calibration.is_some() {
                CalibrationOwner::Config
            } else {
                CalibrationOwner::Unset
            },
            calibration,
            stats: Stats::default(),
            max_frames: None,
            missing_calibration_warned: None,
            registration: RegistrationWatch::new(config_registration),
        };
        core.stats.network_fits = network_fits;
        Ok(Self { ingest, core })
    }

    /// Stop after `n` published results.
    pub fn with_max_frames(mut self, n: Option<u64>) -> Self {
        self.core.max_frames = n;
        self
    }

    /// Runs until a signal (or the frame limit).
    pub fn run(self) -> Result<Exit, DaemonError> {
        let Daemon { ingest, mut core } = self;
        core.run(&ingest)
    }
}

impl Core {
    fn run(&mut self, ingest: &Ingest) -> Result<Exit, DaemonError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| DaemonError::WaitSet(graft_schemas::transport::cause(e)))?;
        let listeners = ingest.listeners();
        let mut guards = Vec::new();
        for listener in listeners {
            guards.push(
                waitset
                    .attach_notification(listener)
                    .map_err(|e| DaemonError::WaitSet(graft_schemas::transport::cause(e)))?,
            );
        }
        let stats_interval = Duration::from_secs_f64(self.config.stats.interval_s.max(0.0));
        let idle_timeout = Duration::from_millis(250);
        let mut timeout = idle_timeout;
        // A crashed producer's resources are cleaned when iceoryx2 reports its notifier dead,
        // which needs some process to notice first; graftd also looks itself, once a second.
        let mut next_dead_node_sweep = Instant::now() + DEAD_NODE_SWEEP;
        loop {
            if Instant::now() >= next_dead_node_sweep {
                next_dead_node_sweep = Instant::now() + DEAD_NODE_SWEEP;
                let cleaned = self.node.try_cleanup_dead_nodes();
                if cleaned.cleanups > 0 {
                    self.stats.dead_nodes_cleaned += cleaned.cleanups;
                    tracing::warn!(
                        cleaned = cleaned.cleanups,
                        "dead peers found; cleaned up their resources"
                    );
                }
            }
            // Ours to read first: iceoryx2's wait would consume it without saying which.
            if let Some(exit) = termination_signal() {
                return Ok(self.shutdown(exit));
            }
            let result = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                .map_err(|e| DaemonError::WaitSet(graft_schemas::transport::cause(e)))?;
            match result {
                // A wait ended by a signal: which one decides (SIGINT and SIGTERM stop graftd,
                // any other signal interrupting the wait does not).
                WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest => {
                    match (termination_signal(), result) {
                        (Some(exit), _) => return Ok(self.shutdown(exit)),
                        // iceoryx2 consumed the signal to report it: SIGINT or SIGTERM.
                        (None, WaitSetRunResult::TerminationRequest) => {
                            return Ok(self.shutdown(Exit::Terminated))
                        }
                        (None, _) => continue,
                    }
                }
                _ => {}
            }
            timeout = idle_timeout;
            self.drain(ingest);
            loop {
                let mut on_drop =
                    |stream: sync::Stream, reason: sync::DropReason, _part: sync::Part<Input>| {
                        self.stats.record_drop(stream, reason);
                    };
                match self.sync.poll(monotonic_ns(), &mut on_drop) {
                    Poll::Ready(set) => {
                        self.process(set);
                        if self.max_frames.is_some_and(|n| self.stats.published >= n) {
                            return Ok(self.shutdown(Exit::FrameLimit));
                        }
                        // Frames (and calibrations, and deaths) may have arrived during
                        // inference: their events are consumed here, so handle all of it.
                        self.drain(ingest);
                    }
                    Poll::WaitingForLidar(left) => {
                        timeout = left.min(idle_timeout);
                        break;
                    }
                    Poll::Idle => break,
                }
            }
            if !stats_interval.is_zero() && self.stats.due(stats_interval) {
                self.log_stats();
            }
        }
    }

    /// Takes every pending input: parts into the sync, then a dead producer's cleanup, then
    /// a calibration (after the cleanup: a dead owner must not look connected).
    fn drain(&mut self, ingest: &Ingest) {
        let drained = ingest.drain(&mut self.sync, &mut self.stats);
        if drained.producer_died {
            let cleaned = self.node.try_cleanup_dead_nodes();
            self.stats.dead_nodes_cleaned += cleaned.cleanups;
            tracing::warn!(cleaned = cleaned.cleanups, "a producer died; cleaned up its resources");
        }
        if let Some(received) = drained.calibration {
            self.receive_calibration(received, ingest);
        }
    }

    /// Applies a calibration sample if its publisher may set it (see [`CalibrationOwner`]).
    fn receive_calibration(&mut self, received: ReceivedCalibration, ingest: &Ingest) {
        match self.calibration_owner {
            CalibrationOwner::Config => {
                self.stats.calibrations_ignored += 1;
                tracing::warn!(
                    publisher = received.origin,
                    "calibration sample ignored: graftd.toml pins the calibration"
                );
                return;
            }
            CalibrationOwner::Publisher(owner)
                if owner != received.origin && ingest.calibration_publisher_alive(owner) =>
            {
                self.stats.calibrations_ignored += 1;
                tracing::warn!(
                    publisher = received.origin,
                    owner,
                    "calibration sample ignored: another publisher set the calibration and is still connected"
                );
                return;
            }
            _ => {}
        }
        // Checked twice: the wire form's own checks, then the engine's (which keeps it).
        let checked = match received.calibration {
            Ok(new) => {
                self.engine.set_calibration(Some(&new)).map(|()| new).map_err(CalibrationRejected::Engine)
            }
            Err(e) => Err(CalibrationRejected::Invalid(e)),
        };
        match checked {
            Ok(new) => {
                match &self.calibration {
                    Some(old) if *old != new => tracing::warn!(
                        old_focal_px = old.focal_px(),
                        old_baseline_m = old.baseline_m(),
                        focal_px = new.focal_px(),
                        baseline_m = new.baseline_m(),
                        publisher = received.origin,
                        "calibration changed"
                    ),
                    Some(_) => tracing::debug!(publisher = received.origin, "same calibration received"),
                    None => tracing::info!(
                        focal_px = new.focal_px(),
                        baseline_m = new.baseline_m(),
                        publisher = received.origin,
                        "calibration received"
                    ),
                }
                if self.calibration.as_ref() != Some(&new) {
                    self.registration.calibration_changed();
                }
                self.calibration = Some(new);
                self.calibration_owner = CalibrationOwner::Publisher(received.origin);
            }
            Err(e) => {
                self.stats.calibrations_rejected += 1;
                tracing::warn!(error = %ErrorChain(&e), "invalid calibration rejected; keeping the previous one")
            }
        }
    }

    fn shutdown(&mut self, exit: Exit) -> Exit {
        let stats = &mut self.stats;
        self.sync.clear(&mut |stream, reason, _| stats.record_drop(stream, reason));
        self.log_stats();
        tracing::info!(?exit, "graftd stopping");
        exit
    }

    /// Says that frames run without a calibration: on the first such frame, then at most
    /// every [`MISSING_CALIBRATION_WARNING_EVERY`] while it lasts.
    fn warn_missing_calibration(&mut self, now: Instant) {
        if self
            .missing_calibration_warned
            .is_some_and(|at| now.duration_since(at) < MISSING_CALIBRATION_WARNING_EVERY)
        {
            return;
        }
        self.missing_calibration_warned = Some(now);
        tracing::warn!(
            frames_so_far = self.stats.missing_calibration + 1,
            "running without a calibration: results have f = 0 and T = 0 (no depth) and are unguided; \
             publish one with a CalibrationPublisher kept alive until graftd has it, or set [calibration] in graftd.toml"
        );
    }

    fn log_stats(&mut self) {
        let s = self.stats.summarize();
        tracing::info!(
            fps = format_args!("{:.1}", s.fps),
            published = s.published,
            iterations_p50 = s.iterations_p50,
            latency_p50_ms = format_args!("{:.1}", s.latency_p50_ms),
            latency_p99_ms = format_args!("{:.1}", s.latency_p99_ms),
            deadline_misses = s.deadline_misses,
            missing_lidar = s.missing_lidar,
            missing_calibration = s.missing_calibration,
            engine_errors = s.engine_errors,
            non_finite_outputs = s.non_finite_outputs,
            calibrations_rejected = s.calibrations_rejected,
            calibrations_ignored = s.calibrations_ignored,
            dead_nodes_cleaned = s.dead_nodes_cleaned,
            local_match_skipped = s.local_match_skipped,
            local_match_rested = s.local_match_rested,
            local_match_fallback = s.local_match_fallback,
            local_match_rejected = s.local_match_rejected,
            encoder_stopped = s.encoder_stopped,
            first_step_stopped = s.first_step_stopped,
            network_fits = s.network_fits,
            dropped = s.dropped,
            rejected = s.rejected,
            detail = %s.drop_detail,
            registration = self.registration.current().verdict().map_or("unknown", |v| v.name()),
            registration_score = format_args!("{:.2}", self.registration.current().score),
            "stats"
        );
    }

    /// Runs one frame set through the engine and publishes the result.
    fn process(&mut self, set: FrameSet<Input>) {
        let now_ns = monotonic_ns();
        let now = Instant::now();
        let complete_ns = set.complete_ns;
        // The sync pairs camera parts only; None here means a publisher shrank its sample
        // after validation.
        let (Some((left_layout, left_pixels)), Some((right_layout, right_pixels))) =
            (set.left.value.camera(), set.right.value.camera())
        else {
            tracing::warn!(
                frame_id = set.left.frame_id,
                "a camera sample changed after validation; frame rejected"
            );
            self.stats.record_rejection(sync::Stream::Left, stats::Rejection::Malformed);
            return;
        };
        let left_header_deadline = match &set.left.value {
            Input::Camera { deadline_ns, .. } => *deadline_ns,
            Input::Lidar { .. } => 0,
        };
        let budget_ns = (self.config.deadline.budget_ms * 1e6) as u64;
        let deadline_ns = if left_header_deadline != 0 {
            left_header_deadline
        } else {
            complete_ns.saturating_add(budget_ns)
        };
        let deadline = ns_to_instant(deadline_ns, now_ns, now);
        let lidar_points = set.lidar.as_ref().and_then(|p| p.value.lidar());
        let mut status = ResultStatus::empty();
        if set.lidar.is_none() {
            status.insert(ResultStatus::MISSING_LIDAR);
        }
        if self.calibration.is_none() {
            status.insert(ResultStatus::MISSING_CALIBRATION);
            self.warn_missing_calibration(now);
        }
        let _span = tracing::debug_span!("frame", frame_id = set.left.frame_id).entered();
        let guidance = self.engine.guidance();
        let load = self.engine.load_frame(
            (left_layout, left_pixels),
            (right_layout, right_pixels),
            lidar_points,
            guidance,
        );
        if let (Ok(_), Some(points), Some(calibration)) = (&load, lidar_points, &self.calibration) {
            self.registration.capture(
                (left_layout, left_pixels),
                (right_layout, right_pixels),
                points,
                calibration,
            );
        }
        let registration = self.registration.current();
        if registration.verdict().is_some_and(|v| v.is_misregistered()) {
            status.insert(ResultStatus::LIDAR_MISREGISTERED);
        }
        let (width, height) = (left_layout.width, left_layout.height);
        let header_base = DisparityHeader {
            frame_id: set.left.frame_id,
            left_stamp_ns: set.left.stamp_ns,
            right_stamp_ns: set.right.stamp_ns,
            lidar_stamp_ns: set.lidar.as_ref().map_or(0, |p| p.stamp_ns),
            complete_stamp_ns: complete_ns,
            deadline_ns,
            width,
            height,
            focal_px: self.calibration.as_ref().map_or(0.0, |c| c.focal_px() as f32),
            baseline_m: self.calibration.as_ref().map_or(0.0, |c| c.baseline_m() as f32),
            valid_window: ValidWindow { x_offset: 0, y_offset: 0, width, height },
            min_disparity: 0.0,
            max_disparity: 192.0,
            delta_d: 0.0,
            registration,
            ..Default::default()
        };
        // The engine holds its own copy now: release the shared-memory samples before inference.
        drop(set);
        let load = match load {
            Ok(load) => load,
            Err(e) => {
                tracing::warn!(error = %ErrorChain(&e), "frame rejected by the engine");
                self.stats.engine_errors += 1;
                return;
            }
        };
        if let Some(p) = load.projection {
            if p.non_finite > 0 {
                status.insert(ResultStatus::DEGRADED_INPUT);
                tracing::debug!(non_finite = p.non_finite, "non-finite LiDAR points dropped");
            }
        }
        // The engine writes its answer straight into the loaned result sample.
        let mut loan = match self.publisher.loan(width, height, self.confidence) {
            Ok(loan) => loan,
            Err(e) => {
                tracing::warn!(error = %ErrorChain(&e), "no result sample to write into; frame dropped");
                self.stats.engine_errors += 1;
                return;
            }
        };
        let (disparity, confidence) = loan.planes_mut();
        let refined = match self.engine.refine_with(deadline, disparity, confidence) {
            Ok(r) => r,
            Err(e) => {
                // The loan holds this frame's pre-fill (Engine::refine's contract).
                tracing::warn!(error = %ErrorChain(&e), "refinement failed; publishing the pre-fill");
                self.stats.engine_errors += 1;
                status.insert(ResultStatus::DEGRADED_INPUT);
                graft_engine::engine::Refinement::default()
            }
        };
        match refined.stop {
            Some(graft_engine::StopReason::Deadline) => status.insert(ResultStatus::DEADLINE_REACHED),
            Some(graft_engine::StopReason::Converged) => status.insert(ResultStatus::CONVERGED_EARLY),
            Some(graft_engine::StopReason::MaxIterations) => status.insert(ResultStatus::MAX_ITERATIONS),
            None => {}
        }
        if refined.iterations == 0 {
            status.insert(ResultStatus::PREFILL_ONLY);
        }
        if refined.local_match_rested {
            self.stats.local_match_rested += 1;
        } else if self.engine.local_match_on() && refined.local_match_stats.is_none() {
            self.stats.local_match_skipped += 1;
        }
        if let Some(stats) = refined.local_match_stats {
            if stats.method != self.engine.config().local_match.method {
                self.stats.local_match_fallback += 1;
            }
            if let Some(LidarVerdict::Network(_)) = stats.lidar {
                self.stats.local_match_rejected += 1;
            }
        }
        if refined.skipped == Some(graft_engine::SkipReason::EncoderStopped) {
            self.stats.encoder_stopped += 1;
        }
        if refined.first_step_stopped {
            self.stats.first_step_stopped += 1;
        }
        let non_finite = loan.zero_non_finite();
        if non_finite > 0 {
            tracing::warn!(values = non_finite, "non-finite disparities published as 0 (no disparity)");
            status.insert(ResultStatus::NON_FINITE_OUTPUT);
            self.stats.non_finite_outputs += 1;
        }
        let mut header = header_base;
        header.iterations = refined.iterations;
        header.guidance = load.guidance.unwrap_or(Guidance::None) as u32;
        header.lidar_points_used = load.projection.map_or(0, |p| p.kept as u32);
        header.timings = StageTimings {
            preprocess_us: micros(load.preprocess),
            projection_us: micros(load.projection_time),
            prefill_us: micros(load.prefill_time + refined.deferred_prefill),
            encoder_us: micros(refined.encoder),
            iterations_us: micros(refined.iterations_time),
            upsample_us: micros(
                refined.upsample + refined.local_match + refined.confidence.unwrap_or_default(),
            ),
            publish_us: 0,
            total_us: 0,
        };
        let publish_start = Instant::now();
        // One clock read stamps the result, decides DEADLINE_MISSED and feeds the stats.
        let sent = self.publisher.send(loan, header, |h, sent_ns| {
            h.publish_stamp_ns = sent_ns;
            if sent_ns > deadline_ns {
                h.status.insert(ResultStatus::DEADLINE_MISSED);
            }
            h.timings.publish_us = micros(publish_start.elapsed());
            h.timings.total_us = ((sent_ns.saturating_sub(complete_ns)) / 1000).min(u32::MAX as u64) as u32;
            h.status.bits |= status.bits;
        });
        match sent {
            Ok(sent_ns) => {
                let latency = Duration::from_nanos(sent_ns.saturating_sub(complete_ns));
                let missed = sent_ns > deadline_ns;
                self.stats.record_result(latency, refined.iterations, missed, status);
                tracing::debug!(
                    frame_id = header.frame_id,
                    iterations = refined.iterations,
                    latency_ms = latency.as_secs_f64() * 1e3,
                    missed,
                    encoder_ms = refined.encoder.as_secs_f64() * 1e3,
                    steps_ms = refined.iterations_time.as_secs_f64() * 1e3,
                    upsample_ms = refined.upsample.as_secs_f64() * 1e3,
                    local_match_ms = refined.local_match.as_secs_f64() * 1e3,
                    local_match_complete = refined.local_match_stats.map(|s| s.complete),
                    "published"
                );
            }
            Err(e) => {
                tracing::warn!(error = %ErrorChain(&e), "result not published");
                self.stats.engine_errors += 1;
            }
        }
        // Off this frame's deadline: the next frame's starts when it is complete.
        self.registration.evaluate();
    }
}

/// The stop request a signal made since the last call, if any (iceoryx2's signal handler
/// records the last one).
fn termination_signal() -> Option<Exit> {
    use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
    match SignalHandler::last_signal() {
        Some(NonFatalFetchableSignal::Interrupt) => Some(Exit::Interrupted),
        Some(NonFatalFetchableSignal::Terminate) => Some(Exit::Terminated),
        _ => None,
    }
}

/// How often graftd looks for dead peers itself.
const DEAD_NODE_SWEEP: Duration = Duration::from_secs(1);

/// The frame size graftd prepares for: the warm-up size, or KITTI's without one.
pub fn warm_up_or_kitti(size: [u32; 2]) -> [u32; 2] {
    match size {
        [0, _] | [_, 0] => [1242, 375],
        size => size,
    }
}

/// Refuses to start when shared memory cannot hold graftd's results at the warm-up size (KITTI
/// size when that is 0x0); warns when it cannot hold the producers' frames as well.
fn check_shared_memory(config: &GraftdConfig) -> Result<(), shm::ShmTooSmall> {
    let [w, h] = warm_up_or_kitti(config.engine.warm_up_size);
    // The confidence plane doubles the results when the model has one (checked before the
    // engine loads: a missing segment would be a SIGBUS, not an error).
    let confidence = config.engine.confidence != graft_engine::ConfidenceMode::Off
        && config.engine.model_dir.join(graft_engine::engine::confidence::FILE_NAME).exists();
    let plan = shm::ShmPlan::new(w, h, config.limits.max_points, if confidence { 2 } else { 1 });
    let mount = std::path::Path::new(shm::SHM_MOUNT);
    match shm::check(plan, shm::free_bytes(mount), mount, w, h)? {
        shm::ShmVerdict::Fits => {}
        shm::ShmVerdict::InputsMayNotFit { free } => tracing::warn!(
            free_mib = free >> 20,
            results_mib = plan.results >> 20,
            inputs_mib = plan.inputs >> 20,
            "shared memory may not hold the producers' frames beside graftd's results"
        ),
        shm::ShmVerdict::Unknown => tracing::debug!("shared memory free space unknown; not checked"),
    }
    Ok(())
}

/// Room for what runs before the network starts: ingest, camera bytes to the network input,
/// projection and the feature-grid start, measured at 2-3 ms together on the developers'
/// 2-vCPU VM (`cargo bench --bench micro`), with room for a machine 2-3x slower.
pub const BEFORE_NETWORK: Duration = Duration::from_millis(6);

/// Degrade by design: when the encoder, one step and the upsampling (and the local match)
/// measured at warm-up do not fit the budget on this machine, say so once, with the numbers
/// and the budget that would fit (the pre-fill alone, flagged, or the network's answer
/// without the local match, is what subscribers will get). Returns whether the network fits
/// (true when nothing was measured).
fn report_network_fit(engine: &Engine, budget_ms: f64) -> bool {
    let budget = Duration::from_secs_f64(budget_ms.max(0.0) / 1e3);
    let Some(fit) = engine.network_fit(budget, BEFORE_NETWORK) else { return true };
    if fit.expected_iterations > 0 {
        tracing::info!(expected_iterations = fit.expected_iterations, "{fit}");
    } else if fit.fits() {
        tracing::warn!(
            budget_that_fits_all_ms = fit.budget_that_fits_all_ms(),
            "the local match does not fit beside the network on this machine: {fit}"
        );
    } else {
        tracing::warn!(
            budget_that_fits_ms = fit.budget_that_fits_ms(),
            "the network does not fit the budget on this machine: {fit}"
        );
    }
    fit.fits()
}
