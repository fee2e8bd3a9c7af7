//! Ray casting of the cameras: nearest hits, shading, ground truth and the occlusion test,
//! then image formation (blur, vignetting, gain, response curve, noise, quantisation).

use crate::config::CameraConfig;
use crate::geometry::V3;
use crate::material::Rgb;
use crate::scene::Scene;
use crate::texture::{bank, fast_floor, fast_log2, fast_round, Tex};
use crate::view::{Bins, View};
use graft_dataset::rng::{NormalTable, Rng};
use graft_dataset::Raster;
use image::RgbImage;
use rayon::prelude::*;

/// What a ray met.
#[derive(Debug, Clone, Copy)]
enum Target {
    Ground,
    Object(u32, u8),
}

/// A LiDAR return before noise.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LidarHit {
    pub range: f32,
    pub cos_incidence: f32,
    pub reflectance: f32,
    pub loss: f32,
}

/// Intersection and shading queries against one scene.
pub(crate) struct Tracer<'a> {
    pub scene: &'a Scene,
}

impl Tracer<'_> {
    /// Nearest hit along `o + t d`, `t < t_max`, among the ground and `candidates`.
    /// `hint` (the object the previous pixel hit) is tried first: neighbouring rays mostly
    /// hit the same surface, and a near hit early lets the sorted candidates stop sooner.
    #[inline]
    fn nearest(
        &self,
        o: &V3,
        d: &V3,
        candidates: &[(u32, f32)],
        t_max: f32,
        hint: Option<u32>,
    ) -> Option<(f32, Target)> {
        let s = self.scene;
        let mut best: Option<(f32, Target)> = None;
        let mut t_best = t_max;
        if d.z < 0.0 {
            let t = (s.ground_z - o.z) / d.z;
            let (x, y) = (o.x + t * d.x, o.y + t * d.y);
            if t > 0.0 && t < t_best && x * x + y * y < s.ground_range * s.ground_range {
                t_best = t;
                best = Some((t, Target::Ground));
            }
        }
        if let Some(i) = hint {
            if let Some((t, face)) = s.objects[i as usize].shape.hit(o, d, t_best) {
                t_best = t;
                best = Some((t, Target::Object(i, face)));
            }
        }
        for &(i, near) in candidates {
            // Candidates are sorted by the nearest depth they can have; depth ≤ t here
            // (camera rays: t is depth; LiDAR rays: t is range ≥ face depth).
            if near >= t_best {
                break;
            }
            if Some(i) == hint {
                continue;
            }
            if let Some((t, face)) = s.objects[i as usize].shape.hit(o, d, t_best) {
                t_best = t;
                best = Some((t, Target::Object(i, face)));
            }
        }
        best
    }

    /// True if anything among `candidates` lies on the open segment `o → o + d·t_max`.
    #[inline]
    fn blocked(&self, o: &V3, d: &V3, candidates: &[(u32, f32)], t_max: f32) -> bool {
        candidates
            .iter()
            .take_while(|(_, near)| *near < t_max)
            .any(|&(i, _)| self.scene.objects[i as usize].shape.hit(o, d, t_max).is_some())
    }

    /// A LiDAR return, with the object hit (the next beam's hint).
    pub(crate) fn lidar_hit(
        &self,
        o: &V3,
        d: &V3,
        candidates: &[(u32, f32)],
        max_range: f32,
        hint: Option<u32>,
    ) -> Option<(LidarHit, Option<u32>)> {
        let (t, target) = self.nearest(o, d, candidates, max_range, hint)?;
        let object = match target {
            Target::Object(i, _) => Some(i),
            Target::Ground => None,
        };
        let p = o + d * t;
        let (normal, reflectance, loss) = match target {
            Target::Ground => (V3::z(), self.scene.road.reflectance(p.x, p.y), 0.0),
            Target::Object(i, face) => {
                let obj = &self.scene.objects[i as usize];
                let m = &self.scene.materials[obj.material as usize];
                (
                    obj.shape.surface(&p, face).normal,
                    m.reflectance * (0.6 + 0.8 * m.mean_albedo()),
                    m.lidar_loss,
                )
            }
        };
        let hit = LidarHit {
            range: t,
            cos_incidence: normal.dot(d).abs(),
            reflectance: reflectance.min(1.0),
            loss,
        };
        Some((hit, object))
    }

    /// Radiance of the surface hit at `t` along `d` from `o`, for a camera of focal length
    /// `focal` (pixels), whose rays have unit depth component so `t` is depth.
    #[inline]
    fn shade(&self, o: &V3, d: &V3, t: f32, target: Target, focal: f32) -> Rgb {
        let s = self.scene;
        let l = &s.light;
        let p = o + d * t;
        let dn = d.norm();
        let (inv_dn, inv_focal) = (1.0 / dn, 1.0 / focal);
        let range = t * dn;
        let (mut n, albedo, ao) = match target {
            Target::Ground => {
                let cos = (d.z * inv_dn).abs().max(0.02);
                let footprint = t * inv_focal / cos.sqrt();
                (V3::z(), s.road.albedo(p.x, p.y, footprint).0, 1.0)
            }
            Target::Object(i, face) => {
                let obj = &s.objects[i as usize];
                let surf = obj.shape.surface(&p, face);
                let cos = (surf.normal.dot(d) * inv_dn).abs().max(0.02);
                let footprint = t * inv_focal / cos.sqrt();
                let albedo = s.materials[obj.material as usize].albedo(surf.uv, footprint);
                // Contact darkening near the ground: cheap ambient occlusion.
                let ao =
                    if obj.grounded { 0.55 + 0.45 * smoothstep(0.0, 0.7, p.z - s.ground_z) } else { 1.0 };
                (surf.normal, albedo, ao)
            }
        };
        if n.dot(d) > 0.0 {
            n = -n;
        }
        let sun = n.dot(&l.sun_dir).max(0.0);
        let sky = 0.6 + 0.4 * n.z;
        // exp(-range / visibility) with range / visibility < 0.7 here: a 4th-order Taylor
        // series is within 1e-3 and much cheaper than exp.
        let x = -range * l.inv_visibility;
        let fog = 1.0 + x * (1.0 + x * 0.5 * (1.0 + x * (1.0 / 3.0) * (1.0 + x * 0.25)));
        let haze = self.horizon_radiance();
        let mut out = [0.0; 3];
        for c in 0..3 {
            let lit = albedo[c] * (l.sun[c] * sun + l.sky_light[c] * sky) * ao;
            out[c] = lit * fog + haze[c] * (1.0 - fog);
        }
        out
    }

    /// Overall sky brightness: brighter than most lit surfaces, as in real driving footage.
    fn sky_scale(&self) -> f32 {
        let l = &self.scene.light;
        l.sky_light[1] + 0.5 * l.sun[1]
    }

    fn horizon_radiance(&self) -> Rgb {
        let (l, k) = (&self.scene.light, self.sky_scale());
        [l.horizon[0] * k, l.horizon[1] * k, l.horizon[2] * k]
    }

    /// Sky radiance in direction `d` (at infinity: the same in both cameras).
    fn sky(&self, d: &V3, focal: f32) -> Rgb {
        let l = &self.scene.light;
        let u = d.normalize();
        let horizon = self.horizon_radiance();
        if u.z <= 0.0 {
            return horizon;
        }
        let k = self.sky_scale();
        let t = smoothstep(0.0, 0.5, u.z);
        let mut out = [0.0; 3];
        for c in 0..3 {
            out[c] = horizon[c] + (l.zenith[c] * k - horizon[c]) * t;
        }
        if l.cloud_cover > 0.0 {
            // Clouds on a plane at infinity, projected along the view direction.
            let (cx, cy) = (u.x / u.z, u.y / u.z);
            let density = 90.0;
            let lod = fast_log2(density / (focal * u.z * u.z));
            let c = bank()[Tex::Clouds as usize].sample(cx * density, cy * density, lod);
            let cover = (c * l.cloud_cover * 1.4).min(1.0) * smoothstep(0.0, 0.08, u.z);
            let white = 1.1 * k;
            for v in &mut out {
                *v += (white - *v) * cover;
            }
        }
        out
    }
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A camera's render: its 8-bit image, depth, and occlusion for the reference view.
pub(crate) struct CameraRender {
    pub image: RgbImage,
    /// KITTI depth (m) per pixel (third row of this camera's projection), 0 for sky.
    pub depth: Raster<f32>,
    /// 1 where the surface is hidden from (or outside) the other camera; only when rendered
    /// against one.
    pub occlusion: Option<Raster<u8>>,
}

/// The other camera of the pair, already rendered: where the occlusion test looks.
pub(crate) struct OtherCamera<'a> {
    pub view: &'a View,
    pub bins: &'a Bins,
    pub depth: &'a Raster<f32>,
}

/// Renders `view` and forms its image with `film`; with `other` also computes the
/// occlusion mask against that camera. Without blur each row is developed as soon as it is
/// cast (no full-frame radiance buffer); with blur the radiance of the whole frame is kept,
/// blurred, then developed.
pub(crate) fn render_camera(
    tracer: &Tracer,
    view: &View,
    bins: &Bins,
    film: &Film,
    other: Option<&OtherCamera>,
) -> CameraRender {
    let (w, h) = (view.width as usize, view.height as usize);
    // Rays are depth-normalised, so one pixel step changes them by 1/f.
    let focal = 1.0 / (view.ray_dir(1.0, 0.0) - view.ray_dir(0.0, 0.0)).norm().max(1e-9);
    let fused = !film.blurs();
    let mut radiance = vec![[0f32; 3]; if fused { 0 } else { w * h }];
    let mut pixels = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    // Always allocated (small), so that rows zip the same way with or without `other`.
    let mut occluded = vec![0u8; w * h];
    let cast_row = |v: usize, rad: &mut [Rgb], dep: &mut [f32], occ: &mut [u8]| {
        let mut hint = None;
        for u in 0..w {
            let d = view.ray_dir(u as f32, v as f32);
            let o = view.origin;
            let candidates = bins.at_pixel(u as u32, v as u32);
            let hit = tracer.nearest(&o, &d, candidates, f32::INFINITY, hint);
            hint = match hit {
                Some((_, Target::Object(i, _))) => Some(i),
                _ => None,
            };
            match hit {
                None => rad[u] = tracer.sky(&d, focal),
                Some((t, target)) => {
                    rad[u] = tracer.shade(&o, &d, t, target, focal);
                    dep[u] = t;
                    if let Some(other) = other {
                        occ[u] = !visible_from(tracer, other, &(o + d * t)) as u8;
                    }
                }
            }
        }
    };
    let rows = pixels.par_chunks_mut(w * 3).zip(depth.par_chunks_mut(w)).zip(occluded.par_chunks_mut(w));
    if fused {
        rows.enumerate().for_each(|(v, ((px, dep), occ))| {
            let mut rad = vec![[0f32; 3]; w];
            cast_row(v, &mut rad, dep, occ);
            film.develop_row(&rad, v, px);
        });
    } else {
        radiance.par_chunks_mut(w).zip(rows).enumerate().for_each(|(v, (rad, ((_, dep), occ)))| {
            cast_row(v, rad, dep, occ);
        });
        let blurred = gaussian_blur(&radiance, w, h, film.camera.blur_sigma);
        pixels
            .par_chunks_mut(w * 3)
            .enumerate()
            .for_each(|(v, px)| film.develop_row(&blurred[v * w..(v + 1) * w], v, px));
    }
    CameraRender {
        image: RgbImage::from_raw(view.width, view.height, pixels).expect("sized above"),
        depth: Raster::from_vec(view.width, view.height, depth).expect("sized above"),
        occlusion: other.map(|_| Raster::from_vec(view.width, view.height, occluded).expect("sized above")),
    }
}

/// Whether world point `p` is seen by the other camera: inside its image and nothing in
/// between. Inverse depth is affine on planes, so where the other camera's own render,
/// interpolated at `p`'s projection, puts its surface exactly at `p`, `p` is what that
/// camera sees; elsewhere (edges, curved surfaces, sky nearby) a ray decides exactly.
fn visible_from(tracer: &Tracer, other: &OtherCamera, p: &V3) -> bool {
    let view = other.view;
    let h = view.project_h(p);
    if h.z <= 0.0 {
        return false;
    }
    let (u, v) = (h.x / h.z, h.y / h.z);
    if !(u > -0.5 && v > -0.5 && u < view.width as f32 - 0.5 && v < view.height as f32 - 0.5) {
        return false;
    }
    let (fx, fy) = (fast_floor(u), fast_floor(v));
    let (x0, y0) = (fx.max(0) as u32, fy.max(0) as u32);
    let (x1, y1) = ((x0 + 1).min(view.width - 1), (y0 + 1).min(view.height - 1));
    let (ax, ay) = (u - fx as f32, v - fy as f32);
    let z =
        [other.depth.get(x0, y0), other.depth.get(x1, y0), other.depth.get(x0, y1), other.depth.get(x1, y1)];
    if z.iter().all(|&z| z > 0.0) {
        let top = (1.0 - ax) / z[0] + ax / z[1];
        let bottom = (1.0 - ax) / z[2] + ax / z[3];
        let inv = (1.0 - ay) * top + ay * bottom;
        if (inv * h.z - 1.0).abs() < 2e-3 {
            return true;
        }
    }
    // Depth-normalised direction, so `t` is depth as in the bins' nearest-depth bounds.
    let d = (p - view.origin) / h.z;
    // Stop 2 mm short of the point itself.
    let t_max = h.z * (1.0 - 0.002 / (p - view.origin).norm().max(1e-3));
    !tracer.blocked(&view.origin, &d, other.bins.at(u, v), t_max)
}

/// Per-camera photometry drawn for one frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Exposure {
    /// Linear gain per channel.
    pub gain: [f32; 3],
    /// Black-level offset in DN.
    pub offset: f32,
}

/// Image formation of one camera for one frame: vignetting, gain, response curve, noise,
/// rounding (and blur, applied by [`render_camera`] over the whole frame first).
pub(crate) struct Film<'a> {
    pub camera: &'a CameraConfig,
    pub exposure: Exposure,
    /// Principal point (vignetting centre).
    pub principal: (f32, f32),
    pub noise_seed: u64,
    inv_diag2: f32,
    /// Noise σ by signal level (DN).
    sigma: Vec<f32>,
}

impl<'a> Film<'a> {
    pub(crate) fn new(
        camera: &'a CameraConfig,
        exposure: Exposure,
        view: &View,
        principal: (f32, f32),
        noise_seed: u64,
    ) -> Self {
        let (w, h) = (view.width as f32, view.height as f32);
        let sigma = (0..=256)
            .map(|dn| (camera.read_noise_dn.powi(2) + camera.shot_noise * dn as f32).sqrt())
            .collect();
        Self { camera, exposure, principal, noise_seed, inv_diag2: 4.0 / (w * w + h * h), sigma }
    }

    fn blurs(&self) -> bool {
        self.camera.blur_sigma > 0.05
    }

    /// Develops row `v` of linear radiance into 8-bit RGB.
    fn develop_row(&self, radiance: &[Rgb], v: usize, out: &mut [u8]) {
        let (camera, exposure) = (self.camera, &self.exposure);
        let noisy = camera.read_noise_dn > 0.0 || camera.shot_noise > 0.0;
        let normals = NormalTable::get();
        // One generator per row: deterministic whatever thread renders the row.
        let mut rng = Rng::new(self.noise_seed, v as u64);
        let dv = v as f32 - self.principal.1;
        for (u, (px, out)) in radiance.iter().zip(out.chunks_exact_mut(3)).enumerate() {
            let du = u as f32 - self.principal.0;
            let vig = 1.0 - camera.vignetting * ((du * du + dv * dv) * self.inv_diag2).min(1.5);
            // 12 random bits per channel from one draw.
            let bits = if noisy { rng.next_u64() } else { 0 };
            for c in 0..3 {
                let mut dn = response(px[c] * exposure.gain[c] * vig) + exposure.offset;
                if noisy {
                    let level = fast_round(dn.clamp(0.0, 256.0)) as usize;
                    dn += self.sigma[level] * normals.sample(bits >> (12 * c));
                }
                out[c] = fast_round(dn.clamp(0.0, 255.0)) as u8;
            }
        }
    }
}

/// The cameras' response: 8-bit value of linear radiance `x`, `255 · s (1.2 - 0.2 s)` with
/// `s = √x` — within ~0.01 of a 1/2.2 gamma curve over [0, 1], and cheap (it runs for every
/// channel of every pixel).
#[inline]
fn response(x: f32) -> f32 {
    let s = x.clamp(0.0, 1.0).sqrt();
    255.0 * s * (1.2 - 0.2 * s)
}

fn gaussian_blur(src: &[Rgb], w: usize, h: usize, sigma: f32) -> Vec<Rgb> {
    let r = (3.0 * sigma).ceil() as i64;
    let mut k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= sum);
    let pass = |src: &[Rgb], dst: &mut [Rgb], horizontal: bool| {
        dst.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, out) in row.iter_mut().enumerate() {
                let mut acc = [0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let o = j as i64 - r;
                    // Replicated border.
                    let (x, y) = if horizontal {
                        ((u as i64 + o).clamp(0, w as i64 - 1) as usize, v)
                    } else {
                        (u, (v as i64 + o).clamp(0, h as i64 - 1) as usize)
                    };
                    let p = src[y * w + x];
                    for c in 0..3 {
                        acc[c] += kv * p[c];
                    }
                }
                *out = acc;
            }
        });
    };
    let mut tmp = vec![[0f32; 3]; w * h];
    let mut out = vec![[0f32; 3]; w * h];
    pass(src, &mut tmp, true);
    pass(&tmp, &mut out, false);
    out
}
