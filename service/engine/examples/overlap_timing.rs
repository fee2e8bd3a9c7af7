//! Issue 15, item 2: should the pre-fill run beside the encoder? Times, at KITTI size on the
//! 2 cores, the encoder and the neural pre-fill (the only pre-fill still long enough to
//! matter: graftd's default start at the feature grid takes ~0.6 ms) in sequence, each with 2
//! intra-op threads, against side by side on two threads with 1 intra-op thread each (no
//! oversubscription).
//!
//! ```text
//! cargo run --release -p graft-engine --example overlap_timing [-- RUNS (100)]
//! ```
//!
//! Prints median and p99 of both. Needs `models/prefill` (the neural pre-fill).

use graft_engine::engine::model::ModelSpec;
use graft_engine::engine::network::{Bound, Network};
use graft_engine::engine::neural::{default_dir, NeuralPrefill};
use graft_engine::runtime::SessionOptions;
use std::path::Path;
use std::time::Instant;

fn loaded(threads: usize, h: usize, w: usize) -> (Network, Bound, NeuralPrefill) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
    let options = SessionOptions { intra_threads: threads };
    let mut network = Network::load(ModelSpec::load(&dir).expect("model"), options).expect("network");
    let mut bound = network.prepare(h, w).expect("prepare");
    let mut neural = NeuralPrefill::load(&default_dir(), options).expect("models/prefill");
    neural.prepare(h, w).expect("prepare");
    for _ in 0..3 {
        network.encode(&mut bound).expect("encode");
        neural.run().expect("neural");
    }
    (network, bound, neural)
}

fn summary(mut ms: Vec<f64>) -> String {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    format!("median {:.1} ms, p99 {:.1} ms", at(0.5), at(0.99))
}

fn main() {
    let runs: usize = std::env::args().nth(1).map_or(100, |a| a.parse().expect("RUNS"));
    let (h, w) = (384, 1248); // 1242x375 padded to a multiple of 32
    let (mut network, mut bound, mut neural) = loaded(2, h, w);
    let (mut network1, mut bound1, mut neural1) = loaded(1, h, w);
    let (mut sequential, mut side_by_side) = (Vec::new(), Vec::new());
    // Interleaved, so both see the same machine.
    for _ in 0..runs {
        let t = Instant::now();
        neural.run().expect("neural");
        network.encode(&mut bound).expect("encode");
        sequential.push(t.elapsed().as_secs_f64() * 1e3);

        let t = Instant::now();
        std::thread::scope(|s| {
            s.spawn(|| neural1.run().map(|_| ()).expect("neural"));
            network1.encode(&mut bound1).expect("encode");
        });
        side_by_side.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!("neural pre-fill + encoder, {runs} runs at {w}x{h}:");
    println!("  in sequence, 2 intra-op threads each: {}", summary(sequential));
    println!("  side by side, 1 intra-op thread each:  {}", summary(side_by_side));
}
