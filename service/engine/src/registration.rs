//! Does the LiDAR land where the images say it should? A registration check that needs no
//! ground truth: each projected LiDAR point brings a disparity, and the images' own census
//! match says whether that disparity is the best one near it at that pixel.
//!
//! A point *agrees* when, over disparities `d ± SEARCH_PX` at its pixel, the 5 × 5-aggregated
//! census cost (5 × 5 census, Hamming distance) is lowest within 1 px of its LiDAR disparity.
//! The score is the share of agreeing points among the textured ones (whose costs vary enough
//! to say anything); blind chance gives 3 / 13 ≈ 0.23. Moving the points off their true pixels
//! makes them sample the disparity of a neighbouring surface (edges, the ground's slope), so the
//! score drops: on the shared KITTI frames 0.72-0.77 registered, 0.54-0.55 with the LiDAR
//! pitched by 0.4°, 0.60-0.65 when a tf already to the rectified frame is rotated again.
//!
//! The check scores the configured calibration, the rectified-frame reading of it (tf already
//! gives the rectified frame: `R0_rect` and the left `P`'s offset not applied again) and the
//! configured projection moved by a grid of image shifts, accumulated over the first guided
//! frames. It only reports ([`RegistrationReport`]): nothing here changes the calibration.

use graft_schemas::{FrameLayout, LidarPoint, PixelEncoding, StereoCalibration};
use nalgebra::{Matrix3, Matrix3x4, Vector3};

/// Disparity offsets searched on either side of a point's LiDAR disparity.
const SEARCH_PX: i32 = 6;
/// Census window radius (5 × 5: 24 bits) and cost aggregation radius (5 × 5 pixels).
const CENSUS_RADIUS: usize = 2;
const AGGREGATION_RADIUS: i32 = 2;
/// A point is textured when its costs over the search span at least this much (about one
/// bit in nine per aggregated pixel).
const MIN_COST_SPREAD: u32 = 22;
/// Points scored per frame at most (spread over the scan).
const POINTS_PER_FRAME: usize = 1500;
/// Nearer than this, a point's disparity is beyond what the search handles well.
const MIN_DEPTH_M: f64 = 2.0;
/// Frames scored before the verdict.
pub const FRAMES: u32 = 3;
/// Textured points needed (all frames together) for a verdict.
const MIN_POINTS: u32 = 600;
/// An alternative must beat the configured calibration by this much to be called better.
pub const CLEAR_MARGIN: f32 = 0.06;
/// Below this the configured calibration agrees poorly whatever the alternatives say.
pub const POOR_SCORE: f32 = 0.40;
/// Image shifts tried (px): columns, rows. Rows matter most: the ground's disparity grows
/// with the row, so a vertical offset shows on most of a street scene's points.
const SHIFTS_X: [i32; 3] = [-4, 0, 4];
const SHIFTS_Y: [i32; 9] = [-8, -6, -4, -2, 0, 2, 4, 6, 8];

/// A reading of the calibration the check scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Candidate {
    /// The calibration as configured.
    Configured,
    /// The calibration read as if its LiDAR transform already reached the rectified frame:
    /// `R0_rect` and the left `P`'s offset not applied (the right `P` keeps its offset from the
    /// left), as `--camera-frame rectified` reads a bag's tf.
    RectifiedFrame,
    /// The configured projection moved by `(dx, dy)` pixels.
    Shifted {
        /// Columns.
        dx: i32,
        /// Rows.
        dy: i32,
    },
}

/// What the check concluded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Not enough frames scored yet.
    Pending,
    /// Too few textured points to say anything (a blank scene, or LiDAR outside the image).
    Inconclusive,
    /// The configured calibration agrees at least as well as every alternative.
    Agrees,
    /// The configured calibration agrees poorly and no alternative does clearly better.
    Poor,
    /// The rectified-frame reading agrees clearly better.
    RectifiedFrameBetter,
    /// Moving the points by `(dx, dy)` px agrees clearly better: the extrinsic looks off.
    ShiftBetter {
        /// Columns.
        dx: i32,
        /// Rows.
        dy: i32,
    },
}

impl Verdict {
    /// Whether a consumer should be warned.
    pub fn is_warning(self) -> bool {
        matches!(self, Self::Poor | Self::RectifiedFrameBetter | Self::ShiftBetter { .. })
    }
}

/// The check's result so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationReport {
    /// What it concluded.
    pub verdict: Verdict,
    /// The configured calibration's score (share of textured points that agree).
    pub score: f32,
    /// The best alternative's score and which it is (`None` before any frame).
    pub best_alternative: Option<(Candidate, f32)>,
    /// Textured points the configured score is over.
    pub points: u32,
    /// Frames scored.
    pub frames: u32,
}

#[derive(Debug, Clone, Copy, Default)]
struct Tally {
    agree: u32,
    textured: u32,
}

impl Tally {
    fn score(self) -> f32 {
        if self.textured == 0 {
            0.0
        } else {
            self.agree as f32 / self.textured as f32
        }
    }
}

/// A point projected by one candidate: pixel position and disparity.
#[derive(Debug, Clone, Copy)]
struct Projected {
    u: f32,
    v: f32,
    disparity: f32,
}

/// The registration check of one calibration: feed it guided frames until
/// [`RegistrationCheck::wants_frame`] says no, read [`RegistrationCheck::report`]; start over
/// with [`RegistrationCheck::reset`] when the calibration changes.
#[derive(Debug)]
pub struct RegistrationCheck {
    width: usize,
    height: usize,
    left_grey: Vec<u8>,
    right_grey: Vec<u8>,
    left_census: Vec<u32>,
    right_census: Vec<u32>,
    /// Raw points kept from the captured scan.
    points: Vec<LidarPoint>,
    projected: Vec<Projected>,
    calibration: Option<StereoCalibration>,
    captured: bool,
    configured: Tally,
    rectified: Option<Tally>,
    shifted: Vec<((i32, i32), Tally)>,
    frames: u32,
}

impl Default for RegistrationCheck {
    fn default() -> Self {
        Self::new()
    }
}

impl RegistrationCheck {
    /// A check that has seen nothing.
    pub fn new() -> Self {
        let shifted = SHIFTS_Y
            .iter()
            .flat_map(|&dy| SHIFTS_X.iter().map(move |&dx| (dx, dy)))
            .filter(|&s| s != (0, 0))
            .map(|s| (s, Tally::default()))
            .collect();
        Self {
            width: 0,
            height: 0,
            left_grey: Vec::new(),
            right_grey: Vec::new(),
            left_census: Vec::new(),
            right_census: Vec::new(),
            points: Vec::new(),
            projected: Vec::new(),
            calibration: None,
            captured: false,
            configured: Tally::default(),
            rectified: None,
            shifted,
            frames: 0,
        }
    }

    /// Forgets every score (a new calibration).
    pub fn reset(&mut self) {
        self.configured = Tally::default();
        self.rectified = None;
        self.shifted.iter_mut().for_each(|(_, t)| *t = Tally::default());
        self.frames = 0;
        self.captured = false;
        self.calibration = None;
    }

    /// Whether another guided frame would still be scored.
    pub fn wants_frame(&self) -> bool {
        self.frames < FRAMES
    }

    /// Copies what [`RegistrationCheck::evaluate`] needs from one frame (grey images, up to
    /// [`POINTS_PER_FRAME`] visible points spread over the scan), so that the shared-memory
    /// samples can be released at once. A frame whose images differ in size is not captured.
    pub fn capture(
        &mut self,
        left: (&FrameLayout, &[u8]),
        right: (&FrameLayout, &[u8]),
        scan: &[LidarPoint],
        calibration: &StereoCalibration,
    ) {
        let (w, h) = (left.0.width as usize, left.0.height as usize);
        if (right.0.width as usize, right.0.height as usize) != (w, h) || w < 16 || h < 16 {
            return;
        }
        (self.width, self.height) = (w, h);
        to_grey(left.0, left.1, &mut self.left_grey);
        to_grey(right.0, right.1, &mut self.right_grey);
        let m = calibration.velo_to_left_image();
        let visible = |p: &LidarPoint| project(&m, 0.0, p, w, h).is_some() && p.is_finite();
        let count = scan.iter().filter(|p| visible(p)).count();
        let stride = count.div_ceil(POINTS_PER_FRAME).max(1);
        self.points.clear();
        self.points.extend(scan.iter().filter(|p| visible(p)).step_by(stride).copied());
        self.calibration = Some(calibration.clone());
        self.captured = true;
    }

    /// Scores the captured frame (census of both images, every candidate) and returns the
    /// report so far; without a captured frame it only returns the report.
    pub fn evaluate(&mut self) -> RegistrationReport {
        if !std::mem::take(&mut self.captured) || !self.wants_frame() {
            return self.report();
        }
        let Some(calibration) = self.calibration.take() else { return self.report() };
        let (w, h) = (self.width, self.height);
        census(&self.left_grey, w, h, &mut self.left_census);
        census(&self.right_grey, w, h, &mut self.right_census);
        let fb = calibration.focal_baseline();
        self.project_with(&calibration.velo_to_left_image(), fb);
        let frame = Frame { left: &self.left_census, right: &self.right_census, width: w, height: h };
        add(&mut self.configured, frame.score(&self.projected, (0, 0)));
        for (shift, tally) in &mut self.shifted {
            add(tally, frame.score(&self.projected, *shift));
        }
        if let Some(variant) = rectified_frame_reading(&calibration) {
            self.project_with(&variant.velo_to_left_image(), variant.focal_baseline());
            let frame = Frame { left: &self.left_census, right: &self.right_census, width: w, height: h };
            add(self.rectified.get_or_insert_with(Tally::default), frame.score(&self.projected, (0, 0)));
        }
        self.frames += 1;
        self.report()
    }

    fn project_with(&mut self, m: &Matrix3x4<f64>, fb: f64) {
        let (w, h) = (self.width, self.height);
        self.projected.clear();
        self.projected.extend(
            self.points.iter().filter_map(|p| {
                project(m, fb, p, w, h).map(|(u, v, disparity)| Projected { u, v, disparity })
            }),
        );
    }

    /// The scores so far and what they say.
    pub fn report(&self) -> RegistrationReport {
        let score = self.configured.score();
        let alternatives = self
            .rectified
            .map(|t| (Candidate::RectifiedFrame, t.score()))
            .into_iter()
            .chain(self.shifted.iter().map(|&((dx, dy), t)| (Candidate::Shifted { dx, dy }, t.score())));
        let best_alternative = alternatives.max_by(|a, b| a.1.total_cmp(&b.1)).filter(|_| self.frames > 0);
        let verdict = if self.frames < FRAMES {
            Verdict::Pending
        } else if self.configured.textured < MIN_POINTS {
            Verdict::Inconclusive
        } else {
            let rectified = self.rectified.map(Tally::score);
            let best = best_alternative.map_or(0.0, |(_, s)| s);
            match best_alternative {
                // The rectified reading wins when it clearly beats the configured one and no
                // shift beats it clearly (a shift near it is the same misregistration).
                _ if rectified.is_some_and(|r| r >= score + CLEAR_MARGIN && r + CLEAR_MARGIN > best) => {
                    Verdict::RectifiedFrameBetter
                }
                Some((Candidate::Shifted { dx, dy }, s)) if s >= score + CLEAR_MARGIN => {
                    Verdict::ShiftBetter { dx, dy }
                }
                _ if score < POOR_SCORE => Verdict::Poor,
                _ => Verdict::Agrees,
            }
        };
        RegistrationReport {
            verdict,
            score,
            best_alternative,
            points: self.configured.textured,
            frames: self.frames,
        }
    }
}

impl RegistrationReport {
    /// The report as results carry it.
    pub fn to_wire(&self) -> graft_schemas::Registration {
        use graft_schemas::RegistrationVerdict as Wire;
        let (verdict, shift) = match self.verdict {
            Verdict::Pending => (Wire::Unchecked, (0, 0)),
            Verdict::Inconclusive => (Wire::Inconclusive, (0, 0)),
            Verdict::Agrees => (Wire::Agrees, (0, 0)),
            Verdict::Poor => (Wire::Poor, (0, 0)),
            Verdict::RectifiedFrameBetter => (Wire::RectifiedFrameBetter, (0, 0)),
            Verdict::ShiftBetter { dx, dy } => (Wire::ShiftBetter, (dx, dy)),
        };
        let measured = verdict != Wire::Unchecked;
        graft_schemas::Registration {
            verdict: verdict as u32,
            score: if measured { self.score } else { 0.0 },
            alternative_score: if measured { self.best_alternative.map_or(0.0, |(_, s)| s) } else { 0.0 },
            shift_x_px: shift.0 as f32,
            shift_y_px: shift.1 as f32,
            points: if measured { self.points } else { 0 },
        }
    }
}

fn add(total: &mut Tally, frame: Tally) {
    total.agree += frame.agree;
    total.textured += frame.textured;
}

/// `calibration` read with its LiDAR transform taken to reach the rectified frame (see
/// [`Candidate::RectifiedFrame`]); `None` when that reading is the configured one.
pub fn rectified_frame_reading(calibration: &StereoCalibration) -> Option<StereoCalibration> {
    let left_offset = calibration.p_left.column(3).into_owned();
    if calibration.r0_rect == Matrix3::identity() && left_offset == Vector3::zeros() {
        return None;
    }
    let mut variant = calibration.clone();
    variant.r0_rect = Matrix3::identity();
    variant.p_left.set_column(3, &Vector3::zeros());
    variant.p_right.set_column(3, &(calibration.p_right.column(3) - left_offset));
    Some(variant)
}

/// `(u, v, disparity)` of a point in the image (`fb` = f·b; 0 gives a 0 disparity), `None`
/// when it is nearer than [`MIN_DEPTH_M`] or outside.
fn project(m: &Matrix3x4<f64>, fb: f64, p: &LidarPoint, w: usize, h: usize) -> Option<(f32, f32, f32)> {
    let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
    let depth = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)] * z + m[(2, 3)];
    if depth.is_nan() || depth <= MIN_DEPTH_M {
        return None;
    }
    let u = (m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)] * z + m[(0, 3)]) / depth;
    let v = (m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)] * z + m[(1, 3)]) / depth;
    (u >= 0.0 && u < w as f64 && v >= 0.0 && v < h as f64).then(|| (u as f32, v as f32, (fb / depth) as f32))
}

/// Luminance (ITU-R BT.601 weights, in integers) of a frame, tightly packed.
fn to_grey(layout: &FrameLayout, pixels: &[u8], out: &mut Vec<u8>) {
    let (w, h, stride) = (layout.width as usize, layout.height as usize, layout.row_stride as usize);
    out.clear();
    for y in 0..h {
        let row = &pixels[y * stride..];
        match layout.encoding {
            PixelEncoding::Mono8 => out.extend_from_slice(&row[..w]),
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => {
                let (r, b) = if layout.encoding == PixelEncoding::Rgb8 { (0, 2) } else { (2, 0) };
                out.extend(row[..3 * w].chunks_exact(3).map(|px| {
                    ((77 * px[r] as u32 + 150 * px[1] as u32 + 29 * px[b] as u32 + 128) >> 8) as u8
                }));
            }
        }
    }
}

/// 5 × 5 census: bit k set where the k-th neighbour (row-major, centre skipped) is darker
/// than the centre; the border replicated.
fn census(grey: &[u8], w: usize, h: usize, out: &mut Vec<u32>) {
    out.clear();
    out.resize(w * h, 0);
    let r = CENSUS_RADIUS as isize;
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    for y in 0..h {
        let centre = &grey[y * w..(y + 1) * w];
        let codes = &mut out[y * w..(y + 1) * w];
        let mut bit = 0;
        for dy in -r..=r {
            let row = &grey[clamp(y as isize + dy, h) * w..][..w];
            for dx in -r..=r {
                if dx == 0 && dy == 0 {
                    continue;
                }
                // The interior in one branch-free pass, the replicated columns after it.
                let lo = r as usize;
                let hi = w - r as usize;
                for x in lo..hi {
                    let n = row[(x as isize + dx) as usize];
                    codes[x] |= ((n < centre[x]) as u32) << bit;
                }
                for x in (0..lo).chain(hi..w) {
                    let n = row[clamp(x as isize + dx, w)];
                    codes[x] |= ((n < centre[x]) as u32) << bit;
                }
                bit += 1;
            }
        }
    }
}

/// One frame's census codes.
struct Frame<'a> {
    left: &'a [u32],
    right: &'a [u32],
    width: usize,
    height: usize,
}

impl Frame<'_> {
    /// Agreeing and textured points among `points` moved by `shift`.
    fn score(&self, points: &[Projected], shift: (i32, i32)) -> Tally {
        let mut tally = Tally::default();
        let (w, h) = (self.width as i32, self.height as i32);
        let a = AGGREGATION_RADIUS;
        let mut costs = [0u32; (2 * SEARCH_PX + 1) as usize];
        for p in points {
            let col = (p.u + shift.0 as f32 + 0.5).floor() as i32;
            let row = (p.v + shift.1 as f32 + 0.5).floor() as i32;
            // The rightmost match column and the leftmost must both keep the window inside.
            let nearest = (col as f32 - p.disparity + SEARCH_PX as f32 + 0.5).floor() as i32;
            let farthest = nearest - 2 * SEARCH_PX;
            if col < a || col >= w - a || row < a || row >= h - a || farthest < a || nearest >= w - a {
                continue;
            }
            costs.fill(0);
            for oy in -a..=a {
                let line = ((row + oy) * w) as usize;
                let left = &self.left[line + (col - a) as usize..][..(2 * a + 1) as usize];
                for (k, cost) in costs.iter_mut().enumerate() {
                    // k = 0 is the nearest match (disparity d - SEARCH_PX), the last the farthest.
                    let xr = nearest - k as i32;
                    let right = &self.right[line + (xr - a) as usize..][..(2 * a + 1) as usize];
                    *cost += left.iter().zip(right).map(|(l, r)| (l ^ r).count_ones()).sum::<u32>();
                }
            }
            let (min, max) = costs.iter().fold((u32::MAX, 0), |(lo, hi), &c| (lo.min(c), hi.max(c)));
            if max - min < MIN_COST_SPREAD {
                continue;
            }
            tally.textured += 1;
            // First minimum; offsets k - SEARCH_PX from the LiDAR's disparity (negated: it does
            // not matter for |offset| ≤ 1).
            let best = costs.iter().position(|&c| c == min).unwrap_or(0) as i32 - SEARCH_PX;
            if best.abs() <= 1 {
                tally.agree += 1;
            }
        }
        tally
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn census_marks_darker_neighbours() {
        let (w, h) = (8, 8);
        let mut grey = vec![100u8; w * h];
        grey[3 * w + 3] = 200; // brighter centre: all its neighbours are darker
        let mut codes = Vec::new();
        census(&grey, w, h, &mut codes);
        assert_eq!(codes[3 * w + 3], (1 << 24) - 1);
        // A neighbour of the bright pixel sees exactly one brighter pixel, no darker one.
        assert_eq!(codes[3 * w + 4], 0);
        assert_eq!(codes[0], 0);
    }

    #[test]
    fn the_rectified_reading_drops_the_rotation_and_the_left_offset() {
        let c = StereoCalibration::kitti_default();
        let v = rectified_frame_reading(&c).unwrap();
        assert_eq!(v.r0_rect, Matrix3::identity());
        assert_eq!(v.p_left.column(3).into_owned(), Vector3::zeros());
        assert!((v.baseline_m() - c.baseline_m()).abs() < 1e-12);
        assert_eq!(rectified_frame_reading(&v), None);
    }
}
