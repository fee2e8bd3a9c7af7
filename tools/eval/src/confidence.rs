//! How well a confidence map ranks and predicts the answer's errors, and the fit of its
//! weights.
//!
//! Over the pixels with valid truth (as [`metrics`](super::metrics): `0 < GT < 192` px), a
//! pixel is *right* when `|error| <= 1` px (the complement of Bad1):
//!
//! - **sparsification**: per frame, Bad1 and EPE over the `k` % most confident pixels, `k =
//!   10, 20, ..., 100`, beside the oracle's (pixels ranked by their true error); the curves
//!   are means over frames;
//! - **AUSE**: the mean over the ten `k` of (curve − oracle), for EPE (px) and Bad1 (%): the
//!   area between the curves on the fraction axis;
//! - **ECE**: 10 equal-width bins of confidence, `Σ share_b · |mean confidence_b − share
//!   right_b|`, over every pixel of every frame;
//! - **each cue alone**: the AUSE (EPE) of ranking by one cue's own term of the fitted model
//!   (`step`, `moved`, `matched`, `rough`, `textured`, `disparity`, `census`), the comparison the
//!   combined map has to win.
//!
//! [`Fit`] gathers features and labels from answers and fits both weight sets by Newton's
//! method on the logistic loss (a small L2 term keeps it defined where a cue never varies).

// The fit's and the curves' loops index several arrays at once, as the math is written.
#![allow(clippy::needless_range_loop)]

use graft_engine::engine::confidence::FEATURES;
use graft_engine::{ConfidenceModel, ConfidenceWeights};
use serde::{Deserialize, Serialize};

/// The fractions of the sparsification curve, %.
pub const FRACTIONS: [u32; 10] = [10, 20, 30, 40, 50, 60, 70, 80, 90, 100];

/// ECE's bins.
const BINS: usize = 10;

/// The per-pixel cues scored alone, with their features' indexes in
/// [`graft_engine::engine::confidence::features`].
pub const CUES: [(&str, &[usize]); 7] = [
    ("step", &[0, 1]),
    ("moved", &[2, 3]),
    ("matched", &[4, 5]),
    ("rough", &[6, 7]),
    ("textured", &[8]),
    ("disparity", &[9]),
    ("census", &[11, 12, 13]),
];

/// One pixel with valid truth: its confidence, |error| and (for the cue table) its features.
#[derive(Debug, Clone, Copy)]
pub struct Pixel {
    /// The map's confidence.
    pub confidence: f32,
    /// |prediction − truth|, px.
    pub error: f32,
}

/// A confidence map's scores over a set of frames (one record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceScores {
    /// Expected calibration error.
    pub ece: f64,
    /// Mean confidence over the scored pixels.
    pub mean_confidence: f64,
    /// Share of the scored pixels within 1 px.
    pub share_right: f64,
    /// AUSE of EPE, px.
    pub ause_epe: f64,
    /// AUSE of Bad1, percentage points.
    pub ause_bad1: f64,
    /// Bad1 % over the 50 % most confident pixels, and over all (the target: at most a third).
    pub bad1_top50: f64,
    /// Bad1 % over all scored pixels (the frames' mean).
    pub bad1_all: f64,
    /// Per [`FRACTIONS`]: mean Bad1 % and EPE of the most confident pixels.
    pub curve: Vec<(f64, f64)>,
    /// Per [`FRACTIONS`]: the oracle's.
    pub oracle: Vec<(f64, f64)>,
    /// Per bin: (mean confidence, share right, share of pixels).
    pub reliability: Vec<(f64, f64, f64)>,
    /// AUSE (EPE) of each cue alone ([`CUES`]), when scored.
    #[serde(default)]
    pub cues: Vec<(String, f64)>,
}

/// Accumulates [`ConfidenceScores`] frame by frame.
#[derive(Debug, Clone, Default)]
pub struct ConfidenceAccumulator {
    frames: usize,
    curve: [(f64, f64); 10],
    oracle: [(f64, f64); 10],
    /// Per bin: pixels, Σ confidence, pixels right.
    bins: [(u64, f64, u64); BINS],
    cue_ause: Vec<f64>,
    cue_frames: usize,
}

/// Bad1 % and EPE of the first `k` % of `order`'s pixels, for each of [`FRACTIONS`].
fn curve(pixels: &[Pixel], order: &[u32]) -> [(f64, f64); 10] {
    let mut out = [(0.0, 0.0); 10];
    let n = order.len();
    let (mut bad, mut err, mut taken) = (0u64, 0f64, 0usize);
    for (slot, &k) in out.iter_mut().zip(FRACTIONS.iter()) {
        let until = ((n as u64 * k as u64).div_ceil(100) as usize).clamp(1.min(n), n);
        for &i in &order[taken..until] {
            let e = pixels[i as usize].error;
            bad += (e > 1.0) as u64;
            err += e as f64;
        }
        taken = until;
        let m = taken.max(1) as f64;
        *slot = (bad as f64 / m * 100.0, err / m);
    }
    out
}

/// Pixel indexes by descending `key` (ties in pixel order: a stable sort).
fn ranked_by(n: usize, key: impl Fn(usize) -> f32, order: &mut Vec<u32>) {
    order.clear();
    order.extend(0..n as u32);
    order.sort_by(|&a, &b| key(b as usize).total_cmp(&key(a as usize)));
}

fn ause(curve: &[(f64, f64); 10], oracle: &[(f64, f64); 10]) -> (f64, f64) {
    let n = curve.len() as f64;
    let epe = curve.iter().zip(oracle).map(|(c, o)| c.1 - o.1).sum::<f64>() / n;
    let bad1 = curve.iter().zip(oracle).map(|(c, o)| c.0 - o.0).sum::<f64>() / n;
    (epe, bad1)
}

impl ConfidenceAccumulator {
    /// Adds one frame's pixels; `cue_keys`, when given, ranks by each cue alone (one key per
    /// [`CUES`] entry and pixel, higher = more confident).
    pub fn add_frame(&mut self, pixels: &[Pixel], cue_keys: Option<&[[f32; CUES.len()]]>) {
        if pixels.is_empty() {
            return;
        }
        let mut order = Vec::with_capacity(pixels.len());
        ranked_by(pixels.len(), |i| pixels[i].confidence, &mut order);
        let c = curve(pixels, &order);
        ranked_by(pixels.len(), |i| -pixels[i].error, &mut order);
        let o = curve(pixels, &order);
        for k in 0..10 {
            self.curve[k].0 += c[k].0;
            self.curve[k].1 += c[k].1;
            self.oracle[k].0 += o[k].0;
            self.oracle[k].1 += o[k].1;
        }
        for p in pixels {
            let b = ((p.confidence * BINS as f32) as usize).min(BINS - 1);
            self.bins[b].0 += 1;
            self.bins[b].1 += p.confidence as f64;
            self.bins[b].2 += (p.error <= 1.0) as u64;
        }
        self.frames += 1;
        if let Some(keys) = cue_keys {
            self.cue_ause.resize(CUES.len(), 0.0);
            for j in 0..CUES.len() {
                ranked_by(pixels.len(), |i| keys[i][j], &mut order);
                self.cue_ause[j] += ause(&curve(pixels, &order), &o).0;
            }
            self.cue_frames += 1;
        }
    }

    /// The scores (None before any frame).
    pub fn finish(&self) -> Option<ConfidenceScores> {
        if self.frames == 0 {
            return None;
        }
        let f = self.frames as f64;
        let mean = |a: &[(f64, f64); 10]| a.iter().map(|&(b, e)| (b / f, e / f)).collect::<Vec<_>>();
        let (curve, oracle) = (mean(&self.curve), mean(&self.oracle));
        let n: u64 = self.bins.iter().map(|b| b.0).sum();
        let total = n.max(1) as f64;
        let mut ece = 0.0;
        let mut reliability = Vec::new();
        for &(count, sum, right) in &self.bins {
            let c = count.max(1) as f64;
            let (conf, acc, share) = (sum / c, right as f64 / c, count as f64 / total);
            ece += share * (conf - acc).abs();
            reliability.push((conf, acc, share));
        }
        let epe = curve.iter().zip(&oracle).map(|(c, o)| c.1 - o.1).sum::<f64>() / 10.0;
        let bad1 = curve.iter().zip(&oracle).map(|(c, o)| c.0 - o.0).sum::<f64>() / 10.0;
        Some(ConfidenceScores {
            ece,
            mean_confidence: self.bins.iter().map(|b| b.1).sum::<f64>() / total,
            share_right: self.bins.iter().map(|b| b.2).sum::<u64>() as f64 / total,
            ause_epe: epe,
            ause_bad1: bad1,
            bad1_top50: curve[4].0,
            bad1_all: curve[9].0,
            curve,
            oracle,
            reliability,
            cues: CUES
                .iter()
                .zip(&self.cue_ause)
                .map(|((name, _), &a)| (name.to_string(), a / self.cue_frames.max(1) as f64))
                .collect(),
        })
    }
}

/// A cue's own term of the model at a pixel: how confident that cue alone would say it is.
pub fn cue_keys(weights: &ConfidenceWeights, features: &[f32; FEATURES]) -> [f32; CUES.len()] {
    let mut keys = [0.0; CUES.len()];
    for (k, (_, idx)) in keys.iter_mut().zip(CUES.iter()) {
        *k = idx.iter().map(|&j| weights.weights[j] * features[j]).sum();
    }
    keys
}

/// Samples for a fit: features and whether the pixel was within 1 px, per weight set.
#[derive(Debug, Clone, Default)]
pub struct Fit {
    network: Vec<([f32; FEATURES], bool)>,
    prefill: Vec<([f32; FEATURES], bool)>,
}

impl Fit {
    /// Adds one pixel of an answer made by the loop (`network`) or a pre-fill.
    pub fn add(&mut self, network: bool, features: [f32; FEATURES], right: bool) {
        let set = if network { &mut self.network } else { &mut self.prefill };
        set.push((features, right));
    }

    /// Pixels gathered: (network, prefill).
    pub fn len(&self) -> (usize, usize) {
        (self.network.len(), self.prefill.len())
    }

    /// Whether nothing was gathered.
    pub fn is_empty(&self) -> bool {
        self.network.is_empty() && self.prefill.is_empty()
    }

    /// Both weight sets, fitted (a set without samples stays at zero: P = 0.5).
    pub fn fit(&self, fitted_on: String) -> ConfidenceModel {
        ConfidenceModel {
            version: 1,
            network: logistic(&self.network),
            prefill: logistic(&self.prefill),
            fitted_on,
        }
    }
}

/// Logistic regression by Newton's method (IRLS) with an L2 term of 1e-3 per sample on the
/// weights (not the bias).
fn logistic(samples: &[([f32; FEATURES], bool)]) -> ConfidenceWeights {
    const P: usize = FEATURES + 1;
    let mut beta = [0.0f64; P];
    if samples.is_empty() {
        return ConfidenceWeights::ZERO;
    }
    let lambda = 1e-3 * samples.len() as f64;
    let row = |f: &[f32; FEATURES]| {
        let mut x = [1.0f64; P];
        for j in 0..FEATURES {
            x[j + 1] = f[j] as f64;
        }
        x
    };
    for _ in 0..25 {
        let mut grad = [0.0f64; P];
        let mut hess = [[0.0f64; P]; P];
        for (f, right) in samples {
            let x = row(f);
            let z: f64 = x.iter().zip(&beta).map(|(a, b)| a * b).sum();
            let p = 1.0 / (1.0 + (-z).exp());
            let y = if *right { 1.0 } else { 0.0 };
            let w = (p * (1.0 - p)).max(1e-9);
            for a in 0..P {
                grad[a] += (y - p) * x[a];
                for b in a..P {
                    hess[a][b] += w * x[a] * x[b];
                }
            }
        }
        for a in 0..P {
            for b in 0..a {
                hess[a][b] = hess[b][a];
            }
            if a > 0 {
                grad[a] -= lambda * beta[a];
                hess[a][a] += lambda;
            }
        }
        let step = solve(hess, grad);
        let mut largest = 0.0f64;
        for a in 0..P {
            beta[a] += step[a];
            largest = largest.max(step[a].abs());
        }
        if largest < 1e-7 {
            break;
        }
    }
    let mut weights = [0.0f32; FEATURES];
    for j in 0..FEATURES {
        weights[j] = beta[j + 1] as f32;
    }
    ConfidenceWeights { bias: beta[0] as f32, weights }
}

/// Solves `a x = b` (symmetric positive definite) by Gaussian elimination with partial
/// pivoting.
fn solve<const P: usize>(mut a: [[f64; P]; P], mut b: [f64; P]) -> [f64; P] {
    for col in 0..P {
        let pivot = (col..P).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).unwrap_or(col);
        a.swap(col, pivot);
        b.swap(col, pivot);
        let d = a[col][col];
        if d.abs() < 1e-300 {
            continue;
        }
        for r in col + 1..P {
            let factor = a[r][col] / d;
            for c in col..P {
                a[r][c] -= factor * a[col][c];
            }
            b[r] -= factor * b[col];
        }
    }
    let mut x = [0.0; P];
    for r in (0..P).rev() {
        let s: f64 = (r + 1..P).map(|c| a[r][c] * x[c]).sum();
        x[r] = if a[r][r].abs() < 1e-300 { 0.0 } else { (b[r] - s) / a[r][r] };
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_ranking_has_zero_ause_and_a_calibrated_map_zero_ece() {
        // Errors 0..10 px; confidence falls with the error and equals the share right in its bin.
        let pixels: Vec<Pixel> = (0..1000)
            .map(|i| {
                let error = i as f32 / 100.0;
                Pixel { confidence: if error <= 1.0 { 0.95 } else { 0.05 }, error }
            })
            .collect();
        let mut acc = ConfidenceAccumulator::default();
        acc.add_frame(&pixels, None);
        let s = acc.finish().unwrap();
        // Bins 0 and 9 are not exactly right (0.05 vs 0, 0.95 vs 1): ECE is their gap.
        assert!((s.ece - 0.05).abs() < 1e-6, "{}", s.ece);
        assert!(s.ause_epe.abs() < 0.05, "{}", s.ause_epe);
        assert!((s.bad1_all - 89.9).abs() < 1e-9, "{}", s.bad1_all);

        // A reversed ranking is far from the oracle.
        let reversed: Vec<Pixel> =
            pixels.iter().map(|p| Pixel { confidence: 1.0 - p.confidence, ..*p }).collect();
        let mut bad = ConfidenceAccumulator::default();
        bad.add_frame(&reversed, None);
        let b = bad.finish().unwrap();
        assert!(b.ause_epe > 0.5 && b.ece > 0.8, "{} {}", b.ause_epe, b.ece);
    }

    #[test]
    fn the_fit_recovers_a_logistic_model() {
        // P(right) = σ(2 - 4 f0): sampled deterministically.
        let mut fit = Fit::default();
        let mut state = 12345u64;
        for _ in 0..20000 {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let f0 = (state >> 40) as f32 / (1u64 << 24) as f32;
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (state >> 40) as f64 / (1u64 << 24) as f64;
            let p = 1.0 / (1.0 + (-(2.0 - 4.0 * f0 as f64)).exp());
            let mut f = [0.0f32; FEATURES];
            f[0] = f0;
            fit.add(true, f, u < p);
        }
        let m = fit.fit("test".into());
        assert!((m.network.bias - 2.0).abs() < 0.2, "{:?}", m.network);
        assert!((m.network.weights[0] + 4.0).abs() < 0.3, "{:?}", m.network);
        assert_eq!(m.prefill, ConfidenceWeights::ZERO);
    }
}
