//! The simulator: a configured rig that renders frame `i` of a dataset on demand.

use crate::config::SceneConfig;
use crate::error::SimError;
use crate::lidar::{lidar_faces, scan};
use crate::render::{render_camera, Exposure, Film, OtherCamera, Tracer};
use crate::scene::generate;
use crate::texture::bank;
use crate::view::{Bins, View};
use graft_dataset::frame::{Frame, GroundTruth};
use graft_dataset::rng::{hash3, Rng};
use graft_schemas::KittiCalibError;

/// A configured synthetic rig. It is `Sync`: frames can be rendered from several threads,
/// and each frame also spreads over all rayon threads itself.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SceneConfig,
    left: View,
    right: View,
    faces: [View; 4],
}

impl Simulator {
    /// Checks the configuration and prepares the views (and, once per process, the
    /// texture bank).
    pub fn new(config: SceneConfig) -> Result<Self, SimError> {
        config.validate()?;
        let (w, h) = (config.width, config.height);
        let not_invertible =
            || SimError::Calibration(KittiCalibError::Degenerate("projection is not invertible"));
        let left = View::from_projection(&config.calibration.velo_to_left_image(), w, h)
            .ok_or_else(not_invertible)?;
        let right = View::from_projection(&config.calibration.velo_to_right_image(), w, h)
            .ok_or_else(not_invertible)?;
        bank();
        Ok(Self { config, left, right, faces: lidar_faces() })
    }

    /// The configuration.
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// Renders frame `index`: left and right images, LiDAR scan and ground truth. The
    /// result depends only on the configuration and `index` (byte-identical on every run
    /// and thread count).
    pub fn render(&self, index: u64) -> Frame {
        let c = &self.config;
        let scene = generate(c.seed, index, c.lidar_height_m);
        let tracer = Tracer { scene: &scene };
        let shapes = || scene.objects.iter().map(|o| &o.shape);
        let (left_bins, right_bins) =
            rayon::join(|| Bins::build(&self.left, shapes()), || Bins::build(&self.right, shapes()));
        let face_bins = std::array::from_fn(|k| Bins::build(&self.faces[k], shapes()));

        let (left_exp, right_exp) = self.exposures(index, &scene);
        let left_film = Film::new(
            &c.camera,
            left_exp,
            &self.left,
            principal(&c.calibration.p_left),
            hash3(c.seed, index, 1),
        );
        let right_film = Film::new(
            &c.camera,
            right_exp,
            &self.right,
            principal(&c.calibration.p_right),
            hash3(c.seed, index, 2),
        );

        // The right camera first: the left one's occlusion test reads its depth.
        let ((left_raw, right_raw), lidar) = rayon::join(
            || {
                let right_raw = render_camera(&tracer, &self.right, &right_bins, &right_film, None);
                let other = OtherCamera { view: &self.right, bins: &right_bins, depth: &right_raw.depth };
                (render_camera(&tracer, &self.left, &left_bins, &left_film, Some(&other)), right_raw)
            },
            || scan(&tracer, &self.faces, &face_bins, &c.lidar, hash3(c.seed, index, 3)),
        );

        let depth = left_raw.depth;
        let fb = c.calibration.focal_baseline() as f32;
        let disparity = depth.map(|z| if z > 0.0 { fb / z } else { 0.0 });
        Frame {
            name: format!("{index:06}"),
            left: left_raw.image,
            right: right_raw.image,
            calib: c.calibration.clone(),
            scan: lidar,
            truth: Some(GroundTruth { disparity, depth, occlusion: left_raw.occlusion }),
        }
    }

    /// Auto-exposure for the frame's lighting, with a random right/left gain difference.
    fn exposures(&self, index: u64, scene: &crate::scene::Scene) -> (Exposure, Exposure) {
        // A stream of its own (scene layout uses `Rng::new(seed, index)`).
        let mut rng = Rng::new(hash3(self.config.seed, index, 4), 0);
        let l = &scene.light;
        // A 0.3-albedo ground in full light lands around 50-65% of the 8-bit range.
        let key = l.sun[1] * l.sun_dir.z.max(0.2) + l.sky_light[1];
        let g = rng.range(0.6, 1.0) / key.max(0.05);
        let left = Exposure { gain: [g; 3], offset: 0.0 };
        let j = self.config.camera.gain_jitter;
        let gr = g * (j * rng.normal()).exp();
        let ch = |rng: &mut Rng| gr * (0.2 * j * rng.normal()).exp();
        let right =
            Exposure { gain: [ch(&mut rng), ch(&mut rng), ch(&mut rng)], offset: 20.0 * j * rng.normal() };
        (left, right)
    }
}

fn principal(p: &nalgebra::Matrix3x4<f64>) -> (f32, f32) {
    (p[(0, 2)] as f32, p[(1, 2)] as f32)
}

/// Renders one frame without keeping a [`Simulator`] (prepares the rig each time).
pub fn render_frame(config: &SceneConfig, index: u64) -> Result<Frame, SimError> {
    Ok(Simulator::new(config.clone())?.render(index))
}
