//! The per-pixel confidence of an answer: the estimated probability that the pixel's
//! disparity is within 1 px of the truth (0 where the disparity is invalid).
//!
//! It is a logistic model over cues the engine already has when the answer is written, each
//! in frame pixels (no extra network, no second pass over the images):
//!
//! | cue | what it says |
//! |---|---|
//! | `step` | the last update's increment at the pixel's feature cell: the answer is still moving there (the anytime cue) |
//! | `moved` | how far the loop moved the cell from its LiDAR-guided start |
//! | `matched` | how far the full-resolution local match moved the network's answer |
//! | `rough` | the answer's local slope (half the larger central difference): edges and occlusions |
//! | `textured` | whether the local match found texture in the pixel's window |
//! | `disparity` | the answer itself (near objects have the larger errors in px) |
//! | `iterations` | the steps that ran, once per frame |
//!
//! Each difference cue enters through two saturations `x / (x + k)` (one sharp, one wide), so
//! one logistic fit bends to each cue's own curve. Two weight sets: `network` for answers the
//! loop made, `prefill` for a published pre-fill (no motion cues). The weights live in the
//! model folder's `confidence.json`, fitted on held-out sim frames by `graftd eval
//! --fit-confidence` (models/MODEL_CARD.md says with which command and how well it holds).
//!
//! Cost: one pass over the frame, ten divisions and an `exp2` per pixel in a loop the compiler
//! vectorises ([`crate::simd`]); it never changes the disparity.

use crate::engine::image::Padding;
use crate::engine::network::Motion;
use std::path::Path;

/// Features per pixel (see [`features`]).
pub const FEATURES: usize = 11;

/// The file in a model folder that holds a [`ConfidenceModel`].
pub const FILE_NAME: &str = "confidence.json";

/// One logistic model: `P = σ(bias + Σ weights[j] · features[j])`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    /// The intercept.
    pub bias: f32,
    /// One weight per feature, in [`features`]' order.
    pub weights: [f32; FEATURES],
}

impl Weights {
    /// All zeros: P = 0.5 everywhere (the fit's starting point).
    pub const ZERO: Weights = Weights { bias: 0.0, weights: [0.0; FEATURES] };
}

/// A model folder's `confidence.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfidenceModel {
    /// Format version (1).
    pub version: u32,
    /// For answers the loop made (one step or more).
    pub network: Weights,
    /// For a published pre-fill (no step ran).
    pub prefill: Weights,
    /// What it was fitted on (a free-text record: dataset, seeds, budgets, pixels).
    pub fitted_on: String,
}

/// Why a `confidence.json` could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfidenceModelError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a confidence model.
    #[error("{path} is not a confidence model: {source}")]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: serde_json::Error,
    },
    /// A version this engine does not know, or a non-finite weight.
    #[error("{path}: {what}")]
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        what: String,
    },
}

impl ConfidenceModel {
    /// The model as a `confidence.json` (pretty-printed, newline-terminated).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a confidence model serialises") + "\n"
    }

    /// Reads `dir/confidence.json`; `Ok(None)` when the folder has none.
    pub fn load(dir: &Path) -> Result<Option<Self>, ConfidenceModelError> {
        let path = dir.join(FILE_NAME);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(ConfidenceModelError::Read { path, source }),
        };
        let model: Self = serde_json::from_str(&text)
            .map_err(|source| ConfidenceModelError::Parse { path: path.clone(), source })?;
        if model.version != 1 {
            let what = format!("version {} (this engine reads version 1)", model.version);
            return Err(ConfidenceModelError::Invalid { path, what });
        }
        let finite = |w: &Weights| w.bias.is_finite() && w.weights.iter().all(|v| v.is_finite());
        if !finite(&model.network) || !finite(&model.prefill) {
            return Err(ConfidenceModelError::Invalid { path, what: "a weight is not finite".into() });
        }
        Ok(Some(model))
    }
}

/// The cues of one pixel, in frame pixels (see the module table).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Cues {
    /// |last increment| at the pixel's feature cell (0 for a pre-fill).
    pub step: f32,
    /// |disparity now − the loop's start| at the cell (0 for a pre-fill).
    pub moved: f32,
    /// |answer − the network's answer before the local match| (0 without the match).
    pub matched: f32,
    /// Half the larger of the answer's horizontal and vertical central differences.
    pub rough: f32,
    /// 1 where the local match found texture (1 everywhere without the match), else 0.
    pub textured: f32,
    /// The answer, px (> 0).
    pub disparity: f32,
}

/// The frame-level feature: `1 / (1 + iterations)`.
pub fn iterations_feature(iterations: u32) -> f32 {
    1.0 / (1.0 + iterations as f32)
}

/// The model's features of one pixel, from its cues and the frame's [`iterations_feature`].
#[inline(always)]
pub fn features(c: &Cues, iterations: f32) -> [f32; FEATURES] {
    let sat = |x: f32, k: f32| x / (x + k);
    [
        sat(c.step, 0.25),
        sat(c.step, 2.0),
        sat(c.moved, 1.0),
        sat(c.moved, 8.0),
        sat(c.matched, 0.5),
        sat(c.matched, 4.0),
        sat(c.rough, 0.5),
        sat(c.rough, 4.0),
        c.textured,
        sat(c.disparity, 16.0),
        iterations,
    ]
}

/// `σ(z)` with an `exp2` the compiler vectorises (within 5e-6 of the exact value; the clamp
/// keeps it finite for any finite `z`).
#[inline(always)]
pub fn sigmoid(z: f32) -> f32 {
    // 2^(-z log2 e), split into 2^i · 2^f with f in [0, 1): i from a truncation of a shifted,
    // positive value (no floor instruction needed on the baseline), 2^f by a quintic.
    let x = (-z * std::f32::consts::LOG2_E).clamp(-30.0, 30.0) + 64.0;
    let i = x as i32;
    let f = x - i as f32;
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5
                + f * (0.055_504_11 + f * (0.009_618_13 + f * (0.001_333_55 + f * 0.000_154_04)))));
    let scale = f32::from_bits(((i - 64 + 127) as u32) << 23);
    1.0 / (1.0 + p * scale)
}

/// The logistic model at one pixel.
#[inline(always)]
pub fn probability(w: &Weights, f: &[f32; FEATURES]) -> f32 {
    let mut z = w.bias;
    for (weight, feature) in w.weights.iter().zip(f) {
        z += weight * feature;
    }
    sigmoid(z)
}

/// What a frame's confidence is computed from.
#[derive(Debug, Clone, Copy)]
pub struct FrameCues<'a> {
    /// The published answer at frame resolution (px, ≤ 0 = invalid).
    pub disparity: &'a [f32],
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
    /// The loop's motion (None: the answer is a pre-fill).
    pub motion: Option<Motion<'a>>,
    /// The frame's padding (maps frame pixels onto feature cells).
    pub padding: Padding,
    /// The network's answer before the local match (None: no match ran).
    pub before_match: Option<&'a [f32]>,
    /// The local match's texture mask (None: the match is off).
    pub textured: Option<&'a [bool]>,
    /// Steps that ran.
    pub iterations: u32,
}

/// The confidence stage: its model and the scratch it owns at one frame size (no allocation
/// per frame after the first of a size).
#[derive(Debug, Clone)]
pub struct ConfidenceMap {
    model: ConfidenceModel,
    /// Per frame column, its feature column (for the frame size below).
    columns: Vec<u32>,
    /// Per feature cell, |s Δ| and |D − D₀| in frame pixels.
    step: Vec<f32>,
    moved: Vec<f32>,
    size: (usize, usize),
}

impl ConfidenceMap {
    /// The stage for `model`.
    pub fn new(model: ConfidenceModel) -> Self {
        Self { model, columns: Vec::new(), step: Vec::new(), moved: Vec::new(), size: (0, 0) }
    }

    /// The model it evaluates.
    pub fn model(&self) -> &ConfidenceModel {
        &self.model
    }

    /// Writes the confidence of `cues`' answer into `out` (frame size).
    pub fn compute(&mut self, cues: &FrameCues<'_>, out: &mut [f32]) {
        let (w, h) = (cues.width, cues.height);
        assert_eq!(out.len(), w * h, "confidence buffer of the frame's size");
        assert_eq!(cues.disparity.len(), w * h, "answer of the frame's size");
        let weights = if cues.motion.is_some() { self.model.network } else { self.model.prefill };
        let iterations = iterations_feature(cues.iterations);
        let scale = self.prepare(cues);
        let (step, moved) = (&self.step[..], &self.moved[..]);
        let fw = cues.motion.map_or(0, |m| m.feature_width);
        for y in 0..h {
            let row = RowCues {
                disparity: cues.disparity,
                width: w,
                height: h,
                y,
                before_match: cues.before_match.map(|b| &b[y * w..(y + 1) * w]),
                textured: cues.textured.map(|t| &t[y * w..(y + 1) * w]),
                cells: scale.map(|s| {
                    let fy = (y + cues.padding.top) / s;
                    (&step[fy * fw..(fy + 1) * fw], &moved[fy * fw..(fy + 1) * fw], &self.columns[..])
                }),
            };
            confidence_row(&row, &weights, iterations, &mut out[y * w..(y + 1) * w]);
        }
    }

    /// The features of pixel `(x, y)` (for the fit: the same values [`Self::compute`] uses;
    /// `None` where the answer is invalid). Call [`Self::compute`] on the frame first.
    pub fn features_at(&self, cues: &FrameCues<'_>, x: usize, y: usize) -> Option<[f32; FEATURES]> {
        let w = cues.width;
        let cells = cues.motion.map(|m| {
            let s = cues.padding.padded_width() / m.feature_width;
            let fy = (y + cues.padding.top) / s;
            let fw = m.feature_width;
            (&self.step[fy * fw..(fy + 1) * fw], &self.moved[fy * fw..(fy + 1) * fw], &self.columns[..])
        });
        let row = RowCues {
            disparity: cues.disparity,
            width: w,
            height: cues.height,
            y,
            before_match: cues.before_match.map(|b| &b[y * w..(y + 1) * w]),
            textured: cues.textured.map(|t| &t[y * w..(y + 1) * w]),
            cells,
        };
        row.cues(x).map(|c| features(&c, iterations_feature(cues.iterations)))
    }

    /// Fills the per-cell motion cues and the column map; returns the feature scale (None for
    /// a pre-fill).
    fn prepare(&mut self, cues: &FrameCues<'_>) -> Option<usize> {
        let m = cues.motion?;
        let s = (cues.padding.padded_width() / m.feature_width.max(1)).max(1);
        if self.size != (cues.width, cues.height) || self.columns.len() != cues.width {
            self.columns = (0..cues.width)
                .map(|x| (((x + cues.padding.left) / s).min(m.feature_width - 1)) as u32)
                .collect();
            self.size = (cues.width, cues.height);
        }
        let cells = m.feature_width * m.feature_height;
        self.step.resize(cells, 0.0);
        self.moved.resize(cells, 0.0);
        let (sf, scale) = (s as f32, m.last_scale);
        // A non-finite cell (a network gone wrong) counts as moving a lot, never as NaN.
        let finite = |v: f32| if v.is_finite() { v } else { 1e6 };
        for i in 0..cells.min(m.current.len()) {
            self.step[i] = finite((m.last_delta[i] * scale).abs() * sf);
            self.moved[i] = finite((m.current[i] - m.start[i]).abs() * sf);
        }
        Some(s)
    }
}

/// One row's inputs.
struct RowCues<'a> {
    disparity: &'a [f32],
    width: usize,
    height: usize,
    y: usize,
    before_match: Option<&'a [f32]>,
    textured: Option<&'a [bool]>,
    /// This row's feature cells' step and motion, and each column's cell.
    cells: Option<(&'a [f32], &'a [f32], &'a [u32])>,
}

impl RowCues<'_> {
    #[inline(always)]
    fn cues(&self, x: usize) -> Option<Cues> {
        let (w, h, y) = (self.width, self.height, self.y);
        let d = self.disparity[y * w + x];
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let at = |x: usize, y: usize| {
            let v = self.disparity[y * w + x];
            if v > 0.0 && v.is_finite() {
                v
            } else {
                d
            }
        };
        let horizontal = (at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y)).abs();
        let vertical = (at(x, (y + 1).min(h - 1)) - at(x, y.saturating_sub(1))).abs();
        let (step, moved) = match self.cells {
            Some((step, moved, columns)) => {
                let c = columns[x] as usize;
                (step[c], moved[c])
            }
            None => (0.0, 0.0),
        };
        Some(Cues {
            step,
            moved,
            matched: self.before_match.map_or(0.0, |b| if b[x].is_finite() { (d - b[x]).abs() } else { 0.0 }),
            rough: 0.5 * horizontal.max(vertical),
            textured: self.textured.map_or(1.0, |t| if t[x] { 1.0 } else { 0.0 }),
            disparity: d,
        })
    }
}

crate::simd::multiversioned! {
/// One row of the map (`simd::multiversioned!`: the same bits on every tier).
fn confidence_row(row: &RowCues<'_>, weights: &Weights, iterations: f32, out: &mut [f32]) {
    for (x, o) in out.iter_mut().enumerate() {
        *o = match row.cues(x) {
            Some(c) => probability(weights, &features(&c, iterations)),
            None => 0.0,
        };
    }
}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmoid_matches_the_exact_one() {
        let mut worst = 0.0f32;
        for i in -4000..=4000 {
            let z = i as f32 * 0.01;
            let exact = 1.0 / (1.0 + (-z as f64).exp());
            worst = worst.max(((sigmoid(z) as f64 - exact).abs()) as f32);
        }
        assert!(worst < 5e-6, "{worst}");
        assert_eq!(sigmoid(1e9), 1.0);
        assert_eq!(sigmoid(-1e9), 1.0 / (1.0 + 2f32.powi(30)));
    }

    fn model(network: Weights) -> ConfidenceModel {
        ConfidenceModel { version: 1, network, prefill: Weights::ZERO, fitted_on: String::new() }
    }

    #[test]
    fn invalid_pixels_get_zero_and_the_rest_a_probability() {
        let (w, h) = (8, 4);
        let mut d = vec![10.0f32; w * h];
        d[5] = 0.0;
        d[6] = f32::NAN;
        let mut weights = Weights::ZERO;
        weights.weights[6] = -4.0; // rough: less sure
        let mut map = ConfidenceMap::new(model(weights));
        let cues = FrameCues {
            disparity: &d,
            width: w,
            height: h,
            motion: None,
            padding: Padding::new(w, h, 1),
            before_match: None,
            textured: None,
            iterations: 0,
        };
        let mut out = vec![-1.0; w * h];
        map.compute(&cues, &mut out);
        assert_eq!((out[5], out[6]), (0.0, 0.0));
        // The prefill weights are zero: 0.5 everywhere valid.
        assert!(out.iter().enumerate().all(|(i, &p)| i == 5 || i == 6 || (p - 0.5).abs() < 1e-6), "{out:?}");
        assert_eq!(map.features_at(&cues, 5, 0), None);
        assert_eq!(map.features_at(&cues, 0, 0).map(|f| f[8]), Some(1.0));
    }

    #[test]
    fn motion_and_edges_lower_the_probability() {
        let (w, h) = (16, 8);
        let mut d = vec![20.0f32; w * h];
        for y in 0..h {
            for x in 8..w {
                d[y * w + x] = 40.0; // an edge at x = 8
            }
        }
        let (fw, fh) = (4, 2);
        let current = vec![5.0f32; fw * fh];
        let start = vec![5.0f32; fw * fh];
        let mut delta = vec![0.0f32; fw * fh];
        delta[0] = 1.0; // cell (0, 0) still moving
        let motion = Motion {
            current: &current,
            start: &start,
            last_delta: &delta,
            last_scale: 1.0,
            steps: 3,
            feature_width: fw,
            feature_height: fh,
        };
        let mut weights = Weights::ZERO;
        weights.bias = 3.0;
        weights.weights[0] = -3.0;
        weights.weights[6] = -3.0;
        let mut map = ConfidenceMap::new(model(weights));
        let cues = FrameCues {
            disparity: &d,
            width: w,
            height: h,
            motion: Some(motion),
            padding: Padding::new(w, h, 1),
            before_match: None,
            textured: None,
            iterations: 3,
        };
        let mut out = vec![0.0; w * h];
        map.compute(&cues, &mut out);
        let (moving, edge, calm) = (out[w + 1], out[5 * w + 8], out[5 * w + 13]);
        assert!(moving < calm && edge < calm, "{moving} {edge} {calm}");
        // The fit's features are the map's.
        let f = map.features_at(&cues, 1, 1).expect("valid");
        assert_eq!(probability(&weights, &f), moving);
        assert_eq!(f[0], 4.0 / 4.25, "|Δ| = 1 feature px = 4 frame px");
    }

    #[test]
    fn a_model_file_is_checked() {
        let dir = std::env::temp_dir().join(format!("graft-confidence-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(ConfidenceModel::load(&dir).unwrap().is_none());
        let m = model(Weights::ZERO);
        std::fs::write(dir.join(FILE_NAME), serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(ConfidenceModel::load(&dir).unwrap(), Some(m.clone()));
        let text = serde_json::to_string(&ConfidenceModel { version: 2, ..m }).unwrap();
        std::fs::write(dir.join(FILE_NAME), text).unwrap();
        let e = ConfidenceModel::load(&dir).unwrap_err().to_string();
        assert!(e.contains("version 2"), "{e}");
        std::fs::write(dir.join(FILE_NAME), "{}").unwrap();
        assert!(matches!(ConfidenceModel::load(&dir), Err(ConfidenceModelError::Parse { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
