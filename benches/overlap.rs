//! Can the neural pre-fill and the encoder overlap on 2 cores?
//!
//! With `--guidance neural` and a late-fusion model neither needs the other: graftd runs the
//! pre-fill graph, then the encoder, each with 2 intra-op threads. The alternative is one
//! intra-op thread each, side by side on two threads (no oversubscription). This bench runs
//! both schedules interleaved, round by round, on the same KITTI-size inputs, and prints the
//! median, p90, p99 and max of the wall time until both are done.
//!
//! ```text
//! cargo bench --bench overlap                    # 200 rounds of each
//! cargo bench --bench overlap -- --rounds 50 --json out/overlap.json
//! ```
//!
//! Uses `models/default` (override with `GRAFT_BENCH_MODEL=DIR`) and `models/prefill`.
//! (An early-fusion model cannot overlap: its encoder takes the pre-fill's XYZ.)

use anyhow::{Context, Result};
use graft_engine::engine::network::{Bound, Network};
use graft_engine::engine::neural::{self, NeuralPrefill};
use graft_engine::{ModelSpec, SessionOptions};
use std::path::PathBuf;
use std::time::Instant;

/// KITTI's frame, padded to the models' multiple of 32.
const HEIGHT: usize = 384;
const WIDTH: usize = 1248;

struct Stages {
    prefill: NeuralPrefill,
    network: Network,
    bound: Bound,
}

impl Stages {
    fn load(threads: usize) -> Result<Self> {
        let options = SessionOptions { intra_threads: threads };
        let dir = std::env::var_os("GRAFT_BENCH_MODEL")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models/default")));
        let spec = ModelSpec::load(&dir).with_context(|| format!("model {}", dir.display()))?;
        anyhow::ensure!(spec.input.extra_channels == 0, "an early-fusion model's encoder needs the pre-fill");
        let network = Network::load(spec, options)?;
        let mut bound = network.prepare(HEIGHT, WIDTH)?;
        for name in ["left", "right"] {
            if let Some(input) = bound.image_input(name) {
                for (i, v) in input.iter_mut().enumerate() {
                    *v = ((i * 2_654_435_761) % 255) as f32 / 127.5 - 1.0;
                }
            }
        }
        let mut prefill = NeuralPrefill::load(&neural::default_dir(), options)?;
        prefill.prepare(HEIGHT, WIDTH)?;
        let (image, sparse) = prefill.inputs_mut()?;
        for (i, v) in image.iter_mut().enumerate() {
            *v = ((i * 2_654_435_761) % 255) as f32;
        }
        // ~300 points, as the paper's setting
        for (i, v) in sparse.iter_mut().enumerate() {
            *v = if i % 1597 == 0 { 5.0 + (i % 61) as f32 } else { 0.0 };
        }
        Ok(Self { prefill, network, bound })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Schedule {
    /// Pre-fill, then encoder, each with 2 intra-op threads (graftd today).
    Sequential,
    /// Pre-fill on a second thread while the encoder runs, 1 intra-op thread each.
    SideBySide,
}

/// Wall times of one round, ms: until both are done, the pre-fill's, the encoder's.
fn run_once(schedule: Schedule, s: &mut Stages) -> Result<[f64; 3]> {
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let start = Instant::now();
    let (prefill_ms, encoder_ms) = match schedule {
        Schedule::Sequential => {
            s.prefill.run()?;
            let prefill_ms = ms(start);
            let encoder_start = Instant::now();
            s.network.encode(&mut s.bound)?;
            (prefill_ms, ms(encoder_start))
        }
        Schedule::SideBySide => {
            let Stages { prefill, network, bound } = s;
            std::thread::scope(|scope| -> Result<(f64, f64)> {
                let worker = scope.spawn(|| {
                    let t = Instant::now();
                    prefill.run().map(|_| ms(t))
                });
                let t = Instant::now();
                network.encode(bound)?;
                let encoder_ms = ms(t);
                let prefill_ms = worker.join().map_err(|_| anyhow::anyhow!("pre-fill thread panicked"))??;
                Ok((prefill_ms, encoder_ms))
            })?
        }
    };
    Ok([ms(start), prefill_ms, encoder_ms])
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> Result<()> {
    let mut rounds = 200usize;
    let mut json: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--rounds" => rounds = args.next().context("--rounds N")?.parse()?,
            "--json" => json = Some(args.next().context("--json FILE")?.into()),
            _ => {} // cargo bench passes --bench
        }
    }
    let mut sequential = Stages::load(2)?;
    let mut side = Stages::load(1)?;
    let mut times: [[Vec<f64>; 3]; 2] = Default::default();
    for _ in 0..5 {
        run_once(Schedule::Sequential, &mut sequential)?;
        run_once(Schedule::SideBySide, &mut side)?;
    }
    for _ in 0..rounds {
        for (schedule, stages, t) in
            [(Schedule::Sequential, &mut sequential, 0), (Schedule::SideBySide, &mut side, 1)]
        {
            for (series, v) in times[t].iter_mut().zip(run_once(schedule, stages)?) {
                series.push(v);
            }
        }
    }
    let mut report = serde_json::Map::new();
    println!("pre-fill + encoder at {WIDTH}x{HEIGHT}, {rounds} rounds each, interleaved (ms)");
    println!("| schedule | both done: median | p90 | p99 | max | pre-fill median | encoder median |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for (schedule, t) in [Schedule::Sequential, Schedule::SideBySide].into_iter().zip(&mut times) {
        for series in t.iter_mut() {
            series.sort_by(f64::total_cmp);
        }
        let total = &t[0];
        let (p50, p90, p99, max) =
            (quantile(total, 0.5), quantile(total, 0.9), quantile(total, 0.99), total[total.len() - 1]);
        let (prefill, encoder) = (quantile(&t[1], 0.5), quantile(&t[2], 0.5));
        println!(
            "| {schedule:?} | {p50:.2} | {p90:.2} | {p99:.2} | {max:.2} | {prefill:.2} | {encoder:.2} |"
        );
        report.insert(
            format!("{schedule:?}"),
            serde_json::json!({"median_ms": p50, "p90_ms": p90, "p99_ms": p99, "max_ms": max,
                               "prefill_median_ms": prefill, "encoder_median_ms": encoder}),
        );
    }
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
    }
    Ok(())
}
