//! Scene primitives and their ray intersections. Everything is in the world frame, which is
//! the LiDAR frame (x forward, y left, z up, metres), so scans need no transform.

use std::ops::{Add, AddAssign, Div, Index, Mul, Neg, Sub};

/// A 3-vector of `f32`. A plain struct rather than nalgebra's generic one: the ray caster
/// runs in debug-built tests too, where nalgebra's layers of generics cost ~10x.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl V3 {
    #[inline]
    pub(crate) const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }
    #[inline]
    pub(crate) const fn zeros() -> Self {
        Self::new(0.0, 0.0, 0.0)
    }
    #[inline]
    pub(crate) const fn repeat(v: f32) -> Self {
        Self::new(v, v, v)
    }
    #[cfg(test)]
    pub(crate) const fn x() -> Self {
        Self::new(1.0, 0.0, 0.0)
    }
    #[cfg(test)]
    pub(crate) const fn y() -> Self {
        Self::new(0.0, 1.0, 0.0)
    }
    #[inline]
    pub(crate) const fn z() -> Self {
        Self::new(0.0, 0.0, 1.0)
    }
    #[inline]
    pub(crate) fn dot(&self, o: &V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub(crate) fn cross(&self, o: &V3) -> V3 {
        V3::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    #[inline]
    pub(crate) fn norm_squared(&self) -> f32 {
        self.dot(self)
    }
    #[inline]
    pub(crate) fn norm(&self) -> f32 {
        self.norm_squared().sqrt()
    }
    #[inline]
    pub(crate) fn normalize(&self) -> V3 {
        *self / self.norm()
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl AddAssign for V3 {
    #[inline]
    fn add_assign(&mut self, o: V3) {
        *self = *self + o;
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Sub for &V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: &V3) -> V3 {
        *self - *o
    }
}
impl Sub<V3> for &V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        *self - o
    }
}
impl Add<V3> for &V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        *self + o
    }
}
impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, k: f32) -> V3 {
        V3::new(self.x * k, self.y * k, self.z * k)
    }
}
impl Mul<f32> for &V3 {
    type Output = V3;
    #[inline]
    fn mul(self, k: f32) -> V3 {
        *self * k
    }
}
impl Div<f32> for V3 {
    type Output = V3;
    #[inline]
    fn div(self, k: f32) -> V3 {
        self * (1.0 / k)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}
impl Index<usize> for V3 {
    type Output = f32;
    #[inline]
    fn index(&self, i: usize) -> &f32 {
        match i {
            0 => &self.x,
            1 => &self.y,
            _ => &self.z,
        }
    }
}

/// Rays closer than this to their origin do not hit (avoids self-intersection).
pub(crate) const T_EPS: f32 = 1e-3;

/// An oriented box: `center + Σ s_i · half_i · axes_i` for `s_i ∈ [-1, 1]`. For boxes that
/// stand upright, `axes[2]` is up and texture `v` runs along it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Obb {
    pub center: V3,
    pub axes: [V3; 3],
    pub half: V3,
}

/// A vertical capped cylinder standing on `base` (bottom centre).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cylinder {
    pub base: V3,
    pub radius: f32,
    pub height: f32,
}

/// A sphere (tree crowns, bushes, hills when sunk into the ground).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sphere {
    pub center: V3,
    pub radius: f32,
}

#[derive(Debug, Clone, Copy)]
pub(crate) enum Shape {
    Box(Obb),
    Cylinder(Cylinder),
    Sphere(Sphere),
}

/// Where a ray met a surface: outward unit normal and surface coordinates in metres.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Surface {
    pub normal: V3,
    pub uv: [f32; 2],
}

impl Obb {
    /// An upright box: footprint centre `(x, y)`, bottom at `z0`, `length` along the heading
    /// `yaw` (radians from +x), `width` across it, `height` up.
    pub(crate) fn upright(x: f32, y: f32, z0: f32, yaw: f32, length: f32, width: f32, height: f32) -> Self {
        let (s, c) = yaw.sin_cos();
        Self {
            center: V3::new(x, y, z0 + 0.5 * height),
            axes: [V3::new(c, s, 0.0), V3::new(-s, c, 0.0), V3::z()],
            half: V3::new(0.5 * length, 0.5 * width, 0.5 * height),
        }
    }

    /// This box rotated about its own first axis (roll, for banked panels) then its second
    /// (pitch, for ramps and tilted boards) by the given angles.
    pub(crate) fn tilted(mut self, roll: f32, pitch: f32) -> Self {
        let rotate = |v: V3, axis: V3, angle: f32| -> V3 {
            let (s, c) = angle.sin_cos();
            v * c + axis.cross(&v) * s + axis * axis.dot(&v) * (1.0 - c)
        };
        let a0 = self.axes[0];
        self.axes[1] = rotate(self.axes[1], a0, roll);
        self.axes[2] = rotate(self.axes[2], a0, roll);
        let a1 = self.axes[1];
        self.axes[0] = rotate(self.axes[0], a1, pitch);
        self.axes[2] = rotate(self.axes[2], a1, pitch);
        self
    }

    /// Entry distance, or `None`: the slab test, branch-free over the three axes (this is
    /// the hottest function of the ray caster). The face is found later, for the nearest
    /// hit only.
    #[inline]
    fn hit(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, u8)> {
        let p = o - self.center;
        let [a0, a1, a2] = &self.axes;
        let (po, dd) = ([p.dot(a0), p.dot(a1), p.dot(a2)], [d.dot(a0), d.dot(a1), d.dot(a2)]);
        let mut t_near = T_EPS;
        let mut t_far = t_max;
        for i in 0..3 {
            // 1/0 = ±inf keeps the slab test right for rays parallel to a face.
            let inv = 1.0 / dd[i];
            let t1 = (-self.half[i] - po[i]) * inv;
            let t2 = (self.half[i] - po[i]) * inv;
            let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            t_near = if lo > t_near { lo } else { t_near };
            t_far = if hi < t_far { hi } else { t_far };
        }
        // Rays starting inside (t_near clamped at T_EPS while the entry is behind) miss.
        (t_near <= t_far && t_near > T_EPS).then_some((t_near, 0))
    }

    fn surface(&self, point: &V3) -> Surface {
        let p = point - self.center;
        let l = [p.dot(&self.axes[0]), p.dot(&self.axes[1]), p.dot(&self.axes[2])];
        // The face hit is the one the point is (relatively) closest to: compare
        // |l_i| / half_i without dividing.
        let (h, a) = (&self.half, [l[0].abs(), l[1].abs(), l[2].abs()]);
        let rel = [a[0] * h[1] * h[2], a[1] * h[0] * h[2], a[2] * h[0] * h[1]];
        let axis = if rel[0] >= rel[1] && rel[0] >= rel[2] {
            0
        } else if rel[1] >= rel[2] {
            1
        } else {
            2
        };
        let sign = if l[axis] < 0.0 { -1.0 } else { 1.0 };
        // Vertical faces map (horizontal, up); the top maps the footprint.
        let uv = match axis {
            0 => [l[1] + self.half[1], l[2] + self.half[2]],
            1 => [l[0] + self.half[0], l[2] + self.half[2]],
            _ => [l[0] + self.half[0], l[1] + self.half[1]],
        };
        Surface { normal: self.axes[axis] * sign, uv }
    }

    fn corners(&self) -> [V3; 8] {
        let mut out = [V3::zeros(); 8];
        for (k, c) in out.iter_mut().enumerate() {
            let s = |bit: usize| if k & (1 << bit) != 0 { 1.0 } else { -1.0 };
            *c = self.center
                + self.axes[0] * (s(0) * self.half[0])
                + self.axes[1] * (s(1) * self.half[1])
                + self.axes[2] * (s(2) * self.half[2]);
        }
        out
    }
}

impl Cylinder {
    #[inline]
    fn hit(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, u8)> {
        let p = o - self.base;
        let a = d.x * d.x + d.y * d.y;
        let mut best: Option<(f32, u8)> = None;
        if a > 1e-12 {
            let b = p.x * d.x + p.y * d.y;
            let c = p.x * p.x + p.y * p.y - self.radius * self.radius;
            let disc = b * b - a * c;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            let z = p.z + t * d.z;
            if t > T_EPS && t < t_max && (0.0..=self.height).contains(&z) {
                best = Some((t, 0));
            }
        }
        if best.is_none() && d.z.abs() > 1e-12 {
            let t = (self.height - p.z) / d.z;
            if t > T_EPS && t < t_max {
                let (x, y) = (p.x + t * d.x, p.y + t * d.y);
                if x * x + y * y <= self.radius * self.radius {
                    best = Some((t, 1));
                }
            }
        }
        best
    }

    fn surface(&self, point: &V3, face: u8) -> Surface {
        let p = point - self.base;
        if face == 1 {
            return Surface { normal: V3::z(), uv: [p.x, p.y] };
        }
        let n = V3::new(p.x, p.y, 0.0) / self.radius;
        Surface { normal: n, uv: [p.y.atan2(p.x) * self.radius, p.z] }
    }

    fn corners(&self) -> [V3; 8] {
        aabb_corners(
            self.base - V3::new(self.radius, self.radius, 0.0),
            self.base + V3::new(self.radius, self.radius, self.height),
        )
    }
}

impl Sphere {
    #[inline]
    fn hit(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, u8)> {
        let p = o - self.center;
        let a = d.norm_squared();
        let b = p.dot(d);
        let c = p.norm_squared() - self.radius * self.radius;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        (t > T_EPS && t < t_max).then_some((t, 0))
    }

    fn surface(&self, point: &V3) -> Surface {
        let p = point - self.center;
        let n = p / self.radius;
        Surface { normal: n, uv: [p.y.atan2(p.x) * self.radius, p.z] }
    }

    fn corners(&self) -> [V3; 8] {
        let r = V3::repeat(self.radius);
        aabb_corners(self.center - r, self.center + r)
    }
}

fn aabb_corners(lo: V3, hi: V3) -> [V3; 8] {
    let mut out = [V3::zeros(); 8];
    for (k, c) in out.iter_mut().enumerate() {
        *c = V3::new(
            if k & 1 != 0 { hi.x } else { lo.x },
            if k & 2 != 0 { hi.y } else { lo.y },
            if k & 4 != 0 { hi.z } else { lo.z },
        );
    }
    out
}

/// The 12 edges of a box given by [`Shape::corners`] (corner index bits = axes).
pub(crate) const BOX_EDGES: [(usize, usize); 12] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];

impl Shape {
    /// Nearest hit in `(T_EPS, t_max)`: distance along `d` (in units of `d`) and a face tag
    /// for [`Shape::surface`] (cylinders: side or top; boxes find their face from the point).
    #[inline]
    pub(crate) fn hit(&self, o: &V3, d: &V3, t_max: f32) -> Option<(f32, u8)> {
        match self {
            Shape::Box(b) => b.hit(o, d, t_max),
            Shape::Cylinder(c) => c.hit(o, d, t_max),
            Shape::Sphere(s) => s.hit(o, d, t_max),
        }
    }

    /// Normal and surface coordinates at a point found by [`Shape::hit`].
    pub(crate) fn surface(&self, point: &V3, face: u8) -> Surface {
        match self {
            Shape::Box(b) => b.surface(point),
            Shape::Cylinder(c) => c.surface(point, face),
            Shape::Sphere(s) => s.surface(point),
        }
    }

    /// Eight corners of a box enclosing the shape (corner index bits select the extremes).
    pub(crate) fn corners(&self) -> [V3; 8] {
        match self {
            Shape::Box(b) => b.corners(),
            Shape::Cylinder(c) => c.corners(),
            Shape::Sphere(s) => s.corners(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_gives_entry_face_and_normal() {
        let b = Shape::Box(Obb::upright(10.0, 0.0, 0.0, 0.0, 2.0, 2.0, 2.0));
        let o = V3::new(0.0, 0.0, 1.0);
        let d = V3::new(1.0, 0.0, 0.0);
        let (t, face) = b.hit(&o, &d, 100.0).unwrap();
        assert!((t - 9.0).abs() < 1e-5);
        let s = b.surface(&(o + d * t), face);
        assert!((s.normal - V3::new(-1.0, 0.0, 0.0)).norm() < 1e-5);
        assert!(b.hit(&o, &V3::new(0.0, 1.0, 0.0), 100.0).is_none());
        assert!(b.hit(&o, &d, 8.0).is_none(), "beyond t_max");
    }

    #[test]
    fn rotated_box_and_tilt_keep_axes_orthonormal() {
        let b = Obb::upright(0.0, 0.0, 0.0, 0.7, 3.0, 1.0, 0.1).tilted(0.2, 0.4);
        for i in 0..3 {
            assert!((b.axes[i].norm() - 1.0).abs() < 1e-5);
            assert!(b.axes[i].dot(&b.axes[(i + 1) % 3]).abs() < 1e-5);
        }
    }

    #[test]
    fn cylinder_side_and_top() {
        let c = Shape::Cylinder(Cylinder { base: V3::new(5.0, 0.0, 0.0), radius: 0.5, height: 3.0 });
        let (t, f) = c.hit(&V3::new(0.0, 0.0, 1.0), &V3::x(), 100.0).unwrap();
        assert!((t - 4.5).abs() < 1e-5 && f == 0);
        let (t, f) = c.hit(&V3::new(5.0, 0.0, 10.0), &-V3::z(), 100.0).unwrap();
        assert!((t - 7.0).abs() < 1e-5 && f == 1);
    }

    #[test]
    fn sphere_hit() {
        let s = Shape::Sphere(Sphere { center: V3::new(0.0, 10.0, 0.0), radius: 2.0 });
        let (t, _) = s.hit(&V3::zeros(), &V3::y(), 100.0).unwrap();
        assert!((t - 8.0).abs() < 1e-5);
    }
}
