//! Statistics of a synthetic dataset: depth and disparity ranges, sky and occlusion
//! fractions, LiDAR points, and the sizes of the paper's sparsity settings.
//!
//! `cargo run --release -p graft-sim --example stats -- [FRAMES] [SEED]`

use graft_dataset::{project_scan, Sparsity};
use graft_sim::{SceneConfig, Simulator};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let frames: u64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(20);
    let seed: u64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(0);
    let sim = Simulator::new(SceneConfig::default().with_seed(seed))?;
    // Disparity histogram bins (px): < 5, 5-20, 20-50, 50-100, 100-150, >= 150.
    let edges = [5.0, 20.0, 50.0, 100.0, 150.0, f32::INFINITY];
    let mut hist = [0usize; 6];
    let (mut valid, mut sky, mut occluded, mut max_d, mut min_z, mut max_z) =
        (0usize, 0usize, 0usize, 0f32, f32::MAX, 0f32);
    let (mut scan, mut in_view) = (0usize, 0usize);
    let mut settings = vec![0usize; Sparsity::PAPER.len()];
    for index in 0..frames {
        let frame = sim.render(index);
        let gt = frame.truth.as_ref().expect("rendered frames have ground truth");
        for (&d, &z) in gt.disparity.as_slice().iter().zip(gt.depth.as_slice()) {
            if d <= 0.0 {
                sky += 1;
                continue;
            }
            valid += 1;
            max_d = max_d.max(d);
            min_z = min_z.min(z);
            max_z = max_z.max(z);
            hist[edges.iter().position(|&e| d < e).unwrap_or(5)] += 1;
        }
        occluded += gt.occlusion.as_ref().map_or(0, |o| o.as_slice().iter().filter(|&&x| x != 0).count());
        scan += frame.scan.len();
        in_view += project_scan(&frame.scan.points, &frame.calib, frame.width(), frame.height()).len();
        for (count, s) in settings.iter_mut().zip(Sparsity::PAPER) {
            *count += s.sample(&frame, index).len();
        }
    }
    let all = (valid + sky) as f64;
    let n = frames.max(1) as f64;
    println!("{frames} frames, seed {seed}");
    println!("depth {min_z:.2}..{max_z:.1} m, disparity up to {max_d:.1} px");
    println!(
        "disparity <5 / 5-20 / 20-50 / 50-100 / 100-150 / >=150 px: {}",
        hist.iter().map(|&h| format!("{:.1}%", 100.0 * h as f64 / all)).collect::<Vec<_>>().join(" / ")
    );
    println!(
        "sky {:.1}%, occluded in the right view {:.1}% of valid",
        100.0 * sky as f64 / all,
        100.0 * occluded as f64 / valid as f64
    );
    println!("LiDAR {:.0} points/scan, {:.0} in the image", scan as f64 / n, in_view as f64 / n);
    for (count, s) in settings.iter().zip(Sparsity::PAPER) {
        println!("  {s}: {:.0} points/frame", *count as f64 / n);
    }
    Ok(())
}
