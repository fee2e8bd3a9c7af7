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
//! | `cost`, `margin` | the census (5x5) Hamming cost of the left pixel against the right one the answer points at, and how much worse the neighbouring disparities (±1 px) match, each averaged over 3x3 pixels: whether the images agree with the answer |
//!
//! Each difference cue enters through two saturations `x / (x + k)` (one sharp, one wide), so
//! one logistic fit bends to each cue's own curve. Two weight sets: `network` for answers the
//! loop made, `prefill` for a published pre-fill (no motion cues). The weights live in the
//! model folder's `confidence.json`, fitted on held-out sim frames by `graftd eval
//! --fit-confidence` (models/MODEL_CARD.md says with which command and how well it holds).
//!
//! Cost: the model runs once per 2x2 block (see [`ConfidenceMap`]): about ten divisions and
//! an `exp2` per block in loops the compiler vectorises ([`crate::simd`]), in bands of block
//! rows shared with the engine's pixel helper thread; it never changes the disparity.

use crate::engine::helper::{lock, share_on, PixelHelper};
use crate::engine::image::Padding;
use crate::engine::network::Motion;
use std::path::Path;
use std::sync::Mutex;

/// Features per pixel (see [`features`]).
pub const FEATURES: usize = 14;

/// Bits of a census code (5x5 window less its centre), the largest Hamming cost.
const CENSUS_BITS: f32 = 24.0;

/// Chunks of block rows the map is shared in ([`PixelHelper::share`]): many more than two,
/// so that a helper that starts late (a parked thread's wake-up) still takes half the rest.
const BANDS: usize = 16;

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
    /// The 3x3 mean census cost at the answer, 0..24 bits (24 without the census codes).
    pub cost: f32,
    /// The 3x3 mean of (the better of the costs at ±1 px − the cost at the answer), −24..24.
    pub margin: f32,
}

/// The frame-level feature: `1 / (1 + iterations)`.
pub fn iterations_feature(iterations: u32) -> f32 {
    1.0 / (1.0 + iterations as f32)
}

/// The model's features of one pixel, from its cues and the frame's [`iterations_feature`].
#[inline(always)]
pub fn features(c: &Cues, iterations: f32) -> [f32; FEATURES] {
    let (step_sharp, step_wide) = saturations(c.step, 0.25, 2.0);
    let (moved_sharp, moved_wide) = saturations(c.moved, 1.0, 8.0);
    let (matched_sharp, matched_wide) = saturations(c.matched, 0.5, 4.0);
    let (rough_sharp, rough_wide) = saturations(c.rough, 0.5, 4.0);
    let (disparity, cost) = (c.disparity / (c.disparity + 16.0), c.cost / (c.cost + 3.0));
    [
        step_sharp,
        step_wide,
        moved_sharp,
        moved_wide,
        matched_sharp,
        matched_wide,
        rough_sharp,
        rough_wide,
        c.textured,
        disparity,
        iterations,
        c.cost * (1.0 / CENSUS_BITS),
        cost,
        c.margin * (1.0 / CENSUS_BITS),
    ]
}

/// `x / (x + a)` and `x / (x + b)` (`x >= 0`) with one division: divisions are the map's
/// costliest operation.
#[inline(always)]
fn saturations(x: f32, a: f32, b: f32) -> (f32, f32) {
    let (xa, xb) = (x + a, x + b);
    let inverse = 1.0 / (xa * xb);
    (x * xb * inverse, x * xa * inverse)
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
    /// Both images' census codes at frame resolution, the local match's (None: it is off).
    pub codes: Option<(&'a [u32], &'a [u32])>,
    /// Steps that ran.
    pub iterations: u32,
}

/// The confidence stage: its model and the scratch it owns at one frame size (no allocation
/// per frame after the first of a size).
///
/// The map is evaluated once per 2x2 block, at its first pixel with a valid answer (the
/// block's representative; the top-left one when none is), and each valid pixel of the block
/// takes that value (an invalid one, 0): a quarter of the per-pixel work, toward issue 32's
/// budget of 2 ms per KITTI frame on 2 cores (benches/micro.rs `confidence_map` measures it).
/// [`Self::features_at`] gives a pixel its block's features, so the
/// fit sees what the map computes.
#[derive(Debug, Clone)]
pub struct ConfidenceMap {
    model: ConfidenceModel,
    /// Per frame column and row, its feature column and row.
    columns: Vec<u32>,
    cell_rows: Vec<u32>,
    /// Per feature cell, |s Δ| and |D − D₀| in frame pixels.
    step: Vec<f32>,
    moved: Vec<f32>,
    /// Per block, the horizontal sums over 3 blocks of the census cost and margin at the
    /// representative's answer (the 3x3 means' first half; each row of blocks takes the
    /// vertical half when it is mapped, so that no pass over the frame runs alone). The
    /// costs themselves live one block row at a time in the thread's [`BlockRow`]: a frame
    /// of them would be written and read back once more (the map is memory-bound).
    cost_sums: Vec<f32>,
    margin_sums: Vec<f32>,
    /// Per block, its representative's offset: bit 0 the column, bit 1 the row.
    reps: Vec<u8>,
    /// Per thread, one row of blocks: the representatives' cues, and the map's values.
    rows: [BlockRow; 2],
    size: (usize, usize),
}

/// One row of blocks' representative cues, structure of arrays (what the vector loops read
/// and write).
#[derive(Debug, Clone, Default)]
struct BlockRow {
    centre: Vec<f32>,
    left: Vec<f32>,
    right: Vec<f32>,
    up: Vec<f32>,
    down: Vec<f32>,
    before: Vec<f32>,
    textured: Vec<f32>,
    step: Vec<f32>,
    moved: Vec<f32>,
    /// The census cost's and margin's 3x3 means (in the first pass, the block row's raw
    /// costs and margins: [`block_cues`]' scratch).
    cost: Vec<f32>,
    margin: Vec<f32>,
    out: Vec<f32>,
    /// `out` per frame column ([`widen`]).
    widened: Vec<f32>,
}

impl BlockRow {
    /// Sized for a frame `width` wide.
    fn resize(&mut self, width: usize) {
        let blocks = width.div_ceil(2);
        self.widened.resize(width, 0.0);
        for v in [
            &mut self.centre,
            &mut self.left,
            &mut self.right,
            &mut self.up,
            &mut self.down,
            &mut self.before,
            &mut self.textured,
            &mut self.step,
            &mut self.moved,
            &mut self.cost,
            &mut self.margin,
            &mut self.out,
        ] {
            v.resize(blocks, 0.0);
        }
    }

    /// Block `i`'s cues from a [`Representative`] (the frame's edge blocks).
    fn set(&mut self, i: usize, r: &Representative) {
        (self.centre[i], self.left[i], self.right[i], self.up[i], self.down[i], self.before[i]) =
            (r.centre, r.left, r.right, r.up, r.down, r.before);
        (self.textured[i], self.step[i], self.moved[i]) = (r.mapped.textured, r.mapped.step, r.mapped.moved);
        (self.cost[i], self.margin[i]) = (r.mapped.cost, r.mapped.margin);
    }
}

/// A representative's cues that come from maps.
#[derive(Debug, Clone, Copy, Default)]
struct Mapped {
    step: f32,
    moved: f32,
    textured: f32,
    cost: f32,
    margin: f32,
}

impl ConfidenceMap {
    /// The stage for `model`.
    pub fn new(model: ConfidenceModel) -> Self {
        Self {
            model,
            columns: Vec::new(),
            cell_rows: Vec::new(),
            step: Vec::new(),
            moved: Vec::new(),
            cost_sums: Vec::new(),
            margin_sums: Vec::new(),
            reps: Vec::new(),
            rows: Default::default(),
            size: (0, 0),
        }
    }

    /// The model it evaluates.
    pub fn model(&self) -> &ConfidenceModel {
        &self.model
    }

    /// Writes the confidence of `cues`' answer into `out` (frame size), on this thread.
    pub fn compute(&mut self, cues: &FrameCues<'_>, out: &mut [f32]) {
        self.compute_on(cues, out, None);
    }

    /// [`Self::compute`], its bands of block rows shared with `helper`'s thread (the same bits).
    pub fn compute_on(&mut self, cues: &FrameCues<'_>, out: &mut [f32], helper: Option<&PixelHelper>) {
        let (w, h) = (cues.width, cues.height);
        assert_eq!(out.len(), w * h, "confidence buffer of the frame's size");
        assert_eq!(cues.disparity.len(), w * h, "answer of the frame's size");
        if w == 0 || h == 0 {
            return;
        }
        let weights = if cues.motion.is_some() { self.model.network } else { self.model.prefill };
        let iterations = iterations_feature(cues.iterations);
        let scale = self.prepare(cues);
        let (bw, bh) = (w.div_ceil(2), h.div_ceil(2));
        let blocks = bw * bh;
        self.reps.resize(blocks, 0);
        for v in [&mut self.cost_sums, &mut self.margin_sums] {
            v.resize(blocks, 0.0);
        }
        for row in &mut self.rows {
            row.resize(w);
        }
        let band = bh.div_ceil(BANDS);
        let scratch: [Mutex<&mut BlockRow>; 2] = {
            let [a, b] = &mut self.rows;
            [Mutex::new(a), Mutex::new(b)]
        };
        // Each block's representative and census cues, a band of block rows per chunk.
        {
            let mut reps = self.reps.chunks_mut(band * bw);
            let (mut cost_sums, mut margin_sums) =
                (self.cost_sums.chunks_mut(band * bw), self.margin_sums.chunks_mut(band * bw));
            let mut next = || {
                Some(BlockBand {
                    reps: reps.next()?,
                    cost_sums: cost_sums.next()?,
                    margin_sums: margin_sums.next()?,
                })
            };
            let parts: [Mutex<Option<BlockBand<'_>>>; BANDS] = std::array::from_fn(|_| Mutex::new(next()));
            share_on(helper, BANDS, |worker, k| {
                let Some(b) = lock(&parts[k]).take() else { return };
                let row = &mut **lock(&scratch[worker.index()]);
                block_cues(cues.disparity, cues.codes, w, k * band, b, &mut row.cost, &mut row.margin);
            });
        }
        // The map, a band of block rows (two frame rows each) per chunk.
        let maps = Maps {
            columns: &self.columns,
            cell_rows: &self.cell_rows,
            step: &self.step,
            moved: &self.moved,
            cost_sums: &self.cost_sums,
            margin_sums: &self.margin_sums,
        };
        let mut bands = out.chunks_mut(2 * band * w);
        let outs: [Mutex<Option<&mut [f32]>>; BANDS] = std::array::from_fn(|_| Mutex::new(bands.next()));
        let (reps, scale) = (&self.reps[..], scale);
        share_on(helper, BANDS, |worker, k| {
            let Some(out) = lock(&outs[k]).take() else { return };
            let row = &mut **lock(&scratch[worker.index()]);
            for j in k * band..((k + 1) * band).min(bh) {
                let at = 2 * (j - k * band) * w;
                let end = (at + 2 * w).min(out.len());
                map_block_row(cues, &maps, scale, reps, j, row, &weights, iterations, &mut out[at..end]);
            }
        });
    }

    /// The features pixel `(x, y)` is scored with: its block's (for the fit: the values
    /// [`Self::compute`] uses; `None` where the pixel's or its block's answer is invalid).
    /// Call [`Self::compute`] on the frame first.
    pub fn features_at(&self, cues: &FrameCues<'_>, x: usize, y: usize) -> Option<[f32; FEATURES]> {
        if !valid(cues.disparity[y * cues.width + x]) {
            return None;
        }
        let scale = cues.motion.map(|m| (cues.padding.padded_width() / m.feature_width.max(1)).max(1));
        let maps = Maps {
            columns: &self.columns,
            cell_rows: &self.cell_rows,
            step: &self.step,
            moved: &self.moved,
            cost_sums: &self.cost_sums,
            margin_sums: &self.margin_sums,
        };
        let (i, j) = (x / 2, y / 2);
        let at = self.reps[j * cues.width.div_ceil(2) + i];
        let c = representative(cues, scale, &maps, at, i, j);
        valid(c.centre).then(|| features(&c.cues(), iterations_feature(cues.iterations)))
    }

    /// Fills the per-cell motion cues and the block columns' cells; returns the feature scale
    /// (None for a pre-fill).
    fn prepare(&mut self, cues: &FrameCues<'_>) -> Option<usize> {
        let m = cues.motion?;
        let s = (cues.padding.padded_width() / m.feature_width.max(1)).max(1);
        if self.size != (cues.width, cues.height) || self.columns.len() != cues.width {
            self.columns = (0..cues.width)
                .map(|x| (((x + cues.padding.left) / s).min(m.feature_width - 1)) as u32)
                .collect();
            self.cell_rows = (0..cues.height)
                .map(|y| (((y + cues.padding.top) / s).min(m.feature_height - 1)) as u32)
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

/// A band of block rows' representatives and their census costs' and margins' horizontal sums.
struct BlockBand<'a> {
    reps: &'a mut [u8],
    cost_sums: &'a mut [f32],
    margin_sums: &'a mut [f32],
}

/// Block row `j`'s map into `out` (its one or two frame rows), with `row` as scratch.
#[allow(clippy::too_many_arguments)]
fn map_block_row(
    cues: &FrameCues<'_>,
    maps: &Maps<'_>,
    scale: Option<usize>,
    reps: &[u8],
    j: usize,
    row: &mut BlockRow,
    weights: &Weights,
    iterations: f32,
    out: &mut [f32],
) {
    let (w, h) = (cues.width, cues.height);
    let bw = w.div_ceil(2);
    let (y0, y1) = (2 * j, (2 * j + 1).min(h - 1));
    let d = cues.disparity;
    let rows = FrameRows {
        above: frame_row(d, w, y0.saturating_sub(1)),
        top: frame_row(d, w, y0),
        bottom: frame_row(d, w, y1),
        below: frame_row(d, w, (y1 + 1).min(h - 1)),
        before: cues.before_match.map(|b| (frame_row(b, w, y0), frame_row(b, w, y1))),
        textured: cues.textured.map(|t| (frame_row(t, w, y0), frame_row(t, w, y1))),
    };
    let reps = &reps[j * bw..(j + 1) * bw];
    // Blocks whose neighbours are all inside the frame take the vector path, the edge blocks
    // `representative` (the same values).
    let interior = 1..if w >= 5 { (w - 3) / 2 + 1 } else { 1 };
    gather_interior(&rows, reps, interior.clone(), row);
    for i in (0..interior.start).chain(interior.end.max(interior.start)..bw) {
        row.set(i, &representative(cues, scale, maps, reps[i], i, j));
    }
    if let (Some(_), Some(m)) = (scale, cues.motion) {
        for (i, &at) in reps.iter().enumerate() {
            let x = (2 * i + (at & 1) as usize).min(w - 1);
            let y = if at >> 1 == 1 { y1 } else { y0 };
            let cell = maps.cell_rows[y] as usize * m.feature_width + maps.columns[x] as usize;
            (row.step[i], row.moved[i]) = (maps.step[cell], maps.moved[cell]);
        }
    } else {
        row.step.fill(0.0);
        row.moved.fill(0.0);
    }
    if cues.codes.is_some() {
        let bh = h.div_ceil(2);
        let (above, centre, below) = (j.saturating_sub(1), j, (j + 1).min(bh - 1));
        for (sums, mean) in [(maps.cost_sums, &mut row.cost), (maps.margin_sums, &mut row.margin)] {
            let [a, c, b] = [above, centre, below].map(|j| frame_row(sums, bw, j));
            mean3(a, c, b, mean);
        }
    } else {
        // Without the census codes, every block has the largest cost and no margin.
        row.cost.fill(CENSUS_BITS);
        row.margin.fill(0.0);
    }
    confidence_row(row, weights, iterations);
    widen(&row.out, &mut row.widened);
    for (d, o) in d[y0 * w..].chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        spread_row(d, &row.widened, o);
    }
}

/// A block's representative: its answer, its four neighbours', the answer before the local
/// match and the mapped cues.
struct Representative {
    centre: f32,
    left: f32,
    right: f32,
    up: f32,
    down: f32,
    before: f32,
    mapped: Mapped,
}

impl Representative {
    /// Its [`Cues`] (the same arithmetic as [`pixel_confidence`]).
    #[inline(always)]
    fn cues(&self) -> Cues {
        cues_of(self.centre, self.left, self.right, self.up, self.down, self.before, self.mapped)
    }
}

/// The maps [`ConfidenceMap::prepare`] and the first pass of [`ConfidenceMap::compute_on`] made.
struct Maps<'a> {
    columns: &'a [u32],
    cell_rows: &'a [u32],
    step: &'a [f32],
    moved: &'a [f32],
    /// Per block, the census cost's and margin's horizontal sums over 3 blocks.
    cost_sums: &'a [f32],
    margin_sums: &'a [f32],
}

/// The representative of block `(i, j)` (at offset `at`, [`block_cues`]'), from
/// the frame and the maps.
#[inline(always)]
fn representative(
    cues: &FrameCues<'_>,
    scale: Option<usize>,
    maps: &Maps<'_>,
    at: u8,
    i: usize,
    j: usize,
) -> Representative {
    let (w, h) = (cues.width, cues.height);
    let (x, y) = ((2 * i + (at & 1) as usize).min(w - 1), (2 * j + (at >> 1) as usize).min(h - 1));
    let (columns, step, moved) = (maps.columns, maps.step, maps.moved);
    let d = cues.disparity;
    let at = |x: usize, y: usize| d[y * w + x];
    let (step, moved) = match (scale, cues.motion) {
        (Some(_), Some(m)) => {
            let cell = maps.cell_rows[y] as usize * m.feature_width + columns[x] as usize;
            (step[cell], moved[cell])
        }
        _ => (0.0, 0.0),
    };
    let (bw, bh) = (w.div_ceil(2), h.div_ceil(2));
    let mean = |sums: &[f32]| {
        let [a, c, b] = [j.saturating_sub(1), j, (j + 1).min(bh - 1)].map(|j| sums[j * bw + i]);
        // The arithmetic of `mean3`.
        (a + c + b) * (1.0 / 9.0)
    };
    let (cost, margin) = match cues.codes {
        Some(_) => (mean(maps.cost_sums), mean(maps.margin_sums)),
        None => (CENSUS_BITS, 0.0),
    };
    Representative {
        centre: at(x, y),
        left: at(x.saturating_sub(1), y),
        right: at((x + 1).min(w - 1), y),
        up: at(x, y.saturating_sub(1)),
        down: at(x, (y + 1).min(h - 1)),
        // Without the match, the answer is its own "before": no change.
        before: cues.before_match.map_or(at(x, y), |b| b[y * w + x]),
        mapped: Mapped {
            step,
            moved,
            textured: cues.textured.map_or(1.0, |t| if t[y * w + x] { 1.0 } else { 0.0 }),
            cost,
            margin,
        },
    }
}

/// A block's representative from its four pixels' answers (top-left, top-right, bottom-left,
/// bottom-right) as an offset (bit 0 the column, bit 1 the row): the first valid one in row
/// order; the top-left one when none is. Branch-free (the vector loops inline it).
#[inline(always)]
fn representative_offset(a: f32, b: f32, c: f32, d: f32) -> u8 {
    let (va, vb, vc, vd) = (valid(a), valid(b), valid(c), valid(d));
    let bottom = !va & !vb & (vc | vd);
    let right = (!va & vb) | (bottom & !vc & vd);
    right as u8 | (bottom as u8) << 1
}

crate::simd::multiversioned! {
/// Each block's [`representative_offset`] and, with the census codes, its [`census_costs`]'
/// [`sums3`], for `band`'s block rows from `first` on: one block row at a time, so that the
/// census reads the answer's rows while they are still in cache (`cost`, `margin`: one block
/// row of scratch).
fn block_cues(d: &[f32], codes: Option<(&[u32], &[u32])>, w: usize, first: usize, band: BlockBand<'_>, cost: &mut [f32], margin: &mut [f32]) {
    let (bw, h) = (w.div_ceil(2), d.len() / w);
    let rows = band.reps.chunks_exact_mut(bw).zip(band.cost_sums.chunks_exact_mut(bw)).zip(band.margin_sums.chunks_exact_mut(bw));
    for (j, ((reps, cost_sums), margin_sums)) in (first..).zip(rows) {
        let (y0, y1) = (2 * j, (2 * j + 1).min(h - 1));
        let (top, bottom) = (frame_row(d, w, y0), frame_row(d, w, y1));
        let pairs = w / 2;
        // Pairs of columns, not indices: the loop vectorises without bounds checks.
        for ((r, t), b) in reps[..pairs].iter_mut().zip(top.chunks_exact(2)).zip(bottom.chunks_exact(2)) {
            *r = representative_offset(t[0], t[1], b[0], b[1]);
        }
        if pairs < bw {
            // An odd width: the last block is one column wide.
            let x = w - 1;
            reps[pairs] = representative_offset(top[x], top[x], bottom[x], bottom[x]);
        }
        if let Some((left, right)) = codes {
            let rows = [(top, frame_row(left, w, y0), frame_row(right, w, y0)), (bottom, frame_row(left, w, y1), frame_row(right, w, y1))];
            census_costs(rows, w, reps, cost, margin);
            sums3(cost, cost_sums);
            sums3(margin, margin_sums);
        }
    }
}
}

/// At each block's representative of one block row (`reps`; `rows`: the answer's, the left
/// and the right codes' top and bottom rows), the census Hamming cost of the left code
/// against the right one at the rounded answer, and the better of the costs at ±1 px less it
/// (an answer off the frame, or invalid: the largest cost, no margin). The row is chosen by a
/// branch, not a select: nearly every block's representative is its top-left pixel, and the
/// right code's loads depend on the answer, so the loop is scalar either way.
#[inline(always)]
fn census_costs(
    rows: [(&[f32], &[u32], &[u32]); 2],
    w: usize,
    reps: &[u8],
    cost: &mut [f32],
    margin: &mut [f32],
) {
    for (i, ((c, m), &at)) in cost.iter_mut().zip(margin.iter_mut()).zip(reps).enumerate() {
        let (d, left, right) = rows[(at >> 1) as usize];
        let x = (2 * i + (at & 1) as usize).min(w - 1);
        let (dx, code) = (d[x], left[x]);
        // Clamped into 0..=w + 1 so the casts cannot wrap; out of the frame is "no match".
        let shift = if valid(dx) { (dx + 0.5).min(w as f32 + 1.0) as usize } else { w + 1 };
        let xr = x.wrapping_sub(shift);
        // Selects, not branches: whether the match is inside the frame varies with the answer.
        let hamming = |x: usize| {
            let inside = x < right.len();
            let other = right[if inside { x } else { 0 }];
            if inside {
                (code ^ other).count_ones() as f32
            } else {
                CENSUS_BITS
            }
        };
        let here = hamming(xr);
        let beside = hamming(xr.wrapping_sub(1)).min(hamming(xr.wrapping_add(1)));
        *c = here;
        *m = if shift <= w { beside - here } else { 0.0 };
    }
}

/// Row `y` of a `w`-wide frame.
#[inline(always)]
fn frame_row<T>(frame: &[T], w: usize, y: usize) -> &[T] {
    &frame[y * w..(y + 1) * w]
}

/// The frame rows a row of blocks reads: the answer's rows above, at and below its two, and
/// the optional maps' two.
struct FrameRows<'a> {
    above: &'a [f32],
    top: &'a [f32],
    bottom: &'a [f32],
    below: &'a [f32],
    before: Option<(&'a [f32], &'a [f32])>,
    textured: Option<(&'a [bool], &'a [bool])>,
}

/// Of a block's four pixels' values, the representative's (`at`, [`representative_offset`]).
#[inline(always)]
fn pick<T: Copy>(at: u8, top_left: T, top_right: T, bottom_left: T, bottom_right: T) -> T {
    let top = if at & 1 == 1 { top_right } else { top_left };
    let bottom = if at & 1 == 1 { bottom_right } else { bottom_left };
    if at >> 1 == 1 {
        bottom
    } else {
        top
    }
}

/// The representatives' answers and pixel cues of the blocks in `blocks` (each with its
/// neighbours inside the frame: `1 <= i` and `2 i + 2 < w`) into `out` (the same values as
/// [`representative`]).
fn gather_interior(rows: &FrameRows<'_>, reps: &[u8], blocks: std::ops::Range<usize>, out: &mut BlockRow) {
    if blocks.is_empty() {
        return;
    }
    gather_answers(rows.above, rows.top, rows.bottom, rows.below, reps, blocks.clone(), out);
    let (centre, before) = (&out.centre[blocks.clone()], &mut out.before[blocks.clone()]);
    match rows.before {
        Some((top, bottom)) => gather_map(top, bottom, &reps[blocks.clone()], blocks.start, before),
        // Without the match, the answer is its own "before": no change.
        None => before.copy_from_slice(centre),
    }
    let textured = &mut out.textured[blocks.clone()];
    match rows.textured {
        Some((top, bottom)) => gather_flags(top, bottom, &reps[blocks.clone()], blocks.start, textured),
        None => textured.fill(1.0),
    }
}

crate::simd::multiversioned! {
/// [`gather_interior`]'s answers: each representative's and its four neighbours'.
#[allow(clippy::too_many_arguments)]
fn gather_answers(above: &[f32], top: &[f32], bottom: &[f32], below: &[f32], reps: &[u8], blocks: std::ops::Range<usize>, out: &mut BlockRow) {
    for i in blocks {
        let (x, at) = (2 * i, reps[i]);
        let (a, b, c, d) = (top[x], top[x + 1], bottom[x], bottom[x + 1]);
        out.centre[i] = pick(at, a, b, c, d);
        out.left[i] = pick(at, top[x - 1], a, bottom[x - 1], c);
        out.right[i] = pick(at, b, top[x + 2], d, bottom[x + 2]);
        out.up[i] = pick(at, above[x], above[x + 1], a, b);
        out.down[i] = pick(at, c, d, below[x], below[x + 1]);
    }
}
}

crate::simd::multiversioned! {
/// A map's value at each representative (`reps[k]` the offset of block `first + k`).
fn gather_map(top: &[f32], bottom: &[f32], reps: &[u8], first: usize, out: &mut [f32]) {
    for (k, (o, &at)) in out.iter_mut().zip(reps).enumerate() {
        let x = 2 * (first + k);
        *o = pick(at, top[x], top[x + 1], bottom[x], bottom[x + 1]);
    }
}
}

/// The horizontal sums over 3 of a row `v` into `out`, the edge values repeated beyond it:
/// the first half of a 3x3 mean ([`mean3`] the second). Inlined into [`block_cues`]' copies.
#[inline(always)]
fn sums3(v: &[f32], out: &mut [f32]) {
    let w = v.len().min(out.len());
    if w < 2 {
        if w == 1 {
            out[0] = 3.0 * v[0];
        }
        return;
    }
    out[0] = v[0] + v[0] + v[1];
    for x in 1..w - 1 {
        out[x] = v[x - 1] + v[x] + v[x + 1];
    }
    out[w - 1] = v[w - 2] + v[w - 1] + v[w - 1];
}

crate::simd::multiversioned! {
/// [`gather_map`] of a mask, as 0 or 1.
fn gather_flags(top: &[bool], bottom: &[bool], reps: &[u8], first: usize, out: &mut [f32]) {
    for (k, (o, &at)) in out.iter_mut().zip(reps).enumerate() {
        let x = 2 * (first + k);
        *o = pick(at, top[x] as u8, top[x + 1] as u8, bottom[x] as u8, bottom[x + 1] as u8) as f32;
    }
}
}

crate::simd::multiversioned! {
/// A row of 3x3 means from the [`sums3`] rows above, at and below it.
fn mean3(above: &[f32], centre: &[f32], below: &[f32], out: &mut [f32]) {
    for (((o, a), c), b) in out.iter_mut().zip(above).zip(centre).zip(below) {
        *o = (a + c + b) * (1.0 / 9.0);
    }
}
}

crate::simd::multiversioned! {
/// Each block's value twice, once per frame column (`out`: the frame's width): the block
/// row's two frame rows then read their values contiguously ([`spread_row`]).
fn widen(blocks: &[f32], out: &mut [f32]) {
    for (o, &b) in out.chunks_exact_mut(2).zip(blocks) {
        o[0] = b;
        o[1] = b;
    }
    if out.len() % 2 == 1 {
        // An odd width: the last block is one column wide.
        let x = out.len() - 1;
        out[x] = blocks[x / 2];
    }
}
}

crate::simd::multiversioned! {
/// A frame row of the map from its [`widen`]ed blocks' values: each valid pixel its block's,
/// 0 elsewhere.
fn spread_row(d: &[f32], widened: &[f32], out: &mut [f32]) {
    for ((o, &d), &b) in out.iter_mut().zip(d).zip(widened) {
        *o = if valid(d) { b } else { 0.0 };
    }
}
}

/// Whether a disparity is an answer (> 0, finite).
#[inline(always)]
fn valid(d: f32) -> bool {
    // `&`, not `&&`: no branch between the two compares, so the vector loops keep a lane mask.
    (d > 0.0) & (d.abs() < f32::INFINITY)
}

/// A neighbour's disparity, or `centre` where the neighbour has none.
#[inline(always)]
fn or_centre(v: f32, centre: f32) -> f32 {
    if valid(v) {
        v
    } else {
        centre
    }
}

/// A representative's [`Cues`] from its answer, its neighbours', the answer before the match
/// and the mapped cues.
#[inline(always)]
fn cues_of(c: f32, left: f32, right: f32, up: f32, down: f32, b: f32, m: Mapped) -> Cues {
    let horizontal = (or_centre(right, c) - or_centre(left, c)).abs();
    let vertical = (or_centre(down, c) - or_centre(up, c)).abs();
    Cues {
        step: m.step,
        moved: m.moved,
        matched: if b.abs() < f32::INFINITY { (c - b).abs() } else { 0.0 },
        rough: 0.5 * horizontal.max(vertical),
        textured: m.textured,
        disparity: c,
        cost: m.cost,
        margin: m.margin,
    }
}

/// One block of [`confidence_row`] (a function, not a closure: closures are not inlined into
/// the vector copies, and do not get their instruction sets).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pixel_confidence(
    c: f32,
    left: f32,
    right: f32,
    up: f32,
    down: f32,
    b: f32,
    m: Mapped,
    weights: &Weights,
    iterations: f32,
) -> f32 {
    let p = probability(weights, &features(&cues_of(c, left, right, up, down, b, m), iterations));
    if valid(c) {
        p
    } else {
        0.0
    }
}

crate::simd::multiversioned! {
/// One row of blocks (`simd::multiversioned!`): the same values as [`features`] and
/// [`probability`] at each representative, into `row.out`.
fn confidence_row(row: &mut BlockRow, weights: &Weights, iterations: f32) {
    let k = row.out.len();
    let (c, l, r, u, d, b) = (&row.centre[..k], &row.left[..k], &row.right[..k], &row.up[..k], &row.down[..k], &row.before[..k]);
    let (t, s, m, cost, margin) = (&row.textured[..k], &row.step[..k], &row.moved[..k], &row.cost[..k], &row.margin[..k]);
    for (i, out) in row.out.iter_mut().enumerate() {
        let mapped = Mapped { step: s[i], moved: m[i], textured: t[i], cost: cost[i], margin: margin[i] };
        *out = pixel_confidence(c[i], l[i], r[i], u[i], d[i], b[i], mapped, weights, iterations);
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
            codes: None,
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
            codes: None,
            iterations: 3,
        };
        let mut out = vec![0.0; w * h];
        map.compute(&cues, &mut out);
        let (moving, edge, calm) = (out[w + 1], out[5 * w + 8], out[5 * w + 13]);
        assert!(moving < calm && edge < calm, "{moving} {edge} {calm}");
        // The fit's features are the map's.
        let f = map.features_at(&cues, 1, 1).expect("valid");
        assert_eq!(probability(&weights, &f), moving);
        assert!((f[0] - 4.0 / 4.25).abs() < 1e-6, "|Δ| = 1 feature px = 4 frame px: {}", f[0]);
    }

    #[test]
    fn the_census_cue_tells_a_matching_answer_from_a_wrong_one() {
        // The right image is the left shifted by 3 px: codes agree at d = 3, not at d = 6.
        let (w, h) = (32, 6);
        let code = |x: usize, y: usize| ((x * 2_654_435_761 + y * 40_503) as u32 >> 4) & 0xFF_FFFF;
        let left: Vec<u32> = (0..w * h).map(|i| code(i % w, i / w)).collect();
        let right: Vec<u32> = (0..w * h).map(|i| code(i % w + 3, i / w)).collect();
        let score = |d: f32| {
            let disparity = vec![d; w * h];
            let mut map = ConfidenceMap::new(model(Weights::ZERO));
            let cues = FrameCues {
                disparity: &disparity,
                width: w,
                height: h,
                motion: None,
                padding: Padding::new(w, h, 1),
                before_match: None,
                textured: None,
                codes: Some((&left, &right)),
                iterations: 0,
            };
            map.compute(&cues, &mut vec![0.0; w * h]);
            map.features_at(&cues, 16, 3).expect("valid")
        };
        let (right_answer, wrong_answer) = (score(3.0), score(6.0));
        assert_eq!(right_answer[11], 0.0, "no cost where the answer matches");
        assert!(right_answer[13] > 0.1, "its neighbours match worse: {}", right_answer[13]);
        assert!(wrong_answer[11] > 0.2 && wrong_answer[13] < right_answer[13], "{wrong_answer:?}");
    }

    #[test]
    fn the_vector_path_gives_every_pixel_its_blocks_features() {
        // Odd sizes, holes, every cue present: the map equals the model at `features_at`'s
        // features, pixel for pixel, bit for bit (edge blocks and interior ones alike).
        let (w, h) = (61, 23);
        let mut seed = 0x2545_f491_u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        let d: Vec<f32> = (0..w * h)
            .map(|_| match next() % 7 {
                0 => 0.0,
                1 => f32::NAN,
                _ => (next() % 4000) as f32 * 0.01 + 0.5,
            })
            .collect();
        let before: Vec<f32> = d.iter().map(|v| v + (next() % 300) as f32 * 0.01).collect();
        let textured: Vec<bool> = (0..w * h).map(|_| next() % 3 != 0).collect();
        let left: Vec<u32> = (0..w * h).map(|_| next() & 0xFF_FFFF).collect();
        let right: Vec<u32> = (0..w * h).map(|_| next() & 0xFF_FFFF).collect();
        let padding = Padding::new(w, h, 8);
        let (fw, fh) = (padding.padded_width() / 4, padding.padded_height() / 4);
        let current: Vec<f32> = (0..fw * fh).map(|_| (next() % 100) as f32 * 0.1).collect();
        let start: Vec<f32> = (0..fw * fh).map(|_| (next() % 100) as f32 * 0.1).collect();
        let delta: Vec<f32> = (0..fw * fh).map(|_| (next() % 100) as f32 * 0.01).collect();
        let motion = Motion {
            current: &current,
            start: &start,
            last_delta: &delta,
            last_scale: 1.0,
            steps: 2,
            feature_width: fw,
            feature_height: fh,
        };
        let mut weights = Weights { bias: 1.0, weights: [0.0; FEATURES] };
        for (k, v) in weights.weights.iter_mut().enumerate() {
            *v = (k as f32 - 6.5) * 0.3;
        }
        let mut map = ConfidenceMap::new(model(weights));
        for with_maps in [true, false] {
            let cues = FrameCues {
                disparity: &d,
                width: w,
                height: h,
                motion: with_maps.then_some(motion),
                padding,
                before_match: with_maps.then_some(&before[..]),
                textured: with_maps.then_some(&textured[..]),
                codes: with_maps.then_some((&left[..], &right[..])),
                iterations: 2,
            };
            let mut out = vec![-1.0; w * h];
            map.compute(&cues, &mut out);
            // Shared with a helper thread: the same bits.
            let helper = PixelHelper::spawn().expect("helper thread");
            let mut shared = vec![-1.0; w * h];
            map.compute_on(&cues, &mut shared, Some(&helper));
            assert!(out.iter().zip(&shared).all(|(a, b)| a.to_bits() == b.to_bits()));
            let w8 = if with_maps { weights } else { map.model().prefill };
            for y in 0..h {
                for x in 0..w {
                    let want = map.features_at(&cues, x, y).map_or(0.0, |f| probability(&w8, &f));
                    assert_eq!(out[y * w + x].to_bits(), want.to_bits(), "({x}, {y}) maps {with_maps}");
                }
            }
        }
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
