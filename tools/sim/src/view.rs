//! Projective views (the two cameras, and four virtual faces around the LiDAR) and the
//! screen-space tile bins that make ray casting cheap: each tile lists only the objects whose
//! projected bounding box covers it, nearest first.

use crate::geometry::{Shape, BOX_EDGES, V3};
use crate::texture::fast_floor;
use nalgebra::Matrix3x4;

/// Tiles are `TILE`×`TILE` pixels (a power of two: the lookup is a shift).
const TILE_SHIFT: u32 = 4;
const TILE: u32 = 1 << TILE_SHIFT;

/// Objects are clipped against this depth before projection.
const NEAR: f32 = 0.05;

/// A pinhole view given by a world → image projection `P` (3x4, third row = depth).
#[derive(Debug, Clone)]
pub(crate) struct View {
    rows: [[f32; 4]; 3],
    /// Camera centre in the world frame.
    pub origin: V3,
    /// `(u, v, 1)` → ray direction whose depth component is 1, so `t` along it is depth
    /// (rows of `M⁻¹`).
    ray: [[f32; 3]; 3],
    pub width: u32,
    pub height: u32,
}

impl View {
    /// The view of a world → pixel projection. The centre is the null space of `P`:
    /// `C = -M⁻¹ p₄` with `P = [M | p₄]`; a pixel's ray is `C + λ M⁻¹ (u, v, 1)`, and `λ` is
    /// the third row of `P` applied to the point, i.e. KITTI's depth.
    pub(crate) fn from_projection(p: &Matrix3x4<f64>, width: u32, height: u32) -> Option<Self> {
        let m = p.fixed_view::<3, 3>(0, 0).into_owned();
        let m_inv = m.try_inverse()?;
        let origin = -(m_inv * p.column(3));
        let mut rows = [[0f32; 4]; 3];
        for (r, row) in rows.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = p[(r, c)] as f32;
            }
        }
        Some(Self {
            rows,
            origin: V3::new(origin.x as f32, origin.y as f32, origin.z as f32),
            ray: std::array::from_fn(|r| std::array::from_fn(|c| m_inv[(r, c)] as f32)),
            width,
            height,
        })
    }

    /// Ray direction through sub-pixel `(u, v)` (pixel centres at integers), depth-normalised.
    #[inline]
    pub(crate) fn ray_dir(&self, u: f32, v: f32) -> V3 {
        let r = &self.ray;
        V3::new(
            r[0][0] * u + r[0][1] * v + r[0][2],
            r[1][0] * u + r[1][1] * v + r[1][2],
            r[2][0] * u + r[2][1] * v + r[2][2],
        )
    }

    /// Homogeneous image coordinates `(u·w, v·w, w)` of a world point.
    #[inline]
    pub(crate) fn project_h(&self, x: &V3) -> V3 {
        let r = &self.rows;
        V3::new(
            r[0][0] * x.x + r[0][1] * x.y + r[0][2] * x.z + r[0][3],
            r[1][0] * x.x + r[1][1] * x.y + r[1][2] * x.z + r[1][3],
            r[2][0] * x.x + r[2][1] * x.y + r[2][2] * x.z + r[2][3],
        )
    }

    /// Pixel bounding box `(u0, v0, u1, v1)` and nearest depth of a shape clipped to the near
    /// plane, or `None` when it lies behind the view or outside the image.
    fn footprint(&self, shape: &Shape) -> Option<([f32; 4], f32)> {
        let corners = shape.corners();
        let h: Vec<V3> = corners.iter().map(|c| self.project_h(c)).collect();
        let mut bbox = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
        let mut near = f32::INFINITY;
        let mut add = |p: V3| {
            let (u, v) = (p.x / p.z, p.y / p.z);
            bbox = [bbox[0].min(u), bbox[1].min(v), bbox[2].max(u), bbox[3].max(v)];
            near = near.min(p.z);
        };
        for p in &h {
            if p.z >= NEAR {
                add(*p);
            }
        }
        // Clipping the polytope adds the points where its edges cross the near plane.
        for &(a, b) in &BOX_EDGES {
            let (pa, pb) = (h[a], h[b]);
            if (pa.z < NEAR) != (pb.z < NEAR) {
                let s = (NEAR - pa.z) / (pb.z - pa.z);
                add(pa + (pb - pa) * s);
            }
        }
        if !near.is_finite() {
            return None;
        }
        let (w, ht) = (self.width as f32, self.height as f32);
        if bbox[2] < -1.0 || bbox[3] < -1.0 || bbox[0] > w || bbox[1] > ht {
            return None;
        }
        Some((bbox, near))
    }
}

/// Tile bins over a view: for each `tile`×`tile` block, the objects that may be hit there,
/// as `(object index, nearest possible depth)`, sorted by that depth so a ray can stop early.
#[derive(Debug, Clone)]
pub(crate) struct Bins {
    cols: u32,
    rows: u32,
    start: Vec<u32>,
    items: Vec<(u32, f32)>,
}

impl Bins {
    pub(crate) fn build<'a>(view: &View, shapes: impl Iterator<Item = &'a Shape>) -> Self {
        let tile = TILE;
        let cols = view.width.div_ceil(tile);
        let rows = view.height.div_ceil(tile);
        // (object, near, tile range) for every object in view.
        let spans: Vec<(u32, f32, [u32; 4])> = shapes
            .enumerate()
            .filter_map(|(i, s)| {
                let (b, near) = view.footprint(s)?;
                // One pixel of margin covers rounding of the projected corners.
                let clamp = |x: f32, n: u32| ((x / tile as f32).floor().max(0.0) as u32).min(n - 1);
                let span = [
                    clamp(b[0] - 1.0, cols),
                    clamp(b[1] - 1.0, rows),
                    clamp(b[2] + 1.0, cols),
                    clamp(b[3] + 1.0, rows),
                ];
                Some((i as u32, near, span))
            })
            .collect();
        let mut count = vec![0u32; (cols * rows) as usize + 1];
        for (_, _, s) in &spans {
            for ty in s[1]..=s[3] {
                for tx in s[0]..=s[2] {
                    count[(ty * cols + tx) as usize + 1] += 1;
                }
            }
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let start = count;
        let mut fill = start.clone();
        let mut items = vec![(0u32, 0f32); *start.last().unwrap_or(&0) as usize];
        for &(obj, near, s) in &spans {
            for ty in s[1]..=s[3] {
                for tx in s[0]..=s[2] {
                    let slot = &mut fill[(ty * cols + tx) as usize];
                    items[*slot as usize] = (obj, near);
                    *slot += 1;
                }
            }
        }
        for t in 0..(cols * rows) as usize {
            items[start[t] as usize..start[t + 1] as usize]
                .sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        }
        Self { cols, rows, start, items }
    }

    /// Candidates for a ray through sub-pixel `(u, v)` (clamped to the grid).
    #[inline]
    pub(crate) fn at(&self, u: f32, v: f32) -> &[(u32, f32)] {
        let clamp = |x: f32| fast_floor(x.clamp(0.0, 65_535.0)) as u32;
        self.at_pixel(clamp(u), clamp(v))
    }

    /// Candidates for a ray through pixel `(u, v)` (clamped to the grid).
    #[inline]
    pub(crate) fn at_pixel(&self, u: u32, v: u32) -> &[(u32, f32)] {
        let tx = (u >> TILE_SHIFT).min(self.cols - 1);
        let ty = (v >> TILE_SHIFT).min(self.rows - 1);
        let t = (ty * self.cols + tx) as usize;
        &self.items[self.start[t] as usize..self.start[t + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Obb;
    use graft_schemas::StereoCalibration;

    #[test]
    fn camera_view_matches_the_kitti_projection() {
        let calib = StereoCalibration::kitti_default();
        let view = View::from_projection(&calib.velo_to_left_image(), 1242, 375).unwrap();
        // The ray through a pixel, at depth λ, projects back to that pixel with depth λ.
        let x = view.origin + view.ray_dir(100.0, 300.0) * 12.5;
        let h = view.project_h(&x);
        assert!(
            (h.z - 12.5).abs() < 1e-3 && (h.x / h.z - 100.0).abs() < 1e-2 && (h.y / h.z - 300.0).abs() < 1e-2
        );
        // The left camera sits ~0.27 m ahead of the LiDAR, ~0.06 m left of camera 0, ~0.08 m lower.
        assert!(
            (view.origin.x - 0.27).abs() < 0.02 && (view.origin.z + 0.08).abs() < 0.02,
            "{:?}",
            view.origin
        );
        let right = View::from_projection(&calib.velo_to_right_image(), 1242, 375).unwrap();
        let baseline = (view.origin - right.origin).norm();
        assert!((baseline as f64 - calib.baseline_m()).abs() < 1e-3, "{baseline}");
        assert!(right.origin.y < view.origin.y, "the right camera is to the right (-y)");
    }

    #[test]
    fn bins_hold_objects_where_they_project() {
        let calib = StereoCalibration::kitti_default();
        let view = View::from_projection(&calib.velo_to_left_image(), 1242, 375).unwrap();
        let ahead = Shape::Box(Obb::upright(20.0, 0.0, -1.7, 0.0, 2.0, 2.0, 2.0));
        let behind = Shape::Box(Obb::upright(-20.0, 0.0, -1.7, 0.0, 2.0, 2.0, 2.0));
        // A wall alongside that passes beside and behind the camera.
        let wall = Shape::Box(Obb::upright(0.0, 4.0, -1.7, 0.0, 100.0, 0.3, 5.0));
        let bins = Bins::build(&view, [ahead, behind, wall].iter());
        let centre = view.project_h(&V3::new(20.0, 0.0, -0.7));
        let c = bins.at(centre.x / centre.z, centre.y / centre.z);
        assert!(c.iter().any(|&(i, near)| i == 0 && (near - 18.7).abs() < 0.1), "{c:?}");
        assert!(!bins.items.iter().any(|&(i, _)| i == 1));
        assert!(
            bins.at(1200.0, 180.0).iter().any(|&(i, _)| i == 2)
                || bins.at(5.0, 180.0).iter().any(|&(i, _)| i == 2)
        );
    }

    #[test]
    fn projection_keeps_the_nearest_point_per_pixel() {
        let calib = graft_schemas::StereoCalibration::kitti_default();
        // Two points on one ray of the left camera.
        let c = View::from_projection(&calib.velo_to_left_image(), 1242, 375).unwrap().origin;
        let at = |k: f32| {
            let p = c + (crate::geometry::V3::new(10.0, 0.0, 0.0) - c) * k;
            graft_schemas::LidarPoint { x: p.x, y: p.y, z: p.z, intensity: 0.5 }
        };
        let (near, far) = (at(1.0), at(2.0));
        let s = graft_dataset::project_scan(&[far, near], &calib, 1242, 375);
        assert_eq!(s.len(), 1);
        let (_, _, z) = calib.project_velo_to_left(nalgebra::Vector3::new(10.0, 0.0, 0.0)).unwrap();
        assert!((s.points[0].disparity as f64 - calib.focal_baseline() / z).abs() < 1e-3);
    }
}
