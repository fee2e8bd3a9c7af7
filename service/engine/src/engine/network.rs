//! The network, driven through ONNX Runtime: the encoder once per frame, the update graph
//! once per iteration, the upsampling graph once per published result (or, for models
//! with `mask.onnx`, only the mask head, the convex upsampling being done in Rust:
//! [`super::convex`]).
//!
//! Every tensor is allocated once per frame size and bound once through IoBindings: that is
//! a [`Bound`], the value [`Network::prepare`] returns and every run takes. An iteration then
//! only writes the looked-up correlation taps into a bound input, runs the update binding,
//! and adds the increment to the disparity. Hidden states ping-pong between two buffer sets
//! with one binding each way, so nothing is rebound, copied or allocated per iteration.

use super::census::CensusTerm;
use super::convex::ConvexUpsampler;
use super::helper::PixelHelper;
use super::image::Padding;
use super::lookup::{lookup, CorrLevel};
use super::model::{ModelSpec, ModelSpecError, TensorSpec};
use super::stopper::{RunEnd, RunStopper};
use crate::runtime::{self, RuntimeError, SessionOptions};
use ort::memory::Allocator;
use ort::session::{IoBinding, RunOptions, Session};
use ort::value::Tensor;
use ort::AsPointer;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// Why the network could not run.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    #[error(transparent)]
    /// ONNX Runtime could not be loaded or a session made.
    Runtime(#[from] RuntimeError),
    #[error(transparent)]
    /// The model directory could not be used.
    Spec(#[from] ModelSpecError),
    #[error("ONNX Runtime, {graph} graph")]
    /// A graph's run or binding failed.
    Ort {
        /// Which graph.
        graph: &'static str,
        /// ONNX Runtime's error.
        source: ort::Error,
    },
    #[error("neural pre-fill")]
    /// The neural pre-fill's `prefill.json` could not be used.
    PrefillSpec(#[source] ModelSpecError),
    #[error("frame {height}x{width} is not a multiple of the model's pad multiple {multiple}")]
    /// The frame is not padded to the model's multiple.
    Unpadded {
        /// The frame's height (px).
        height: usize,
        /// The frame's width (px).
        width: usize,
        /// The model's pad multiple.
        multiple: usize,
    },
    #[error("these buffers were bound to the sessions of another network")]
    /// Buffers bound for another network were passed.
    ForeignBinding,
    #[error("{0}: run before its buffers were made (prepare)")]
    /// A graph was run before its buffers were made (the graph is named).
    NotPrepared(&'static str),
}

/// Tells networks apart, so that buffers are only run with the sessions they were bound to.
static NEXT_NETWORK_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn ort_err(graph: &'static str) -> impl Fn(ort::Error) -> NetworkError {
    move |source| NetworkError::Ort { graph, source }
}

/// The sessions of one model.
pub struct Network {
    spec: ModelSpec,
    id: u64,
    encoder: Session,
    update: Session,
    upsample: Session,
    /// The convex-upsampling mask head alone (`mask.onnx`), when the model has it.
    mask: Option<Session>,
    /// Stops an encoder run that passes the time it was given ([`Self::encode_until`]).
    stopper: RunStopper,
    /// Shares the census codes and the convex upsampling (none: this thread does all).
    helper: Option<Arc<PixelHelper>>,
}

/// The loop's disparity at feature resolution and how it moved ([`Bound::motion`]).
#[derive(Debug, Clone, Copy)]
pub struct Motion<'a> {
    /// The disparity now (feature pixels).
    pub current: &'a [f32],
    /// The disparity the loop started from.
    pub start: &'a [f32],
    /// The last update's increment, before its damping ...
    pub last_delta: &'a [f32],
    /// ... and the share of it that was added.
    pub last_scale: f32,
    /// Steps run since the encoder.
    pub steps: u32,
    /// Feature grid columns.
    pub feature_width: usize,
    /// Feature grid rows.
    pub feature_height: usize,
}

/// All tensors and bindings of one [`Network`] for one padded frame size (from
/// [`Network::prepare`]): the network's inputs are written here, its state lives here.
pub struct Bound {
    /// The network whose sessions these bindings belong to.
    network: u64,
    height: usize,
    width: usize,
    feature_height: usize,
    feature_width: usize,
    /// Encoder inputs by name (left, right, optional xyz).
    images: HashMap<String, Tensor<f32>>,
    /// Correlation pyramid, level 0 first, with each level's row length.
    corr: Vec<(Tensor<f32>, usize)>,
    /// Two sets of hidden states, level 0 first; `current` says which holds the latest.
    hidden: [Vec<Tensor<f32>>; 2],
    current: usize,
    /// Steps run since the encoder (the damping's index, [`super::model::Damping`]).
    steps: u32,
    /// Looked-up correlation taps (update input): the pyramid's, then each fine term's.
    taps: Tensor<f32>,
    /// The fixed fine matching terms (codes made at encode, looked up per step).
    census: Vec<CensusTerm>,
    /// Current disparity at feature resolution (update and upsample input).
    disp: Tensor<f32>,
    /// Increment from the last update (update output).
    delta: Tensor<f32>,
    /// The disparity the encoder's run started the loop from, and the share of the last
    /// increment that was added (its damping): the confidence's cues of motion.
    start: Vec<f32>,
    last_scale: f32,
    /// Full-resolution padded disparity (upsample output).
    disp_full: Tensor<f32>,
    encoder_binding: IoBinding,
    /// `update_binding[k]` reads hidden set k and writes set 1-k.
    update_binding: [IoBinding; 2],
    /// `upsample_binding[k]` reads hidden set k.
    upsample_binding: [IoBinding; 2],
    /// The mask head's output, bindings and the Rust upsampler (models with `mask.onnx`).
    mask: Option<MaskBuffers>,
    // Keeps the context tensors alive; they are bound to both update bindings.
    _context: Vec<Tensor<f32>>,
}

/// `mask.onnx`'s output and bindings, and the Rust half of upsampling.
struct MaskBuffers {
    logits: Tensor<f32>,
    /// `binding[k]` reads hidden set k.
    binding: [IoBinding; 2],
    upsampler: ConvexUpsampler,
}

/// Runs a bound graph without ort's output bookkeeping, which allocates on every run.
#[allow(unsafe_code)] // ort's raw RunWithBinding: run with the I/O binding, no allocation
pub(crate) fn run_bound(
    session: &mut Session,
    binding: &IoBinding,
    options: Option<&RunOptions>,
    graph: &'static str,
) -> Result<(), NetworkError> {
    let api = ort::api();
    let options = options.map_or(std::ptr::null(), |o| o.ptr());
    // SAFETY: every pointer comes from a live ort object (or is null: default run options);
    // every bound value outlives the call.
    let status = unsafe { (api.RunWithBinding)(session.ptr_mut(), options, binding.ptr()) };
    if status.0.is_null() {
        return Ok(());
    }
    // SAFETY: a non-null status holds a NUL-terminated message until released.
    let reason = unsafe {
        let message =
            std::ffi::CStr::from_ptr((api.GetErrorMessage)(status.0)).to_string_lossy().into_owned();
        (api.ReleaseStatus)(status.0);
        message
    };
    Err(NetworkError::Ort { graph, source: ort::Error::new(reason) })
}

/// [`run_bound`], stopped by `stopper` once `stop_at` has passed (none: never stopped).
fn run_watched(
    session: &mut Session,
    binding: &IoBinding,
    stopper: &RunStopper,
    stop_at: Option<Instant>,
    graph: &'static str,
) -> Result<RunEnd, NetworkError> {
    let Some(at) = stop_at else {
        return run_bound(session, binding, None, graph).map(|()| RunEnd::Completed);
    };
    stopper.arm(at);
    let run = run_bound(session, binding, Some(stopper.options()), graph);
    match stopper.disarm(run.is_ok()) {
        RunEnd::Stopped => Ok(RunEnd::Stopped),
        RunEnd::Completed => run.map(|()| RunEnd::Completed),
    }
}

impl Network {
    /// Loads the model in `spec.dir`.
    pub fn load(spec: ModelSpec, options: SessionOptions) -> Result<Self, NetworkError> {
        let dir = spec.dir.clone();
        let encoder = runtime::load_session(&spec.graphs.encoder.path(&dir), options)?;
        let update = runtime::load_session(&spec.graphs.update.path(&dir), options)?;
        let upsample = runtime::load_session(&spec.graphs.upsample.path(&dir), options)?;
        let mask = match &spec.graphs.mask {
            Some(graph) => Some(runtime::load_session(&graph.path(&dir), options)?),
            None => None,
        };
        let id = NEXT_NETWORK_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let stopper = RunStopper::new().map_err(ort_err("encoder"))?;
        Ok(Self { spec, id, encoder, update, upsample, mask, stopper, helper: None })
    }

    /// The model's `model.json`.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Allocates and binds every tensor for a padded frame of `height × width` (once per size).
    pub fn prepare(&self, height: usize, width: usize) -> Result<Bound, NetworkError> {
        let multiple = self.spec.input.pad_multiple;
        if height == 0 || width == 0 || !height.is_multiple_of(multiple) || !width.is_multiple_of(multiple) {
            return Err(NetworkError::Unpadded { height, width, multiple });
        }
        let sessions = [&self.encoder, &self.update, &self.upsample];
        Bound::new(&self.spec, self.id, sessions, self.mask.as_ref(), height, width)
    }

    fn check(&self, bound: &Bound) -> Result<(), NetworkError> {
        if bound.network == self.id {
            Ok(())
        } else {
            Err(NetworkError::ForeignBinding)
        }
    }

    /// Shares the census codes' and the convex upsampling's work with `helper`'s thread (none:
    /// this thread does it all).
    pub fn set_pixel_helper(&mut self, helper: Option<Arc<PixelHelper>>) {
        self.helper = helper;
    }

    /// Runs the encoder on `b`'s filled image inputs: correlation pyramid, hidden states,
    /// context (and the census codes of models with a census term).
    pub fn encode(&mut self, b: &mut Bound) -> Result<(), NetworkError> {
        self.encode_until(b, None).map(|_| ())
    }

    /// [`Self::encode`], stopped by a watchdog once `stop_at` has passed (checked between the
    /// graph's nodes). [`RunEnd::Stopped`]: `b`'s network state is not to be used (the next
    /// encode rewrites it).
    pub fn encode_until(&mut self, b: &mut Bound, stop_at: Option<Instant>) -> Result<RunEnd, NetworkError> {
        self.check(b)?;
        if !b.census.is_empty() {
            let (left, right) = (b.images.get("left"), b.images.get("right"));
            let (Some(left), Some(right)) = (left, right) else {
                return Err(ModelSpecError::Inconsistent(
                    "census terms need `left` and `right` inputs".into(),
                )
                .into());
            };
            for term in &mut b.census {
                term.compute_codes(left.extract_tensor().1, right.extract_tensor().1, self.helper.as_deref());
            }
        }
        if run_watched(&mut self.encoder, &b.encoder_binding, &self.stopper, stop_at, "encoder")?
            == RunEnd::Stopped
        {
            return Ok(RunEnd::Stopped);
        }
        b.current = 0;
        b.steps = 0;
        b.start.copy_from_slice(b.disp.extract_tensor().1);
        Ok(RunEnd::Completed)
    }

    /// One refinement: lookup at the current disparity, update graph, `D += s ΔD` (`s`: the
    /// model's damping of this step, 1 without). Returns the mean |s ΔD| in feature pixels.
    pub fn step(&mut self, b: &mut Bound) -> Result<f32, NetworkError> {
        // (without a stop time the run always completes)
        self.step_until(b, None).map(|(update, _)| update)
    }

    /// [`Self::step`], its update graph stopped by the watchdog once `stop_at` has passed
    /// (checked between the graph's nodes; a time already past stops it before it starts).
    /// [`RunEnd::Stopped`]: the step changed nothing (the disparity and the hidden state it
    /// reads are the ones before it; its outputs went to the other buffers) and returns 0.
    pub fn step_until(
        &mut self,
        b: &mut Bound,
        stop_at: Option<Instant>,
    ) -> Result<(f32, RunEnd), NetworkError> {
        self.check(b)?;
        let radius = self.spec.network.corr_radius;
        {
            let levels: [CorrLevel<'_>; 8] = std::array::from_fn(|i| match b.corr.get(i) {
                Some((t, row_len)) => CorrLevel { data: t.extract_tensor().1, row_len: *row_len },
                None => CorrLevel { data: &[], row_len: 0 },
            });
            let levels = &levels[..b.corr.len()];
            let disp = b.disp.extract_tensor().1;
            let (hc, wc) = (b.feature_height, b.feature_width);
            let taps = b.taps.extract_tensor_mut().1;
            let (pyramid, mut fine) = taps.split_at_mut(levels.len() * (2 * radius + 1) * hc * wc);
            lookup(levels, radius, disp, hc, wc, pyramid);
            // (On one thread: split over the pixel helper, these ~1 ms of lookups measured no
            // faster end to end.)
            for term in &b.census {
                let (this, rest) = fine.split_at_mut(term.channels() * hc * wc);
                term.lookup(disp, hc, wc, this);
                fine = rest;
            }
        }
        let binding = &b.update_binding[b.current];
        if run_watched(&mut self.update, binding, &self.stopper, stop_at, "update")? == RunEnd::Stopped {
            return Ok((0.0, RunEnd::Stopped));
        }
        let scale = self.spec.anytime.damping.map_or(1.0, |d| d.scale(b.steps));
        b.steps = b.steps.saturating_add(1);
        b.last_scale = scale;
        if scale < 1.0 {
            // The damped step changes the hidden states by the same share (they make the
            // upsampling mask): h += s (h_out - h), as graft_models does it.
            let [a, c] = &mut b.hidden;
            let (old, new) = if b.current == 0 { (&*a, c) } else { (&*c, a) };
            for (old, new) in old.iter().zip(new.iter_mut()) {
                let old = old.extract_tensor().1;
                for (n, o) in new.extract_tensor_mut().1.iter_mut().zip(old) {
                    *n = o + scale * (*n - o);
                }
            }
        }
        b.current = 1 - b.current;
        let delta = b.delta.extract_tensor().1;
        let disp = b.disp.extract_tensor_mut().1;
        let mut total = 0.0f64;
        for (d, dd) in disp.iter_mut().zip(delta) {
            // (x 1.0 is exact: an undamped step adds the increment bit for bit)
            let dd = dd * scale;
            *d += dd;
            total += dd.abs() as f64;
        }
        Ok(((total / delta.len().max(1) as f64) as f32, RunEnd::Completed))
    }

    /// Convex upsampling of the current disparity to the padded frame, in frame pixels,
    /// by the whole `upsample.onnx` graph (the reference; tests and models without
    /// `mask.onnx`).
    pub fn upsample<'b>(&mut self, b: &'b mut Bound) -> Result<&'b [f32], NetworkError> {
        self.check(b)?;
        run_bound(&mut self.upsample, &b.upsample_binding[b.current], None, "upsample")?;
        Ok(b.disp_full.extract_tensor().1)
    }

    /// The current disparity upsampled to the frame and written into `out` (the window of
    /// `padding`, frame px): the mask head in ONNX Runtime and the convex combination and
    /// upscale in Rust when the model has `mask.onnx`, else `upsample.onnx` and an unpad.
    pub fn upsample_into(
        &mut self,
        b: &mut Bound,
        padding: &Padding,
        out: &mut [f32],
    ) -> Result<(), NetworkError> {
        self.check(b)?;
        match (&mut b.mask, &mut self.mask) {
            (Some(m), Some(session)) => {
                run_bound(session, &m.binding[b.current], None, "mask")?;
                let disp = b.disp.extract_tensor().1;
                m.upsampler.upsample(disp, m.logits.extract_tensor().1, padding, out, self.helper.as_deref());
            }
            _ => {
                run_bound(&mut self.upsample, &b.upsample_binding[b.current], None, "upsample")?;
                padding.unpad_plane(b.disp_full.extract_tensor().1, out);
            }
        }
        Ok(())
    }
}

impl Bound {
    /// The padded frame size these buffers are for: (height, width).
    pub fn size(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// Feature-grid size: (height, width).
    pub fn feature_size(&self) -> (usize, usize) {
        (self.feature_height, self.feature_width)
    }

    /// The bound encoder input `name` (`[1, C, H, W]`), to be filled before [`Network::encode`].
    pub fn image_input(&mut self, name: &str) -> Option<&mut [f32]> {
        self.images.get_mut(name).map(|t| t.extract_tensor_mut().1)
    }

    /// The current disparity at feature resolution, `[H_f, W_f]` (read or overwrite it, e.g.
    /// with the initial disparity before the first step).
    pub fn disparity_mut(&mut self) -> &mut [f32] {
        self.disp.extract_tensor_mut().1
    }

    /// The current disparity (feature resolution).
    pub fn disparity(&self) -> &[f32] {
        self.disp.extract_tensor().1
    }

    /// The latest hidden state of `level` (for tests against golden vectors).
    pub fn hidden(&self, level: usize) -> &[f32] {
        self.hidden[self.current][level].extract_tensor().1
    }

    /// The correlation pyramid level `i` (for tests against golden vectors).
    pub fn corr_level(&self, i: usize) -> &[f32] {
        self.corr[i].0.extract_tensor().1
    }

    /// The taps the last step looked up (for tests).
    pub fn taps(&self) -> &[f32] {
        self.taps.extract_tensor().1
    }

    /// How the loop's disparity moved since the encoder ran, at feature resolution (the
    /// confidence's anytime cues): valid after a step.
    pub fn motion(&self) -> Motion<'_> {
        Motion {
            current: self.disp.extract_tensor().1,
            start: &self.start,
            last_delta: self.delta.extract_tensor().1,
            last_scale: self.last_scale,
            steps: self.steps,
            feature_width: self.feature_width,
            feature_height: self.feature_height,
        }
    }
}

impl Bound {
    fn new(
        spec: &ModelSpec,
        network: u64,
        [encoder, update, upsample]: [&Session; 3],
        mask_session: Option<&Session>,
        height: usize,
        width: usize,
    ) -> Result<Self, NetworkError> {
        let allocator = Allocator::default();
        // The census codes read the encoder's image inputs, pooled by the engine or not.
        let pooled_by = spec.images_pooled_by();
        let tensor = |t: &TensorSpec, graph: &'static str| -> Result<Tensor<f32>, NetworkError> {
            let shape: Vec<i64> = t.shape_for(height, width)?.into_iter().map(|d| d as i64).collect();
            let mut tensor = Tensor::<f32>::new(&allocator, shape).map_err(ort_err(graph))?;
            tensor.extract_tensor_mut().1.fill(0.0);
            Ok(tensor)
        };
        let (enc, upd, up) = (&spec.graphs.encoder, &spec.graphs.update, &spec.graphs.upsample);
        let mut encoder_binding = encoder.create_binding().map_err(ort_err("encoder"))?;
        let mut images = HashMap::new();
        for t in &enc.inputs {
            let value = tensor(t, "encoder")?;
            encoder_binding.bind_input(t.name.as_str(), &value).map_err(ort_err("encoder"))?;
            images.insert(t.name.clone(), value);
        }
        // Encoder outputs: corr levels, hidden set 0, context.
        let mut corr = Vec::new();
        let mut hidden0 = Vec::new();
        let mut context = Vec::new();
        for t in &enc.outputs {
            let mut value = tensor(t, "encoder")?;
            encoder_binding.bind_output(t.name.as_str(), &mut value).map_err(ort_err("encoder"))?;
            match t.role.as_str() {
                "corr_level" => {
                    let row_len = *t.shape_for(height, width)?.last().unwrap_or(&0);
                    corr.push((t.level.unwrap_or(corr.len()), value, row_len));
                }
                "hidden" => hidden0.push((t.level.unwrap_or(hidden0.len()), t.name.clone(), value)),
                role if role.starts_with("context") => context.push((t.name.clone(), value)),
                other => {
                    return Err(ModelSpecError::Inconsistent(format!(
                        "unexpected encoder output role `{other}`"
                    ))
                    .into())
                }
            }
        }
        corr.sort_by_key(|c| c.0);
        hidden0.sort_by_key(|h| h.0);
        let hidden_names: Vec<String> = hidden0.iter().map(|h| h.1.clone()).collect();
        let hidden_set0: Vec<Tensor<f32>> = hidden0.into_iter().map(|h| h.2).collect();
        let mut hidden_set1 = Vec::new();
        for name in &hidden_names {
            let t = upd.inputs.iter().find(|t| &t.name == name).ok_or_else(|| {
                ModelSpecError::Inconsistent(format!(
                    "update graph has no input `{name}` for the encoder's hidden state"
                ))
            })?;
            hidden_set1.push(tensor(t, "update")?);
        }
        let find =
            |graph: &super::model::GraphSpec, role: &str, inputs: bool| -> Result<TensorSpec, NetworkError> {
                let list = if inputs { &graph.inputs } else { &graph.outputs };
                list.iter().find(|t| t.role == role).cloned().ok_or_else(|| {
                    ModelSpecError::Inconsistent(format!(
                        "{} has no {} with role `{role}`",
                        graph.file,
                        if inputs { "input" } else { "output" }
                    ))
                    .into()
                })
            };
        let taps_spec = find(upd, "corr_taps", true)?;
        let disp_spec = find(upd, "disparity", true)?;
        let delta_spec = find(upd, "disparity", false)?;
        let full_spec = find(up, "disparity", false)?;
        let up_disp_spec = find(up, "disparity", true)?;
        let up_hidden_spec = find(up, "hidden", true)?;
        let taps = tensor(&taps_spec, "update")?;
        let mut disp = tensor(&disp_spec, "update")?;
        let mut delta = tensor(&delta_spec, "update")?;
        let mut disp_full = tensor(&full_spec, "upsample")?;
        let feature_shape = disp_spec.shape_for(height, width)?;
        let (feature_height, feature_width) = (feature_shape[2], feature_shape[3]);

        let mut hidden = [hidden_set0, hidden_set1];
        let hidden_out_names: Vec<String> = {
            let mut outs: Vec<&TensorSpec> = upd.outputs_with_role("hidden").collect();
            outs.sort_by_key(|t| t.level.unwrap_or(0));
            outs.into_iter().map(|t| t.name.clone()).collect()
        };
        let mut update_binding = Vec::new();
        let mut upsample_binding = Vec::new();
        for k in 0..2 {
            let mut b = update.create_binding().map_err(ort_err("update"))?;
            for (name, value) in hidden_names.iter().zip(&hidden[k]) {
                b.bind_input(name.as_str(), value).map_err(ort_err("update"))?;
            }
            for (name, value) in &context {
                b.bind_input(name.as_str(), value).map_err(ort_err("update"))?;
            }
            b.bind_input(taps_spec.name.as_str(), &taps).map_err(ort_err("update"))?;
            b.bind_input(disp_spec.name.as_str(), &disp).map_err(ort_err("update"))?;
            for (name, value) in hidden_out_names.iter().zip(hidden[1 - k].iter_mut()) {
                b.bind_output(name.as_str(), value).map_err(ort_err("update"))?;
            }
            b.bind_output(delta_spec.name.as_str(), &mut delta).map_err(ort_err("update"))?;
            update_binding.push(b);

            let mut u = upsample.create_binding().map_err(ort_err("upsample"))?;
            u.bind_input(up_hidden_spec.name.as_str(), &hidden[k][0]).map_err(ort_err("upsample"))?;
            u.bind_input(up_disp_spec.name.as_str(), &disp).map_err(ort_err("upsample"))?;
            u.bind_output(full_spec.name.as_str(), &mut disp_full).map_err(ort_err("upsample"))?;
            upsample_binding.push(u);
        }
        let mask = match (&spec.graphs.mask, mask_session) {
            (Some(graph), Some(session)) => {
                let hidden_spec = find(graph, "hidden", true)?;
                let logits_spec = find(graph, "upsample_mask", false)?;
                let mut logits = tensor(&logits_spec, "mask")?;
                let mut binding = Vec::new();
                for set in &hidden {
                    let mut m = session.create_binding().map_err(ort_err("mask"))?;
                    m.bind_input(hidden_spec.name.as_str(), &set[0]).map_err(ort_err("mask"))?;
                    m.bind_output(logits_spec.name.as_str(), &mut logits).map_err(ort_err("mask"))?;
                    binding.push(m);
                }
                let net = &spec.network;
                let upsampler = ConvexUpsampler::new(
                    feature_height,
                    feature_width,
                    net.upsample_factor,
                    net.input_downscale,
                );
                Some((logits, binding, upsampler))
            }
            _ => None,
        };
        // The disparity input is written by Rust between runs: make sure it starts at zero.
        disp.extract_tensor_mut().1.fill(0.0);
        let to_pair = |mut v: Vec<IoBinding>| -> [IoBinding; 2] {
            let second = v.pop().expect("two bindings");
            let first = v.pop().expect("two bindings");
            [first, second]
        };
        Ok(Self {
            network,
            height,
            width,
            feature_height,
            feature_width,
            images,
            corr: corr.into_iter().map(|(_, t, row)| (t, row)).collect(),
            hidden,
            current: 0,
            steps: 0,
            start: vec![0.0; feature_height * feature_width],
            last_scale: 1.0,
            taps,
            census: spec
                .network
                .fine
                .iter()
                .map(|t| CensusTerm::new(t.census(), height, width, pooled_by))
                .collect(),
            disp,
            delta,
            disp_full,
            encoder_binding,
            update_binding: to_pair(update_binding),
            upsample_binding: to_pair(upsample_binding),
            mask: mask.map(|(logits, binding, upsampler)| MaskBuffers {
                logits,
                binding: to_pair(binding),
                upsampler,
            }),
            _context: context.into_iter().map(|(_, t)| t).collect(),
        })
    }
}
