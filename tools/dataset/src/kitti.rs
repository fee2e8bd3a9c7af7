//! Datasets in KITTI's object-benchmark layout, read and written with the same code for
//! real and synthetic frames:
//!
//! ```text
//! ROOT/image_2/NAME.png       left rectified RGB (8-bit)
//! ROOT/image_3/NAME.png       right rectified RGB (8-bit)
//! ROOT/velodyne/NAME.bin      float32 x, y, z, reflectance per point, LiDAR frame
//! ROOT/calib/NAME.txt         P0..P3, R0_rect, Tr_velo_to_cam
//! ROOT/disp_occ_0/NAME.png    optional: uint16 disparity × 256, 0 = invalid (all pixels)
//! ROOT/disp_noc_0/NAME.png    optional: the same without occluded pixels
//! ROOT/depth/NAME.png         optional: uint16 depth (m) × 256, 0 = invalid (KITTI depth
//!                             completion style)
//! ROOT/velodyne_ring/NAME.bin optional (graft's addition): one u8 ring index per point
//! ROOT/sparse_*/NAME.png      optional (graft's addition): pre-computed guidance of one
//!                             [`Sparsity`] setting, uint16 disparity × 256, 0 = no point
//! ```
//!
//! Without `velodyne_ring/` the rings are recovered from the point order
//! ([`estimate_rings`]), which works on KITTI's own scans.

use crate::error::DatasetError;
use crate::frame::{Frame, GroundTruth};
use crate::raster::Raster;
use crate::scan::{estimate_rings, LidarScan};
use crate::sparsify::{SparseDisparity, Sparsity};
use graft_schemas::{LidarPoint, StereoCalibration};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbImage};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Left images.
pub const IMAGE_LEFT: &str = "image_2";
/// Right images.
pub const IMAGE_RIGHT: &str = "image_3";
/// LiDAR scans.
pub const VELODYNE: &str = "velodyne";
/// Calibration files.
pub const CALIB: &str = "calib";
/// Disparity ground truth, all pixels.
pub const DISP_OCC: &str = "disp_occ_0";
/// Disparity ground truth, non-occluded pixels.
pub const DISP_NOC: &str = "disp_noc_0";
/// Depth ground truth.
pub const DEPTH: &str = "depth";
/// Ring index per LiDAR point.
pub const VELODYNE_RING: &str = "velodyne_ring";

/// KITTI's 16-bit PNG scale: stored value = quantity × 256.
pub const PNG16_SCALE: f32 = 256.0;

/// Encodes a map as KITTI uint16 (`round(x · 256)`, 0 where `x ≤ 0` or not finite; valid
/// values are kept ≥ 1 and saturate at 65535).
pub fn encode_u16(map: &Raster<f32>) -> Vec<u16> {
    map.as_slice().iter().map(|&x| encode_value(x)).collect()
}

fn encode_value(x: f32) -> u16 {
    if x > 0.0 && x.is_finite() {
        (x * PNG16_SCALE).round().clamp(1.0, 65535.0) as u16
    } else {
        0
    }
}

/// Decodes KITTI uint16 values (value / 256, 0 stays invalid).
pub fn decode_u16(width: u32, height: u32, values: &[u16]) -> Option<Raster<f32>> {
    Raster::from_vec(width, height, values.iter().map(|&v| v as f32 / PNG16_SCALE).collect())
}

/// Reads a KITTI `velodyne/*.bin` (little-endian float32 x, y, z, reflectance).
pub fn read_velodyne(path: &Path) -> Result<Vec<LidarPoint>, DatasetError> {
    let bytes = std::fs::read(path).map_err(DatasetError::io(path))?;
    if bytes.len() % 16 != 0 {
        return Err(DatasetError::format(path, format!("{} bytes is not a multiple of 16", bytes.len())));
    }
    let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    Ok(bytes
        .chunks_exact(16)
        .map(|c| LidarPoint { x: f(&c[0..]), y: f(&c[4..]), z: f(&c[8..]), intensity: f(&c[12..]) })
        .collect())
}

/// Writes points as a KITTI `velodyne/*.bin`.
pub fn write_velodyne(path: &Path, points: &[LidarPoint]) -> Result<(), DatasetError> {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in [p.x, p.y, p.z, p.intensity] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, bytes).map_err(DatasetError::io(path))
}

fn write_png(
    path: &Path,
    bytes: &[u8],
    width: u32,
    height: u32,
    color: ExtendedColorType,
) -> Result<(), DatasetError> {
    let file = File::create(path).map_err(DatasetError::io(path))?;
    // Fast deflate: PNG writing must not dominate dataset generation.
    PngEncoder::new_with_quality(BufWriter::new(file), CompressionType::Fast, FilterType::Sub)
        .write_image(bytes, width, height, color)
        .map_err(DatasetError::image(path))
}

/// Writes a uint16 PNG of `map` in KITTI's ×256 encoding.
pub fn write_png16(path: &Path, map: &Raster<f32>) -> Result<(), DatasetError> {
    write_png16_values(path, map.as_slice(), map.width(), map.height())
}

/// Writes row-major `values` (`width × height`) as a uint16 PNG in KITTI's ×256 encoding:
/// the workspace's one KITTI disparity/depth PNG encoder.
pub fn write_png16_values(path: &Path, values: &[f32], width: u32, height: u32) -> Result<(), DatasetError> {
    if values.len() != width as usize * height as usize {
        return Err(DatasetError::format(
            path,
            format!("{} values for a {width}x{height} map", values.len()),
        ));
    }
    let bytes: Vec<u8> = values.iter().flat_map(|&v| encode_value(v).to_ne_bytes()).collect();
    write_png(path, &bytes, width, height, ExtendedColorType::L16)
}

/// Reads a uint16 PNG in KITTI's ×256 encoding.
pub fn read_png16(path: &Path) -> Result<Raster<f32>, DatasetError> {
    let img = image::open(path).map_err(DatasetError::image(path))?;
    if !matches!(img.color(), image::ColorType::L16) {
        return Err(DatasetError::format(
            path,
            format!("expected a 16-bit grey PNG, found {:?}", img.color()),
        ));
    }
    let img = img.into_luma16();
    Ok(decode_u16(img.width(), img.height(), img.as_raw()).expect("sizes agree"))
}

/// Writes an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<(), DatasetError> {
    write_png(path, img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
}

fn read_rgb(path: &Path) -> Result<RgbImage, DatasetError> {
    Ok(image::open(path).map_err(DatasetError::image(path))?.into_rgb8())
}

/// Writes frames into a KITTI-layout folder.
#[derive(Debug, Clone)]
pub struct KittiWriter {
    root: PathBuf,
}

impl KittiWriter {
    /// Creates `root` and its sub-folders (existing files are overwritten frame by frame).
    pub fn create(root: impl Into<PathBuf>) -> Result<Self, DatasetError> {
        let root = root.into();
        for dir in [IMAGE_LEFT, IMAGE_RIGHT, VELODYNE, CALIB, DISP_OCC, DISP_NOC, DEPTH, VELODYNE_RING] {
            let p = root.join(dir);
            std::fs::create_dir_all(&p).map_err(DatasetError::io(p))?;
        }
        Ok(Self { root })
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Path of `NAME.ext` in sub-folder `dir`.
    fn path(&self, dir: &str, name: &str, ext: &str) -> PathBuf {
        self.root.join(dir).join(format!("{name}.{ext}"))
    }

    /// Writes every part of `frame` under its name (files are encoded in parallel).
    pub fn write(&self, frame: &Frame) -> Result<(), DatasetError> {
        let name = &frame.name;
        type Job<'a> = Box<dyn FnOnce() -> Result<(), DatasetError> + Send + 'a>;
        let mut jobs: Vec<Job> = vec![
            Box::new(|| write_rgb_png(&self.path(IMAGE_LEFT, name, "png"), &frame.left)),
            Box::new(|| write_rgb_png(&self.path(IMAGE_RIGHT, name, "png"), &frame.right)),
            Box::new(|| write_velodyne(&self.path(VELODYNE, name, "bin"), &frame.scan.points)),
            Box::new(|| {
                let p = self.path(CALIB, name, "txt");
                std::fs::write(&p, frame.calib.to_kitti_object_string()).map_err(DatasetError::io(p))
            }),
            Box::new(|| {
                let p = self.path(VELODYNE_RING, name, "bin");
                std::fs::write(&p, &frame.scan.rings).map_err(DatasetError::io(p))
            }),
        ];
        if let Some(gt) = &frame.truth {
            jobs.push(Box::new(|| write_png16(&self.path(DISP_OCC, name, "png"), &gt.disparity)));
            jobs.push(Box::new(|| write_png16(&self.path(DEPTH, name, "png"), &gt.depth)));
            if gt.occlusion.is_some() {
                jobs.push(Box::new(|| write_png16(&self.path(DISP_NOC, name, "png"), &gt.disparity_noc())));
            }
        }
        // Two encoders at a time (the machines have 2 cores), the PNGs first: they dominate.
        let mut jobs = jobs.into_iter();
        std::thread::scope(|scope| {
            let mut results = Vec::new();
            while let Some(first) = jobs.next() {
                let second = jobs.next().map(|job| scope.spawn(job));
                results.push(first());
                if let Some(handle) = second {
                    results.push(handle.join().expect("a PNG encoder panicked"));
                }
            }
            results.into_iter().collect::<Result<Vec<()>, _>>().map(|_| ())
        })
    }

    /// Writes pre-computed guidance of one sparsity setting for frame `name` (to
    /// `sparse_<setting>/NAME.png`), so that tools outside Rust use the same sparsifier.
    pub fn write_sparse(
        &self,
        name: &str,
        setting: Sparsity,
        sparse: &SparseDisparity,
    ) -> Result<(), DatasetError> {
        let dir = self.root.join(setting.dir_name());
        std::fs::create_dir_all(&dir).map_err(DatasetError::io(&dir))?;
        write_png16(&dir.join(format!("{name}.png")), &sparse.to_dense())
    }
}

/// A KITTI-layout folder: the object benchmark's, or one written by [`KittiWriter`].
#[derive(Debug, Clone)]
pub struct KittiDataset {
    root: PathBuf,
    names: Vec<String>,
}

impl KittiDataset {
    /// Lists the frames (the `*.png` files of `image_2/`, sorted by name).
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, DatasetError> {
        let root = root.into();
        let dir = root.join(IMAGE_LEFT);
        let mut names = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(DatasetError::io(&dir))? {
            let path = entry.map_err(DatasetError::io(&dir))?.path();
            if path.extension().is_some_and(|e| e == "png") {
                if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                    names.push(stem.to_string());
                }
            }
        }
        names.sort();
        Ok(Self { root, names })
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Frame names, sorted.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True when there is no frame.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    fn path(&self, dir: &str, name: &str, ext: &str) -> PathBuf {
        self.root.join(dir).join(format!("{name}.{ext}"))
    }

    /// Loads frame `name`: both images and the calibration are required; a missing scan
    /// is an empty one; ground truth is loaded when present (disparity or depth, the other
    /// derived with `f·b`; occlusion from `disp_noc_0/`).
    pub fn load(&self, name: &str) -> Result<Frame, DatasetError> {
        let left_path = self.path(IMAGE_LEFT, name, "png");
        if !left_path.exists() {
            return Err(DatasetError::NoSuchFrame(name.to_string()));
        }
        let left = read_rgb(&left_path)?;
        let right_path = self.path(IMAGE_RIGHT, name, "png");
        let right = read_rgb(&right_path)?;
        if right.dimensions() != left.dimensions() {
            return Err(DatasetError::format(
                right_path,
                format!("{:?} differs from the left image", right.dimensions()),
            ));
        }
        let calib_path = self.path(CALIB, name, "txt");
        let calib = StereoCalibration::from_kitti_object_file(&calib_path)
            .map_err(|source| DatasetError::Calibration { path: calib_path, source })?;
        let scan = self.load_scan(name)?;
        let truth = self.load_truth(name, &calib, left.width(), left.height())?;
        Ok(Frame { name: name.to_string(), left, right, calib, scan, truth })
    }

    /// Pre-computed guidance of `setting` for frame `name`, if the dataset has it.
    pub fn load_sparse(
        &self,
        name: &str,
        setting: Sparsity,
    ) -> Result<Option<SparseDisparity>, DatasetError> {
        let path = self.root.join(setting.dir_name()).join(format!("{name}.png"));
        if !path.exists() {
            return Ok(None);
        }
        Ok(Some(SparseDisparity::from_dense(&read_png16(&path)?)))
    }

    /// Loads every frame in order.
    pub fn iter(&self) -> impl Iterator<Item = Result<Frame, DatasetError>> + '_ {
        self.names.iter().map(|n| self.load(n))
    }

    fn load_scan(&self, name: &str) -> Result<LidarScan, DatasetError> {
        let path = self.path(VELODYNE, name, "bin");
        if !path.exists() {
            return Ok(LidarScan::default());
        }
        let points = read_velodyne(&path)?;
        let ring_path = self.path(VELODYNE_RING, name, "bin");
        let rings = match std::fs::read(&ring_path) {
            Ok(r) if r.len() == points.len() => r,
            Ok(r) => {
                return Err(DatasetError::format(
                    ring_path,
                    format!("{} rings for {} points", r.len(), points.len()),
                ));
            }
            Err(_) => estimate_rings(&points),
        };
        Ok(LidarScan { points, rings })
    }

    fn load_truth(
        &self,
        name: &str,
        calib: &StereoCalibration,
        width: u32,
        height: u32,
    ) -> Result<Option<GroundTruth>, DatasetError> {
        let optional = |dir: &str| -> Result<Option<Raster<f32>>, DatasetError> {
            let p = self.path(dir, name, "png");
            if !p.exists() {
                return Ok(None);
            }
            let map = read_png16(&p)?;
            if (map.width(), map.height()) != (width, height) {
                return Err(DatasetError::format(
                    p,
                    format!("{}x{} differs from the image", map.width(), map.height()),
                ));
            }
            Ok(Some(map))
        };
        let fb = calib.focal_baseline() as f32;
        let invert = |m: &Raster<f32>| m.map(|x| if x > 0.0 { fb / x } else { 0.0 });
        let (disparity, depth) = match (optional(DISP_OCC)?, optional(DEPTH)?) {
            (None, None) => return Ok(None),
            (Some(d), Some(z)) => (d, z),
            (Some(d), None) => {
                let z = invert(&d);
                (d, z)
            }
            (None, Some(z)) => (invert(&z), z),
        };
        let occlusion = optional(DISP_NOC)?.map(|noc| {
            let flags = disparity
                .as_slice()
                .iter()
                .zip(noc.as_slice())
                .map(|(&d, &n)| (d > 0.0 && n <= 0.0) as u8)
                .collect();
            Raster::from_vec(width, height, flags).expect("sizes agree")
        });
        Ok(Some(GroundTruth { disparity, depth, occlusion }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn u16_encoding_is_kittis() {
        let m = Raster::from_vec(4, 1, vec![0.0, 1.0 / 512.0, 12.5, 300.0]).unwrap();
        assert_eq!(encode_u16(&m), vec![0, 1, 3200, 65535]);
        let back = decode_u16(4, 1, &encode_u16(&m)).unwrap();
        assert_eq!(back.get(2, 0), 12.5);
    }
}
