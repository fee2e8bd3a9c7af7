//! Procedural driving scenes: a road with lanes and sidewalks, facades, walls, cars, poles,
//! signs, trees, fences, wires, slanted panels and a far background, lit by a sun and a sky.
//! Layout is drawn from a sequential generator seeded by (dataset seed, frame index), so a
//! frame is reproducible on its own.

use crate::geometry::{Cylinder, Obb, Shape, Sphere, V3};
use crate::material::{Material, Rgb, Road};
use crate::texture::Tex;
use graft_dataset::rng::Rng;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// One solid in the scene.
#[derive(Debug, Clone)]
pub(crate) struct Object {
    pub shape: Shape,
    pub material: u16,
    /// Whether the object stands on the ground (darkened near the contact).
    pub grounded: bool,
}

/// Sun and sky.
#[derive(Debug, Clone)]
pub(crate) struct Lighting {
    /// Unit vector towards the sun.
    pub sun_dir: V3,
    pub sun: Rgb,
    pub sky_light: Rgb,
    pub zenith: Rgb,
    pub horizon: Rgb,
    pub cloud_cover: f32,
    /// Haze: radiance falls to 1/e of the surface's at this range (m); stored inverted.
    pub inv_visibility: f32,
}

/// A generated scene in the world (= LiDAR) frame.
#[derive(Debug, Clone)]
pub(crate) struct Scene {
    pub objects: Vec<Object>,
    pub materials: Vec<Material>,
    pub road: Road,
    pub light: Lighting,
    /// Height of the ground plane (the LiDAR sits at z = 0).
    pub ground_z: f32,
    /// The ground ends (and the sky begins) beyond this horizontal distance.
    pub ground_range: f32,
}

/// Horizontal extent of the world around the LiDAR (keeps depths encodable in KITTI PNGs).
pub(crate) const GROUND_RANGE: f32 = 200.0;

const FACADE_COLOURS: [Rgb; 10] = [
    [0.55, 0.27, 0.18],
    [0.75, 0.62, 0.45],
    [0.6, 0.6, 0.58],
    [0.85, 0.83, 0.78],
    [0.82, 0.75, 0.58],
    [0.45, 0.32, 0.22],
    [0.42, 0.47, 0.52],
    [0.5, 0.55, 0.45],
    [0.7, 0.45, 0.35],
    [0.3, 0.3, 0.32],
];
const CAR_COLOURS: [Rgb; 10] = [
    [0.8, 0.8, 0.8],
    [0.05, 0.05, 0.06],
    [0.45, 0.46, 0.48],
    [0.6, 0.05, 0.04],
    [0.05, 0.12, 0.45],
    [0.15, 0.3, 0.15],
    [0.75, 0.6, 0.1],
    [0.25, 0.25, 0.27],
    [0.9, 0.9, 0.92],
    [0.35, 0.15, 0.1],
];

fn scale(c: Rgb, k: f32) -> Rgb {
    [(c[0] * k).min(1.0), (c[1] * k).min(1.0), (c[2] * k).min(1.0)]
}

fn tint(rng: &mut Rng, c: Rgb, amount: f32) -> Rgb {
    let k = 1.0 + amount * rng.normal();
    [
        (c[0] * k * (1.0 + 0.5 * amount * rng.normal())).clamp(0.0, 1.0),
        (c[1] * k * (1.0 + 0.5 * amount * rng.normal())).clamp(0.0, 1.0),
        (c[2] * k * (1.0 + 0.5 * amount * rng.normal())).clamp(0.0, 1.0),
    ]
}

/// Axis-aligned rectangle in road coordinates, to keep objects from overlapping.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    s0: f32,
    s1: f32,
    l0: f32,
    l1: f32,
}

impl Footprint {
    fn around(s: f32, l: f32, half_s: f32, half_l: f32) -> Self {
        Self { s0: s - half_s, s1: s + half_s, l0: l - half_l, l1: l + half_l }
    }
    fn overlaps(&self, o: &Footprint) -> bool {
        self.s0 < o.s1 && o.s0 < self.s1 && self.l0 < o.l1 && o.l0 < self.l1
    }
}

struct Builder {
    rng: Rng,
    road: Road,
    ground_z: f32,
    objects: Vec<Object>,
    materials: Vec<Material>,
    taken: Vec<Footprint>,
}

impl Builder {
    fn material(&mut self, m: Material) -> u16 {
        let m = m.jitter(&mut self.rng);
        self.materials.push(m);
        (self.materials.len() - 1) as u16
    }

    fn add(&mut self, shape: Shape, material: u16, grounded: bool) {
        self.objects.push(Object { shape, material, grounded });
    }

    /// An upright box in road coordinates: `at` = (s, l, bottom above the ground), yaw
    /// relative to the road, `size` = (length along the rotated road direction, width,
    /// height).
    fn road_box(&self, at: [f32; 3], yaw: f32, size: [f32; 3]) -> Obb {
        let [s, l, z0] = at;
        let [length, width, height] = size;
        let (x, y) = self.road.to_world(s, l);
        Obb::upright(x, y, self.ground_z + z0, self.road.heading() + yaw, length, width, height)
    }

    /// A long box along the road (curb, rail, wire) as abutting pieces of at most
    /// `piece` metres: a long diagonal object projects to a thin band whose bounding
    /// rectangle would otherwise put it in most screen tiles.
    fn add_long_box(&mut self, at: [f32; 3], size: [f32; 3], piece: f32, material: u16) {
        let ([s, l, z0], [length, width, height]) = (at, size);
        let n = (length / piece).ceil().max(1.0) as usize;
        let step = length / n as f32;
        for k in 0..n {
            let centre = s - 0.5 * length + (k as f32 + 0.5) * step;
            // A centimetre of overlap so no ray slips between pieces.
            let b = self.road_box([centre, l, z0], 0.0, [step + 0.01, width, height]);
            self.add_box(b, material);
        }
    }

    fn add_box(&mut self, b: Obb, material: u16) {
        let grounded = (b.center.z - b.half.z - self.ground_z).abs() < 0.05;
        self.add(Shape::Box(b), material, grounded);
    }

    fn cylinder(&mut self, s: f32, l: f32, z0: f32, radius: f32, height: f32, material: u16) {
        let (x, y) = self.road.to_world(s, l);
        let base = V3::new(x, y, self.ground_z + z0);
        self.add(Shape::Cylinder(Cylinder { base, radius, height }), material, z0 < 0.05);
    }

    fn sphere(&mut self, s: f32, l: f32, z: f32, radius: f32, material: u16) {
        let (x, y) = self.road.to_world(s, l);
        let center = V3::new(x, y, self.ground_z + z);
        self.add(Shape::Sphere(Sphere { center, radius }), material, false);
    }

    /// Reserves a footprint unless it overlaps one already taken.
    fn reserve(&mut self, f: Footprint) -> bool {
        if self.taken.iter().any(|t| t.overlaps(&f)) {
            return false;
        }
        self.taken.push(f);
        true
    }

    fn facade_material(&mut self) -> Material {
        let r = &mut self.rng;
        let colour = *r.pick(&FACADE_COLOURS);
        let base = tint(r, colour, 0.15);
        let dark = scale(base, r.range(0.35, 0.65));
        let light = scale(base, r.range(0.95, 1.25));
        let (tex, tile) = match r.weighted(&[3.0, 3.0, 2.0, 1.5, 1.0, 0.7, 0.5, 0.6, 0.5]) {
            0 => (Tex::Bricks, r.range(0.6, 1.4)),
            1 => (Tex::Windows, r.range(4.5, 8.0)),
            2 => (Tex::Smooth, r.range(4.0, 12.0)),
            3 => (Tex::Panels, r.range(4.0, 8.0)),
            4 => (Tex::Siding, r.range(2.4, 4.0)),
            5 => (Tex::Corrugated, r.range(2.0, 5.0)),
            6 => (Tex::Checker, r.range(2.4, 6.0)),
            7 => (Tex::Blotch, r.range(3.0, 10.0)),
            _ => (Tex::Streaks, r.range(1.5, 4.0)),
        };
        let detail_amp = if tex == Tex::Smooth { r.range(0.0, 0.05) } else { r.range(0.05, 0.3) };
        let detail = if r.chance(0.5) { Tex::Grain } else { Tex::Blotch };
        let detail_tile = if detail == Tex::Grain { r.range(0.3, 1.0) } else { r.range(2.0, 6.0) };
        Material::new(tex, tile, dark, light)
            .detail(detail, detail_tile, detail_amp)
            .lidar(r.range(0.15, 0.5), 0.0)
    }

    fn paint_material(&mut self, colour: Rgb) -> Material {
        let r = &mut self.rng;
        Material::new(Tex::Smooth, r.range(2.0, 5.0), scale(colour, 0.8), scale(colour, 1.1))
            .detail(Tex::Blotch, 3.0, r.range(0.0, 0.06))
            .lidar(0.3 + 0.4 * colour[1], 0.0)
    }

    fn foliage_material(&mut self) -> Material {
        let r = &mut self.rng;
        let g = [r.range(0.05, 0.2), r.range(0.2, 0.4), r.range(0.03, 0.12)];
        Material::new(Tex::Foliage, r.range(1.0, 3.0), scale(g, 0.3), scale(g, 1.4))
            .detail(Tex::Grain, 0.4, 0.2)
            .lidar(0.4, 0.05)
    }

    fn metal_material(&mut self) -> Material {
        let r = &mut self.rng;
        let g = r.range(0.2, 0.6);
        Material::new(Tex::Streaks, r.range(1.0, 3.0), [g * 0.7; 3], [g * 1.1; 3]).detail(
            Tex::Grain,
            0.3,
            0.08,
        )
    }
}

/// Generates the scene of frame `index` of a dataset with seed `seed`. The LiDAR is at the
/// origin, `lidar_height` metres above the ground.
pub(crate) fn generate(seed: u64, index: u64, lidar_height: f32) -> Scene {
    let mut rng = Rng::new(seed, index);
    let urban = rng.f32();
    let road = make_road(&mut rng, urban);
    let light = make_lighting(&mut rng);
    let mut b = Builder {
        rng,
        road,
        ground_z: -lidar_height,
        objects: Vec::new(),
        materials: Vec::new(),
        taken: Vec::new(),
    };
    // The ego car's own space stays empty: its front bumper is ~2 m ahead of the LiDAR.
    let ego_l = b.road.ego_l;
    b.taken.push(Footprint { s0: -3.0, s1: 2.0, l0: ego_l - 1.0, l1: ego_l + 1.0 });

    for side in [1.0f32, -1.0] {
        roadside(&mut b, side, urban);
    }
    cars(&mut b, urban);
    near_object(&mut b);
    slanted_panels(&mut b);
    far_background(&mut b, urban);

    Scene {
        objects: b.objects,
        materials: b.materials,
        road: b.road,
        light,
        ground_z: -lidar_height,
        ground_range: GROUND_RANGE,
    }
}

fn make_road(rng: &mut Rng, urban: f32) -> Road {
    let lanes = *rng.pick(&[2u32, 2, 2, 3, 4, 4]);
    let lane_width = rng.range(2.9, 3.7);
    let half_width = lanes as f32 * lane_width * 0.5;
    // Drive in one of the right-hand lanes.
    let right_lanes = lanes.div_ceil(2);
    let lane = rng.below(right_lanes as u64) as f32;
    let ego_l = -half_width + lane_width * (lane + 0.5) + 0.3 * rng.normal();
    let heading = (0.07 * rng.normal()).clamp(-0.2, 0.2);
    let sidewalk = if rng.chance(0.3 + 0.6 * urban) { rng.range(1.5, 4.5) } else { rng.range(0.3, 1.0) };
    let grey = rng.range(0.08, 0.2);
    let asphalt = Material::new(Tex::Grain, rng.range(0.8, 2.5), [grey * 0.6; 3], [grey * 2.2; 3])
        .detail(Tex::Blotch, rng.range(8.0, 25.0), rng.range(0.1, 0.4))
        .lidar(0.12, 0.0)
        .rotated(rng.range(0.0, TAU));
    let curb_grey = rng.range(0.35, 0.65);
    let curb_tex = *rng.pick(&[Tex::Paving, Tex::Cobbles, Tex::Panels, Tex::Gravel]);
    let curb_tile = match curb_tex {
        Tex::Cobbles => rng.range(1.5, 3.0),
        Tex::Panels => rng.range(2.0, 3.5),
        Tex::Gravel => rng.range(1.0, 2.0),
        _ => rng.range(1.0, 2.5),
    };
    let curbside = Material::new(
        curb_tex,
        curb_tile,
        [curb_grey * 0.55; 3],
        [curb_grey * 1.15, curb_grey * 1.1, curb_grey],
    )
    .detail(Tex::Grain, 0.5, 0.15)
    .lidar(0.3, 0.0);
    let verge = if rng.chance(0.6) {
        let g = [rng.range(0.1, 0.25), rng.range(0.2, 0.4), rng.range(0.05, 0.12)];
        Material::new(Tex::Grass, rng.range(0.8, 2.0), scale(g, 0.4), scale(g, 1.3))
            .detail(Tex::Blotch, rng.range(5.0, 15.0), 0.3)
            .lidar(0.45, 0.0)
    } else {
        let d = [rng.range(0.3, 0.45), rng.range(0.25, 0.35), rng.range(0.18, 0.25)];
        Material::new(Tex::Gravel, rng.range(1.0, 2.5), scale(d, 0.5), scale(d, 1.2))
            .detail(Tex::Blotch, 10.0, 0.3)
            .lidar(0.3, 0.0)
    };
    let yellow = rng.chance(0.3);
    Road {
        dir: [heading.cos(), heading.sin()],
        ego_l,
        half_width,
        lane_width,
        lanes,
        sidewalk,
        line_width: rng.range(0.1, 0.2),
        dash: rng.range(2.0, 4.0),
        dash_period: rng.range(8.0, 13.0),
        dash_phase: rng.range(0.0, 13.0),
        solid_centre: rng.chance(0.5),
        crosswalk: rng.chance(0.25).then(|| rng.range(8.0, 35.0)),
        stop_line: rng.chance(0.15).then(|| rng.range(8.0, 30.0)),
        paint: if yellow { [0.85, 0.7, 0.2] } else { [0.85, 0.85, 0.82] },
        asphalt,
        curbside,
        verge,
    }
}

fn make_lighting(rng: &mut Rng) -> Lighting {
    let overcast = rng.chance(0.3);
    let elevation = rng.range(0.25, 1.2);
    let azimuth = rng.range(0.0, TAU);
    let sun_dir = V3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
    let warm = rng.range(0.0, 0.15) * (1.2 - elevation).max(0.0);
    let (sun_k, sky_k) = if overcast {
        (rng.range(0.1, 0.4), rng.range(0.8, 1.1))
    } else {
        (rng.range(1.6, 2.4), rng.range(0.4, 0.7))
    };
    let zenith = if overcast {
        [0.55, 0.57, 0.6]
    } else {
        [rng.range(0.15, 0.3), rng.range(0.3, 0.45), rng.range(0.6, 0.85)]
    };
    let horizon = if overcast { [0.75, 0.76, 0.78] } else { [0.7 + warm, 0.75, 0.82 - warm] };
    Lighting {
        sun_dir,
        sun: [sun_k * (1.0 + warm), sun_k, sun_k * (1.0 - warm)],
        sky_light: [sky_k * 0.9, sky_k * 0.95, sky_k * 1.05],
        zenith,
        horizon,
        cloud_cover: if overcast { rng.range(0.6, 1.0) } else { rng.range(0.0, 0.7) },
        inv_visibility: 1.0 / rng.range(400.0, 3000.0),
    }
}

/// Buildings, or an open verge with trees, hedges and fences, plus poles along one side
/// (`side` = +1 left, -1 right).
fn roadside(b: &mut Builder, side: f32, urban: f32) {
    let curb = b.road.half_width;
    let walk = b.road.sidewalk;
    // A low curb stone along the road edge.
    if walk > 1.0 && b.rng.chance(0.7) {
        let grey = b.rng.range(0.4, 0.7);
        let mat = Material::new(Tex::Panels, 2.0, [grey * 0.7; 3], [grey; 3]).detail(Tex::Grain, 0.3, 0.2);
        let mat = b.material(mat);
        let h = b.rng.range(0.1, 0.18);
        b.add_long_box([70.0, side * (curb + 0.1), 0.0], [280.0, 0.2, h], 10.0, mat);
    }
    let built = b.rng.chance(0.15 + 0.9 * urban);
    let mut s = b.rng.range(-70.0, -50.0);
    // Up to ~190 m ahead: depths stay within the ground and KITTI's 16-bit depth range.
    while s < 160.0 {
        let gap = if b.rng.chance(0.2 + 0.4 * (1.0 - urban)) {
            b.rng.range(3.0, 25.0)
        } else {
            b.rng.range(0.0, 1.5)
        };
        s += gap;
        let width = b.rng.range(6.0, 28.0);
        if built && b.rng.chance(0.85) {
            building(b, side, s + 0.5 * width, width, urban);
        } else {
            open_lot(b, side, s, width);
        }
        s += width;
    }
    // Street furniture along the curb.
    let mut s = b.rng.range(-40.0, 5.0);
    while s < 120.0 {
        s += b.rng.range(8.0, 30.0);
        let l = side * (curb + b.rng.range(0.3, walk.max(0.5) * 0.8).max(0.3));
        pole(b, side, s, l);
    }
    if b.rng.chance(0.3) {
        let offset = curb + walk + b.rng.range(0.5, 2.0);
        utility_line(b, side, offset);
    }
    if b.rng.chance(0.25 * (1.0 - urban) + 0.05) {
        guard_rail(b, side, curb + 0.4);
    }
}

fn building(b: &mut Builder, side: f32, s: f32, width: f32, urban: f32) {
    let yaw = if b.rng.chance(0.15) { b.rng.range(-0.5, 0.5) } else { 0.03 * b.rng.normal() };
    // Rotated facades reach further: keep them off the sidewalk.
    let intrusion = 0.5 * width * yaw.sin().abs();
    let setback = b.road.half_width
        + b.road.sidewalk
        + intrusion
        + b.rng.range(0.0, 2.0)
        + if b.rng.chance(0.2) { b.rng.range(2.0, 12.0) } else { 0.0 };
    let depth = b.rng.range(8.0, 18.0);
    let height = b.rng.range(3.5, 8.0) + urban * b.rng.range(0.0, 26.0);
    let l = side * (setback + 0.5 * depth);
    let fp = Footprint::around(s, l, 0.5 * width + intrusion, 0.5 * depth);
    if !b.reserve(fp) {
        return;
    }
    let facade = b.facade_material();
    let mat = b.material(facade);
    let bx = b.road_box([s, l, 0.0], yaw, [width, depth, height]);
    b.add_box(bx, mat);
    // A shop front: a lower, protruding glass box.
    if b.rng.chance(0.25) && yaw.abs() < 0.1 {
        let glass = Material::new(Tex::Windows, b.rng.range(3.0, 5.0), [0.05, 0.06, 0.08], [0.5, 0.5, 0.48])
            .detail(Tex::Blotch, 4.0, 0.3)
            .lidar(0.1, 0.3);
        let m = b.material(glass);
        let h = b.rng.range(2.8, 3.8);
        let front = b.road_box([s, side * (setback - 0.25), 0.0], yaw, [width * 0.9, 0.6, h]);
        b.add_box(front, m);
    }
    // A slanted awning over the sidewalk: a thin tilted slab.
    if b.rng.chance(0.25) && yaw.abs() < 0.1 && b.road.sidewalk > 1.5 {
        let colour = [b.rng.range(0.1, 0.8), b.rng.range(0.1, 0.6), b.rng.range(0.1, 0.5)];
        let stripes = Material::new(Tex::Corrugated, b.rng.range(1.0, 3.0), scale(colour, 0.5), colour)
            .detail(Tex::Grain, 0.5, 0.1)
            .rotated(FRAC_PI_2);
        let m = b.material(stripes);
        let out = b.rng.range(1.0, 1.8);
        let z = b.rng.range(2.6, 3.4);
        let pitch = b.rng.range(0.2, 0.5);
        let slab = b
            .road_box([s, side * (setback - 0.5 * out), z], 0.0, [width * 0.6, out, 0.04])
            .tilted(side * pitch, 0.0);
        b.add_box(slab, m);
    }
}

fn open_lot(b: &mut Builder, side: f32, s: f32, width: f32) {
    let edge = b.road.half_width + b.road.sidewalk;
    match b.rng.weighted(&[3.0, 1.5, 1.5, 1.0, 1.5, 1.0]) {
        0 => {
            // Trees.
            let mut t = s + b.rng.range(0.0, 4.0);
            while t < s + width {
                let l = side * (edge + b.rng.range(0.8, 8.0));
                tree(b, t, l);
                t += b.rng.range(4.0, 12.0);
            }
        }
        1 => {
            // A hedge: a long foliage box.
            let h = b.rng.range(0.8, 2.2);
            let d = b.rng.range(0.6, 1.5);
            let l = side * (edge + 0.5 + 0.5 * d);
            if b.reserve(Footprint::around(s + 0.5 * width, l, 0.5 * width, 0.5 * d)) {
                let f = b.foliage_material();
                let m = b.material(f);
                let bx = b.road_box([s + 0.5 * width, l, 0.0], 0.0, [width, d, h]);
                b.add_box(bx, m);
            }
        }
        2 => {
            // A wall.
            let h = b.rng.range(0.8, 3.0);
            let l = side * (edge + b.rng.range(0.2, 2.0));
            if b.reserve(Footprint::around(s + 0.5 * width, l, 0.5 * width, 0.2)) {
                let f = b.facade_material();
                let m = b.material(f);
                let yaw = 0.02 * b.rng.normal();
                let bx = b.road_box([s + 0.5 * width, l, 0.0], yaw, [width, 0.3, h]);
                b.add_box(bx, m);
            }
        }
        3 => {
            let offset = edge + b.rng.range(0.3, 2.0);
            fence(b, side, s, width, offset);
        }
        4 => {
            // A house set back, with a pitched roof made of two slanted slabs.
            let depth = b.rng.range(7.0, 12.0);
            let l = side * (edge + b.rng.range(4.0, 20.0) + 0.5 * depth);
            let w = width.min(14.0);
            if b.reserve(Footprint::around(s + 0.5 * width, l, 0.5 * w, 0.5 * depth)) {
                let f = b.facade_material();
                let m = b.material(f);
                let h = b.rng.range(2.8, 6.0);
                let yaw = 0.1 * b.rng.normal();
                let bx = b.road_box([s + 0.5 * width, l, 0.0], yaw, [w, depth, h]);
                b.add_box(bx, m);
                let red = [b.rng.range(0.3, 0.6), b.rng.range(0.1, 0.25), b.rng.range(0.05, 0.15)];
                let roof = Material::new(Tex::Siding, b.rng.range(1.5, 3.0), scale(red, 0.5), red).detail(
                    Tex::Grain,
                    0.4,
                    0.15,
                );
                let rm = b.material(roof);
                let pitch = b.rng.range(0.45, 0.7);
                let half = 0.5 * depth / pitch.cos();
                for k in [-1.0f32, 1.0] {
                    let off = k * 0.25 * depth;
                    let z = h + 0.25 * depth * pitch.tan() - 0.05;
                    let slab = b
                        .road_box([s + 0.5 * width, l + off * side, z], yaw, [w + 0.4, half + 0.3, 0.08])
                        .tilted(-k * side * pitch, 0.0);
                    b.add_box(slab, rm);
                }
            }
        }
        _ => {
            // Parked trailer / container: a big uniform box (textureless sides).
            let len = b.rng.range(6.0, 12.0).min(width);
            let l = side * (edge + b.rng.range(1.0, 6.0) + 1.3);
            if b.reserve(Footprint::around(s + 0.5 * width, l, 0.5 * len, 1.3)) {
                let c = *b.rng.pick(&CAR_COLOURS);
                let mat = Material::new(Tex::Corrugated, b.rng.range(3.0, 6.0), scale(c, 0.8), c).detail(
                    Tex::Blotch,
                    5.0,
                    0.1,
                );
                let m = b.material(mat);
                let (yaw, h) = (0.05 * b.rng.normal(), b.rng.range(2.4, 2.9));
                let bx = b.road_box([s + 0.5 * width, l, 0.0], yaw, [len, 2.5, h]);
                b.add_box(bx, m);
            }
        }
    }
}

fn tree(b: &mut Builder, s: f32, l: f32) {
    let r = b.rng.range(0.12, 0.35);
    if !b.reserve(Footprint::around(s, l, r + 0.2, r + 0.2)) {
        return;
    }
    let bark_c = [b.rng.range(0.2, 0.35), b.rng.range(0.14, 0.22), b.rng.range(0.08, 0.14)];
    let bark = Material::new(Tex::Streaks, b.rng.range(0.8, 2.0), scale(bark_c, 0.4), bark_c)
        .rotated(FRAC_PI_2)
        .detail(Tex::Grain, 0.3, 0.2)
        .lidar(0.35, 0.0);
    let mb = b.material(bark);
    let trunk_h = b.rng.range(1.8, 4.0);
    b.cylinder(s, l, 0.0, r, trunk_h + 0.5, mb);
    let leaves = b.foliage_material();
    let mf = b.material(leaves);
    let crown = b.rng.range(1.5, 3.5);
    b.sphere(s, l, trunk_h + crown * 0.8, crown, mf);
    if b.rng.chance(0.5) {
        let c2 = crown * b.rng.range(0.5, 0.8);
        let (ds, dl) = (b.rng.range(-1.0, 1.0), b.rng.range(-1.0, 1.0));
        b.sphere(s + ds, l + dl, trunk_h + crown * 1.4, c2, mf);
    }
}

fn fence(b: &mut Builder, side: f32, s: f32, width: f32, offset: f32) {
    let l = side * offset;
    if !b.reserve(Footprint::around(s + 0.5 * width, l, 0.5 * width, 0.1)) {
        return;
    }
    let metal = b.metal_material();
    let m = b.material(metal);
    let h = b.rng.range(0.9, 1.8);
    let picket = b.rng.chance(0.5);
    let spacing = if picket { b.rng.range(0.12, 0.3) } else { b.rng.range(1.5, 3.0) };
    let bar = if picket { b.rng.range(0.02, 0.05) } else { b.rng.range(0.05, 0.1) };
    // Thin vertical bars: a strongly repetitive, thin structure.
    let n = ((width / spacing) as usize).min(120);
    for k in 0..=n {
        let t = s + k as f32 * spacing;
        let bx = b.road_box([t, l, 0.0], 0.0, [bar, bar, h]);
        b.add_box(bx, m);
    }
    for z in [0.15 * h, 0.9 * h] {
        b.add_long_box([s + 0.5 * width, l, z], [width, 0.04, 0.05], 10.0, m);
    }
}

fn pole(b: &mut Builder, side: f32, s: f32, l: f32) {
    if !b.reserve(Footprint::around(s, l, 0.3, 0.3)) {
        return;
    }
    let metal = b.metal_material();
    let m = b.material(metal);
    match b.rng.weighted(&[2.0, 2.0, 1.0, 1.0]) {
        0 => {
            // Street lamp with an arm over the road.
            let h = b.rng.range(5.5, 9.0);
            let r = b.rng.range(0.07, 0.14);
            b.cylinder(s, l, 0.0, r, h, m);
            let arm = b.rng.range(1.2, 2.5);
            let a = b.road_box([s, l - side * 0.5 * arm, h - 0.1], 0.0, [0.08, arm, 0.08]);
            b.add_box(a, m);
            let head = b.road_box([s, l - side * arm, h - 0.3], 0.0, [0.35, 0.6, 0.2]);
            b.add_box(head, m);
        }
        1 => {
            // Sign post with a plate facing the traffic.
            let h = b.rng.range(2.2, 3.2);
            let r = b.rng.range(0.03, 0.05);
            b.cylinder(s, l, 0.0, r, h, m);
            let c = *b.rng.pick(&[
                [0.7, 0.08, 0.06],
                [0.08, 0.2, 0.6],
                [0.8, 0.7, 0.1],
                [0.9, 0.9, 0.9],
                [0.1, 0.45, 0.2],
            ]);
            let plate_tex = *b.rng.pick(&[Tex::Smooth, Tex::Checker, Tex::Corrugated, Tex::Smooth]);
            let plate = Material::new(plate_tex, b.rng.range(0.4, 1.2), scale(c, 0.4), c)
                .detail(Tex::Grain, 0.2, 0.05)
                .lidar(0.9, 0.0);
            let pm = b.material(plate);
            let size = b.rng.range(0.5, 0.9);
            let yaw = b.rng.range(-0.3, 0.3);
            let p = b.road_box([s - 0.05, l, h - size], yaw, [0.03, size, size]);
            b.add_box(p, pm);
        }
        2 => {
            // Traffic light: pole plus a dark box.
            let h = b.rng.range(2.8, 4.0);
            b.cylinder(s, l, 0.0, 0.07, h, m);
            let dark = Material::new(Tex::Smooth, 1.0, [0.03; 3], [0.08; 3]).detail(Tex::Grain, 0.2, 0.1);
            let dm = b.material(dark);
            let head = b.road_box([s - 0.2, l, h], 0.0, [0.3, 0.35, 0.95]);
            b.add_box(head, dm);
        }
        _ => {
            // A row of bollards.
            let n = b.rng.int(2, 6);
            let gap = b.rng.range(1.0, 2.0);
            for k in 0..n {
                let (r, h) = (b.rng.range(0.06, 0.12), b.rng.range(0.7, 1.1));
                b.cylinder(s + k as f32 * gap, l, 0.0, r, h, m);
            }
        }
    }
}

/// Wooden poles with sagging wires between them: the thinnest structures in the scene.
fn utility_line(b: &mut Builder, side: f32, offset: f32) {
    let wood_c = [0.3, 0.22, 0.14];
    let wood = Material::new(Tex::Streaks, 1.5, scale(wood_c, 0.5), wood_c).rotated(FRAC_PI_2).detail(
        Tex::Grain,
        0.3,
        0.2,
    );
    let m = b.material(wood);
    let wire_m = {
        let w = Material::new(Tex::Smooth, 5.0, [0.03; 3], [0.06; 3]).detail(Tex::Grain, 1.0, 0.0);
        b.material(w)
    };
    let l = side * offset;
    let h = b.rng.range(7.0, 10.0);
    let span = b.rng.range(25.0, 40.0);
    let mut s = b.rng.range(-30.0, 0.0);
    while s < 180.0 {
        if b.reserve(Footprint::around(s, l, 0.3, 0.3)) {
            b.cylinder(s, l, 0.0, 0.13, h, m);
        }
        for k in 0..3 {
            let z = h - 0.4 - 0.35 * k as f32;
            b.add_long_box(
                [s + 0.5 * span, l - side * 0.3 * k as f32, z],
                [span, 0.025, 0.025],
                10.0,
                wire_m,
            );
        }
        s += span;
    }
}

fn guard_rail(b: &mut Builder, side: f32, offset: f32) {
    let metal = b.metal_material();
    let m = b.material(metal);
    let l = side * offset;
    b.add_long_box([60.0, l, 0.5], [200.0, 0.05, 0.32], 10.0, m);
    let mut s = -35.0;
    while s < 160.0 {
        let post = b.road_box([s, l + side * 0.1, 0.0], 0.0, [0.1, 0.1, 0.75]);
        b.add_box(post, m);
        s += 2.0 + b.rng.range(0.0, 2.0);
    }
}

/// A car body with a cabin and wheels (or a van/truck), at road coordinates (s, l).
/// Returns whether it found room.
fn vehicle(b: &mut Builder, s: f32, l: f32, yaw: f32) -> bool {
    let truck = b.rng.chance(0.15);
    let (len, wid) = if truck {
        (b.rng.range(5.5, 9.0), b.rng.range(2.1, 2.5))
    } else {
        (b.rng.range(3.8, 4.9), b.rng.range(1.65, 1.95))
    };
    // Crossing vehicles (heading across the road) occupy the road the other way round.
    let (half_s, half_l) =
        if yaw.sin().abs() > 0.7 { (0.5 * wid, 0.5 * len) } else { (0.5 * len, 0.5 * wid) };
    if !b.reserve(Footprint::around(s, l, half_s + 0.4, half_l + 0.3)) {
        return false;
    }
    let base = *b.rng.pick(&CAR_COLOURS);
    let colour = tint(&mut b.rng, base, 0.1);
    let paint = b.paint_material(colour);
    let body_m = b.material(paint);
    let glass = Material::new(Tex::Smooth, 2.0, [0.02, 0.025, 0.03], [0.12, 0.13, 0.15])
        .detail(Tex::Blotch, 1.5, 0.4)
        .lidar(0.05, 0.5);
    let glass_m = b.material(glass);
    let tyre = Material::new(Tex::Grain, 0.5, [0.02; 3], [0.07; 3]).lidar(0.05, 0.2);
    let tyre_m = b.material(tyre);
    if truck {
        let h = b.rng.range(2.2, 3.3);
        let cargo = b.road_box([s - 0.1 * len, l, 0.45], yaw, [0.78 * len, wid, h]);
        b.add_box(cargo, body_m);
        let (dx, dy) = (yaw.cos() * 0.4 * len, yaw.sin() * 0.4 * len);
        let cab = b.road_box([s + dx, l + dy, 0.45], yaw, [0.2 * len, wid - 0.1, h * 0.8]);
        b.add_box(cab, glass_m);
    } else {
        let z0 = b.rng.range(0.25, 0.35);
        let h = b.rng.range(0.65, 0.85);
        let body = b.road_box([s, l, z0], yaw, [len, wid, h]);
        b.add_box(body, body_m);
        let cab_len = len * b.rng.range(0.45, 0.6);
        let shift = len * b.rng.range(-0.12, 0.02);
        let (dx, dy) = (yaw.cos() * shift, yaw.sin() * shift);
        let cab_h = b.rng.range(0.42, 0.58);
        let cabin = b.road_box([s + dx, l + dy, z0 + h], yaw, [cab_len, wid - 0.15, cab_h]);
        b.add_box(cabin, glass_m);
    }
    let (c, sn) = (yaw.cos(), yaw.sin());
    for (fs, fl) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let (a, w) = (fs * (0.5 * len - 0.85), fl * (0.5 * wid - 0.1));
        let (ds, dl) = (c * a - sn * w, sn * a + c * w);
        let wheel = b.road_box([s + ds, l + dl, 0.0], yaw, [0.62, 0.22, 0.62]);
        b.add_box(wheel, tyre_m);
    }
    true
}

fn cars(b: &mut Builder, urban: f32) {
    let road = b.road.clone();
    let n = 2 + b.rng.below((4.0 + 10.0 * urban) as u64) as usize;
    let mut placed = 0;
    // Up to three tries per car: a spot may be taken.
    for _ in 0..n * 3 {
        if placed == n {
            break;
        }
        let kind = b.rng.weighted(&[3.0, 3.0, 0.6]);
        let (s, l, yaw) = match kind {
            0 => {
                // In a lane, same or opposite direction.
                let lane = b.rng.below(road.lanes as u64) as f32;
                let l = -road.half_width + road.lane_width * (lane + 0.5) + 0.2 * b.rng.normal();
                let yaw = if l > 0.0 { PI } else { 0.0 } + 0.04 * b.rng.normal();
                (b.rng.range(-40.0, 90.0), l, yaw)
            }
            1 => {
                // Parked at the curb.
                let side = if b.rng.chance(0.5) { 1.0 } else { -1.0 };
                let l = side * (road.half_width - 1.1);
                (
                    b.rng.range(-30.0, 80.0),
                    l,
                    if b.rng.chance(0.8) { 0.0 } else { PI } + 0.05 * b.rng.normal(),
                )
            }
            _ => {
                // Crossing ahead.
                let l = b.rng.range(-road.half_width, road.half_width);
                (b.rng.range(12.0, 50.0), l, FRAC_PI_2 + 0.1 * b.rng.normal())
            }
        };
        placed += vehicle(b, s, l, yaw) as usize;
    }
}

/// With some probability, something close to the cameras (2-7 m): disparities up to ~190 px
/// (the nearest ~2.1 m from the camera, so they stay below KITTI's 192 px).
fn near_object(b: &mut Builder) {
    if !b.rng.chance(0.5) {
        return;
    }
    let ego = b.road.ego_l;
    match b.rng.weighted(&[2.0, 1.0, 1.0]) {
        0 => {
            // A car just ahead in the ego lane; its rear is ~2-6 m from the camera.
            let len = 4.9;
            let s = b.rng.range(2.5, 6.5) + 0.5 * len;
            let (dl, yaw) = (0.3 * b.rng.normal(), 0.04 * b.rng.normal());
            vehicle(b, s, ego + dl, yaw);
        }
        1 => {
            // A pole or a bollard right in front and to the side.
            let s = b.rng.range(2.6, 5.0);
            let l = ego + b.rng.range(-1.5, 1.5) * s * 0.5;
            if b.reserve(Footprint::around(s, l, 0.3, 0.3)) {
                let metal = b.metal_material();
                let m = b.material(metal);
                let r = b.rng.range(0.05, 0.25);
                let h = b.rng.range(1.0, 6.0);
                b.cylinder(s, l, 0.0, r, h, m);
            }
        }
        _ => {
            // A slanted board close by (a sign panel or barrier).
            let s = b.rng.range(3.5, 7.0);
            let l = ego + b.rng.range(-0.4, 0.4) * s;
            if b.reserve(Footprint::around(s, l, 1.0, 1.0)) {
                let c = [b.rng.range(0.3, 0.9), b.rng.range(0.3, 0.9), b.rng.range(0.3, 0.9)];
                let tex = *b.rng.pick(&[Tex::Checker, Tex::Corrugated, Tex::Blotch, Tex::Bricks]);
                let mat =
                    Material::new(tex, b.rng.range(0.5, 2.0), scale(c, 0.3), c).detail(Tex::Grain, 0.2, 0.1);
                let m = b.material(mat);
                let (z, yaw) = (b.rng.range(0.0, 0.8), b.rng.range(-1.2, 1.2));
                let (w, h) = (b.rng.range(0.8, 2.0), b.rng.range(0.6, 1.5));
                let (roll, pitch) = (b.rng.range(-0.3, 0.3), b.rng.range(-0.4, 0.4));
                let bx = b.road_box([s, l, z], yaw, [0.04, w, h]).tilted(roll, pitch);
                b.add_box(bx, m);
            }
        }
    }
}

/// Ramps, tilted billboards and slabs leaning at odd angles.
fn slanted_panels(b: &mut Builder) {
    let n = b.rng.int(0, 4);
    let road = b.road.clone();
    for _ in 0..n {
        let s = b.rng.range(8.0, 60.0);
        let side = if b.rng.chance(0.5) { 1.0 } else { -1.0 };
        match b.rng.weighted(&[1.0, 1.5, 1.0]) {
            0 => {
                // A ramp rising from the ground at the road side.
                let len = b.rng.range(3.0, 7.0);
                let pitch = b.rng.range(0.1, 0.35);
                let l = side * (road.half_width + road.sidewalk * 0.5);
                if b.reserve(Footprint::around(s, l, 0.5 * len, 1.5)) {
                    let mat = Material::new(Tex::Panels, 3.0, [0.3; 3], [0.55, 0.53, 0.5]).detail(
                        Tex::Grain,
                        0.4,
                        0.2,
                    );
                    let m = b.material(mat);
                    let z = 0.5 * len * pitch.sin() - 0.05;
                    let width = b.rng.range(1.5, 3.0);
                    let bx = b.road_box([s, l, z], 0.0, [len, width, 0.1]).tilted(0.0, -pitch);
                    b.add_box(bx, m);
                }
            }
            1 => {
                // A billboard on a post, turned towards the road and tilted.
                let l = side * (road.half_width + road.sidewalk + b.rng.range(1.0, 6.0));
                if b.reserve(Footprint::around(s, l, 2.5, 2.5)) {
                    let metal = b.metal_material();
                    let mm = b.material(metal);
                    let z = b.rng.range(2.0, 4.0);
                    b.cylinder(s, l, 0.0, 0.12, z + 0.5, mm);
                    let c = [b.rng.range(0.2, 0.95), b.rng.range(0.2, 0.95), b.rng.range(0.2, 0.95)];
                    let tex =
                        *b.rng.pick(&[Tex::Blotch, Tex::Checker, Tex::Clouds, Tex::Windows, Tex::Streaks]);
                    let mat = Material::new(tex, b.rng.range(1.0, 4.0), scale(c, 0.2), c)
                        .detail(Tex::Grain, 0.3, 0.1)
                        .lidar(0.6, 0.0);
                    let m = b.material(mat);
                    let yaw = -side * b.rng.range(0.3, 1.3) + FRAC_PI_2;
                    let (len, h, tilt) =
                        (b.rng.range(3.0, 6.0), b.rng.range(1.5, 3.0), b.rng.range(-0.3, 0.3));
                    let bx = b.road_box([s, l, z], yaw, [len, 0.08, h]).tilted(0.0, tilt);
                    b.add_box(bx, m);
                }
            }
            _ => {
                // A big slab leaning back: a slanted plane at a steep angle.
                let l = side * (road.half_width + road.sidewalk + b.rng.range(0.5, 4.0));
                if b.reserve(Footprint::around(s, l, 3.0, 1.5)) {
                    let f = b.facade_material();
                    let m = b.material(f);
                    let h = b.rng.range(2.0, 5.0);
                    let lean = b.rng.range(0.2, 0.7);
                    let (yaw, len) = (b.rng.range(-0.6, 0.6), b.rng.range(3.0, 6.0));
                    let bx = b.road_box([s, l, -0.1], yaw, [len, 0.15, h]).tilted(side * lean, 0.0);
                    b.add_box(bx, m);
                }
            }
        }
    }
}

/// Hills, far buildings and tree lines 70-180 m away all around, so that the background
/// has structure at disparities of 2-5 px; gaps show sky and the far end of the ground.
fn far_background(b: &mut Builder, urban: f32) {
    let n = b.rng.int(10, 28);
    for _ in 0..n {
        let az = b.rng.range(-PI, PI);
        let dist = b.rng.range(75.0, 170.0);
        let (x, y) = (dist * az.cos(), dist * az.sin());
        let g = b.ground_z;
        match b.rng.weighted(&[1.5, 1.0 + 2.0 * urban, 1.0]) {
            0 => {
                let r = b.rng.range(20.0, 60.0);
                let sink = b.rng.range(0.6, 0.92);
                let green = [b.rng.range(0.1, 0.3), b.rng.range(0.2, 0.4), b.rng.range(0.08, 0.2)];
                let mat = Material::new(Tex::Blotch, b.rng.range(15.0, 40.0), scale(green, 0.5), green)
                    .detail(Tex::Foliage, b.rng.range(3.0, 8.0), 0.3);
                let m = b.material(mat);
                let c = V3::new(x, y, g - r * sink);
                b.add(Shape::Sphere(Sphere { center: c, radius: r }), m, false);
            }
            1 => {
                let f = b.facade_material();
                let m = b.material(f);
                let bx = Obb::upright(
                    x,
                    y,
                    g,
                    az + b.rng.range(-0.5, 0.5),
                    b.rng.range(10.0, 40.0),
                    b.rng.range(10.0, 30.0),
                    b.rng.range(8.0, 45.0),
                );
                b.add_box(bx, m);
            }
            _ => {
                let f = b.foliage_material();
                let m = b.material(f);
                let bx = Obb::upright(
                    x,
                    y,
                    g,
                    az + FRAC_PI_2 + b.rng.range(-0.3, 0.3),
                    b.rng.range(20.0, 60.0),
                    6.0,
                    b.rng.range(6.0, 16.0),
                );
                b.add_box(bx, m);
            }
        }
    }
}
