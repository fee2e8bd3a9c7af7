//! A result consumer: waits for graftd's disparity results and turns each into metric depth,
//! as a planner or a logger would (zero-copy: the disparity is read in shared memory).
//!
//! ```text
//! cargo run --release --example consumer -- [--frames 10] [--png out/last.png]
//! ```

use anyhow::{bail, Result};
use clap::Parser;
use graft_client::{DisparitySubscriber, GraftNode};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
struct Args {
    /// Results to receive before exiting.
    #[arg(long, default_value_t = 10)]
    frames: u64,
    /// Give up when no result arrives for this long (seconds).
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Write the last result as a colourised PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// iceoryx2 domain; must match graftd's `service.shm_prefix`.
    #[arg(long)]
    shm_prefix: Option<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut node = GraftNode::builder().name("example-consumer");
    if let Some(prefix) = &args.shm_prefix {
        node = node.shm_prefix(prefix);
    }
    let node = node.create()?;
    let results = DisparitySubscriber::builder().create(&node)?;
    println!("consumer ready");

    let mut depth = Vec::new(); // reused: no allocation per frame after the first
    for _ in 0..args.frames {
        let Some(result) = results.wait(Duration::from_secs_f64(args.timeout_s))? else {
            bail!("no result within {} s: is graftd running with the same shm_prefix?", args.timeout_s);
        };
        let header = result.header();
        result.depth_into(&mut depth); // Z = f·T/d in metres; 0 where the disparity is invalid
        let mut valid: Vec<f32> = depth.iter().copied().filter(|z| *z > 0.0).collect();
        valid.sort_by(f32::total_cmp);
        let median = valid.get(valid.len() / 2).copied().unwrap_or(f32::NAN);
        println!(
            "frame {}: {} iterations, deadline held {}, status [{}], f {:.1} px, T {:.3} m, median depth {median:.2} m over {} pixels",
            header.frame_id,
            header.iterations,
            header.deadline_held(),
            header.status.names().collect::<Vec<_>>().join(" "),
            header.focal_px,
            header.baseline_m,
            valid.len()
        );
        if let Some(path) = &args.png {
            result.save_colorized_png(path)?;
        }
        // `result` is dropped here: the sample goes back to graftd's pool.
    }
    Ok(())
}
