//! A fixed, full-resolution sub-pixel match around the network's answer.
//!
//! The GRU grid is 1/16 of the frame and the convex upsampling only blends its cells, so the
//! network's answer is rarely off by more than a few pixels but often by more than one: Bad1 is
//! lost at full resolution. This stage searches `±radius` px around the answer with a 5x5 census
//! cost, aggregates it over an `aggregation × aggregation` box and fits a parabola through the
//! best candidate and its neighbours. Nothing is learned: it is the classical local matcher,
//! started where the network ends (measured on the shared KITTI frames and held-out sim in
//! models/MODEL_CARD.md).
//!
//! Candidates are whole-pixel shifts of the rounded answer, `d = round(D) + k`. Because the
//! aggregation window mixes pixels whose `round(D)` differ, candidate `k` at pixel `q` stands
//! for the offset `k + (round(D_q) - D_q)` from the answer; the window's mean of that rounding is
//! added back, so the result is `D + k* + mean(round(D) - D)` (without it, the rounding of the
//! centre alone adds up to ±0.5 px of noise). A pixel keeps the answer when its best candidate
//! is at the edge of the search (the answer is farther off than the search: nothing better is
//! known), when its window has too little texture (`min_texture`: on a plain surface a local
//! match follows shading and noise, and the network knows better), or when it has no
//! disparity (`<= 0`). The census codes and the texture mask are computed once per frame, at
//! load, from the camera bytes; the search runs on the upsampled answer.
//!
//! Rows are streamed through a ring of `aggregation + 1` rows of horizontal box sums with a
//! running vertical sum (edges replicated), so the work is `O(pixels · candidates)` and the
//! scratch stays in cache. Every buffer is made at the frame size: nothing is allocated per frame.

mod config;
mod kernels;
mod lidar;
mod search;
mod semi_global;

pub use config::{
    Arbitration, LocalMatchConfig, LocalMatchConfigError, LocalMatchMethod, RestConfig, SemiGlobalConfig,
};
pub use lidar::{GuideAgreement, LidarVerdict, RejectionMemory, MIN_GUIDE_POINTS};

use super::helper::{join_on, PixelHelper};
use config::{MAX_AGGREGATION, MAX_RADIUS};
use graft_schemas::FrameLayout;
use kernels::{camera_grey, census, choose_row, texture_mask};
use search::{lanes_for, lock, Band, SearchInputs, BANDS, MIN_BAND_ROWS};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Census window (5x5: 24 bits, one u32 per pixel).
const WINDOW: usize = 5;
const NBITS: u16 = (WINDOW * WINDOW - 1) as u16;
/// The rounding offset's fixed point (1/64 px per pixel; its box sum fits u16, 13² · 64).
const OFFSET_ONE: f32 = 64.0;

/// What one [`LocalMatcher::refine`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LocalMatchStats {
    /// Pixels whose disparity was replaced by the local match.
    pub matched: usize,
    /// Pixels that kept the network's answer (no usable disparity, too little texture, the
    /// best candidate at the edge of the search, or a row not reached).
    pub kept: usize,
    /// Whether every row was matched (false: stopped at the time it was given).
    pub complete: bool,
    /// What the LiDAR check said ([`LocalMatcher::arbitrate`]; None when it did not run).
    pub lidar: Option<LidarVerdict>,
    /// The method that ran (a semi-global matcher may have run its census fallback).
    pub method: LocalMatchMethod,
}

/// The local matcher's buffers for one frame size.
#[derive(Debug, Clone)]
pub struct LocalMatcher {
    config: LocalMatchConfig,
    width: usize,
    height: usize,
    lanes: usize,
    /// Grey (R + G + B) with WINDOW / 2 replicated pixels around it, one per image (scratch:
    /// two, so that both images' codes can be made at once).
    grey: [Vec<u16>; 2],
    left: Vec<u32>,
    right: Vec<u32>,
    /// Whether each left pixel's window has `min_texture` ([`texture_mask`]), and scratch.
    textured: Vec<bool>,
    texture_rows: Vec<u16>,
    texture_step: Vec<u16>,
    /// The answer being matched (a copy: the output is written in place).
    source: Vec<f32>,
    /// The search's scratch, one per pixel thread (caller, helper).
    bands: [Band; 2],
    /// The second pixel thread, which codes the right image and takes bands of the search
    /// (none: one thread does all).
    helper: Option<Arc<PixelHelper>>,
    /// The semi-global method's search (its radius and aggregation), band scratch (one per
    /// pixel thread) and volumes (None for the census method).
    semi_global: Option<(LocalMatchConfig, [Band; 2], semi_global::Paths)>,
}

impl LocalMatcher {
    /// Buffers for `width × height` frames.
    pub fn new(config: LocalMatchConfig, width: usize, height: usize) -> Result<Self, LocalMatchConfigError> {
        config.check()?;
        // The census search is always there: it is the semi-global method's cheap fallback.
        let lanes = lanes_for(config.radius);
        let r = WINDOW / 2;
        let band = Band::new(width, lanes, config.aggregation);
        let semi_global = (config.method == LocalMatchMethod::SemiGlobal).then(|| {
            let search = config.search();
            let band = Band::new(width, semi_global::LANES, search.aggregation);
            let paths = semi_global::Paths::new(&config.semi_global, search.aggregation, width, height);
            (search, [band.clone(), band], paths)
        });
        let grey = vec![0; (width + 2 * r) * (height + 2 * r)];
        Ok(Self {
            config,
            width,
            height,
            lanes,
            grey: [grey.clone(), grey],
            left: vec![0; width * height],
            right: vec![0; width * height],
            textured: vec![false; width * height],
            texture_rows: vec![0; width * height],
            texture_step: vec![0; width + 2 * (config.aggregation / 2)],
            source: vec![0.0; width * height],
            bands: [band.clone(), band],
            helper: None,
            semi_global,
        })
    }

    /// Shares the work of each frame with `helper`'s thread: the right image's codes at load,
    /// bands of the search's rows (the same bits as one thread).
    pub fn with_helper(mut self, helper: Option<Arc<PixelHelper>>) -> Self {
        self.helper = helper;
        self
    }

    /// Both images' census codes and the left image's texture mask, from the camera bytes
    /// (once per frame, at load: the bytes are 1/4 of the network's float planes to read).
    /// The layouts must be the matcher's size (the engine checked them).
    pub fn load_images(&mut self, left: (&FrameLayout, &[u8]), right: (&FrameLayout, &[u8])) {
        let (w, h) = (self.width, self.height);
        let area = self.config.aggregation * self.config.aggregation;
        // Sums of at most 255 · 13² fit u16.
        let least = (self.config.min_texture * area as f32).ceil().min(f32::from(u16::MAX)) as u16;
        let half = self.config.aggregation / 2;
        let [grey_left, grey_right] = &mut self.grey;
        let (codes_left, codes_right) = (&mut self.left, &mut self.right);
        let (step, rows, textured) = (&mut self.texture_step, &mut self.texture_rows, &mut self.textured);
        join_on(
            self.helper.as_deref(),
            || {
                camera_grey(left.0, left.1, w, h, grey_left);
                census(grey_left, w, h, codes_left);
                texture_mask(grey_left, w, h, half, least, step, rows, textured);
            },
            || {
                camera_grey(right.0, right.1, w, h, grey_right);
                census(grey_right, w, h, codes_right);
            },
        );
    }

    /// Whether each left pixel's window has `min_texture` (the loaded frame's mask).
    pub fn textured(&self) -> &[bool] {
        &self.textured
    }

    /// Whether [`Self::arbitrate`] is to run after each refine (the config's).
    pub fn arbitration(&self) -> Arbitration {
        self.config.arbitration
    }

    /// Both images' census codes of the last [`Self::load_images`] (the confidence's census cue).
    pub fn codes(&self) -> (&[u32], &[u32]) {
        (&self.left, &self.right)
    }

    /// Matches `disparity` (`width × height`, px, `<= 0` = none) in place.
    pub fn refine(&mut self, disparity: &mut [f32]) -> LocalMatchStats {
        self.refine_until(disparity, None)
    }

    /// [`Self::refine_until_with`] the configured method.
    pub fn refine_until(&mut self, disparity: &mut [f32], stop_at: Option<Instant>) -> LocalMatchStats {
        self.refine_until_with(self.config.method, disparity, stop_at)
    }

    /// The configured method, or `Census` (a semi-global matcher's cheap fallback: the same
    /// codes, its own search) when that is all the time allows.
    pub fn methods(&self) -> (LocalMatchMethod, Option<LocalMatchMethod>) {
        let fallback = self.semi_global.is_some().then_some(LocalMatchMethod::Census);
        (self.config.method, fallback)
    }

    /// Matches `disparity` in place with `method` (`SemiGlobal` only on a semi-global matcher,
    /// else the census search runs; `Off` matches nothing), stopping at a row boundary past
    /// `stop_at`: the census search writes rows top down and checks every 16, the semi-global
    /// one writes rows in its second pass, bottom up; the rows not reached keep the answer they
    /// had, so the result is valid whenever it stops (`stats.complete` says).
    pub fn refine_until_with(
        &mut self,
        method: LocalMatchMethod,
        disparity: &mut [f32],
        stop_at: Option<Instant>,
    ) -> LocalMatchStats {
        assert_eq!(disparity.len(), self.width * self.height, "the matcher was made for another size");
        let (w, h, lanes) = (self.width, self.height, self.lanes);
        if method == LocalMatchMethod::Off {
            return LocalMatchStats { matched: 0, kept: w * h, complete: true, lidar: None, method };
        }
        self.source.copy_from_slice(disparity);
        if let (LocalMatchMethod::SemiGlobal, Some((search, band, paths))) =
            (method, self.semi_global.as_mut())
        {
            let inputs = SearchInputs {
                config: search,
                width: w,
                height: h,
                source: &self.source,
                left: &self.left,
                right: &self.right,
                textured: &self.textured,
            };
            let [top, bottom] = band;
            let helper = self.helper.as_deref();
            return LocalMatchStats {
                method,
                ..paths.refine(&inputs, [top, bottom], helper, disparity, stop_at)
            };
        }
        let method = LocalMatchMethod::Census;
        let inputs = SearchInputs {
            config: &self.config,
            width: w,
            height: h,
            source: &self.source,
            left: &self.left,
            right: &self.right,
            textured: &self.textured,
        };
        let [caller, helper_band] = &mut self.bands;
        let Some(helper) = self.helper.as_deref().filter(|_| h >= BANDS * MIN_BAND_ROWS) else {
            return LocalMatchStats { method, ..inputs.refine_band(lanes, caller, 0..h, disparity, stop_at) };
        };
        // Each band streams its own window of rows (the sums at its first row are made from
        // scratch): the same sums, so the same bits, as one pass.
        let rows_per_band = h.div_ceil(BANDS);
        let mut outputs = disparity.chunks_mut(rows_per_band * w);
        let outputs: [Mutex<Option<&mut [f32]>>; BANDS] = std::array::from_fn(|_| Mutex::new(outputs.next()));
        let scratch = [Mutex::new(caller), Mutex::new(helper_band)];
        let stats: [Mutex<LocalMatchStats>; BANDS] = Default::default();
        helper.share(BANDS, |worker, i| {
            let Some(out) = lock(&outputs[i]).take() else { return };
            let mut band = lock(&scratch[worker.index()]);
            let rows = i * rows_per_band..((i + 1) * rows_per_band).min(h);
            *lock(&stats[i]) = inputs.refine_band(lanes, &mut band, rows, out, stop_at);
        });
        stats.iter().map(|s| *lock(s)).fold(
            LocalMatchStats { complete: true, method, ..Default::default() },
            |all, s| LocalMatchStats {
                matched: all.matched + s.matched,
                kept: all.kept + s.kept,
                complete: all.complete && s.complete,
                lidar: None,
                method,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use graft_schemas::{CameraId, PixelEncoding};

    /// A textured pair with an exact sub-pixel disparity: left(x, y) = T(x, y) and
    /// right(x, y) = T(x + d, y) for a smooth analytic T (several sinusoids), grey in MONO8.
    pub(super) fn pair(w: usize, h: usize, d: f32) -> (Vec<u8>, Vec<u8>) {
        let t = |u: f32, v: f32| {
            128.0
                + 40.0 * (0.9 * u + 0.3 * v).sin()
                + 30.0 * (0.37 * u - 0.8 * v + 1.0).sin()
                + 25.0 * (1.7 * u + 0.1 * v + 2.0).sin()
                + 20.0 * (0.13 * u + 1.1 * v).sin()
        };
        let image = |shift: f32| -> Vec<u8> {
            (0..w * h)
                .map(|i| t((i % w) as f32 + shift, (i / w) as f32).round().clamp(0.0, 255.0) as u8)
                .collect()
        };
        (image(0.0), image(d))
    }

    pub(super) fn matcher(
        config: LocalMatchConfig,
        w: usize,
        h: usize,
        left: &[u8],
        right: &[u8],
    ) -> LocalMatcher {
        let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Mono8, w as u32, h as u32);
        let mut m = LocalMatcher::new(config, w, h).expect("valid config");
        m.load_images((&layout(CameraId::Left), left), (&layout(CameraId::Right), right));
        m
    }

    /// Mean |error| over the interior (the search needs the right pixels to exist).
    pub(super) fn interior_error(d: &[f32], truth: f32, w: usize, h: usize) -> f32 {
        let mut sum = 0.0;
        let mut n = 0;
        for y in 6..h - 6 {
            for x in 40..w - 8 {
                sum += (d[y * w + x] - truth).abs();
                n += 1;
            }
        }
        sum / n as f32
    }

    #[test]
    fn recovers_a_sub_pixel_disparity_from_an_answer_off_by_more_than_a_pixel() {
        let (w, h, truth) = (192, 64, 20.3f32);
        let (left, right) = pair(w, h, truth);
        // A wavy answer, and one off by a constant that rounds away from the truth (whose
        // rounding offset the result must take back: without it the error is 0.25 px).
        for (radius, off_by, constant, within) in
            [(3, 1.4f32, 0.0f32, 0.12), (5, 3.4, 0.0, 0.2), (3, 0.0, 0.45, 0.12)]
        {
            let config = LocalMatchConfig { radius, ..census_config() };
            let mut m = matcher(config, w, h, &left, &right);
            let answer: Vec<f32> = (0..w * h)
                .map(|i| {
                    truth + constant + off_by * ((i % w) as f32 / 11.0).sin() * ((i / w) as f32 / 7.0).cos()
                })
                .collect();
            let mut d = answer.clone();
            let stats = m.refine(&mut d);
            let (before, after) = (interior_error(&answer, truth, w, h), interior_error(&d, truth, w, h));
            assert!(before > 0.4, "radius {radius}: the answer starts {before} px off");
            assert!(after < within, "radius {radius}: mean error {before} -> {after} px");
            assert!(stats.matched > w * h * 3 / 4, "radius {radius}: {stats:?}");
            assert_eq!(stats.matched + stats.kept, w * h);
        }
    }

    #[test]
    fn two_threads_give_the_bits_of_one() {
        let helper = Arc::new(PixelHelper::spawn().expect("helper thread"));
        for (w, h, radius, aggregation) in
            [(160, 130, 3, 9), (97, 151, 5, 13), (128, 133, 1, 1), (64, 127, 3, 9)]
        {
            let (left, right) = pair(w, h, 17.6);
            let config = LocalMatchConfig { radius, aggregation, ..census_config() };
            let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Mono8, w as u32, h as u32);
            let mut one = matcher(config, w, h, &left, &right);
            let mut two =
                LocalMatcher::new(config, w, h).expect("valid config").with_helper(Some(helper.clone()));
            two.load_images((&layout(CameraId::Left), &left), (&layout(CameraId::Right), &right));
            assert_eq!(one.codes(), two.codes(), "{w}x{h}");
            assert_eq!(one.textured, two.textured, "{w}x{h}");
            let answer: Vec<f32> = (0..w * h)
                .map(|i| 17.6 + 1.3 * ((i % w) as f32 / 9.0).sin() + 0.01 * (i / w) as f32)
                .collect();
            let (mut a, mut b) = (answer.clone(), answer.clone());
            let (sa, sb) = (one.refine(&mut a), two.refine(&mut b));
            assert_eq!(sa, sb, "{w}x{h} r{radius} a{aggregation}");
            assert!(sa.matched > 0);
            let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{w}x{h} r{radius} a{aggregation}");
        }
    }

    #[test]
    fn the_semi_global_parts_on_two_threads_give_the_bits_of_one() {
        let helper = Arc::new(PixelHelper::spawn().expect("helper thread"));
        // Odd and even parts, a single middle pair, and frames too short to split.
        for (w, h) in [(160, 130), (97, 151), (64, 127), (50, 6), (45, 5), (50, 3), (33, 2), (40, 1)] {
            let (left, right) = pair(w, h, 17.6);
            let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Mono8, w as u32, h as u32);
            let mut one = matcher(semi_global(), w, h, &left, &right);
            let mut two = LocalMatcher::new(semi_global(), w, h)
                .expect("valid config")
                .with_helper(Some(helper.clone()));
            two.load_images((&layout(CameraId::Left), &left), (&layout(CameraId::Right), &right));
            let answer: Vec<f32> = (0..w * h)
                .map(|i| 17.6 + 1.3 * ((i % w) as f32 / 9.0).sin() + 0.01 * (i / w) as f32)
                .collect();
            let (mut a, mut b) = (answer.clone(), answer.clone());
            for _ in 0..3 {
                // (again on the same buffers: nothing of a frame carries into the next)
                a.copy_from_slice(&answer);
                b.copy_from_slice(&answer);
                let (sa, sb) = (one.refine(&mut a), two.refine(&mut b));
                assert_eq!(sa, sb, "{w}x{h}");
                assert!(sa.complete && sa.matched > 0 && sa.matched + sa.kept == w * h, "{w}x{h}: {sa:?}");
                let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{w}x{h}");
            }
        }
    }

    pub(super) fn semi_global() -> LocalMatchConfig {
        LocalMatchConfig { method: LocalMatchMethod::SemiGlobal, ..LocalMatchConfig::default() }
    }

    pub(super) fn census_config() -> LocalMatchConfig {
        LocalMatchConfig { method: LocalMatchMethod::Census, ..LocalMatchConfig::default() }
    }

    #[test]
    fn stopped_early_the_rows_not_reached_keep_the_answer() {
        let (w, h, truth) = (128, 64, 15.4f32);
        let (left, right) = pair(w, h, truth);
        for config in [census_config(), semi_global()] {
            let mut m = matcher(config, w, h, &left, &right);
            let answer = vec![truth + 0.8; w * h];
            let mut d = answer.clone();
            let stats = m.refine_until(&mut d, Some(Instant::now()));
            assert!(!stats.complete && stats.matched == 0, "{stats:?}");
            assert_eq!(d, answer);
            let stats = m.refine_until(&mut d, Some(Instant::now() + std::time::Duration::from_secs(60)));
            assert!(stats.complete && stats.matched > 0, "{stats:?}");
        }
    }

    #[test]
    fn the_semi_global_match_recovers_a_sub_pixel_disparity_and_steps_with_the_surface() {
        // Two surfaces, one above the other (a 6 px step at row 48: no occlusion along a
        // scan line), under a wavy answer off by up to 2.4 px: the lines must neither smooth
        // the step away nor leave the waves.
        let (w, h) = (192, 96);
        let truth = |y: usize| if y < 48 { 20.3f32 } else { 26.3 };
        let t = |u: f32, v: f32| {
            128.0
                + 40.0 * (0.9 * u + 0.3 * v).sin()
                + 30.0 * (0.37 * u - 0.8 * v + 1.0).sin()
                + 25.0 * (1.7 * u + 0.1 * v + 2.0).sin()
                + 20.0 * (0.13 * u + 1.1 * v).sin()
        };
        let image = |shift: bool| -> Vec<u8> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f32, i / w);
                    let u = if shift { x + truth(y) } else { x };
                    t(u, y as f32).round().clamp(0.0, 255.0) as u8
                })
                .collect()
        };
        let (left, right) = (image(false), image(true));
        let mut m = matcher(semi_global(), w, h, &left, &right);
        let answer: Vec<f32> = (0..w * h)
            .map(|i| truth(i / w) + 2.4 * ((i % w) as f32 / 9.0).sin() * ((i / w) as f32 / 7.0).cos())
            .collect();
        let mut d = answer.clone();
        let stats = m.refine(&mut d);
        let error = |v: &[f32], ys: std::ops::Range<usize>| {
            let (mut sum, mut n) = (0.0, 0);
            for y in ys.clone() {
                for x in 40..w - 8 {
                    sum += (v[y * w + x] - truth(y)).abs();
                    n += 1;
                }
            }
            sum / n as f32
        };
        for (side, ys) in [("upper surface", 4..44), ("lower surface", 52..92)] {
            let (before, after) = (error(&answer, ys.clone()), error(&d, ys));
            assert!(before > 0.8, "{side}: the answer starts {before} px off");
            assert!(after < 0.3, "{side}: mean error {before} -> {after} px");
        }
        assert!(stats.matched > w * h / 2, "{stats:?}");
        assert_eq!(stats.matched + stats.kept, w * h);
    }

    #[test]
    fn a_semi_global_matcher_runs_the_census_search_as_its_fallback() {
        let (w, h, truth) = (160, 64, 18.3f32);
        let (left, right) = pair(w, h, truth);
        let answer: Vec<f32> = (0..w * h).map(|i| truth + 1.2 * ((i % w) as f32 / 13.0).sin()).collect();
        let mut alone = matcher(census_config(), w, h, &left, &right);
        let mut sg = matcher(semi_global(), w, h, &left, &right);
        assert_eq!(alone.methods(), (LocalMatchMethod::Census, None));
        assert_eq!(sg.methods(), (LocalMatchMethod::SemiGlobal, Some(LocalMatchMethod::Census)));
        let (mut a, mut b, mut c) = (answer.clone(), answer.clone(), answer.clone());
        let sa = alone.refine(&mut a);
        let sb = sg.refine_until_with(LocalMatchMethod::Census, &mut b, None);
        assert_eq!((sa.method, sb.method), (LocalMatchMethod::Census, LocalMatchMethod::Census));
        assert_eq!(a, b, "the fallback is the census method, bit for bit");
        let sc = sg.refine(&mut c);
        assert_eq!(sc.method, LocalMatchMethod::SemiGlobal);
        assert_ne!(b, c);
        let mut d = answer.clone();
        let off = sg.refine_until_with(LocalMatchMethod::Off, &mut d, None);
        assert_eq!((off.matched, d), (0, answer));
    }

    #[test]
    fn a_plain_surface_keeps_the_answer() {
        let (w, h) = (96, 40);
        let plain = vec![90u8; w * h];
        let mut m = matcher(census_config(), w, h, &plain, &plain);
        let answer: Vec<f32> = (0..w * h).map(|i| 10.0 + (i % 7) as f32 * 0.3).collect();
        let mut d = answer.clone();
        let stats = m.refine(&mut d);
        assert_eq!(stats.matched, 0);
        assert_eq!(d, answer);
    }

    #[test]
    fn hostile_or_missing_disparities_are_kept_and_nothing_non_finite_appears() {
        let (w, h, truth) = (128, 48, 12.6f32);
        let (left, right) = pair(w, h, truth);
        for config in [census_config(), semi_global()] {
            let mut m = matcher(config, w, h, &left, &right);
            let hostile = [0.0, -3.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, w as f32, 1e-30];
            let answer: Vec<f32> = (0..w * h)
                .map(|i| if i % 5 == 0 { hostile[(i / 5) % hostile.len()] } else { truth + 0.8 })
                .collect();
            let mut d = answer.clone();
            m.refine(&mut d);
            for (i, (&a, &b)) in answer.iter().zip(&d).enumerate() {
                if !(a > 0.0 && a < w as f32) {
                    assert!(a.to_bits() == b.to_bits(), "pixel {i}: {a} became {b}");
                } else {
                    assert!(b.is_finite() && b > 0.0, "pixel {i}: {a} became {b}");
                }
            }
        }
    }

    #[test]
    fn tiny_frames_are_matched_without_panicking() {
        for (w, h) in [(1, 1), (2, 1), (3, 2), (7, 5), (9, 1), (17, 3)] {
            let (left, right) = pair(w, h, 1.3);
            for (radius, method) in [1, 3, 7]
                .into_iter()
                .flat_map(|r| [(r, LocalMatchMethod::Census), (r, LocalMatchMethod::SemiGlobal)])
            {
                let semi_global = SemiGlobalConfig { radius, ..Default::default() };
                let config = LocalMatchConfig {
                    method,
                    radius,
                    aggregation: 13,
                    min_texture: 0.0,
                    semi_global,
                    ..Default::default()
                };
                let mut m = matcher(config, w, h, &left, &right);
                let mut d = vec![1.5f32; w * h];
                let stats = m.refine(&mut d);
                assert_eq!(stats.matched + stats.kept, w * h);
                assert!(d.iter().all(|v| v.is_finite() && *v > 0.0), "{w}x{h} r{radius}: {d:?}");
            }
        }
    }
}
