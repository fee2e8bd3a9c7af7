//! The examples in `examples/` run as a user would run them: the producer feeds a real KITTI
//! frame to a real graftd, and the consumer receives depth from it.

mod common;

use common::{Deployment, Proc};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

/// An example's binary, built beside the tests by `cargo test`.
fn example_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().unwrap().parent().unwrap().join("examples").join(name);
    assert!(path.exists(), "{} missing: `cargo test` builds the examples", path.display());
    path
}

fn kitti_sample() -> PathBuf {
    let shared = std::env::var_os("GRAFT_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let path = shared.join("data/kitti-object-sample");
    assert!(path.exists(), "KITTI sample missing at {} (set GRAFT_SHARED_DIR)", path.display());
    path
}

#[test]
fn the_example_producer_and_consumer_get_depth_through_a_real_graftd() {
    let deployment = Deployment::start("examples", "");
    let prefix = deployment.domain.prefix();

    let mut consumer = Command::new(example_bin("consumer"));
    consumer.args(["--shm-prefix", prefix, "--frames", "3", "--timeout-s", "60"]);
    let mut consumer = Proc::spawn("consumer", consumer).unwrap();
    consumer.wait_for("consumer ready", Duration::from_secs(30)).unwrap();

    let mut producer = Command::new(example_bin("producer"));
    producer.arg("--kitti").arg(kitti_sample());
    producer.args(["--frame", "000001", "--frames", "40", "--rate-hz", "2", "--shm-prefix", prefix]);
    let mut producer = Proc::spawn("producer", producer).unwrap();

    let (status, log) = consumer.wait_exit(Duration::from_secs(120)).unwrap();
    producer.kill();
    let graftd_log = deployment.log();
    assert!(status.success(), "consumer failed:\n{log}\ngraftd:\n{graftd_log}");
    let frames: Vec<&str> = log.lines().filter(|l| l.starts_with("frame ")).collect();
    assert_eq!(frames.len(), 3, "{log}");
    for line in frames {
        // KITTI object 000001: f = 721.5377 px, baseline 0.533 m; guided by its own LiDAR.
        assert!(line.contains("f 721.5 px, T 0.533 m"), "calibration not applied: {line}");
        assert!(!line.contains("missing_calibration") && !line.contains("missing_lidar"), "{line}");
        let median: f32 =
            line.split("median depth ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
        assert!((3.0..60.0).contains(&median), "median depth {median} m on a street scene: {line}");
    }
    drop(producer);
    deployment.finish();
}
