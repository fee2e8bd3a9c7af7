//! `graft-bag record` of a live graft-sim drive (graft-rig → graftd), then `replay` of the
//! recording into the same graftd while a second recorder listens: the replayed inputs are
//! the recorded ones byte for byte. Real processes over real iceoryx2, one domain.

mod common;

use common::*;
use graft_bag::msg::{self, Calibration, Image, PointCloud2};
use graft_client::testing::ShmDomain;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const FRAMES: usize = 5;

/// Every message's payload, by topic, in file order.
fn payloads(path: &Path) -> BTreeMap<String, Vec<Vec<u8>>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        out.entry(m.channel.topic.clone()).or_default().push(m.data.into_owned());
    }
    out
}

fn images(bag: &BTreeMap<String, Vec<Vec<u8>>>, topic: &str) -> Vec<(String, u32, u32, u32, Vec<u8>)> {
    bag[topic]
        .iter()
        .map(|d| {
            let m: Image = msg::decode(d).unwrap();
            (m.encoding, m.width, m.height, m.step, m.data)
        })
        .collect()
}

fn clouds(bag: &BTreeMap<String, Vec<Vec<u8>>>) -> Vec<(Vec<msg::PointField>, u32, u32, Vec<u8>)> {
    bag["/lidar/points"]
        .iter()
        .map(|d| {
            let m: PointCloud2 = msg::decode(d).unwrap();
            (m.fields, m.width, m.point_step, m.data)
        })
        .collect()
}

fn recorder(domain: &ShmDomain, out: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(graft_bag());
    cmd.arg("record").arg("--out").arg(out).args(["--shm-prefix", domain.prefix()]).args(extra);
    let mut p = Proc::spawn("graft-bag record", cmd).unwrap();
    p.wait_for("graft-bag record ready", Duration::from_secs(30)).unwrap();
    p
}

#[test]
fn record_then_replay_reproduces_the_inputs_byte_for_byte() {
    let dir = scratch("record");
    let domain = ShmDomain::new("bag_record");
    let mut graftd = start_graftd(&domain, &dir);

    // 1. Record a live drive, inputs and results.
    let recorded = dir.join("recorded.mcap");
    let mut rec = recorder(&domain, &recorded, &[]);
    let mut rig = Command::new(workspace_bin("graft-rig"));
    rig.args([
        "--shm-prefix",
        domain.prefix(),
        "--width",
        &WIDTH.to_string(),
        "--height",
        &HEIGHT.to_string(),
    ])
    .args(["--frames", &FRAMES.to_string(), "--rate-hz", "5", "--scenes", "2"]);
    let (status, log) = Proc::spawn("graft-rig", rig).unwrap().wait_exit(Duration::from_secs(120)).unwrap();
    assert!(status.success(), "{log}");
    std::thread::sleep(Duration::from_millis(500));
    let (status, log) = rec.stop_within(Duration::from_secs(30)).unwrap();
    assert!(status.success() && log.contains("graft-bag record summary"), "{log}");

    // 2. Replay the recording into the same graftd, a second recorder taking the inputs.
    let again = dir.join("again.mcap");
    let mut rec = recorder(&domain, &again, &["--inputs"]);
    let out = dir.join("out.mcap");
    let replay =
        run_ok(Command::new(graft_bag()).arg("replay").arg(&recorded).arg("--out").arg(&out).args([
            "--rate",
            "max",
            "--shm-prefix",
            domain.prefix(),
        ]));
    let summary = String::from_utf8_lossy(&replay.stdout);
    assert!(summary.contains(&format!("frames out: {FRAMES}")), "{summary}");
    std::thread::sleep(Duration::from_millis(300));
    let (status, log) = rec.stop_within(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "{log}");

    let (a, b) = (payloads(&recorded), payloads(&again));
    for topic in ["/camera/left/image_rect", "/camera/right/image_rect"] {
        let (ia, ib) = (images(&a, topic), images(&b, topic));
        assert_eq!(ia.len(), FRAMES, "{topic}: every frame of the drive recorded");
        assert_eq!(ia[0].0, "rgb8");
        assert!(ia == ib, "{topic}: the replayed images differ from the recorded ones");
    }
    let (ca, cb) = (clouds(&a), clouds(&b));
    assert_eq!(ca.len(), FRAMES);
    assert!(ca.iter().all(|c| c.1 > 0), "scans carry points");
    assert!(ca == cb, "the replayed scans differ from the recorded ones");
    let calib = |bag: &BTreeMap<String, Vec<Vec<u8>>>| -> Calibration {
        msg::decode(&bag["/graft/calibration"][0]).unwrap()
    };
    let (ka, kb) = (calib(&a), calib(&b));
    assert_eq!(
        (ka.p_left, ka.p_right, ka.r0_rect, ka.velo_to_cam),
        (kb.p_left, kb.p_right, kb.r0_rect, kb.velo_to_cam),
        "calibration bit for bit"
    );

    // Both recordings and the replay output decode in the Python reader.
    let read = python_read(&recorded, &dir.join("py-recorded"));
    assert!(read["topics"]["/graft/disparity"]["count"].as_u64().unwrap() >= 1, "{}", read["topics"]);
    assert_eq!(read["topics"]["/camera/left/camera_info"]["count"], 1);
    let read = python_read(&out, &dir.join("py-out"));
    assert_eq!(read["topics"]["/graft/disparity"]["count"], FRAMES);

    let (status, log) = graftd.stop().unwrap();
    assert!(status.success(), "{log}");
    finish(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}
