//! Pre-filling the sparse LiDAR depth into the dense initial disparity that GRAFT-Stereo
//! starts from: IP-Basic (`fill_in_fast`, `fill_in_multiscale`), nearest-neighbour
//! completion, and the dense combination of the two that graftd uses by default.
//!
//! All maps are row-major `f32` depth in metres with 0 for "no depth"; a pixel holds a depth
//! when it is greater than [`VALID_DEPTH`] (IP-Basic's threshold). [`depth_to_disparity`]
//! turns the result into disparity `f·b / Z`. A [`Prefiller`] owns every scratch buffer for
//! one image size and allocates nothing after construction.
//!
//! # Which variant, and why
//!
//! With a few hundred LiDAR points `fill_in_fast` only grows a small blob around each point
//! and leaves most of the frame empty (94% of KITTI object frame 000001 with 300 points;
//! `fill_in_multiscale` 94% too: its 5x5 median deletes a lone point's thin cross), so the
//! map handed to the network must be completed. [`PrefillMethod`] offers both IP-Basic
//! pipelines alone, nearest-neighbour alone, and each pipeline followed by nearest-neighbour
//! for what it left empty. Measured by `cargo run --release -p graft-engine --example
//! prefill_eval` (disparity of the pre-fill alone; 300 guidance points, 10 draws; Bad1 / Bad2
//! in %, EPE in px):
//!
//! | variant | KITTI 000001, 18,300 held-out LiDAR points | synthetic scene, every pixel |
//! |---|---|---|
//! | `fast_nearest` (default) | 69.1 / 49.8 / 3.04 | 37.5 / 31.0 / 2.49 |
//! | `nearest` | 69.0 / 49.7 / 3.04 | 37.4 / 30.9 / 2.48 |
//! | `multiscale_nearest` | 89.6 / 80.1 / 8.77 | 71.3 / 69.3 / 13.1 |
//! | `fast_nearest`, Gaussian blur | 96.1 / 94.3 / 23.9 | 97.3 / 96.2 / 18.1 |
//! | `fast_nearest`, extrapolated | 83.9 / 74.2 / 11.0 | 66.3 / 61.6 / 11.9 |
//! | `fast` / `multiscale` alone (11% covered) | 93.2 / 90.6 / 29.7 | 94.5 / 93.8 / 24.0 |
//!
//! `fast_nearest` and `nearest` tie at 100-1,000 points; at 3,000 points `fast_nearest` is
//! clearly better (KITTI Bad1 34.3 vs 37.0, EPE 1.22 vs 1.25), so it is the default. The
//! Gaussian variant is poor because the reference blurs blob edges with the empty pixels
//! around them and the nearest-neighbour fill then spreads those edges; extrapolation
//! invents depth above the LiDAR's field of view.
//!
//! # Faithfulness to the reference
//!
//! The IP-Basic pipelines follow kujason/ip_basic `ip_basic/depth_map_utils.py` line by line
//! (same kernels, same order of operations, same `0.1` thresholds with the same `<`/`>`,
//! the same masks, including the reference's quirks: `fill_in_fast` blurs the whole map with
//! the bilateral filter, `fill_in_multiscale` reuses the median's mask for its bilateral
//! blur). Each OpenCV call is re-implemented with OpenCV's semantics for `f32` images, which
//! were first pinned down against `cv2` 4.14 itself: dilate/erode ignore the border, the 5x5
//! median replicates it, the Gaussian and bilateral filters reflect it (101), the bilateral
//! filter weighs OpenCV's 13-tap disk with `exp(-Δ²/2σ²)` as its IPP build does.
//!
//! Checked by `service/engine/tests/prefill_golden.rs` against outputs of the training-side port
//! `models/graft_models/ipbasic.py` (which calls OpenCV itself), written by
//! `models/tools/make_ipbasic_golden.py`: three committed synthetic cases (every variant,
//! extrapolation and both blurs, points on the borders, depths beyond 100 m, a LiDAR-like
//! band) and, when the KITTI sample and the Python venv are present, a real frame with 300
//! LiDAR points, whose projection is checked too. Which pixels hold a depth is identical,
//! morphology, median and nearest-neighbour results are identical to the bit, and blurred
//! depths agree within 6e-5 m (float summation order and `exp` rounding).
//!
//! # Cost
//!
//! Work is limited to the rows within reach of the input's non-zero rows (with the LiDAR in
//! the lower part of a frame, a third of it is skipped; the result is unchanged, see
//! `Prefiller::band`); the median and bilateral filters settle flat neighbourhoods and
//! neighbourhoods of zeros and one value (an isolated blob's edge) without sorting or
//! weighing, which is most of an IP-Basic map; the 5x5 diamond dilation runs as two 3x3
//! crosses. Together these take 10-20 % off `fast`, `nearest` and `fast_nearest` at KITTI
//! size (300 points, one thread) and little off `multiscale`; the `micro` bench's
//! `ip_basic_300_points` times every variant.
//!
//! Of `fast_nearest`, the nearest-neighbour completion of what `fill_in_fast` leaves empty
//! costs ~4.3 ms: its column envelopes hold every LiDAR row, and their updates are
//! branch-bound. A column-first variant (rows contiguous, one envelope per row) was tried
//! and was slower (466k envelope updates instead of 310k), as was dropping parabolas that
//! their neighbours dominate.

mod filters;
mod grid;
mod ip_basic;
mod morphology;
mod nearest;

pub use grid::{GridPrefill, GridPrefillStats};
pub use ip_basic::{Blur, IpBasicOptions};

use ip_basic::IpBasicScratch;
use nearest::NearestFill;
use std::time::{Duration, Instant};

/// A pixel holds a depth when its value exceeds this (metres; IP-Basic's threshold).
pub const VALID_DEPTH: f32 = 0.1;

/// Largest image side the pre-fill accepts (keeps the exact integer arithmetic of the
/// nearest-neighbour fill within `i32`).
pub const MAX_SIDE: usize = 16_384;

/// Which pre-fill to run. In config files it is its [`PrefillMethod::name`] (serde, `FromStr`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_method)]
pub enum PrefillMethod {
    /// `fill_in_fast` alone: most of the frame stays empty with few points.
    Fast,
    /// `fill_in_multiscale` alone.
    Multiscale,
    /// Nearest-neighbour completion of the sparse points (the paper's toy).
    Nearest,
    /// `fill_in_fast`, then nearest-neighbour for what it left empty (the default).
    #[default]
    FastNearest,
    /// `fill_in_multiscale`, then nearest-neighbour for what it left empty.
    MultiscaleNearest,
}

impl PrefillMethod {
    /// Every method in declaration order, for evaluations.
    pub const ALL: &'static [PrefillMethod] = <Self as strum::VariantArray>::VARIANTS;

    /// Short name (as in `graft_models.ipbasic.METHODS`; its serde name, `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Whether the result is dense whenever the input holds at least one valid depth.
    pub fn is_dense(self) -> bool {
        !matches!(self, PrefillMethod::Fast | PrefillMethod::Multiscale)
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_method(s: &str) -> String {
    crate::not_one_of("pre-fill", s, <PrefillMethod as strum::VariantNames>::VARIANTS)
}

/// What to run and with which IP-Basic options.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PrefillConfig {
    /// The pipeline.
    pub method: PrefillMethod,
    /// Options of the IP-Basic stage (ignored by [`PrefillMethod::Nearest`]).
    pub ip_basic: IpBasicOptions,
}

/// What one pre-fill did, for the daemon's per-frame log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PrefillStats {
    /// Valid pixels of the sparse input.
    pub input_points: usize,
    /// Pixels still empty after the IP-Basic stage (after the input for `Nearest`).
    pub empty_after_ip_basic: usize,
    /// Pixels filled by nearest-neighbour completion.
    pub filled_by_nearest: usize,
    /// Pixels without depth in the output.
    pub empty_output: usize,
    /// Time in the IP-Basic stage (the input copy for `Nearest`).
    pub ip_basic_time: Duration,
    /// Time in the nearest-neighbour stage (zero for `Fast` and `Multiscale`).
    pub nearest_time: Duration,
}

/// Why a pre-fill could not run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PrefillError {
    /// The image size is zero or beyond [`MAX_SIDE`].
    #[error("image size {width}x{height} is not supported (each side 1..={MAX_SIDE})")]
    BadSize {
        /// The width (px).
        width: usize,
        /// The height (px).
        height: usize,
    },
    /// A buffer does not hold `width * height` values.
    #[error("{what} holds {found} values, expected {expected} ({width}x{height})")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Values it holds.
        found: usize,
        /// Values it should hold.
        expected: usize,
        /// The frame's width (px).
        width: usize,
        /// The frame's height (px).
        height: usize,
    },
}

/// Runs pre-fills at one image size, owning every scratch buffer: after the first call at
/// that size it allocates nothing.
#[derive(Debug)]
pub struct Prefiller {
    width: usize,
    height: usize,
    ip_basic: IpBasicScratch,
    nearest: NearestFill,
}

impl Prefiller {
    /// A pre-filler for `width` x `height` maps.
    pub fn new(width: usize, height: usize) -> Result<Self, PrefillError> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(PrefillError::BadSize { width, height });
        }
        let mut prefiller =
            Self { width, height, ip_basic: IpBasicScratch::default(), nearest: NearestFill::default() };
        prefiller.ip_basic.reserve(width * height);
        prefiller.warm_up();
        Ok(prefiller)
    }

    /// Runs every pipeline once on a map that makes each scratch buffer take its largest size
    /// (a depth in every row: all rows are processed and all are nearest-fill sites), so
    /// that no later call allocates.
    fn warm_up(&mut self) {
        let (w, h) = (self.width, self.height);
        let mut sparse = vec![0.0; w * h];
        for y in 0..h {
            sparse[y * w + (y * 37) % w] = 10.0;
        }
        let mut out = vec![0.0; w * h];
        for method in [PrefillMethod::FastNearest, PrefillMethod::MultiscaleNearest] {
            for ip_basic in [
                IpBasicOptions::default(),
                IpBasicOptions { extrapolate: true, blur: Blur::Gaussian, ..Default::default() },
            ] {
                // Sizes are valid by construction.
                let _ = self.prefill(&PrefillConfig { method, ip_basic }, &sparse, &mut out);
            }
        }
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    fn check(&self, what: &'static str, len: usize) -> Result<(), PrefillError> {
        let expected = self.width * self.height;
        if len == expected {
            Ok(())
        } else {
            Err(PrefillError::BufferSize {
                what,
                found: len,
                expected,
                width: self.width,
                height: self.height,
            })
        }
    }

    /// Port of `depth_map_utils.fill_in_fast`: `sparse` depth in, completed depth in `out`
    /// (0 where nothing reached). Unlike the reference, the input is not modified.
    pub fn fill_in_fast(
        &mut self,
        sparse: &[f32],
        options: &IpBasicOptions,
        out: &mut [f32],
    ) -> Result<(), PrefillError> {
        self.check("sparse depth", sparse.len())?;
        self.check("output", out.len())?;
        let (reach, radius) = if options.extrapolate { (28, 15) } else { (13, 3) };
        let rows = self.band(sparse, reach, radius, options.extrapolate);
        self.clear_outside(out, &rows);
        if !rows.is_empty() {
            let span = rows.start * self.width..rows.end * self.width;
            ip_basic::fill_in_fast(
                &mut self.ip_basic,
                &sparse[span.clone()],
                &mut out[span],
                self.width,
                options,
            );
        }
        Ok(())
    }

    /// Port of `depth_map_utils.fill_in_multiscale` (without `show_process`).
    pub fn fill_in_multiscale(
        &mut self,
        sparse: &[f32],
        options: &IpBasicOptions,
        out: &mut [f32],
    ) -> Result<(), PrefillError> {
        self.check("sparse depth", sparse.len())?;
        self.check("output", out.len())?;
        let rows = self.band(sparse, 29, 4, options.extrapolate);
        self.clear_outside(out, &rows);
        if !rows.is_empty() {
            let span = rows.start * self.width..rows.end * self.width;
            ip_basic::fill_in_multiscale(
                &mut self.ip_basic,
                &sparse[span.clone()],
                &mut out[span],
                self.width,
                options,
            );
        }
        Ok(())
    }

    /// The rows a pipeline must process: every pipeline step is local, so rows farther than
    /// the steps' summed radii (`reach`) from any non-zero input row stay exactly 0, and
    /// processing only the rows within `reach + radius + 1` of them (`radius`: the largest
    /// single step's) gives the same result, borders included — the steps near the band's
    /// edges then only see zero rows, whether clipped, replicated, reflected or real. With
    /// the LiDAR in the lower part of a frame this skips a third of it. Extrapolation fills
    /// upwards to row 0, so it keeps every row above.
    fn band(&self, sparse: &[f32], reach: usize, radius: usize, extrapolate: bool) -> std::ops::Range<usize> {
        // Bits without the sign: 0 only for ±0.0 (`v != 0.0`), and a fold that vectorises.
        let nonzero = |row: &[f32]| row.iter().fold(0, |bits, &v| bits | (v.to_bits() & 0x7fff_ffff)) != 0;
        let mut rows = sparse.chunks_exact(self.width).enumerate().filter(|(_, row)| nonzero(row));
        let Some((first, _)) = rows.next() else {
            return 0..0; // all zero in, all zero out
        };
        let last = rows.next_back().map_or(first, |(y, _)| y);
        let margin = reach + radius + 1;
        let start = if extrapolate { 0 } else { first.saturating_sub(margin) };
        start..(last + margin + 1).min(self.height)
    }

    /// Zeroes the rows of `out` outside `rows` (the pipelines write every pixel inside).
    fn clear_outside(&self, out: &mut [f32], rows: &std::ops::Range<usize>) {
        if rows.is_empty() {
            out.fill(0.0);
        } else {
            out[..rows.start * self.width].fill(0.0);
            out[rows.end * self.width..].fill(0.0);
        }
    }

    /// Runs `config` on `sparse` depth, writing the completed depth to `out`.
    pub fn prefill(
        &mut self,
        config: &PrefillConfig,
        sparse: &[f32],
        out: &mut [f32],
    ) -> Result<PrefillStats, PrefillError> {
        self.check("sparse depth", sparse.len())?;
        self.check("output", out.len())?;
        let input_points = count_valid(sparse);
        let start = Instant::now();
        match config.method {
            PrefillMethod::Fast | PrefillMethod::FastNearest => {
                self.fill_in_fast(sparse, &config.ip_basic, out)?;
            }
            PrefillMethod::Multiscale | PrefillMethod::MultiscaleNearest => {
                self.fill_in_multiscale(sparse, &config.ip_basic, out)?;
            }
            PrefillMethod::Nearest => out.copy_from_slice(sparse),
        }
        let ip_basic_time = start.elapsed();
        let start = Instant::now();
        // The nearest-neighbour fill counts the valid pixels it starts from.
        let (empty_after_ip_basic, filled_by_nearest) = if config.method.is_dense() {
            let (valid, filled) = self.nearest.fill(out, self.width);
            (out.len() - valid, filled)
        } else {
            (out.len() - count_valid(out), 0)
        };
        Ok(PrefillStats {
            input_points,
            empty_after_ip_basic,
            filled_by_nearest,
            empty_output: empty_after_ip_basic - filled_by_nearest,
            ip_basic_time,
            nearest_time: start.elapsed(),
        })
    }
}

/// How many pixels of `map` hold a depth (> [`VALID_DEPTH`]).
fn count_valid(map: &[f32]) -> usize {
    // A u32 sum vectorises better than a usize one, and MAX_SIDE² fits it.
    map.iter().map(|&v| u32::from(v > VALID_DEPTH)).sum::<u32>() as usize
}

/// `out = f·b / Z` where the depth `Z` is valid (> [`VALID_DEPTH`]), 0 elsewhere.
/// `focal_baseline` is [`graft_schemas::StereoCalibration::focal_baseline`] (px·m).
pub fn depth_to_disparity(depth: &[f32], focal_baseline: f32, out: &mut [f32]) {
    debug_assert_eq!(depth.len(), out.len());
    for (o, &z) in out.iter_mut().zip(depth) {
        *o = if z > VALID_DEPTH { focal_baseline / z } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked() {
        assert!(matches!(Prefiller::new(0, 5), Err(PrefillError::BadSize { .. })));
        assert!(matches!(Prefiller::new(5, MAX_SIDE + 1), Err(PrefillError::BadSize { .. })));
        let mut p = Prefiller::new(4, 3).unwrap();
        let err = p.prefill(&PrefillConfig::default(), &[0.0; 11], &mut [0.0; 12]).unwrap_err();
        assert!(err.to_string().contains("sparse depth holds 11 values, expected 12"), "{err}");
    }

    #[test]
    fn method_names_parse_and_match_serde() {
        let names: Vec<&str> = PrefillMethod::ALL.iter().map(|m| m.name()).collect();
        assert_eq!(names, ["fast", "multiscale", "nearest", "fast_nearest", "multiscale_nearest"]);
        for &m in PrefillMethod::ALL {
            assert_eq!(m.name().parse::<PrefillMethod>(), Ok(m));
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{}\"", m.name()));
        }
        assert_eq!(
            "bogus".parse::<PrefillMethod>(),
            Err("pre-fill `bogus` is not one of fast, multiscale, nearest, fast_nearest, multiscale_nearest"
                .into())
        );
    }

    #[test]
    fn an_empty_map_stays_empty_for_every_method() {
        let mut p = Prefiller::new(40, 30).unwrap();
        let sparse = vec![0.0; 1200];
        let mut out = vec![1.0; 1200];
        for &method in PrefillMethod::ALL {
            for extrapolate in [false, true] {
                let config =
                    PrefillConfig { method, ip_basic: IpBasicOptions { extrapolate, ..Default::default() } };
                let stats = p.prefill(&config, &sparse, &mut out).unwrap();
                assert!(out.iter().all(|&v| v == 0.0), "{method:?}");
                let counts = (
                    stats.input_points,
                    stats.empty_after_ip_basic,
                    stats.filled_by_nearest,
                    stats.empty_output,
                );
                assert_eq!(counts, (0, 1200, 0, 1200), "{method:?}");
            }
        }
    }

    #[test]
    fn one_point_spreads_except_through_the_multiscale_median() {
        let mut p = Prefiller::new(50, 20).unwrap();
        let mut sparse = vec![0.0; 1000];
        sparse[10 * 50 + 25] = 12.5;
        let mut out = vec![0.0; 1000];
        for &method in PrefillMethod::ALL {
            let stats =
                p.prefill(&PrefillConfig { method, ..Default::default() }, &sparse, &mut out).unwrap();
            assert_eq!(stats.input_points, 1);
            match method {
                PrefillMethod::Nearest | PrefillMethod::FastNearest => {
                    assert_eq!(stats.empty_output, 0, "{method:?}");
                    assert!(out.iter().all(|&v| (v - 12.5).abs() < 1e-4), "{method:?}");
                }
                PrefillMethod::Fast => {
                    // The blob of one point: 101 pixels (as graft_models.ipbasic gives).
                    assert_eq!(stats.empty_output, 899);
                    assert!((out[10 * 50 + 25] - 12.5).abs() < 1e-4);
                }
                // A lone point's thin 7x7 cross never fills half of a 5x5 window, so the
                // reference's median deletes it (the Python port agrees: all empty).
                PrefillMethod::Multiscale | PrefillMethod::MultiscaleNearest => {
                    assert_eq!(stats.empty_output, 1000, "{method:?}");
                }
            }
        }
    }

    #[test]
    fn disparity_is_focal_baseline_over_depth() {
        let mut out = [9.0; 4];
        depth_to_disparity(&[0.0, 0.1, 10.0, 385.0], 385.0, &mut out);
        assert_eq!(out, [0.0, 0.0, 38.5, 1.0]);
    }
}
