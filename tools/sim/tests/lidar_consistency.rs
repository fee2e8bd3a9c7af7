//! Every LiDAR point, projected with the calibration, lands where the camera's ground truth
//! sees the same surface (within the range noise), except at depth edges.

mod common;

use graft_sim::Simulator;
use nalgebra::Vector4;

#[test]
fn lidar_points_agree_with_the_ground_truth_depth() {
    let config = common::small_config(21);
    let noise = config.lidar.range_noise_m as f64;
    let sim = Simulator::new(config).unwrap();
    let (mut strict, mut at_edges, mut thin, mut bad) = (0usize, 0usize, 0usize, Vec::new());
    for index in 0..3 {
        let frame = sim.render(index);
        let gt = frame.truth.as_ref().unwrap();
        let fb = frame.calib.focal_baseline();
        let f = frame.calib.focal_px();
        let cx = frame.calib.principal_point().0;
        let (w, h) = (frame.width() as i64, frame.height() as i64);
        // The projection with the frame's calibration (computed once: debug builds are slow).
        let m = frame.calib.velo_to_left_image();
        for p in &frame.scan.points {
            let x = m * Vector4::new(p.x as f64, p.y as f64, p.z as f64, 1.0);
            if x.z <= 0.1 {
                continue;
            }
            let (u, v, z) = (x.x / x.z, x.y / x.z, x.z);
            if u < 0.0 || v < 0.0 || u > (w - 1) as f64 || v > (h - 1) as f64 {
                continue;
            }
            // Disparity is affine on planes, so interpolating it is exact on flat surfaces;
            // on curved ones it costs a few hundredths of a pixel. Across a small step (a
            // curb) the point lies between the depths of the four surrounding pixels.
            let tol = 5.0 * noise + 0.002 * z;
            if let Some(d_gt) = gt.disparity.bilinear(u as f32, v as f32) {
                let (d_gt, z_gt) = (d_gt as f64, fb / d_gt as f64);
                let (u0, v0) = (u.floor() as u32, v.floor() as u32);
                let (u1, v1) = ((u0 + 1).min(w as u32 - 1), (v0 + 1).min(h as u32 - 1));
                let four = [(u0, v0), (u1, v0), (u0, v1), (u1, v1)].map(|(x, y)| gt.depth.get(x, y) as f64);
                let (lo, hi) = four.iter().fold((f64::INFINITY, 0f64), |(a, b), &x| (a.min(x), b.max(x)));
                if (z - z_gt).abs() <= tol
                    || (fb / z - d_gt).abs() < 0.03
                    || (lo - tol..=hi + tol).contains(&z)
                {
                    strict += 1;
                    continue;
                }
            }
            // A depth edge: the LiDAR sits ~0.1 m beside/above and ~0.27 m behind the
            // camera, so near an edge it sees past (or onto) foreground objects up to
            // (f · 0.1 + |u - cx| · 0.27) / depth pixels away from where the camera does.
            let (ur, vr) = (u.round() as i64, v.round() as i64);
            let d_here = gt.disparity.get(ur as u32, vr as u32) as f64;
            let r = ((f * 0.1 + (u - cx).abs() * 0.27) * d_here.max(fb / z) / fb).ceil() as i64 + 2;
            // Sky, or a kink in disparity: it is affine on planes, so its second differences
            // vanish on the ground and on walls and jump at edges.
            let at = |x: i64, y: i64| gt.disparity.get(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32);
            let kink = 0.05 + 0.02 * d_here as f32;
            let edge_nearby = (vr - r..=vr + r).any(|y| {
                (ur - r..=ur + r).any(|x| {
                    let d = at(x, y);
                    d <= 0.0
                        || (at(x - 1, y) - 2.0 * d + at(x + 1, y)).abs() > kink
                        || (at(x, y - 1) - 2.0 * d + at(x, y + 1)).abs() > kink
                })
            });
            if edge_nearby {
                at_edges += 1;
            } else if z < 0.95 * fb / d_here {
                // In front of a smooth surface the camera sampled: a pole or wire thinner
                // than a pixel, which one ray per pixel can miss while a LiDAR beam hits it.
                thin += 1;
            } else {
                bad.push((index, u, v, z, fb / d_here));
            }
        }
    }
    let total = strict + at_edges + thin + bad.len();
    eprintln!(
        "{total} points in view: {strict} agree, {at_edges} at depth edges, {thin} on sub-pixel structures"
    );
    assert!(total > 10_000, "only {total} points in view");
    assert!(thin * 200 < total, "{thin} of {total} points hit structures the camera missed");
    assert!(
        bad.is_empty(),
        "{} of {total} points disagree away from depth edges: {:?}",
        bad.len(),
        &bad[..bad.len().min(8)]
    );
    assert!(strict as f64 > 0.9 * total as f64, "{strict} of {total} agree exactly, {at_edges} at edges");
}
