//! Publishers and subscriber against real iceoryx2 shared memory (one process; the
//! multi-process tests live in the workspace's top-level `tests/`).

use graft_client::schemas::{
    CameraFrameHeader, CameraId, DisparityHeader, LidarPoint, LidarScanHeader, PixelEncoding,
};
use graft_client::testing::ShmDomain;
use graft_client::transport;
use graft_client::{
    CameraPublisher, ConnectError, DisparitySubscriber, GraftNode, LidarPublisher, PublishError,
};
use iceoryx2::prelude::*;
use std::time::Duration;

#[test]
fn camera_frames_arrive_in_place_with_their_header() {
    let domain = ShmDomain::new("client_camera");
    let prefix = domain.prefix().to_string();
    {
        let node = GraftNode::builder().shm_prefix(&prefix).name("camera-test").create().unwrap();
        let service = transport::open_camera(node.iceoryx2(), &node.names().left_camera()).unwrap();
        let subscriber = service.subscriber_builder().create().unwrap();
        let left = CameraPublisher::builder(CameraId::Left).max_size(64, 32).create(&node).unwrap();

        let mut frame = left.loan(PixelEncoding::Rgb8, 64, 32).unwrap();
        for (i, byte) in frame.pixels_mut().iter_mut().enumerate() {
            *byte = (i % 251) as u8;
        }
        frame.set_frame_id(9);
        frame.set_deadline_ns(123);
        frame.send().unwrap();

        let sample = subscriber.receive().unwrap().expect("a frame");
        let header: CameraFrameHeader = *sample.user_header();
        assert_eq!((header.frame_id, header.deadline_ns, header.width, header.height), (9, 123, 64, 32));
        let layout = header.validate(sample.payload().len(), node.limits()).unwrap();
        assert_eq!(layout.camera, CameraId::Left);
        assert!(sample.payload().iter().enumerate().all(|(i, &b)| b == (i % 251) as u8));
    }
    let left = domain.finish();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn publishers_refuse_what_graftd_would_reject() {
    let domain = ShmDomain::new("client_reject");
    let prefix = domain.prefix().to_string();
    {
        let node = GraftNode::builder().shm_prefix(&prefix).create().unwrap();
        let left = CameraPublisher::builder(CameraId::Left).max_size(64, 32).create(&node).unwrap();
        assert!(matches!(
            left.loan(PixelEncoding::Rgb8, 128, 32),
            Err(PublishError::LargerThanConfigured { width: 128, .. })
        ));
        let header = CameraFrameHeader::packed(CameraId::Left, PixelEncoding::Mono8, 8, 8, 1, 1);
        let err = left.publish(header, &[0u8; 63]).unwrap_err();
        assert!(err.to_string().contains("payload holds 63 bytes but the header describes 64"), "{err}");
        let wrong_side = CameraFrameHeader::packed(CameraId::Right, PixelEncoding::Mono8, 8, 8, 1, 1);
        assert!(left.publish(wrong_side, &[0u8; 64]).is_err());

        let lidar = LidarPublisher::builder().typical_points(16).create(&node).unwrap();
        let err = lidar.publish(LidarScanHeader::new(1, 1, 5), &[LidarPoint::default(); 4]).unwrap_err();
        assert!(err.to_string().contains("header says 5 points but the payload holds 4"), "{err}");
        // Scans larger than the typical size grow the segment instead of failing.
        let big = vec![LidarPoint { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 }; 1000];
        lidar.publish(LidarScanHeader::new(2, 2, 1000), &big).unwrap();
    }
    let left = domain.finish();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn the_subscriber_times_out_quietly_and_reads_results_in_place() {
    let domain = ShmDomain::new("client_result");
    let prefix = domain.prefix().to_string();
    {
        let node = GraftNode::builder().shm_prefix(&prefix).create().unwrap();
        let subscriber = DisparitySubscriber::builder().create(&node).unwrap();
        assert!(subscriber.wait(Duration::from_millis(20)).unwrap().is_none());

        // Stand in for graftd's side with the same service settings.
        let service = transport::open_disparity(node.iceoryx2(), &node.names().disparity()).unwrap();
        let events = transport::open_event(node.iceoryx2(), &node.names().disparity()).unwrap();
        let publisher = service.publisher_builder().initial_max_slice_len(6).create().unwrap();
        let notifier = events.notifier_builder().create().unwrap();
        let mut sample = publisher.loan_slice_uninit(6).unwrap();
        *sample.user_header_mut() = DisparityHeader {
            frame_id: 4,
            width: 3,
            height: 2,
            focal_px: 700.0,
            baseline_m: 0.5,
            ..Default::default()
        };
        let sample = sample.write_from_slice(&[0.0, 35.0, 70.0, 0.0, 7.0, 3.5]);
        sample.send().unwrap();
        notifier.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();

        let result = subscriber.wait(Duration::from_secs(2)).unwrap().expect("a result");
        assert_eq!(result.header().frame_id, 4);
        assert_eq!(result.depth(), vec![0.0, 10.0, 5.0, 0.0, 50.0, 100.0]);
    }
    let left = domain.finish();
    assert!(left.is_empty(), "{left:?}");
}

/// With several results queued, `wait_latest` returns the newest (it used to
/// fail with `ExceedsMaxBorrows`, receiving the next result while still holding one).
#[test]
fn wait_latest_skips_to_the_newest_of_several_queued_results() {
    let domain = ShmDomain::new("client_latest");
    let prefix = domain.prefix().to_string();
    {
        let node = GraftNode::builder().shm_prefix(&prefix).create().unwrap();
        let subscriber = DisparitySubscriber::builder().create(&node).unwrap();
        let service = transport::open_disparity(node.iceoryx2(), &node.names().disparity()).unwrap();
        let events = transport::open_event(node.iceoryx2(), &node.names().disparity()).unwrap();
        let publisher = service.publisher_builder().initial_max_slice_len(2).create().unwrap();
        let notifier = events.notifier_builder().create().unwrap();
        for frame_id in 1..=3 {
            let mut sample = publisher.loan_slice_uninit(2).unwrap();
            *sample.user_header_mut() =
                DisparityHeader { frame_id, width: 2, height: 1, ..Default::default() };
            sample.write_from_slice(&[frame_id as f32, 0.0]).send().unwrap();
        }
        notifier.notify_with_custom_event_id(transport::EVENT_SAMPLE).unwrap();
        let latest = subscriber.wait_latest(Duration::from_secs(2)).unwrap().expect("a result");
        assert_eq!(latest.header().frame_id, 3);
        assert_eq!(latest.disparity(), &[3.0, 0.0]);
        drop(latest);
        assert!(subscriber.wait_latest(Duration::from_millis(20)).unwrap().is_none());
    }
    let left = domain.finish();
    assert!(left.is_empty(), "{left:?}");
}

/// A peer whose header type carries another schema version cannot connect.
#[test]
fn a_peer_with_another_schema_version_gets_a_clear_error() {
    #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
    #[type_name("graft.CameraFrameHeader.v0")]
    #[repr(C)]
    struct OldHeader {
        bytes: [u64; 6],
    }
    let domain = ShmDomain::new("client_schema");
    let prefix = domain.prefix().to_string();
    {
        // The old build created the service first, with its own header type...
        let old = GraftNode::builder().shm_prefix(&prefix).create().unwrap();
        let name = ServiceName::new(&old.names().left_camera()).unwrap();
        let _old_service = old
            .iceoryx2()
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<OldHeader>()
            .max_publishers(transport::INPUT_MAX_PUBLISHERS)
            .max_subscribers(transport::INPUT_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(transport::INPUT_BUFFER)
            .subscriber_max_borrowed_samples(transport::INPUT_BORROWED)
            .enable_safe_overflow(true)
            .create()
            .unwrap();
        // ...so this build's publisher is refused with a message naming the mismatch.
        let node = GraftNode::builder().shm_prefix(&prefix).create().unwrap();
        let err =
            CameraPublisher::builder(CameraId::Left).max_size(8, 8).create(&node).err().expect("refused");
        assert!(
            matches!(&err, ConnectError::SchemaMismatch { service, type_name }
                if *service == node.names().left_camera()
                    && *type_name == format!("graft.CameraFrameHeader.v{}", graft_client::schemas::SCHEMA_VERSION)),
            "{err:?}"
        );
        assert!(err.to_string().contains("another graft schema version"), "{err}");
    }
    let left = domain.finish();
    assert!(left.is_empty(), "{left:?}");
}
