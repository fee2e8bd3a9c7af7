//! Times projection and every pre-fill variant at KITTI size on one thread.
//!
//! ```text
//! cargo run --release -p graft-engine --example prefill_timing [-- RUNS [POINTS [METHOD]]]
//! ```
//!
//! Uses KITTI object frame 000001 (1242x375) when the sample is present (see `common`),
//! else a synthetic scene of the same size. Each variant (or only METHOD, e.g. `fast`) runs
//! RUNS times (default 200) after a warm-up; reported: median and 10th/90th percentiles. Pin
//! it to one core with `taskset -c 1` for steadier numbers on a shared machine.

mod common;

use common::Rng;
use graft_engine::engine::image::Padding;
use graft_engine::prefill::{depth_to_disparity, GridPrefill, PrefillConfig, PrefillMethod, Prefiller};
use graft_engine::projection::{ProjectionConfig, Projector};
use graft_schemas::StereoCalibration;
use std::time::Instant;

fn time_ms(runs: usize, mut f: impl FnMut()) -> (f64, f64, f64) {
    for _ in 0..3 {
        f();
    }
    let mut samples: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.1), at(0.9))
}

fn main() {
    let mut args = std::env::args().skip(1);
    let runs: usize = args.next().map_or(200, |a| a.parse().expect("RUNS"));
    let points: usize = args.next().map_or(300, |a| a.parse().expect("POINTS"));
    let only: Option<String> = args.next();
    let mut rng = Rng::new(1);

    let (sparse, width, height, source) = match common::load_kitti("000001") {
        Some(frame) => {
            let projector =
                Projector::new(&frame.calib, frame.width, frame.height, ProjectionConfig::default())
                    .expect("projector");
            let mut scan = projector.scan_buffer(frame.scan.len());
            let (med, p10, p90) = time_ms(runs, || {
                projector.project(&frame.scan, &mut scan).expect("project");
            });
            println!(
                "projection of {} points ({} kept): median {med:.3} ms (p10 {p10:.3}, p90 {p90:.3})",
                frame.scan.len(),
                scan.points().len()
            );
            let mut sparse = vec![0.0f32; frame.width * frame.height];
            for i in rng.choose(scan.points().len(), points) {
                let p = scan.points()[i];
                sparse[p.pixel as usize] = p.depth;
            }
            (sparse, frame.width, frame.height, "KITTI object 000001")
        }
        None => {
            let (w, h) = (1242, 375);
            let dense = common::synthetic_depth(w, h, 721.5);
            let mut sparse = vec![0.0f32; w * h];
            for i in rng.choose(w * h, points) {
                sparse[i] = dense[i];
            }
            (sparse, w, h, "synthetic scene (no KITTI sample)")
        }
    };
    println!("{source}: {width}x{height}, {points} guidance points, {runs} runs per variant");

    let mut prefiller = Prefiller::new(width, height).expect("prefiller");
    let mut depth = vec![0.0f32; width * height];
    let mut disparity = vec![0.0f32; width * height];
    let fb = StereoCalibration::kitti_default().focal_baseline() as f32;
    for method in PrefillMethod::ALL.into_iter().filter(|m| only.as_deref().is_none_or(|o| o == m.name())) {
        let config = PrefillConfig { method, ..Default::default() };
        let (med, p10, p90) = time_ms(runs, || {
            prefiller.prefill(&config, &sparse, &mut depth).expect("prefill");
            depth_to_disparity(&depth, fb, &mut disparity);
        });
        let default = if method == PrefillMethod::default() { "  (default)" } else { "" };
        println!("{:<20} median {med:6.3} ms  (p10 {p10:.3}, p90 {p90:.3}){default}", method.name());
    }
    // The network's start at the feature grid (graftd's default `network_init`): what runs
    // before the encoder instead of the full-resolution pre-fill.
    if only.as_deref().is_none_or(|o| o == "feature_grid") {
        let padding = Padding::new(width, height, 32);
        let (pw, ph) = (padding.padded_width(), padding.padded_height());
        let mut grid = GridPrefill::new(pw, ph, 16);
        let mut init = vec![0.0f32; (pw / 16) * (ph / 16)];
        let (med, p10, p90) = time_ms(runs, || {
            grid.clear();
            grid.add_map(&sparse, width, padding.left, padding.top);
            grid.finish(fb, &mut init);
        });
        println!(
            "{:<20} median {med:6.3} ms  (p10 {p10:.3}, p90 {p90:.3})  (feature grid only)",
            "feature_grid"
        );
    }
}
