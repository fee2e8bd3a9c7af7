//! The LiDAR scan container shared by simulated and real (KITTI) data.

use graft_schemas::LidarPoint;
use std::f32::consts::{FRAC_PI_2, TAU};

/// A LiDAR scan in the LiDAR frame with the ring (laser) index of every point.
///
/// Rings count from the top: ring 0 has the highest elevation. Points are stored ring by
/// ring, each ring sweeping azimuth counter-clockwise from straight ahead, which is the order
/// of KITTI's `velodyne/*.bin` files (see [`estimate_rings`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LidarScan {
    /// The points in the LiDAR frame, metres, with their reflectance.
    pub points: Vec<LidarPoint>,
    /// `rings[i]` is the ring of `points[i]`.
    pub rings: Vec<u8>,
}

impl LidarScan {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the scan has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points whose ring is in `keep`.
    pub fn with_rings(&self, keep: &[u8]) -> LidarScan {
        let mut mask = [false; 256];
        for &r in keep {
            mask[r as usize] = true;
        }
        let (points, rings) = self
            .points
            .iter()
            .zip(&self.rings)
            .filter(|(_, &r)| mask[r as usize])
            .map(|(p, &r)| (*p, r))
            .unzip();
        LidarScan { points, rings }
    }

    /// Number of distinct rings (highest ring index + 1), 0 when empty.
    pub fn ring_count(&self) -> usize {
        self.rings.iter().max().map_or(0, |&r| r as usize + 1)
    }
}

/// Recovers ring indices of a scan stored in KITTI's order (ring by ring, azimuth increasing
/// from straight ahead): a new ring starts where the azimuth, taken in [0, 2π), falls back by
/// more than `π/2`. Works on KITTI's HDL-64E files (64 rings); rings without any return
/// cannot be seen and merge with the next one.
pub fn estimate_rings(points: &[LidarPoint]) -> Vec<u8> {
    let mut ring = 0u8;
    let mut prev = f32::NAN;
    points
        .iter()
        .map(|p| {
            let az = p.y.atan2(p.x).rem_euclid(TAU);
            if prev - az > FRAC_PI_2 {
                ring = ring.saturating_add(1);
            }
            prev = az;
            ring
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rings_are_recovered_from_kitti_order() {
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        for ring in 0..5u8 {
            for c in 0..100 {
                let az = 0.01 + c as f32 * 0.0628;
                if (ring == 2) && c > 50 {
                    continue; // a ring with no returns behind the car
                }
                pts.push(LidarPoint { x: az.cos(), y: az.sin(), z: 0.0, intensity: 0.0 });
                truth.push(ring);
            }
        }
        assert_eq!(estimate_rings(&pts), truth);
        let scan = LidarScan { points: pts, rings: truth };
        let sub = scan.with_rings(&[1, 3]);
        assert_eq!(sub.len(), 200);
        assert_eq!(scan.ring_count(), 5);
    }
}
