//! The demo: `graftd`, a simulated rig publishing `graft-sim` frames at 10 Hz through
//! `graft-client`, and a subscriber that prints, per frame, iterations, end-to-end latency,
//! whether the deadline held and the error against the simulator's ground truth.

use anyhow::{bail, Result};
use clap::Parser;
use graft_client::schemas::time::monotonic_ns;
use graft_client::testing::ShmDomain;
use graft_client::{DisparitySubscriber, GraftNode};
use graft_harness::GraftdCommand;
use graft_rig::rig::{epe, render_frames, spawn_rig};
use graft_sim::SceneConfig;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "graftd + simulated camera/LiDAR rig + subscriber, end to end")]
struct Args {
    /// Frames to publish.
    #[arg(long, default_value_t = 30)]
    frames: u64,
    /// Publishing rate.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// LiDAR points per frame (random visible points of the 64-beam scan; 0 = all).
    #[arg(long, default_value_t = 300)]
    points: usize,
    /// Per-frame budget for graftd.
    #[arg(long, default_value_t = 100.0)]
    budget_ms: f64,
    /// Model directory (default: graftd's default model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Distinct scenes rendered up front and cycled through.
    #[arg(long, default_value_t = 6)]
    scenes: usize,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    #[arg(long, default_value_t = 1242)]
    width: u32,
    #[arg(long, default_value_t = 375)]
    height: u32,
    /// Where to write the last result as a colourised PNG and a KITTI disparity PNG.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let domain = ShmDomain::new("demo");
    let config = SceneConfig::default().with_size(args.width, args.height).with_seed(args.seed);
    let t = Instant::now();
    let frames = Arc::new(render_frames(&config, args.scenes.max(1), args.points)?);
    println!(
        "rendered {} scenes of {}x{} in {:.1} s",
        frames.len(),
        args.width,
        args.height,
        t.elapsed().as_secs_f64()
    );

    let mut graftd_args = vec!["--shm-prefix".to_string(), domain.prefix().to_string()];
    graftd_args.extend(["--budget-ms".to_string(), args.budget_ms.to_string()]);
    if let Some(model) = &args.model {
        graftd_args.extend(["--model".to_string(), model.display().to_string()]);
    }
    let mut graftd = GraftdCommand::new().args(&graftd_args).echo(true).start()?;

    let node = GraftNode::builder().shm_prefix(domain.prefix()).name("demo-subscriber").create()?;
    let subscriber = DisparitySubscriber::builder().create(&node)?;

    let rig = spawn_rig(domain.prefix().to_string(), frames.clone(), args.frames, args.rate_hz);

    println!(
        "{:>5} {:>5} {:>11} {:>9} {:>8} {:>8}  status",
        "frame", "iters", "latency_ms", "deadline", "EPE_px", ">3px_%"
    );
    let (mut received, mut held, mut last) = (0u64, 0u64, None);
    let mut epes = Vec::new();
    let quiet_limit = Duration::from_secs(5);
    let mut last_seen = Instant::now();
    while received < args.frames && last_seen.elapsed() < quiet_limit {
        let Some(result) = subscriber.wait(Duration::from_millis(200))? else {
            if rig.is_finished() && last_seen.elapsed() > Duration::from_secs(2) {
                break;
            }
            continue;
        };
        last_seen = Instant::now();
        let h = *result.header();
        let latency_ms = monotonic_ns().saturating_sub(h.left_stamp_ns) as f64 / 1e6;
        let scene = &frames[(h.frame_id as usize) % frames.len()].frame;
        let (e, bad) = epe(result.disparity(), scene).unwrap_or((f64::NAN, f64::NAN));
        epes.push(e);
        let status: Vec<&str> = h.status.names().collect();
        println!(
            "{:>5} {:>5} {:>11.1} {:>9} {:>8.2} {:>8.1}  {}",
            h.frame_id,
            h.iterations,
            latency_ms,
            if h.deadline_held() { "held" } else { "MISSED" },
            e,
            bad,
            status.join(",")
        );
        received += 1;
        held += h.deadline_held() as u64;
        last = Some((result.disparity().to_vec(), h));
        drop(result);
    }
    rig.join().expect("rig thread")?;
    // SIGINT: graftd logs its final stats line and exits cleanly.
    let (status, _) = graftd.stop()?;
    drop(subscriber);
    drop(node);

    if let Some((disparity, h)) = last {
        std::fs::create_dir_all(&args.out)?;
        let color = args.out.join("disparity_color.png");
        graft_client::colorize_disparity(&disparity, h.width, h.height, 96.0).save(&color)?;
        println!("wrote {}", color.display());
    }
    let mean_epe = epes.iter().filter(|e| e.is_finite()).sum::<f64>() / epes.len().max(1) as f64;
    println!(
        "{received}/{} frames received, deadline held on {held}, mean EPE {mean_epe:.2} px; graftd {status}",
        args.frames
    );
    let left = domain.finish();
    if !left.is_empty() {
        eprintln!("warning: shared-memory files left behind: {left:?}");
    }
    if received == 0 {
        bail!("no result received");
    }
    Ok(())
}
