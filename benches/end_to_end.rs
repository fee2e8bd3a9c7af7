//! End-to-end latency of a real `graftd` process: a simulated rig publishes `graft-sim` frames
//! at 10 Hz over iceoryx2, a subscriber measures frame-set-complete → result-received.
//!
//! ```text
//! cargo bench --bench end_to_end -- [--frames N] [--budget-ms B] [--load] [--check] [--json FILE]
//!                                   [--model DIR] [--points N] [--rate-hz R] [--guidance G]
//!                                   [--slow-cpu SHARE] [--graftd-log FILE]
//!                                   [--sample-every-s S [--warm-up-s W]]
//! ```
//! Prints p50/p90/p99/p99.9/max latency, deadline-miss rate, iterations, per-stage medians,
//! graftd's CPU time per frame, peak RSS and drops. `--load` runs a competing busy process on
//! the machine; `--slow-cpu 0.4` emulates a slower machine (`graft_rig::slow_cpu`: each core keeps
//! 40 % of its time for graftd, the rig and this process; needs root); `--check` exits non-zero if p99.9 exceeds the budget or misses exceed 0.1%.
//! `--sample-every-s` samples graftd's resident memory and the domain's files in `/dev/shm`
//! and `/tmp/iceoryx2` as it runs (the soak, `scripts/soak.sh`): their spread after
//! `--warm-up-s` says whether anything grows.

use anyhow::{bail, Context, Result};
use clap::Parser;
use graft_client::schemas::time::monotonic_ns;
use graft_client::testing::ShmDomain;
use graft_client::{DisparitySubscriber, GraftNode};
use graft_harness::GraftdCommand;
use graft_rig::rig::{render_frames, spawn_rig};
use graft_rig::slow_cpu::SlowCpu;
use graft_sim::SceneConfig;
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
struct Args {
    #[arg(long, default_value_t = 1000)]
    frames: u64,
    #[arg(long, default_value_t = 100.0)]
    budget_ms: f64,
    /// Run a competing busy process beside graftd.
    #[arg(long)]
    load: bool,
    /// Exit non-zero if p99.9 > budget or deadline misses > 0.1%.
    #[arg(long)]
    check: bool,
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long, default_value_t = 300)]
    points: usize,
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    #[arg(long, default_value_t = 8)]
    scenes: usize,
    /// graftd's `engine.guidance` (none, naive, ipbasic, neural).
    #[arg(long, default_value = "ipbasic")]
    guidance: String,
    /// A graftd.toml for graftd (`--config`), e.g. to compare `engine.pixel_threads`; the
    /// options above override its fields.
    #[arg(long)]
    graftd_config: Option<PathBuf>,
    /// Emulate a slower machine: leave this share of each core's time to the bench, the rig
    /// and graftd (`graft_rig::slow_cpu`; 0.4 ~ a 2.5-3x slower 2-core VM; needs root).
    #[arg(long)]
    slow_cpu: Option<f64>,
    /// Write graftd's whole log here (set RUST_LOG=debug for its per-frame lines).
    #[arg(long)]
    graftd_log: Option<PathBuf>,
    /// Sample graftd's RSS and the domain's shared-memory files this often (0: never).
    #[arg(long, default_value_t = 0.0)]
    sample_every_s: f64,
    /// Samples before this much time are warm-up: not in the spreads.
    #[arg(long, default_value_t = 30.0)]
    warm_up_s: f64,
}

/// One soak sample: seconds since the rig started, graftd's RSS (KiB), the domain's files and
/// their bytes.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at_s: f64,
    rss_kib: u64,
    files: usize,
    bytes: u64,
}

fn sample(pid: u32, prefix: &str, started: Instant) -> Option<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib =
        status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    let files = graft_client::testing::leftovers(prefix);
    let bytes =
        files.iter().filter_map(|f| std::fs::metadata(f).ok()).filter(|m| m.is_file()).map(|m| m.len()).sum();
    Some(Sample { at_s: started.elapsed().as_secs_f64(), rss_kib, files: files.len(), bytes })
}

/// graftd's user + system CPU seconds and peak RSS (KiB) from /proc.
#[allow(unsafe_code)] // libc::sysconf
fn proc_usage(pid: u32) -> Option<(f64, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf(3) with a valid name only reads system configuration.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let hwm = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some((ticks / hz, hwm))
}

fn main() -> Result<()> {
    // cargo bench passes `--bench`; everything else is ours.
    let args = Args::parse_from(std::env::args().filter(|a| a != "--bench"));
    let domain = ShmDomain::new("bench_e2e");
    let model = args
        .model
        .clone()
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models/default")));
    if !model.join("model.json").exists() {
        bail!("no model at {} (pass --model DIR, e.g. models/golden)", model.display());
    }
    let config = SceneConfig::default().with_seed(11);
    let scenes = Arc::new(render_frames(&config, args.scenes.max(1), args.points)?);
    let mut graftd_args: Vec<String> = [
        "--shm-prefix",
        domain.prefix(),
        "--budget-ms",
        &args.budget_ms.to_string(),
        "--model",
        &model.display().to_string(),
        "--guidance",
        &args.guidance,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if let Some(config) = &args.graftd_config {
        graftd_args.extend(["--config".to_string(), config.display().to_string()]);
    }
    let mut busy = if args.load {
        Some(
            std::process::Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .context("load process")?,
        )
    } else {
        None
    };
    let slow = args.slow_cpu.map(SlowCpu::start).transpose().context("--slow-cpu")?;
    let mut graftd = GraftdCommand::new().args(&graftd_args).start()?;
    let node = GraftNode::builder().shm_prefix(domain.prefix()).name("bench-subscriber").create()?;
    let subscriber = DisparitySubscriber::builder().create(&node)?;
    let usage_start = proc_usage(graftd.pid());
    let rig = spawn_rig(domain.prefix().to_string(), scenes, args.frames, args.rate_hz);
    let rig_started = Instant::now();
    let sample_every = (args.sample_every_s > 0.0).then(|| Duration::from_secs_f64(args.sample_every_s));
    let mut samples = Vec::new();
    let mut next_sample = Instant::now();

    let mut latency_us = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?;
    let mut iterations = std::collections::BTreeMap::<u32, u64>::new();
    // Which results missed, by iterations done (0: the pre-fill, e.g. after a late encoder).
    let mut missed_at = std::collections::BTreeMap::<u32, u64>::new();
    // The first late results' latency and stages, to say where the time went.
    let mut late = Vec::new();
    let mut stages: [Vec<u32>; 6] = Default::default();
    let (mut received, mut missed) = (0u64, 0u64);
    let mut last_seen = Instant::now();
    while received < args.frames && last_seen.elapsed() < Duration::from_secs(5) {
        if sample_every.is_some_and(|_| Instant::now() >= next_sample) {
            next_sample += sample_every.unwrap_or_default();
            samples.extend(sample(graftd.pid(), domain.prefix(), rig_started));
        }
        let Some(result) = subscriber.wait(Duration::from_millis(200))? else { continue };
        let now = monotonic_ns();
        last_seen = Instant::now();
        let h = *result.header();
        drop(result);
        latency_us.record(now.saturating_sub(h.complete_stamp_ns) / 1000 + 1)?;
        *iterations.entry(h.iterations).or_default() += 1;
        let t = h.timings;
        for (v, x) in stages.iter_mut().zip([
            t.preprocess_us,
            t.projection_us,
            t.prefill_us,
            t.encoder_us,
            t.iterations_us,
            t.upsample_us,
        ]) {
            v.push(x);
        }
        if !h.deadline_held() {
            missed += 1;
            *missed_at.entry(h.iterations).or_default() += 1;
            if late.len() < 10 {
                let ms = |us: u32| f64::from(us) / 1e3;
                late.push(format!(
                    "frame {received}: latency {:.1} ms, {} iterations: preprocess {:.1}, prefill {:.1}, encoder {:.1}, \
iterations {:.1}, upsample {:.1}, publish {:.1}, graftd total {:.1}",
                    (now.saturating_sub(h.complete_stamp_ns)) as f64 / 1e6,
                    h.iterations,
                    ms(t.preprocess_us),
                    ms(t.prefill_us),
                    ms(t.encoder_us),
                    ms(t.iterations_us),
                    ms(t.upsample_us),
                    ms(t.publish_us),
                    ms(t.total_us),
                ));
            }
        }
        received += 1;
    }
    // No sample after this: the rig's ports are gone, and so are its files.
    rig.join().expect("rig thread")?;
    let usage_end = proc_usage(graftd.pid());
    drop(subscriber);
    drop(node);
    let (status, log) = graftd.stop()?;
    if let Some(path) = &args.graftd_log {
        std::fs::write(path, format!("{log}\n"))
            .with_context(|| format!("--graftd-log {}", path.display()))?;
    }
    if let Some(b) = busy.as_mut() {
        let _ = b.kill();
        let _ = b.wait();
    }
    let slow_share = slow.map(|s| s.share_left()); // stops the emulation
    let leftovers = domain.finish();
    if received == 0 {
        bail!("no result received; graftd {status}:\n{log}");
    }
    let q = |p: f64| latency_us.value_at_quantile(p) as f64 / 1e3;
    let median = |v: &mut Vec<u32>| {
        v.sort_unstable();
        v[v.len() / 2] as f64 / 1e3
    };
    let names = ["preprocess", "projection", "prefill", "encoder", "iterations", "upsample"];
    let stage_medians: Vec<(String, f64)> =
        names.iter().zip(stages.iter_mut()).map(|(n, v)| (n.to_string(), median(v))).collect();
    let cpu_per_frame_ms = match (usage_start, usage_end) {
        (Some((a, _)), Some((b, _))) => (b - a) / received as f64 * 1e3,
        _ => f64::NAN,
    };
    let peak_rss_mib = usage_end.map_or(f64::NAN, |(_, kib)| kib as f64 / 1024.0);
    // A counter of graftd's last stats line.
    let stat = |name: &str| {
        log.lines()
            .rev()
            .find(|l| l.contains(" stats "))
            .and_then(|l| l.split(&format!("{name}=")).nth(1))
            .and_then(|s| s.split_whitespace().next())
            .unwrap_or("?")
            .to_string()
    };
    let drops = stat("dropped");
    let encoder_stopped = stat("encoder_stopped");
    let first_step_stopped = stat("first_step_stopped");
    let (match_skipped, match_rested, match_fallback, match_rejected) = (
        stat("local_match_skipped"),
        stat("local_match_rested"),
        stat("local_match_fallback"),
        stat("local_match_rejected"),
    );
    let miss_rate = missed as f64 / received as f64 * 100.0;
    let iter_median = {
        let mut acc = 0;
        *iterations
            .iter()
            .find(|(_, c)| {
                acc += **c;
                acc * 2 >= received
            })
            .map(|(k, _)| k)
            .unwrap_or(&0)
    };
    println!(
        "end_to_end: {received}/{} frames, budget {} ms, load {}, {} cores{}",
        args.frames,
        args.budget_ms,
        args.load,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        slow_share.map_or(String::new(), |s| format!(", {:.0} % of each left (--slow-cpu)", 100.0 * s))
    );
    println!("| latency (complete → received) | p50 | p90 | p99 | p99.9 | max |");
    println!("|---|---|---|---|---|---|");
    println!(
        "| ms | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        q(0.5),
        q(0.9),
        q(0.99),
        q(0.999),
        latency_us.max() as f64 / 1e3
    );
    println!(
        "deadline misses: {missed} ({miss_rate:.2}%, by iterations {missed_at:?}); iterations: median {iter_median}, distribution {iterations:?}"
    );
    let encoded = stages[3].iter().filter(|&&us| us > 0).count();
    println!(
        "the encoder ran on {encoded} of {received} frames (stopped past its time on {encoder_stopped}; a first step tried and stopped on {first_step_stopped})"
    );
    println!(
        "local match: skipped on {match_skipped}, census fallback on {match_fallback}, rejected by the LiDAR check on {match_rejected}, rested after rejections on {match_rested} (graftd's counters)"
    );
    for line in &late {
        println!("  late: {line}");
    }
    println!(
        "stage medians (ms): {}",
        stage_medians.iter().map(|(n, v)| format!("{n} {v:.1}")).collect::<Vec<_>>().join(", ")
    );
    println!("graftd CPU time per frame {cpu_per_frame_ms:.1} ms, peak RSS {peak_rss_mib:.0} MiB, dropped inputs {drops}, graftd {status}");
    if !leftovers.is_empty() {
        eprintln!("warning: shared-memory files left behind: {leftovers:?}");
    }
    let warm: Vec<Sample> = samples.iter().copied().filter(|s| s.at_s >= args.warm_up_s).collect();
    let spread = |f: fn(&Sample) -> u64| {
        let (lo, hi) = warm.iter().map(f).fold((u64::MAX, 0), |(lo, hi), v| (lo.min(v), hi.max(v)));
        (!warm.is_empty()).then_some((lo, hi))
    };
    let rss = spread(|s| s.rss_kib);
    let shm_files = spread(|s| s.files as u64);
    let shm_bytes = spread(|s| s.bytes);
    if let (Some((rss_lo, rss_hi)), Some((files_lo, files_hi)), Some((bytes_lo, bytes_hi))) =
        (rss, shm_files, shm_bytes)
    {
        println!(
            "soak: {} samples after {:.0} s of warm-up: graftd RSS {:.1}-{:.1} MiB (spread {:.2} MB); shared-memory files {files_lo}-{files_hi}, {bytes_lo}-{bytes_hi} bytes; left behind at the end: {}",
            warm.len(),
            args.warm_up_s,
            rss_lo as f64 / 1024.0,
            rss_hi as f64 / 1024.0,
            (rss_hi - rss_lo) as f64 * 1024.0 / 1e6,
            leftovers.len()
        );
    }
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "frames_sent": args.frames, "frames_received": received, "budget_ms": args.budget_ms, "load": args.load, "slow_cpu_share_left": args.slow_cpu,
            "latency_ms": {"p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "p999": q(0.999), "max": latency_us.max() as f64 / 1e3},
            "deadline_misses": missed, "miss_rate_percent": miss_rate,
            "misses_by_iterations": missed_at.iter().map(|(k, v)| (k.to_string(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
            "iterations": iterations.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
            "iterations_median": iter_median,
            "stage_medians_ms": stage_medians.iter().map(|(n, v)| (n.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
            "cpu_ms_per_frame": cpu_per_frame_ms, "peak_rss_mib": peak_rss_mib, "dropped": drops,
            "encoder_stopped": encoder_stopped, "first_step_stopped": first_step_stopped,
            "local_match": {"skipped": match_skipped, "census_fallback": match_fallback, "rejected": match_rejected, "rested": match_rested},
            "soak": {
                "warm_up_s": args.warm_up_s,
                "samples": samples.iter().map(|s| serde_json::json!([s.at_s, s.rss_kib, s.files, s.bytes])).collect::<Vec<_>>(),
                "rss_spread_mb": rss.map(|(lo, hi)| (hi - lo) as f64 * 1024.0 / 1e6),
                "shm_files_spread": shm_files.map(|(lo, hi)| hi - lo),
                "shm_bytes_spread": shm_bytes.map(|(lo, hi)| hi - lo),
                "left_behind": leftovers.len(),
            },
        });
        std::fs::write(path, serde_json::to_string_pretty(&json)?)?;
    }
    if args.check && (q(0.999) > args.budget_ms || miss_rate > 0.1) {
        bail!(
            "budget check failed: p99.9 {:.1} ms (budget {} ms), misses {miss_rate:.2}%",
            q(0.999),
            args.budget_ms
        );
    }
    Ok(())
}
