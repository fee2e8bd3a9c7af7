//! graftd end to end across real processes over real iceoryx2 shared memory.

mod common;

use common::{assert_no_leftovers, Deployment, ShmDomain, HEIGHT, WIDTH};
use graft_client::schemas::{Guidance, ResultStatus};
use graft_client::{DisparitySubscriber, GraftNode};
use std::time::{Duration, Instant};

/// Receives results until `n` arrived or `timeout` passed; returns their headers.
fn collect(
    subscriber: &DisparitySubscriber,
    n: usize,
    timeout: Duration,
) -> Vec<graft_client::schemas::DisparityHeader> {
    let start = Instant::now();
    let mut headers = Vec::new();
    while headers.len() < n && start.elapsed() < timeout {
        if let Some(result) = subscriber.wait(Duration::from_millis(100)).unwrap() {
            assert_eq!(result.disparity().len(), (WIDTH * HEIGHT) as usize);
            headers.push(*result.header());
        }
    }
    headers
}

#[test]
fn frames_flow_from_rig_through_graftd_to_subscribers() {
    let d = Deployment::start("e2e_flow", "");
    let (node, subscriber) = d.connect();
    let mut rig = d.rig(12, 10.0, 100);

    let headers = collect(&subscriber, 8, Duration::from_secs(60));
    assert!(headers.len() >= 8, "only {} results:\n{}", headers.len(), d.log());
    for h in &headers {
        assert!(h.frame_id >= 100 && h.frame_id < 112, "{h:?}");
        assert_eq!((h.width, h.height), (WIDTH, HEIGHT));
        assert_eq!(h.guidance(), Some(Guidance::IpBasic), "{h:?}");
        assert!(h.lidar_points_used > 0 && h.lidar_points_used <= 300, "{h:?}");
        // The simulator scales the KITTI intrinsics to the image size (1242 -> 320 px wide).
        assert!(h.focal_px > 150.0 && h.baseline_m > 0.5, "calibration came over the service: {h:?}");
        assert!(h.complete_stamp_ns >= h.left_stamp_ns && h.publish_stamp_ns >= h.complete_stamp_ns, "{h:?}");
        assert!(h.iterations <= 4, "max_iters = 4: {h:?}");
        assert!(!h.status.contains(ResultStatus::MISSING_LIDAR), "{h:?}");
        assert!(
            h.timings.total_us > 0 && h.timings.encoder_us + h.timings.iterations_us <= h.timings.total_us,
            "{h:?}"
        );
    }
    assert!(headers.iter().any(|h| h.iterations > 0), "a 2 s budget fits iterations: {headers:?}");
    assert!(headers.windows(2).all(|w| w[0].frame_id < w[1].frame_id), "results in order");

    let (status, log) = rig.wait_exit(Duration::from_secs(60)).unwrap();
    assert!(status.success() && log.contains("graft-rig done: 12 frames"), "{status}\n{log}");
    drop((subscriber, node));
    let log = d.finish();
    assert!(log.contains("stats") && log.contains("graftd stopping"), "{log}");
}

#[test]
fn a_killed_producer_is_cleaned_up_and_a_restarted_one_is_served() {
    let d = Deployment::start("e2e_producer_kill", "");
    let (node, subscriber) = d.connect();

    let mut rig = d.rig(0, 10.0, 1000);
    assert!(!collect(&subscriber, 2, Duration::from_secs(60)).is_empty());
    rig.kill();
    // The restarted producer counts from 0 again, with newer stamps.
    let mut rig = d.rig(0, 10.0, 0);
    let after = collect(&subscriber, 3, Duration::from_secs(60));
    assert!(after.iter().any(|h| h.frame_id < 1000), "no result from the restarted producer:\n{}", d.log());
    rig.kill();
    drop((subscriber, node));
    let log = d.finish();
    assert!(log.contains("restarted producer") || log.contains("producer died"), "{log}");
}

#[test]
fn producers_and_subscribers_survive_a_graftd_restart() {
    // The subscriber comes before any graftd.
    let mut d = Deployment::new("e2e_graftd_kill");
    let (node, subscriber) = d.connect();
    d.start_graftd("");
    let mut rig = d.rig(0, 10.0, 0);
    assert!(!collect(&subscriber, 2, Duration::from_secs(60)).is_empty());

    d.graftd().kill();
    d.start_graftd("");
    let again = collect(&subscriber, 3, Duration::from_secs(60));
    assert!(again.len() >= 3, "subscriber got {} results after the restart:\n{}", again.len(), d.log());

    rig.kill();
    drop((subscriber, node));
    d.finish();
}

#[test]
fn a_subscriber_that_never_reads_does_not_hold_graftd_back() {
    let d = Deployment::start("e2e_lazy_sub", "");
    let (node, lazy) = d.connect();
    let reader = DisparitySubscriber::builder().create(&node).unwrap();
    let mut rig = d.rig(0, 10.0, 0);
    // Far more results than the lazy subscriber's buffer holds keep arriving at the reader.
    let headers = collect(&reader, 8, Duration::from_secs(90));
    assert!(headers.len() >= 8, "{}", d.log());
    rig.kill();
    drop((reader, lazy, node));
    d.finish();
}

/// Malformed input is rejected with a log line and a counter; graftd keeps serving.
#[test]
fn malformed_input_is_rejected_and_counted_without_stopping_graftd() {
    use graft_client::schemas::{CameraFrameHeader, CameraId, LidarPoint, LidarScanHeader, PixelEncoding};
    use graft_client::transport;
    use iceoryx2::prelude::*;

    let d = Deployment::start("e2e_malformed", "");
    let (node, subscriber) = d.connect();
    let names = node.names().clone();
    // Raw publishers, bypassing graft-client's own validation, as a buggy driver would.
    let left_service = transport::open_camera(node.iceoryx2(), &names.left_camera()).unwrap();
    let left = left_service
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let lidar_service = transport::open_lidar(node.iceoryx2(), &names.lidar()).unwrap();
    let lidar = lidar_service
        .publisher_builder()
        .initial_max_slice_len(16)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let left_events = transport::open_event(node.iceoryx2(), &names.left_camera())
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let lidar_events =
        transport::open_event(node.iceoryx2(), &names.lidar()).unwrap().notifier_builder().create().unwrap();

    let send_frame = |header: CameraFrameHeader, len: usize| {
        let mut sample = left.loan_slice(len).unwrap();
        *sample.user_header_mut() = header;
        sample.send().unwrap();
        left_events.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
    };
    let wait_for_log = |needle: &str| {
        let start = Instant::now();
        while !d.log().contains(needle) {
            assert!(start.elapsed() < Duration::from_secs(30), "`{needle}` not logged:\n{}", d.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // One at a time, each until graftd has logged why it rejected it.
    let good = CameraFrameHeader::packed(CameraId::Left, PixelEncoding::Rgb8, 64, 32, 1, 1);
    send_frame(good, 100);
    wait_for_log("payload holds 100 bytes but the header describes 6144");
    send_frame(CameraFrameHeader { width: 100_000, row_stride: 300_000, ..good }, 64);
    wait_for_log("image 100000x32 exceeds the limit 2048x1024");
    send_frame(CameraFrameHeader { encoding: 42, ..good }, 64 * 32 * 3);
    wait_for_log("unknown pixel encoding 42");
    let send_scan = |header: LidarScanHeader, points: &[LidarPoint]| {
        let sample = lidar.loan_slice_uninit(points.len()).unwrap();
        let mut sample = sample.write_from_slice(points);
        *sample.user_header_mut() = header;
        sample.send().unwrap();
        lidar_events.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
    };
    send_scan(LidarScanHeader::new(1, 1, 7), &[LidarPoint::default(); 3]);
    wait_for_log("header says 7 points but the payload holds 3");
    let huge = vec![LidarPoint { x: 1.0, y: 0.0, z: 0.0, intensity: 0.0 }; 1_000_000];
    send_scan(LidarScanHeader::new(2, 2, 1_000_000), &huge);
    wait_for_log("scan of 1000000 points exceeds the limit");
    drop(huge);
    // Every rejection is counted in the periodic stats line.
    wait_for_log("rejected=5");
    drop((left, lidar, left_events, lidar_events, left_service, lidar_service));

    // NaN points and an empty scan are not errors: the frame is served, the NaNs dropped
    // and the result flagged as degraded.
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(5);
    let mut frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish_calibration(&frames[0].frame).unwrap();
    frames[0].scan.iter_mut().step_by(3).for_each(|p| p.x = f32::NAN);
    rig.publish(&frames[0], 50, 0).unwrap();
    let nan = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(nan.len(), 1, "{}", d.log());
    assert_eq!(nan[0].frame_id, 50);
    assert!(nan[0].status.contains(ResultStatus::DEGRADED_INPUT), "{:?}", nan[0]);
    assert!(nan[0].lidar_points_used > 0 && nan[0].lidar_points_used < 250, "{:?}", nan[0]);
    frames[0].scan.clear();
    rig.publish(&frames[0], 51, 0).unwrap();
    let empty = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(empty.len(), 1, "{}", d.log());
    assert_eq!((empty[0].frame_id, empty[0].lidar_points_used), (51, 0));
    assert!(
        !empty[0].status.contains(ResultStatus::MISSING_LIDAR),
        "an empty scan is a scan: {:?}",
        empty[0]
    );
    drop(rig);
    drop(subscriber);
    drop(node);
    d.finish();
}

/// A left frame stamped at `u64::MAX` is rejected as from the future; one
/// stamped a little ahead (within the tolerance) holds its stream back only until time passes
/// it; and a frame that never gets partners expires instead of pinning its shared-memory
/// sample: results keep coming, each case counted by reason in the stats line.
#[test]
fn stamps_from_the_future_and_partnerless_frames_cannot_wedge_the_sync() {
    use graft_client::schemas::{time::monotonic_ns, CameraFrameHeader, CameraId, PixelEncoding};
    use graft_client::transport;

    let mut d =
        Deployment::start("e2e_future_stamp", "\n[sync]\nmax_age_ms = 300.0\nfuture_tolerance_ms = 100.0\n");
    let (node, subscriber) = d.connect();
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(9);
    let frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish_calibration(&frames[0].frame).unwrap();
    // A raw left publisher beside the rig's, as a buggy driver would be. Kept to the end: a
    // gone publisher's samples are gone.
    let names = node.names().clone();
    let left_service = transport::open_camera(node.iceoryx2(), &names.left_camera()).unwrap();
    let left = left_service
        .publisher_builder()
        .initial_max_slice_len((WIDTH * HEIGHT * 3) as usize)
        .create()
        .unwrap();
    let left_events = transport::open_event(node.iceoryx2(), &names.left_camera())
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let send_left = |frame_id: u64, stamp_ns: u64| {
        let header =
            CameraFrameHeader::packed(CameraId::Left, PixelEncoding::Rgb8, WIDTH, HEIGHT, frame_id, stamp_ns);
        let sample = left.loan_slice_uninit((WIDTH * HEIGHT * 3) as usize).unwrap();
        let mut sample = sample.write_from_fn(|i| (i % 251) as u8);
        *sample.user_header_mut() = header;
        sample.send().unwrap();
        left_events.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
    };
    send_left(1, u64::MAX);
    send_left(2, monotonic_ns() + 60_000_000); // 60 ms ahead: accepted, never paired
    let mut results = Vec::new();
    for id in 10..40 {
        rig.publish(&frames[0], id, 0).unwrap();
        if let Some(r) = subscriber.wait(Duration::from_millis(50)).unwrap() {
            results.push(r.header().frame_id);
        }
    }
    results.extend(collect(&subscriber, 100, Duration::from_secs(3)).iter().map(|h| h.frame_id));
    assert!(results.len() >= 10, "results keep coming: {results:?}\n{}", d.log());
    assert!(results.contains(&39), "the newest frame is served: {results:?}");
    d.wait_for("left:future_stamp=1", Duration::from_secs(10));
    assert!(d.log().contains("frame stamped in the future rejected"), "{}", d.log());
    // A left frame whose partners never come: dropped once older than max_age_ms.
    send_left(100, monotonic_ns());
    d.wait_for("left:expired=1", Duration::from_secs(10));
    drop((left, left_events, left_service));
    drop(rig);
    drop(subscriber);
    drop(node);
    d.finish();
}

/// A calibration whose numbers are finite but no rig's (here P3[0,3] =
/// -1e300: f·b overflows f32, which used to put NaN in every result) sent over the wire by a
/// peer that bypasses graft-client's check is refused and counted; results keep the previous
/// calibration and stay finite.
#[test]
fn an_implausible_calibration_over_the_wire_is_refused_and_the_old_one_kept() {
    use graft_client::transport;

    let mut d = Deployment::start("e2e_bad_calib", "");
    let (node, subscriber) = d.connect();
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(4);
    let frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    // A raw calibration publisher (no graft-client check), which owns the calibration: it
    // sends the rig's first, then the implausible one.
    let names = node.names().clone();
    let service = transport::open_calibration(node.iceoryx2(), &names.calibration()).unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    let events = transport::open_event(node.iceoryx2(), &names.calibration())
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let send = |calib: &graft_client::schemas::StereoCalibration| {
        let mut wire = calib.to_wire();
        wire.stamp_ns = graft_client::schemas::time::monotonic_ns();
        publisher.send_copy(wire).unwrap();
        events.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
    };
    send(&frames[0].frame.calib);
    d.wait_for("calibration received", Duration::from_secs(10));
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish(&frames[0], 1, 0).unwrap();
    let first = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(first.len(), 1, "{}", d.log());
    let good = (first[0].focal_px, first[0].baseline_m);

    let mut bad = frames[0].frame.calib.clone();
    bad.p_right[(0, 3)] = -1e300;
    // Sent while graftd may still be busy with frame 1 (a calibration that arrived during
    // inference used to be drained and dropped unseen).
    send(&bad);
    rig.publish(&frames[0], 2, 0).unwrap();
    d.wait_for("invalid calibration rejected", Duration::from_secs(10));
    assert!(d.log().contains("baseline"), "the reason is logged:\n{}", d.log());

    let after = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(after.len(), 1, "{}", d.log());
    assert_eq!((after[0].frame_id, after[0].focal_px, after[0].baseline_m), (2, good.0, good.1));
    assert!(!after[0].status.contains(ResultStatus::NON_FINITE_OUTPUT), "{:?}", after[0]);
    d.wait_for("calibrations_rejected=1", Duration::from_secs(10));
    drop((events, publisher, service, rig, subscriber, node));
    d.finish();
}

/// A second graftd on the same prefix refuses to start ("already
/// running", non-zero exit) instead of publishing beside the first, which keeps serving;
/// every result carries its publisher's origin.
#[test]
fn a_second_graftd_on_the_same_prefix_refuses_to_start() {
    let d = Deployment::start("e2e_second_graftd", "");
    let (node, subscriber) = d.connect();
    let rig = d.rig(0, 10.0, 1);
    let first = subscriber.wait(Duration::from_secs(60)).unwrap().expect("a result");
    let origin = first.origin();
    drop(first);

    let (status, log) =
        common::graftd(&d.domain, "").spawn().unwrap().wait_exit(Duration::from_secs(60)).unwrap();
    assert!(!status.success(), "the second graftd must fail:\n{log}");
    assert!(log.contains("already running"), "{log}");

    let after = collect(&subscriber, 5, Duration::from_secs(60));
    assert_eq!(after.len(), 5, "the first graftd keeps serving:\n{}", d.log());
    let mut origins = Vec::new();
    for _ in 0..3 {
        if let Some(r) = subscriber.wait(Duration::from_secs(10)).unwrap() {
            origins.push(r.origin());
        }
    }
    assert!(!origins.is_empty() && origins.iter().all(|&o| o == origin), "one publisher: {origins:?}");
    drop(rig);
    drop(subscriber);
    drop(node);
    d.finish();
}

/// When shared memory cannot hold graftd's result segment, graftd refuses to
/// start with the numbers and the fix, instead of dying of SIGBUS at the first large frame.
/// The frame size is chosen from this machine's free `/dev/shm`, so that it never fits.
#[test]
fn too_little_shared_memory_is_a_clear_refusal_at_start() {
    let domain = ShmDomain::new("e2e_shm_small");
    let free = {
        let out =
            std::process::Command::new("df").args(["-B1", "--output=avail", "/dev/shm"]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).lines().nth(1).unwrap().trim().parse::<f64>().unwrap()
    };
    // graftd keeps ~25 results of 4 bytes per pixel: twice the free space.
    let side = ((2.0 * free / 100.0).sqrt().ceil() as u64).max(4096);
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{side}, {side}]\n\n\
         [limits]\nmax_width = {side}\nmax_height = {side}\n",
        domain.prefix(),
        common::test_model().display()
    );
    let mut graftd = common::graftd_with_config(&domain, &toml).spawn().unwrap();
    let (status, log) = graftd.wait_exit(Duration::from_secs(60)).unwrap();
    assert!(!status.success(), "{log}");
    assert!(log.contains("MiB free but graftd's results at") && log.contains("--shm-size"), "{log}");
    assert!(!log.contains("graftd ready"), "{log}");
    assert_no_leftovers(domain);
}

/// KITTI object-format text of a rig (what `[calibration] kitti_file` reads).
fn kitti_calib_text(c: &graft_client::schemas::StereoCalibration) -> String {
    let row_major = |m: &dyn Fn(usize, usize) -> f64, rows: usize, cols: usize| {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, col)| format!("{:e}", m(r, col)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "P2: {}\nP3: {}\nR0_rect: {}\nTr_velo_to_cam: {}\n",
        row_major(&|r, col| c.p_left[(r, col)], 3, 4),
        row_major(&|r, col| c.p_right[(r, col)], 3, 4),
        row_major(&|r, col| c.r0_rect[(r, col)], 3, 3),
        row_major(&|r, col| c.velo_to_cam[(r, col)], 3, 4),
    )
}

/// The calibration's provenance. Without one in graftd.toml, the first
/// publisher owns it while connected (another publisher's sample is ignored and counted),
/// and a change is logged with old and new f, b; with one in graftd.toml, wire samples are
/// ignored for good.
#[test]
fn the_calibration_belongs_to_its_first_publisher_or_to_the_config() {
    use graft_client::CalibrationPublisher;

    let mut d = Deployment::new("e2e_calib_owner");
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(6);
    let frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    let rig_calib = frames[0].frame.calib.clone();
    let mut other = rig_calib.clone();
    other.p_right[(0, 3)] = other.p_left[(0, 3)] - 0.6 * other.focal_px(); // baseline 0.6 m
    let baseline = |h: &graft_client::schemas::DisparityHeader| (h.baseline_m * 1000.0).round() / 1000.0;

    d.start_graftd("");
    let (node, subscriber) = d.connect();
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish_calibration(&frames[0].frame).unwrap();
    rig.publish(&frames[0], 1, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(r.len(), 1, "{}", d.log());
    assert_eq!(baseline(&r[0]), 0.533);
    // Another publisher, while the rig's is connected: ignored.
    let intruder = CalibrationPublisher::create(&node).unwrap();
    intruder.publish(&other).unwrap();
    d.wait_for("another publisher set the calibration and is still connected", Duration::from_secs(10));
    rig.publish(&frames[0], 2, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!((r[0].frame_id, baseline(&r[0])), (2, 0.533));
    d.wait_for("calibrations_ignored=1", Duration::from_secs(10));
    // The owner gone, the next publisher's calibration is taken, and the change logged.
    drop(rig);
    intruder.publish(&other).unwrap();
    d.wait_for("calibration changed", Duration::from_secs(10));
    assert!(d.log().contains("old_baseline_m=0.53"), "{}", d.log());
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish(&frames[0], 3, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!((r[0].frame_id, baseline(&r[0])), (3, 0.6));
    drop((rig, intruder));
    let (status, log) = d.graftd().stop().unwrap();
    assert!(status.success(), "{log}");

    // Pinned by graftd.toml: the rig's calibration on the wire is ignored.
    let file = std::env::temp_dir().join(format!("graft-test-{}-calib.txt", d.domain.prefix()));
    std::fs::write(&file, kitti_calib_text(&other)).unwrap();
    d.start_graftd(&format!("\n[calibration]\nkitti_file = \"{}\"\n", file.display()));
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish_calibration(&frames[0].frame).unwrap();
    d.wait_for("graftd.toml pins the calibration", Duration::from_secs(10));
    rig.publish(&frames[0], 4, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(r.len(), 1, "{}", d.log());
    assert_eq!((r[0].frame_id, baseline(&r[0])), (4, 0.6));
    drop((rig, subscriber, node));
    d.finish();
}

/// client/README's one-liner, `CalibrationPublisher::create(&node)?.publish(&calib)?`, drops
/// the publisher (and the memory its sample lives in) at once: the calibration still reaches
/// graftd, since a dropped publisher waits until graftd has read its sample. Before it
/// arrives graftd says that it runs without one and counts the frames.
#[test]
fn a_calibration_from_a_publisher_dropped_at_once_reaches_graftd_and_its_absence_is_warned() {
    use graft_client::CalibrationPublisher;

    let mut d = Deployment::start("e2e_calib_handoff", "");
    let (node, subscriber) = d.connect();
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(6);
    let frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    let rig = graft_rig::rig::SimRig::connect(&node, WIDTH, HEIGHT).unwrap();
    rig.publish(&frames[0], 1, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(r.len(), 1, "{}", d.log());
    assert!(r[0].status.contains(ResultStatus::MISSING_CALIBRATION) && r[0].focal_px == 0.0, "{:?}", r[0]);
    d.wait_for("running without a calibration", Duration::from_secs(10));
    d.wait_for("missing_calibration=1", Duration::from_secs(10));

    CalibrationPublisher::create(&node).unwrap().publish(&frames[0].frame.calib).unwrap();
    d.wait_for("calibration received", Duration::from_secs(10));
    rig.publish(&frames[0], 2, 0).unwrap();
    let r = collect(&subscriber, 1, Duration::from_secs(60));
    assert_eq!(r.len(), 1, "{}", d.log());
    assert!(!r[0].status.contains(ResultStatus::MISSING_CALIBRATION) && r[0].focal_px > 150.0, "{:?}", r[0]);
    drop((rig, subscriber, node));
    d.finish();
}

/// Cameras without LiDAR are served unguided and flagged
/// `MISSING_LIDAR` within the deadline; a frame sent on the wrong camera's stream (here a
/// left-labelled frame on the right stream, by a raw publisher) is rejected and counted, and
/// the next good pair is still served.
#[test]
fn missing_lidar_is_flagged_and_a_frame_on_the_wrong_stream_is_rejected() {
    use graft_client::schemas::{time::monotonic_ns, CameraFrameHeader, CameraId, PixelEncoding};
    use graft_client::{transport, CameraPublisher};

    let mut d = Deployment::start("e2e_no_lidar", "\n[sync]\nlidar_wait_ms = 20.0\n");
    let (node, subscriber) = d.connect();
    let left = CameraPublisher::builder(CameraId::Left).create(&node).unwrap();
    let right = CameraPublisher::builder(CameraId::Right).create(&node).unwrap();
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(8);
    let frames = graft_rig::rig::render_frames(&config, 1, 300).unwrap();
    let (left_pixels, right_pixels) = (frames[0].frame.left.as_raw(), frames[0].frame.right.as_raw());
    let header = |camera, frame_id| {
        let mut h =
            CameraFrameHeader::packed(camera, PixelEncoding::Rgb8, WIDTH, HEIGHT, frame_id, monotonic_ns());
        h.deadline_ns = h.stamp_ns + 2_000_000_000;
        h
    };

    // The wrong camera on the right stream, sent raw (graft-client refuses it at the source).
    let names = node.names().clone();
    let right_service = transport::open_camera(node.iceoryx2(), &names.right_camera()).unwrap();
    let raw = right_service.publisher_builder().initial_max_slice_len(left_pixels.len()).create().unwrap();
    let raw_events = transport::open_event(node.iceoryx2(), &names.right_camera())
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let sample = raw.loan_slice_uninit(left_pixels.len()).unwrap();
    let mut sample = sample.write_from_slice(left_pixels);
    *sample.user_header_mut() = header(CameraId::Left, 1);
    sample.send().unwrap();
    raw_events.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
    d.wait_for("frame from the wrong camera rejected", Duration::from_secs(10));
    assert!(right.publish(header(CameraId::Left, 1), left_pixels).is_err(), "graft-client refuses it");

    for id in 2..=4 {
        left.publish(header(CameraId::Left, id), left_pixels).unwrap();
        right.publish(header(CameraId::Right, id), right_pixels).unwrap();
        let r = collect(&subscriber, 1, Duration::from_secs(60));
        assert_eq!(r.len(), 1, "{}", d.log());
        let h = r[0];
        assert_eq!(h.frame_id, id);
        assert!(h.status.contains(ResultStatus::MISSING_LIDAR), "{h:?}");
        assert!(!h.status.contains(ResultStatus::DEADLINE_MISSED), "{h:?}");
        assert_eq!(h.lidar_points_used, 0, "{h:?}");
    }
    d.wait_for("missing_lidar=3", Duration::from_secs(10));
    d.wait_for("right:malformed=1", Duration::from_secs(10));
    drop((raw, raw_events, right_service, left, right, subscriber, node));
    d.finish();
}

/// A corrupt ONNX file at start is one clear error and a non-zero
/// exit, not a crash or a daemon that runs without a network.
#[test]
fn a_corrupt_model_is_a_clear_error_at_start() {
    let domain = ShmDomain::new("e2e_corrupt_model");
    let model = std::env::temp_dir().join(format!("graft-test-{}-model", domain.prefix()));
    std::fs::create_dir_all(&model).unwrap();
    for entry in std::fs::read_dir(common::test_model()).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, model.join(path.file_name().unwrap())).unwrap();
        }
    }
    std::fs::write(model.join("encoder.onnx"), b"this is not an ONNX model").unwrap();
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{WIDTH}, {HEIGHT}]\n",
        domain.prefix(),
        model.display()
    );
    let mut graftd = common::graftd_with_config(&domain, &toml).env("RUST_BACKTRACE", "0").spawn().unwrap();
    let (status, log) = graftd.wait_exit(Duration::from_secs(60)).unwrap();
    assert!(!status.success(), "{log}");
    assert_eq!(status.code(), Some(1), "an error exit, not a signal: {log}");
    assert!(log.contains("graftd cannot start") && log.contains("encoder.onnx"), "{log}");
    assert!(!log.contains("graftd ready") && !log.contains("panicked"), "{log}");
    assert_no_leftovers(domain);
}

/// SIGTERM while frames are being processed ends graftd cleanly:
/// exit 0, `Terminated` logged, nothing left in shared memory.
#[test]
fn sigterm_mid_stream_exits_cleanly() {
    let mut d = Deployment::start("e2e_sigterm", "");
    let (node, subscriber) = d.connect();
    let mut rig = d.rig(0, 30.0, 1);
    assert!(collect(&subscriber, 3, Duration::from_secs(60)).len() >= 3, "{}", d.log());
    d.graftd().terminate();
    let (status, log) = d.graftd().wait_exit(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "exit {status}:\n{log}");
    assert!(log.contains("exit=Terminated"), "{log}");
    // What is left behind must be graftd's alone: graft-rig stops on SIGINT and drops its
    // node (no dead node of its own to clean up: without its handler, the rig's files
    // would be left when the cleanup raced with its exit).
    let (rig_status, rig_log) = rig.stop().unwrap();
    assert!(rig_status.success() && rig_log.contains("graft-rig done"), "exit {rig_status}: {rig_log}");
    assert_eq!(node.cleanup_dead_nodes(), 0, "no dead node: {rig_log}");
    drop((subscriber, node));
    d.finish();
}

/// A producer killed three times, with iceoryx2's own dead-node
/// cleanup turned off in every producer, so that only graftd can remove what each dead one
/// left (its publishers would otherwise use up the input services' publisher slots): every
/// restarted producer is served, and nothing is left in shared memory at the end.
#[test]
fn a_producer_killed_three_times_is_cleaned_up_by_graftd_itself() {
    let mut d = Deployment::start("e2e_kill3", "");
    let node = GraftNode::builder()
        .shm_prefix(d.domain.prefix())
        .dead_node_cleanup(graft_client::DeadNodeCleanup::Off)
        .create()
        .unwrap();
    let subscriber = DisparitySubscriber::builder().create(&node).unwrap();
    for round in 0..3u64 {
        let first_id = 1000 * (round + 1);
        let mut rig = common::start_rig(&d.domain, 0, 10.0, first_id, &["--dead-node-cleanup", "off"]);
        let start = Instant::now();
        let mut served = false;
        while !served && start.elapsed() < Duration::from_secs(60) {
            served = collect(&subscriber, 1, Duration::from_secs(1)).iter().any(|h| h.frame_id >= first_id);
        }
        assert!(served, "round {round}: the restarted producer is not served:\n{}", d.log());
        rig.kill();
        d.wait_for(&format!("dead_nodes_cleaned={}", round + 1), Duration::from_secs(20));
    }
    drop((subscriber, node));
    d.finish();
}
