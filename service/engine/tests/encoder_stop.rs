//! An encoder run that passes its time is stopped by the watchdog (ONNX Runtime's
//! run-options terminate flag), and the flag does not outlive the watch: the next runs go
//! through. Real ONNX Runtime sessions on the committed golden and default models.

use graft_engine::engine::network::{Bound, Network};
use graft_engine::engine::stopper::RunEnd;
use graft_engine::{ModelSpec, SessionOptions};
use std::path::Path;
use std::time::{Duration, Instant};

fn network(model: &str, width: usize, height: usize) -> (Network, Bound) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models").join(model);
    let spec = ModelSpec::load(&dir).unwrap_or_else(|e| panic!("model {}: {e}", dir.display()));
    let multiple = spec.input.pad_multiple;
    let network = Network::load(spec, SessionOptions { intra_threads: 1 }).expect("load");
    let mut bound = network
        .prepare(height.div_ceil(multiple) * multiple, width.div_ceil(multiple) * multiple)
        .expect("prepare");
    for name in ["left", "right"] {
        if let Some(input) = bound.image_input(name) {
            for (i, v) in input.iter_mut().enumerate() {
                *v = ((i * 2_654_435_761) % 255) as f32;
            }
        }
    }
    (network, bound)
}

#[test]
fn a_passed_time_stops_the_encoder_and_the_next_runs_go_through() {
    let (mut network, mut bound) = network("golden", 320, 96);
    assert_eq!(network.encode_until(&mut bound, Some(Instant::now())).unwrap(), RunEnd::Stopped);
    // the flag was cleared: an unwatched run, a watched one with time to spare, and steps
    assert_eq!(network.encode_until(&mut bound, None).unwrap(), RunEnd::Completed);
    network.step(&mut bound).expect("a step after a stopped encoder");
    let later = Instant::now() + Duration::from_secs(60);
    assert_eq!(network.encode_until(&mut bound, Some(later)).unwrap(), RunEnd::Completed);
    network.step(&mut bound).expect("a step after a watched encoder");
    // and stopped again, the same network
    assert_eq!(network.encode_until(&mut bound, Some(Instant::now())).unwrap(), RunEnd::Stopped);
    network.encode(&mut bound).expect("encode");
}

/// The watchdog stops a run already under way: the default model's encoder at KITTI size
/// takes 15-45 ms on the 2-core machines this runs on (micro bench), and is given 1 ms.
#[test]
fn the_watchdog_stops_a_run_under_way() {
    let (mut network, mut bound) = network("default", 1242, 375);
    network.encode(&mut bound).expect("warm-up");
    let start = Instant::now();
    let end = network.encode_until(&mut bound, Some(start + Duration::from_millis(1))).unwrap();
    assert_eq!(end, RunEnd::Stopped, "after {:?}", start.elapsed());
    assert_eq!(network.encode_until(&mut bound, None).unwrap(), RunEnd::Completed);
}
