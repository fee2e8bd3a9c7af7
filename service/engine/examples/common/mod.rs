//! Shared by the pre-fill examples: the KITTI sample, a seeded RNG, a synthetic scene.

#![allow(dead_code)] // each example uses part of it

use graft_schemas::{LidarPoint, StereoCalibration};
use std::path::{Path, PathBuf};

/// SplitMix64: small, seeded, good enough to sample points.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// `k` distinct indices of `0..n` (partial Fisher-Yates), in random order.
    pub fn choose(&mut self, n: usize, k: usize) -> Vec<usize> {
        let mut all: Vec<usize> = (0..n).collect();
        let k = k.min(n);
        for i in 0..k {
            let j = i + self.below(n - i);
            all.swap(i, j);
        }
        all.truncate(k);
        all
    }
}

/// A KITTI object frame: calibration, scan and image size.
pub struct KittiFrame {
    pub calib: StereoCalibration,
    pub scan: Vec<LidarPoint>,
    pub width: usize,
    pub height: usize,
}

/// `GRAFT_KITTI_SAMPLE`, else `../shared/data/kitti-object-sample` from the repository root.
pub fn kitti_dir() -> PathBuf {
    std::env::var_os("GRAFT_KITTI_SAMPLE").map(PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitti-object-sample")
    })
}

/// Loads frame `frame` (e.g. "000001") of the KITTI sample, if present.
pub fn load_kitti(frame: &str) -> Option<KittiFrame> {
    let dir = kitti_dir();
    let bytes = std::fs::read(dir.join(format!("velodyne/{frame}.bin"))).ok()?;
    let calib = StereoCalibration::from_kitti_object_file(dir.join(format!("calib/{frame}.txt"))).ok()?;
    let (width, height) = image::image_dimensions(dir.join(format!("image_2/{frame}.png"))).ok()?;
    let scan = bytes
        .chunks_exact(16)
        .map(|p| {
            let f = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
            LidarPoint { x: f(0), y: f(4), z: f(8), intensity: f(12) }
        })
        .collect();
    Some(KittiFrame { calib, scan, width: width as usize, height: height as usize })
}

/// A dense synthetic depth map (metres) at KITTI size: a ground plane seen from 1.65 m
/// receding to the horizon, a wall at 40 m above it, and a few boxes in front.
pub fn synthetic_depth(width: usize, height: usize, focal: f64) -> Vec<f32> {
    let horizon = 0.46 * height as f64;
    let mut depth = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let below = y as f64 + 0.5 - horizon;
            let ground = if below > 0.0 { (1.65 * focal / below).min(40.0) } else { 40.0 };
            depth[y * width + x] = ground as f32;
        }
    }
    // (x0, x1, y0, y1, depth): boxes standing on the ground, nearer last.
    let boxes =
        [(0.05, 0.22, 0.30, 0.62, 18.0), (0.55, 0.68, 0.25, 0.70, 12.0), (0.30, 0.40, 0.40, 0.80, 7.0)];
    for (x0, x1, y0, y1, d) in boxes {
        for y in (y0 * height as f64) as usize..(y1 * height as f64) as usize {
            for x in (x0 * width as f64) as usize..(x1 * width as f64) as usize {
                let v = &mut depth[y * width + x];
                *v = v.min(d);
            }
        }
    }
    depth
}

/// Median of `values` (sorted in place).
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// CPU time this thread has run, from `/proc/thread-self/schedstat` (Linux): unlike wall
/// time it leaves out the time the thread waited for a core on a busy machine.
pub fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Runs `f` `runs` times after 3 warm-up calls: (wall ms, thread-CPU ms) per run, each
/// sorted ascending (CPU is empty where the kernel does not report it).
pub fn time_runs(runs: usize, mut f: impl FnMut()) -> (Vec<f64>, Vec<f64>) {
    for _ in 0..3 {
        f();
    }
    let (mut wall, mut cpu) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    for _ in 0..runs {
        let c0 = thread_cpu_ns();
        let t0 = std::time::Instant::now();
        f();
        wall.push(t0.elapsed().as_secs_f64() * 1e3);
        if let (Some(c0), Some(c1)) = (c0, thread_cpu_ns()) {
            cpu.push((c1 - c0) as f64 / 1e6);
        }
    }
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    (wall, cpu)
}

/// The value at quantile `q` of ascending `sorted`.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}
