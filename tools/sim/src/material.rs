//! Surface appearance: a textured albedo (two colours blended by a bank texture, modulated by
//! a detail layer), LiDAR reflectance, and the road surface with its markings.

use crate::texture::{bank, fast_log2, Tex, TEX_SIZE};
use graft_dataset::rng::Rng;

pub(crate) type Rgb = [f32; 3];

/// The detail layer fades out over the mip level before this one (16 texels per pixel):
/// beyond, its mips are nearly flat and the fetch is saved.
const DETAIL_FADE_END: f32 = 4.0;

/// How a surface looks to the cameras and to the LiDAR.
#[derive(Debug, Clone)]
pub(crate) struct Material {
    pub tex: Tex,
    /// Texels per metre of the base texture, and its log2.
    pub density: f32,
    pub log2_density: f32,
    pub offset: [f32; 2],
    /// (cos, sin) of the texture rotation.
    pub rot: [f32; 2],
    pub dark: Rgb,
    pub light: Rgb,
    pub detail: Tex,
    pub detail_density: f32,
    pub log2_detail_density: f32,
    /// Relative amplitude of the detail layer.
    pub detail_amp: f32,
    /// LiDAR reflectance in [0, 1].
    pub reflectance: f32,
    /// Extra probability that a LiDAR ray returns nothing (glass, dark rubber).
    pub lidar_loss: f32,
}

impl Material {
    /// A material whose base texture repeats every `tile_m` metres.
    pub(crate) fn new(tex: Tex, tile_m: f32, dark: Rgb, light: Rgb) -> Self {
        Self {
            tex,
            density: TEX_SIZE as f32 / tile_m,
            log2_density: (TEX_SIZE as f32 / tile_m).log2(),
            offset: [0.0, 0.0],
            rot: [1.0, 0.0],
            dark,
            light,
            detail: Tex::Grain,
            detail_density: TEX_SIZE as f32 / 0.5,
            log2_detail_density: (TEX_SIZE as f32 / 0.5).log2(),
            detail_amp: 0.1,
            reflectance: 0.3,
            lidar_loss: 0.0,
        }
    }

    pub(crate) fn detail(mut self, tex: Tex, tile_m: f32, amp: f32) -> Self {
        self.detail = tex;
        self.detail_density = TEX_SIZE as f32 / tile_m;
        self.log2_detail_density = self.detail_density.log2();
        self.detail_amp = amp;
        self
    }

    pub(crate) fn lidar(mut self, reflectance: f32, loss: f32) -> Self {
        self.reflectance = reflectance;
        self.lidar_loss = loss;
        self
    }

    pub(crate) fn rotated(mut self, angle: f32) -> Self {
        let (s, c) = angle.sin_cos();
        self.rot = [c, s];
        self
    }

    /// Random texture offset so that neighbours sharing a texture do not line up.
    pub(crate) fn jitter(mut self, rng: &mut Rng) -> Self {
        self.offset = [rng.range(0.0, TEX_SIZE as f32), rng.range(0.0, TEX_SIZE as f32)];
        self
    }

    /// Albedo at surface coordinates `uv` (metres) seen with a pixel footprint of
    /// `footprint` metres (selects the mip level, so far textures do not alias).
    #[inline]
    pub(crate) fn albedo(&self, uv: [f32; 2], footprint: f32) -> Rgb {
        let b = bank();
        let (u, v) = (uv[0] * self.rot[0] - uv[1] * self.rot[1], uv[0] * self.rot[1] + uv[1] * self.rot[0]);
        let log2_footprint = fast_log2(footprint);
        let lod = log2_footprint + self.log2_density;
        let t = b[self.tex as usize].sample(
            u * self.density + self.offset[0],
            v * self.density + self.offset[1],
            lod,
        );
        let mut k = 1.0;
        let dl = log2_footprint + self.log2_detail_density;
        // Far away the detail layer's mips are flat anyway: fade it out and save the fetch.
        let fade = (DETAIL_FADE_END - dl).clamp(0.0, 1.0);
        if self.detail_amp * fade > 0.01 {
            let dt = &b[self.detail as usize];
            let d = dt.sample_nearest_level(
                u * self.detail_density + self.offset[1],
                v * self.detail_density,
                dl,
            );
            k += fade * self.detail_amp * 2.0 * (d - dt.mean());
        }
        let mix = |i: usize| ((self.dark[i] + (self.light[i] - self.dark[i]) * t) * k).clamp(0.0, 1.0);
        [mix(0), mix(1), mix(2)]
    }

    /// Mean albedo (for the LiDAR, which does not resolve texture).
    pub(crate) fn mean_albedo(&self) -> f32 {
        let t = bank()[self.tex as usize].mean();
        (0..3).map(|i| self.dark[i] + (self.light[i] - self.dark[i]) * t).sum::<f32>() / 3.0
    }
}

/// `x` modulo `period` in [0, period) (`rem_euclid` calls libm's fmodf).
#[inline]
fn wrap(x: f32, period: f32) -> f32 {
    x - period * crate::texture::fast_floor(x / period) as f32
}

/// Fraction of a `footprint`-wide window around `x` covered by `[lo, hi]`: a box-filtered
/// edge, so paint lines fade instead of aliasing far away.
#[inline]
fn coverage(x: f32, lo: f32, hi: f32, footprint: f32) -> f32 {
    let (a, b) = (x - 0.5 * footprint, x + 0.5 * footprint);
    ((b.min(hi) - a.max(lo)).max(0.0) / footprint).min(1.0)
}

/// The ground: a straight road (possibly at an angle to the car) with lanes, markings,
/// sidewalks and verges, on the plane `z = ground_z`.
#[derive(Debug, Clone)]
pub(crate) struct Road {
    /// Heading of the road in the world frame, as (cos, sin).
    pub dir: [f32; 2],
    /// Lateral position of the ego car in road coordinates (l = 0 is the road's centre).
    pub ego_l: f32,
    pub half_width: f32,
    pub lane_width: f32,
    pub lanes: u32,
    pub sidewalk: f32,
    pub line_width: f32,
    pub dash: f32,
    pub dash_period: f32,
    pub dash_phase: f32,
    /// Solid (double) centre line instead of a dashed one.
    pub solid_centre: bool,
    pub crosswalk: Option<f32>,
    pub stop_line: Option<f32>,
    pub paint: Rgb,
    pub asphalt: Material,
    pub curbside: Material,
    pub verge: Material,
}

impl Road {
    /// World (x, y) → road (s along, l to the left).
    #[inline]
    pub(crate) fn to_road(&self, x: f32, y: f32) -> (f32, f32) {
        let [c, s] = self.dir;
        (c * x + s * y, -s * x + c * y + self.ego_l)
    }

    /// Road (s, l) → world (x, y).
    pub(crate) fn to_world(&self, s_: f32, l: f32) -> (f32, f32) {
        let [c, s] = self.dir;
        let l = l - self.ego_l;
        (c * s_ - s * l, s * s_ + c * l)
    }

    /// Heading of the road (radians from +x).
    pub(crate) fn heading(&self) -> f32 {
        self.dir[1].atan2(self.dir[0])
    }

    /// Albedo and LiDAR reflectance of the ground at world `(x, y)`.
    #[inline]
    pub(crate) fn albedo(&self, x: f32, y: f32, footprint: f32) -> (Rgb, f32) {
        let (s, l) = self.to_road(x, y);
        let uv = [s, l];
        match self.zone(l) {
            Zone::Verge => (self.verge.albedo(uv, footprint), self.verge.reflectance),
            Zone::Curbside => (self.curbside.albedo(uv, footprint), self.curbside.reflectance),
            Zone::Road => {
                let base = self.asphalt.albedo(uv, footprint);
                let paint = self.paint(s, l, footprint);
                if paint <= 0.0 {
                    return (base, self.asphalt.reflectance);
                }
                // Worn paint: the asphalt grain shows through.
                let wear = 0.75 + 0.25 * base[1] / (self.asphalt.light[1] + 1e-3);
                let mut out = [0.0; 3];
                for i in 0..3 {
                    out[i] = base[i] + (self.paint[i] * wear - base[i]) * paint;
                }
                (out, self.paint_reflectance(paint))
            }
        }
    }

    /// LiDAR reflectance of the ground at world `(x, y)` (no texture: the LiDAR does not
    /// resolve it, and this runs for most beams).
    #[inline]
    pub(crate) fn reflectance(&self, x: f32, y: f32) -> f32 {
        let (s, l) = self.to_road(x, y);
        match self.zone(l) {
            Zone::Verge => self.verge.reflectance,
            Zone::Curbside => self.curbside.reflectance,
            Zone::Road => self.paint_reflectance(self.paint(s, l, 0.05)),
        }
    }

    fn paint_reflectance(&self, paint: f32) -> f32 {
        self.asphalt.reflectance + (0.7 - self.asphalt.reflectance) * paint
    }

    fn zone(&self, l: f32) -> Zone {
        let al = l.abs();
        if al > self.half_width + self.sidewalk {
            Zone::Verge
        } else if al > self.half_width {
            Zone::Curbside
        } else {
            Zone::Road
        }
    }

    /// Paint coverage in [0, 1] at road coordinates (s, l) over a `footprint`-wide pixel.
    #[inline]
    fn paint(&self, s: f32, l: f32, footprint: f32) -> f32 {
        let al = l.abs();
        let fp = footprint.max(1e-4);
        let lw = 0.5 * self.line_width;
        // Solid edge lines.
        let edge = self.half_width - 0.3;
        let mut paint = coverage(al, edge - lw, edge + lw, fp);
        // Lane boundaries: dashed, except a solid double centre line on two-way roads.
        let dashed = coverage(wrap(s + self.dash_phase, self.dash_period), 0.0, self.dash, fp);
        for k in 1..self.lanes {
            let lk = -self.half_width + k as f32 * self.lane_width;
            let centre = k * 2 == self.lanes;
            let p = if centre && self.solid_centre {
                coverage(l, lk - 0.2 - lw, lk - 0.2 + lw, fp).max(coverage(
                    l,
                    lk + 0.2 - lw,
                    lk + 0.2 + lw,
                    fp,
                ))
            } else {
                coverage(l, lk - lw, lk + lw, fp) * dashed
            };
            paint = paint.max(p);
        }
        // Zebra stripes run along the road, so they repeat across the image: hard for stereo.
        if let Some(s0) = self.crosswalk {
            if (s0..s0 + 4.0).contains(&s) {
                let phase = wrap(l + self.half_width, 1.0);
                paint = paint.max(coverage(phase, 0.0, 0.5, fp));
            }
        }
        if let Some(s0) = self.stop_line {
            if l < 0.0 {
                paint = paint.max(coverage(s, s0, s0 + 0.4, fp));
            }
        }
        paint
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Zone {
    Road,
    Curbside,
    Verge,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn road_coordinates_round_trip() {
        let (s, c) = 0.2f32.sin_cos();
        let road = Road {
            dir: [c, s],
            ego_l: -1.7,
            half_width: 7.0,
            lane_width: 3.5,
            lanes: 4,
            sidewalk: 3.0,
            line_width: 0.15,
            dash: 3.0,
            dash_period: 12.0,
            dash_phase: 0.0,
            solid_centre: true,
            crosswalk: None,
            stop_line: None,
            paint: [0.8, 0.8, 0.8],
            asphalt: Material::new(Tex::Grain, 2.0, [0.1; 3], [0.3; 3]),
            curbside: Material::new(Tex::Paving, 2.0, [0.3; 3], [0.6; 3]),
            verge: Material::new(Tex::Grass, 2.0, [0.1, 0.2, 0.05], [0.3, 0.5, 0.1]),
        };
        let (x, y) = road.to_world(12.0, 3.0);
        let (s2, l2) = road.to_road(x, y);
        assert!((s2 - 12.0).abs() < 1e-4 && (l2 - 3.0).abs() < 1e-4);
        assert_eq!(road.to_road(0.0, 0.0), (0.0, -1.7));
        // Painted edge line is brighter than the asphalt next to it.
        let (ex, ey) = road.to_world(5.0, -(7.0 - 0.3));
        let (nx, ny) = road.to_world(5.0, -(7.0 - 1.0));
        assert!(road.albedo(ex, ey, 0.01).0[0] > road.albedo(nx, ny, 0.01).0[0] + 0.2);
    }
}
