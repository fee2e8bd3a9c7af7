//! `graftd print-wire-layout`: the wire types' memory layout and iceoryx2 settings as JSON.
//!
//! Clients in other languages (client/python) mirror the `#[repr(C)]` types of
//! `graft-schemas` instead of binding to them; their tests run this subcommand and compare
//! every size, alignment, field offset and iceoryx2 type name with their mirrors, so a change
//! on one side fails CI. Each type's field list is checked against the struct itself (an
//! exhaustive destructuring): adding a field without listing it here does not compile.

use graft_schemas::transport;
use graft_schemas::{
    CalibrationWire, CameraFrameHeader, DisparityHeader, LidarPoint, LidarScanHeader, Limits, Registration,
    ResultStatus, StageTimings, ValidWindow, ZeroCopySend, SCHEMA_VERSION,
};
use std::fmt::Write;

struct Field {
    name: &'static str,
    offset: usize,
    size: usize,
}

struct TypeLayout {
    rust_name: &'static str,
    type_name: &'static str,
    size: usize,
    align: usize,
    fields: Vec<Field>,
}

#[allow(unsafe_code)] // iceoryx2's ZeroCopySend::type_name is unsafe
fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: returns the literal given in #[type_name].
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// The layout of `$t`, whose fields are exactly `$f...` (checked by destructuring).
macro_rules! layout {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        let value = $t::default();
        let $t { $($f: _),* } = value;
        TypeLayout {
            rust_name: stringify!($t),
            type_name: type_name::<$t>(),
            size: std::mem::size_of::<$t>(),
            align: std::mem::align_of::<$t>(),
            fields: vec![$(Field {
                name: stringify!($f),
                offset: std::mem::offset_of!($t, $f),
                size: std::mem::size_of_val(&value.$f),
            }),*],
        }
    }};
}

fn types() -> Vec<TypeLayout> {
    vec![
        layout!(CameraFrameHeader {
            frame_id,
            stamp_ns,
            deadline_ns,
            camera,
            encoding,
            width,
            height,
            row_stride,
            reserved
        }),
        layout!(LidarPoint { x, y, z, intensity }),
        layout!(LidarScanHeader { frame_id, stamp_ns, point_count, reserved }),
        layout!(CalibrationWire { stamp_ns, p_left, p_right, r0_rect, velo_to_cam }),
        layout!(ResultStatus { bits }),
        layout!(StageTimings {
            preprocess_us,
            projection_us,
            prefill_us,
            encoder_us,
            iterations_us,
            upsample_us,
            publish_us,
            total_us
        }),
        layout!(ValidWindow { x_offset, y_offset, width, height }),
        layout!(Registration { verdict, score, alternative_score, shift_x_px, shift_y_px, points }),
        layout!(DisparityHeader {
            frame_id,
            left_stamp_ns,
            right_stamp_ns,
            lidar_stamp_ns,
            complete_stamp_ns,
            publish_stamp_ns,
            deadline_ns,
            width,
            height,
            focal_px,
            baseline_m,
            valid_window,
            min_disparity,
            max_disparity,
            delta_d,
            iterations,
            guidance,
            lidar_points_used,
            status,
            confidence,
            timings,
            registration
        }),
    ]
}

/// The whole layout as pretty-printed JSON (names are identifiers: nothing to escape).
pub fn json() -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{{\n  \"schema_version\": {SCHEMA_VERSION},\n  \"types\": {{");
    let types = types();
    for (i, t) in types.iter().enumerate() {
        let _ = writeln!(
            out,
            "    \"{}\": {{\n      \"type_name\": \"{}\",\n      \"size\": {},\n      \"align\": {},\n      \"fields\": [",
            t.rust_name, t.type_name, t.size, t.align
        );
        for (j, f) in t.fields.iter().enumerate() {
            let comma = if j + 1 < t.fields.len() { "," } else { "" };
            let _ = writeln!(
                out,
                "        {{\"name\": \"{}\", \"offset\": {}, \"size\": {}}}{comma}",
                f.name, f.offset, f.size
            );
        }
        let comma = if i + 1 < types.len() { "," } else { "" };
        let _ = writeln!(out, "      ]\n    }}{comma}");
    }
    let l = Limits::DEFAULT;
    let _ = writeln!(
        out,
        "  }},\n  \"limits\": {{\"max_width\": {}, \"max_height\": {}, \"max_points\": {}}},",
        l.max_width, l.max_height, l.max_points
    );
    let _ = writeln!(
        out,
        "  \"transport\": {{\"input_max_publishers\": {}, \"input_max_subscribers\": {}, \"input_buffer\": {}, \
         \"input_borrowed\": {}, \"result_max_publishers\": {}, \"result_max_subscribers\": {}, \
         \"result_buffer\": {}, \"event_sample\": {}, \"event_notifier_dead\": {}}}\n}}",
        transport::INPUT_MAX_PUBLISHERS,
        transport::INPUT_MAX_SUBSCRIBERS,
        transport::INPUT_BUFFER,
        transport::INPUT_BORROWED,
        transport::RESULT_MAX_PUBLISHERS,
        transport::RESULT_MAX_SUBSCRIBERS,
        transport::RESULT_BUFFER,
        transport::EVENT_SAMPLE.as_value(),
        transport::EVENT_NOTIFIER_DEAD.as_value(),
    );
    out
}
