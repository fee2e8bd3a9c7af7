//! Tolerances that scale with what they compare, so that no test depends on which CPU runs
//! it (the Rust twin of `models/tests/tolerance.py`).
//!
//! The committed references were computed by ONNX Runtime and OpenCV on one machine; on
//! another their float32 kernels (AVX2 vs AVX-512, OpenCV's SIMD/IPP dispatch) round
//! differently in the last bits. So a tolerance is a number of float32 ulps at the
//! reference's scale (its largest magnitude, at least 1): fine at 1 px and at 100 px alike.
#![allow(dead_code)] // each test binary uses a part of it

/// Graph and filter outputs on another CPU. Seen: at most 15 ulps of the scale (the golden
/// encoder's hidden state, EPYC AVX2 vs Xeon AVX-512); 64 leaves a 4x margin and still
/// catches any real change, which moves values by orders of magnitude more.
pub const GRAPH_ULPS: f32 = 64.0;

/// One float32 ulp at `expected`'s scale: max |value|, at least 1.
pub fn scale_ulp(expected: &[f32]) -> f32 {
    let scale = expected.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    f32::from_bits(scale.to_bits() + 1) - scale
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// `actual` within `ulps` ulps of `expected`'s scale; returns the difference for logging.
pub fn assert_close_in_ulps(name: &str, actual: &[f32], expected: &[f32], ulps: f32) -> f32 {
    let diff = max_abs_diff(actual, expected);
    let tolerance = ulps * scale_ulp(expected);
    assert!(
        diff <= tolerance,
        "{name}: max |difference| {diff:.3e} > {ulps} ulps of its scale ({tolerance:.3e})"
    );
    diff
}
