//! The accuracy metrics of the GRAFT-Stereo paper, computed as `models/evaluate.py` does
//! (its docstring and `metrics()`), so that `graftd eval` reproduces the model card:
//!
//! - valid pixels: ground-truth disparity `0 < d < 192` px ([`MAX_DISP`], RAFT-Stereo's);
//! - Bad1 / Bad2 / Bad3: % of valid pixels with `|error| > 1` / `> 2` / `> 3` px (strictly
//!   greater; Bad3 is KITTI 2015's threshold, which `models/evaluate.py` does not report);
//! - EPE: mean `|error|` over valid pixels, px;
//! - depth MAE / RMSE in mm of `Z = f·b / d`, over the valid pixels whose true depth is
//!   `<= 80 m` (KITTI depth completion's cap), predicted disparity clamped to `>= 0.5` px;
//! - per frame, then the mean over frames.
//!
//! The depth-range split (0-30 m and 30-100 m of true depth) scores every metric over
//! the valid pixels in that range only (depth metrics without the 80 m cap). Per-pixel
//! arithmetic is `f32` like NumPy's on the `float32` maps; sums are `f64`.

use serde::{Deserialize, Serialize};

/// Valid ground truth is below this disparity (px).
pub const MAX_DISP: f32 = 192.0;
/// Depth metrics of the main columns use true depths up to this (m).
pub const DEPTH_CAP_M: f32 = 80.0;
/// Predicted disparities are clamped to at least this before turning into depth (px).
pub const MIN_PRED_DISP: f32 = 0.5;
/// The near range of true depth, `(lo, hi]` in metres.
pub const NEAR_M: (f32, f32) = (0.0, 30.0);
/// The far range of true depth, `(lo, hi]` in metres.
pub const FAR_M: (f32, f32) = (30.0, 100.0);

/// The metrics of one set of pixels (a frame, or a mean over frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// % of pixels with |error| > 1 px.
    pub bad1: f64,
    /// % of pixels with |error| > 2 px.
    pub bad2: f64,
    /// % of pixels with |error| > 3 px (0 in records written before it existed).
    #[serde(default)]
    pub bad3: f64,
    /// Mean |error|, px.
    pub epe: f64,
    /// Depth mean absolute error, mm (`None`: no pixel within the depth limit).
    pub mae_mm: Option<f64>,
    /// Depth root mean square error, mm.
    pub rmse_mm: Option<f64>,
    /// Valid pixels scored (per frame; the mean over frames in a summary).
    pub pixels: f64,
}

/// Every metric of one frame: all valid pixels, and the two depth ranges. A part is `None`
/// when it has no valid pixel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Scores {
    /// Every valid pixel (depth metrics up to [`DEPTH_CAP_M`]).
    pub all: Option<Metrics>,
    /// Valid pixels whose true depth is in [`NEAR_M`].
    pub near: Option<Metrics>,
    /// Valid pixels whose true depth is in [`FAR_M`].
    pub far: Option<Metrics>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    n: u64,
    bad1: u64,
    bad2: u64,
    bad3: u64,
    err: f64,
    depth_n: u64,
    abs_dz: f64,
    sq_dz: f64,
}

impl Sums {
    fn add(&mut self, err: f32) {
        self.n += 1;
        self.bad1 += (err > 1.0) as u64;
        self.bad2 += (err > 2.0) as u64;
        self.bad3 += (err > 3.0) as u64;
        self.err += err as f64;
    }

    fn add_depth(&mut self, dz_mm: f32) {
        self.depth_n += 1;
        self.abs_dz += dz_mm.abs() as f64;
        self.sq_dz += (dz_mm as f64) * (dz_mm as f64);
    }

    fn finish(&self) -> Option<Metrics> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        let dn = self.depth_n as f64;
        let depth = |v: f64| (self.depth_n > 0).then_some(v);
        Some(Metrics {
            bad1: self.bad1 as f64 / n * 100.0,
            bad2: self.bad2 as f64 / n * 100.0,
            bad3: self.bad3 as f64 / n * 100.0,
            epe: self.err / n,
            mae_mm: depth(self.abs_dz / dn),
            rmse_mm: depth((self.sq_dz / dn).sqrt()),
            pixels: n,
        })
    }
}

/// Scores a predicted disparity against ground truth disparity (same size, row-major; 0 =
/// no ground truth) with the rig's `f·b` (px·m).
pub fn score(pred: &[f32], truth: &[f32], focal_baseline: f32) -> Scores {
    assert_eq!(pred.len(), truth.len(), "prediction and ground truth differ in size");
    let (mut all, mut near, mut far) = (Sums::default(), Sums::default(), Sums::default());
    let fb = focal_baseline;
    for (&p, &g) in pred.iter().zip(truth) {
        if !(g > 0.0 && g < MAX_DISP) {
            continue;
        }
        let err = (p - g).abs();
        let z_gt = fb / g;
        let dz = (fb / p.max(MIN_PRED_DISP) - z_gt) * 1000.0;
        all.add(err);
        if z_gt <= DEPTH_CAP_M {
            all.add_depth(dz);
        }
        for (sums, (lo, hi)) in [(&mut near, NEAR_M), (&mut far, FAR_M)] {
            if z_gt > lo && z_gt <= hi {
                sums.add(err);
                sums.add_depth(dz);
            }
        }
    }
    Scores { all: all.finish(), near: near.finish(), far: far.finish() }
}

/// The mean over frames of each metric, frames without that metric left out (as NumPy's
/// `mean` over the per-frame values, minus the frames that would make it NaN).
#[derive(Debug, Clone, Default)]
pub struct MeanScores {
    all: Mean,
    near: Mean,
    far: Mean,
    frames: usize,
}

#[derive(Debug, Clone, Copy, Default)]
struct Mean {
    n: usize,
    sum: [f64; 5],
    depth_n: usize,
    depth_sum: [f64; 2],
}

impl Mean {
    fn add(&mut self, m: &Option<Metrics>) {
        let Some(m) = m else { return };
        self.n += 1;
        for (s, v) in self.sum.iter_mut().zip([m.bad1, m.bad2, m.epe, m.pixels, m.bad3]) {
            *s += v;
        }
        if let (Some(mae), Some(rmse)) = (m.mae_mm, m.rmse_mm) {
            self.depth_n += 1;
            self.depth_sum[0] += mae;
            self.depth_sum[1] += rmse;
        }
    }

    fn finish(&self) -> Option<Metrics> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        let depth = |i: usize| (self.depth_n > 0).then(|| self.depth_sum[i] / self.depth_n as f64);
        Some(Metrics {
            bad1: self.sum[0] / n,
            bad2: self.sum[1] / n,
            bad3: self.sum[4] / n,
            epe: self.sum[2] / n,
            mae_mm: depth(0),
            rmse_mm: depth(1),
            pixels: self.sum[3] / n,
        })
    }
}

impl MeanScores {
    /// Adds one frame's scores; each part is averaged over the frames where it is `Some`.
    pub fn add(&mut self, s: &Scores) {
        self.frames += 1;
        self.all.add(&s.all);
        self.near.add(&s.near);
        self.far.add(&s.far);
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The mean over the frames added; a part is `None` when no frame had it.
    pub fn finish(&self) -> Scores {
        Scores { all: self.all.finish(), near: self.near.finish(), far: self.far.finish() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FB: f32 = 384.0; // f·b such that d = 12.8 px is 30 m

    #[test]
    fn thresholds_are_strict_and_invalid_pixels_ignored() {
        // Errors 0, 1 (not bad1), 1.5 (bad1), 2 (bad1, not bad2), 3 (bad1 and bad2, not
        // bad3); then three invalid pixels: no GT, GT at 192 (not < 192), negative GT.
        let truth = [10.0, 10.0, 10.0, 10.0, 10.0, 0.0, 192.0, -1.0];
        let pred = [10.0, 11.0, 8.5, 12.0, 7.0, 50.0, 1.0, 3.0];
        let m = score(&pred, &truth, FB).all.unwrap();
        assert_eq!(m.pixels, 5.0);
        assert!((m.bad1 - 60.0).abs() < 1e-9, "{m:?}");
        assert!((m.bad2 - 20.0).abs() < 1e-9, "{m:?}");
        assert_eq!(m.bad3, 0.0, "{m:?}");
        assert!((m.epe - 7.5 / 5.0).abs() < 1e-6, "{m:?}");
        let worse = score(&[13.5], &[10.0], FB).all.unwrap();
        assert_eq!((worse.bad2, worse.bad3), (100.0, 100.0));
    }

    #[test]
    fn depth_errors_in_mm_with_clamping_and_the_80_m_cap() {
        // d = 38.4 px → 10 m; predicted 19.2 px → 20 m: +10,000 mm.
        // d = 4 px → 96 m (beyond 80 m: no depth error in `all`, but in `far`).
        // d = 9.6 px → 40 m, predicted 0 → clamped to 0.5 px → 768 m: +728,000 mm.
        let truth = [38.4, 4.0, 9.6];
        let pred = [19.2, 4.0, 0.0];
        let s = score(&pred, &truth, FB);
        let all = s.all.unwrap();
        assert_eq!(all.pixels, 3.0);
        let (a, b) = (10_000.0, 728_000.0);
        assert!((all.mae_mm.unwrap() - (a + b) / 2.0).abs() < 0.5, "{all:?}");
        let rmse = ((a * a + b * b) / 2.0f64).sqrt();
        assert!((all.rmse_mm.unwrap() - rmse).abs() / rmse < 1e-5, "{all:?}");
        // 0-30 m: the 10 m pixel only; 30-100 m: 40 m and 96 m.
        let near = s.near.unwrap();
        assert_eq!(near.pixels, 1.0);
        assert!((near.epe - 19.2).abs() < 1e-4);
        assert!((near.mae_mm.unwrap() - a).abs() < 0.5);
        let far = s.far.unwrap();
        assert_eq!(far.pixels, 2.0);
        assert!((far.epe - 9.6 / 2.0).abs() < 1e-5);
        assert!((far.mae_mm.unwrap() - b / 2.0).abs() < 0.5, "{far:?}");
        assert_eq!(far.bad1, 50.0);
    }

    #[test]
    fn empty_parts_are_none_and_left_out_of_means() {
        let s = score(&[1.0, 2.0], &[0.0, 200.0], FB);
        assert_eq!(s, Scores::default());
        // A frame with only near pixels and one with only far ones.
        let a = score(&[40.0], &[38.4], FB); // 10 m, error 1.6
        let b = score(&[4.16], &[4.0], FB); // 96 m, error 0.16
        let mut mean = MeanScores::default();
        mean.add(&a);
        mean.add(&b);
        mean.add(&s);
        let m = mean.finish();
        assert_eq!(mean.frames(), 3);
        assert!((m.all.unwrap().epe - (1.6 + 0.16) / 2.0).abs() < 1e-5);
        assert!((m.all.unwrap().bad1 - 50.0).abs() < 1e-9);
        // Only frame a has a depth within 80 m.
        let z = |d: f32| (FB / d) as f64;
        let want = ((z(38.4) - z(40.0)) * 1000.0).abs();
        assert!((m.all.unwrap().mae_mm.unwrap() - want).abs() < 0.5, "{m:?}");
        assert!((m.near.unwrap().epe - 1.6).abs() < 1e-5);
        assert!((m.far.unwrap().epe - 0.16).abs() < 1e-5);
    }
}
