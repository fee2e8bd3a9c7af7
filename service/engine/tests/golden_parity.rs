//! The Rust engine against the golden vectors of `models/golden/` (written by
//! `models/make_golden.py` from PyTorch and Python ONNX Runtime, random weights, seed 0):
//! padding, initial disparity, correlation lookup, every update iteration and upsampling.

use graft_engine::engine::image::{init_disparity_to_features, Padding};
use graft_engine::engine::lookup::{lookup, CorrLevel};
use graft_engine::engine::model::ModelSpec;
use graft_engine::engine::network::Network;
use graft_engine::runtime::SessionOptions;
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
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden");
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
    let g = Golden::load();
    let spec = ModelSpec::load(&g.dir).unwrap();
    let mut net = Network::load(spec, SessionOptions { intra_threads: 1 }).unwrap();
    let shape = &g.shapes["frame.left"];
    net.prepare(shape[2], shape[3]).unwrap();
    net.image_input("left").unwrap().copy_from_slice(&g.tensor("frame.left"));
    net.image_input("right").unwrap().copy_from_slice(&g.tensor("frame.right"));
    net.encode().unwrap();
    for i in 0..4 {
        let name = format!("encoder.corr{i}");
        assert_close_in_ulps(&name, net.corr_level(i), &g.tensor(&name), GRAPH_ULPS);
    }
    assert_close_in_ulps("encoder.hidden0", net.hidden(0), &g.tensor("encoder.hidden0"), GRAPH_ULPS);

    net.disparity_mut().copy_from_slice(&g.tensor("init.disp"));
    let iterations = g.manifest["iterations"].as_u64().unwrap();
    for it in 0..iterations {
        net.step().unwrap();
        let close = |what: &str, actual: &[f32]| {
            let name = format!("iter{it}.{what}");
            let diff = assert_close_in_ulps(&name, actual, &g.tensor(&name), ITERATED_ULPS);
            eprintln!("{name}: {:.1} ulps of its scale", diff / scale_ulp(&g.tensor(&name)));
        };
        close("corr", net.taps());
        close("disp", net.disparity());
        close("hidden0_out", net.hidden(0));
        close("disp_full", net.upsample().unwrap());
    }
}
