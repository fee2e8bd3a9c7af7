//! The spinning LiDAR: an HDL-64E-like model cast against the same scene as the cameras
//! (its scans are `graft_dataset::LidarScan`s).

use crate::config::LidarConfig;
use crate::geometry::V3;
use crate::render::Tracer;
use crate::view::{Bins, View};
use graft_dataset::rng::{fast_normal, hash3, mix64, unit};
use graft_dataset::LidarScan;
use graft_schemas::LidarPoint;
use nalgebra::Matrix3x4;
use rayon::prelude::*;
use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, TAU};

/// Four virtual pinhole faces around the LiDAR (ahead, left, behind, right), each covering
/// ±45° of azimuth, so the camera's tile binning also serves the LiDAR's rays.
pub(crate) fn lidar_faces() -> [View; 4] {
    const SIZE: u32 = 512;
    let (f, c) = (SIZE as f64 / 2.0, SIZE as f64 / 2.0 - 0.5);
    std::array::from_fn(|k| {
        let a = k as f64 * std::f64::consts::FRAC_PI_2;
        let (s, co) = a.sin_cos();
        // Rows: right, down, forward (camera axes) in LiDAR coordinates.
        let r = [[s, -co, 0.0], [0.0, 0.0, -1.0], [co, s, 0.0]];
        let k_row = |i: usize, j: usize| match i {
            0 => f * r[0][j] + c * r[2][j],
            1 => f * r[1][j] + c * r[2][j],
            _ => r[2][j],
        };
        let p = Matrix3x4::from_fn(|i, j| if j < 3 { k_row(i, j) } else { 0.0 });
        View::from_projection(&p, SIZE, SIZE).expect("face projections are invertible")
    })
}

/// Casts one revolution. Rings are independent, so they run in parallel and are
/// concatenated in ring order: deterministic whatever the thread count.
pub(crate) fn scan(
    tracer: &Tracer,
    faces: &[View; 4],
    bins: &[Bins; 4],
    config: &LidarConfig,
    seed: u64,
) -> LidarScan {
    let columns = config.columns;
    let azimuths: Vec<(f32, f32, f32)> = (0..columns)
        .map(|col| {
            let az = col as f32 * TAU / columns as f32;
            let (s, c) = az.sin_cos();
            (az, s, c)
        })
        .collect();
    let per_ring: Vec<(Vec<LidarPoint>, u8)> = config
        .elevations_deg
        .par_iter()
        .enumerate()
        .map(|(ring, &elev)| {
            let (se, ce) = elev.to_radians().sin_cos();
            let mut points = Vec::with_capacity(columns as usize);
            let mut hint = None;
            for (col, &(az, sa, ca)) in azimuths.iter().enumerate() {
                let dir = V3::new(ce * ca, ce * sa, se);
                let face = (((az + FRAC_PI_4) / FRAC_PI_2) as usize) % 4;
                let h = faces[face].project_h(&dir);
                let candidates = bins[face].at(h.x / h.z, h.y / h.z);
                let Some((hit, object)) =
                    tracer.lidar_hit(&V3::zeros(), &dir, candidates, config.max_range_m, hint)
                else {
                    hint = None;
                    continue;
                };
                hint = object;
                if hit.range < config.min_range_m {
                    continue;
                }
                let hsh = hash3(seed, ring as u64, col as u64);
                // Weak returns vanish: grazing incidence, dark or glassy surfaces far away.
                let graze = smoothstep(0.0, config.grazing_cos, hit.cos_incidence);
                let signal = hit.reflectance * hit.cos_incidence / (hit.range / 40.0).powi(2).max(1.0);
                let keep =
                    (1.0 - config.dropout) * (1.0 - hit.loss) * graze * smoothstep(0.002, 0.01, signal);
                if unit(hsh) >= keep {
                    continue;
                }
                let range = hit.range + config.range_noise_m * fast_normal(mix64(hsh ^ 1));
                let p = dir * range;
                let intensity =
                    hit.reflectance * (0.3 + 0.7 * hit.cos_incidence) + 0.02 * fast_normal(mix64(hsh ^ 2));
                // KITTI stores reflectance in steps of 0.01, at most 0.99.
                let intensity = (intensity.clamp(0.0, 0.99) * 100.0).round() / 100.0;
                points.push(LidarPoint { x: p.x, y: p.y, z: p.z, intensity });
            }
            (points, ring as u8)
        })
        .collect();
    let mut out = LidarScan::default();
    for (points, ring) in per_ring {
        out.rings.extend(std::iter::repeat_n(ring, points.len()));
        out.points.extend(points);
    }
    out
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hdl64e_geometry() {
        let c = LidarConfig::hdl64e();
        assert_eq!(c.elevations_deg.len(), 64);
        assert!((c.elevations_deg[0] - 2.0).abs() < 1e-5 && (c.elevations_deg[63] + 24.8).abs() < 1e-4);
        assert!(c.elevations_deg.windows(2).all(|w| w[0] > w[1]));
        let step = 360.0 / c.columns as f32;
        assert!((0.08..=0.17).contains(&step) || (step - 0.1728).abs() < 1e-3, "{step}");
        assert_eq!(c.nearest_ring(-24.3), 62);
        assert_eq!(c.nearest_ring(5.0), 0);
        assert!(c.validate().is_ok());
    }

    #[test]
    fn faces_cover_their_quadrants() {
        let faces = lidar_faces();
        for (k, f) in faces.iter().enumerate() {
            let a = k as f32 * FRAC_PI_2;
            let h = f.project_h(&V3::new(a.cos(), a.sin(), 0.0));
            assert!(h.z > 0.99 && (h.x / h.z - 255.5).abs() < 1e-3 && (h.y / h.z - 255.5).abs() < 1e-3);
            // 44° to the left of the face's axis is still inside, at -25° elevation.
            let (b, e) = (a + 0.77, -0.436f32);
            let h = f.project_h(&V3::new(e.cos() * b.cos(), e.cos() * b.sin(), e.sin()));
            let (u, v) = (h.x / h.z, h.y / h.z);
            assert!((0.0..512.0).contains(&u) && (0.0..512.0).contains(&v), "face {k}: {u} {v}");
        }
    }
}
