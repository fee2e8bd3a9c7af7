//! `graft-rig`: a simulated camera + LiDAR rig as its own process, publishing `graft-sim`
//! frames through `graft-client` at a fixed rate. Stands in for real drivers in the
//! end-to-end tests, the benchmarks and for anyone trying graftd without sensors.

use anyhow::Result;
use clap::Parser;
use graft_client::GraftNode;
use graft_rig::rig::{render_frames, SimRig};
use graft_sim::SceneConfig;
use iceoryx2_bb_posix::signal::SignalHandler;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Cleanup {
    On,
    Off,
}

#[derive(Parser)]
#[command(about = "Publish simulated stereo + LiDAR frames to graftd")]
struct Args {
    /// Service name prefix.
    #[arg(long, default_value = "graft")]
    prefix: String,
    /// iceoryx2 domain (file prefix); must match graftd's.
    #[arg(long)]
    shm_prefix: Option<String>,
    /// Frames to publish (0 = until killed).
    #[arg(long, default_value_t = 0)]
    frames: u64,
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// LiDAR points per frame (random visible points of the 64-beam scan; 0 = all).
    #[arg(long, default_value_t = 300)]
    points: usize,
    /// Distinct scenes rendered up front and cycled through.
    #[arg(long, default_value_t = 4)]
    scenes: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value_t = 1242)]
    width: u32,
    #[arg(long, default_value_t = 375)]
    height: u32,
    /// First frame id.
    #[arg(long, default_value_t = 0)]
    start_id: u64,
    /// Put an absolute deadline this far after capture into each frame header (0 = none).
    #[arg(long, default_value_t = 0.0)]
    deadline_ms: f64,
    /// Do not publish the calibration (graftd must have it from its config).
    #[arg(long)]
    no_calibration: bool,
    /// Whether this process cleans up after dead iceoryx2 peers (`off`: leave it to graftd,
    /// as the crash tests check).
    #[arg(long, value_enum, default_value = "on")]
    dead_node_cleanup: Cleanup,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let config = SceneConfig::default().with_size(args.width, args.height).with_seed(args.seed);
    let frames = render_frames(&config, args.scenes.max(1), args.points)?;
    let cleanup = match args.dead_node_cleanup {
        Cleanup::On => graft_client::DeadNodeCleanup::OnCreationAndDrop,
        Cleanup::Off => graft_client::DeadNodeCleanup::Off,
    };
    let mut builder = GraftNode::builder().prefix(&args.prefix).name("graft-rig").dead_node_cleanup(cleanup);
    if let Some(shm) = &args.shm_prefix {
        builder = builder.shm_prefix(shm);
    }
    let node = builder.create()?;
    let rig = SimRig::connect(&node, args.width, args.height)?;
    if !args.no_calibration {
        rig.publish_calibration(&frames[0].frame)?;
    }
    println!(
        "graft-rig ready: {} scenes of {}x{}, {} points",
        frames.len(),
        args.width,
        args.height,
        args.points
    );
    let period = Duration::from_secs_f64(1.0 / args.rate_hz.max(0.1));
    let mut next = Instant::now();
    let mut sent = 0u64;
    // SIGINT and SIGTERM end the loop (iceoryx2's handler records them; the first call installs
    // it): the node is dropped, so no dead node is left for peers to clean up.
    let stop_requested = SignalHandler::termination_requested;
    stop_requested();
    while (args.frames == 0 || sent < args.frames) && !stop_requested() {
        let id = args.start_id + sent;
        let deadline = if args.deadline_ms > 0.0 {
            graft_client::schemas::time::monotonic_ns() + (args.deadline_ms * 1e6) as u64
        } else {
            0
        };
        rig.publish(&frames[(sent as usize) % frames.len()], id, deadline)?;
        rig.update_connections();
        sent += 1;
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    println!("graft-rig done: {sent} frames");
    Ok(())
}
