//! Semi-global aggregation of the local match's costs (Hirschmüller, "Stereo Processing by
//! Semiglobal Matching and Mutual Information", PAMI 2008), in the band of candidates around
//! the network's answer.
//!
//! The box sums of the census costs (the census method's, at `semi_global.radius` and
//! `.aggregation`) are aggregated along four scan lines (left to right, right to left, top
//! down, bottom up): `L_r(p, d) = C(p, d) + min(L_r(q, d), L_r(q, d ± 1) + P1,
//! min_k L_r(q, k) + P2) - min_k L_r(q, k)` for the previous pixel `q` on the line, and the
//! choice (the census method's: best candidate, parabola, rounding offsets) is made on the sum
//! of the four. Candidates are offsets from each pixel's rounded answer, so a candidate of `q`
//! is compared with the one of `p` at the same *absolute* disparity: `q`'s lanes are shifted
//! by `round(D_q) - round(D_p)` first. Out of the band (a shift past it) a candidate has no
//! predecessor but the P2 jump.
//!
//! The frame is split at a middle row into a top and a bottom part, and matched in two phases,
//! each part on one pixel thread (with a helper; one after the other without, the same bits):
//! first, the top part streams its rows' window sums into a cost volume and runs the
//! left-to-right and top-down lines down to the middle, while the bottom part makes its window
//! sums and runs the right-to-left and bottom-up lines up to the middle, each into its rows
//! of a second volume; then each part runs the other two lines through the other part's rows
//! (top-down through the bottom part, bottom-up through the top part), adds the two lines
//! that part stored, and chooses each row as soon as its four sums are complete. (Before: the
//! same two volumes and lines, in a first pass top down and a second bottom up on one thread,
//! 21 ms at 1242x375 on the AVX-512 EPYC VM.) The lines take rows in pairs: a line's steps are
//! a serial chain per row, and two rows' chains interleaved keep the core busy (the AVX2 pair;
//! the portable rows, which also take a part's odd last row, run a pair's rows one after the
//! other, the same bits). Both volumes are `[height][width][16]` u16 (16 lanes: up to 15
//! candidates and the rounding offsets' lane), made at the frame size; nothing is allocated per
//! frame.

use super::{
    choose_row, Band, LocalMatchStats, SearchInputs, SemiGlobalConfig, MAX_AGGREGATION, MAX_RADIUS, NBITS,
};
use crate::engine::helper::{join_on, PixelHelper};
use std::ops::Range;
use std::time::Instant;

/// Lanes per pixel: the candidates (at most 2·MAX_RADIUS + 1) and the rounding offsets' lane.
pub(super) const LANES: usize = 16;
const _: () = assert!(2 * MAX_RADIUS + 2 <= LANES);

/// A path cost no candidate reaches (lanes outside the band, a shift past it): far above any
/// real one, and `INF + P` stays below u16::MAX.
const INF: u16 = 0x3fff;
/// The choice compares sums as i16 (super::choose_pixels): 4 paths must stay below this,
/// the sum of lanes that are no candidate.
const CHOICE_MAX: u32 = i16::MAX as u32;
const WORST: u16 = i16::MAX as u16;

/// Whether 4 paths of the largest window sum plus P2 fit the choice's signed 16-bit compare
/// (and one path stays below [`INF`]) at the config's aggregation.
pub(super) fn penalties_fit(config: &SemiGlobalConfig) -> bool {
    let (small, large) = (config.small_step, config.large_step);
    if !(small.is_finite() && large.is_finite() && 0.0 <= small && small <= large) {
        return false;
    }
    let area = (config.aggregation.min(MAX_AGGREGATION) as f32).powi(2);
    let path = (f32::from(NBITS) + large) * area;
    path < f32::from(INF) && 4.0 * path <= CHOICE_MAX as f32
}

/// The two volumes and the row scratch of one frame size.
#[derive(Debug, Clone)]
pub(super) struct Paths {
    /// P1 and P2 in window-sum units.
    small: u16,
    large: u16,
    /// `[h][w][LANES]`: each pixel's window sums (the last lane: its rounding offsets').
    cost: Vec<u16>,
    /// `[h][w][LANES]`: the first phase's two lines: left-to-right + top-down in the top part's
    /// rows, right-to-left + bottom-up in the bottom part's.
    stored: Vec<u16>,
    /// The top-down line's sums of the previous row, `[w][LANES]`.
    vertical: Vec<u16>,
    /// The bottom-up line's sums of the previous (lower) row, `[w][LANES]`.
    vertical_up: Vec<u16>,
    /// Two rows' four-path sums, the choice's input, in the top part (the lower row first).
    total: Vec<u16>,
    /// The same in the bottom part (the upper row first).
    total_down: Vec<u16>,
    /// Each pixel's rounded answer (the lanes' origin), `[h][w]`.
    base: Vec<i32>,
    /// The choice's texture mask: every pixel (the paths carry plain surfaces).
    textured: Vec<bool>,
}

impl Paths {
    pub(super) fn new(config: &SemiGlobalConfig, aggregation: usize, width: usize, height: usize) -> Self {
        let area = (aggregation * aggregation) as f32;
        // penalties_fit (checked with the config) keeps both below INF.
        let units = |p: f32| (p * area).round() as u16;
        let volume = width * height * LANES;
        Self {
            small: units(config.small_step),
            large: units(config.large_step),
            cost: vec![0; volume],
            stored: vec![0; volume],
            vertical: vec![0; width * LANES],
            vertical_up: vec![0; width * LANES],
            total: vec![0; 2 * width * LANES],
            total_down: vec![0; 2 * width * LANES],
            base: vec![0; width * height],
            textured: vec![true; width],
        }
    }

    /// Matches `out` (the answer `inputs.source`) in place, the parts on this thread and
    /// `helper`'s (`bands`: their window scratch); rows not reached by `stop_at` keep the
    /// answer (the second phase writes each part's rows from the middle out).
    pub(super) fn refine(
        &mut self,
        inputs: &SearchInputs<'_>,
        bands: [&mut Band; 2],
        helper: Option<&PixelHelper>,
        out: &mut [f32],
        stop_at: Option<Instant>,
    ) -> LocalMatchStats {
        let (w, h) = (inputs.width, inputs.height);
        let valid = lane_mask(2 * inputs.config.radius + 1);
        for (b, &d0) in self.base.iter_mut().zip(inputs.source) {
            // The lanes' origin, as super::row_starts rounds it.
            *b = if d0 > 0.0 && d0 < w as f32 { (d0 + 0.5) as i32 } else { 0 };
        }
        let n = w * LANES;
        // An even middle: the top part's rows pair up from row 0 and from the middle up.
        let mid = (h / 2) & !1;
        let lines = Lines { base: &self.base, width: w, valid, penalties: (self.small, self.large) };
        let (cost_top, cost_bottom) = self.cost.split_at_mut(mid * n);
        let (stored_top, stored_bottom) = self.stored.split_at_mut(mid * n);
        let (down, up) = (&mut self.vertical[..], &mut self.vertical_up[..]);
        let [band_top, band_bottom] = bands;
        // Phase 1: window sums and the first two lines of each part.
        let (mut top_done, mut bottom_done) = (false, false);
        join_on(
            helper,
            || {
                let reached = inputs.window_rows::<LANES>(band_top, 0..mid, stop_at, |y, sums| {
                    cost_top[y * n..(y + 1) * n].copy_from_slice(sums);
                    if y % 2 == 1 {
                        let rows = y - 1..y + 1;
                        lines.down::<false>(
                            rows,
                            &cost_top[(y - 1) * n..],
                            down,
                            &[],
                            &mut stored_top[(y - 1) * n..],
                        );
                    }
                });
                top_done = reached == mid;
            },
            || {
                let reached = inputs.window_rows::<LANES>(band_bottom, mid..h, stop_at, |y, sums| {
                    cost_bottom[(y - mid) * n..(y - mid + 1) * n].copy_from_slice(sums);
                });
                bottom_done = reached == h
                    && lines.up_through(mid..h, cost_bottom, None, up, stored_bottom, stop_at, |_, _| {});
            },
        );
        if !(top_done && bottom_done) {
            return LocalMatchStats { kept: w * h, complete: false, ..Default::default() };
        }
        // Phase 2: the other two lines through each part, and the choice of its rows.
        let (radius, aggregation) = (inputs.config.radius, inputs.config.aggregation);
        let textured = &self.textured;
        let choose = |y: usize, total: &[u16], out: &mut [f32], stats: &mut LocalMatchStats| {
            let row = y * w..(y + 1) * w;
            let s = choose_row::<LANES>(&inputs.source[row], total, textured, radius, aggregation, out);
            stats.matched += s.matched;
            stats.kept += s.kept;
        };
        let (out_top, out_bottom) = out.split_at_mut(mid * w);
        let (total_up, total_down) = (&mut self.total[..], &mut self.total_down[..]);
        let mut top = LocalMatchStats { complete: true, ..Default::default() };
        let mut bottom = top;
        join_on(
            helper,
            || {
                // Top down through the bottom part: left-to-right + top-down onto its stored lines.
                let mut y = mid;
                while y < h {
                    if (y - mid).is_multiple_of(16) && stop_at.is_some_and(|t| Instant::now() >= t) {
                        bottom.kept += (h - y) * w;
                        bottom.complete = false;
                        break;
                    }
                    let rows = if h - y >= 2 { 2 } else { 1 };
                    let at = (y - mid) * n..(y - mid + rows) * n;
                    let total = &mut total_down[..rows * n];
                    lines.down::<true>(
                        y..y + rows,
                        &cost_bottom[at.clone()],
                        down,
                        &stored_bottom[at],
                        total,
                    );
                    for r in 0..rows {
                        let row = &mut out_bottom[(y + r - mid) * w..(y + r - mid + 1) * w];
                        choose(y + r, &total[r * n..(r + 1) * n], row, &mut bottom);
                    }
                    y += rows;
                }
            },
            || {
                // Bottom up through the top part: right-to-left + bottom-up onto its stored lines.
                let stored = Some(&*stored_top);
                let finished =
                    lines.up_through(0..mid, cost_top, stored, up, total_up, stop_at, |y, total| {
                        choose(y, total, &mut out_top[y * w..(y + 1) * w], &mut top)
                    });
                if !finished {
                    top.complete = false;
                }
            },
        );
        // Rows of the top part not reached (it goes up from the middle): counted here.
        let chosen_top = top.matched + top.kept;
        top.kept += mid * w - chosen_top;
        LocalMatchStats {
            matched: top.matched + bottom.matched,
            kept: top.kept + bottom.kept,
            complete: top.complete && bottom.complete,
            ..Default::default()
        }
    }

    /// Pass 1 for rows `y..y + rows` (1 or 2; their costs in `cost`, rows above done): the
    /// left-to-right and top-down lines' sums into `forward` (the test's whole-frame order).
    #[cfg(test)]
    fn forward_lines(&mut self, y: usize, rows: usize, w: usize, valid: &[u16; LANES]) {
        let n = w * LANES;
        let lines = Lines { base: &self.base, width: w, valid: *valid, penalties: (self.small, self.large) };
        let out = &mut self.stored[y * n..(y + rows) * n];
        lines.down::<false>(y..y + rows, &self.cost[y * n..(y + rows) * n], &mut self.vertical, &[], out);
    }

    /// Pass 2 for rows `y..y + rows` (1 or 2; rows below done): the right-to-left and
    /// bottom-up lines, and the four-path sums into `total` (the lower row first).
    #[cfg(test)]
    fn backward_lines(&mut self, y: usize, rows: usize, w: usize, h: usize, valid: &[u16; LANES]) {
        let n = w * LANES;
        let end = y + rows;
        let below = (end < h).then(|| &self.base[end * w..(end + 1) * w]);
        backward_rows::<true>(
            &self.cost[y * n..end * n],
            &self.stored[y * n..end * n],
            &self.base[y * w..end * w],
            below,
            valid,
            (self.small, self.large),
            &mut self.vertical,
            &mut self.total[..rows * n],
        );
    }
}

/// What every line of a frame shares: the lanes' origins, the valid lanes, the penalties.
#[derive(Clone, Copy)]
struct Lines<'a> {
    /// Each pixel's rounded answer, `[h][w]`.
    base: &'a [i32],
    width: usize,
    valid: [u16; LANES],
    penalties: (u16, u16),
}

impl Lines<'_> {
    fn bases(&self, rows: Range<usize>) -> &[i32] {
        &self.base[rows.start * self.width..rows.end * self.width]
    }

    /// The left-to-right and top-down lines for `rows` (1 or 2; `cost`: theirs, from its
    /// start; `vertical`: the top-down sums of the row above). `COMBINE`: `out` gets the four-path
    /// sums for the choice with `stored` (the rows' other two lines), the upper row first; else
    /// the two lines' sum.
    fn down<const COMBINE: bool>(
        &self,
        rows: Range<usize>,
        cost: &[u16],
        vertical: &mut [u16],
        stored: &[u16],
        out: &mut [u16],
    ) {
        let above = rows.start.checked_sub(1).map(|u| self.bases(u..u + 1));
        let n = rows.len() * self.width * LANES;
        let stored = if COMBINE { &stored[..n] } else { stored };
        let (cost, out) = (&cost[..n], &mut out[..n]);
        forward_rows::<COMBINE>(
            cost,
            self.bases(rows),
            above,
            &self.valid,
            self.penalties,
            vertical,
            stored,
            out,
        );
    }

    /// The right-to-left and bottom-up lines through `rows`, bottom up in pairs (`cost`, and
    /// `stored` if given, from `rows.start`; `vertical`: the bottom-up sums of the row below
    /// `rows`). With `stored` (the rows' other two lines): the four-path sums of each row into
    /// `out`'s first row, handed to `each(y, sums)`; without: the two lines' sums into `out`'s
    /// rows. Stops at a row boundary (every 16 rows) past `stop_at`; says whether it finished.
    #[allow(clippy::too_many_arguments)]
    fn up_through(
        &self,
        rows: Range<usize>,
        cost: &[u16],
        stored: Option<&[u16]>,
        vertical: &mut [u16],
        out: &mut [u16],
        stop_at: Option<Instant>,
        mut each: impl FnMut(usize, &[u16]),
    ) -> bool {
        let n = self.width * LANES;
        let h = self.base.len() / self.width;
        let mut end = rows.end;
        while end > rows.start {
            if (rows.end - end).is_multiple_of(16) && stop_at.is_some_and(|t| Instant::now() >= t) {
                return false;
            }
            let pair = if end - rows.start >= 2 { 2 } else { 1 };
            let top = end - pair;
            let below = (end < h).then(|| self.bases(end..end + 1));
            let at = (top - rows.start) * n..(end - rows.start) * n;
            let (bases, (v, p)) = (self.bases(top..end), (&self.valid, self.penalties));
            match stored {
                Some(stored) => {
                    let total = &mut out[..pair * n];
                    backward_rows::<true>(
                        &cost[at.clone()],
                        &stored[at],
                        bases,
                        below,
                        v,
                        p,
                        vertical,
                        total,
                    );
                    // (the lower row first)
                    for (i, y) in (top..end).rev().enumerate() {
                        each(y, &total[i * n..(i + 1) * n]);
                    }
                }
                None => {
                    let sums = &mut out[at.clone()];
                    backward_rows::<false>(&cost[at], &[], bases, below, v, p, vertical, sums);
                }
            }
            end = top;
        }
        true
    }
}

/// [`forward_row`] for 1 or 2 consecutive rows (`bases.len() / above's width` of them).
#[allow(clippy::too_many_arguments)]
fn forward_rows<const COMBINE: bool>(
    costs: &[u16],
    bases: &[i32],
    above: Option<&[i32]>,
    valid: &[u16; LANES],
    penalties: (u16, u16),
    vertical: &mut [u16],
    stored: &[u16],
    out: &mut [u16],
) {
    let w = vertical.len() / LANES;
    let rows = bases.len() / w;
    #[cfg(target_arch = "x86_64")]
    if rows == 2 && crate::simd::avx2() {
        avx2::forward_pair::<COMBINE>(costs, bases, above, valid, penalties, vertical, stored, out);
        return;
    }
    let n = w * LANES;
    for r in 0..rows {
        let above = if r == 0 { above } else { Some(&bases[(r - 1) * w..r * w]) };
        let (c, b) = (&costs[r * n..(r + 1) * n], &bases[r * w..(r + 1) * w]);
        let stored = if COMBINE { &stored[r * n..(r + 1) * n] } else { &[] };
        forward_row::<COMBINE>(c, b, above, valid, penalties, vertical, stored, &mut out[r * n..(r + 1) * n]);
    }
}

/// [`backward_row`] for 1 or 2 consecutive rows, bottom up. `COMBINE`: `out` gets the
/// four-path sums, the lower row first; else the two lines' sums, the rows in order.
#[allow(clippy::too_many_arguments)]
fn backward_rows<const COMBINE: bool>(
    costs: &[u16],
    stored: &[u16],
    bases: &[i32],
    below: Option<&[i32]>,
    valid: &[u16; LANES],
    penalties: (u16, u16),
    vertical: &mut [u16],
    out: &mut [u16],
) {
    let w = vertical.len() / LANES;
    let rows = bases.len() / w;
    #[cfg(target_arch = "x86_64")]
    if rows == 2 && crate::simd::avx2() {
        avx2::backward_pair::<COMBINE>(costs, stored, bases, below, valid, penalties, vertical, out);
        return;
    }
    let n = w * LANES;
    for (i, r) in (0..rows).rev().enumerate() {
        let below = if r + 1 == rows { below } else { Some(&bases[(r + 1) * w..(r + 2) * w]) };
        let (c, b) = (&costs[r * n..(r + 1) * n], &bases[r * w..(r + 1) * w]);
        let (stored, o) = if COMBINE { (&stored[r * n..(r + 1) * n], i) } else { (&[][..], r) };
        backward_row::<COMBINE>(
            c,
            stored,
            b,
            below,
            valid,
            penalties,
            vertical,
            &mut out[o * n..(o + 1) * n],
        );
    }
}

/// All ones in lanes `0..k` (the candidates), zero elsewhere.
fn lane_mask(k: usize) -> [u16; LANES] {
    std::array::from_fn(|c| if c < k { u16::MAX } else { 0 })
}

/// One step of a line: `out = cost + min(prev aligned, its neighbours + small, min(prev) +
/// large) - min(prev)` lane by lane, `prev` being the previous pixel's sums with its lanes moved
/// by `shift = round(D_q) - round(D_p)` (lane c of `p` meets lane `c - shift` of `q`). Lanes
/// outside `valid` come out INF. Neighbours mostly share their rounded answer: shifts of
/// -1, 0 and 1 get their own code (fixed lane moves, which compile to shuffles).
#[inline(always)]
fn step(
    prev: &[u16; LANES],
    shift: i32,
    cost: &[u16],
    valid: &[u16; LANES],
    small: u16,
    large: u16,
    out: &mut [u16; LANES],
) {
    match shift {
        0 => step_by::<0>(prev, cost, valid, small, large, out),
        1 => step_by::<1>(prev, cost, valid, small, large, out),
        -1 => step_by::<-1>(prev, cost, valid, small, large, out),
        s if s.unsigned_abs() as usize >= LANES => {
            // Nothing aligned: only the jump reaches this pixel.
            let least = lane_min(prev);
            let jump = least.saturating_add(large);
            for c in 0..LANES {
                let v = cost[c] + (jump - least);
                out[c] = (v & valid[c]) | (INF & !valid[c]);
            }
        }
        s => {
            let mut padded = [INF; 3 * LANES];
            padded[LANES..2 * LANES].copy_from_slice(prev);
            // Lane c of p reads lane c - s of q: padded[LANES + c - s].
            let at = (LANES as i32 - s) as usize;
            let lane = |d: usize| -> [u16; LANES] { std::array::from_fn(|c| padded[at + c + d - 1]) };
            finish(&lane(0), &lane(1), &lane(2), lane_min(prev), cost, valid, small, large, out);
        }
    }
}

/// [`step`] for a fixed shift.
#[inline(always)]
fn step_by<const SHIFT: i32>(
    prev: &[u16; LANES],
    cost: &[u16],
    valid: &[u16; LANES],
    small: u16,
    large: u16,
    out: &mut [u16; LANES],
) {
    // Lane c of p meets lane c - SHIFT of q; its neighbours c - SHIFT ∓ 1.
    let lane = |d: i32| -> [u16; LANES] {
        std::array::from_fn(|c| {
            let j = c as i32 - SHIFT + d;
            if (0..LANES as i32).contains(&j) {
                prev[j as usize]
            } else {
                INF
            }
        })
    };
    finish(&lane(-1), &lane(0), &lane(1), lane_min(prev), cost, valid, small, large, out);
}

/// The recurrence on the predecessor's sums aligned to each lane (`moved`) and to its two
/// neighbours (`below`, `above`); `least` is the predecessor's minimum.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn finish(
    below: &[u16; LANES],
    moved: &[u16; LANES],
    above: &[u16; LANES],
    least: u16,
    cost: &[u16],
    valid: &[u16; LANES],
    small: u16,
    large: u16,
    out: &mut [u16; LANES],
) {
    let jump = least + large;
    for c in 0..LANES {
        let best = moved[c].min(below[c].saturating_add(small)).min(above[c].saturating_add(small)).min(jump);
        // best >= least: every term is a predecessor's sum (or INF) plus a penalty.
        let v = cost[c] + (best - least);
        out[c] = (v & valid[c]) | (INF & !valid[c]);
    }
}

/// The least lane (a halving tree: vector mins).
#[inline(always)]
fn lane_min(v: &[u16; LANES]) -> u16 {
    let mut m = *v;
    let mut n = LANES / 2;
    while n > 0 {
        for c in 0..n {
            m[c] = m[c].min(m[c + n]);
        }
        n /= 2;
    }
    m[0]
}

/// The first step of a line: the costs alone.
#[inline(always)]
fn start(cost: &[u16], valid: &[u16; LANES], out: &mut [u16; LANES]) {
    for c in 0..LANES {
        out[c] = (cost[c] & valid[c]) | (INF & !valid[c]);
    }
}

crate::simd::multiversioned! {
/// Pass 1 for one row: `vertical` holds the top-down line's sums of the row above (`above`:
/// its bases; None for the first row) and is updated in place; `out = left-to-right +
/// top-down`.
/// `COMBINE`: `out` is instead the four-path sums for the choice with `stored` (the row's
/// other two lines), as [`backward_row`] makes them.
#[allow(clippy::too_many_arguments)]
fn forward_row<const COMBINE: bool>(
    costs: &[u16],
    bases: &[i32],
    above: Option<&[i32]>,
    valid: &[u16; LANES],
    (small, large): (u16, u16),
    vertical: &mut [u16],
    stored: &[u16],
    out: &mut [u16],
) {
    let mut line = [0u16; LANES];
    let mut next = [0u16; LANES];
    for (x, &b) in bases.iter().enumerate() {
        let lanes = x * LANES..(x + 1) * LANES;
        let cost = &costs[lanes.clone()];
        match x {
            0 => start(cost, valid, &mut next),
            _ => step(&line, bases[x - 1] - b, cost, valid, small, large, &mut next),
        }
        line = next;
        let v: &mut [u16; LANES] = (&mut vertical[lanes.clone()]).try_into().expect("LANES lanes");
        match above {
            None => start(cost, valid, &mut next),
            Some(above) => step(v, above[x] - b, cost, valid, small, large, &mut next),
        }
        *v = next;
        if COMBINE {
            four_paths(&stored[lanes.clone()], &line, &next, cost, valid, &mut out[lanes]);
        } else {
            for ((o, &a), &b) in out[lanes].iter_mut().zip(&line).zip(&next) {
                *o = a + b;
            }
        }
    }
}
}

/// The choice's input at one pixel: the four lines' sums (`stored`: two, `line` and `column`
/// the other two), candidates clamped to what its signed compare orders, other lanes the
/// worst, the last lane the rounding offsets' window sum (from `cost`).
#[inline(always)]
fn four_paths(
    stored: &[u16],
    line: &[u16; LANES],
    column: &[u16; LANES],
    cost: &[u16],
    valid: &[u16; LANES],
    out: &mut [u16],
) {
    // Candidates' four sums fit (penalties_fit); other lanes become the worst sum.
    for c in 0..LANES {
        let sum = stored[c].wrapping_add(line[c]).wrapping_add(column[c]);
        out[c] = (sum & valid[c]) | (WORST & !valid[c]);
    }
    out[LANES - 1] = cost[LANES - 1];
}

crate::simd::multiversioned! {
/// The right-to-left and bottom-up lines of one row (`vertical`: the row below's, `below` its
/// bases; None for the last row). `COMBINE`: `out` gets the four-path sums for the choice with
/// `stored` (the row's other two lines, [`four_paths`]); else the two lines' sum.
#[allow(clippy::too_many_arguments)]
fn backward_row<const COMBINE: bool>(
    costs: &[u16],
    stored: &[u16],
    bases: &[i32],
    below: Option<&[i32]>,
    valid: &[u16; LANES],
    (small, large): (u16, u16),
    vertical: &mut [u16],
    out: &mut [u16],
) {
    let w = bases.len();
    let mut line = [0u16; LANES];
    let mut next = [0u16; LANES];
    for x in (0..w).rev() {
        let b = bases[x];
        let lanes = x * LANES..(x + 1) * LANES;
        let cost = &costs[lanes.clone()];
        match x + 1 < w {
            false => start(cost, valid, &mut next),
            true => step(&line, bases[x + 1] - b, cost, valid, small, large, &mut next),
        }
        line = next;
        let v: &mut [u16; LANES] = (&mut vertical[lanes.clone()]).try_into().expect("LANES lanes");
        match below {
            None => start(cost, valid, &mut next),
            Some(below) => step(v, below[x] - b, cost, valid, small, large, &mut next),
        }
        *v = next;
        if COMBINE {
            four_paths(&stored[lanes.clone()], &line, &next, cost, valid, &mut out[lanes]);
        } else {
            for ((o, &a), &b) in out[lanes].iter_mut().zip(&line).zip(&next) {
                *o = a + b;
            }
        }
    }
}
}

/// The lines' pairs of rows in AVX2: one pixel's 16 lanes are one register, the lane moves of
/// shifts -1, 0 and 1 are byte alignments (other shifts take the portable [`step`]); the same
/// bits as the portable rows (tested: single rows run those).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{INF, LANES, WORST};
    use std::arch::x86_64::*;

    /// The constants of a row's steps.
    #[derive(Clone, Copy)]
    struct Consts {
        valid: __m256i,
        inf: __m256i,
        small: __m256i,
        large: __m256i,
        /// The worst four-path sum, for lanes that are no candidate.
        worst: __m256i,
        /// All ones in the last lane (the rounding offsets' window sum).
        offsets: __m256i,
        valid_lanes: [u16; LANES],
        penalties: (u16, u16),
    }

    /// [`super::forward_rows`] of two rows (`bases`: both rows'), the same result as one
    /// row after the other: the two left-to-right chains are interleaved.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward_pair<const COMBINE: bool>(
        costs: &[u16],
        bases: &[i32],
        above: Option<&[i32]>,
        valid: &[u16; LANES],
        penalties: (u16, u16),
        vertical: &mut [u16],
        stored: &[u16],
        out: &mut [u16],
    ) {
        assert!(crate::simd::avx2());
        let w = vertical.len() / LANES;
        let n = 2 * w * LANES;
        assert!(bases.len() == 2 * w && costs.len() >= n && out.len() >= n);
        assert!(!COMBINE || stored.len() >= n);
        assert!(above.is_none_or(|a| a.len() >= w));
        // SAFETY: AVX2 is present (checked above); the lengths are checked.
        #[allow(unsafe_code)]
        unsafe {
            forward_pair_avx2::<COMBINE>(costs, bases, above, valid, penalties, vertical, stored, out)
        }
    }

    /// [`super::backward_rows`] of two rows, the same result as one row after the other.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward_pair<const COMBINE: bool>(
        costs: &[u16],
        stored: &[u16],
        bases: &[i32],
        below: Option<&[i32]>,
        valid: &[u16; LANES],
        penalties: (u16, u16),
        vertical: &mut [u16],
        out: &mut [u16],
    ) {
        assert!(crate::simd::avx2());
        let w = vertical.len() / LANES;
        let n = 2 * w * LANES;
        assert!(bases.len() == 2 * w && costs.len() >= n && out.len() >= n);
        assert!(!COMBINE || stored.len() >= n);
        assert!(below.is_none_or(|b| b.len() >= w));
        // SAFETY: AVX2 is present (checked above); the lengths are checked.
        #[allow(unsafe_code)]
        unsafe {
            backward_pair_avx2::<COMBINE>(costs, stored, bases, below, valid, penalties, vertical, out)
        }
    }

    /// The choice's input from the four lines ([`super::four_paths`]).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn four_paths(stored: __m256i, line: __m256i, column: __m256i, cost: __m256i, k: &Consts) -> __m256i {
        let s = _mm256_add_epi16(_mm256_add_epi16(stored, line), column);
        let s = _mm256_or_si256(_mm256_and_si256(s, k.valid), _mm256_andnot_si256(k.valid, k.worst));
        _mm256_blendv_epi8(s, cost, k.offsets)
    }

    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    fn forward_pair_avx2<const COMBINE: bool>(
        costs: &[u16],
        bases: &[i32],
        above: Option<&[i32]>,
        valid: &[u16; LANES],
        penalties: (u16, u16),
        vertical: &mut [u16],
        stored: &[u16],
        out: &mut [u16],
    ) {
        let k = consts(valid, penalties);
        let w = vertical.len() / LANES;
        let n = w * LANES;
        let (ba, bb) = bases.split_at(w);
        let (oa, ob) = out.split_at_mut(n);
        let (mut la, mut lb) = (k.inf, k.inf);
        for x in 0..w {
            let lanes = x * LANES..(x + 1) * LANES;
            let (ca, cb) = (load(&costs[lanes.clone()]), load(&costs[n + x * LANES..]));
            if x == 0 {
                (la, lb) = (start(ca, &k), start(cb, &k));
            } else {
                la = step(la, ba[x - 1] - ba[x], ca, &k);
                lb = step(lb, bb[x - 1] - bb[x], cb, &k);
            }
            let ta = match above {
                None => start(ca, &k),
                Some(above) => step(load(&vertical[lanes.clone()]), above[x] - ba[x], ca, &k),
            };
            let tb = step(ta, ba[x] - bb[x], cb, &k);
            store(&mut vertical[lanes.clone()], tb);
            if COMBINE {
                let (sa, sb) = (load(&stored[lanes.clone()]), load(&stored[n + x * LANES..]));
                store(&mut oa[lanes.clone()], four_paths(sa, la, ta, ca, &k));
                store(&mut ob[lanes], four_paths(sb, lb, tb, cb, &k));
            } else {
                store(&mut oa[lanes.clone()], _mm256_add_epi16(la, ta));
                store(&mut ob[lanes], _mm256_add_epi16(lb, tb));
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    fn backward_pair_avx2<const COMBINE: bool>(
        costs: &[u16],
        stored: &[u16],
        bases: &[i32],
        below: Option<&[i32]>,
        valid: &[u16; LANES],
        penalties: (u16, u16),
        vertical: &mut [u16],
        out: &mut [u16],
    ) {
        let k = consts(valid, penalties);
        let w = vertical.len() / LANES;
        let n = w * LANES;
        let (ba, bb) = bases.split_at(w);
        // Combined: the lower row (b) first; stored: the rows in order.
        let (first, second) = out.split_at_mut(n);
        let (ta_out, tb_out) = if COMBINE { (second, first) } else { (first, second) };
        let (mut ra, mut rb) = (k.inf, k.inf);
        for x in (0..w).rev() {
            let lanes = x * LANES..(x + 1) * LANES;
            let (ca, cb) = (load(&costs[lanes.clone()]), load(&costs[n + x * LANES..]));
            if x + 1 == w {
                (ra, rb) = (start(ca, &k), start(cb, &k));
            } else {
                ra = step(ra, ba[x + 1] - ba[x], ca, &k);
                rb = step(rb, bb[x + 1] - bb[x], cb, &k);
            }
            let ub = match below {
                None => start(cb, &k),
                Some(below) => step(load(&vertical[lanes.clone()]), below[x] - bb[x], cb, &k),
            };
            let ua = step(ub, bb[x] - ba[x], ca, &k);
            store(&mut vertical[lanes.clone()], ua);
            if COMBINE {
                let (fa, fb) = (load(&stored[lanes.clone()]), load(&stored[n + x * LANES..]));
                store(&mut tb_out[lanes.clone()], four_paths(fb, rb, ub, cb, &k));
                store(&mut ta_out[lanes], four_paths(fa, ra, ua, ca, &k));
            } else {
                store(&mut tb_out[lanes.clone()], _mm256_add_epi16(rb, ub));
                store(&mut ta_out[lanes], _mm256_add_epi16(ra, ua));
            }
        }
    }

    #[allow(unsafe_code)] // loads and stores of 16 u16 inside checked slices
    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(v: &[u16]) -> __m256i {
        let v: &[u16; LANES] = v[..LANES].try_into().expect("16 lanes");
        // SAFETY: 16 u16, the 32 bytes an unaligned load reads.
        unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
    }

    #[allow(unsafe_code)] // see load
    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(v: &mut [u16], x: __m256i) {
        let v: &mut [u16; LANES] = (&mut v[..LANES]).try_into().expect("16 lanes");
        // SAFETY: 16 u16, the 32 bytes an unaligned store writes.
        unsafe { _mm256_storeu_si256(v.as_mut_ptr().cast(), x) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn consts(valid: &[u16; LANES], (small, large): (u16, u16)) -> Consts {
        Consts {
            valid: load(valid),
            inf: _mm256_set1_epi16(INF as i16),
            small: _mm256_set1_epi16(small as i16),
            large: _mm256_set1_epi16(large as i16),
            worst: _mm256_set1_epi16(WORST as i16),
            offsets: _mm256_setr_epi16(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1),
            valid_lanes: *valid,
            penalties: (small, large),
        }
    }

    /// Lane c <- lane c - N (N = 1, 2), the first N lanes INF.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn up<const BYTES: i32>(v: __m256i, inf: __m256i) -> __m256i {
        // low half: INF's high bytes then v's low half; high half: v's low half then its high.
        let carry = _mm256_permute2x128_si256::<0x02>(v, inf);
        _mm256_alignr_epi8::<BYTES>(v, carry)
    }

    /// Lane c <- lane c + N (N = 1, 2), the last N lanes INF.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn down<const BYTES: i32>(v: __m256i, inf: __m256i) -> __m256i {
        let carry = _mm256_permute2x128_si256::<0x31>(v, inf);
        _mm256_alignr_epi8::<BYTES>(carry, v)
    }

    /// The least lane, in every lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn least(v: __m256i) -> __m256i {
        let m = _mm_min_epu16(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
        _mm256_broadcastw_epi16(_mm_minpos_epu16(m))
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn start(cost: __m256i, k: &Consts) -> __m256i {
        _mm256_or_si256(_mm256_and_si256(cost, k.valid), _mm256_andnot_si256(k.valid, k.inf))
    }

    /// [`super::step`].
    #[inline]
    #[target_feature(enable = "avx2")]
    fn step(prev: __m256i, shift: i32, cost: __m256i, k: &Consts) -> __m256i {
        let (below, moved, above) = match shift {
            0 => (up::<14>(prev, k.inf), prev, down::<2>(prev, k.inf)),
            1 => (up::<12>(prev, k.inf), up::<14>(prev, k.inf), prev),
            -1 => (prev, down::<2>(prev, k.inf), down::<4>(prev, k.inf)),
            _ => return step_far(prev, shift, cost, k),
        };
        let least = least(prev);
        let jump = _mm256_adds_epu16(least, k.large);
        let near = _mm256_min_epu16(_mm256_adds_epu16(below, k.small), _mm256_adds_epu16(above, k.small));
        let best = _mm256_min_epu16(_mm256_min_epu16(moved, near), jump);
        let v = _mm256_add_epi16(cost, _mm256_sub_epi16(best, least));
        start(v, k)
    }

    /// [`step`] for the rare shifts past ±1: the portable step.
    #[cold]
    #[inline(never)]
    #[target_feature(enable = "avx2")]
    fn step_far(prev: __m256i, shift: i32, cost: __m256i, k: &Consts) -> __m256i {
        let (mut p, mut c, mut o) = ([0u16; LANES], [0u16; LANES], [0u16; LANES]);
        store(&mut p, prev);
        store(&mut c, cost);
        super::step(&p, shift, &c, &k.valid_lanes, k.penalties.0, k.penalties.1, &mut o);
        load(&o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SGM's four lines by the definition, in absolute disparities and i64: candidate `c` of
    /// pixel `p` is disparity `base[p] + c`; the previous pixel's candidates at the same, ±1
    /// and any other disparity.
    fn reference(cost: &[u16], base: &[i32], w: usize, h: usize, k: usize, p1: i64, p2: i64) -> Vec<i64> {
        let at = |x: usize, y: usize, c: usize| i64::from(cost[(y * w + x) * LANES + c]);
        let mut total = vec![0i64; w * h * k];
        let lines: [(isize, isize); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];
        for (dx, dy) in lines {
            let mut path = vec![0i64; w * h * k];
            let xs: Vec<usize> = if dx < 0 { (0..w).rev().collect() } else { (0..w).collect() };
            let ys: Vec<usize> = if dy < 0 { (0..h).rev().collect() } else { (0..h).collect() };
            for &y in &ys {
                for &x in &xs {
                    let (qx, qy) = (x as isize - dx, y as isize - dy);
                    let p = y * w + x;
                    if qx < 0 || qy < 0 || qx >= w as isize || qy >= h as isize {
                        for c in 0..k {
                            path[p * k + c] = at(x, y, c);
                        }
                        continue;
                    }
                    let q = qy as usize * w + qx as usize;
                    let prev = &path[q * k..(q + 1) * k].to_vec();
                    let least = *prev.iter().min().unwrap();
                    for c in 0..k {
                        let d = i64::from(base[p]) + c as i64;
                        let mut best = least + p2;
                        for (cq, &v) in prev.iter().enumerate() {
                            let dq = i64::from(base[q]) + cq as i64;
                            match (d - dq).abs() {
                                0 => best = best.min(v),
                                1 => best = best.min(v + p1),
                                _ => {}
                            }
                        }
                        path[p * k + c] = at(x, y, c) + best - least;
                    }
                }
            }
            total.iter_mut().zip(&path).for_each(|(t, v)| *t += v);
        }
        total
    }

    #[test]
    fn the_four_lines_follow_the_definition() {
        let (w, h, radius) = (37, 11, 5);
        let k = 2 * radius + 1;
        let config = SemiGlobalConfig { radius, aggregation: 5, small_step: 8.0, large_step: 64.0 };
        let mut paths = Paths::new(&config, config.aggregation, w, h);
        let mut seed = 0x9e37_79b9_u32;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        // Window sums of a 5x5 census (0..=600) and bases that step by 0, ±1 and more.
        for v in paths.cost.iter_mut() {
            *v = (next() % 601) as u16;
        }
        for (i, b) in paths.base.iter_mut().enumerate() {
            *b = 20 + ((i % w) / 5) as i32 + [0, 0, 0, 1, -1, 3, -9, 0][(next() % 8) as usize];
        }
        let valid = lane_mask(k);
        let (small, large) = (i64::from(paths.small), i64::from(paths.large));
        let want = reference(&paths.cost, &paths.base, w, h, k, small, large);
        // One row at a time (the portable rows) and in pairs as `refine` runs them (the AVX2 pair
        // where the CPU has it; h is odd: a last single row).
        for pairs in [false, true] {
            let rows = |y: usize| if pairs && y + 1 < h { 2 } else { 1 };
            let mut y = 0;
            while y < h {
                paths.forward_lines(y, rows(y), w, &valid);
                y += rows(y);
            }
            let mut end = h;
            while end > 0 {
                let n = if pairs && end >= 2 { 2 } else { 1 };
                paths.backward_lines(end - n, n, w, h, &valid);
                for (i, y) in (end - n..end).rev().enumerate() {
                    for x in 0..w {
                        for c in 0..LANES {
                            let got = paths.total[(i * w + x) * LANES + c];
                            let expected = match c {
                                c if c < k => want[(y * w + x) * k + c] as u16,
                                c if c == LANES - 1 => paths.cost[(y * w + x) * LANES + c],
                                _ => WORST,
                            };
                            assert_eq!(got, expected, "pairs {pairs}: pixel ({x}, {y}) lane {c}");
                        }
                    }
                }
                end -= n;
            }
        }
        // The other order the parts use: right-to-left + bottom-up stored first, then the
        // other two lines combined with them top down (the upper row first).
        let n = w * LANES;
        let penalties = (paths.small, paths.large);
        for pairs in [false, true] {
            let mut stored = vec![0u16; w * h * LANES];
            let mut end = h;
            while end > 0 {
                let rows = if pairs && end >= 2 { 2 } else { 1 };
                let below = (end < h).then(|| &paths.base[end * w..(end + 1) * w]);
                let (y, at) = (end - rows, (end - rows) * n..end * n);
                let bases = &paths.base[y * w..end * w];
                let out = &mut stored[at.clone()];
                backward_rows::<false>(
                    &paths.cost[at],
                    &[],
                    bases,
                    below,
                    &valid,
                    penalties,
                    &mut paths.vertical,
                    out,
                );
                end = y;
            }
            let mut y = 0;
            while y < h {
                let rows = if pairs && y + 1 < h { 2 } else { 1 };
                let above = y.checked_sub(1).map(|u| &paths.base[u * w..(u + 1) * w]);
                let at = y * n..(y + rows) * n;
                let (bases, total) = (&paths.base[y * w..(y + rows) * w], &mut paths.total[..rows * n]);
                let vertical = &mut paths.vertical;
                forward_rows::<true>(
                    &paths.cost[at.clone()],
                    bases,
                    above,
                    &valid,
                    penalties,
                    vertical,
                    &stored[at],
                    total,
                );
                for r in 0..rows {
                    for x in 0..w {
                        for c in 0..LANES {
                            let got = paths.total[(r * w + x) * LANES + c];
                            let expected = match c {
                                c if c < k => want[((y + r) * w + x) * k + c] as u16,
                                c if c == LANES - 1 => paths.cost[((y + r) * w + x) * LANES + c],
                                _ => WORST,
                            };
                            assert_eq!(
                                got,
                                expected,
                                "stored first, pairs {pairs}: ({x}, {}) lane {c}",
                                y + r
                            );
                        }
                    }
                }
                y += rows;
            }
        }
    }

    #[test]
    fn penalties_that_would_overflow_the_sums_are_refused() {
        let ok = SemiGlobalConfig::default();
        assert!(penalties_fit(&ok));
        for bad in [
            SemiGlobalConfig { large_step: 400.0, ..ok },
            SemiGlobalConfig { aggregation: 13, ..ok },
            SemiGlobalConfig { small_step: 65.0, ..ok },
            SemiGlobalConfig { small_step: f32::NAN, ..ok },
            SemiGlobalConfig { large_step: -1.0, ..ok },
        ] {
            assert!(!penalties_fit(&bad), "{bad:?}");
        }
    }
}
