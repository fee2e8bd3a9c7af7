//! The census band search: each band of rows streams its window sums through a ring of rows
//! (horizontal box sums, a running vertical sum) and chooses each pixel's answer; the bands are
//! claimed by the two pixel threads.

use super::kernels::{box_row, choose_row, row_costs, slide_sums};
use super::{LocalMatchConfig, LocalMatchStats};
use std::ops::Range;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Instant;

/// Candidates per pixel are held as one lane each of a `[u16; L]` (unused lanes hold the
/// worst cost; the last lane the rounding offset), so that box sums add whole vectors:
/// `L = 8` up to radius 3, 16 up to 7.
pub(super) fn lanes_for(radius: usize) -> usize {
    // The candidates and the offset lane: 2r + 1 + 1 <= L.
    if 2 * radius + 1 < 8 {
        8
    } else {
        16
    }
}

impl Band {
    pub(super) fn new(width: usize, lanes: usize, aggregation: usize) -> Self {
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
pub(super) struct Band {
    /// One row's raw costs, `[width][lanes]` (the last lane: the rounding offset, OFFSET_ONE
    /// fixed point).
    pub(super) raw: Vec<u16>,
    /// Each pixel's right index for lane 0 (scratch).
    pub(super) first: Vec<i32>,
    /// Ring of `aggregation + 1` rows of horizontal box sums, `[slot][width][lanes]`.
    pub(super) ring: Vec<u16>,
    /// Running vertical sums of the window around the current output row.
    pub(super) column: Vec<u16>,
}

/// What the search reads: the frame's codes, texture mask and answer.
pub(super) struct SearchInputs<'a> {
    pub(super) config: &'a LocalMatchConfig,
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) source: &'a [f32],
    pub(super) left: &'a [u32],
    pub(super) right: &'a [u32],
    pub(super) textured: &'a [bool],
}

/// The search's rows are split into this many bands, claimed by the two pixel threads
/// ([`PixelHelper::share`]): more than two, so that a helper that starts late still takes
/// some; each band sums its first window from scratch (`aggregation - 1` extra rows).
pub(super) const BANDS: usize = 4;
/// Frames with fewer rows per band are matched in one band (the hand-over would cost more
/// than it saves).
pub(super) const MIN_BAND_ROWS: usize = 32;

/// A mutex only this module's bands use, one thread each: never contended, never poisoned
/// (a panic inside is resumed by `share`).
pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl SearchInputs<'_> {
    /// Matches rows `rows` into `out` (those rows, `rows.len() × width`) with `band`'s scratch.
    pub(super) fn refine_band(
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
    pub(super) fn window_rows<const L: usize>(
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
    pub(super) fn slide(&mut self, enter: usize, leave: Option<usize>) {
        let n = self.column.len();
        let entering = &self.ring[enter * n..(enter + 1) * n];
        slide_sums(&mut self.column, entering, leave.map(|l| &self.ring[l * n..(l + 1) * n]));
    }
}
