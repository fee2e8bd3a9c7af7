//! `graft-slow-cpu`: runs a command on an emulated slower machine (`graft_rig::slow_cpu`): one
//! real-time duty-cycle thread per core leaves `--share-left` of each core's time to the
//! command. For benches and evals of slow 2-core VMs on a faster machine; needs root
//! (or CAP_SYS_NICE).
//!
//! ```text
//! graft-slow-cpu --share-left 0.4 -- target/release/graftd eval --dataset ... --budget-ms 100
//! ```

use anyhow::{Context, Result};
use clap::Parser;
use graft_rig::slow_cpu::SlowCpu;

#[derive(Parser)]
#[command(about = "Run a command with only a share of each core's time left to it")]
struct Args {
    /// The share of each core's time left to the command (0.4: a ~2.5-3x slower machine).
    #[arg(long, default_value_t = 0.4)]
    share_left: f64,
    /// The command and its arguments.
    #[arg(trailing_var_arg = true, required = true)]
    command: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let slow = SlowCpu::start(args.share_left).context("starting the slow-cpu emulation")?;
    eprintln!(
        "graft-slow-cpu: {:.0} % of each core left to `{}`",
        100.0 * slow.share_left(),
        args.command.join(" ")
    );
    let status = std::process::Command::new(&args.command[0])
        .args(&args.command[1..])
        .status()
        .with_context(|| format!("running {}", args.command[0]))?;
    drop(slow);
    std::process::exit(status.code().unwrap_or(1));
}
