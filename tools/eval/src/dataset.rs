//! Evaluation sets: each format's frames as images, a source of sparse guidance, and ground
//! truth disparity to score against.
//!
//! | format | layout | guidance | ground truth |
//! |---|---|---|---|
//! | `sim` | graft-sim output (`image_2/3`, `calib`, `disp_occ_0`, `velodyne(_ring)`, `sparse_*`) | `sparse_uniform_N/`, `sparse_beams_N/` maps (graft-sim's own sparsifier on the fly when absent) | `disp_occ_0` |
//! | `kitti-object` | `image_2/3`, `velodyne`, `calib` | N random visible scan points, or N beams | the rest of the projected scan |
//! | `kitti-2015` | `image_2/3/NNNNNN_10.png`, `disp_occ_0`, `calib_cam_to_cam/NNNNNN.txt` (or object-format `calib/`) | N ground-truth pixels (the paper's uniform setting) | `disp_occ_0` |
//! | `kitti-dc` | `image_2/3`, `velodyne_raw`, `groundtruth` (PNG16 depth, value/256 m), `calib` (object format), same names | N random pixels of `velodyne_raw` | `groundtruth` as `f·b / Z` |

use graft_dataset::{read_png16, DatasetError as SimDatasetError, Frame, KittiDataset, Raster};
use graft_engine::{ProjectionConfig, ProjectionError, Projector};
use graft_schemas::{KittiCalibError, StereoCalibration};
use image::RgbImage;
use std::fmt;
use std::path::{Path, PathBuf};

/// A dataset layout; its [`Format::name`] on command lines and in reports (serde keeps its
/// own spelling: `kitti2015`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::Display,
    strum::VariantArray,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case", parse_err_ty = String, parse_err_fn = unknown_format)]
pub enum Format {
    /// graft-sim's output: KITTI object layout with dense ground truth.
    Sim,
    /// KITTI object benchmark: images, scan and calibration, no dense ground truth.
    KittiObject,
    /// KITTI stereo 2015: `_10` images with semi-dense `disp_occ_0` ground truth.
    #[strum(serialize = "kitti-2015")]
    Kitti2015,
    /// KITTI depth completion: `velodyne_raw` and `groundtruth` depth maps.
    KittiDc,
}

fn unknown_format(s: &str) -> String {
    format!("`{s}` is not a format (sim, kitti-object, kitti-2015, kitti-dc)")
}

impl Format {
    /// Every format, in declaration order.
    pub const ALL: &'static [Format] = <Self as strum::VariantArray>::VARIANTS;

    /// The kebab-case name used on command lines and in reports (`kitti-2015`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Whether `beams:N` guidance exists (it needs a LiDAR scan).
    pub fn has_beams(self) -> bool {
        matches!(self, Format::Sim | Format::KittiObject)
    }

    /// Guesses the format from the folders present.
    pub fn detect(root: &Path) -> Result<Format, DatasetError> {
        let has = |d: &str| root.join(d).is_dir();
        if has("velodyne_raw") && has("groundtruth") {
            Ok(Format::KittiDc)
        } else if has("disp_occ_0") && (has("calib_cam_to_cam") || !has("velodyne")) {
            Ok(Format::Kitti2015)
        } else if has("disp_occ_0") {
            Ok(Format::Sim)
        } else if has("velodyne") && has("calib") {
            Ok(Format::KittiObject)
        } else {
            Err(DatasetError::Undetected(root.to_path_buf()))
        }
    }
}

/// How sparse the guidance is: the paper's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sparsity {
    /// N points, uniformly drawn.
    Points(usize),
    /// The points of N LiDAR beams.
    Beams(usize),
}

impl Sparsity {
    /// As in `models/evaluate.py`'s guidance names: `300`, `beams8`.
    pub fn label(self) -> String {
        match self {
            Sparsity::Points(n) => n.to_string(),
            Sparsity::Beams(n) => format!("beams{n}"),
        }
    }

    fn sim(self) -> graft_dataset::Sparsity {
        match self {
            Sparsity::Points(n) => graft_dataset::Sparsity::Uniform(n),
            Sparsity::Beams(n) => graft_dataset::Sparsity::Beams(n),
        }
    }
}

impl fmt::Display for Sparsity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Sparsity::Points(n) => write!(f, "points:{n}"),
            Sparsity::Beams(n) => write!(f, "beams:{n}"),
        }
    }
}

/// Why a dataset or one of its frames could not be read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// No format was given and the folders match none ([`Format::detect`]).
    #[error("cannot tell the format of {0} (use --format)")]
    Undetected(PathBuf),
    /// The dataset root holds no usable frame.
    #[error("{0}: no frames")]
    Empty(PathBuf),
    /// graft-dataset could not read a KITTI-layout frame (sim, kitti-object).
    #[error(transparent)]
    Sim(#[from] SimDatasetError),
    /// A file or folder could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A calibration file could not be parsed.
    #[error("calibration {path}: {source}")]
    Calibration {
        /// The calibration file.
        path: PathBuf,
        /// What is wrong with it.
        source: KittiCalibError,
    },
    /// A file was read but is not what the format expects.
    #[error("{path}: {reason}")]
    Format {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it, for people.
        reason: String,
    },
    /// A frame's files disagree or lack something (sizes, ground truth).
    #[error("frame {name}: {reason}")]
    Frame {
        /// The frame's name.
        name: String,
        /// What is wrong with it, for people.
        reason: String,
    },
    /// The scan could not be projected into the image.
    #[error("projection: {0}")]
    Projection(#[from] ProjectionError),
    /// Beam guidance was asked of a format without a LiDAR scan.
    #[error("{format} has no LiDAR scan: beams:{beams} guidance is not available")]
    NoBeams {
        /// The dataset's format (kitti-2015 or kitti-dc).
        format: Format,
        /// The beam count asked for.
        beams: usize,
    },
}

/// One guidance draw of a frame.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Sparse guidance at frame resolution (0 = no point), disparity (px) or depth (m).
    pub guide: Vec<f32>,
    /// True when `guide` holds depth in metres (scan points, `velodyne_raw`), false when
    /// disparity in pixels.
    pub guide_is_depth: bool,
    /// Ground-truth disparity to score against (0 = none).
    pub truth: Vec<f32>,
}

/// A frame's guidance source.
enum Source {
    /// graft-sim: its frame (scan, rings, dense ground truth) and pre-computed maps.
    Sim(Box<Frame>),
    /// Projected scan points: (pixel, depth m, ring), one per pixel (z-buffered), and the
    /// band of rings that reach the image.
    Scan(Vec<(u32, f32, u8)>, Option<(u8, u8)>),
    /// Dense ground-truth disparity only (KITTI 2015).
    Truth,
    /// A sparse depth map (KITTI depth completion's `velodyne_raw`).
    DepthMap(Raster<f32>),
}

/// One loaded frame.
pub struct EvalFrame {
    /// The frame's name in the dataset: the image file's stem (`000042`; `000042_10` in KITTI 2015).
    pub name: String,
    /// Left rectified colour image (`image_2`).
    pub left: RgbImage,
    /// Right rectified colour image (`image_3`), the left's size.
    pub right: RgbImage,
    /// `f·b`, px·m.
    pub focal_baseline: f32,
    /// The rig, where the format has one (early-fusion models need it).
    pub calib: Option<StereoCalibration>,
    /// Dense ground-truth disparity, when the format has it.
    truth: Option<Vec<f32>>,
    source: Source,
    dataset_root: PathBuf,
}

/// A dataset: its format and frame names.
pub struct Dataset {
    root: PathBuf,
    format: Format,
    names: Vec<String>,
}

fn list_pngs(dir: &Path) -> Result<Vec<String>, DatasetError> {
    let mut names = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?;
    for entry in entries {
        let path = entry.map_err(|source| DatasetError::Io { path: dir.into(), source })?.path();
        if path.extension().is_some_and(|e| e == "png") {
            if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                names.push(stem.to_string());
            }
        }
    }
    names.sort();
    Ok(names)
}

fn read_rgb(path: &Path) -> Result<RgbImage, DatasetError> {
    Ok(image::open(path)
        .map_err(|e| DatasetError::Format { path: path.into(), reason: e.to_string() })?
        .into_rgb8())
}

/// The `rows × 12` values of `key` in a KITTI `key: v v v` calibration text.
fn calib_row(text: &str, key: &str) -> Option<Vec<f64>> {
    text.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        (k.trim() == key).then(|| v.split_whitespace().filter_map(|x| x.parse().ok()).collect())
    })
}

impl Dataset {
    /// Opens `root` in `format` (detected from its folders when `None`).
    pub fn open(root: impl Into<PathBuf>, format: Option<Format>) -> Result<Self, DatasetError> {
        let root = root.into();
        let format = match format {
            Some(f) => f,
            None => Format::detect(&root)?,
        };
        let mut names = list_pngs(&root.join("image_2"))?;
        match format {
            // KITTI 2015 holds two images per scene (_10, _11); only _10 has ground truth.
            Format::Kitti2015 => names.retain(|n| root.join("disp_occ_0").join(format!("{n}.png")).exists()),
            Format::KittiDc => names.retain(|n| root.join("groundtruth").join(format!("{n}.png")).exists()),
            Format::Sim | Format::KittiObject => {}
        }
        if names.is_empty() {
            return Err(DatasetError::Empty(root));
        }
        Ok(Self { root, format, names })
    }

    /// The dataset's layout.
    pub fn format(&self) -> Format {
        self.format
    }

    /// The dataset's root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The frame names, sorted; [`Dataset::load`]'s index points into them.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Loads frame `index`.
    pub fn load(&self, index: usize) -> Result<EvalFrame, DatasetError> {
        let name = self.names[index].clone();
        let path = |dir: &str, ext: &str| self.root.join(dir).join(format!("{name}.{ext}"));
        let (left, right, calib_fb, truth, source, calib) = match self.format {
            Format::Sim | Format::KittiObject => {
                let frame = KittiDataset::open(&self.root)?.load(&name)?;
                let fb = frame.calib.focal_baseline() as f32;
                let (left, right) = (frame.left.clone(), frame.right.clone());
                if self.format == Format::Sim {
                    let truth =
                        frame.truth.as_ref().map(|t| t.disparity.as_slice().to_vec()).ok_or_else(|| {
                            DatasetError::Frame {
                                name: name.clone(),
                                reason: "no disp_occ_0 ground truth".into(),
                            }
                        })?;
                    let calib = Some(frame.calib.clone());
                    (left, right, fb, Some(truth), Source::Sim(Box::new(frame)), calib)
                } else {
                    let points = project_scan(&frame)?;
                    let band = graft_dataset::sparsify::visible_rings(
                        &frame.scan,
                        &frame.calib,
                        frame.width(),
                        frame.height(),
                    )
                    .map(|b| (*b.start(), *b.end()));
                    (left, right, fb, None, Source::Scan(points, band), Some(frame.calib.clone()))
                }
            }
            Format::Kitti2015 => {
                let left = read_rgb(&path("image_2", "png"))?;
                let right = read_rgb(&path("image_3", "png"))?;
                let fb = self.kitti2015_focal_baseline(&name)?;
                let gt = read_png16(&path("disp_occ_0", "png"))?;
                (left, right, fb, Some(gt.into_vec()), Source::Truth, None)
            }
            Format::KittiDc => {
                let left = read_rgb(&path("image_2", "png"))?;
                let right = read_rgb(&path("image_3", "png"))?;
                let calib_path = path("calib", "txt");
                let calib = StereoCalibration::from_kitti_object_file(&calib_path)
                    .map_err(|source| DatasetError::Calibration { path: calib_path, source })?;
                let fb = calib.focal_baseline() as f32;
                let gt = read_png16(&path("groundtruth", "png"))?;
                let truth = gt.as_slice().iter().map(|&z| if z > 0.0 { fb / z } else { 0.0 }).collect();
                let raw = read_png16(&path("velodyne_raw", "png"))?;
                (left, right, fb, Some(truth), Source::DepthMap(raw), Some(calib))
            }
        };
        let (w, h) = left.dimensions();
        if right.dimensions() != (w, h) || truth.as_ref().is_some_and(|t| t.len() != (w * h) as usize) {
            return Err(DatasetError::Frame {
                name,
                reason: "images and ground truth differ in size".into(),
            });
        }
        Ok(EvalFrame {
            name,
            left,
            right,
            focal_baseline: calib_fb,
            calib,
            truth,
            source,
            dataset_root: self.root.clone(),
        })
    }

    /// KITTI 2015: `f·b` from `calib_cam_to_cam/NNNNNN.txt` (`P_rect_02`, `P_rect_03`),
    /// else from an object-format `calib/<name>.txt`.
    fn kitti2015_focal_baseline(&self, name: &str) -> Result<f32, DatasetError> {
        let scene = name.split('_').next().unwrap_or(name);
        let cam = self.root.join("calib_cam_to_cam").join(format!("{scene}.txt"));
        if cam.exists() {
            let text = std::fs::read_to_string(&cam)
                .map_err(|source| DatasetError::Io { path: cam.clone(), source })?;
            let (p2, p3) = (calib_row(&text, "P_rect_02"), calib_row(&text, "P_rect_03"));
            return match (p2, p3) {
                (Some(a), Some(b)) if a.len() == 12 && b.len() == 12 => Ok((a[3] - b[3]) as f32),
                _ => Err(DatasetError::Format { path: cam, reason: "no P_rect_02 / P_rect_03".into() }),
            };
        }
        let path = self.root.join("calib").join(format!("{name}.txt"));
        let path = if path.exists() { path } else { self.root.join("calib").join(format!("{scene}.txt")) };
        let calib = StereoCalibration::from_kitti_object_file(&path)
            .map_err(|source| DatasetError::Calibration { path, source })?;
        Ok(calib.focal_baseline() as f32)
    }
}

/// The scan projected into the left image up to 100 m (the far depth range's end), one
/// point per pixel (the nearest).
fn project_scan(frame: &Frame) -> Result<Vec<(u32, f32, u8)>, DatasetError> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let config = ProjectionConfig { max_depth_m: super::metrics::FAR_M.1 as f64, ..Default::default() };
    let projector = Projector::new(&frame.calib, w, h, config)?;
    let mut scan = projector.scan_buffer(frame.scan.len());
    projector.project(&frame.scan.points, &mut scan)?;
    let ring = |i: u32| frame.scan.rings.get(i as usize).copied().unwrap_or(0);
    Ok(scan.points().iter().map(|p| (p.pixel, p.depth, ring(p.index))).collect())
}

/// splitmix64, as `sample_visible_points` uses it.
fn shuffle_prefix<T>(items: &mut [T], n: usize, seed: u64) {
    let mut state = seed;
    let n = n.min(items.len());
    for i in 0..n {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let j = i + (z % (items.len() - i) as u64) as usize;
        items.swap(i, j);
    }
}

impl EvalFrame {
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.left.width()
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.left.height()
    }

    fn len(&self) -> usize {
        (self.width() * self.height()) as usize
    }

    /// Ground truth without guidance (`none`): the dense map, or the whole projected scan.
    pub fn unguided(&self) -> Sample {
        let truth = match (&self.truth, &self.source) {
            (Some(t), _) => t.clone(),
            (None, Source::Scan(points, _)) => self.scan_map(points.iter()),
            (None, _) => vec![0.0; self.len()],
        };
        Sample { guide: vec![0.0; self.len()], guide_is_depth: false, truth }
    }

    /// A disparity map of scan points.
    fn scan_map<'a>(&self, points: impl Iterator<Item = &'a (u32, f32, u8)>) -> Vec<f32> {
        let mut map = vec![0.0; self.len()];
        for &(pixel, depth, _) in points {
            map[pixel as usize] = self.focal_baseline / depth;
        }
        map
    }

    /// The guidance of `sparsity` (deterministic in `seed`) and what to score against.
    pub fn sample(&self, sparsity: Sparsity, seed: u64) -> Result<Sample, DatasetError> {
        let frame_seed = graft_dataset::sparsify::rng_seed(seed, &self.name);
        match &self.source {
            Source::Sim(frame) => {
                let dataset = KittiDataset::open(&self.dataset_root)?;
                let sparse = match dataset.load_sparse(&self.name, sparsity.sim())? {
                    Some(s) => s,
                    None => sparsity.sim().sample(frame, frame_seed),
                };
                let truth = self.truth.clone().expect("sim frames have ground truth");
                Ok(Sample { guide: sparse.to_dense().into_vec(), guide_is_depth: false, truth })
            }
            Source::Scan(points, band) => {
                let (guide, rest): (Vec<_>, Vec<_>) = match sparsity {
                    Sparsity::Points(n) => {
                        let mut shuffled = points.clone();
                        shuffle_prefix(&mut shuffled, n, frame_seed);
                        let rest = shuffled.split_off(n.min(shuffled.len()));
                        (shuffled, rest)
                    }
                    Sparsity::Beams(n) => {
                        // graft-sim's rule: n rings spread over those that reach the image.
                        let rings = band.map(|(lo, hi)| graft_dataset::sparsify::beam_rings(lo..=hi, n));
                        let rings = rings.unwrap_or_default();
                        points.iter().partition(|p| rings.contains(&p.2))
                    }
                };
                let mut depth = vec![0.0; self.len()];
                for &(pixel, z, _) in &guide {
                    depth[pixel as usize] = z;
                }
                Ok(Sample { guide: depth, guide_is_depth: true, truth: self.scan_map(rest.iter()) })
            }
            Source::Truth | Source::DepthMap(_) => {
                let n = match sparsity {
                    Sparsity::Points(n) => n,
                    Sparsity::Beams(beams) => {
                        let format = if matches!(self.source, Source::Truth) {
                            Format::Kitti2015
                        } else {
                            Format::KittiDc
                        };
                        return Err(DatasetError::NoBeams { format, beams });
                    }
                };
                let truth = self.truth.clone().expect("these formats have ground truth");
                let (from, is_depth) = match &self.source {
                    Source::DepthMap(raw) => (raw.clone(), true),
                    _ => (
                        Raster::from_vec(self.width(), self.height(), truth.clone()).expect("sizes agree"),
                        false,
                    ),
                };
                let sparse = graft_dataset::uniform_points(&from, n, frame_seed);
                Ok(Sample { guide: sparse.to_dense().into_vec(), guide_is_depth: is_depth, truth })
            }
        }
    }
}

#[cfg(test)]
mod format_tests {
    use super::Format;

    #[test]
    fn format_names_parse_back_and_serde_keeps_its_spelling() {
        let names: Vec<&str> = Format::ALL.iter().map(|f| f.name()).collect();
        assert_eq!(names, ["sim", "kitti-object", "kitti-2015", "kitti-dc"]);
        for &f in Format::ALL {
            assert_eq!(f.name().parse::<Format>(), Ok(f));
            assert_eq!(f.to_string(), f.name());
        }
        let serde: Vec<String> = Format::ALL.iter().map(|f| serde_json::to_string(f).unwrap()).collect();
        assert_eq!(serde, ["\"sim\"", "\"kitti-object\"", "\"kitti2015\"", "\"kitti-dc\""]);
        assert_eq!(
            "kitti".parse::<Format>().unwrap_err(),
            "`kitti` is not a format (sim, kitti-object, kitti-2015, kitti-dc)"
        );
    }
}
