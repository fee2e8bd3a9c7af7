//! graftd's checks of what a peer sends: a camera header against its payload length and the
//! limits, a LiDAR scan header likewise, and a calibration sample (every f64 from the input).
#![no_main]

use graft_schemas::{CalibrationWire, CameraFrameHeader, LidarScanHeader, Limits};
use libfuzzer_sys::fuzz_target;

struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = N.min(self.0.len());
        out[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let limits = Limits { max_width: b.u32() % 8192, max_height: b.u32() % 8192, max_points: b.u32() };
    let camera = CameraFrameHeader {
        frame_id: b.u64(),
        stamp_ns: b.u64(),
        deadline_ns: b.u64(),
        camera: b.u32(),
        encoding: b.u32(),
        width: b.u32(),
        height: b.u32(),
        row_stride: b.u32(),
        reserved: b.u32(),
    };
    let payload = b.u64() as usize;
    if let Ok(layout) = camera.validate(payload, &limits) {
        assert_eq!(layout.payload_len(), payload);
    }
    let scan = LidarScanHeader::new(b.u64(), b.u64(), b.u32());
    let _ = scan.validate(b.u32() as usize, &limits);
    let mut wire = CalibrationWire { stamp_ns: b.u64(), ..Default::default() };
    for v in wire.p_left.iter_mut().chain(&mut wire.p_right).chain(&mut wire.r0_rect).chain(&mut wire.velo_to_cam) {
        *v = b.f64();
    }
    if let Ok(calib) = wire.to_calibration() {
        // What graftd then relies on: finite, positive f and baseline.
        assert!(calib.focal_px().is_finite() && calib.focal_px() > 0.0);
        assert!(calib.baseline_m().is_finite() && calib.baseline_m() > 0.0);
    }
});
