//! The right image is rendered from the right camera, so a left pixel's colour must be found
//! in the right image at `u - d` (its ground-truth disparity) wherever it is not occluded.

mod common;

use graft_sim::{CameraConfig, Frame, Simulator};
use image::RgbImage;

/// Bilinear sample of the right image at sub-pixel `x` on row `v`.
fn sample(img: &RgbImage, x: f32, v: u32) -> Option<[f32; 3]> {
    if x < 0.0 || x > (img.width() - 1) as f32 {
        return None;
    }
    let x0 = x.floor() as u32;
    let x1 = (x0 + 1).min(img.width() - 1);
    let f = x - x0 as f32;
    let (a, b) = (img.get_pixel(x0, v).0, img.get_pixel(x1, v).0);
    Some(std::array::from_fn(|c| a[c] as f32 * (1.0 - f) + b[c] as f32 * f))
}

/// Mean absolute colour difference (DN) over non-occluded pixels with valid disparity,
/// matching at the ground truth and at zero disparity, and the number of pixels compared.
fn errors(frame: &Frame) -> (f64, f64, usize) {
    let gt = frame.truth.as_ref().unwrap();
    let occ = gt.occlusion.as_ref().unwrap();
    let (mut at_gt, mut at_zero, mut n) = (0.0, 0.0, 0usize);
    for v in 0..frame.height() {
        for u in 0..frame.width() {
            let d = gt.disparity.get(u, v);
            if d <= 0.0 || occ.get(u, v) != 0 {
                continue;
            }
            let Some(matched) = sample(&frame.right, u as f32 - d, v) else { continue };
            let left = frame.left.get_pixel(u, v).0;
            let zero = frame.right.get_pixel(u, v).0;
            for c in 0..3 {
                at_gt += (left[c] as f64 - matched[c] as f64).abs();
                at_zero += (left[c] as f64 - zero[c] as f64).abs();
            }
            n += 1;
        }
    }
    (at_gt / (3 * n) as f64, at_zero / (3 * n) as f64, n)
}

#[test]
fn clean_cameras_agree_at_the_ground_truth_disparity() {
    let sim = Simulator::new(common::small_config(11).with_camera(CameraConfig::clean())).unwrap();
    for index in 0..2 {
        let frame = sim.render(index);
        let (at_gt, at_zero, n) = errors(&frame);
        eprintln!("clean frame {index}: {at_gt:.2} DN at the ground truth, {at_zero:.2} DN at zero disparity ({n} px)");
        assert!(n > 20_000, "frame {index}: only {n} comparable pixels");
        // What is left is interpolating texture between pixel centres (~1 DN).
        assert!(at_gt < 2.5, "frame {index}: {at_gt:.2} DN at the ground truth");
        assert!(at_gt < 0.2 * at_zero, "frame {index}: {at_gt:.2} vs {at_zero:.2} DN at zero disparity");
    }
}

#[test]
fn occluded_pixels_are_the_ones_that_do_not_match() {
    let sim = Simulator::new(common::small_config(13).with_camera(CameraConfig::clean())).unwrap();
    let frame = sim.render(1);
    let gt = frame.truth.as_ref().unwrap();
    let occ = gt.occlusion.as_ref().unwrap();
    let (mut visible, mut hidden) = ((0.0, 0usize), (0.0, 0usize));
    for v in 0..frame.height() {
        for u in 0..frame.width() {
            let d = gt.disparity.get(u, v);
            if d <= 0.0 {
                continue;
            }
            // Left of x = d the point is outside the right image: occluded by definition.
            if (u as f32) < d - 1.0 {
                assert_eq!(occ.get(u, v), 1, "({u}, {v}) with disparity {d} is outside the right image");
                continue;
            }
            let Some(matched) = sample(&frame.right, u as f32 - d, v) else { continue };
            let left = frame.left.get_pixel(u, v).0;
            let err = (0..3).map(|c| (left[c] as f64 - matched[c] as f64).abs()).sum::<f64>() / 3.0;
            let bucket = if occ.get(u, v) == 0 { &mut visible } else { &mut hidden };
            bucket.0 += err;
            bucket.1 += 1;
        }
    }
    assert!(hidden.1 > 200, "only {} occluded pixels inside the right view", hidden.1);
    let (visible, hidden) = (visible.0 / visible.1 as f64, hidden.0 / hidden.1 as f64);
    eprintln!("occluded {hidden:.2} DN vs visible {visible:.2} DN");
    assert!(hidden > 3.0 * visible, "occluded {hidden:.2} DN vs visible {visible:.2} DN");
}

#[test]
fn noisy_cameras_still_match_far_better_at_the_ground_truth() {
    let sim = Simulator::new(common::small_config(12)).unwrap();
    let frame = sim.render(3);
    let (at_gt, at_zero, _) = errors(&frame);
    eprintln!("noisy: {at_gt:.2} DN at the ground truth, {at_zero:.2} DN at zero disparity");
    // Two independent ~2 DN noises and a ~5% gain difference on top of interpolation.
    assert!(at_gt < 5.0 && at_gt < 0.4 * at_zero, "{at_gt:.2} vs {at_zero:.2} DN");
}
