//! Hostile files given to `graft-bag replay` as a process, under a 2 GiB address-space limit:
//! each ends with a clear error (exit status 1, not a panic or an abort) before any graftd
//! is needed, and a declared size never turns into an allocation.

mod common;

use common::{graft_bag, scratch};
use graft_bag::convert::{self, header};
use graft_bag::msg::{self, TfMessage};
use graft_bag::schema;
use graft_bag::write::BagWriter;
use graft_client::schemas::{LidarPoint, PixelEncoding, StereoCalibration};
use std::path::Path;
use std::process::Command;

/// The address space graft-bag may use: far below what any hostile size below claims.
const ADDRESS_SPACE: u64 = 2 << 30;

/// `graft-bag replay file` under the limit; its exit code and stderr.
fn replay(file: &Path) -> (Option<i32>, String) {
    let out = Command::new("prlimit")
        .arg(format!("--as={ADDRESS_SPACE}"))
        .arg("--")
        .arg(graft_bag())
        .arg("replay")
        .arg(file)
        .arg("--out")
        .arg(file.with_extension("out.mcap"))
        .output()
        .expect("prlimit (util-linux) runs");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn refused_with(file: &Path, words: &[&str]) {
    let (code, stderr) = replay(file);
    assert_eq!(code, Some(1), "{}: exit {code:?} (101 is a panic, none a signal):\n{stderr}", file.display());
    for word in words {
        assert!(stderr.contains(word), "{}: `{word}` not in:\n{stderr}", file.display());
    }
}

fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut out = vec![opcode];
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    out
}

fn string(s: &str) -> Vec<u8> {
    let mut out = (s.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(s.as_bytes());
    out
}

/// An MCAP file whose one uncompressed chunk holds a record claiming `claim` bytes.
fn chunk_claiming(claim: u64) -> Vec<u8> {
    let mut inner = vec![mcap::records::op::MESSAGE];
    inner.extend_from_slice(&claim.to_le_bytes());
    inner.extend_from_slice(&[0; 32]);
    let mut body = Vec::new();
    body.extend_from_slice(&0u64.to_le_bytes()); // message start time
    body.extend_from_slice(&0u64.to_le_bytes()); // message end time
    body.extend_from_slice(&(inner.len() as u64).to_le_bytes()); // uncompressed size
    body.extend_from_slice(&0u32.to_le_bytes()); // uncompressed crc (0: none)
    body.extend_from_slice(&string("")); // compression: none
    body.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    body.extend_from_slice(&inner);
    let mut file = mcap::MAGIC.to_vec();
    let mut header = string("");
    header.extend_from_slice(&string(""));
    file.extend(record(mcap::records::op::HEADER, &header));
    file.extend(record(mcap::records::op::CHUNK, &body));
    file.extend(record(mcap::records::op::DATA_END, &0u32.to_le_bytes()));
    file
}

#[test]
fn records_claiming_huge_lengths_are_damage_not_a_panic_an_abort_or_gigabytes() {
    let dir = scratch("hostile-records");
    // The review's 41 bytes: a top-level record of u64::MAX bytes.
    let mut top = b"\x89MCAP0\r\n\x01".to_vec();
    top.extend_from_slice(&[0xff; 8]);
    top.extend_from_slice(&[0; 16]);
    top.extend_from_slice(b"\x89MCAP0\r\n");
    let path = dir.join("top.mcap");
    std::fs::write(&path, &top).unwrap();
    refused_with(&path, &["truncated or damaged"]);
    // A small schema record whose name claims 4 GiB (found by fuzzing: mcap's own record
    // parser reserved the declared length).
    let mut schema = 1u16.to_le_bytes().to_vec();
    schema.extend_from_slice(&u32::MAX.to_le_bytes());
    schema.extend_from_slice(b"sensor_msgs/msg/Image");
    let mut file = mcap::MAGIC.to_vec();
    let mut header = string("");
    header.extend_from_slice(&string(""));
    file.extend(record(mcap::records::op::HEADER, &header));
    file.extend(record(mcap::records::op::SCHEMA, &schema));
    let path = dir.join("schema-name-4gib.mcap");
    std::fs::write(&path, &file).unwrap();
    refused_with(&path, &["truncated or damaged", "schema record is malformed"]);
    for (name, claim) in [("max", u64::MAX), ("2p63", 1 << 63), ("1tib", 1 << 40), ("6gib", 6 << 30)] {
        let path = dir.join(format!("chunk-{name}.mcap"));
        std::fs::write(&path, chunk_claiming(claim)).unwrap();
        refused_with(&path, &["truncated or damaged"]);
    }
}

#[test]
fn the_reader_stops_at_any_record_over_its_cap_before_allocating_it() {
    use graft_bag::mcap_read::{for_each_message, Stop, MAX_RECORD_BYTES};
    for claim in [u64::MAX, 1 << 63, 1 << 40, 6 << 30, MAX_RECORD_BYTES as u64 + 1] {
        let result = for_each_message::<()>(&chunk_claiming(claim), |_, _| Ok(()));
        assert!(matches!(result, Err(Stop::Damaged(_))), "a claim of {claim} bytes: {result:?}");
    }
    for text in [&b"hello, this is not a bag\n"[..], b""] {
        let result = for_each_message::<()>(text, |_, _| Ok(()));
        assert!(matches!(result, Err(Stop::NotMcap(_))), "{text:?}: {result:?}");
    }
}

#[test]
fn files_that_are_not_bags_are_named_for_what_they_are() {
    let dir = scratch("hostile-kinds");
    let cases: [(&str, &[u8], &[&str]); 3] = [
        ("notes.txt", b"hello, this is not a bag\n", &["is not an MCAP file"]),
        ("empty.mcap", b"", &["is not an MCAP file", "empty"]),
        ("broken.db3", b"SQLite format 3\0\x10\x00\x01\x01", &["not a readable rosbag2 sqlite3 file"]),
    ];
    for (name, bytes, words) in cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        refused_with(&path, words);
        let (_, stderr) = replay(&path);
        assert!(!stderr.contains("truncated"), "{name} called truncated:\n{stderr}");
    }
}

/// KITTI's rig scaled to 64 x 32.
fn small_calib() -> StereoCalibration {
    let mut c = StereoCalibration::kitti_default();
    for p in [&mut c.p_left, &mut c.p_right] {
        for col in 0..4 {
            p[(0, col)] *= 0.05;
            p[(1, col)] *= 0.05;
        }
    }
    c
}

#[test]
fn hostile_messages_are_skipped_by_name_without_allocating_what_they_declare() {
    let dir = scratch("hostile-messages");
    let path = dir.join("messages.mcap");
    let mut bag = BagWriter::create(&path).unwrap();
    let c = small_calib();
    let (w, h) = (64, 32);
    let (li, ri) = convert::camera_infos(header(0, "camera_left"), header(0, "camera_right"), &c, w, h);
    bag.write("/camera/left/camera_info", &schema::CAMERA_INFO, 0, &li).unwrap();
    bag.write("/camera/right/camera_info", &schema::CAMERA_INFO, 0, &ri).unwrap();
    let tf = TfMessage { transforms: vec![convert::lidar_transform(header(0, "camera_left"), "lidar", &c)] };
    bag.write("/tf_static", &schema::TF_MESSAGE, 0, &tf).unwrap();
    // A calibration that graftd would refuse (a NaN): skipped, not replayed.
    let mut cal = convert::calibration_msg(header(0, "camera_left"), &c);
    cal.p_left[0] = f64::NAN;
    bag.write("/graft/calibration", &schema::CALIBRATION, 0, &cal).unwrap();
    // A left image whose pixel bytes declare 4 GiB (the last field: patch its length).
    let img = convert::ros_image(header(1, "camera_left"), PixelEncoding::Mono8, 2, 2, &[1, 2, 3, 4]);
    let mut bytes = msg::encode(&img).unwrap();
    let n = bytes.len();
    assert_eq!(bytes[n - 8..n - 4], 4u32.to_le_bytes(), "the data length precedes the 4 pixels");
    bytes[n - 8..n - 4].copy_from_slice(&u32::MAX.to_le_bytes());
    bag.write_raw("/camera/left/image_rect", &schema::IMAGE, 1, &bytes).unwrap();
    let right = convert::ros_image(header(1, "camera_right"), PixelEncoding::Mono8, 2, 2, &[1, 2, 3, 4]);
    bag.write("/camera/right/image_rect", &schema::IMAGE, 1, &right).unwrap();
    // A cloud of 2^30 x 2^30 points with row_step 0 in a few bytes.
    let mut cloud = convert::lidar_cloud(header(1, "lidar"), &[LidarPoint::default(); 4]);
    (cloud.width, cloud.height, cloud.row_step) = (1 << 30, 1 << 30, 0);
    bag.write("/lidar/points", &schema::POINT_CLOUD2, 1, &cloud).unwrap();
    // A usable scan after it (its frame_id names the LiDAR for the calibration).
    let cloud = convert::lidar_cloud(header(2, "lidar"), &[LidarPoint::default(); 4]);
    bag.write("/lidar/points", &schema::POINT_CLOUD2, 2, &cloud).unwrap();
    bag.finish().unwrap();

    refused_with(
        &path,
        &[
            "skipped: /camera/left/image_rect message #0: ends at byte",
            "skipped: /lidar/points message #0",
            "overflow",
            "skipped: /graft/calibration message #0: the calibration is degenerate",
            "no usable frame",
        ],
    );
}

#[test]
fn one_big_scan_near_many_image_pairs_is_shared_not_copied_per_frame() {
    let dir = scratch("hostile-shared-scan");
    let path = dir.join("shared.mcap");
    let mut bag = BagWriter::create(&path).unwrap();
    let c = small_calib();
    bag.write(
        "/graft/calibration",
        &schema::CALIBRATION,
        0,
        &convert::calibration_msg(header(0, "camera_left"), &c),
    )
    .unwrap();
    let scan = vec![LidarPoint { x: 10.0, y: 0.0, z: 0.0, intensity: 0.0 }; 1 << 20];
    bag.write("/lidar/points", &schema::POINT_CLOUD2, 0, &convert::lidar_cloud(header(0, "lidar"), &scan))
        .unwrap();
    const PAIRS: u64 = 150;
    for i in 0..PAIRS {
        let stamp = i * 200_000; // 0.2 ms apart: every pair within 50 ms of the scan
        for (topic, frame) in
            [("/camera/left/image_rect", "camera_left"), ("/camera/right/image_rect", "camera_right")]
        {
            let img = convert::ros_image(header(stamp, frame), PixelEncoding::Mono8, 2, 2, &[1, 2, 3, 4]);
            bag.write(topic, &schema::IMAGE, stamp, &img).unwrap();
        }
    }
    bag.finish().unwrap();
    let inputs = graft_bag::read::read_bag(&path, &Default::default(), None).unwrap();
    assert_eq!(inputs.frames.len(), PAIRS as usize);
    let first = inputs.frames[0].lidar.as_ref().expect("the scan is near every pair");
    assert_eq!(first.points.len(), 1 << 20);
    for frame in &inputs.frames {
        assert!(std::sync::Arc::ptr_eq(first, frame.lidar.as_ref().unwrap()), "a copy of the scan per frame");
    }
}
