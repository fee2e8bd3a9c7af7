//! Times the Rust half of upsampling alone (convex combination + x2 upscale into a
//! 1242x375 frame) on synthetic logits, on one core:
//!
//! ```text
//! cargo run --release -p graft-engine --example convex_timing [-- RUNS [S]]
//! ```

use graft_engine::engine::convex::ConvexUpsampler;
use graft_engine::engine::image::Padding;
use std::time::Instant;

fn main() {
    let runs: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(200);
    let s: usize = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(2);
    // s = 1: the convex part alone, on the same 24x78 grid (a 624x192 network frame).
    let (w, h, f, multiple) = if s == 1 { (624, 192, 8, 8) } else { (1242, 375, 8, 32) };
    let padding = Padding::new(w, h, multiple);
    let (fh, fw) = (padding.padded_height() / (f * s), padding.padded_width() / (f * s));
    let disp: Vec<f32> = (0..fh * fw).map(|i| 2.0 + (i % 7) as f32 * 0.3).collect();
    let mask: Vec<f32> =
        (0..9 * f * f * fh * fw).map(|i| ((i * 2_654_435_761) % 1000) as f32 / 250.0 - 2.0).collect();
    let mut out = vec![0.0f32; w * h];
    let mut upsampler = ConvexUpsampler::new(fh, fw, f, s);
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        upsampler.upsample(&disp, &mask, &padding, &mut out, None);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "convex + x2 into {w}x{h}: median {:.3} ms, p90 {:.3} ms ({runs} runs)",
        times[runs / 2],
        times[runs * 9 / 10]
    );
}
