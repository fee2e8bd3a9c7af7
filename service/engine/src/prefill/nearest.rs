//! Nearest-neighbour completion (the GRAFT-Stereo paper's toy pre-fill): every empty pixel
//! takes the value of the valid pixel nearest to it in Euclidean distance.
//!
//! Exact and O(pixels): the separable distance transform of Felzenszwalb & Huttenlocher.
//! Pass 1 finds, along each row, the nearest valid column; pass 2 runs down each column the
//! lower envelope of the parabolas `(y - y')² + g(y')²` over the rows `y'` that hold a valid
//! pixel, `g` being pass 1's horizontal distance. Breakpoints between parabolas are kept as
//! exact fractions, so there is no rounding anywhere. Columns are processed in strips whose
//! envelopes fit in cache, reading the rows contiguously.
//!
//! Ties go to the smaller row, then the smaller column: the same rule as
//! `graft_models.ipbasic.nearest_indices` (which implements the same algorithm in numpy), so
//! both ports fill every pixel from the same source.

use super::VALID_DEPTH;

/// Columns whose envelopes are built together (a strip's state is 16 bytes × rows × this).
const STRIP: usize = 64;

/// "No valid pixel to the right", far enough that distances to it never win or overflow.
const FAR: i32 = i32::MAX / 4;

/// One parabola of a column's lower envelope: its site row `y'`, `g(y')² + y'²`, and where it
/// takes over from the one below it in the stack, as the fraction `num / den` (`den > 0`).
#[derive(Debug, Clone, Copy, Default)]
struct Parabola {
    row: u32,
    c: i32,
    num: i32,
    den: i32,
}

impl Parabola {
    /// The first image row it owns: the smallest integer `y` with `num / den < y`.
    fn first_row(&self) -> i64 {
        i64::from(self.num).div_euclid(i64::from(self.den)) + 1
    }
}

/// Scratch for [`NearestFill::fill`], sized on first use and reused afterwards.
#[derive(Debug, Default)]
pub(crate) struct NearestFill {
    /// Per pixel of a site row: nearest valid column in its row (ties: the left one).
    row_col: Vec<i32>,
    /// Rows holding at least one valid pixel, ascending.
    sites: Vec<u32>,
    /// The envelope stacks of a strip, `[level * STRIP + column in strip]`.
    env: Vec<Parabola>,
    /// Per column of the strip, the stack's top level.
    top: Vec<usize>,
    /// The fill value of every pixel of a strip, `[row * STRIP + column in strip]`.
    values: Vec<f32>,
}

impl NearestFill {
    /// In place: every pixel of `depth` that is not valid (`> VALID_DEPTH`) takes the value
    /// of its nearest valid pixel. Returns how many pixels were valid, and how many were
    /// filled (0 when the map holds no valid pixel, which is then left unchanged).
    pub(crate) fn fill(&mut self, depth: &mut [f32], width: usize) -> (usize, usize) {
        let height = depth.len() / width;
        let valid = self.nearest_in_rows(depth, width);
        if self.sites.is_empty() {
            return (0, 0);
        }
        self.env.resize(self.sites.len() * STRIP, Parabola::default());
        self.top.resize(STRIP, 0);
        for x0 in (0..width).step_by(STRIP) {
            let strip = STRIP.min(width - x0);
            self.build_envelopes(x0, strip, width);
            // Each parabola owns the rows from its first row to the next one's: write its source
            // value down those rows of a strip-sized buffer (small, so its column walks stay
            // in cache), then fill the empty pixels row by row from it. Sources are valid
            // pixels, which are never written, so filling in place is safe.
            self.values.resize(height * STRIP, 0.0);
            for j in 0..strip {
                let mut y = 0;
                for level in 0..=self.top[j] {
                    let (value, end) =
                        segment(&self.env, &self.top, &self.row_col, depth, j, level, x0 + j, width, height);
                    if end > y {
                        for v in self.values[y * STRIP + j..end * STRIP].iter_mut().step_by(STRIP) {
                            *v = value;
                        }
                        y = end;
                    }
                }
            }
            for (y, values) in self.values.chunks_exact(STRIP).enumerate() {
                let row = &mut depth[y * width + x0..][..strip];
                for (d, &v) in row.iter_mut().zip(values) {
                    *d = if *d > VALID_DEPTH { *d } else { v };
                }
            }
        }
        (valid, depth.len() - valid)
    }

    /// Pass 1 (and the list of site rows). Returns the number of valid pixels.
    fn nearest_in_rows(&mut self, depth: &[f32], width: usize) -> usize {
        self.row_col.resize(depth.len(), -1);
        self.sites.clear();
        let mut valid = 0;
        for (y, (values, cols)) in
            depth.chunks_exact(width).zip(self.row_col.chunks_exact_mut(width)).enumerate()
        {
            // Only site rows' columns are read later: skip the others after one vectorised look.
            if !values.iter().fold(false, |any, &v| any | (v > VALID_DEPTH)) {
                continue;
            }
            let mut left = -1i32;
            for (x, (&v, c)) in values.iter().zip(cols.iter_mut()).enumerate() {
                left = if v > VALID_DEPTH { x as i32 } else { left };
                *c = left;
            }
            self.sites.push(y as u32);
            let mut right = FAR;
            for (x, c) in cols.iter_mut().enumerate().rev() {
                let (x, left) = (x as i32, *c);
                right = if left == x { x } else { right };
                valid += usize::from(left == x);
                // Ties go left; a row with a valid pixel has one on at least one side.
                *c = if (left >= 0) & (x - left <= right - x) { left } else { right };
            }
        }
        valid
    }

    /// Pass 2 for columns `x0..x0 + strip`: the lower envelope of each column's parabolas.
    fn build_envelopes(&mut self, x0: usize, strip: usize, width: usize) {
        let first = self.sites[0] as usize;
        let first_cols = &self.row_col[first * width + x0..][..strip];
        for (j, &col) in first_cols.iter().enumerate() {
            let g = (x0 + j) as i32 - col;
            self.top[j] = 0;
            self.env[j] = Parabola { row: first as u32, c: g * g + (first * first) as i32, num: 0, den: 1 };
        }
        for &q in &self.sites[1..] {
            let q = q as i32;
            let q_cols = &self.row_col[q as usize * width + x0..][..strip];
            for (j, (&col, top)) in q_cols.iter().zip(self.top.iter_mut()).enumerate() {
                let g = (x0 + j) as i32 - col;
                let c = g * g + q * q;
                // The top parabola is dropped when the new one overtakes it at or before where
                // it took over (never the bottom one, which starts at -∞).
                let overtake = |below: Parabola| (c - below.c, 2 * (q - below.row as i32));
                let dropped = |k: usize, below: Parabola, (num, den): (i32, i32)| {
                    k > 0 && i64::from(num) * i64::from(below.den) <= i64::from(below.num) * i64::from(den)
                };
                let mut k = *top;
                let (num, den) = loop {
                    let below = self.env[k * STRIP + j];
                    let at = overtake(below);
                    if !dropped(k, below, at) {
                        break at;
                    }
                    k -= 1;
                };
                *top = k + 1;
                self.env[(k + 1) * STRIP + j] = Parabola { row: q as u32, c, num, den };
            }
        }
    }
}

/// Parabola `level` of strip column `j` (image column `x`): the value of its source pixel,
/// and the row where the next parabola takes over (`height` for the top one).
#[allow(clippy::too_many_arguments)]
fn segment(
    env: &[Parabola],
    top: &[usize],
    row_col: &[i32],
    depth: &[f32],
    j: usize,
    level: usize,
    x: usize,
    width: usize,
    height: usize,
) -> (f32, usize) {
    let p = env[level * STRIP + j].row as usize;
    let source = depth[p * width + row_col[p * width + x] as usize];
    let next = if level < top[j] {
        env[(level + 1) * STRIP + j].first_row().clamp(0, height as i64) as usize
    } else {
        height
    };
    (source, next)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each empty pixel's source, read back from a fill of a map whose valid pixels hold their
    /// own index + 1 (`u32::MAX` for valid pixels and when nothing is valid).
    fn sources(nearest: &mut NearestFill, depth: &[f32], width: usize) -> Vec<u32> {
        let valid = |v: f32| v > VALID_DEPTH;
        let mut ids: Vec<f32> =
            depth.iter().enumerate().map(|(i, &v)| if valid(v) { (i + 1) as f32 } else { 0.0 }).collect();
        nearest.fill(&mut ids, width);
        ids.iter()
            .zip(depth)
            .map(|(&id, &v)| if valid(v) || id == 0.0 { u32::MAX } else { id as u32 - 1 })
            .collect()
    }

    /// The nearest valid pixel by exhaustive search: smallest squared distance, then smallest
    /// row, then smallest column.
    fn brute(depth: &[f32], width: usize) -> Vec<u32> {
        let valid: Vec<usize> = (0..depth.len()).filter(|&i| depth[i] > VALID_DEPTH).collect();
        (0..depth.len())
            .map(|i| {
                if depth[i] > VALID_DEPTH || valid.is_empty() {
                    return u32::MAX;
                }
                let (y, x) = ((i / width) as i64, (i % width) as i64);
                *valid
                    .iter()
                    .min_by_key(|&&s| {
                        let (sy, sx) = ((s / width) as i64, (s % width) as i64);
                        ((sy - y).pow(2) + (sx - x).pow(2), sy, sx)
                    })
                    .unwrap() as u32
            })
            .collect()
    }

    #[test]
    fn nearest_sources_are_exact_with_the_documented_tie_rule() {
        let mut nearest = NearestFill::default();
        let mut s = 7u64;
        for trial in 0..60 {
            let mut next = || {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                s >> 33
            };
            let width = 1 + (next() % 90) as usize; // strips of 64 and a remainder
            let height = 1 + (next() % 23) as usize;
            let density = [2, 10, 60, 400][trial % 4];
            let depth: Vec<f32> = (0..width * height)
                .map(|_| if next() % 1000 < density { 1.0 + (next() % 50) as f32 } else { 0.0 })
                .collect();
            assert_eq!(
                sources(&mut nearest, &depth, width),
                brute(&depth, width),
                "trial {trial}: {width}x{height}"
            );
        }
    }

    #[test]
    fn symmetric_ties_pick_the_upper_then_the_left_source() {
        // Two valid pixels at equal distance from the centre, vertically and horizontally.
        let width = 5;
        let mut depth = vec![0.0f32; 25];
        depth[2] = 1.0; // (0, 2)
        depth[22] = 2.0; // (4, 2)
        depth[10] = 3.0; // (2, 0)
        depth[14] = 4.0; // (2, 4)
        let mut nearest = NearestFill::default();
        let sources = sources(&mut nearest, &depth, width);
        // (2, 2) is at distance 2 from all four: the upper one, (0, 2), wins.
        assert_eq!(sources[12], 2);
        // (1, 1) is at √2 from (0, 2) and (2, 0): the upper one again.
        assert_eq!(sources[6], 2);
        // (3, 3) is at √2 from (2, 4) and (4, 2): (2, 4) is the upper one.
        assert_eq!(sources[18], 14);
        let (valid, filled) = nearest.fill(&mut depth, width);
        assert_eq!((valid, filled), (4, 21));
        assert_eq!(depth[12], 1.0);
    }

    #[test]
    fn a_map_without_valid_pixels_is_left_alone() {
        let mut depth = vec![0.0, 0.05, 0.1, -3.0];
        assert_eq!(NearestFill::default().fill(&mut depth, 2), (0, 0));
        assert_eq!(depth, [0.0, 0.05, 0.1, -3.0]);
    }
}
