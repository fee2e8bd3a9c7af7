//! Accuracy of every pre-fill variant alone, as disparity (the network's initial map).
//!
//! ```text
//! cargo run --release -p graft-engine --example prefill_eval [-- POINTS [SEEDS]]
//! ```
//!
//! - KITTI object frame 000001 (when the sample is present, see `common`): the scan is
//!   projected (0.1-80 m), POINTS (default 300) of the projected points guide the pre-fill
//!   and every other projected point is ground truth (held out, never seen by the pre-fill).
//! - A synthetic scene at KITTI size with dense ground truth (ground plane, wall, boxes):
//!   POINTS random pixels guide, every other pixel is scored.
//!
//! Each is repeated over SEEDS (default 10) random draws of the guidance; reported: Bad1 and
//! Bad2 (% of scored pixels off by more than 1 / 2 px), EPE (mean absolute error, px) and
//! coverage (% of scored pixels with a prediction: IP-Basic alone leaves most of the frame
//! empty). A pixel without prediction counts as disparity 0 in Bad1/Bad2/EPE.

mod common;

use common::Rng;
use graft_engine::prefill::{depth_to_disparity, Blur, IpBasicOptions, Prefiller};
use graft_engine::{PrefillConfig, PrefillMethod, ProjectionConfig, Projector};

/// Errors accumulated over scored pixels.
#[derive(Default, Clone, Copy)]
struct Score {
    n: usize,
    covered: usize,
    bad1: usize,
    bad2: usize,
    abs_sum: f64,
}

impl Score {
    fn add(&mut self, predicted: f32, truth: f32) {
        let err = (predicted - truth).abs();
        self.n += 1;
        self.covered += usize::from(predicted > 0.0);
        self.bad1 += usize::from(err > 1.0);
        self.bad2 += usize::from(err > 2.0);
        self.abs_sum += err as f64;
    }

    fn merge(&mut self, other: Score) {
        self.n += other.n;
        self.covered += other.covered;
        self.bad1 += other.bad1;
        self.bad2 += other.bad2;
        self.abs_sum += other.abs_sum;
    }

    fn row(&self, name: &str) -> String {
        let pct = |k: usize| 100.0 * k as f64 / self.n as f64;
        format!(
            "{name:<34} {:>6.2} {:>6.2} {:>7.3} {:>8.1}",
            pct(self.bad1),
            pct(self.bad2),
            self.abs_sum / self.n as f64,
            pct(self.covered)
        )
    }
}

fn variants() -> Vec<(String, PrefillConfig)> {
    let mut out = Vec::new();
    for &method in PrefillMethod::ALL {
        out.push((method.name().to_string(), PrefillConfig { method, ..Default::default() }));
    }
    let fast_nearest = |ip_basic| PrefillConfig { method: PrefillMethod::FastNearest, ip_basic };
    out.push((
        "fast_nearest, gaussian".into(),
        fast_nearest(IpBasicOptions { blur: Blur::Gaussian, ..Default::default() }),
    ));
    out.push((
        "fast_nearest, extrapolate".into(),
        fast_nearest(IpBasicOptions { extrapolate: true, ..Default::default() }),
    ));
    out
}

/// One scene: the pixels that may guide (index, depth) and the ground truth to score.
struct Scene {
    width: usize,
    height: usize,
    focal_baseline: f32,
    /// Candidate guidance pixels with their depth.
    candidates: Vec<(usize, f32)>,
    /// Ground-truth disparity per pixel (0 = not scored).
    truth: Vec<f32>,
}

fn evaluate(scene: &Scene, points: usize, seeds: u64) -> Vec<(String, Score)> {
    let mut prefiller = Prefiller::new(scene.width, scene.height).expect("prefiller");
    let len = scene.width * scene.height;
    let (mut sparse, mut depth, mut disparity) = (vec![0.0; len], vec![0.0; len], vec![0.0; len]);
    let mut scores: Vec<(String, Score)> =
        variants().into_iter().map(|(n, _)| (n, Score::default())).collect();
    let mut guide = vec![false; len];
    for seed in 0..seeds {
        let mut rng = Rng::new(1000 + seed);
        sparse.fill(0.0);
        guide.fill(false);
        for i in rng.choose(scene.candidates.len(), points) {
            let (pixel, d) = scene.candidates[i];
            sparse[pixel] = d;
            guide[pixel] = true;
        }
        for ((_, config), (_, score)) in variants().iter().zip(scores.iter_mut()) {
            prefiller.prefill(config, &sparse, &mut depth).expect("prefill");
            depth_to_disparity(&depth, scene.focal_baseline, &mut disparity);
            let mut s = Score::default();
            for i in 0..len {
                if scene.truth[i] > 0.0 && !guide[i] {
                    s.add(disparity[i], scene.truth[i]);
                }
            }
            score.merge(s);
        }
    }
    scores
}

fn print(title: &str, scores: &[(String, Score)]) {
    println!("\n{title}");
    println!("{:<34} {:>6} {:>6} {:>7} {:>8}", "variant", "Bad1%", "Bad2%", "EPE px", "cover%");
    for (name, score) in scores {
        println!("{}", score.row(name));
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let points: usize = args.next().map_or(300, |a| a.parse().expect("POINTS"));
    let seeds: u64 = args.next().map_or(10, |a| a.parse().expect("SEEDS"));

    if let Some(frame) = common::load_kitti("000001") {
        let projector = Projector::new(&frame.calib, frame.width, frame.height, ProjectionConfig::default())
            .expect("projector");
        let mut scan = projector.scan_buffer(frame.scan.len());
        projector.project(&frame.scan, &mut scan).expect("project");
        let scene = Scene {
            width: frame.width,
            height: frame.height,
            focal_baseline: projector.focal_baseline() as f32,
            candidates: scan.points().iter().map(|p| (p.pixel as usize, p.depth)).collect(),
            truth: {
                let mut map = vec![0.0; frame.width * frame.height];
                scan.write_disparity(&mut map);
                map
            },
        };
        let title = format!(
            "KITTI object 000001: {points} guidance points, scored on the other {} projected points, {seeds} draws",
            scene.candidates.len() - points
        );
        print(&title, &evaluate(&scene, points, seeds));
    } else {
        println!("(no KITTI sample: set GRAFT_KITTI_SAMPLE to score on a real frame)");
    }

    let (width, height, focal, baseline) = (1242, 375, 721.5377, 0.5327);
    let depth = common::synthetic_depth(width, height, focal);
    let fb = (focal * baseline) as f32;
    let scene = Scene {
        width,
        height,
        focal_baseline: fb,
        candidates: depth.iter().copied().enumerate().collect(),
        truth: depth.iter().map(|&z| fb / z).collect(),
    };
    let title = format!(
        "synthetic scene {width}x{height}: {points} guidance pixels, scored on all others, {seeds} draws"
    );
    print(&title, &evaluate(&scene, points, seeds));
}
