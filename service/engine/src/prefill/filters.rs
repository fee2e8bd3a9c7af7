//! The three smoothing filters IP-Basic calls, with OpenCV's semantics for `f32` images:
//!
//! - [`Median5`]: `cv2.medianBlur(img, 5)`, border replicated. Exact (an order statistic).
//! - [`gaussian5`]: `cv2.GaussianBlur(img, (5, 5), 0)`: σ = 0 selects OpenCV's fixed 5-tap
//!   kernel `[1, 4, 6, 4, 1] / 16`, separable, border reflect-101.
//! - [`Bilateral`]: `cv2.bilateralFilter(img, 5, σ_colour, σ_space)` for `f32`: the 12
//!   neighbours at distance ≤ 2 (a 13-tap disk whose centre has weight 1), border
//!   reflect-101, copy of the input when it is constant.
//!
//! Median and bilateral cost most of the pre-fill, and IP-Basic's maps are mostly flat
//! (large empty areas, plateaus left by dilation). Both work on groups of 8 pixels of a row
//! and take shortcuts that give the same result:
//!
//! - a group whose whole 5 x 12 neighbourhood is one value keeps that value;
//! - median: a value filling 13 of a window's 25 places is its median. A neighbourhood of
//!   zeros and one value `c` (the edge of an isolated blob) only needs its zeros counted,
//!   from per-column counts; in others the centre's value and 0 are tried, so only windows
//!   of three or more values go through the sorting network;
//! - bilateral: a pixel whose taps all either equal it or are so far from it that their
//!   weight underflows to 0 keeps its value; a neighbourhood of zeros and one value `c` is
//!   decided at once from `c`.
//!
//! The bilateral shortcuts return the value itself where OpenCV's weighted mean of equal
//! values may differ from it in the last bit.

use super::morphology::{Extremum, Max, Min};

/// Pixels processed together by the median network; the compiler maps each wire to vector
/// registers.
const LANES: usize = 8;

type Wire = [f32; LANES];

/// What a comparator network needs of a wire: the smaller and the larger of two.
trait Lattice: Copy {
    fn lo(self, other: Self) -> Self;
    fn hi(self, other: Self) -> Self;
}

impl Lattice for Wire {
    #[inline(always)]
    fn lo(self, other: Self) -> Self {
        std::array::from_fn(|i| if self[i] < other[i] { self[i] } else { other[i] })
    }

    #[inline(always)]
    fn hi(self, other: Self) -> Self {
        std::array::from_fn(|i| if self[i] > other[i] { self[i] } else { other[i] })
    }
}

/// Bit-sliced zero-one inputs, for checking the network exhaustively.
impl Lattice for u64 {
    fn lo(self, other: Self) -> Self {
        self & other
    }

    fn hi(self, other: Self) -> Self {
        self | other
    }
}

/// A compare-exchange of the median network: `both` leaves the minimum on wire `a` and the
/// maximum on wire `b`; `min`/`max` compute only the half that the median depends on.
macro_rules! exchange {
    ($w:ident, $a:literal, $b:literal, both) => {{
        let (lo, hi) = ($w[$a].lo($w[$b]), $w[$a].hi($w[$b]));
        $w[$a] = lo;
        $w[$b] = hi;
    }};
    ($w:ident, $a:literal, $b:literal, min) => {
        $w[$a] = $w[$a].lo($w[$b])
    };
    ($w:ident, $a:literal, $b:literal, max) => {
        $w[$b] = $w[$a].hi($w[$b])
    };
}

macro_rules! network {
    ($w:ident; $(($a:literal, $b:literal, $k:ident)),* $(,)?) => {
        $( exchange!($w, $a, $b, $k); )*
    };
}

/// Median of 25 values per lane, left on wire 12.
///
/// Batcher's odd-even merge sort for 32 wires restricted to the first 25 (the 7 missing
/// inputs act as +∞ and never move), then pruned backwards to the comparators that wire 12
/// depends on: 113 compare-exchanges. Checked on all 2^25 zero-one inputs (the 0-1 principle)
/// by `median_network_is_exact_on_all_zero_one_inputs`.
#[inline(always)]
fn median25<T: Lattice>(w: &mut [T; 25]) {
    network!(w;
        (0, 1, both), (2, 3, both), (4, 5, both), (6, 7, both), (8, 9, both), (10, 11, both),
        (12, 13, both), (14, 15, both), (16, 17, both), (18, 19, both), (20, 21, both),
        (22, 23, both), (0, 2, both), (1, 3, both), (4, 6, both), (5, 7, both), (8, 10, both),
        (9, 11, both), (12, 14, both), (13, 15, both), (16, 18, both), (17, 19, both),
        (20, 22, both), (21, 23, both), (1, 2, both), (5, 6, both), (9, 10, both),
        (13, 14, both), (17, 18, both), (21, 22, both), (0, 4, both), (1, 5, both),
        (2, 6, both), (3, 7, both), (8, 12, both), (9, 13, both), (10, 14, both),
        (11, 15, both), (16, 20, both), (17, 21, both), (18, 22, both), (19, 23, both),
        (2, 4, both), (3, 5, both), (10, 12, both), (11, 13, both), (18, 20, both),
        (19, 21, both), (1, 2, both), (3, 4, both), (5, 6, both), (9, 10, both),
        (11, 12, both), (13, 14, both), (17, 18, both), (19, 20, both), (21, 22, both),
        (0, 8, both), (1, 9, both), (2, 10, both), (3, 11, both), (4, 12, both),
        (5, 13, both), (6, 14, both), (7, 15, min), (16, 24, both), (4, 8, both),
        (5, 9, both), (6, 10, both), (7, 11, both), (20, 24, both), (2, 4, both),
        (3, 5, both), (6, 8, both), (7, 9, both), (10, 12, both), (11, 13, both),
        (18, 20, both), (19, 21, both), (22, 24, both), (1, 2, both), (3, 4, both),
        (5, 6, both), (7, 8, both), (9, 10, both), (11, 12, both), (13, 14, min),
        (17, 18, both), (19, 20, both), (21, 22, both), (23, 24, both), (0, 16, max),
        (1, 17, max), (2, 18, max), (3, 19, max), (4, 20, max), (5, 21, max), (6, 22, min),
        (7, 23, min), (8, 24, min), (8, 16, max), (9, 17, max), (10, 18, min),
        (11, 19, min), (12, 20, min), (13, 21, min), (6, 10, max), (7, 11, max),
        (12, 16, min), (13, 17, min), (10, 12, max), (11, 13, min), (11, 12, max),
    );
}

/// Which border a [`Padded`] copy extends the image with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Border {
    /// `aaa|abcd|ddd`, `medianBlur`'s.
    Replicate,
    /// `cb|abcd|cb` (OpenCV's default, `BORDER_REFLECT_101`), the blurs'.
    Reflect101,
}

/// OpenCV's `BORDER_REFLECT_101` (`gfedcb|abcdefgh|gfedcba`) index into `0..n`.
pub(crate) fn reflect101(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    if m < n as isize {
        m as usize
    } else {
        (period - m) as usize
    }
}

/// The image with a border of 2 on every side, its rows long enough for whole groups of
/// [`LANES`] pixels, and per padded row and group a summary of the group's 12-wide
/// neighbourhood: its value when that is constant (NaN when not, which equals nothing), and
/// the smallest and largest of its non-zero values (+∞ / −∞ when it has none).
#[derive(Debug, Default)]
struct Padded {
    data: Vec<f32>,
    stride: usize,
    groups: usize,
    flat: Vec<f32>,
    nonzero_lo: Vec<f32>,
    nonzero_hi: Vec<f32>,
}

/// How a group's 5 x 12 neighbourhood looks, from [`Padded::summary`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Neighbourhood {
    /// One value everywhere.
    Constant(f32),
    /// Zeros and one other value, `c`.
    ZeroAnd(f32),
    /// Anything else.
    Mixed,
}

impl Padded {
    fn fill(&mut self, src: &[f32], width: usize, border: Border) {
        let height = src.len() / width;
        self.groups = width.div_ceil(LANES);
        self.stride = self.groups * LANES + 4;
        self.data.resize(self.stride * (height + 4), 0.0);
        for summary in [&mut self.flat, &mut self.nonzero_lo, &mut self.nonzero_hi] {
            summary.resize(self.groups * (height + 4), f32::NAN);
        }
        let index = |i: isize, n: usize| match border {
            Border::Replicate => i.clamp(0, n as isize - 1) as usize,
            Border::Reflect101 => reflect101(i, n),
        };
        let groups = self.groups;
        for (py, p) in self.data.chunks_exact_mut(self.stride).enumerate() {
            let sy = index(py as isize - 2, height);
            let s = &src[sy * width..(sy + 1) * width];
            p[2..2 + width].copy_from_slice(s);
            p[0] = s[index(-2, width)];
            p[1] = s[index(-1, width)];
            // Past the right edge: the border, then repeats of it up to whole groups (those
            // lanes are computed and thrown away).
            for (i, v) in p[2 + width..].iter_mut().enumerate() {
                *v = s[index((width + i.min(1)) as isize, width)];
            }
            let summaries = py * groups..(py + 1) * groups;
            for (g, ((f, lo), hi)) in self.flat[summaries.clone()]
                .iter_mut()
                .zip(&mut self.nonzero_lo[summaries.clone()])
                .zip(&mut self.nonzero_hi[summaries])
                .enumerate()
            {
                let seg: &[f32; LANES + 4] =
                    p[g * LANES..g * LANES + LANES + 4].try_into().expect("a window of LANES + 4");
                if seg.iter().fold(0, |bits, v| bits | v.to_bits()) == 0 {
                    // All +0.0, the common case: empty space.
                    (*f, *lo, *hi) = (0.0, f32::INFINITY, f32::NEG_INFINITY);
                    continue;
                }
                let (min, max) = (tree_reduce::<Min>(seg), tree_reduce::<Max>(seg));
                let nonzero_or = |fill: f32| -> [f32; LANES + 4] {
                    std::array::from_fn(|i| if seg[i] == 0.0 { fill } else { seg[i] })
                };
                let nz_lo = tree_reduce::<Min>(&nonzero_or(f32::INFINITY));
                let nz_hi = tree_reduce::<Max>(&nonzero_or(f32::NEG_INFINITY));
                *f = if min == max { min } else { f32::NAN };
                *lo = nz_lo;
                *hi = nz_hi;
            }
        }
    }

    /// The five padded rows around image row `y`.
    #[inline(always)]
    fn rows(&self, y: usize) -> [&[f32]; 5] {
        std::array::from_fn(|dy| &self.data[(y + dy) * self.stride..(y + dy + 1) * self.stride])
    }

    /// What each group's 5 x 12 neighbourhood around image row `y` holds, into `kinds`
    /// (one per group): elementwise over the groups, so that it vectorises.
    fn classify(&self, y: usize, kinds: &mut [Neighbourhood]) {
        let n = self.groups;
        fn rows(plane: &[f32], y: usize, n: usize) -> [&[f32]; 5] {
            std::array::from_fn(|dy| &plane[(y + dy) * n..(y + dy + 1) * n])
        }
        let (flat, lo, hi) =
            (rows(&self.flat, y, n), rows(&self.nonzero_lo, y, n), rows(&self.nonzero_hi, y, n));
        for (g, kind) in kinds[..n].iter_mut().enumerate() {
            let v = flat[0][g];
            let constant = (flat[1][g] == v) & (flat[2][g] == v) & (flat[3][g] == v) & (flat[4][g] == v);
            let lo = lo.iter().fold(f32::INFINITY, |m, r| Min::pick(m, r[g]));
            let hi = hi.iter().fold(f32::NEG_INFINITY, |m, r| Max::pick(m, r[g]));
            // Not constant, so a single non-zero value means zeros beside it.
            *kind = if constant {
                Neighbourhood::Constant(v)
            } else if lo == hi {
                Neighbourhood::ZeroAnd(lo)
            } else {
                Neighbourhood::Mixed
            };
        }
    }
}

/// The extremum of 12 values as a tree of elementwise picks (8, 4, 2, 1 wide), which
/// vectorises where a sequential fold would not; exact for NaN-free values.
#[inline(always)]
fn tree_reduce<E: Extremum>(v: &[f32; LANES + 4]) -> f32 {
    let m8: [f32; 8] = std::array::from_fn(|i| E::pick(v[i], v[i + 4]));
    let m4: [f32; 4] = std::array::from_fn(|i| E::pick(m8[i], m8[i + 4]));
    E::pick(E::pick(m4[0], m4[2]), E::pick(m4[1], m4[3]))
}

/// `out[x..x + n] = lanes[..n]`, with a fixed-size copy for whole groups (a runtime length
/// would call `memcpy` for 32 bytes).
#[inline(always)]
fn store(out: &mut [f32], x: usize, n: usize, lanes: &Wire) {
    if n == LANES {
        out[x..x + LANES].copy_from_slice(lanes);
    } else {
        out[x..x + n].copy_from_slice(&lanes[..n]);
    }
}

/// `cv2.medianBlur(img, 5)` on `f32`.
#[derive(Debug, Default)]
pub(crate) struct Median5 {
    padded: Padded,
    zeros: Vec<f32>,
    kinds: Vec<Neighbourhood>,
}

impl Median5 {
    /// `dst = medianBlur(src, 5)`, border replicated.
    pub(crate) fn apply(&mut self, src: &[f32], dst: &mut [f32], width: usize) {
        self.padded.fill(src, width, Border::Replicate);
        let Self { padded, zeros, kinds } = self;
        zeros.resize(padded.stride, 0.0);
        kinds.resize(padded.groups, Neighbourhood::Mixed);
        for (y, out) in dst.chunks_exact_mut(width).enumerate() {
            let rows = padded.rows(y);
            padded.classify(y, kinds);
            // Per padded column, how many of the window's five rows hold 0 there; computed
            // for the row once a group needs it.
            let mut counted = false;
            for (g, &kind) in kinds.iter().enumerate() {
                let x = g * LANES;
                let n = LANES.min(width - x);
                let median = match kind {
                    Neighbourhood::Constant(value) => [value; LANES],
                    // The median of zeros and copies of `c` is whichever fills 13 places.
                    Neighbourhood::ZeroAnd(c) => {
                        if !counted {
                            column_zeros(&rows, zeros);
                            counted = true;
                        }
                        let z: [&[f32]; 5] = std::array::from_fn(|dx| &zeros[x + dx..x + dx + LANES]);
                        std::array::from_fn(|l| {
                            let window = z[0][l] + z[1][l] + z[2][l] + z[3][l] + z[4][l];
                            if window >= 13.0 {
                                0.0
                            } else {
                                c
                            }
                        })
                    }
                    Neighbourhood::Mixed => median_of_group(&rows, x),
                };
                store(out, x, n, &median);
            }
        }
    }
}

/// `zeros[x] = ` how many of `rows[..][x]` are 0.
fn column_zeros(rows: &[&[f32]; 5], zeros: &mut [f32]) {
    for (x, z) in zeros.iter_mut().enumerate() {
        *z = rows.iter().map(|r| if r[x] == 0.0 { 1.0 } else { 0.0 }).sum();
    }
}

/// The 5 x 5 medians of the [`LANES`] pixels from padded column `x` on.
#[inline(always)]
fn median_of_group(rows: &[&[f32]; 5], x: usize) -> Wire {
    let mut w: [Wire; 25] = std::array::from_fn(|k| {
        rows[k / 5][x + k % 5..x + k % 5 + LANES].try_into().expect("a window of LANES")
    });
    // A value that fills 13 of the 25 places is the median whatever the others are.
    // IP-Basic's windows mostly hold a plateau and empty space, so try the centre's value
    // and 0 before sorting.
    let centre = w[12];
    let (mut same, mut empty) = ([0f32; LANES], [0f32; LANES]);
    for wire in &w {
        same = std::array::from_fn(|l| same[l] + if wire[l] == centre[l] { 1.0 } else { 0.0 });
        empty = std::array::from_fn(|l| empty[l] + if wire[l] == 0.0 { 1.0 } else { 0.0 });
    }
    if (0..LANES).fold(true, |all, l| all & (same[l] >= 13.0 || empty[l] >= 13.0)) {
        return std::array::from_fn(|l| if same[l] >= 13.0 { centre[l] } else { 0.0 });
    }
    median25(&mut w);
    w[12]
}

/// `dst = GaussianBlur(src, (5, 5), 0)`: rows then columns with `[1, 4, 6, 4, 1] / 16`,
/// border reflect-101. `tmp` is scratch of the image's size.
pub(crate) fn gaussian5(src: &[f32], dst: &mut [f32], tmp: &mut [f32], width: usize) {
    const K: [f32; 3] = [0.375, 0.25, 0.0625];
    let height = src.len() / width;
    // Symmetric taps are paired before weighting, as OpenCV's symmetric small-kernel filters do.
    let tap = |c: f32, l1: f32, r1: f32, l2: f32, r2: f32| K[0] * c + K[1] * (l1 + r1) + K[2] * (l2 + r2);
    for (s, t) in src.chunks_exact(width).zip(tmp.chunks_exact_mut(width)) {
        for (x, t) in t.iter_mut().enumerate() {
            let at = |dx: isize| s[reflect101(x as isize + dx, width)];
            *t = tap(s[x], at(-1), at(1), at(-2), at(2));
        }
    }
    for (y, out) in dst.chunks_exact_mut(width).enumerate() {
        let row = |dy: isize| {
            let yy = reflect101(y as isize + dy, height);
            &tmp[yy * width..(yy + 1) * width]
        };
        let (c, u1, d1, u2, d2) = (row(0), row(-1), row(1), row(-2), row(2));
        for (x, o) in out.iter_mut().enumerate() {
            *o = tap(c[x], u1[x], d1[x], u2[x], d2[x]);
        }
    }
}

/// The 12 neighbours of OpenCV's radius-2 disk, row-major (`space_ofs` order), as (row,
/// column) offsets into the image padded by 2.
const DISK: [(usize, usize); 12] =
    [(0, 2), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 3), (2, 4), (3, 1), (3, 2), (3, 3), (4, 2)];

/// Below this exponent [`exp_nonpositive`] is 0.
const FAR_EXPONENT: f32 = -87.0;

/// `exp(x)` for `x <= 0` in `f32`, to ~2 ulp, branch-free and on integer bit operations only
/// so that it vectorises: Cody-Waite reduction `x = n·ln 2 + r`, `|r| <= ln 2 / 2`, a
/// degree-6 Taylor polynomial for `exp(r)`, and `2^n` built from its bits; 0 below `-87`
/// (where `f32` leaves the normal range).
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer...
    let xc = if x < FAR_EXPONENT { FAR_EXPONENT } else { x };
    let t = xc * std::f32::consts::LOG2_E + ROUND;
    let n = t - ROUND;
    // ...which then sits in the low bits of `t`.
    let ni = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((ni.wrapping_add(127) << 23) as u32);
    if x < FAR_EXPONENT {
        0.0
    } else {
        p * scale
    }
}

/// `cv2.bilateralFilter(img, 5, sigma_color, sigma_space)` on `f32`, as OpenCV's IPP build
/// computes it (the build `pip install opencv-python-headless` ships): colour weights
/// `exp(-Δ²/2σ²)` evaluated directly. OpenCV without IPP interpolates a 4096-bin table over
/// the image's range instead (`bilateralFilter_32f`); on IP-Basic's maps the two differ by
/// ~4e-5, this one and the IPP build by ~2e-5.
#[derive(Debug, Default)]
pub(crate) struct Bilateral {
    padded: Padded,
    sum: Vec<f32>,
    wsum: Vec<f32>,
    near: Vec<bool>,
    need: Vec<bool>,
    spans: Vec<(usize, usize)>,
    kinds: Vec<Neighbourhood>,
}

impl Bilateral {
    /// `dst = bilateralFilter(src, 5, sigma_color, sigma_space)`.
    pub(crate) fn apply(
        &mut self,
        src: &[f32],
        dst: &mut [f32],
        width: usize,
        sigma_color: f64,
        sigma_space: f64,
    ) {
        // OpenCV returns a copy for σ ≤ 1e-6, and for an image whose values span less than
        // FLT_EPSILON: every neighbourhood of a constant image is constant, which the group
        // shortcut below returns as is (a near-constant image gets weights ≈ 1 instead, a
        // difference below 1.2e-7).
        if sigma_color <= 1e-6 || sigma_space <= 1e-6 {
            dst.copy_from_slice(src);
            return;
        }
        let colour_coeff = (-0.5 / (sigma_color * sigma_color)) as f32;
        let space_coeff = -0.5 / (sigma_space * sigma_space);
        let space: [f32; 12] = std::array::from_fn(|k| {
            let (i, j) = (DISK[k].0 as f64 - 2.0, DISK[k].1 as f64 - 2.0);
            let r = (i * i + j * j).sqrt();
            (r * r * space_coeff).exp() as f32
        });

        self.padded.fill(src, width, Border::Reflect101);
        let Self { padded, sum, wsum, near, need, spans, kinds } = self;
        kinds.resize(padded.groups, Neighbourhood::Mixed);
        let groups = padded.groups;
        sum.resize(groups * LANES, 0.0);
        wsum.resize(groups * LANES, 0.0);
        near.resize(groups * LANES, false);
        need.resize(groups, false);
        spans.clear();
        spans.reserve(groups); // at most one run per group and row
        for (y, out) in dst.chunks_exact_mut(width).enumerate() {
            let rows = padded.rows(y);
            let centre_row = &rows[2][2..];
            // A group needs the filter unless its neighbourhood is one value, or every tap
            // either equals its pixel or is so far from it that its weight is 0: then the
            // pixel keeps its value (OpenCV's mean of the equal taps may differ in the last
            // bit). IP-Basic's maps are mostly such plateaus and empty space.
            padded.classify(y, kinds);
            for (need, &kind) in need.iter_mut().zip(kinds.iter()) {
                *need = match kind {
                    Neighbourhood::Constant(_) => false,
                    // Every tap equals its pixel or differs from it by ±c.
                    Neighbourhood::ZeroAnd(c) => c * c * colour_coeff >= FAR_EXPONENT,
                    Neighbourhood::Mixed => true,
                };
            }
            spans.clear();
            spans.extend(runs(need));
            for &(first, last) in spans.iter() {
                let (start, end) = (first * LANES, last * LANES);
                let near = &mut near[..end - start];
                near.fill(false);
                let centre = &centre_row[start..end];
                for &(dy, dx) in &DISK {
                    let taps = &rows[dy][start + dx..end + dx];
                    for ((n, &v), &c) in near.iter_mut().zip(taps).zip(centre) {
                        let delta = v - c;
                        *n |= (delta != 0.0) & (delta * delta * colour_coeff >= FAR_EXPONENT);
                    }
                }
                for (g, flags) in (first..last).zip(near.chunks_exact(LANES)) {
                    need[g] = flags.iter().any(|&n| n);
                }
            }
            for g in (0..groups).filter(|&g| !need[g]) {
                let x = g * LANES;
                store(
                    out,
                    x,
                    LANES.min(width - x),
                    centre_row[x..x + LANES].try_into().expect("a window of LANES"),
                );
            }
            // Runs of groups that need the filter, vectorised along the row; each pixel
            // accumulates its taps in OpenCV's order.
            for (first, last) in runs(need) {
                let (start, end) = (first * LANES, last * LANES);
                let centre = &centre_row[start..end];
                let (sum, wsum) = (&mut sum[..end - start], &mut wsum[..end - start]);
                sum.fill(0.0);
                wsum.fill(0.0);
                for (&(dy, dx), &sw) in DISK.iter().zip(&space) {
                    let taps = &rows[dy][start + dx..end + dx];
                    for (((s, ws), &v), &c) in sum.iter_mut().zip(wsum.iter_mut()).zip(taps).zip(centre) {
                        let delta = v - c;
                        let w = sw * exp_nonpositive(delta * delta * colour_coeff);
                        *ws += w;
                        *s += v * w;
                    }
                }
                let end = end.min(width);
                for (((o, &s), &ws), &c) in
                    out[start..end].iter_mut().zip(sum.iter()).zip(wsum.iter()).zip(centre)
                {
                    *o = (s + c) / (ws + 1.0);
                }
            }
        }
    }
}

/// The maximal runs `first..last` of `true` in `flags`.
fn runs(flags: &[bool]) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut g = 0;
    std::iter::from_fn(move || {
        while g < flags.len() && !flags[g] {
            g += 1;
        }
        if g == flags.len() {
            return None;
        }
        let first = g;
        while g < flags.len() && flags[g] {
            g += 1;
        }
        Some((first, g))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                if (s >> 20).is_multiple_of(4) {
                    0.0
                } else {
                    ((s >> 40) % 5000) as f32 / 50.0
                }
            })
            .collect()
    }

    fn brute_median(src: &[f32], width: usize) -> Vec<f32> {
        let height = src.len() / width;
        let mut out = vec![0.0; src.len()];
        for y in 0..height as isize {
            for x in 0..width as isize {
                let mut window = Vec::with_capacity(25);
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        let yy = (y + dy).clamp(0, height as isize - 1) as usize;
                        let xx = (x + dx).clamp(0, width as isize - 1) as usize;
                        window.push(src[yy * width + xx]);
                    }
                }
                window.sort_by(f32::total_cmp);
                out[y as usize * width + x as usize] = window[12];
            }
        }
        out
    }

    #[test]
    fn median_matches_sorting_with_a_replicated_border() {
        let mut median = Median5::default();
        for (width, height) in [(1, 1), (3, 2), (8, 5), (13, 9), (30, 7), (37, 4)] {
            let mut src = pseudo_random(width * height, (width * 7 + height) as u64);
            // A flat patch exercises the constant-window shortcut.
            for v in src.iter_mut().take(width * height.min(3)) {
                *v = 4.5;
            }
            let mut out = vec![0.0; src.len()];
            median.apply(&src, &mut out, width);
            assert_eq!(out, brute_median(&src, width), "{width}x{height}");
        }
    }

    #[test]
    fn median_of_blobs_on_empty_space_matches_sorting() {
        // IP-Basic's maps: blobs of one value each on zeros, some touching (three values in
        // a window), some on the border; exercises every shortcut.
        let (width, height) = (61, 23);
        let mut src = vec![0.0f32; width * height];
        for (i, &(cy, cx, r, v)) in [
            (3usize, 4usize, 2usize, 7.5f32),
            (10, 20, 3, 40.0),
            (12, 25, 3, 41.0),
            (20, 58, 4, 3.0),
            (0, 40, 1, 9.0),
        ]
        .iter()
        .enumerate()
        {
            for y in cy.saturating_sub(r)..(cy + r + 1).min(height) {
                for x in cx.saturating_sub(r)..(cx + r + 1).min(width) {
                    // A ragged edge, so that counts near 13 occur.
                    if (x + y + i) % 5 != 0 {
                        src[y * width + x] = v;
                    }
                }
            }
        }
        let mut out = vec![0.0; src.len()];
        Median5::default().apply(&src, &mut out, width);
        assert_eq!(out, brute_median(&src, width));
        assert!(out.contains(&40.0) && out.contains(&41.0));
    }

    #[test]
    fn median_network_is_exact_on_all_zero_one_inputs() {
        // The 0-1 principle: a comparator network selects the median of every input iff it
        // does so for every 0/1 input. Bit-sliced: bit `lane` of chunk `c` is input pattern
        // 64·c + lane, whose wire k holds bit k of the pattern.
        let low: [u64; 6] =
            std::array::from_fn(|bit| (0..64u64).filter(|l| l >> bit & 1 == 1).map(|l| 1 << l).sum());
        // The median of 25 zero-one values is 1 iff at least 13 are 1.
        let majority: [u64; 20] = std::array::from_fn(|high_ones| {
            (0..64u64).filter(|l| l.count_ones() as usize + high_ones >= 13).map(|l| 1 << l).sum()
        });
        for c in 0u64..1 << 19 {
            let mut w: [u64; 25] = std::array::from_fn(|k| {
                if k < 6 {
                    low[k]
                } else if c >> (k - 6) & 1 == 1 {
                    !0
                } else {
                    0
                }
            });
            median25(&mut w);
            assert_eq!(w[12], majority[c.count_ones() as usize], "patterns 64·{c} + lane");
        }
    }
}
