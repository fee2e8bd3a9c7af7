//! `graft-eval` (run as `graftd eval`): accuracy of the engine over a dataset, swept over guidance, sparsity,
//! iterations and time budgets.
//!
//! For each frame and each (guidance, sparsity) run, the frame is loaded once through
//! [`Engine::load_frame_sparse`] (the engine's own pre-fill) and refined once with
//! [`Engine::refine_checkpoints`], scoring the answer at every requested iteration count
//! (one encoder run per sweep, as `models/evaluate.py` does); each time budget reloads the
//! frame and runs the product's deadline loop, [`Engine::refine`], with the budget counted
//! from the start of refinement. `t = 0` (the pre-fill alone) is scored for IP-Basic only,
//! as in `evaluate.py`.
//!
//! | module | job |
//! |---|---|
//! | [`dataset`] | formats → frames: images, guidance, ground truth |
//! | [`metrics`] | Bad1, Bad2, EPE, depth MAE / RMSE, depth-range split |
//! | [`report`] | the records, as Markdown and JSON |
//! | [`confidence`] | the confidence map's calibration and ranking (ECE, AUSE), its fit |
//! | [`plot`] | anytime curves as PNG |

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod confidence;
pub mod dataset;
pub mod metrics;
pub mod plot;
pub mod report;

use confidence::{ConfidenceAccumulator, Fit, Pixel};
use dataset::{Dataset, DatasetError, Format, Sparsity};
use graft_engine::{ConfidenceModel, ConfidenceWeights};
use graft_engine::{Engine, EngineConfig, EngineError, LocalMatchConfig, NetworkInit, SparseGuidance};
use graft_schemas::{CameraId, FrameLayout, Guidance, PixelEncoding};
use metrics::MeanScores;
use report::{EvalReport, Record};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A guidance to evaluate, with one sparsity or (`None`) every sparsity of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuidanceSpec {
    /// How the LiDAR samples become the initial disparity (none, naive, IP-Basic, neural).
    pub guidance: Guidance,
    /// The one sparsity to run; `None`: every sparsity of the sweep.
    pub sparsity: Option<Sparsity>,
}

impl std::str::FromStr for GuidanceSpec {
    type Err = EvalError;

    /// `none`, `naive`, `ipbasic`, `neural`, optionally with one sparsity as in
    /// `evaluate.py`'s names: `naive_300`, `ipbasic_beams8`.
    fn from_str(s: &str) -> Result<Self, EvalError> {
        let bad = || EvalError::BadGuidance(s.to_string());
        let (name, sparsity) = match s.split_once('_') {
            Some((name, rest)) => {
                let sparsity = match rest.strip_prefix("beams") {
                    Some(n) => Sparsity::Beams(n.parse().map_err(|_| bad())?),
                    None => Sparsity::Points(rest.parse().map_err(|_| bad())?),
                };
                (name, Some(sparsity))
            }
            None => (s, None),
        };
        let guidance = match name {
            "none" if sparsity.is_none() => Guidance::None,
            "naive" => Guidance::Naive,
            "ipbasic" => Guidance::IpBasic,
            "neural" => Guidance::Neural,
            _ => return Err(bad()),
        };
        Ok(Self { guidance, sparsity })
    }
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// Root folder of the dataset (any [`Format`]).
    pub dataset: PathBuf,
    /// Detected from the folders when `None`.
    pub format: Option<Format>,
    /// Directory holding `model.json` and the graphs (the engine's `model_dir`).
    pub model_dir: PathBuf,
    /// The neural pre-fill (for `neural` guidance).
    pub prefill_model: PathBuf,
    /// Uniform point counts of the sparsity sweep.
    pub points: Vec<usize>,
    /// Beam counts; `None`: 4, 8, 16 where the format has a scan, none elsewhere.
    pub beams: Option<Vec<usize>>,
    /// Iteration counts to score (0 = the pre-fill alone).
    pub iters: Vec<u32>,
    /// Time budgets to score (milliseconds from the start of refinement).
    pub budget_ms: Vec<f64>,
    /// Most iterations a budget run may take; `None`: the model's own cap (`anytime.max_iters`
    /// in model.json), as graftd runs it.
    pub budget_max_iters: Option<u32>,
    /// The guidances to run, each with one or every sparsity.
    pub guidance: Vec<GuidanceSpec>,
    /// Seed of the sparse sampling (with the frame name, it fixes each frame's samples).
    pub seed: u64,
    /// First N frames only.
    pub frames: Option<usize>,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// The engine's pixel threads (`engine.pixel_threads`: 1, or 2 with a helper thread).
    pub pixel_threads: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Where the loop starts from under `ipbasic` guidance.
    pub network_init: NetworkInit,
    /// The full-resolution census match after upsampling (the engine's default: on).
    pub local_match: LocalMatchConfig,
    /// Reference methods (no network): `(name, folder)`, the folder holding one KITTI 16-bit
    /// disparity PNG per frame (`<frame name>.png`), e.g. `models/tools/sgbm_reference.py`'s.
    /// Each is scored against the held-out truth of every guided run.
    pub references: Vec<(String, PathBuf)>,
    /// Fit the confidence's weights on this sweep's answers (every guided run, iteration count
    /// and budget) instead of scoring the model's: [`EvalReport::confidence_fit`].
    pub fit_confidence: bool,
}

impl Default for EvalConfig {
    /// The model card's sweep (`models/evaluate.py`'s defaults).
    fn default() -> Self {
        Self {
            dataset: PathBuf::new(),
            format: None,
            model_dir: EngineConfig::default().model_dir,
            prefill_model: EngineConfig::default().prefill_model,
            points: vec![300, 1000, 3000],
            beams: None,
            iters: vec![0, 1, 2, 4, 8, 16, 32],
            budget_ms: Vec::new(),
            budget_max_iters: None,
            guidance: ["none", "naive_300", "ipbasic"].iter().map(|g| g.parse().expect("valid")).collect(),
            seed: 0,
            frames: None,
            threads: 2,
            pixel_threads: EngineConfig::default().pixel_threads,
            progress: false,
            network_init: NetworkInit::default(),
            local_match: LocalMatchConfig::default(),
            references: Vec::new(),
            fit_confidence: false,
        }
    }
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A guidance name that [`GuidanceSpec`]'s parser does not know.
    #[error(
        "`{0}` is not a guidance (none, naive, ipbasic, neural; optionally _N or _beamsN, e.g. naive_300)"
    )]
    BadGuidance(String),
    /// The configuration asks for nothing to score (no guidance, no iterations or budgets).
    #[error("nothing to evaluate: {0}")]
    Empty(&'static str),
    // Transparent: the cause says what failed, once (anyhow prints the chain).
    /// The dataset could not be opened or a frame read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The engine could not be built or failed on a frame.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// A reference method's disparity PNG is missing, unreadable or of the wrong size.
    #[error("reference: {0}")]
    Reference(String),
}

/// One (guidance, sparsity) run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Run {
    guidance: Guidance,
    sparsity: Option<Sparsity>,
}

impl Run {
    /// `evaluate.py`'s row name: `none`, `naive_300`, `ipbasic_beams8`.
    fn label(&self) -> String {
        match self.sparsity {
            None => self.guidance.name().to_string(),
            Some(s) => format!("{}_{}", self.guidance.name(), s.label()),
        }
    }
}

/// The runs of a sweep, in order, without duplicates.
fn expand(config: &EvalConfig, format: Format) -> Result<Vec<Run>, EvalError> {
    let beams =
        config.beams.clone().unwrap_or_else(|| if format.has_beams() { vec![4, 8, 16] } else { vec![] });
    let all: Vec<Sparsity> = config
        .points
        .iter()
        .map(|&n| Sparsity::Points(n))
        .chain(beams.iter().map(|&n| Sparsity::Beams(n)))
        .collect();
    let mut runs = Vec::new();
    for spec in &config.guidance {
        let candidates: Vec<Run> = match (spec.guidance, spec.sparsity) {
            (Guidance::None, _) => vec![Run { guidance: Guidance::None, sparsity: None }],
            (g, Some(s)) => vec![Run { guidance: g, sparsity: Some(s) }],
            (g, None) => all.iter().map(|&s| Run { guidance: g, sparsity: Some(s) }).collect(),
        };
        for run in candidates {
            if let Some(Sparsity::Beams(beams)) = run.sparsity {
                if !format.has_beams() {
                    return Err(DatasetError::NoBeams { format, beams }.into());
                }
            }
            if !runs.contains(&run) {
                runs.push(run);
            }
        }
    }
    if runs.is_empty() {
        return Err(EvalError::Empty("no guidance"));
    }
    Ok(runs)
}

/// Progress on stderr: an `indicatif` bar on a terminal; one line per frame for logs and
/// pipes (a redrawn bar would be noise there).
enum Progress {
    Off,
    Bar(indicatif::ProgressBar),
    Lines { total: usize, start: Instant },
}

impl Progress {
    fn new(enabled: bool, total: usize) -> Self {
        match (enabled, std::io::stderr().is_terminal()) {
            (false, _) => Progress::Off,
            (true, true) => {
                let bar = indicatif::ProgressBar::new(total as u64);
                let style = indicatif::ProgressStyle::with_template(
                    "[{bar:30}] {pos}/{len} frames, {elapsed}, eta {eta}  {msg}",
                )
                .map(|s| s.progress_chars("#>."));
                if let Ok(style) = style {
                    bar.set_style(style);
                }
                Progress::Bar(bar)
            }
            (true, false) => Progress::Lines { total, start: Instant::now() },
        }
    }

    fn frame_done(&self, done: usize, what: &str) {
        match self {
            Progress::Off => {}
            Progress::Bar(bar) => {
                bar.set_position(done as u64);
                bar.set_message(what.to_string());
            }
            Progress::Lines { total, start } => {
                let elapsed = start.elapsed().as_secs_f64();
                let _ = writeln!(std::io::stderr().lock(), "frame {what} ({done}/{total}, {elapsed:.0} s)");
            }
        }
    }

    fn finish(&self) {
        if let Progress::Bar(bar) = self {
            bar.finish();
        }
    }
}

/// Accumulated scores of one record.
struct Cell {
    run: Run,
    iters: Option<u32>,
    budget_ms: Option<f64>,
    /// A reference method's name: its maps scored against this run's truth.
    reference: Option<String>,
    scores: MeanScores,
    iterations: u64,
    confidence: ConfidenceAccumulator,
}

/// Runs the sweep.
pub fn run(config: &EvalConfig) -> Result<EvalReport, EvalError> {
    let dataset = Dataset::open(&config.dataset, config.format)?;
    let format = dataset.format();
    let runs = expand(config, format)?;
    let mut iters: Vec<u32> = config.iters.clone();
    iters.sort_unstable();
    iters.dedup();
    if iters.is_empty() && config.budget_ms.is_empty() {
        return Err(EvalError::Empty("give --iters or --budget-ms"));
    }
    let frames = config.frames.unwrap_or(usize::MAX).min(dataset.names().len());

    let mut engine_config = EngineConfig {
        model_dir: config.model_dir.clone(),
        prefill_model: config.prefill_model.clone(),
        intra_threads: config.threads,
        pixel_threads: config.pixel_threads,
        network_init: config.network_init,
        warm_up_size: [0, 0],
        ..Default::default()
    };
    engine_config.local_match = config.local_match;
    engine_config.policy.max_iters = config.budget_max_iters;
    let mut engine = Engine::new(engine_config)?;
    let mut fit = Fit::default();
    if config.fit_confidence {
        // Zero weights: the features do not depend on them.
        engine.set_confidence_model(ConfidenceModel {
            version: 1,
            network: ConfidenceWeights::ZERO,
            prefill: ConfidenceWeights::ZERO,
            fitted_on: String::new(),
        });
    }
    let weights = engine.confidence_model().map(|m| (m.network, m.prefill));

    // Cells in the order of the report: per run, iterations then budgets.
    let mut cells = Vec::new();
    for &run in &runs {
        for &t in &iters {
            // The pre-fill alone is a result for the dense pre-fills only (evaluate.py's rows).
            if t > 0 || matches!(run.guidance, Guidance::IpBasic | Guidance::Neural) {
                cells.push(Cell {
                    run,
                    iters: Some(t),
                    budget_ms: None,
                    reference: None,
                    scores: Default::default(),
                    iterations: 0,
                    confidence: Default::default(),
                });
            }
        }
        for &b in &config.budget_ms {
            cells.push(Cell {
                run,
                iters: None,
                budget_ms: Some(b),
                reference: None,
                scores: Default::default(),
                iterations: 0,
                confidence: Default::default(),
            });
        }
        if run.sparsity.is_some() {
            for (name, _) in &config.references {
                cells.push(Cell {
                    run,
                    iters: None,
                    budget_ms: None,
                    reference: Some(name.clone()),
                    scores: Default::default(),
                    iterations: 0,
                    confidence: Default::default(),
                });
            }
        }
    }

    let progress = Progress::new(config.progress, frames);
    let started = Instant::now();
    let mut output = Vec::new(); // the answer buffer refine writes into, sized per frame
    let mut confidence_out = Vec::new(); // and its confidence
    let mut pixels = Vec::new();
    let mut keys = Vec::new();
    for index in 0..frames {
        let frame = dataset.load(index)?;
        let references = config
            .references
            .iter()
            .map(|(name, dir)| {
                let path = dir.join(format!("{}.png", frame.name));
                let map =
                    graft_dataset::read_png16(&path).map_err(|e| EvalError::Reference(e.to_string()))?;
                if (map.width(), map.height()) != (frame.width(), frame.height()) {
                    return Err(EvalError::Reference(format!(
                        "{} is {}x{}, the frame is {}x{}",
                        path.display(),
                        map.width(),
                        map.height(),
                        frame.width(),
                        frame.height()
                    )));
                }
                Ok((name.as_str(), map))
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        let (w, h) = (frame.width(), frame.height());
        let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
        let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
        let (left, right) = ((&ll, frame.left.as_raw().as_slice()), (&rl, frame.right.as_raw().as_slice()));
        engine.set_calibration(frame.calib.as_ref())?; // early fusion: the frame's own rig
        for &run in &runs {
            let sample = match run.sparsity {
                None => frame.unguided(),
                Some(s) => frame.sample(s, config.seed)?,
            };
            let guide = if sample.guide_is_depth {
                SparseGuidance::Depth(&sample.guide)
            } else {
                SparseGuidance::Disparity(&sample.guide)
            };
            let fb = frame.focal_baseline;
            let mine = |c: &Cell| c.run == run;
            if !iters.is_empty() {
                let checkpoints: Vec<u32> =
                    cells.iter().filter(|c| mine(c)).filter_map(|c| c.iters).collect();
                engine.load_frame_sparse(left, right, guide, fb, run.guidance)?;
                output.resize(w as usize * h as usize, 0.0);
                engine.refine_checkpoints(&checkpoints, &mut output, |checkpoint| {
                    let t = checkpoint.iterations;
                    let scores = metrics::score(checkpoint.disparity, &sample.truth, fb);
                    if let Some(c) = cells.iter_mut().find(|c| mine(c) && c.iters == Some(t)) {
                        c.scores.add(&scores);
                        c.iterations += t as u64;
                        if let Some(conf) = checkpoint.confidence {
                            confidence_pixels(checkpoint.disparity, conf, &sample.truth, &mut pixels);
                            if config.fit_confidence {
                                gather(
                                    &mut fit,
                                    t > 0,
                                    checkpoint.disparity,
                                    &sample.truth,
                                    w as usize,
                                    |x, y| checkpoint.confidence_features(x, y),
                                );
                            } else {
                                c.confidence.add_frame(&pixels, None);
                            }
                        }
                    }
                })?;
            }
            for (name, map) in &references {
                let scores = metrics::score(map.as_slice(), &sample.truth, fb);
                if let Some(c) = cells.iter_mut().find(|c| mine(c) && c.reference.as_deref() == Some(name)) {
                    c.scores.add(&scores);
                }
            }
            for cell in cells.iter_mut().filter(|c| mine(c) && c.budget_ms.is_some()) {
                let budget = Duration::from_secs_f64(cell.budget_ms.unwrap_or(0.0).max(0.0) / 1e3);
                engine.load_frame_sparse(left, right, guide, fb, run.guidance)?;
                output.resize(w as usize * h as usize, 0.0);
                confidence_out.resize(output.len(), 0.0);
                let refined =
                    engine.refine_with(Instant::now() + budget, &mut output, Some(&mut confidence_out))?;
                cell.scores.add(&metrics::score(&output, &sample.truth, fb));
                cell.iterations += refined.iterations as u64;
                if refined.confidence.is_some() {
                    let features = |x, y| engine.confidence_features(&output, &refined, x, y);
                    if config.fit_confidence {
                        gather(
                            &mut fit,
                            refined.iterations > 0,
                            &output,
                            &sample.truth,
                            w as usize,
                            features,
                        );
                    } else if let Some((network, prefill)) = weights {
                        let weights = if refined.iterations > 0 { network } else { prefill };
                        confidence_pixels(&output, &confidence_out, &sample.truth, &mut pixels);
                        cue_keys(&output, &sample.truth, w as usize, &weights, features, &mut keys);
                        cell.confidence.add_frame(&pixels, Some(&keys));
                    }
                }
            }
        }
        progress.frame_done(index + 1, &frame.name);
    }
    progress.finish();

    let records = cells
        .iter()
        .map(|c| {
            let n = c.scores.frames().max(1) as f64;
            let s = c.scores.finish();
            Record {
                dataset: format.name().to_string(),
                label: c.run.label(),
                guidance: c.run.guidance.name().to_string(),
                sparsity: c.run.sparsity.map(|s| s.to_string()),
                iters: c.iters,
                budget_ms: c.budget_ms,
                reference: c.reference.clone(),
                mean_iterations: c.iterations as f64 / n,
                frames: c.scores.frames(),
                all: s.all,
                near: s.near,
                far: s.far,
                confidence: c.confidence.finish(),
            }
        })
        .collect();
    let confidence_fit = config.fit_confidence.then(|| {
        let (network, prefill) = fit.len();
        fit.fit(format!(
            "graftd eval --fit-confidence on {} ({} frames, format {}, sampling seed {}; guidance {}; \
             iterations {:?}, budgets {:?} ms); {network} loop pixels and {prefill} pre-fill pixels \
             (every {GATHER_EVERY}th with valid truth)",
            config.dataset.display(),
            frames,
            format.name(),
            config.seed,
            runs.iter().map(Run::label).collect::<Vec<_>>().join(","),
            iters,
            config.budget_ms
        ))
    });
    Ok(EvalReport {
        dataset: config.dataset.display().to_string(),
        format: format.name().to_string(),
        model: config.model_dir.display().to_string(),
        frames,
        seed: config.seed,
        max_disp: metrics::MAX_DISP as f64,
        depth_cap_m: metrics::DEPTH_CAP_M as f64,
        min_pred_disp: metrics::MIN_PRED_DISP as f64,
        seconds: started.elapsed().as_secs_f64(),
        records,
        confidence_fit,
    })
}

/// One pixel in this many with valid truth goes into a confidence fit.
const GATHER_EVERY: usize = 16;

/// The pixels with valid truth ([`metrics`]' mask), with their confidence and |error|.
fn confidence_pixels(disparity: &[f32], confidence: &[f32], truth: &[f32], out: &mut Vec<Pixel>) {
    out.clear();
    for ((&d, &c), &g) in disparity.iter().zip(confidence).zip(truth) {
        if g > 0.0 && g < metrics::MAX_DISP {
            out.push(Pixel { confidence: c, error: (d - g).abs() });
        }
    }
}

/// Each cue's own term at every pixel with valid truth (in [`confidence_pixels`]' order;
/// an invalid answer ranks last).
fn cue_keys(
    disparity: &[f32],
    truth: &[f32],
    width: usize,
    weights: &ConfidenceWeights,
    features: impl Fn(usize, usize) -> Option<[f32; graft_engine::engine::confidence::FEATURES]>,
    out: &mut Vec<[f32; confidence::CUES.len()]>,
) {
    out.clear();
    for (i, (_, &g)) in disparity.iter().zip(truth).enumerate() {
        if g > 0.0 && g < metrics::MAX_DISP {
            out.push(match features(i % width, i / width) {
                Some(f) => confidence::cue_keys(weights, &f),
                None => [f32::NEG_INFINITY; confidence::CUES.len()],
            });
        }
    }
}

/// Every [`GATHER_EVERY`]th pixel with valid truth and a valid answer into `fit`.
fn gather(
    fit: &mut Fit,
    network: bool,
    disparity: &[f32],
    truth: &[f32],
    width: usize,
    features: impl Fn(usize, usize) -> Option<[f32; graft_engine::engine::confidence::FEATURES]>,
) {
    let valid =
        disparity.iter().zip(truth).enumerate().filter(|(_, (_, &g))| g > 0.0 && g < metrics::MAX_DISP);
    for (i, (&d, &g)) in valid.step_by(GATHER_EVERY) {
        if let Some(f) = features(i % width, i / width) {
            fit.add(network, f, (d - g).abs() <= 1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guidance_names_parse_as_evaluate_py_writes_them() {
        let p = |s: &str| s.parse::<GuidanceSpec>();
        assert_eq!(p("none").unwrap(), GuidanceSpec { guidance: Guidance::None, sparsity: None });
        assert_eq!(p("naive_300").unwrap().sparsity, Some(Sparsity::Points(300)));
        assert_eq!(p("ipbasic_beams8").unwrap().sparsity, Some(Sparsity::Beams(8)));
        assert_eq!(p("ipbasic").unwrap(), GuidanceSpec { guidance: Guidance::IpBasic, sparsity: None });
        assert_eq!(
            p("neural_300").unwrap(),
            GuidanceSpec { guidance: Guidance::Neural, sparsity: Some(Sparsity::Points(300)) }
        );
        for bad in ["fancy", "none_300", "naive_x", "ipbasic_beams"] {
            assert!(matches!(p(bad), Err(EvalError::BadGuidance(_))), "{bad}");
        }
    }

    #[test]
    fn the_default_sweep_is_the_model_cards() {
        let runs = expand(&EvalConfig::default(), Format::Sim).unwrap();
        let labels: Vec<String> = runs.iter().map(Run::label).collect();
        assert_eq!(
            labels,
            [
                "none",
                "naive_300",
                "ipbasic_300",
                "ipbasic_1000",
                "ipbasic_3000",
                "ipbasic_beams4",
                "ipbasic_beams8",
                "ipbasic_beams16"
            ]
        );
        // No beams without a scan, unless asked for (then it is an error).
        assert_eq!(expand(&EvalConfig::default(), Format::Kitti2015).unwrap().len(), 5);
        let beams = EvalConfig { beams: Some(vec![8]), ..Default::default() };
        assert!(matches!(
            expand(&beams, Format::Kitti2015),
            Err(EvalError::Dataset(DatasetError::NoBeams { .. }))
        ));
    }
}
