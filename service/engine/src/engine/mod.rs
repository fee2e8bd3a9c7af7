//! The inference engine: from a stereo pair, a LiDAR scan and the calibration to the best
//! disparity that fits before a deadline.
//!
//! One frame is two calls. [`Engine::load_frame`] copies the images out of shared memory into
//! the padded network inputs, projects the scan and pre-fills the initial disparity — after it
//! the caller may release its input samples. [`Engine::refine`] runs the encoder, then update
//! steps while [`anytime::StopPolicy`] says another one fits, then convex upsampling and the
//! full-resolution local match, into the caller's buffer at the frame's own resolution; when not
//! even the encoder fits, the pre-fill itself is the answer.
//!
//! | module | job |
//! |---|---|
//! | [`image`] | camera bytes → padded planar RGB; initial disparity → feature resolution |
//! | [`model`] | `model.json`: tensor names, shapes, strides of an exported model |
//! | [`network`] | the three ONNX graphs, bound once per frame size, zero allocation per step |
//! | [`lookup`] | RAFT-Stereo's correlation lookup, in Rust |
//! | [`census`] | the fixed census matching term: codes once per frame, lookup per step |
//! | [`local_match`] | the full-resolution census match after upsampling: codes at load, one search per frame |
//! | [`convex`] | RAFT-Stereo's convex upsampling in Rust, from `mask.onnx`'s logits |
//! | [`confidence`] | the per-pixel probability of being within 1 px, from the cues at hand |
//! | [`anytime`] | one bounded step vs. when to stop: the deadline policy and cost estimates |
//! | [`helper`] | a second thread for the Rust pixel stages between the ONNX Runtime runs |
//!
//! Here, beside the modules: the settings ([`EngineConfig`], checked by
//! [`EngineConfig::check`]), the errors ([`EngineError`]), the fit report ([`NetworkFit`]) and
//! the frame orchestration itself ([`Engine`]).

pub mod anytime;
pub mod census;
pub mod confidence;
pub mod convex;
pub mod helper;
pub mod image;
pub mod local_match;
pub mod lookup;
pub mod model;
pub mod network;
pub mod neural;
pub mod stopper;

mod config;
mod error;
mod fit;

pub use config::{ConfidenceMode, EngineConfig, EngineConfigError, NetworkInit};
pub use error::EngineError;
pub use fit::NetworkFit;

use crate::fusion::{FusionStats, XyzChannels};
use crate::prefill::{
    depth_to_disparity, GridPrefill, GridPrefillStats, PrefillConfig, PrefillMethod, PrefillStats, Prefiller,
};
use crate::projection::{ProjectionConfig, ProjectionError, ProjectionStats, Projector, SparseScan};
use crate::runtime::SessionOptions;
use anytime::{CostEstimate, NetworkPlan, RefinementStep, SkipReason, StepEnd, StopReason};
use confidence::{ConfidenceMap, ConfidenceModel, FrameCues};
use graft_schemas::{FrameLayout, Guidance, LidarPoint, StereoCalibration};
use helper::PixelHelper;
use image::Padding;
use local_match::{
    Arbitration, LidarVerdict, LocalMatchMethod, LocalMatchStats, LocalMatcher, RejectionMemory,
};
use model::ModelSpec;
use network::{Bound, Network, NetworkError};
use neural::NeuralPrefill;
use std::sync::Arc;
use std::time::{Duration, Instant};
use stopper::RunEnd;

/// The nearest a neural pre-fill prediction may be, as a disparity (px): beyond RAFT-Stereo's
/// 192 px range, with room.
const NEURAL_MAX_DISPARITY: f32 = 256.0;

/// A sparse guidance map at frame resolution, row-major, `<= 0` = no point.
#[derive(Debug, Clone, Copy)]
pub enum SparseGuidance<'a> {
    /// Disparity in pixels (graft-sim's `sparse_*/`, KITTI 2015 samples).
    Disparity(&'a [f32]),
    /// Depth in metres (KITTI depth completion's `velodyne_raw`).
    Depth(&'a [f32]),
}

impl<'a> SparseGuidance<'a> {
    fn values(self) -> &'a [f32] {
        match self {
            SparseGuidance::Disparity(v) | SparseGuidance::Depth(v) => v,
        }
    }
}

/// What [`Engine::load_frame`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameLoad {
    /// The guidance the frame was loaded with.
    pub guidance: Option<Guidance>,
    /// Projection counters (None without a scan or calibration).
    pub projection: Option<ProjectionStats>,
    /// The full-resolution pre-fill, when it ran at load ([`NetworkInit::FramePrefill`]).
    pub prefill: Option<PrefillStats>,
    /// The feature-grid start, when it ran instead ([`NetworkInit::FeatureGrid`]).
    pub grid: Option<GridPrefillStats>,
    /// What the early-fusion inputs hold (None for late-fusion models or without points).
    pub fusion: Option<FusionStats>,
    /// Converting the camera images into the network inputs.
    pub preprocess: Duration,
    /// Projecting the scan.
    pub projection_time: Duration,
    /// The pre-fill (or the feature-grid start).
    pub prefill_time: Duration,
}

/// One answer of [`Engine::refine_checkpoints`].
pub struct Checkpoint<'a> {
    /// Steps run (0: the pre-fill).
    pub iterations: u32,
    /// The answer at frame resolution.
    pub disparity: &'a [f32],
    /// Its confidence (None without a confidence model).
    pub confidence: Option<&'a [f32]>,
    cues: Option<(&'a ConfidenceMap, FrameCues<'a>)>,
}

impl Checkpoint<'_> {
    /// The confidence features of pixel `(x, y)` (see [`confidence::features`]).
    pub fn confidence_features(&self, x: usize, y: usize) -> Option<[f32; confidence::FEATURES]> {
        let (map, cues) = self.cues.as_ref()?;
        map.features_at(cues, x, y)
    }
}

/// What [`Engine::refine`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Refinement {
    /// Update steps run.
    pub iterations: u32,
    /// Why the loop stopped; `None` when not even the encoder fitted (pre-fill published).
    pub stop: Option<StopReason>,
    /// The encoder's run.
    pub encoder: Duration,
    /// The update steps together.
    pub iterations_time: Duration,
    /// A first step tried where only its likely cost fitted ran long and was stopped: the
    /// pre-fill was published (`StopPolicy::run`).
    pub first_step_stopped: bool,
    /// The upsampling to frame resolution.
    pub upsample: Duration,
    /// The full-resolution census match after upsampling (zero when it is off or no step ran).
    pub local_match: Duration,
    /// What it changed (None when it did not run).
    pub local_match_stats: Option<LocalMatchStats>,
    /// Whether the match rested on this guided frame: the LiDAR check rejected it on the
    /// frames before ([`local_match::RestConfig`]); the network's answer is published.
    pub local_match_rested: bool,
    /// The full-resolution pre-fill run at the end because it was the answer (only with
    /// [`NetworkInit::FeatureGrid`]; zero otherwise).
    pub deferred_prefill: Duration,
    /// Why the network did not run (None when it did, or when it failed).
    pub skipped: Option<SkipReason>,
    /// The confidence's time, when it was written ([`Engine::refine_with`]).
    pub confidence: Option<Duration>,
}

/// The engine, owning every buffer for the current frame size.
pub struct Engine {
    config: EngineConfig,
    guidance: Guidance,
    prefill_config: PrefillConfig,
    network: Network,
    /// The neural pre-fill, loaded when the guidance first asks for it.
    neural: Option<NeuralPrefill>,
    frame: Option<FrameBuffers>,
    /// The rig the frames come from ([`Self::set_calibration`]), and what is made from it.
    rig: Option<Rig>,
    encoder_cost: CostEstimate,
    step_cost: CostEstimate,
    finish_cost: CostEstimate,
    /// The full-resolution local match after upsampling (when configured).
    local_cost: CostEstimate,
    /// The census search's, when it is the semi-global method's fallback.
    census_cost: CostEstimate,
    /// The deferred full-resolution pre-fill, run when it is the answer after all, with the
    /// configured method ...
    fallback_cost: CostEstimate,
    /// ... and with [`QUICK_FALLBACK`], used instead where the configured one would make the
    /// frame late (an encoder that ran long): what
    /// [`StopPolicy::plan_network`](anytime::StopPolicy::plan_network) plans with.
    quick_fallback_cost: CostEstimate,
    /// The costs measured at warm-up (idle), which skipped stages relax back to.
    idle_costs: Option<IdleCosts>,
    /// The second thread of the pixel stages (`pixel_threads = 2`).
    helper: Option<Arc<PixelHelper>>,
    /// The confidence stage (None: the model has none, or the config turns it off) and its
    /// cost, planned like the upsampling's.
    confidence: Option<ConfidenceMap>,
    confidence_cost: CostEstimate,
    /// Whether the frame being refined asked for a confidence (the plan includes it).
    confidence_wanted: bool,
}

/// Each stage's least cost measured at warm-up (its uncontended cost, as an estimate with a
/// 10 % spread): what skipped stages relax back to, and what [`Engine::network_fit`] plans
/// the idle machine with.
#[derive(Debug, Clone, Copy)]
struct IdleCosts {
    encoder: CostEstimate,
    step: CostEstimate,
    finish: CostEstimate,
    local: CostEstimate,
    census: CostEstimate,
}

/// The calibration, and its projector and early-fusion inputs at the frame size (made at
/// the first frame of a size, remade when either changes).
struct Rig {
    calibration: StereoCalibration,
    projector: Option<Projector>,
    /// Early-fusion inputs (models with extra channels).
    xyz: Option<XyzChannels>,
}

/// The pre-fill a frame falls back to when the configured one would make it late (after an
/// encoder that ran long): nearest-neighbour completion, about a third of `fast_nearest`'s
/// cost (the `micro` bench's `ip_basic_300_points` times both), coarser.
pub const QUICK_FALLBACK: PrefillMethod = PrefillMethod::Nearest;

/// The fallback a frame plans with before its encoder runs: the quick pre-fill (`quick`)
/// where the full-resolution one is deferred, nothing where it is ready.
fn fallback_to_plan(deferred: bool, quick: &CostEstimate) -> CostEstimate {
    if deferred {
        *quick
    } else {
        CostEstimate::with_prior(Duration::ZERO)
    }
}

/// The confidence stage's cost as the plan sees it: zero when the frame does not want one.
fn planned_confidence(wanted: bool, cost: &CostEstimate) -> CostEstimate {
    if wanted {
        *cost
    } else {
        CostEstimate::with_prior(Duration::ZERO)
    }
}

/// Where a frame's sparse depth is: the projected scan, or a map given with the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SparseSource {
    /// [`FrameBuffers::scan`] ([`Engine::load_frame`]).
    Scan,
    /// [`FrameBuffers::sparse_depth`] ([`Engine::load_frame_sparse`]).
    Map,
}

impl SparseSource {
    /// The sparse depth this names, from a frame's `scan` and `sparse_depth` (passed as
    /// fields, so the rest of the frame stays borrowable).
    fn depth<'a>(self, scan: &'a SparseScan, sparse_depth: &'a [f32]) -> &'a [f32] {
        match self {
            SparseSource::Scan => scan.depth(),
            SparseSource::Map => sparse_depth,
        }
    }
}

/// Buffers at one frame size.
struct FrameBuffers {
    padding: Padding,
    /// The network's tensors and bindings at this size.
    net: Bound,
    prefiller: Prefiller,
    scan: SparseScan,
    /// Sparse depth given directly ([`Engine::load_frame_sparse`]), the pre-fill's input.
    sparse_depth: Vec<f32>,
    dense_depth: Vec<f32>,
    /// The neural pre-fill's depth and confidence at frame resolution (when it ran).
    neural_depth: Vec<f32>,
    neural_confidence: Vec<f32>,
    /// The t = 0 answer at frame resolution: the pre-filled (or sparse, or zero) disparity;
    /// stale while `deferred` says it is still to be computed.
    prefill_disparity: Vec<f32>,
    /// The feature-grid start ([`NetworkInit::FeatureGrid`]).
    grid: GridPrefill,
    /// The full-resolution pre-fill not run yet: from this sparse depth, with this `f·b`.
    deferred: Option<(SparseSource, f32)>,
    /// The guiding points of a guided frame (where, and `f·b`): the local match's LiDAR check.
    guides: Option<(SparseSource, f32)>,
    padded_scratch: Vec<f32>,
    /// The network's answer before the local match changed it (the confidence's `matched`
    /// cue; sized at the first frame that needs it).
    before_match: Vec<f32>,
    /// [`Engine::refine_checkpoints`]' confidence buffer (evaluation).
    checkpoint_confidence: Vec<f32>,
    /// The full-resolution census match (None when the config turns it off).
    local_match: Option<LocalMatcher>,
    /// The LiDAR check's recent verdicts (reset with the frame size and the rig).
    match_rest: RejectionMemory,
    loaded: bool,
}

impl FrameBuffers {
    /// Upsamples the network's answer into `out` and, with a `local` method (the configured
    /// one or its census fallback), matches it once more at full resolution (the census codes
    /// were computed at load).
    fn finish_into(
        &mut self,
        network: &mut Network,
        out: &mut [f32],
        local: Option<LocalMatchMethod>,
        stop_at: Option<Instant>,
        keep_before: bool,
    ) -> Result<(Duration, Option<(Duration, LocalMatchStats)>), NetworkError> {
        let t = Instant::now();
        network.upsample_into(&mut self.net, &self.padding, out)?;
        let upsample = t.elapsed();
        let (Some(matcher), Some(method)) = (self.local_match.as_mut(), local) else {
            return Ok((upsample, None));
        };
        let t = Instant::now();
        Self::keep_before_match(&mut self.before_match, keep_before, out);
        let mut stats = matcher.refine_until_with(method, out, stop_at);
        stats.lidar = Self::check_match(matcher, self.guides, &self.scan, &self.sparse_depth, out);
        Ok((upsample, Some((t.elapsed(), stats))))
    }

    /// The confidence's cues of `answer`, made after `iterations` steps (0: a pre-fill), with
    /// the local match `matched` or not.
    fn cues<'a>(&'a self, answer: &'a [f32], iterations: u32, matched: bool) -> FrameCues<'a> {
        FrameCues {
            disparity: answer,
            width: self.padding.width,
            height: self.padding.height,
            motion: (iterations > 0).then(|| self.net.motion()),
            padding: self.padding,
            before_match: (matched && self.before_match.len() == answer.len())
                .then_some(&self.before_match[..]),
            textured: self.local_match.as_ref().map(|m| m.textured()),
            codes: self.local_match.as_ref().map(|m| m.codes()),
            iterations,
        }
    }

    /// Copies `out` into `before` when `keep` says the confidence will need it.
    fn keep_before_match(before: &mut Vec<f32>, keep: bool, out: &[f32]) {
        if keep {
            before.resize(out.len(), 0.0);
            before.copy_from_slice(out);
        }
    }

    /// The LiDAR check of the match just made into `out` ([`Arbitration::Lidar`]), from the
    /// frame's guiding points: the projected scan's, or the sparse map's (disparity `f·b / z`).
    /// None for an unguided frame or with the check off.
    fn check_match(
        matcher: &LocalMatcher,
        guides: Option<(SparseSource, f32)>,
        scan: &SparseScan,
        sparse_depth: &[f32],
        out: &mut [f32],
    ) -> Option<LidarVerdict> {
        let (source, fb) = guides.filter(|_| matcher.arbitration() == Arbitration::Lidar)?;
        Some(match source {
            SparseSource::Scan => {
                matcher.arbitrate(out, scan.points().iter().map(|p| (p.pixel as usize, p.disparity)))
            }
            SparseSource::Map => matcher.arbitrate(
                out,
                sparse_depth.iter().enumerate().filter(|(_, &z)| z > 0.0).map(|(i, &z)| (i, fb / z)),
            ),
        })
    }
}

struct Step<'a>(&'a mut Network, &'a mut Bound);

impl RefinementStep for Step<'_> {
    type Error = NetworkError;
    fn step(&mut self, stop_at: Option<Instant>) -> Result<StepEnd, NetworkError> {
        Ok(match self.0.step_until(self.1, stop_at)? {
            (update, RunEnd::Completed) => StepEnd::Done(update),
            (_, RunEnd::Stopped) => StepEnd::Stopped,
        })
    }
}

impl Engine {
    /// Loads the model and checks the config.
    pub fn new(mut config: EngineConfig) -> Result<Self, EngineError> {
        config.check()?;
        let spec = ModelSpec::load(&config.model_dir).map_err(NetworkError::from)?;
        // The cap is the model's unless the config sets one: each model's curve differs.
        config.policy.max_iters.get_or_insert(spec.anytime.max_iters);
        let mut network = Network::load(spec, SessionOptions { intra_threads: config.intra_threads })?;
        let helper = match config.pixel_threads {
            2 => Some(Arc::new(PixelHelper::spawn()?)),
            _ => None,
        };
        network.set_pixel_helper(helper.clone());
        let ms = |v: f64| Duration::from_secs_f64(v.max(0.0) / 1e3);
        let guidance = config.guidance;
        // Neural guidance needs the pre-fill; an early-fusion model uses it for its top-K
        // points when it is there (and the LiDAR points alone when not).
        let neural = match guidance {
            Guidance::Neural => Some(Self::load_neural(&config)?),
            _ if network.spec().input.extra_channels > 0
                && config.prefill_model.join("prefill.json").exists() =>
            {
                Some(Self::load_neural(&config)?)
            }
            _ => None,
        };
        let confidence = match config.confidence {
            ConfidenceMode::Off => None,
            mode => match ConfidenceModel::load(&config.model_dir)? {
                Some(model) => Some(ConfidenceMap::new(model)),
                None if mode == ConfidenceMode::On => {
                    return Err(EngineError::NoConfidenceModel { dir: config.model_dir.clone() })
                }
                None => None,
            },
        };
        Ok(Self {
            guidance,
            neural,
            confidence,
            confidence_cost: CostEstimate::with_prior(ms(1.0)),
            confidence_wanted: false,
            prefill_config: PrefillConfig { method: config.prefill, ..Default::default() },
            encoder_cost: CostEstimate::with_prior(ms(config.encoder_prior_ms)),
            step_cost: CostEstimate::with_prior(ms(config.step_prior_ms)),
            finish_cost: CostEstimate::with_prior(ms(config.finish_prior_ms)),
            local_cost: CostEstimate::with_prior(ms(config.local_match_prior_ms)),
            census_cost: CostEstimate::with_prior(ms(config.local_match_prior_ms)),
            // measured at warm-up (a synthetic scan), then on every frame that runs it
            fallback_cost: CostEstimate::with_prior(ms(config.finish_prior_ms)),
            quick_fallback_cost: CostEstimate::with_prior(ms(config.finish_prior_ms)),
            idle_costs: None,
            helper,
            network,
            frame: None,
            rig: None,
            config,
        })
    }

    /// The loaded model's `model.json`.
    pub fn spec(&self) -> &ModelSpec {
        self.network.spec()
    }

    /// The settings the engine runs with.
    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// The guidance this engine is configured for (what graftd passes to [`Self::load_frame`]).
    pub fn guidance(&self) -> Guidance {
        self.guidance
    }

    /// Whether the network fits a `budget` on this machine, from the costs measured at
    /// warm-up (idle), leaving `before_network` for what runs before it (ingest, camera
    /// input, projection, the network's start). None before a warm-up.
    pub fn network_fit(&self, budget: Duration, before_network: Duration) -> Option<NetworkFit> {
        let IdleCosts { encoder: e, step: s, finish: f, local, .. } = self.idle_costs.as_ref()?;
        let policy = &self.config.policy;
        let deferred =
            self.guidance == Guidance::IpBasic && self.config.network_init == NetworkInit::FeatureGrid;
        let fallback = &fallback_to_plan(deferred, &self.quick_fallback_cost);
        // What the runtime planner needs (StopPolicy::plan_network) and the idle iterations
        // it leaves, with the local match planned in or not.
        let plan = |local_match: Option<&CostEstimate>| {
            let planned = policy.network_needs(e, s, f, local_match, fallback);
            let needed = planned + before_network;
            // Steps beyond the first that the rest of the budget pays for at their mean cost.
            let left = budget.saturating_sub(needed).as_secs_f64();
            let more =
                if s.mean() > Duration::ZERO { (left / s.mean().as_secs_f64()).floor() as u32 } else { 0 };
            (planned, if needed <= budget { (1 + more).min(policy.max_iters().max(1)) } else { 0 })
        };
        let with_local = self.local_match_on().then(|| f.then(local));
        let (planned, expected_iterations) = plan(self.local_match_on().then_some(local));
        Some(NetworkFit {
            encoder: e.mean(),
            step: s.mean(),
            upsample: f.mean(),
            local_match: with_local.map(|_| local.mean()),
            planned,
            before_network,
            budget,
            expected_iterations,
            without_local_match: with_local.map(|_| plan(None)),
        })
    }

    /// Loads one frame: images into the network inputs, scan projected and pre-filled into the
    /// initial disparity with `guidance` (graftd passes [`Self::guidance`], the configured one;
    /// evaluation sweeps all). After this returns, the inputs are no longer referenced.
    pub fn load_frame(
        &mut self,
        left: (&FrameLayout, &[u8]),
        right: (&FrameLayout, &[u8]),
        lidar: Option<&[LidarPoint]>,
        guidance: Guidance,
    ) -> Result<FrameLoad, EngineError> {
        self.ensure_neural_for(guidance)?;
        let (width, height, preprocess) = self.load_images(left, right)?;
        let mut load = FrameLoad { preprocess, ..Default::default() };

        // Project the scan (when there is one and a rig to project it with).
        let t = Instant::now();
        self.ensure_rig_for(width, height)?;
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        let projector = self.rig.as_ref().and_then(|r| r.projector.as_ref());
        let projected = match (lidar, projector) {
            (Some(points), Some(projector)) => Some(projector.project(points, &mut frame.scan)?),
            _ => None,
        };
        load.projection = projected;
        load.projection_time = t.elapsed();

        // Without a single usable point the configured guidance has nothing to guide with.
        let guidance = if projected.is_some_and(|p| p.kept > 0) { guidance } else { Guidance::None };
        let fb = projector.map_or(0.0, |p| p.focal_baseline()) as f32;
        self.finish_load(guidance, SparseSource::Scan, fb, &mut load)?;
        Ok(load)
    }

    /// The rig the next frames come from (graftd: at start and whenever a new calibration is
    /// accepted; evaluation: per frame); None forgets it (frames then load without guidance).
    /// Checked here, so a degenerate calibration is refused before any frame needs it; the
    /// projector is made at the next frame's size.
    pub fn set_calibration(&mut self, calibration: Option<&StereoCalibration>) -> Result<(), EngineError> {
        match calibration {
            None => self.rig = None,
            Some(c) if self.rig.as_ref().is_some_and(|r| &r.calibration == c) => {}
            Some(c) => {
                c.check().map_err(ProjectionError::from)?;
                self.rig = Some(Rig { calibration: c.clone(), projector: None, xyz: None });
                // Another rig: what the check said about the last one's scenes does not hold.
                if let Some(frame) = self.frame.as_mut() {
                    frame.match_rest = RejectionMemory::default();
                }
            }
        }
        Ok(())
    }

    /// Makes the projector (and the early-fusion channels) of the rig for this frame size,
    /// unless they exist already.
    fn ensure_rig_for(&mut self, width: usize, height: usize) -> Result<(), EngineError> {
        let Some(rig) = self.rig.as_mut() else { return Ok(()) };
        if rig.projector.as_ref().is_none_or(|p| p.width() != width || p.height() != height) {
            let c = &rig.calibration;
            let config = ProjectionConfig { max_depth_m: self.config.max_depth_m, ..Default::default() };
            rig.projector = Some(Projector::new(c, width, height, config)?);
            rig.xyz = match self.network.spec().input.extra_channels {
                0 => None,
                _ => Some(XyzChannels::new(c, width, height)?),
            };
        }
        Ok(())
    }

    /// Loads one frame whose guidance is a sparse map at frame resolution instead of a scan
    /// (evaluation sets: graft-sim's `sparse_*/`, KITTI depth completion's `velodyne_raw`),
    /// through the same pre-fill as [`Self::load_frame`]. `focal_baseline` is `f·b` (px·m);
    /// values `<= 0` mean "no point". An early-fusion model also needs the rig
    /// ([`Self::set_calibration`]; its XYZ inputs stay zero without it).
    pub fn load_frame_sparse(
        &mut self,
        left: (&FrameLayout, &[u8]),
        right: (&FrameLayout, &[u8]),
        sparse: SparseGuidance<'_>,
        focal_baseline: f32,
        guidance: Guidance,
    ) -> Result<FrameLoad, EngineError> {
        self.ensure_neural_for(guidance)?;
        let (width, height, preprocess) = self.load_images(left, right)?;
        self.ensure_rig_for(width, height)?;
        let mut load = FrameLoad { preprocess, ..Default::default() };
        let values = sparse.values();
        if values.len() != width * height {
            return Err(EngineError::SparseSize { found: values.len(), width, height });
        }
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        // Both forms, as the projection gives them: depth for IP-Basic, and disparity for
        // naive, written straight into the t = 0 answer (finish_load replaces it otherwise).
        let fb = focal_baseline;
        let (depth, disparity) = (&mut frame.sparse_depth, &mut frame.prefill_disparity);
        let mut points = 0;
        for ((z, d), &v) in depth.iter_mut().zip(disparity.iter_mut()).zip(values) {
            (*z, *d) = if v > 0.0 {
                points += 1;
                match sparse {
                    SparseGuidance::Disparity(_) => (fb / v, v),
                    SparseGuidance::Depth(_) => (v, fb / v),
                }
            } else {
                (0.0, 0.0)
            };
        }
        let guidance = if points > 0 { guidance } else { Guidance::None };
        self.finish_load(guidance, SparseSource::Map, fb, &mut load)?;
        Ok(load)
    }

    /// Checks sizes, allocates for them and copies both images into the padded network inputs.
    fn load_images(
        &mut self,
        left: (&FrameLayout, &[u8]),
        right: (&FrameLayout, &[u8]),
    ) -> Result<(usize, usize, Duration), EngineError> {
        let (ll, rl) = (left.0, right.0);
        if (ll.width, ll.height) != (rl.width, rl.height) {
            return Err(EngineError::SizeMismatch {
                left_width: ll.width,
                left_height: ll.height,
                right_width: rl.width,
                right_height: rl.height,
            });
        }
        let (width, height) = (ll.width as usize, ll.height as usize);
        let start = Instant::now();
        self.ensure_size(width, height)?;
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        let pooled = self.network.spec().images_pooled_by() > 1;
        for (name, (layout, pixels)) in [("left", left), ("right", right)] {
            let input = frame.net.image_input(name).ok_or_else(|| {
                NetworkError::Spec(model::ModelSpecError::Inconsistent(format!(
                    "encoder has no `{name}` input"
                )))
            })?;
            // (On one thread: split over the pixel helper, it measured no faster.)
            if pooled {
                image::camera_to_planar_rgb_pooled(layout, pixels, &frame.padding, input);
            } else {
                image::camera_to_planar_rgb(layout, pixels, &frame.padding, input);
            }
        }
        if let Some(neural) = self.neural.as_mut() {
            // The neural pre-fill takes the full-resolution left image, whoever pools the
            // encoder's (prepared for this size by ensure_size).
            image::camera_to_planar_rgb(left.0, left.1, &frame.padding, neural.inputs_mut()?.0);
        }
        if let Some(matcher) = frame.local_match.as_mut() {
            matcher.load_images(left, right);
        }
        Ok((width, height, start.elapsed()))
    }

    /// The initial disparity at frame resolution (the t = 0 answer) and at feature resolution
    /// (the loop's start), from the projected scan, or (`SparseSource::Map`) from the sparse
    /// maps already in `sparse_depth` and `prefill_disparity` (naive).
    fn finish_load(
        &mut self,
        guidance: Guidance,
        source: SparseSource,
        focal_baseline: f32,
        load: &mut FrameLoad,
    ) -> Result<(), EngineError> {
        let t = Instant::now();
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        frame.deferred = None;
        frame.guides = (guidance != Guidance::None).then_some((source, focal_baseline));
        let feature_grid =
            guidance == Guidance::IpBasic && self.config.network_init == NetworkInit::FeatureGrid;
        match guidance {
            Guidance::IpBasic if feature_grid => frame.deferred = Some((source, focal_baseline)),
            Guidance::None => frame.prefill_disparity.fill(0.0),
            Guidance::Neural => {
                // ensure_neural_for loaded it, or the config asked for it at start.
                let neural = self
                    .neural
                    .as_mut()
                    .ok_or_else(|| EngineError::NoNeuralPrefill { dir: self.config.prefill_model.clone() })?;
                let max_depth = self.config.max_depth_m as f32;
                run_neural(neural, frame, source, focal_baseline, max_depth)?;
                depth_to_disparity(&frame.neural_depth, focal_baseline, &mut frame.prefill_disparity);
            }
            Guidance::Naive => {
                if source == SparseSource::Scan {
                    frame.scan.write_disparity(&mut frame.prefill_disparity);
                }
            }
            Guidance::IpBasic => {
                let depth = source.depth(&frame.scan, &frame.sparse_depth);
                load.prefill =
                    Some(frame.prefiller.prefill(&self.prefill_config, depth, &mut frame.dense_depth)?);
                depth_to_disparity(&frame.dense_depth, focal_baseline, &mut frame.prefill_disparity);
            }
        }
        load.guidance = Some(guidance);
        if self.network.spec().input.extra_channels > 0 {
            // The XYZ inputs take the neural pre-fill's top-K whatever the initial disparity
            // is (as the model was trained): run it if the guidance did not.
            if let (Some(neural), false) =
                (self.neural.as_mut(), matches!(guidance, Guidance::Neural | Guidance::None))
            {
                let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
                let max_depth = self.config.max_depth_m as f32;
                run_neural(neural, frame, source, focal_baseline, max_depth)?;
            }
            load.fusion = self.write_xyz(guidance, source)?;
        }
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        // ... and at feature resolution, as the loop's starting point.
        if feature_grid {
            let (left, top) = (frame.padding.left, frame.padding.top);
            frame.grid.clear();
            if source == SparseSource::Scan {
                let width = frame.padding.width;
                for p in frame.scan.points() {
                    let pixel = p.pixel as usize;
                    frame.grid.add(pixel % width + left, pixel / width + top, p.depth);
                }
            } else {
                frame.grid.add_map(&frame.sparse_depth, frame.padding.width, left, top);
            }
            load.grid = Some(frame.grid.finish(focal_baseline, frame.net.disparity_mut()));
        } else {
            frame.padding.pad_plane(&frame.prefill_disparity, &mut frame.padded_scratch);
            let block = self.network.spec().network.feature_stride;
            image::init_disparity_to_features(
                &frame.padded_scratch,
                frame.padding.padded_width(),
                frame.padding.padded_height(),
                block,
                frame.net.disparity_mut(),
            );
        }
        load.prefill_time = t.elapsed();
        frame.loaded = true;
        Ok(())
    }

    /// Early fusion: the XYZ inputs of both images from the frame's LiDAR points and, with a
    /// neural pre-fill loaded, its `top_k` most confident other pixels (zeros without a rig,
    /// without points, or with `none` guidance, as in training).
    fn write_xyz(
        &mut self,
        guidance: Guidance,
        source: SparseSource,
    ) -> Result<Option<FusionStats>, EngineError> {
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        let xyz = self.rig.as_mut().and_then(|r| r.xyz.as_mut()).filter(|x| x.width() == frame.padding.width);
        let stats = match xyz {
            Some(xyz) if guidance != Guidance::None => {
                let sparse = source.depth(&frame.scan, &frame.sparse_depth);
                xyz.clear();
                xyz.add_sparse_depth(sparse)?;
                if self.neural.is_some() {
                    xyz.add_top_k(&frame.neural_depth, &frame.neural_confidence, sparse, self.config.top_k)?;
                }
                Some(xyz.stats())
            }
            _ => None,
        };
        let plane = frame.padding.width * frame.padding.height;
        let padded = frame.padding.padded_width() * frame.padding.padded_height();
        for name in ["left_xyz", "right_xyz"] {
            let input = frame.net.image_input(name).ok_or_else(|| {
                NetworkError::Spec(model::ModelSpecError::Inconsistent(format!(
                    "the model has extra input channels but no `{name}` input"
                )))
            })?;
            match (stats, self.rig.as_ref().and_then(|r| r.xyz.as_ref())) {
                (Some(_), Some(xyz)) => {
                    let source = if name == "left_xyz" { xyz.left() } else { xyz.right() };
                    for c in 0..3 {
                        frame.padding.pad_plane_with_zeros(
                            &source[c * plane..(c + 1) * plane],
                            &mut input[c * padded..(c + 1) * padded],
                        );
                    }
                }
                _ => input.fill(0.0),
            }
        }
        Ok(stats)
    }

    /// Refines the loaded frame until `deadline` allows no more and writes the answer at
    /// frame resolution (disparity in px, 0 = invalid) into `out`, the caller's buffer:
    /// graftd hands it the loaned result sample, so nothing is copied after. Whatever
    /// happens, `out` then holds this frame's answer: the refined disparity, or the
    /// pre-fill when no step fitted (with the local match when that still fits) or the
    /// network failed (the error is still returned).
    pub fn refine(&mut self, deadline: Instant, out: &mut [f32]) -> Result<Refinement, EngineError> {
        self.refine_with(deadline, out, None)
    }

    /// [`Self::refine`], and the answer's confidence ([`confidence`]) into `confidence`
    /// (frame size) when it is given: planned with the answer's last stages, it never changes
    /// the disparity. Without a confidence model (see [`EngineConfig::confidence`]) it is
    /// filled with 0 and [`Refinement::confidence`] is `None`.
    pub fn refine_with(
        &mut self,
        deadline: Instant,
        out: &mut [f32],
        confidence: Option<&mut [f32]>,
    ) -> Result<Refinement, EngineError> {
        let frame = self.frame.as_mut().filter(|f| f.loaded).ok_or(EngineError::NoFrame)?;
        let (width, height) = (frame.padding.width, frame.padding.height);
        if out.len() != width * height {
            return Err(EngineError::OutputSize { found: out.len(), width, height });
        }
        if let Some(c) = confidence.as_deref() {
            if c.len() != width * height {
                return Err(EngineError::OutputSize { found: c.len(), width, height });
            }
        }
        frame.loaded = false;
        self.confidence_wanted = confidence.is_some() && self.confidence.is_some();
        let result = self.refine_answer(deadline, out);
        if let Some(c) = confidence {
            match &result {
                Ok(report) => {
                    let mut report = *report;
                    report.confidence = self.write_confidence(&report, out, c);
                    return Ok(report);
                }
                Err(_) => c.fill(0.0),
            }
        }
        result
    }

    /// The confidence of the answer `report` describes, into `out`; its time (None without a
    /// confidence model: `out` is zeroed).
    fn write_confidence(&mut self, report: &Refinement, answer: &[f32], out: &mut [f32]) -> Option<Duration> {
        let (Some(map), Some(frame)) = (self.confidence.as_mut(), self.frame.as_ref()) else {
            out.fill(0.0);
            return None;
        };
        let t = Instant::now();
        let cues = frame.cues(answer, report.iterations, report.local_match_stats.is_some());
        map.compute_on(&cues, out, self.helper.as_deref());
        let time = t.elapsed();
        self.confidence_cost.observe(time);
        Some(time)
    }

    /// [`Self::refine_with`]'s answer.
    fn refine_answer(&mut self, deadline: Instant, out: &mut [f32]) -> Result<Refinement, EngineError> {
        let result = self.refine_into(deadline, out);
        if matches!(&result, Ok(r) if r.iterations > 0) {
            return result;
        }
        // The pre-fill is the answer: compute it now if it was deferred, with the configured
        // method where that fits, else the quick one (planned before the encoder ran).
        let t = Instant::now();
        let quick = !self.config.policy.fits(t, deadline, &[&self.fallback_cost]);
        let config = if quick { self.quick_prefill_config() } else { self.prefill_config };
        match self.settle_prefill_with(&config) {
            Ok(true) if quick => self.quick_fallback_cost.observe(t.elapsed()),
            Ok(true) => self.fallback_cost.observe(t.elapsed()),
            Ok(false) => {}
            Err(e) => {
                out.fill(0.0); // 0 = no disparity: nothing stale goes out
                return Err(e);
            }
        }
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        out.copy_from_slice(&frame.prefill_disparity);
        let mut report = Refinement { deferred_prefill: t.elapsed(), ..result? };
        // The network did not fit; the local match may still (it is a fraction of its cost):
        // the published pre-fill then gets the same full-resolution correction.
        let (method, fallback) = local_methods(self.config.local_match.method);
        let now = Instant::now();
        let policy = &self.config.policy;
        let confidence = planned_confidence(self.confidence_wanted, &self.confidence_cost);
        let method = method
            .filter(|_| policy.fits(now, deadline, &[&self.local_cost, &confidence]))
            .or_else(|| fallback.filter(|_| policy.fits(now, deadline, &[&self.census_cost, &confidence])));
        if let (Some(matcher), Some(method)) = (frame.local_match.as_mut(), method) {
            let t = Instant::now();
            FrameBuffers::keep_before_match(&mut frame.before_match, self.confidence_wanted, out);
            // No LiDAR check here: the pre-fill holds the guiding points themselves, so it
            // would always win it.
            let stats = matcher.refine_until_with(method, out, deadline.checked_sub(policy.reserve()));
            report.local_match_stats = Some(stats);
            report.local_match_rested = false;
            report.local_match = t.elapsed();
            if stats.complete {
                self.observe_local(method, report.local_match);
            }
        }
        Ok(report)
    }

    /// The configured pre-fill with [`QUICK_FALLBACK`]'s method.
    fn quick_prefill_config(&self) -> PrefillConfig {
        PrefillConfig { method: QUICK_FALLBACK, ..self.prefill_config }
    }

    /// Runs the deferred full-resolution pre-fill of the loaded frame, if any, into
    /// `prefill_disparity`; says whether there was one.
    fn settle_prefill(&mut self) -> Result<bool, EngineError> {
        let config = self.prefill_config;
        self.settle_prefill_with(&config)
    }

    /// [`Self::settle_prefill`] with `config`'s method.
    fn settle_prefill_with(&mut self, config: &PrefillConfig) -> Result<bool, EngineError> {
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        let Some((source, focal_baseline)) = frame.deferred.take() else { return Ok(false) };
        let depth = source.depth(&frame.scan, &frame.sparse_depth);
        frame.prefiller.prefill(config, depth, &mut frame.dense_depth)?;
        depth_to_disparity(&frame.dense_depth, focal_baseline, &mut frame.prefill_disparity);
        Ok(true)
    }

    /// [`Self::refine`]'s loop; writes `out` only when a step ran and upsampling succeeded.
    fn refine_into(&mut self, deadline: Instant, out: &mut [f32]) -> Result<Refinement, EngineError> {
        let local_match = self.config.local_match;
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        let mut report = Refinement::default();
        let start = Instant::now();
        // A match the LiDAR check keeps rejecting rests on guided frames: the network's answer
        // would be published anyway, and the match's time goes to its steps.
        let judged = frame.guides.is_some() && local_match.arbitration == Arbitration::Lidar;
        report.local_match_rested = local_match.method != LocalMatchMethod::Off
            && judged
            && frame.match_rest.rest_next(&local_match.rest);
        let local_on = local_match.method != LocalMatchMethod::Off && !report.local_match_rested;
        // The network runs only where even a slow encoder leaves time to publish the pre-fill
        // instead, and one step and the upsampling likely fit after it; the local match is
        // planned in when it fits too (StopPolicy::plan_network). Skipped stages relax to
        // their idle cost.
        // The answer's last stages: the upsampling, and the confidence when it is wanted.
        let finish_cost =
            self.finish_cost.then(&planned_confidence(self.confidence_wanted, &self.confidence_cost));
        let policy = &self.config.policy;
        let fallback = &fallback_to_plan(frame.deferred.is_some(), &self.quick_fallback_cost);
        let plan = policy.plan_network(
            start,
            deadline,
            &self.encoder_cost,
            &self.step_cost,
            &finish_cost,
            local_on.then_some(&self.local_cost),
            fallback,
        );
        let relax = policy.relax_rate;
        let (method, fallback_method) =
            if local_on { local_methods(local_match.method) } else { (None, None) };
        let local = match plan {
            NetworkPlan::Run { local_match: true } => method,
            // The configured match does not fit: its census fallback may (a semi-global one).
            NetworkPlan::Run { local_match: false } => fallback_method.filter(|_| {
                let with_census = finish_cost.then(&self.census_cost);
                policy.fits(start, deadline, &[&self.encoder_cost, &self.step_cost, &with_census])
            }),
            NetworkPlan::Skip(reason) => {
                tracing::debug!(
                    left_ms = deadline.saturating_duration_since(start).as_secs_f64() * 1e3,
                    encoder_ms = self.encoder_cost.mean().as_secs_f64() * 1e3,
                    step_ms = self.step_cost.mean().as_secs_f64() * 1e3,
                    upsample_ms = self.finish_cost.mean().as_secs_f64() * 1e3,
                    fallback_ms = fallback.mean().as_secs_f64() * 1e3,
                    "network skipped: {reason}"
                );
                if let Some(idle) = &self.idle_costs {
                    self.encoder_cost.relax_towards(&idle.encoder, relax);
                    self.finish_cost.relax_towards(&idle.finish, relax);
                    self.local_cost.relax_towards(&idle.local, relax);
                    self.census_cost.relax_towards(&idle.census, relax);
                }
                report.skipped = Some(reason);
                return Ok(report);
            }
        };
        if local_on && local != method {
            tracing::debug!(
                local_match_ms = self.local_cost.mean().as_secs_f64() * 1e3,
                census_fallback = local.is_some(),
                "local match skipped: it does not fit beside the encoder, one step and upsampling"
            );
            if let Some(idle) = &self.idle_costs {
                self.local_cost.relax_towards(&idle.local, relax);
                if local.is_none() {
                    self.census_cost.relax_towards(&idle.census, relax);
                }
            }
        }
        let local_cost =
            |m: LocalMatchMethod| if Some(m) == method { &self.local_cost } else { &self.census_cost };
        // A stall beyond the plan's margin: the encoder is stopped where the fallback still
        // makes the deadline (a frame late by a whole encoder run otherwise).
        let stop_at = policy.latest_start(deadline, &[fallback]);
        let end = self.network.encode_until(&mut frame.net, stop_at.or(Some(start)))?;
        report.encoder = start.elapsed();
        self.encoder_cost.observe(report.encoder);
        if end == RunEnd::Stopped {
            tracing::warn!(
                encoder_ms = report.encoder.as_secs_f64() * 1e3,
                planned_ms = self.encoder_cost.mean().as_secs_f64() * 1e3,
                "network skipped: {}",
                SkipReason::EncoderStopped
            );
            report.skipped = Some(SkipReason::EncoderStopped);
            return Ok(report);
        }

        // A hiccup of the machine (a preempted ONNX Runtime thread: up to a scheduler slice on
        // a loaded machine) can hit whichever stage runs last; the step decisions already
        // plan for the step's and the upsampling's recent worst, add the encoder's.
        let finish = match local {
            Some(m) => finish_cost.then(local_cost(m)),
            None => finish_cost,
        };
        let finish = finish.with_excess_at_least(self.encoder_cost.excess());
        let run = self.config.policy.run(
            &mut Step(&mut self.network, &mut frame.net),
            deadline,
            &mut self.step_cost,
            &finish,
            fallback,
        )?;
        report.first_step_stopped = run.first_step_stopped;
        report.iterations = run.iterations;
        report.stop = Some(run.stop);
        report.iterations_time = run.steps_time;
        if run.iterations == 0 {
            if let Some(idle) = &self.idle_costs {
                self.step_cost.relax_towards(&idle.step, relax);
                self.finish_cost.relax_towards(&idle.finish, relax);
            }
            return Ok(report);
        }
        // Steps that ran long can leave no room for the planned match: its census fallback
        // then, if that fits.
        let policy = &self.config.policy;
        let local = match local {
            Some(m)
                if Some(m) != fallback_method
                    && !policy.fits(Instant::now(), deadline, &[&finish_cost.then(local_cost(m))]) =>
            {
                fallback_method.filter(|_| {
                    policy.fits(Instant::now(), deadline, &[&finish_cost.then(&self.census_cost)])
                })
            }
            other => other,
        };
        // The local match stops at the deadline less the reserve (a hiccup before it would
        // otherwise make the frame late): the rows it did not reach keep the network's answer.
        let stop_at = deadline.checked_sub(self.config.policy.reserve());
        let keep = self.confidence_wanted;
        let (upsample, matched) = frame.finish_into(&mut self.network, out, local, stop_at, keep)?;
        report.upsample = upsample;
        self.finish_cost.observe(upsample);
        if let Some((time, stats)) = matched {
            (report.local_match, report.local_match_stats) = (time, Some(stats));
            if let Some(verdict) = stats.lidar {
                frame.match_rest.record(verdict);
            }
            if stats.complete {
                self.observe_local(stats.method, time);
            }
        }
        Ok(report)
    }

    /// Whether the config turns the full-resolution local match on.
    pub fn local_match_on(&self) -> bool {
        self.config.local_match.method != LocalMatchMethod::Off
    }

    /// The configured local match (None: off) and its cheaper fallback (`census`, for the
    /// semi-global method).
    fn local_methods(&self) -> (Option<LocalMatchMethod>, Option<LocalMatchMethod>) {
        local_methods(self.config.local_match.method)
    }

    /// Learns a local match's time: the configured method's estimate, or its fallback's.
    fn observe_local(&mut self, method: LocalMatchMethod, time: Duration) {
        match self.local_methods() {
            (_, Some(fallback)) if method == fallback => self.census_cost.observe(time),
            _ => self.local_cost.observe(time),
        }
    }

    /// Refines the loaded frame for exactly `max(checkpoints)` iterations, ignoring the
    /// deadline policy, and hands the answer at frame resolution to `report(t, disparity)`
    /// after each step count `t` in `checkpoints` (`t = 0`: the pre-fill, without running the
    /// network). One encoder run serves a whole iteration sweep (evaluation); `out` (frame
    /// size) is the working buffer handed to `report` and holds the last answer after.
    pub fn refine_checkpoints(
        &mut self,
        checkpoints: &[u32],
        out: &mut [f32],
        mut report: impl FnMut(&Checkpoint<'_>),
    ) -> Result<(), EngineError> {
        let (method, _) = self.local_methods();
        let frame = self.frame.as_mut().filter(|f| f.loaded).ok_or(EngineError::NoFrame)?;
        let (width, height) = (frame.padding.width, frame.padding.height);
        if out.len() != width * height {
            return Err(EngineError::OutputSize { found: out.len(), width, height });
        }
        frame.loaded = false;
        let last = checkpoints.iter().copied().max().unwrap_or(0);
        if last == 0 || checkpoints.contains(&0) {
            self.settle_prefill()?;
            let frame = self.frame.as_ref().ok_or(EngineError::NoFrame)?;
            out.copy_from_slice(&frame.prefill_disparity);
            if checkpoints.contains(&0) {
                report(&self.checkpoint(out, 0, false));
            }
        }
        if last == 0 {
            return Ok(());
        }
        let t = Instant::now();
        let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
        self.network.encode(&mut frame.net)?;
        self.encoder_cost.observe(t.elapsed());
        let keep = self.confidence.is_some();
        for i in 1..=last {
            let frame = self.frame.as_mut().ok_or(EngineError::NoFrame)?;
            let t = Instant::now();
            self.network.step(&mut frame.net)?;
            self.step_cost.observe(t.elapsed());
            if checkpoints.contains(&i) {
                let (upsample, matched) = frame.finish_into(&mut self.network, out, method, None, keep)?;
                self.finish_cost.observe(upsample);
                if let Some((time, _)) = matched {
                    self.local_cost.observe(time);
                }
                report(&self.checkpoint(out, i, matched.is_some()));
            }
        }
        Ok(())
    }

    /// A checkpoint of [`Self::refine_checkpoints`], its confidence computed (in the frame's
    /// own buffer) when the engine has a confidence model.
    fn checkpoint<'a>(&'a mut self, answer: &'a [f32], iterations: u32, matched: bool) -> Checkpoint<'a> {
        if let (Some(map), Some(frame)) = (self.confidence.as_mut(), self.frame.as_mut()) {
            let mut out = std::mem::take(&mut frame.checkpoint_confidence);
            out.resize(answer.len(), 0.0);
            map.compute(&frame.cues(answer, iterations, matched), &mut out);
            frame.checkpoint_confidence = out;
        }
        let confidence = match (self.confidence.as_ref(), self.frame.as_ref()) {
            (Some(map), Some(frame)) => Some((map, frame.cues(answer, iterations, matched))),
            _ => None,
        };
        Checkpoint {
            iterations,
            disparity: answer,
            confidence: confidence.as_ref().and(self.frame.as_ref()).map(|f| &f.checkpoint_confidence[..]),
            cues: confidence,
        }
    }

    /// The confidence model in use (None: the engine writes no confidence).
    pub fn confidence_model(&self) -> Option<&ConfidenceModel> {
        self.confidence.as_ref().map(|m| m.model())
    }

    /// Uses `model` for the confidence from the next answer on (evaluation: a fit starts from
    /// zero weights; its features do not depend on them).
    pub fn set_confidence_model(&mut self, model: ConfidenceModel) {
        self.confidence = Some(ConfidenceMap::new(model));
    }

    /// The confidence features of pixel `(x, y)` of the answer [`Self::refine_with`] just
    /// wrote (`answer`, described by `report`): what the map was computed from, for fitting
    /// and for scoring each cue alone. None without a confidence model or where the answer
    /// is invalid.
    pub fn confidence_features(
        &self,
        answer: &[f32],
        report: &Refinement,
        x: usize,
        y: usize,
    ) -> Option<[f32; confidence::FEATURES]> {
        let (map, frame) = (self.confidence.as_ref()?, self.frame.as_ref()?);
        map.features_at(&frame.cues(answer, report.iterations, report.local_match_stats.is_some()), x, y)
    }

    /// Loads the neural pre-fill the first time a frame asks for neural guidance without the
    /// config having asked for it (evaluation sweeps; that first frame allocates).
    fn ensure_neural_for(&mut self, guidance: Guidance) -> Result<(), EngineError> {
        if guidance == Guidance::Neural && self.neural.is_none() {
            let mut neural = Self::load_neural(&self.config)?;
            if let Some(frame) = &self.frame {
                neural.prepare(frame.padding.padded_height(), frame.padding.padded_width())?;
            }
            self.neural = Some(neural);
        }
        Ok(())
    }

    fn load_neural(config: &EngineConfig) -> Result<NeuralPrefill, EngineError> {
        let dir = &config.prefill_model;
        if !dir.join("prefill.json").exists() {
            return Err(EngineError::NoNeuralPrefill { dir: dir.clone() });
        }
        Ok(NeuralPrefill::load(dir, SessionOptions { intra_threads: config.intra_threads })?)
    }

    /// The neural pre-fill's confidence for the loaded frame (frame resolution; zeros unless
    /// the guidance is neural).
    pub fn neural_confidence(&self) -> &[f32] {
        self.frame.as_ref().map(|f| f.neural_confidence.as_slice()).unwrap_or(&[])
    }

    /// Values of an answer for the loaded frame (`width × height`; 0 before any frame): the
    /// length of the buffer [`Self::refine`] writes.
    pub fn output_len(&self) -> usize {
        self.frame.as_ref().map_or(0, |f| f.prefill_disparity.len())
    }

    /// The pre-filled initial disparity of the loaded frame at frame resolution (t = 0),
    /// computed now if it was deferred.
    pub fn prefill_disparity(&mut self) -> Result<&[f32], EngineError> {
        self.settle_prefill()?;
        Ok(self.frame.as_ref().map(|f| f.prefill_disparity.as_slice()).unwrap_or(&[]))
    }

    /// The network's tensors at the loaded frame's size (tests, benches); None before any.
    pub fn bound_mut(&mut self) -> Option<&mut Bound> {
        self.frame.as_mut().map(|f| &mut f.net)
    }

    /// Allocates and measures everything for `width × height` frames now (see
    /// [`EngineConfig::warm_up_size`]).
    pub fn warm_up_for(&mut self, width: u32, height: u32) -> Result<(), EngineError> {
        if width == 0 || height == 0 {
            return Ok(());
        }
        self.ensure_size(width as usize, height as usize)
    }

    fn ensure_size(&mut self, width: usize, height: usize) -> Result<(), EngineError> {
        if self.frame.as_ref().is_some_and(|f| f.padding.width == width && f.padding.height == height) {
            return Ok(());
        }
        let padding = Padding::new(width, height, self.network.spec().input.pad_multiple);
        self.frame = None; // the old size's buffers go before the new ones are made
        let net = self.network.prepare(padding.padded_height(), padding.padded_width())?;
        if let Some(neural) = &mut self.neural {
            neural.prepare(padding.padded_height(), padding.padded_width())?;
        }
        let n = width * height;
        self.frame = Some(FrameBuffers {
            padding,
            net,
            prefiller: Prefiller::new(width, height)?,
            scan: SparseScan::new(width, height, 4096),
            sparse_depth: vec![0.0; n],
            dense_depth: vec![0.0; n],
            neural_depth: vec![0.0; n],
            neural_confidence: vec![0.0; n],
            before_match: Vec::new(),
            checkpoint_confidence: Vec::new(),
            prefill_disparity: vec![0.0; n],
            grid: GridPrefill::new(
                padding.padded_width(),
                padding.padded_height(),
                self.network.spec().network.feature_stride,
            ),
            deferred: None,
            guides: None,
            padded_scratch: vec![0.0; padding.padded_width() * padding.padded_height()],
            local_match: match self.config.local_match.method {
                LocalMatchMethod::Off => None,
                LocalMatchMethod::Census | LocalMatchMethod::SemiGlobal => Some(
                    LocalMatcher::new(self.config.local_match, width, height)
                        .map_err(EngineConfigError::from)?
                        .with_helper(self.helper.clone()),
                ),
            },
            match_rest: RejectionMemory::default(),
            loaded: false,
        });
        self.warm_up()
    }

    /// Runs the graphs once at the new size on blank inputs, so the first real frame plans
    /// with measured costs (and ONNX Runtime has done its one-time allocations).
    fn warm_up(&mut self) -> Result<(), EngineError> {
        // The t = 0 buffer doubles as the upsampling's output here (the next load rewrites it).
        let mut frame = self.frame.take().ok_or(EngineError::NoFrame)?;
        let measured = self.measure_costs(&mut frame);
        self.frame = Some(frame);
        measured
    }

    fn measure_costs(&mut self, frame: &mut FrameBuffers) -> Result<(), EngineError> {
        // One unmeasured run of each graph pays the one-time costs; the next few give the
        // mean and spread the policy plans the first real frame with. The t = 0 buffer
        // doubles as the output (the next load rewrites it).
        let mut out = std::mem::take(&mut frame.prefill_disparity);
        let measured = self.measure_costs_into(frame, &mut out);
        frame.prefill_disparity = out;
        measured
    }

    fn measure_costs_into(&mut self, frame: &mut FrameBuffers, out: &mut [f32]) -> Result<(), EngineError> {
        let (method, fallback) = self.local_methods();
        self.network.encode(&mut frame.net)?;
        self.network.step(&mut frame.net)?;
        let keep = self.confidence.is_some();
        frame.finish_into(&mut self.network, out, method, None, keep)?;
        let net = &mut frame.net;
        if let Some(neural) = &mut self.neural {
            neural.run()?;
        }
        // The least of each stage's runs is its uncontended cost: what a skipped stage relaxes
        // back to. A warm-up on a busy machine measures means far above it, and relaxing to
        // those would keep a stage that does fit skipped for good.
        let mut least = [Duration::MAX; 5];
        for _ in 0..3 {
            let t = Instant::now();
            self.network.encode(net)?;
            least[0] = least[0].min(t.elapsed());
            self.encoder_cost.observe(t.elapsed());
        }
        for _ in 0..5 {
            let t = Instant::now();
            self.network.step(net)?;
            least[1] = least[1].min(t.elapsed());
            self.step_cost.observe(t.elapsed());
        }
        for _ in 0..3 {
            let (upsample, matched) = frame.finish_into(&mut self.network, out, method, None, keep)?;
            least[2] = least[2].min(upsample);
            self.finish_cost.observe(upsample);
            if let Some((time, _)) = matched {
                least[3] = least[3].min(time);
                self.local_cost.observe(time);
            }
            if fallback.is_some() {
                if let (_, Some((time, _))) =
                    frame.finish_into(&mut self.network, out, fallback, None, keep)?
                {
                    least[4] = least[4].min(time);
                    self.census_cost.observe(time);
                }
            }
        }
        if let Some(map) = &mut self.confidence {
            // Its buffers at this size now (the warm-up's answer as the frame); the loan is
            // the output on real frames.
            let mut confidence = vec![0.0; out.len()];
            for _ in 0..3 {
                let t = Instant::now();
                map.compute(&frame.cues(out, 1, method.is_some()), &mut confidence);
                self.confidence_cost.observe(t.elapsed());
            }
            frame.checkpoint_confidence = confidence;
        }
        frame.net.disparity_mut().fill(0.0);
        // The full-resolution pre-fill a frame falls back to, on a synthetic scan of ~300
        // points (its cost hardly depends on the points): planned before every encoder run.
        let n = frame.sparse_depth.len();
        for (i, d) in frame.sparse_depth.iter_mut().enumerate() {
            *d = if i % (n / 300).max(1) == 0 { 8.0 + (i % 37) as f32 } else { 0.0 };
        }
        let quick = self.quick_prefill_config();
        for (config, cost) in
            [(self.prefill_config, &mut self.fallback_cost), (quick, &mut self.quick_fallback_cost)]
        {
            for _ in 0..3 {
                let t = Instant::now();
                frame.prefiller.prefill(&config, &frame.sparse_depth, &mut frame.dense_depth)?;
                cost.observe(t.elapsed());
            }
        }
        frame.sparse_depth.fill(0.0);
        frame.dense_depth.fill(0.0);
        let baseline = |least: Duration, measured: &CostEstimate| {
            if least == Duration::MAX {
                return *measured;
            }
            let mut b = CostEstimate::with_prior(least);
            b.observe(least);
            b
        };
        self.idle_costs = Some(IdleCosts {
            encoder: baseline(least[0], &self.encoder_cost),
            step: baseline(least[1], &self.step_cost),
            finish: baseline(least[2], &self.finish_cost),
            local: baseline(least[3], &self.local_cost),
            census: baseline(least[4], &self.census_cost),
        });
        tracing::debug!(
            encoder_ms = self.encoder_cost.mean().as_secs_f64() * 1e3,
            step_ms = self.step_cost.mean().as_secs_f64() * 1e3,
            upsample_ms = self.finish_cost.mean().as_secs_f64() * 1e3,
            local_match_ms = self.local_cost.mean().as_secs_f64() * 1e3,
            fallback_prefill_ms = self.fallback_cost.mean().as_secs_f64() * 1e3,
            quick_fallback_ms = self.quick_fallback_cost.mean().as_secs_f64() * 1e3,
            "engine warmed up"
        );
        Ok(())
    }
}

/// The local match `method` runs as (None: off) and its cheaper fallback (`census`, for the
/// semi-global method).
fn local_methods(method: LocalMatchMethod) -> (Option<LocalMatchMethod>, Option<LocalMatchMethod>) {
    match method {
        LocalMatchMethod::Off => (None, None),
        LocalMatchMethod::Census => (Some(LocalMatchMethod::Census), None),
        LocalMatchMethod::SemiGlobal => (Some(LocalMatchMethod::SemiGlobal), Some(LocalMatchMethod::Census)),
    }
}

/// Runs the neural pre-fill on the loaded frame: the left image (converted into its input by
/// `Engine::load_images`) and the sparse depth in, `neural_depth` and `neural_confidence` out at
/// frame resolution. The measured points are better than any prediction of them: they are kept, fully confident
/// (the graph leaves that to the caller, see prefill.json). Predictions stay within what the
/// stereo network can start from: no nearer than a disparity of NEURAL_MAX_DISPARITY px, no
/// farther than the LiDAR range.
fn run_neural(
    neural: &mut NeuralPrefill,
    frame: &mut FrameBuffers,
    source: SparseSource,
    focal_baseline: f32,
    max_depth: f32,
) -> Result<(), EngineError> {
    let depth = source.depth(&frame.scan, &frame.sparse_depth);
    let (_, sparse) = neural.inputs_mut()?;
    frame.padding.pad_plane_with_zeros(depth, sparse);
    let (dense, confidence) = neural.run()?;
    frame.padding.unpad_plane(dense, &mut frame.neural_depth);
    frame.padding.unpad_plane(confidence, &mut frame.neural_confidence);
    let near = focal_baseline / NEURAL_MAX_DISPARITY;
    for ((d, c), &z) in frame.neural_depth.iter_mut().zip(frame.neural_confidence.iter_mut()).zip(depth) {
        if z > crate::prefill::VALID_DEPTH {
            (*d, *c) = (z, 1.0);
        } else {
            *d = d.clamp(near, max_depth.max(near));
        }
    }
    Ok(())
}
