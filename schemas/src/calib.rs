//! Stereo rig calibration: the nalgebra form the daemon computes with, a zero-copy form for
//! the calibration service, a serde form for TOML config, and parsers for KITTI's files.
//!
//! Conventions follow KITTI: `P2`/`P3` are the rectified 3x4 projection matrices of the left
//! and right colour cameras (`image_2`, `image_3`) expressed from rectified camera 0,
//! `R0_rect` rotates camera 0 into the rectified frame, and `Tr_velo_to_cam` maps LiDAR
//! coordinates into camera 0. A LiDAR point X projects to the left image as
//! `P2 · R0_rect · Tr_velo_to_cam · [X; 1]`.

#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The calibration of a rectified stereo rig with a LiDAR.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoCalibration {
    /// Left rectified projection (KITTI `P2`).
    pub p_left: Matrix3x4<f64>,
    /// Right rectified projection (KITTI `P3`).
    pub p_right: Matrix3x4<f64>,
    /// Rectifying rotation of camera 0 (KITTI `R0_rect`).
    pub r0_rect: Matrix3<f64>,
    /// LiDAR → camera 0 (KITTI `Tr_velo_to_cam`).
    pub velo_to_cam: Matrix3x4<f64>,
}

/// Why a KITTI calibration could not be read.
#[derive(Debug, thiserror::Error)]
pub enum KittiCalibError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file, as given.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An entry has the wrong number of values for its matrix.
    #[error("line {line}: `{key}` has {found} values, expected {expected}")]
    WrongCount {
        /// 1-based line of the entry.
        line: usize,
        /// The entry's key (`P2`, `R0_rect`, ...).
        key: String,
        /// Values on the line.
        found: usize,
        /// Values the matrix needs (12 for 3x4, 9 for 3x3).
        expected: usize,
    },
    /// An entry the parser needs holds a value that is not a number.
    #[error("line {line}: `{value}` is not a number")]
    NotANumber {
        /// 1-based line of the entry.
        line: usize,
        /// The first value that did not parse.
        value: String,
    },
    /// A required entry (named) is not in the file.
    #[error("missing entry `{0}`")]
    Missing(&'static str),
    /// Non-finite entries, or a focal length or baseline that is not positive (the reason).
    #[error("the calibration is degenerate: {0}")]
    Degenerate(&'static str),
    /// Finite, but not a rectified stereo rig (or one no camera has).
    #[error("the calibration is implausible: {0}")]
    Implausible(String),
}

/// Baselines a rig may have (metres).
pub const BASELINE_RANGE_M: std::ops::RangeInclusive<f64> = 0.01..=10.0;

impl StereoCalibration {
    /// The KITTI object-benchmark calibration of sequence 2011_09_26 (used by `graft-sim` and as
    /// the documented default rig): f = 721.5377 px, baseline ≈ 0.5327 m.
    pub fn kitti_default() -> Self {
        let p_left = Matrix3x4::new(
            721.5377,
            0.0,
            609.5593,
            44.85728, //
            0.0,
            721.5377,
            172.854,
            0.2163791, //
            0.0,
            0.0,
            1.0,
            0.002745884,
        );
        let p_right = Matrix3x4::new(
            721.5377,
            0.0,
            609.5593,
            -339.5242, //
            0.0,
            721.5377,
            172.854,
            2.199936, //
            0.0,
            0.0,
            1.0,
            0.002729905,
        );
        let r0_rect = Matrix3::new(
            0.9999239,
            0.00983776,
            -0.007445048, //
            -0.009869795,
            0.9999421,
            -0.004278459, //
            0.007402527,
            0.004351614,
            0.9999631,
        );
        let velo_to_cam = Matrix3x4::new(
            7.533745e-03,
            -9.999714e-01,
            -6.166020e-04,
            -4.069766e-03, //
            1.480249e-02,
            7.280733e-04,
            -9.998902e-01,
            -7.631618e-02, //
            9.998621e-01,
            7.523790e-03,
            1.480755e-02,
            -2.717806e-01,
        );
        Self { p_left, p_right, r0_rect, velo_to_cam }
    }

    /// Left focal length in pixels (`fx` of `P2`).
    pub fn focal_px(&self) -> f64 {
        self.p_left[(0, 0)]
    }

    /// Left principal point `(cx, cy)` in pixels.
    pub fn principal_point(&self) -> (f64, f64) {
        (self.p_left[(0, 2)], self.p_left[(1, 2)])
    }

    /// Baseline between the left and right cameras in metres, from the translation columns of
    /// the rectified projections: `(P2[0,3] - P3[0,3]) / fx`.
    pub fn baseline_m(&self) -> f64 {
        (self.p_left[(0, 3)] - self.p_right[(0, 3)]) / self.focal_px()
    }

    /// `f · b`: disparity (px) = `focal_baseline() / depth (m)`.
    pub fn focal_baseline(&self) -> f64 {
        self.focal_px() * self.baseline_m()
    }

    /// LiDAR → rectified camera 0, as a 4x4 rigid transform (`R0_rect · Tr_velo_to_cam`).
    pub fn velo_to_rect(&self) -> Matrix4<f64> {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r0_rect);
        let mut tr = Matrix4::identity();
        tr.fixed_view_mut::<3, 4>(0, 0).copy_from(&self.velo_to_cam);
        r0 * tr
    }

    /// LiDAR → left image, 3x4: `P2 · R0_rect · Tr_velo_to_cam`. The third row of the result
    /// applied to a point gives its depth along the left camera's optical axis.
    pub fn velo_to_left_image(&self) -> Matrix3x4<f64> {
        self.p_left * self.velo_to_rect()
    }

    /// LiDAR → right image, 3x4: `P3 · R0_rect · Tr_velo_to_cam`.
    pub fn velo_to_right_image(&self) -> Matrix3x4<f64> {
        self.p_right * self.velo_to_rect()
    }

    /// Projects a LiDAR point to the left image: `(u, v, depth)`, or `None` behind the camera.
    pub fn project_velo_to_left(&self, point: Vector3<f64>) -> Option<(f64, f64, f64)> {
        let p = self.velo_to_left_image() * point.push(1.0);
        (p.z > 0.0).then(|| (p.x / p.z, p.y / p.z, p.z))
    }

    /// Checks that the rig can be used: finite entries, positive focal length and baseline.
    pub fn check(&self) -> Result<(), KittiCalibError> {
        let finite = self
            .p_left
            .iter()
            .chain(self.p_right.iter())
            .chain(self.r0_rect.iter())
            .chain(self.velo_to_cam.iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(KittiCalibError::Degenerate("non-finite entry"));
        }
        if self.focal_px() <= 0.0 {
            return Err(KittiCalibError::Degenerate("focal length must be positive"));
        }
        if self.baseline_m() <= 0.0 {
            return Err(KittiCalibError::Degenerate("baseline must be positive (is P3 left of P2?)"));
        }
        self.check_plausible()
    }

    /// What a rectified stereo rig must satisfy beyond finiteness: projections of the form
    /// `K [I | t]` sharing one `K` (fx, fy > 0, no skew, third row `[0 0 1 *]`), rotations
    /// (`R0_rect`, the rotation of `Tr_velo_to_cam`) orthonormal, a baseline within
    /// [`BASELINE_RANGE_M`], and `f·b` finite in f32 (the engine's disparity arithmetic).
    fn check_plausible(&self) -> Result<(), KittiCalibError> {
        let bad = |what: String| Err(KittiCalibError::Implausible(what));
        let (p2, p3) = (&self.p_left, &self.p_right);
        let (fx, fy) = (p2[(0, 0)], p2[(1, 1)]);
        if fy <= 0.0 {
            return bad(format!("fy = {fy} must be positive"));
        }
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0);
        for (name, p) in [("P2", p2), ("P3", p3)] {
            let row = [p[(2, 0)], p[(2, 1)], p[(2, 2)]];
            if !(close(row[0], 0.0) && close(row[1], 0.0) && close(row[2], 1.0)) {
                return bad(format!("{name}'s third row starts {row:?}, not [0, 0, 1] (not rectified)"));
            }
            if !(close(p[(1, 0)], 0.0) && close(p[(0, 1)], 0.0)) {
                return bad(format!("{name} has skew or rotation terms ({}, {})", p[(0, 1)], p[(1, 0)]));
            }
        }
        for (r, c) in [(0, 0), (1, 1), (0, 2), (1, 2)] {
            if !close(p2[(r, c)], p3[(r, c)]) {
                return bad(format!(
                    "P3's intrinsics differ from P2's at ({r}, {c}): {} vs {}",
                    p3[(r, c)],
                    p2[(r, c)]
                ));
            }
        }
        let rotation = self.velo_to_cam.fixed_view::<3, 3>(0, 0).into_owned();
        for (name, r) in [("R0_rect", self.r0_rect), ("the rotation of Tr_velo_to_cam", rotation)] {
            let error = (r * r.transpose() - nalgebra::Matrix3::identity()).abs().max();
            if error.is_nan() || error > 1e-3 {
                return bad(format!("{name} is not orthonormal (|R Rᵀ - I| = {error:.2e})"));
            }
        }
        let baseline = self.baseline_m();
        if !BASELINE_RANGE_M.contains(&baseline) {
            return bad(format!(
                "baseline {baseline:.4e} m is outside {}..={} m",
                BASELINE_RANGE_M.start(),
                BASELINE_RANGE_M.end()
            ));
        }
        let fb = (fx * baseline) as f32;
        if !fb.is_finite() {
            return bad(format!("f·b = {:.4e} overflows f32", fx * baseline));
        }
        Ok(())
    }

    /// [`Self::check`], and the principal point inside a `width` x `height` image: for a rig
    /// that captures whole frames (a crop of one may hold it outside, so the projector does
    /// not require this).
    pub fn check_for_image(&self, width: usize, height: usize) -> Result<(), KittiCalibError> {
        self.check()?;
        let (cx, cy) = self.principal_point();
        if !((0.0..=width as f64).contains(&cx) && (0.0..=height as f64).contains(&cy)) {
            return Err(KittiCalibError::Implausible(format!(
                "principal point ({cx}, {cy}) lies outside the {width}x{height} image"
            )));
        }
        Ok(())
    }

    /// Reads a KITTI object-benchmark `calib/*.txt` (P0..P3, R0_rect, Tr_velo_to_cam, ...).
    pub fn from_kitti_object_file(path: impl AsRef<std::path::Path>) -> Result<Self, KittiCalibError> {
        Self::from_kitti_object_str(&read(path.as_ref())?)
    }

    /// Parses the text of a KITTI object-benchmark calibration file.
    pub fn from_kitti_object_str(text: &str) -> Result<Self, KittiCalibError> {
        let entries = parse_entries(text)?;
        let calib = Self {
            p_left: matrix3x4(&entries, "P2")?,
            p_right: matrix3x4(&entries, "P3")?,
            r0_rect: matrix3(&entries, "R0_rect")?,
            velo_to_cam: matrix3x4(&entries, "Tr_velo_to_cam")?,
        };
        calib.check()?;
        Ok(calib)
    }

    /// Parses the texts of KITTI raw-data `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt`.
    pub fn from_kitti_raw_str(cam_to_cam: &str, velo_to_cam: &str) -> Result<Self, KittiCalibError> {
        let cam = parse_entries(cam_to_cam)?;
        let velo = parse_entries(velo_to_cam)?;
        let rotation = matrix3(&velo, "R")?;
        let translation = values(&velo, "T", 3)?;
        let mut velo_to_cam = Matrix3x4::zeros();
        velo_to_cam.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
        velo_to_cam.set_column(3, &Vector3::new(translation[0], translation[1], translation[2]));
        let calib = Self {
            p_left: matrix3x4(&cam, "P_rect_02")?,
            p_right: matrix3x4(&cam, "P_rect_03")?,
            r0_rect: matrix3(&cam, "R_rect_00")?,
            velo_to_cam,
        };
        calib.check()?;
        Ok(calib)
    }

    /// Writes the calibration in KITTI object-benchmark format (P0/P1 are written as P2/P3
    /// with the left camera's intrinsics and no translation, as graft has no cameras 0/1).
    pub fn to_kitti_object_string(&self) -> String {
        self.kitti_object_text(Some(12))
    }

    /// [`Self::to_kitti_object_string`] with every value in the shortest form that reads back
    /// to the same bits (what a tool writes so that `graftd infer` sees its exact calibration).
    pub fn to_kitti_object_string_exact(&self) -> String {
        self.kitti_object_text(None)
    }

    /// The KITTI text, each value with `digits` after the point (None: exact).
    fn kitti_object_text(&self, digits: Option<usize>) -> String {
        let mut p0 = self.p_left;
        p0.set_column(3, &Vector3::zeros());
        let p1 = {
            let mut p = p0;
            p[(0, 3)] = -self.focal_baseline();
            p
        };
        let row_major_3x4 =
            |m: &Matrix3x4<f64>| (0..3).flat_map(|r| (0..4).map(move |c| m[(r, c)])).collect::<Vec<_>>();
        let row_major_3x3 =
            |m: &Matrix3<f64>| (0..3).flat_map(|r| (0..3).map(move |c| m[(r, c)])).collect::<Vec<_>>();
        let line = |key: &str, v: Vec<f64>| {
            let values: Vec<String> = v
                .iter()
                .map(|x| match digits {
                    Some(d) => format!("{x:.d$e}"),
                    None => format!("{x:e}"),
                })
                .collect();
            format!("{key}: {}\n", values.join(" "))
        };
        let mut out = String::new();
        out += &line("P0", row_major_3x4(&p0));
        out += &line("P1", row_major_3x4(&p1));
        out += &line("P2", row_major_3x4(&self.p_left));
        out += &line("P3", row_major_3x4(&self.p_right));
        out += &line("R0_rect", row_major_3x3(&self.r0_rect));
        out += &line("Tr_velo_to_cam", row_major_3x4(&self.velo_to_cam));
        out
    }

    /// The zero-copy form for the calibration service.
    pub fn to_wire(&self) -> CalibrationWire {
        let mut wire = CalibrationWire::default();
        copy_row_major(self.p_left.as_slice(), 3, 4, &mut wire.p_left);
        copy_row_major(self.p_right.as_slice(), 3, 4, &mut wire.p_right);
        copy_row_major(self.r0_rect.as_slice(), 3, 3, &mut wire.r0_rect);
        copy_row_major(self.velo_to_cam.as_slice(), 3, 4, &mut wire.velo_to_cam);
        wire
    }

    /// The serde form for config files.
    pub fn to_config(&self) -> CalibrationConfig {
        let w = self.to_wire();
        CalibrationConfig { p2: w.p_left, p3: w.p_right, r0_rect: w.r0_rect, tr_velo_to_cam: w.velo_to_cam }
    }
}

/// Zero-copy calibration, published with history 1 so a daemon that starts late still gets it.
/// All matrices are row-major, as in KITTI's files.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.CalibrationWire.v3"))]
#[repr(C)]
pub struct CalibrationWire {
    /// Monotonic ns at which this calibration was published.
    pub stamp_ns: u64,
    /// [`StereoCalibration::p_left`] (KITTI `P2`), 3x4 row-major.
    pub p_left: [f64; 12],
    /// [`StereoCalibration::p_right`] (KITTI `P3`), 3x4 row-major.
    pub p_right: [f64; 12],
    /// [`StereoCalibration::r0_rect`] (KITTI `R0_rect`), 3x3 row-major.
    pub r0_rect: [f64; 9],
    /// [`StereoCalibration::velo_to_cam`] (KITTI `Tr_velo_to_cam`), 3x4 row-major.
    pub velo_to_cam: [f64; 12],
}

impl CalibrationWire {
    /// Back to the nalgebra form, checked.
    pub fn to_calibration(&self) -> Result<StereoCalibration, KittiCalibError> {
        let calib = StereoCalibration {
            p_left: Matrix3x4::from_row_slice(&self.p_left),
            p_right: Matrix3x4::from_row_slice(&self.p_right),
            r0_rect: Matrix3::from_row_slice(&self.r0_rect),
            velo_to_cam: Matrix3x4::from_row_slice(&self.velo_to_cam),
        };
        calib.check()?;
        Ok(calib)
    }
}

/// Calibration as written in a TOML config: KITTI's names, row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Left rectified projection (KITTI `P2`), 3x4 row-major.
    pub p2: [f64; 12],
    /// Right rectified projection (KITTI `P3`), 3x4 row-major.
    pub p3: [f64; 12],
    /// Rectifying rotation of camera 0 (KITTI `R0_rect`), 3x3 row-major.
    pub r0_rect: [f64; 9],
    /// LiDAR → camera 0 (KITTI `Tr_velo_to_cam`), 3x4 row-major.
    pub tr_velo_to_cam: [f64; 12],
}

impl CalibrationConfig {
    /// Back to the nalgebra form, checked.
    pub fn to_calibration(&self) -> Result<StereoCalibration, KittiCalibError> {
        CalibrationWire {
            stamp_ns: 0,
            p_left: self.p2,
            p_right: self.p3,
            r0_rect: self.r0_rect,
            velo_to_cam: self.tr_velo_to_cam,
        }
        .to_calibration()
    }
}

/// nalgebra stores column-major; the wire and KITTI are row-major.
fn copy_row_major(column_major: &[f64], rows: usize, cols: usize, out: &mut [f64]) {
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = column_major[c * rows + r];
        }
    }
}

/// The largest calibration file read (a KITTI one is about 1 KB): a path to a device or a
/// huge file is an error, not an unbounded read.
pub const MAX_CALIBRATION_FILE_BYTES: u64 = 1 << 20;

fn read(path: &std::path::Path) -> Result<String, KittiCalibError> {
    use std::io::Read;
    let io = |source| KittiCalibError::Io { path: path.display().to_string(), source };
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|file| file.take(MAX_CALIBRATION_FILE_BYTES + 1).read_to_string(&mut text))
        .map_err(io)?;
    if text.len() as u64 > MAX_CALIBRATION_FILE_BYTES {
        let what = format!("larger than {MAX_CALIBRATION_FILE_BYTES} bytes: not a calibration file");
        return Err(io(std::io::Error::new(std::io::ErrorKind::InvalidData, what)));
    }
    Ok(text)
}

/// `key: v v v ...` lines → key → (line number, values). Lines whose values are not all
/// numbers (e.g. `calib_time: 09-Jan-2012 13:57:47`) are kept as errors only if asked for.
type Entries = HashMap<String, (usize, Result<Vec<f64>, String>)>;

fn parse_entries(text: &str) -> Result<Entries, KittiCalibError> {
    let mut entries = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let Some((key, rest)) = line.split_once(':') else { continue };
        let parsed: Result<Vec<f64>, String> =
            rest.split_whitespace().map(|v| v.parse::<f64>().map_err(|_| v.to_string())).collect();
        entries.insert(key.trim().to_string(), (i + 1, parsed));
    }
    Ok(entries)
}

fn values(entries: &Entries, key: &'static str, expected: usize) -> Result<Vec<f64>, KittiCalibError> {
    let (line, parsed) = entries.get(key).ok_or(KittiCalibError::Missing(key))?;
    let v =
        parsed.as_ref().map_err(|value| KittiCalibError::NotANumber { line: *line, value: value.clone() })?;
    if v.len() != expected {
        return Err(KittiCalibError::WrongCount {
            line: *line,
            key: key.to_string(),
            found: v.len(),
            expected,
        });
    }
    Ok(v.clone())
}

fn matrix3x4(entries: &Entries, key: &'static str) -> Result<Matrix3x4<f64>, KittiCalibError> {
    Ok(Matrix3x4::from_row_slice(&values(entries, key, 12)?))
}

fn matrix3(entries: &Entries, key: &'static str) -> Result<Matrix3<f64>, KittiCalibError> {
    Ok(Matrix3::from_row_slice(&values(entries, key, 9)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAW_CAM_TO_CAM: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";
    const RAW_VELO_TO_CAM: &str = "calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
";

    #[test]
    fn raw_and_object_formats_agree_on_the_same_rig() {
        let raw = StereoCalibration::from_kitti_raw_str(RAW_CAM_TO_CAM, RAW_VELO_TO_CAM).unwrap();
        let reference = StereoCalibration::kitti_default();
        assert!((raw.p_left - reference.p_left).abs().max() < 1e-9);
        assert!((raw.velo_to_cam - reference.velo_to_cam).abs().max() < 1e-9);
        let written = raw.to_kitti_object_string();
        let reparsed = StereoCalibration::from_kitti_object_str(&written).unwrap();
        assert!((reparsed.p_right - raw.p_right).abs().max() < 1e-9);
        assert!((reparsed.r0_rect - raw.r0_rect).abs().max() < 1e-12);
    }

    #[test]
    fn default_rig_has_kitti_focal_and_baseline() {
        let rig = StereoCalibration::kitti_default();
        assert_eq!(rig.focal_px(), 721.5377);
        assert!((rig.baseline_m() - 0.5327).abs() < 1e-3, "{}", rig.baseline_m());
    }

    #[test]
    fn wire_and_config_forms_round_trip() {
        let rig = StereoCalibration::kitti_default();
        let wire = rig.to_wire();
        assert_eq!(wire.p_left[3], 44.85728, "row-major: P2[0,3] is the 4th value");
        assert_eq!(wire.to_calibration().unwrap(), rig);
        let text = toml::to_string(&rig.to_config()).unwrap();
        let back: CalibrationConfig = toml::from_str(&text).unwrap();
        assert_eq!(back.to_calibration().unwrap(), rig);
        assert_eq!(core::mem::size_of::<CalibrationWire>(), 8 + 8 * (12 + 12 + 9 + 12));
    }

    #[test]
    fn malformed_files_name_the_problem() {
        let err = StereoCalibration::from_kitti_object_str("P2: 1 2 3\n").unwrap_err();
        assert!(matches!(err, KittiCalibError::WrongCount { line: 1, .. }), "{err}");
        let err = StereoCalibration::from_kitti_object_str("P2: 1 2 x 4 5 6 7 8 9 10 11 12\n").unwrap_err();
        assert!(err.to_string().contains("`x` is not a number"), "{err}");
        let err =
            StereoCalibration::from_kitti_raw_str(RAW_CAM_TO_CAM, "R: 1 0 0 0 1 0 0 0 1\n").unwrap_err();
        assert!(err.to_string().contains("missing entry `T`"), "{err}");
        let mut wire = StereoCalibration::kitti_default().to_wire();
        wire.p_right[3] = 100.0;
        assert!(matches!(wire.to_calibration(), Err(KittiCalibError::Degenerate(_))));
    }

    /// A calibration path that names a device or a huge file (a typo in graftd.toml's
    /// `kitti_file`) is an error after at most 1 MiB, not a read that never ends.
    #[test]
    fn an_endless_or_huge_file_is_refused_after_a_bounded_read() {
        let err = StereoCalibration::from_kitti_object_file("/dev/zero").unwrap_err();
        assert!(err.to_string().contains("not a calibration file"), "{err}");
        let path = std::env::temp_dir().join(format!("graft-calib-huge-{}.txt", std::process::id()));
        let line = StereoCalibration::kitti_default().to_kitti_object_string();
        let text = line.repeat((MAX_CALIBRATION_FILE_BYTES as usize) / line.len() + 1);
        std::fs::write(&path, text).unwrap();
        let err = StereoCalibration::from_kitti_object_file(&path).unwrap_err();
        std::fs::remove_file(&path).unwrap();
        assert!(err.to_string().contains("larger than 1048576 bytes"), "{err}");
        std::fs::write(&path, line).unwrap();
        let ok = StereoCalibration::from_kitti_object_file(&path);
        std::fs::remove_file(&path).unwrap();
        assert_eq!(ok.unwrap(), StereoCalibration::kitti_default());
    }
}

#[cfg(test)]
mod plausibility_tests {
    use super::*;

    #[test]
    fn the_kitti_rig_is_plausible() {
        StereoCalibration::kitti_default().check_for_image(1242, 375).unwrap();
    }

    /// Finite values that are not a stereo rig are refused, each with what is wrong.
    #[test]
    fn implausible_rigs_are_refused_by_reason() {
        let k = StereoCalibration::kitti_default;
        let mut far = k();
        far.p_right[(0, 3)] = -1e300; // the case: f·b overflows f32
        let mut tilted = k();
        tilted.p_left[(2, 0)] = 0.2;
        let mut other_focal = k();
        other_focal.p_right[(0, 0)] = 700.0;
        let mut not_rotation = k();
        not_rotation.r0_rect[(0, 0)] = 2.0;
        let mut tiny = k();
        tiny.p_right[(0, 3)] = tiny.p_left[(0, 3)] - 0.001 * tiny.focal_px();
        let mut negative_fy = k();
        negative_fy.p_left[(1, 1)] = -721.0;
        negative_fy.p_right[(1, 1)] = -721.0;
        for (rig, needle) in [
            (far, "baseline"),
            (tilted, "third row"),
            (other_focal, "intrinsics differ"),
            (not_rotation, "R0_rect is not orthonormal"),
            (tiny, "outside 0.01..=10 m"),
            (negative_fy, "fy = -721"),
        ] {
            let err = rig.check().unwrap_err();
            assert!(matches!(err, KittiCalibError::Implausible(_)), "{err}");
            assert!(err.to_string().contains(needle), "{needle}: {err}");
        }
        let err = k().check_for_image(320, 100).unwrap_err();
        assert!(err.to_string().contains("principal point"), "{err}");
    }
}
