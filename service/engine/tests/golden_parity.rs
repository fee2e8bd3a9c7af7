//! The Rust engine against the golden vectors of `models/golden/` (written by
//! `models/make_golden.py` from PyTorch and Python ONNX Runtime, random weights, seed 0):
//! padding, initial disparity, correlation lookup, every update iteration and upsampling;
//! and of `models/golden-census/`, the same loop for a model with the fixed census term
//! (its looked-up taps include the census taps).

use graft_engine::engine::convex::ConvexUpsampler;
use graft_engine::engine::helper::PixelHelper;
use graft_engine::engine::image::{init_disparity_to_features, Padding};
use graft_engine::engine::lookup::{lookup, CorrLevel};
use graft_engine::engine::network::{Network, NetworkError};
use graft_engine::{ModelSpec, SessionOptions};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

mod tolerance;
use tolerance::{assert_close_in_ulps, scale_ulp, GRAPH_ULPS};

/// The engine's own loop (Rust lookup, its summation order) against PyTorch's, fed back
/// for 8 iterations: differences compound a little, so twice the graph tolerance.
const ITERATED_ULPS: f32 = 2.0 * GRAPH_ULPS;

struct Golden {
    dir: PathBuf,
    shapes: HashMap<String, Vec<usize>>,
    files: HashMap<String, String>,
    manifest: serde_json::Value,
}

impl Golden {
    fn load() -> Self {
        Self::load_from("golden")
    }

    fn load_from(folder: &str) -> Self {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models").join(folder);
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("golden.json")).unwrap()).unwrap();
        let mut shapes = HashMap::new();
        let mut files = HashMap::new();
        for t in manifest["tensors"].as_array().unwrap() {
            let name = t["name"].as_str().unwrap().to_string();
            assert_eq!(t["dtype"], "float32");
            shapes.insert(
                name.clone(),
                t["shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect(),
            );
            files.insert(name, t["file"].as_str().unwrap().to_string());
        }
        Self { dir, shapes, files, manifest }
    }

    fn tensor(&self, name: &str) -> Vec<f32> {
        let bytes = std::fs::read(self.dir.join(&self.files[name])).unwrap();
        let values: Vec<f32> =
            bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        assert_eq!(values.len(), self.shapes[name].iter().product::<usize>(), "{name}");
        values
    }
}

#[test]
fn padding_and_initial_disparity_follow_the_contract() {
    let g = Golden::load();
    let checks = &g.manifest["checks"];
    let raw = checks["padding"]["raw_hw"].as_array().unwrap();
    let (h0, w0) = (raw[0].as_u64().unwrap() as usize, raw[1].as_u64().unwrap() as usize);
    let pads = &checks["padding"]["pads"];
    let p = Padding::new(w0, h0, ModelSpec::load(&g.dir).unwrap().input.pad_multiple);
    assert_eq!(
        [p.left, p.right, p.top, p.bottom],
        ["left", "right", "top", "bottom"].map(|k| pads[k].as_u64().unwrap() as usize)
    );
    // Unpadding the last full-resolution disparity gives the published map.
    let mut unpadded = vec![0.0; w0 * h0];
    p.unpad_plane(&g.tensor("iter7.disp_full"), &mut unpadded);
    assert_eq!(unpadded, g.tensor("final.disp"));
    // Known-block-mean initial disparity at feature resolution.
    let fs = checks["init_disparity"]["feature_stride"].as_u64().unwrap() as usize;
    let full = g.tensor("init.disp_full");
    let mut init = vec![0.0; (p.padded_width() / fs) * (p.padded_height() / fs)];
    init_disparity_to_features(&full, p.padded_width(), p.padded_height(), fs, &mut init);
    assert_close_in_ulps("init.disp", &init, &g.tensor("init.disp"), GRAPH_ULPS);
}

#[test]
fn lookup_matches_raft_stereo_sampling() {
    let g = Golden::load();
    let levels: Vec<Vec<f32>> = (0..4).map(|i| g.tensor(&format!("lookup.corr{i}"))).collect();
    let shape0 = &g.shapes["lookup.corr0"];
    let (h, w) = (shape0[0], shape0[1]);
    let corr: Vec<CorrLevel> = (0..4)
        .map(|i| CorrLevel { data: &levels[i], row_len: g.shapes[&format!("lookup.corr{i}")][2] })
        .collect();
    let mut taps = vec![0.0; g.tensor("lookup.taps").len()];
    lookup(&corr, 4, &g.tensor("lookup.disp"), h, w, &mut taps);
    assert_close_in_ulps("lookup.taps", &taps, &g.tensor("lookup.taps"), GRAPH_ULPS);
}

#[test]
fn every_iteration_matches_pytorch() {
    every_iteration_matches(&Golden::load());
}

#[test]
fn every_iteration_with_the_census_term_matches_pytorch() {
    let g = Golden::load_from("golden-census");
    let spec = ModelSpec::load(&g.dir).unwrap();
    assert_eq!(spec.network.fine.len(), 1, "the census golden model has its census term");
    every_iteration_matches(&g);
}

fn every_iteration_matches(g: &Golden) {
    let spec = ModelSpec::load(&g.dir).unwrap();
    let mut net = Network::load(spec, SessionOptions { intra_threads: 1 }).unwrap();
    let shape = &g.shapes["frame.left"];
    let mut b = net.prepare(shape[2], shape[3]).unwrap();
    let raw = g.manifest["checks"]["padding"]["raw_hw"].as_array().unwrap();
    let (h0, w0) = (raw[0].as_u64().unwrap() as usize, raw[1].as_u64().unwrap() as usize);
    let padding = Padding::new(w0, h0, net.spec().input.pad_multiple);
    b.image_input("left").unwrap().copy_from_slice(&g.tensor("frame.left"));
    b.image_input("right").unwrap().copy_from_slice(&g.tensor("frame.right"));
    net.encode(&mut b).unwrap();
    for i in 0..4 {
        let name = format!("encoder.corr{i}");
        assert_close_in_ulps(&name, b.corr_level(i), &g.tensor(&name), GRAPH_ULPS);
    }
    assert_close_in_ulps("encoder.hidden0", b.hidden(0), &g.tensor("encoder.hidden0"), GRAPH_ULPS);

    b.disparity_mut().copy_from_slice(&g.tensor("init.disp"));
    let iterations = g.manifest["iterations"].as_u64().unwrap();
    for it in 0..iterations {
        net.step(&mut b).unwrap();
        let close = |what: &str, actual: &[f32]| {
            let name = format!("iter{it}.{what}");
            let diff = assert_close_in_ulps(&name, actual, &g.tensor(&name), ITERATED_ULPS);
            eprintln!("{name}: {:.1} ulps of its scale", diff / scale_ulp(&g.tensor(&name)));
        };
        close("corr", b.taps());
        close("disp", b.disparity());
        close("hidden0_out", b.hidden(0));
        close("disp_full", net.upsample(&mut b).unwrap());
        // The product's path: mask.onnx + the Rust convex upsampling, into the frame window.
        let mut frame = vec![0.0; w0 * h0];
        net.upsample_into(&mut b, &padding, &mut frame).unwrap();
        let mut reference = vec![0.0; w0 * h0];
        padding.unpad_plane(&g.tensor(&format!("iter{it}.disp_full")), &mut reference);
        assert_close_in_ulps(&format!("iter{it} frame"), &frame, &reference, ITERATED_ULPS);
    }
}

#[test]
fn rust_convex_upsampling_matches_the_reference() {
    let g = Golden::load();
    let (disp, mask) = (g.tensor("convex.disp"), g.tensor("convex.mask"));
    let shape = &g.shapes["convex.disp"];
    let (fh, fw, f) = (shape[2], shape[3], 8);
    // s = 1: the network-resolution result itself (a padding with nothing to crop).
    let mut up = vec![0.0; fh * f * fw * f];
    ConvexUpsampler::new(fh, fw, f, 1).upsample(
        &disp,
        &mask,
        &Padding::new(fw * f, fh * f, f),
        &mut up,
        None,
    );
    assert_close_in_ulps("convex.disp_up", &up, &g.tensor("convex.disp_up"), GRAPH_ULPS);
    // s = 2: then the bilinear x2 upscale (golden upscale.disp is that of convex.disp_up).
    let (h, w) = (fh * f * 2, fw * f * 2);
    let mut full = vec![0.0; h * w];
    ConvexUpsampler::new(fh, fw, f, 2).upsample(&disp, &mask, &Padding::new(w, h, 2 * f), &mut full, None);
    let upscaled = g.tensor("upscale.disp");
    assert_close_in_ulps("upscale.disp", &full, &upscaled, GRAPH_ULPS);
    // A frame window of it is written as the crop of the whole (unpadding fused in).
    let window = Padding::new(w - 5, h - 3, 2 * f);
    assert_eq!((window.left, window.top, window.padded_width(), window.padded_height()), (2, 1, w, h));
    let mut cropped = vec![0.0; (w - 5) * (h - 3)];
    // (on two pixel threads: the same bits)
    let helper = PixelHelper::spawn().unwrap();
    ConvexUpsampler::new(fh, fw, f, 2).upsample(&disp, &mask, &window, &mut cropped, Some(&helper));
    let mut expected = vec![0.0; cropped.len()];
    window.unpad_plane(&full, &mut expected);
    assert_eq!(cropped, expected);
}

#[test]
fn buffers_run_only_with_the_network_that_bound_them() {
    let g = Golden::load();
    let load =
        || Network::load(ModelSpec::load(&g.dir).unwrap(), SessionOptions { intra_threads: 1 }).unwrap();
    let (mut first, mut second) = (load(), load());
    let mut bound = first.prepare(64, 256).unwrap();
    assert!(matches!(second.encode(&mut bound), Err(NetworkError::ForeignBinding)));
    assert!(matches!(second.step(&mut bound), Err(NetworkError::ForeignBinding)));
    first.encode(&mut bound).unwrap();
    first.step(&mut bound).unwrap();
}

/// A step stopped by its watchdog (a stop time already past: the update graph does not run)
/// changes nothing: the next steps give the bits of a network that was never stopped.
#[test]
fn a_stopped_step_changes_nothing() {
    use graft_engine::engine::stopper::RunEnd;
    use std::time::Instant;
    let g = Golden::load_from("golden-census");
    let shape = &g.shapes["frame.left"];
    let run = |stop_first: bool| {
        let spec = ModelSpec::load(&g.dir).unwrap();
        let mut net = Network::load(spec, SessionOptions { intra_threads: 1 }).unwrap();
        let mut b = net.prepare(shape[2], shape[3]).unwrap();
        b.image_input("left").unwrap().copy_from_slice(&g.tensor("frame.left"));
        b.image_input("right").unwrap().copy_from_slice(&g.tensor("frame.right"));
        net.encode(&mut b).unwrap();
        b.disparity_mut().copy_from_slice(&g.tensor("init.disp"));
        if stop_first {
            let (disp, hidden) = (b.disparity().to_vec(), b.hidden(0).to_vec());
            let (update, end) = net.step_until(&mut b, Some(Instant::now())).unwrap();
            assert_eq!((update, end), (0.0, RunEnd::Stopped));
            assert_eq!(
                (b.disparity(), b.hidden(0)),
                (&disp[..], &hidden[..]),
                "the stopped step changed the state"
            );
        }
        for _ in 0..3 {
            let (_, end) =
                net.step_until(&mut b, Some(Instant::now() + std::time::Duration::from_secs(60))).unwrap();
            assert_eq!(end, RunEnd::Completed);
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        (bits(b.disparity()), bits(b.hidden(0)))
    };
    assert_eq!(run(true), run(false));
}
