//! A fixed, full-resolution sub-pixel match around the network's answer (issue 16).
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

use super::helper::{join_on, PixelHelper};
use graft_schemas::{FrameLayout, PixelEncoding};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Instant;

/// Census window (5x5: 24 bits, one u32 per pixel).
const WINDOW: usize = 5;
const NBITS: u16 = (WINDOW * WINDOW - 1) as u16;
/// The rounding offset's fixed point (1/64 px per pixel; its box sum fits u16, 13² · 64).
const OFFSET_ONE: f32 = 64.0;

/// Whether and how the published answer is matched once more at full resolution.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_method)]
pub enum LocalMatchMethod {
    /// The network's upsampled answer is published as it is.
    Off,
    /// 5x5 census, box aggregation, parabola sub-pixel fit (this module).
    Census,
    /// The default: the same costs (`semi_global.radius`, `semi_global.aggregation`), aggregated along four
    /// scan lines with SGM's smoothness penalties before the choice ([`semi_global`]). On the
    /// real KITTI frames it beats the census method by 1-5 Bad1 points (MODEL_CARD.md), for
    /// ~5x its time.
    #[default]
    SemiGlobal,
}

impl LocalMatchMethod {
    /// Its name in `graftd.toml` and on command lines (its serde name; `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_method(s: &str) -> String {
    crate::not_one_of("local match", s, <LocalMatchMethod as strum::VariantNames>::VARIANTS)
}

/// The `[engine.local_match]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalMatchConfig {
    pub method: LocalMatchMethod,
    /// Candidates `round(D) - radius ..= round(D) + radius` (px).
    pub radius: usize,
    /// Side of the square the costs are summed over (odd, px).
    pub aggregation: usize,
    /// The least texture, the window's mean |horizontal grey step| (grey = R + G + B, 0..765;
    /// steps capped at 255), for the match to replace the answer: on a plain surface a local
    /// match follows shading and noise, and the network's answer is the better one.
    pub min_texture: f32,
    /// The `semi_global` method's search (`[engine.local_match.semi_global]`).
    pub semi_global: SemiGlobalConfig,
    /// Whether the LiDAR points judge the match ([`Arbitration`]).
    pub arbitration: Arbitration,
    /// When a match the check keeps rejecting rests (`[engine.local_match.rest]`).
    pub rest: RestConfig,
}

/// The `[engine.local_match.rest]` table: after `after_rejections` guided frames in a row whose
/// match the LiDAR check rejected, the match rests (its answer would be the network's anyway,
/// and its time goes to the network's steps), and one guided frame in `probe_every` runs it
/// again, in case the scene has changed. On the sim rig's frames the check rejects the
/// semi-global match on every frame (MODEL_CARD.md), on the real KITTI frames it keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RestConfig {
    /// 0: the match never rests.
    pub after_rejections: u32,
    /// 1: every frame probes (the match never rests).
    pub probe_every: u32,
}

impl Default for RestConfig {
    fn default() -> Self {
        // A second of frames at 10 Hz between probes: a scene the match suits comes back to it
        // within a second.
        Self { after_rejections: 3, probe_every: 10 }
    }
}

/// The LiDAR check's recent verdicts on guided frames ([`RestConfig`]): whether the next
/// guided frame runs the match or rests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectionMemory {
    /// Guided frames in a row whose match the check rejected.
    rejected_in_a_row: u32,
    /// Frames rested since the last probe.
    rested: u32,
}

impl RejectionMemory {
    /// Whether the next guided frame rests (counted as rested when it does); after
    /// `probe_every - 1` rested frames one probes.
    pub fn rest_next(&mut self, config: &RestConfig) -> bool {
        let resting = config.after_rejections > 0 && self.rejected_in_a_row >= config.after_rejections;
        if resting && self.rested + 1 < config.probe_every {
            self.rested += 1;
            true
        } else {
            self.rested = 0;
            false
        }
    }

    /// Learns a guided frame's verdict: a rejection lengthens the streak, a kept match ends
    /// it (and the rest).
    pub fn record(&mut self, verdict: LidarVerdict) {
        match verdict {
            LidarVerdict::Network(_) => self.rejected_in_a_row = self.rejected_in_a_row.saturating_add(1),
            LidarVerdict::Match(_) | LidarVerdict::TooFewPoints(_) => *self = Self::default(),
        }
    }
}

/// The `[engine.local_match.semi_global]` table: the search of [`LocalMatchMethod::SemiGlobal`]
/// (no texture gate: the path costs carry plain surfaces, and the LiDAR check judges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SemiGlobalConfig {
    /// Candidates `round(D) - radius ..= round(D) + radius` (px; at most 7).
    pub radius: usize,
    /// Side of the square the census costs are summed over before the paths (odd, px).
    pub aggregation: usize,
    /// SGM's P1 and P2 (Hirschmüller 2008): the price of a 1 px step between neighbours and of
    /// a larger one, in census bits per pixel of the aggregation window.
    pub small_step: f32,
    pub large_step: f32,
}

impl Default for SemiGlobalConfig {
    fn default() -> Self {
        // out/sgm prototype sweep (session 11, MODEL_CARD.md): radius 5 over 3 and 4 (KITTI
        // Bad1 -1.7 and -0.5 points), 8 and 64 over 2/16 .. 24/192; aggregation 5 or 7 equal.
        Self { radius: 5, aggregation: 5, small_step: 8.0, large_step: 64.0 }
    }
}

/// Whether the frame's LiDAR points decide between the network's answer and the match.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_arbitration)]
pub enum Arbitration {
    /// The match is published only where it agrees with more of the frame's guiding LiDAR
    /// points (within 1 px) than the network's answer does; otherwise the network's answer is
    /// (a frame with fewer than [`MIN_GUIDE_POINTS`] usable points keeps the match). On
    /// held-out sim the network wins, on the real KITTI frames the match does: the points say
    /// which, per frame.
    #[default]
    Lidar,
    /// The match is always published.
    Off,
}

impl Arbitration {
    /// Its name in `graftd.toml` and on command lines (its serde name; `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_arbitration(s: &str) -> String {
    crate::not_one_of("arbitration", s, <Arbitration as strum::VariantNames>::VARIANTS)
}

/// Fewer usable guiding points than this cannot judge a frame (a 1-point difference in 15
/// is noise): the match is kept.
pub const MIN_GUIDE_POINTS: usize = 16;

impl Default for LocalMatchConfig {
    fn default() -> Self {
        // Measured on the two shared KITTI frames and 12 held-out sim frames
        // (scripts/local-match-sweep.sh, MODEL_CARD.md): radius 2 leaves KITTI Bad1 ~2 points
        // higher, 4 gains half a point for twice the lanes; aggregation 7 is worse, 11 about
        // equal to 9; without the texture gate sim Bad1 rises 6 points (plain rendered
        // surfaces), at 10 it does not, and KITTI keeps most of its gain.
        Self {
            method: LocalMatchMethod::SemiGlobal,
            radius: 3,
            aggregation: 9,
            min_texture: 10.0,
            semi_global: SemiGlobalConfig::default(),
            arbitration: Arbitration::default(),
            rest: RestConfig::default(),
        }
    }
}

/// Why a [`LocalMatchConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocalMatchConfigError {
    #[error("engine.local_match.radius must be within 1..={max}, got {0}", max = MAX_RADIUS)]
    Radius(usize),
    #[error("engine.local_match.aggregation must be odd and within 1..={max}, got {0}", max = MAX_AGGREGATION)]
    Aggregation(usize),
    #[error("engine.local_match.min_texture must be within 0..=255, got {0}")]
    MinTexture(f32),
    #[error("engine.local_match.semi_global.radius must be within 1..={max}, got {0}", max = MAX_RADIUS)]
    SemiGlobalRadius(usize),
    #[error("engine.local_match.semi_global.aggregation must be odd and within 1..={max}, got {0}", max = MAX_AGGREGATION)]
    SemiGlobalAggregation(usize),
    #[error(
        "engine.local_match.semi_global: small_step ({small}) and large_step ({large}) must be \
         finite, 0 <= small_step <= large_step, and 4 paths of (24 + large_step) per window \
         pixel must fit the sums' 15 bits"
    )]
    SemiGlobalPenalties { small: f32, large: f32 },
    #[error("engine.local_match.rest.probe_every must be within 1..={max}, got {0}", max = MAX_PROBE_EVERY)]
    ProbeEvery(u32),
}

/// Frames between probes of a resting match, at most (a minute at 10 Hz).
const MAX_PROBE_EVERY: u32 = 600;

const MAX_RADIUS: usize = 7;
/// Every window sum is a u16: the texture's (steps capped at 255: 255 · 13² < 65536), the
/// rounding offsets' (OFFSET_ONE · 13²) and the costs' (NBITS · 13²).
const MAX_AGGREGATION: usize = 13;
const _: () = assert!((NBITS as usize) * MAX_AGGREGATION * MAX_AGGREGATION <= i16::MAX as usize);

impl LocalMatchConfig {
    /// The search the method runs: `semi_global`'s radius and aggregation, without the texture
    /// gate, for [`LocalMatchMethod::SemiGlobal`]; the table's own otherwise.
    fn search(&self) -> Self {
        match self.method {
            LocalMatchMethod::SemiGlobal => Self {
                radius: self.semi_global.radius,
                aggregation: self.semi_global.aggregation,
                min_texture: 0.0,
                ..*self
            },
            LocalMatchMethod::Off | LocalMatchMethod::Census => *self,
        }
    }

    pub fn check(&self) -> Result<(), LocalMatchConfigError> {
        if !(1..=MAX_RADIUS).contains(&self.radius) {
            return Err(LocalMatchConfigError::Radius(self.radius));
        }
        if self.aggregation.is_multiple_of(2) || !(1..=MAX_AGGREGATION).contains(&self.aggregation) {
            return Err(LocalMatchConfigError::Aggregation(self.aggregation));
        }
        if !(0.0..=255.0).contains(&self.min_texture) {
            return Err(LocalMatchConfigError::MinTexture(self.min_texture));
        }
        let sg = &self.semi_global;
        if !(1..=MAX_RADIUS).contains(&sg.radius) {
            return Err(LocalMatchConfigError::SemiGlobalRadius(sg.radius));
        }
        if sg.aggregation.is_multiple_of(2) || !(1..=MAX_AGGREGATION).contains(&sg.aggregation) {
            return Err(LocalMatchConfigError::SemiGlobalAggregation(sg.aggregation));
        }
        if !semi_global::penalties_fit(sg) {
            return Err(LocalMatchConfigError::SemiGlobalPenalties {
                small: sg.small_step,
                large: sg.large_step,
            });
        }
        if !(1..=MAX_PROBE_EVERY).contains(&self.rest.probe_every) {
            return Err(LocalMatchConfigError::ProbeEvery(self.rest.probe_every));
        }
        Ok(())
    }
}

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

/// The LiDAR check of one frame's match ([`Arbitration::Lidar`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarVerdict {
    /// The match agreed with more points: it is the answer.
    Match(GuideAgreement),
    /// The network's answer agreed with as many or more: it is the answer again.
    Network(GuideAgreement),
    /// Fewer than [`MIN_GUIDE_POINTS`] usable points (this many): the match is kept.
    TooFewPoints(usize),
}

/// How many of a frame's guiding points each answer missed by more than 1 px.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuideAgreement {
    /// Points inside the frame where the network had an answer.
    pub points: usize,
    pub network_off: usize,
    pub match_off: usize,
}

/// Candidates per pixel are held as one lane each of a `[u16; L]` (unused lanes hold the
/// worst cost; the last lane the rounding offset), so that box sums add whole vectors:
/// `L = 8` up to radius 3, 16 up to 7.
fn lanes_for(radius: usize) -> usize {
    // The candidates and the offset lane: 2r + 1 + 1 <= L.
    if 2 * radius + 1 < 8 {
        8
    } else {
        16
    }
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

impl Band {
    fn new(width: usize, lanes: usize, aggregation: usize) -> Self {
        Band {
            raw: vec![0; width * lanes],
            first: vec![0; width],
            ring: vec![0; (aggregation + 1) * width * lanes],
            column: vec![0; width * lanes],
        }
    }
}

/// One band of rows' search scratch.
#[derive(Debug, Clone)]
struct Band {
    /// One row's raw costs, `[width][lanes]` (the last lane: the rounding offset, OFFSET_ONE
    /// fixed point).
    raw: Vec<u16>,
    /// Each pixel's right index for lane 0 (scratch).
    first: Vec<i32>,
    /// Ring of `aggregation + 1` rows of horizontal box sums, `[slot][width][lanes]`.
    ring: Vec<u16>,
    /// Running vertical sums of the window around the current output row.
    column: Vec<u16>,
}

/// What the search reads: the frame's codes, texture mask and answer.
struct SearchInputs<'a> {
    config: &'a LocalMatchConfig,
    width: usize,
    height: usize,
    source: &'a [f32],
    left: &'a [u32],
    right: &'a [u32],
    textured: &'a [bool],
}

/// The search's rows are split into this many bands, claimed by the two pixel threads
/// ([`PixelHelper::share`]): more than two, so that a helper that starts late still takes
/// some; each band sums its first window from scratch (`aggregation - 1` extra rows).
const BANDS: usize = 4;
/// Frames with fewer rows per band are matched in one band (the hand-over would cost more
/// than it saves).
const MIN_BAND_ROWS: usize = 32;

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

    /// [`Arbitration::Lidar`] after [`Self::refine_until`]: `answer` is the match, `guides` the
    /// frame's LiDAR points as (pixel index, disparity px). Where the network's answer (kept
    /// from the refine) missed no more of them by over 1 px than the match did, it is put back.
    /// Points outside the frame, or where the network had no answer, are not counted.
    pub fn arbitrate(
        &self,
        answer: &mut [f32],
        guides: impl IntoIterator<Item = (usize, f32)>,
    ) -> LidarVerdict {
        assert_eq!(answer.len(), self.source.len(), "the matcher was made for another size");
        let mut agreement = GuideAgreement { points: 0, network_off: 0, match_off: 0 };
        for (pixel, truth) in guides {
            let (Some(&network), Some(&matched)) = (self.source.get(pixel), answer.get(pixel)) else {
                continue;
            };
            if !(network > 0.0 && truth.is_finite() && truth > 0.0) {
                continue;
            }
            agreement.points += 1;
            agreement.network_off += usize::from((network - truth).abs() > 1.0);
            // A non-finite match counts as off.
            let within = (matched - truth).abs() <= 1.0;
            agreement.match_off += usize::from(!within);
        }
        if agreement.points < MIN_GUIDE_POINTS {
            LidarVerdict::TooFewPoints(agreement.points)
        } else if agreement.match_off < agreement.network_off {
            LidarVerdict::Match(agreement)
        } else {
            answer.copy_from_slice(&self.source);
            LidarVerdict::Network(agreement)
        }
    }

    /// Whether [`Self::arbitrate`] is to run after each refine (the config's).
    pub fn arbitration(&self) -> Arbitration {
        self.config.arbitration
    }

    /// The codes of the last [`Self::load_images`] (tests).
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

/// A mutex only this module's bands use, one thread each: never contended, never poisoned
/// (a panic inside is resumed by `share`).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl SearchInputs<'_> {
    /// Matches rows `rows` into `out` (those rows, `rows.len() × width`) with `band`'s scratch.
    fn refine_band(
        &self,
        lanes: usize,
        band: &mut Band,
        rows: Range<usize>,
        out: &mut [f32],
        stop_at: Option<Instant>,
    ) -> LocalMatchStats {
        match lanes {
            8 => self.refine_lanes::<8>(band, rows, out, stop_at),
            _ => self.refine_lanes::<16>(band, rows, out, stop_at),
        }
    }

    fn refine_lanes<const L: usize>(
        &self,
        band: &mut Band,
        rows: Range<usize>,
        out: &mut [f32],
        stop_at: Option<Instant>,
    ) -> LocalMatchStats {
        let (w, y0, y1) = (self.width, rows.start, rows.end);
        let mut stats = LocalMatchStats { complete: true, ..Default::default() };
        let c = self.config;
        let reached = self.window_rows::<L>(band, rows, stop_at, |y, column| {
            let row = y * w..(y + 1) * w;
            let s = choose_row::<L>(
                &self.source[row.clone()],
                column,
                &self.textured[row],
                c.radius,
                c.aggregation,
                &mut out[(y - y0) * w..(y - y0 + 1) * w],
            );
            stats.matched += s.matched;
            stats.kept += s.kept;
        });
        if reached < y1 {
            stats.kept += (y1 - reached) * w;
            stats.complete = false;
        }
        stats
    }

    /// Calls `each(y, sums)` for each row `y` of `rows` in order, `sums` being its window's
    /// cost sums `[width][L]`, streamed through `band`'s ring; stops at the first row boundary
    /// (checked every 16 rows) past `stop_at`. Returns the first row not visited (`rows.end`
    /// when all were).
    fn window_rows<const L: usize>(
        &self,
        band: &mut Band,
        rows: Range<usize>,
        stop_at: Option<Instant>,
        mut each: impl FnMut(usize, &[u16]),
    ) -> usize {
        let h = self.height;
        let (y0, y1) = (rows.start, rows.end);
        let half = self.config.aggregation / 2;
        let slots = self.config.aggregation + 1;
        if y0 >= y1 {
            return y1;
        }
        // Rows clamp(y - half ..= y + half) are summed for output row y (edges replicated):
        // the distinct rows of the first window go into the ring (at most 2·half + 1 of the
        // aggregation + 1 slots), then the window adds each row as often as it appears.
        for r in y0.saturating_sub(half)..=(y0 + half).min(h - 1) {
            self.row_sums::<L>(band, r, r % slots);
        }
        band.column.fill(0);
        for j in 0..=2 * half {
            let r = (y0 + j).saturating_sub(half).min(h - 1);
            band.slide(r % slots, None);
        }
        for y in y0..y1 {
            if (y - y0) % 16 == 0 && stop_at.is_some_and(|t| Instant::now() >= t) {
                return y;
            }
            if y > y0 {
                // Row clamp(y + half) enters, clamp(y - half - 1) leaves.
                let enter = (y + half).min(h - 1);
                if y + half < h {
                    self.row_sums::<L>(band, enter, enter % slots);
                }
                let leave = y.saturating_sub(half + 1).min(h - 1);
                band.slide(enter % slots, Some(leave % slots));
            }
            each(y, &band.column);
        }
        y1
    }

    /// Row `y`'s raw costs, boxed horizontally into ring slot `slot` of `band`.
    fn row_sums<const L: usize>(&self, band: &mut Band, y: usize, slot: usize) {
        let w = self.width;
        let rows = y * w..(y + 1) * w;
        let (source, left, right) = (&self.source[rows.clone()], &self.left[rows.clone()], &self.right[rows]);
        row_costs::<L>(source, left, right, self.config.radius, &mut band.first, &mut band.raw);
        let half = self.config.aggregation / 2;
        let n = w * L;
        box_row::<L>(&band.raw, half, &mut band.ring[slot * n..(slot + 1) * n]);
    }
}

impl Band {
    /// Adds ring slot `enter` to the running vertical sums, and removes slot `leave`.
    fn slide(&mut self, enter: usize, leave: Option<usize>) {
        let n = self.column.len();
        let entering = &self.ring[enter * n..(enter + 1) * n];
        slide_sums(&mut self.column, entering, leave.map(|l| &self.ring[l * n..(l + 1) * n]));
    }
}

/// The vector targets the pixel loops are compiled for beside the baseline (popcnt is one
/// instruction only with its feature; the loops over u16 lanes want AVX2).
macro_rules! pixel_loop {
    ($item:item) => {
        #[multiversion::multiversion(targets(
            "x86_64+avx512f+avx512bw+avx512vl+avx512vpopcntdq+avx2+popcnt",
            "x86_64+avx2+popcnt",
            "x86_64+sse4.1+popcnt"
        ))]
        $item
    };
}

mod semi_global;

pixel_loop! {
/// One row's raw costs `[width][L]`: lane c is disparity round(D) + c - radius, i.e. right
/// pixel x - round(D) - c + radius (right pixels outside the row cost NBITS); the last lane
/// is the rounding offset `round(D) - D + 1/2` in OFFSET_ONE fixed point, so that the box sums
/// carry it too. No disparity (or a hostile one) is matched around 0 and kept at the end anyway.
/// The float work runs first over the whole row (`first`: each pixel's right index for lane
/// 0), so that it vectorises apart from the per-pixel windows.
fn row_costs<const L: usize>(
    source: &[f32],
    left: &[u32],
    right: &[u32],
    radius: usize,
    first: &mut [i32],
    raw: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    if L == 8 && std::arch::is_x86_feature_detected!("avx2") {
        avx2::row_starts8(source, radius, first, raw);
        avx2::window_costs8(left, right, first, radius, raw);
        return;
    }
    row_starts::<L>(source, 0, radius, first, raw);
    window_costs::<L>(left, right, first, radius, raw);
}
}

/// [`row_costs`]' float work from pixel `from` on: each pixel's right index for lane 0
/// (`first`) and its rounding offset (the last lane of `raw`).
#[inline(always)]
fn row_starts<const L: usize>(
    source: &[f32],
    from: usize,
    radius: usize,
    first: &mut [i32],
    raw: &mut [u16],
) {
    let w = source.len();
    let pixels = first.iter_mut().zip(raw.chunks_exact_mut(L)).zip(source).enumerate().skip(from);
    for (x, ((f, costs), &d0)) in pixels {
        let usable = d0 > 0.0 && d0 < w as f32;
        // round half up of a positive value, without libm's roundf
        let base = if usable { (d0 + 0.5) as i32 } else { 0 };
        let offset = if usable { base as f32 - d0 + 0.5 } else { 0.5 };
        *f = (x + radius) as i32 - base;
        costs[L - 1] = (offset * OFFSET_ONE + 0.5) as u16;
    }
}

pixel_loop! {
/// The census costs of [`row_costs`] (all lanes but the last) from each pixel's `first`
/// right index: the definition, for CPUs without AVX2 and 16-lane searches
/// ([`avx2::window_costs8`] does the 8-lane ones).
fn window_costs<const L: usize>(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
    let w = left.len();
    let k = 2 * radius + 1;
    for ((costs, &code), &start) in raw.chunks_exact_mut(L).zip(left).zip(first.iter()) {
        let start = start as isize;
        if start + 1 >= L as isize && start < w as isize {
            // All but the last lane from one contiguous window of right codes: a few vector
            // instructions (lanes past the candidates are overwritten below).
            let mut window = [0u32; L];
            window.copy_from_slice(&right[(start as usize + 1 - L)..=start as usize]);
            let mut counts = [0u32; L];
            for (n, &r) in counts.iter_mut().zip(&window) {
                *n = (code ^ r).count_ones();
            }
            for (c, cost) in costs[..L - 1].iter_mut().enumerate() {
                *cost = counts[L - 1 - c] as u16;
            }
        } else {
            edge_costs(code, start, right, k, costs);
        }
        costs[k..L - 1].fill(NBITS);
    }
}
}

/// The `k` candidates' costs of a pixel whose window of right codes leaves the row (those
/// outside it cost NBITS).
#[inline(always)]
fn edge_costs(code: u32, start: isize, right: &[u32], k: usize, costs: &mut [u16]) {
    let w = right.len() as isize;
    for (c, cost) in costs[..k].iter_mut().enumerate() {
        let xr = start - c as isize;
        *cost = if (0..w).contains(&xr) { (code ^ right[xr as usize]).count_ones() as u16 } else { NBITS };
    }
}

pixel_loop! {
/// One output row from the window's sums: the first best candidate, the parabola through it
/// and its neighbours, the rounding offsets' mean. Sixteen pixels at a time, transposed so that
/// each candidate is one vector, and without a branch (which pixels keep their answer is data,
/// not a pattern to predict). Lanes past the candidates hold the worst possible sum, so a
/// strict `<` over all `L - 1` cost lanes never picks one.
fn choose_row<const L: usize>(
    source: &[f32],
    column: &[u16],
    textured: &[bool],
    radius: usize,
    aggregation: usize,
    out: &mut [f32],
) -> LocalMatchStats {
    const B: usize = 16;
    let w = source.len();
    let mut matched = 0;
    let blocks = w / B * B;
    #[cfg(target_arch = "x86_64")]
    let vector_blocks = if L == 8 && std::arch::is_x86_feature_detected!("avx2") {
        matched += avx2::choose_blocks8(source, column, textured, radius, aggregation, out);
        blocks
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let vector_blocks = 0;
    for x0 in (vector_blocks..blocks).step_by(B) {
        let mut planes = [[0u16; B]; L];
        let pixels = &column[x0 * L..(x0 + B) * L];
        for (i, pixel) in pixels.chunks_exact(L).enumerate() {
            for (c, &v) in pixel.iter().enumerate() {
                planes[c][i] = v;
            }
        }
        let mut d0 = [0f32; B];
        d0.copy_from_slice(&source[x0..x0 + B]);
        let mut texture = [false; B];
        texture.copy_from_slice(&textured[x0..x0 + B]);
        let mut d = [0f32; B];
        matched += choose_pixels::<L, B>(&planes, &d0, &texture, w, radius, aggregation, &mut d);
        out[x0..x0 + B].copy_from_slice(&d);
    }
    for x in blocks..w {
        let mut planes = [[0u16; 1]; L];
        for (c, plane) in planes.iter_mut().enumerate() {
            plane[0] = column[x * L + c];
        }
        let mut d = [0f32; 1];
        matched += choose_pixels::<L, 1>(&planes, &[source[x]], &[textured[x]], w, radius, aggregation, &mut d);
        out[x] = d[0];
    }
    LocalMatchStats { matched, kept: w - matched, complete: true, lidar: None, method: LocalMatchMethod::Census }
}
}

/// [`choose_row`] of `B` pixels (`planes[c][i]`: candidate c's sum at pixel i; the last plane
/// the offsets'): writes each one's answer (matched or kept) into `out`, returns how many
/// matched.
#[inline(always)]
fn choose_pixels<const L: usize, const B: usize>(
    planes: &[[u16; B]; L],
    d0: &[f32; B],
    textured: &[bool; B],
    width: usize,
    radius: usize,
    aggregation: usize,
    out: &mut [f32; B],
) -> usize {
    let k = 2 * radius + 1;
    let width = width as f32;
    let (mut best, mut best_cost) = ([0u16; B], planes[0]);
    let (mut before, mut after) = ([0u16; B], [0u16; B]);
    let mut last = planes[0];
    let mut pending = [u16::MAX; B]; // all ones: the best was at the previous candidate
    for (c, plane) in planes.iter().enumerate().take(L - 1).skip(1) {
        for i in 0..B {
            let v = plane[i];
            after[i] = (v & pending[i]) | (after[i] & !pending[i]);
            // Sums are at most NBITS · MAX_AGGREGATION² = 4056: the i16 compare is the
            // unsigned one, and AVX2 has only signed u16-lane compares (unsigned costs more).
            let better = if (v as i16) < (best_cost[i] as i16) { u16::MAX } else { 0 };
            best_cost[i] = (v & better) | (best_cost[i] & !better);
            best[i] = (c as u16 & better) | (best[i] & !better);
            before[i] = (last[i] & better) | (before[i] & !better);
            pending[i] = better;
            last[i] = v;
        }
    }
    let area = (aggregation * aggregation) as f32;
    let mut matched = 0;
    for i in 0..B {
        let (c0, c1, c2) = (f32::from(before[i]), f32::from(best_cost[i]), f32::from(after[i]));
        let curvature = c0 - 2.0 * c1 + c2;
        let sub = 0.5 * (c0 - c2) / curvature.max(f32::MIN_POSITIVE);
        let sub = if curvature > 0.0 { sub } else { 0.0 };
        let offset = f32::from(planes[L - 1][i]) / (OFFSET_ONE * area) - 0.5;
        let d = d0[i] + (f32::from(best[i]) - radius as f32) + sub + offset;
        let inner = best[i] > 0 && usize::from(best[i]) < k - 1;
        let usable = d0[i] > 0.0 && d0[i] < width;
        let ok = usable && textured[i] && inner && d > 0.0 && d.is_finite();
        out[i] = if ok { d } else { d0[i] };
        matched += usize::from(ok);
    }
    matched
}

pixel_loop! {
/// `column += entering - leaving`, lane by lane (wrapping: the window's sum never overflows).
fn slide_sums(column: &mut [u16], entering: &[u16], leaving: Option<&[u16]>) {
    match leaving {
        None => column.iter_mut().zip(entering).for_each(|(c, &e)| *c = c.wrapping_add(e)),
        Some(leaving) => {
            for ((c, &e), &l) in column.iter_mut().zip(entering).zip(leaving) {
                *c = c.wrapping_add(e).wrapping_sub(l);
            }
        }
    }
}
}

pixel_loop! {
/// Horizontal box sums of a row of `[u16; L]` pixels, edges replicated:
/// `out[x] = Σ_{j=-half..=half} row[clamp(x + j)]`, lane by lane (wrapping: no sum overflows,
/// see MAX_AGGREGATION), as a running sum of whole pixels.
fn box_row<const L: usize>(row: &[u16], half: usize, out: &mut [u16]) {
    let w = row.len() / L;
    let pixel = |x: isize| -> &[u16] {
        let x = x.clamp(0, w as isize - 1) as usize;
        &row[x * L..(x + 1) * L]
    };
    let mut sum = [0u16; L];
    for j in -(half as isize)..=half as isize {
        sum.iter_mut().zip(pixel(j)).for_each(|(s, &v)| *s = s.wrapping_add(v));
    }
    out[..L].copy_from_slice(&sum);
    for (x, o) in out.chunks_exact_mut(L).enumerate().skip(1) {
        let (enter, leave) = (pixel(x as isize + half as isize), pixel(x as isize - half as isize - 1));
        for ((s, &e), &l) in sum.iter_mut().zip(enter).zip(leave) {
            *s = s.wrapping_add(e).wrapping_sub(l);
        }
        o.copy_from_slice(&sum);
    }
}
}

pixel_loop! {
/// The grey image (R + G + B in 0..765; MONO8 counts its value three times, the same scale)
/// of a camera frame, with WINDOW / 2 replicated pixels around it.
fn camera_grey(layout: &FrameLayout, pixels: &[u8], w: usize, h: usize, grey: &mut [u16]) {
    assert_eq!((layout.width as usize, layout.height as usize), (w, h), "the matcher was made for another size");
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    let stride = layout.row_stride as usize;
    for y in 0..h {
        let src = &pixels[y * stride..];
        let row = &mut grey[(y + r) * gw..(y + r + 1) * gw];
        let interior = &mut row[r..r + w];
        match layout.encoding {
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => {
                for (g, px) in interior.iter_mut().zip(src[..3 * w].chunks_exact(3)) {
                    *g = u16::from(px[0]) + u16::from(px[1]) + u16::from(px[2]);
                }
            }
            PixelEncoding::Mono8 => {
                for (g, &v) in interior.iter_mut().zip(&src[..w]) {
                    *g = 3 * u16::from(v);
                }
            }
        }
        let (first, last) = (row[r], row[r + w - 1]);
        row[..r].fill(first);
        row[r + w..].fill(last);
    }
    // Rows above and below: copies of the first and last.
    let (top, rest) = grey.split_at_mut(r * gw);
    let first = &rest[..gw];
    top.chunks_exact_mut(gw).for_each(|row| row.copy_from_slice(first));
    let (body, bottom) = grey.split_at_mut((h + r) * gw);
    let last = &body[(h + r - 1) * gw..];
    bottom.chunks_exact_mut(gw).for_each(|row| row.copy_from_slice(last));
}
}

pixel_loop! {
/// `textured[p]`: the `(2·half + 1)²` window around `p` sums at least `least` of
/// `min(|grey(x + 1) - grey(x)|, 255)` (edges replicated; the last column's step is 0).
/// Separable: each row's horizontal window sums into `rows`, then the vertical sums of
/// `2·half + 1` rows, each pass adding shifted slices (vector adds).
#[allow(clippy::too_many_arguments)]
fn texture_mask(
    grey: &[u16],
    w: usize,
    h: usize,
    half: usize,
    least: u16,
    step: &mut [u16],
    rows: &mut [u16],
    textured: &mut [bool],
) {
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    for y in 0..h {
        let g = &grey[(y + r) * gw + r..(y + r) * gw + r + w];
        let steps = &mut step[half..half + w];
        for (s, pair) in steps.iter_mut().zip(g.windows(2)) {
            *s = pair[0].abs_diff(pair[1]).min(255);
        }
        steps[w - 1] = 0;
        let (first, last) = (step[half], step[half + w - 1]);
        step[..half].fill(first);
        step[half + w..].fill(last);
        let out = &mut rows[y * w..(y + 1) * w];
        out.copy_from_slice(&step[..w]);
        for j in 1..=2 * half {
            out.iter_mut().zip(&step[j..j + w]).for_each(|(o, &s)| *o += s);
        }
    }
    let sum = &mut step[..w];
    for y in 0..h {
        let row = |j: usize| {
            let r = (y + j).saturating_sub(half).min(h - 1);
            &rows[r * w..(r + 1) * w]
        };
        sum.copy_from_slice(row(0));
        for j in 1..=2 * half {
            sum.iter_mut().zip(row(j)).for_each(|(s, &v)| *s += v);
        }
        let out = &mut textured[y * w..(y + 1) * w];
        out.iter_mut().zip(sum.iter()).for_each(|(o, &s)| *o = s >= least);
    }
}
}

pixel_loop! {
/// 5x5 census codes: bit `i` (neighbours in row-major order, centre skipped) set when the
/// neighbour is brighter than the centre. Sixteen pixels at a time, all 24 comparisons in
/// registers (one write per code).
fn census(grey: &[u16], w: usize, h: usize, codes: &mut [u32]) {
    const N: usize = 16;
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    #[cfg(target_arch = "x86_64")]
    let has_avx2 = std::arch::is_x86_feature_detected!("avx2");
    for y in 0..h {
        let rows: [&[u16]; WINDOW] = std::array::from_fn(|dy| &grey[(y + dy) * gw..(y + dy + 1) * gw]);
        let out = &mut codes[y * w..(y + 1) * w];
        #[cfg(target_arch = "x86_64")]
        let done = if has_avx2 { avx2::census_row(&rows, w, out) } else { 0 };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        let chunks = done + (w - done) / N * N;
        for x0 in (done..chunks).step_by(N) {
            census_pixels::<N>(&rows, x0, &mut out[x0..x0 + N]);
        }
        for x in chunks..w {
            census_pixels::<1>(&rows, x, &mut out[x..x + 1]);
        }
    }
}
}

/// Codes of `N` pixels from `x0` on (the `rows` of the padded grey around their row): the
/// definition, kept for the tails and CPUs without AVX2 ([`avx2::census_row`] does the rest).
#[inline(always)]
fn census_pixels<const N: usize>(rows: &[&[u16]; WINDOW], x0: usize, out: &mut [u32]) {
    let r = WINDOW / 2;
    let mut centre = [0u16; N];
    centre.copy_from_slice(&rows[r][x0 + r..x0 + r + N]);
    let mut code = [0u32; N];
    let mut bit = 0;
    for (dy, row) in rows.iter().enumerate() {
        for dx in 0..WINDOW {
            if dy == r && dx == r {
                continue;
            }
            let mut neighbour = [0u16; N];
            neighbour.copy_from_slice(&row[x0 + dx..x0 + dx + N]);
            for i in 0..N {
                code[i] |= u32::from(neighbour[i] > centre[i]) << bit;
            }
            bit += 1;
        }
    }
    out.copy_from_slice(&code);
}

/// The 5x5 census in AVX2 intrinsics: the compiler vectorises [`census_pixels`] well for
/// AVX-512 (unsigned lane compares into mask registers) but poorly for AVX2, where it was 3x
/// slower than this (6 ms for both frames on an AVX2-only EPYC). Sixteen pixels per step: one
/// u16-lane compare per neighbour, its bit ORed into a low or a high u16 half, the halves
/// interleaved into u32 codes once at the end.
///
/// The 8-lane search (radius <= 3, the default) in AVX2 as well: per pixel, the census costs
/// of its 8 right codes in one vector (a nibble-table popcount: AVX2 has no vector popcount,
/// and the scalar one per candidate was a third of the search), and the choice's 16 x 8 u16
/// transpose in unpacks (the compiler had made it scalar moves).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // AVX2 intrinsics; every load and store reads a bounds-checked array
mod avx2 {
    use super::{edge_costs, NBITS, WINDOW};
    use std::arch::x86_64::*;

    const LANES: usize = 16;

    /// [`super::row_starts`] for `L = 8`, the same result.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn row_starts8(source: &[f32], radius: usize, first: &mut [i32], raw: &mut [u16]) {
        assert!(std::arch::is_x86_feature_detected!("avx2"));
        assert!(first.len() >= source.len() && raw.len() >= 8 * source.len());
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { row_starts8_avx2(source, radius, first, raw) }
    }

    #[target_feature(enable = "avx2")]
    fn row_starts8_avx2(source: &[f32], radius: usize, first: &mut [i32], raw: &mut [u16]) {
        let w = source.len();
        let chunks = w / 8 * 8;
        let (zero, half, width) = (_mm256_setzero_ps(), _mm256_set1_ps(0.5), _mm256_set1_ps(w as f32));
        let one = _mm256_set1_ps(super::OFFSET_ONE);
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        for x0 in (0..chunks).step_by(8) {
            // SAFETY: 8 f32 inside `source`, the 32 bytes an unaligned load reads.
            let d0 = unsafe { _mm256_loadu_ps(source[x0..x0 + 8].as_ptr()) };
            let usable =
                _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(d0, zero), _mm256_cmp_ps::<_CMP_LT_OQ>(d0, width));
            // truncation of a positive value: `as i32`
            let base =
                _mm256_and_si256(_mm256_cvttps_epi32(_mm256_add_ps(d0, half)), _mm256_castps_si256(usable));
            let offset = _mm256_blendv_ps(
                half,
                _mm256_add_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(base), d0), half),
                usable,
            );
            let starts =
                _mm256_sub_epi32(_mm256_add_epi32(_mm256_set1_epi32((x0 + radius) as i32), lane), base);
            let codes = _mm256_cvttps_epi32(_mm256_add_ps(_mm256_mul_ps(offset, one), half));
            let f: &mut [i32; 8] = (&mut first[x0..x0 + 8]).try_into().expect("8 pixels");
            // SAFETY: 8 i32, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_si256(f.as_mut_ptr().cast(), starts) };
            let mut offsets = [0i32; 8];
            // SAFETY: 8 i32, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_si256(offsets.as_mut_ptr().cast(), codes) };
            for (i, &o) in offsets.iter().enumerate() {
                raw[(x0 + i) * 8 + 7] = o as u16;
            }
        }
        super::row_starts::<8>(source, chunks, radius, first, raw);
    }

    /// [`super::window_costs`] for `L = 8`, the same result.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn window_costs8(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
        assert!(std::arch::is_x86_feature_detected!("avx2"));
        assert!(right.len() == left.len() && first.len() >= left.len() && raw.len() >= 8 * left.len());
        assert!(2 * radius + 1 < 8, "the 8-lane search has at most 7 candidates");
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { window_costs8_avx2(left, right, first, radius, raw) }
    }

    #[target_feature(enable = "avx2")]
    fn window_costs8_avx2(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
        const L: usize = 8;
        let w = left.len();
        let k = 2 * radius + 1;
        // popcount of each nibble
        let table = _mm256_setr_epi8(
            0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4,
        );
        let nibble = _mm256_set1_epi8(0x0f);
        // right code `start - c` is window lane 7 - c: reversed, candidate c lands in lane c
        let reverse = _mm256_setr_epi32(7, 6, 5, 4, 3, 2, 1, 0);
        for ((costs, &code), &start) in raw.chunks_exact_mut(L).zip(left).zip(first) {
            let start = start as isize;
            if start + 1 >= L as isize && start < w as isize {
                let window: &[u32; L] =
                    right[start as usize + 1 - L..=start as usize].try_into().expect("8 codes");
                // SAFETY: `window` is 8 u32, the 32 bytes an unaligned load reads.
                let codes = unsafe { _mm256_loadu_si256(window.as_ptr().cast()) };
                let x = _mm256_xor_si256(codes, _mm256_set1_epi32(code as i32));
                let low = _mm256_shuffle_epi8(table, _mm256_and_si256(x, nibble));
                let high = _mm256_shuffle_epi8(table, _mm256_and_si256(_mm256_srli_epi16::<4>(x), nibble));
                let bytes = _mm256_add_epi8(low, high);
                // bytes -> u16 pairs -> u32 counts
                let pairs = _mm256_maddubs_epi16(bytes, _mm256_set1_epi8(1));
                let counts = _mm256_madd_epi16(pairs, _mm256_set1_epi16(1));
                let counts = _mm256_permutevar8x32_epi32(counts, reverse);
                // u32 -> u16 (counts <= 32): per 128-bit lane, then the two lanes' low halves
                let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi32(counts, counts));
                let offset = costs[L - 1];
                let costs8: &mut [u16; L] = (&mut *costs).try_into().expect("8 lanes");
                // SAFETY: `costs8` is 8 u16, the 16 bytes an unaligned store writes.
                unsafe { _mm_storeu_si128(costs8.as_mut_ptr().cast(), _mm256_castsi256_si128(packed)) };
                costs8[L - 1] = offset;
            } else {
                edge_costs(code, start, right, k, costs);
            }
            costs[k..L - 1].fill(NBITS);
        }
    }

    /// [`super::choose_row`]'s 16-pixel blocks for `L = 8` (the tail `w % 16` is left to it);
    /// returns how many matched.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn choose_blocks8(
        source: &[f32],
        column: &[u16],
        textured: &[bool],
        radius: usize,
        aggregation: usize,
        out: &mut [f32],
    ) -> usize {
        assert!(std::arch::is_x86_feature_detected!("avx2"));
        let w = source.len();
        assert!(column.len() >= 8 * w && textured.len() >= w && out.len() >= w);
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { choose_blocks8_avx2(source, column, textured, radius, aggregation, out) }
    }

    #[target_feature(enable = "avx2")]
    fn choose_blocks8_avx2(
        source: &[f32],
        column: &[u16],
        textured: &[bool],
        radius: usize,
        aggregation: usize,
        out: &mut [f32],
    ) -> usize {
        const L: usize = 8;
        const B: usize = 16;
        let w = source.len();
        let mut matched = 0;
        for x0 in (0..w / B * B).step_by(B) {
            let pixels: &[u16; B * L] = column[x0 * L..(x0 + B) * L].try_into().expect("16 pixels");
            // Register p holds pixel p (low 128 bits) and pixel p + 8 (high): an 8 x 8 u16
            // transpose per 128-bit lane then gives candidate c's 16 sums in register c.
            let rows: [__m256i; 8] = std::array::from_fn(|p| {
                // SAFETY: pixels p and p + 8 are 8 u16 each inside `pixels`, 16 bytes per load.
                unsafe {
                    _mm256_loadu2_m128i(
                        pixels[(p + 8) * L..].as_ptr().cast(),
                        pixels[p * L..].as_ptr().cast(),
                    )
                }
            });
            let a: [__m256i; 8] = std::array::from_fn(|i| {
                let (x, y) = (rows[2 * (i / 2)], rows[2 * (i / 2) + 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_epi16(x, y)
                } else {
                    _mm256_unpackhi_epi16(x, y)
                }
            });
            // a[0] = p0p1 lanes 0-3, a[1] = p0p1 4-7, a[2] = p2p3 0-3, ...
            let b: [__m256i; 8] = std::array::from_fn(|i| {
                let (pair, half) = (i / 4, (i / 2) % 2);
                let (x, y) = (a[4 * pair + half], a[4 * pair + 2 + half]);
                if i % 2 == 0 {
                    _mm256_unpacklo_epi32(x, y)
                } else {
                    _mm256_unpackhi_epi32(x, y)
                }
            });
            // b[0] = p0-3 lanes 0-1, b[1] = p0-3 lanes 2-3, b[2] = p0-3 4-5, b[3] = p0-3 6-7,
            // b[4..8] the same for p4-7
            let mut planes = [[0u16; B]; L];
            for (c, plane) in planes.iter_mut().enumerate() {
                let (x, y) = (b[c / 2], b[4 + c / 2]);
                let v = if c % 2 == 0 { _mm256_unpacklo_epi64(x, y) } else { _mm256_unpackhi_epi64(x, y) };
                // SAFETY: `plane` is 16 u16, the 32 bytes an unaligned store writes.
                unsafe { _mm256_storeu_si256(plane.as_mut_ptr().cast(), v) };
            }
            let d0: &[f32; B] = source[x0..x0 + B].try_into().expect("16 pixels");
            let texture: &[bool; B] = textured[x0..x0 + B].try_into().expect("16 pixels");
            let d: &mut [f32; B] = (&mut out[x0..x0 + B]).try_into().expect("16 pixels");
            matched += choose16(&planes, d0, texture, w, radius, aggregation, d);
        }
        matched
    }

    /// [`choose_pixels`] for `L = 8`, `B = 16`, with its float part in vectors too (the
    /// compiler kept it scalar, with a branch and a division per pixel): the same operations
    /// in the same order, so the same bits.
    #[target_feature(enable = "avx2")]
    fn choose16(
        planes: &[[u16; 16]; 8],
        d0: &[f32; 16],
        textured: &[bool; 16],
        width: usize,
        radius: usize,
        aggregation: usize,
        out: &mut [f32; 16],
    ) -> usize {
        let load16 = |v: &[u16; 16]| -> __m256i {
            // SAFETY: 16 u16, the 32 bytes an unaligned load reads.
            unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
        };
        // the candidates' scan, as choose_pixels (u16 lanes; sums <= 4056, so signed compares)
        let mut best = _mm256_setzero_si256();
        let mut best_cost = load16(&planes[0]);
        let (mut before, mut after) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        let mut last = best_cost;
        let mut pending = _mm256_set1_epi16(-1);
        // a plain range: the iterator adapters were a call per candidate here
        #[allow(clippy::needless_range_loop)]
        for c in 1..7 {
            let v = load16(&planes[c]);
            after = _mm256_blendv_epi8(after, v, pending);
            let better = _mm256_cmpgt_epi16(best_cost, v);
            best_cost = _mm256_blendv_epi8(best_cost, v, better);
            best = _mm256_blendv_epi8(best, _mm256_set1_epi16(c as i16), better);
            before = _mm256_blendv_epi8(before, last, better);
            pending = better;
            last = v;
        }
        let k = (2 * radius + 1) as i16;
        let inner16 = _mm256_and_si256(
            _mm256_cmpgt_epi16(best, _mm256_setzero_si256()),
            _mm256_cmpgt_epi16(_mm256_set1_epi16(k - 1), best),
        );
        let offsets = load16(&planes[7]);
        let mut textured_bytes = [0u8; 16];
        for (b, &t) in textured_bytes.iter_mut().zip(textured) {
            *b = u8::from(t);
        }
        // SAFETY: 16 bytes, what an unaligned 128-bit load reads.
        let textured16 = unsafe { _mm_loadu_si128(textured_bytes.as_ptr().cast()) };
        let area = (aggregation * aggregation) as f32;
        let offset_scale = _mm256_set1_ps(super::OFFSET_ONE * area);
        let (half, zero) = (_mm256_set1_ps(0.5), _mm256_setzero_ps());
        let (radius_f, width_f) = (_mm256_set1_ps(radius as f32), _mm256_set1_ps(width as f32));
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
        let mut matched = 0;
        // pixels 0-7 and 8-15: widen each u16 half to f32
        let halves = |v: __m256i| [_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v)];
        let to_f32 = |v: __m128i| _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(v));
        let (b0, b1, b2) = (halves(before), halves(best_cost), halves(after));
        let (bi, off, inn) = (halves(best), halves(offsets), halves(inner16));
        for h in 0..2 {
            let (c0, c1, c2) = (to_f32(b0[h]), to_f32(b1[h]), to_f32(b2[h]));
            let curvature = _mm256_add_ps(_mm256_sub_ps(c0, _mm256_add_ps(c1, c1)), c2);
            let sub = _mm256_div_ps(
                _mm256_mul_ps(half, _mm256_sub_ps(c0, c2)),
                _mm256_max_ps(curvature, _mm256_set1_ps(f32::MIN_POSITIVE)),
            );
            let sub = _mm256_and_ps(sub, _mm256_cmp_ps::<_CMP_GT_OQ>(curvature, zero));
            let offset = _mm256_sub_ps(_mm256_div_ps(to_f32(off[h]), offset_scale), half);
            // SAFETY: 8 f32 of the 16, the 32 bytes an unaligned load reads.
            let start = unsafe { _mm256_loadu_ps(d0[8 * h..].as_ptr()) };
            let shift = _mm256_sub_ps(to_f32(bi[h]), radius_f);
            let d = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(start, shift), sub), offset);
            let inner = _mm256_castsi256_ps(_mm256_cvtepi16_epi32(inn[h]));
            let usable = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(start, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(start, width_f),
            );
            let texture = _mm256_castsi256_ps(_mm256_cmpgt_epi32(
                _mm256_cvtepu8_epi32(if h == 0 { textured16 } else { _mm_srli_si128::<8>(textured16) }),
                _mm256_setzero_si256(),
            ));
            let finite_positive = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(d, abs_mask), _mm256_set1_ps(f32::INFINITY)),
            );
            let ok = _mm256_and_ps(_mm256_and_ps(usable, texture), _mm256_and_ps(inner, finite_positive));
            let result = _mm256_blendv_ps(start, d, ok);
            // SAFETY: 8 f32 of the 16, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_ps(out[8 * h..].as_mut_ptr(), result) };
            matched += _mm256_movemask_ps(ok).count_ones() as usize;
        }
        matched
    }

    /// Codes of the row's first `w / 16 · 16` pixels into `out`; returns that count.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the rows are shorter than `w + 4`.
    pub(super) fn census_row(rows: &[&[u16]; WINDOW], w: usize, out: &mut [u32]) -> usize {
        assert!(std::arch::is_x86_feature_detected!("avx2"));
        assert!(rows.iter().all(|r| r.len() >= w + WINDOW - 1) && out.len() >= w);
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { row(rows, w, out) }
    }

    #[target_feature(enable = "avx2")]
    fn load(values: &[u16; LANES]) -> __m256i {
        // SAFETY: `values` is 16 initialised u16, the 32 bytes an unaligned load reads.
        unsafe { _mm256_loadu_si256(values.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx2")]
    fn store(v: __m256i, out: &mut [u32; 8]) {
        // SAFETY: `out` is 8 u32, the 32 bytes an unaligned store writes.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v) }
    }

    #[target_feature(enable = "avx2")]
    fn row(rows: &[&[u16]; WINDOW], w: usize, out: &mut [u32]) -> usize {
        const { assert!(WINDOW == 5, "the bit order below is the 5x5 window's") };
        let chunks = w / LANES * LANES;
        let at =
            |dy: usize, x: usize| -> &[u16; LANES] { rows[dy][x..x + LANES].try_into().expect("16 pixels") };
        for x0 in (0..chunks).step_by(LANES) {
            // Grey values are at most 765: the signed compare (AVX2 has no unsigned one)
            // orders them as unsigned.
            let centre = load(at(2, x0 + 2));
            let (mut low, mut high) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            macro_rules! bits {
                ($($half:ident $shift:literal: $dy:literal $dx:literal),* $(,)?) => {$(
                    let brighter = _mm256_cmpgt_epi16(load(at($dy, x0 + $dx)), centre);
                    $half = _mm256_or_si256($half, _mm256_and_si256(brighter, _mm256_set1_epi16(1 << $shift)));
                )*};
            }
            // row-major with the centre (2, 2) skipped: bit i = neighbour i, bits 16.. high
            bits!(
                low 0: 0 0, low 1: 0 1, low 2: 0 2, low 3: 0 3, low 4: 0 4,
                low 5: 1 0, low 6: 1 1, low 7: 1 2, low 8: 1 3, low 9: 1 4,
                low 10: 2 0, low 11: 2 1, low 12: 2 3, low 13: 2 4,
                low 14: 3 0, low 15: 3 1, high 0: 3 2, high 1: 3 3, high 2: 3 4,
                high 3: 4 0, high 4: 4 1, high 5: 4 2, high 6: 4 3, high 7: 4 4,
            );
            // Per 128-bit lane the unpacks give pixels 0-3 | 8-11 and 4-7 | 12-15.
            let (a, b) = (_mm256_unpacklo_epi16(low, high), _mm256_unpackhi_epi16(low, high));
            let (first, second) = out[x0..x0 + LANES].split_at_mut(8);
            store(_mm256_permute2x128_si256::<0x20>(a, b), first.try_into().expect("8 codes"));
            store(_mm256_permute2x128_si256::<0x31>(a, b), second.try_into().expect("8 codes"));
        }
        chunks
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use graft_schemas::CameraId;

    /// A textured pair with an exact sub-pixel disparity: left(x, y) = T(x, y) and
    /// right(x, y) = T(x + d, y) for a smooth analytic T (several sinusoids), grey in MONO8.
    fn pair(w: usize, h: usize, d: f32) -> (Vec<u8>, Vec<u8>) {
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

    fn matcher(config: LocalMatchConfig, w: usize, h: usize, left: &[u8], right: &[u8]) -> LocalMatcher {
        let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Mono8, w as u32, h as u32);
        let mut m = LocalMatcher::new(config, w, h).expect("valid config");
        m.load_images((&layout(CameraId::Left), left), (&layout(CameraId::Right), right));
        m
    }

    /// Mean |error| over the interior (the search needs the right pixels to exist).
    fn interior_error(d: &[f32], truth: f32, w: usize, h: usize) -> f32 {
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
            let config = LocalMatchConfig { radius, ..census() };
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
            let config = LocalMatchConfig { radius, aggregation, ..census() };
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

    fn semi_global() -> LocalMatchConfig {
        LocalMatchConfig { method: LocalMatchMethod::SemiGlobal, ..LocalMatchConfig::default() }
    }

    fn census() -> LocalMatchConfig {
        LocalMatchConfig { method: LocalMatchMethod::Census, ..LocalMatchConfig::default() }
    }

    #[test]
    fn stopped_early_the_rows_not_reached_keep_the_answer() {
        let (w, h, truth) = (128, 64, 15.4f32);
        let (left, right) = pair(w, h, truth);
        for config in [census(), semi_global()] {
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
        let mut alone = matcher(census(), w, h, &left, &right);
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
    fn the_lidar_check_keeps_the_answer_that_more_points_agree_with() {
        let (w, h) = (64, 16);
        let (left, right) = pair(w, h, 10.0);
        let mut m = matcher(census(), w, h, &left, &right);
        // The refine keeps the network's answer (here: 10 everywhere) for the check.
        let mut network = vec![10.0f32; w * h];
        m.refine(&mut network);
        let source = m.source.clone();
        let matched: Vec<f32> = source.iter().map(|v| v + 0.5).collect();
        let points = |truth: f32, n: usize| -> Vec<(usize, f32)> {
            (0..n).map(|i| (i * 37 % (w * h), truth)).collect()
        };
        let exact = |i: usize, t: f32| (i, t);

        // The match is within 1 px of points at its value + 0.2, the network is not.
        let mut answer = matched.clone();
        let far: Vec<(usize, f32)> =
            points(0.0, 20).into_iter().map(|(i, _)| exact(i, matched[i] + 0.2)).collect();
        let shifted: Vec<(usize, f32)> = far.iter().map(|&(i, t)| (i, t + 0.6)).collect();
        match m.arbitrate(&mut answer, shifted.iter().copied()) {
            LidarVerdict::Match(a) => {
                assert!(a.points == 20 && a.match_off == 0 && a.network_off == 20, "{a:?}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(answer, matched);

        // Points at the network's values: the network's answer is put back.
        let on_network: Vec<(usize, f32)> = far.iter().map(|&(i, _)| (i, source[i] - 0.9)).collect();
        match m.arbitrate(&mut answer, on_network.iter().copied()) {
            LidarVerdict::Network(a) => assert!(a.network_off == 0 && a.match_off == 20, "{a:?}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(answer, source);

        // A tie goes to the network; too few points (or none usable) keep the match.
        let mut answer = matched.clone();
        let tie: Vec<(usize, f32)> = far.iter().map(|&(i, _)| (i, source[i] + 0.25)).collect();
        assert!(matches!(m.arbitrate(&mut answer, tie.iter().copied()), LidarVerdict::Network(_)));
        let mut answer = matched.clone();
        let hostile = [(usize::MAX, 3.0), (0, f32::NAN), (1, -2.0), (2, 0.0), (3, f32::INFINITY)];
        let few = far.iter().take(MIN_GUIDE_POINTS - 1).copied().chain(hostile);
        assert_eq!(m.arbitrate(&mut answer, few), LidarVerdict::TooFewPoints(MIN_GUIDE_POINTS - 1));
        assert_eq!(answer, matched);
    }

    #[test]
    fn a_plain_surface_keeps_the_answer() {
        let (w, h) = (96, 40);
        let plain = vec![90u8; w * h];
        let mut m = matcher(census(), w, h, &plain, &plain);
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
        for config in [census(), semi_global()] {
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

    #[test]
    fn names_parse_and_match_serde() {
        use strum::VariantArray;
        let names: Vec<&str> = LocalMatchMethod::VARIANTS.iter().map(|m| m.name()).collect();
        assert_eq!(names, ["off", "census", "semi_global"]);
        for &m in LocalMatchMethod::VARIANTS {
            assert_eq!(m.name().parse::<LocalMatchMethod>(), Ok(m));
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{}\"", m.name()));
        }
        let names: Vec<&str> = Arbitration::VARIANTS.iter().map(|a| a.name()).collect();
        assert_eq!(names, ["lidar", "off"]);
        for &a in Arbitration::VARIANTS {
            assert_eq!(a.name().parse::<Arbitration>(), Ok(a));
            assert_eq!(serde_json::to_string(&a).unwrap(), format!("\"{}\"", a.name()));
        }
        assert_eq!(
            "sgm".parse::<LocalMatchMethod>(),
            Err("local match `sgm` is not one of off, census, semi_global".into())
        );
        assert_eq!("x".parse::<Arbitration>(), Err("arbitration `x` is not one of lidar, off".into()));
    }

    #[test]
    fn the_config_is_checked() {
        let ok = census();
        assert_eq!(ok.check(), Ok(()));
        let bad = [
            LocalMatchConfig { radius: 0, ..ok },
            LocalMatchConfig { radius: MAX_RADIUS + 1, ..ok },
            LocalMatchConfig { aggregation: 8, ..ok },
            LocalMatchConfig { aggregation: MAX_AGGREGATION + 2, ..ok },
            LocalMatchConfig { min_texture: f32::NAN, ..ok },
            LocalMatchConfig { min_texture: -1.0, ..ok },
            LocalMatchConfig { semi_global: SemiGlobalConfig { radius: 0, ..ok.semi_global }, ..ok },
            LocalMatchConfig {
                semi_global: SemiGlobalConfig { radius: MAX_RADIUS + 1, ..ok.semi_global },
                ..ok
            },
            LocalMatchConfig { semi_global: SemiGlobalConfig { aggregation: 4, ..ok.semi_global }, ..ok },
            LocalMatchConfig {
                semi_global: SemiGlobalConfig { large_step: f32::INFINITY, ..ok.semi_global },
                ..ok
            },
        ];
        for config in bad {
            assert!(config.check().is_err(), "{config:?} passed");
            assert!(LocalMatcher::new(config, 16, 16).is_err());
        }
    }

    /// A reproducible stream of values (xorshift), for the vector paths' equivalence tests.
    fn noise(seed: u64) -> impl FnMut() -> u32 {
        let mut x = seed | 1;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 16) as u32
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_window_costs_are_the_definitions() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: its path is not run here");
            return;
        }
        // 12 vector blocks and a tail; every radius of the 8-lane search; answers anywhere in
        // the row (so windows at both edges), hostile ones included
        let w = 203;
        let mut next = noise(7);
        let left: Vec<u32> = (0..w).map(|_| next() & 0xff_ffff).collect();
        let right: Vec<u32> = (0..w).map(|_| next() & 0xff_ffff).collect();
        let hostile = [0.0, -2.0, f32::NAN, f32::INFINITY, w as f32, 1e30];
        let source: Vec<f32> = (0..w)
            .map(|x| if x % 9 == 0 { hostile[x / 9 % hostile.len()] } else { (next() % 4000) as f32 / 16.0 })
            .collect();
        for radius in 1..=3 {
            let (mut first, mut raw) = (vec![0i32; w], vec![0u16; 8 * w]);
            row_costs::<8>(&source, &left, &right, radius, &mut first, &mut raw);
            let (mut first_reference, mut reference) = (vec![0i32; w], vec![0u16; 8 * w]);
            row_starts::<8>(&source, 0, radius, &mut first_reference, &mut reference);
            window_costs::<8>(&left, &right, &first_reference, radius, &mut reference);
            assert_eq!(first, first_reference, "radius {radius}");
            assert_eq!(raw, reference, "radius {radius}");
            // and the definition itself, wherever the window is inside the row
            let k = 2 * radius + 1;
            let inside: Vec<usize> =
                (0..w).filter(|&x| first[x] >= k as i32 && first[x] < w as i32).collect();
            assert!(inside.len() > w / 4);
            for x in inside {
                for c in 0..k {
                    let xr = first[x] as usize - c;
                    assert_eq!(
                        u32::from(raw[8 * x + c]),
                        (left[x] ^ right[xr]).count_ones(),
                        "radius {radius}"
                    );
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_choice_is_the_per_pixel_one() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: its path is not run here");
            return;
        }
        let (w, aggregation) = (64 + 5, 9);
        let area = (aggregation * aggregation) as u32;
        let mut next = noise(11);
        // sums within their bounds; ties and edge minima come up often with few distinct values
        let column: Vec<u16> = (0..8 * w)
            .map(|i| if i % 8 == 7 { (next() % (64 * area)) as u16 } else { (next() % 24 * area / 3) as u16 })
            .collect();
        let source: Vec<f32> = (0..w).map(|x| if x % 13 == 0 { 0.0 } else { 3.0 + x as f32 * 0.7 }).collect();
        let textured: Vec<bool> = (0..w).map(|x| x % 5 != 0).collect();
        for radius in 1..=3 {
            let mut out = vec![0f32; w];
            let matched = choose_row::<8>(&source, &column, &textured, radius, aggregation, &mut out).matched;
            let mut expected = 0;
            for x in 0..w {
                let planes: [[u16; 1]; 8] = std::array::from_fn(|c| [column[8 * x + c]]);
                let mut d = [0f32];
                expected += choose_pixels::<8, 1>(
                    &planes,
                    &[source[x]],
                    &[textured[x]],
                    w,
                    radius,
                    aggregation,
                    &mut d,
                );
                assert_eq!(out[x].to_bits(), d[0].to_bits(), "radius {radius}, pixel {x}");
            }
            assert_eq!(matched, expected);
            assert!(expected > 0 && expected < w, "the data should match some pixels, not all: {expected}");
        }
    }

    #[test]
    fn census_codes_follow_their_definition() {
        // two 16-pixel vector steps and a tail; grey (MONO8 x 3) up to 765
        let (w, h) = (41, 7);
        let grey: Vec<u8> = (0..w * h).map(|i| ((i * 37 + i / w * 11) % 256) as u8).collect();
        let m = matcher(census(), w, h, &grey, &grey);
        let at = |x: isize, y: isize| {
            let (x, y) = (x.clamp(0, w as isize - 1) as usize, y.clamp(0, h as isize - 1) as usize);
            grey[y * w + x]
        };
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut code = 0u32;
                let mut bit = 0;
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        if dy == 0 && dx == 0 {
                            continue;
                        }
                        code |= u32::from(at(x + dx, y + dy) > at(x, y)) << bit;
                        bit += 1;
                    }
                }
                assert_eq!(m.codes().0[y as usize * w + x as usize], code, "({x}, {y})");
            }
        }
    }

    /// Three rejections in a row rest the match; one frame in ten probes; a kept match (or
    /// too few points to judge) ends the rest; 0 never rests.
    #[test]
    fn a_match_the_check_keeps_rejecting_rests_and_probes() {
        let a = GuideAgreement { points: 100, network_off: 10, match_off: 20 };
        let (rejected, kept) = (LidarVerdict::Network(a), LidarVerdict::Match(a));
        let config = RestConfig { after_rejections: 3, probe_every: 10 };
        let mut memory = RejectionMemory::default();
        for _ in 0..3 {
            assert!(!memory.rest_next(&config));
            memory.record(rejected);
        }
        // Nine rest, the tenth probes; rejected again, nine more rest.
        for round in 0..2 {
            for i in 0..9 {
                assert!(memory.rest_next(&config), "round {round}, frame {i}");
            }
            assert!(!memory.rest_next(&config), "round {round}: the probe");
            memory.record(rejected);
        }
        assert!(memory.rest_next(&config));
        // A probe the check keeps ends the rest at once.
        for _ in 0..8 {
            memory.rest_next(&config);
        }
        assert!(!memory.rest_next(&config));
        memory.record(kept);
        assert!(!memory.rest_next(&config));
        // Too few points keep the match: no rest either.
        for _ in 0..3 {
            memory.record(rejected);
        }
        memory.record(LidarVerdict::TooFewPoints(3));
        assert!(!memory.rest_next(&config));
        // Turned off: never.
        let mut memory = RejectionMemory::default();
        for config in [
            RestConfig { after_rejections: 0, probe_every: 10 },
            RestConfig { after_rejections: 3, probe_every: 1 },
        ] {
            for _ in 0..20 {
                memory.record(rejected);
                assert!(!memory.rest_next(&config), "{config:?}");
            }
        }
        let bad = LocalMatchConfig {
            rest: RestConfig { after_rejections: 3, probe_every: 0 },
            ..Default::default()
        };
        assert_eq!(bad.check(), Err(LocalMatchConfigError::ProbeEvery(0)));
    }
}
