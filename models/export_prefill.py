#!/usr/bin/env python3
"""PrefillNet checkpoint -> prefill.onnx + prefill.json, with an ONNX Runtime parity check.

    models/.venv/bin/python models/export_prefill.py --checkpoint out/prefill/run/weights.pth \\
        --out models/prefill
    # random weights (tests, cost measurements), plus ORT timing at the KITTI padded size:
    models/.venv/bin/python models/export_prefill.py --random-seed 0 --out /tmp/prefill --time 1248x384

The graph: inputs `image` [1,3,H,W] (RGB, float 0..255) and `sparse_depth` [1,1,H,W]
(metres, 0 = no point), outputs `depth` [1,1,H,W] (metres) and `confidence` [1,1,H,W]
(exp(-s), in (0,1]); H and W dynamic, multiples of 32 (the caller pads: image edge
replication, sparse depth zeros). Opset 18, dynamo exporter, like export.py. The parity
check runs both on a random image with ~300 random points and fails above --tolerance.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from torch.export import Dim


from graft_models.cost import summarize, time_runs
from graft_models.onnx_export import OPSET, _quiet, dump_json, make_session
from graft_models.prefill_net import (
    B0, PAD_MULTIPLE, PrefillConfig, PrefillNet, count_macs, load_checkpoint, param_count)

TOLERANCE_M = 1e-3
FORMAT = "graft-prefill"
FORMAT_VERSION = 1


class PrefillGraph(nn.Module):
    """The graph: PrefillNet.forward (depth, confidence), input points not re-inserted."""

    def __init__(self, model: PrefillNet):
        super().__init__()
        self.model = model

    def forward(self, image, sparse_depth):
        return self.model(image, sparse_depth)


def example_inputs(height: int, width: int, points: int = 300, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    image = torch.nn.functional.avg_pool2d(torch.rand(1, 3, height, width, generator=g) * 255, 5, 1, 2)
    sparse = torch.zeros(1, 1, height, width)
    idx = torch.randperm(height * width, generator=g)[:points]
    sparse.view(-1)[idx] = 2.0 + torch.rand(points, generator=g) * 60.0
    return image, sparse


def manifest(model: PrefillNet, source: str) -> dict:
    shape = lambda c: [1, c, "H", "W"]  # noqa: E731
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "source": source,
        "opset": OPSET,
        "file": "prefill.onnx",
        "pad_multiple": PAD_MULTIPLE,
        "pad_mode": {"image": "replicate", "sparse_depth": "zeros"},
        "inputs": [
            {"name": "image", "shape": shape(3), "dtype": "float32", "units": "RGB 0..255"},
            {"name": "sparse_depth", "shape": shape(1), "dtype": "float32",
             "units": "metres, 0 = no point (valid > 0.1)"},
        ],
        "outputs": [
            {"name": "depth", "shape": shape(1), "dtype": "float32",
             "units": "metres; NOT re-inserted at input points: the caller writes its own "
                      "depth (and confidence 1) at pixels with sparse_depth > 0.1"},
            {"name": "confidence", "shape": shape(1), "dtype": "float32",
             "units": f"exp(-s) in (0, 1]: b = {B0} m / confidence is the predicted Laplace scale "
                      "(expected |depth error|, metres), bilinear from 1/4 resolution"},
        ],
        "config": model.cfg.to_dict(),
        "params": param_count(model),
    }


def export(model: PrefillNet, out: Path, source: str, parity_size=(64, 128),
           tolerance: float = TOLERANCE_M) -> dict:
    """Write prefill.onnx + prefill.json into out; raises if the parity check fails."""
    import onnx

    out.mkdir(parents=True, exist_ok=True)
    model = model.eval()
    graph = PrefillGraph(model).eval()
    hb, wb = Dim("h_blocks", min=1, max=256), Dim("w_blocks", min=1, max=256)
    dims = {2: hb * PAD_MULTIPLE, 3: wb * PAD_MULTIPLE}
    path = out / "prefill.onnx"
    with _quiet(), torch.no_grad():
        torch.onnx.export(graph, example_inputs(2 * PAD_MULTIPLE, 4 * PAD_MULTIPLE), str(path),
                          input_names=["image", "sparse_depth"], output_names=["depth", "confidence"],
                          dynamic_shapes=(dims, dims), opset_version=OPSET, external_data=False,
                          dynamo=True, verbose=False)
    # name the dynamic axes "H", "W" as prefill.json does; drop the exporter's metadata
    m = onnx.load(str(path))
    del m.graph.metadata_props[:]
    for v in [*m.graph.input, *m.graph.output]:
        for axis, sym in ((2, "H"), (3, "W")):
            v.type.tensor_type.shape.dim[axis].dim_param = sym
    onnx.save(m, str(path))

    h, w = parity_size
    image, sparse = example_inputs(h, w, seed=1)
    with torch.no_grad():
        depth_t, conf_t = graph(image, sparse)
    sess = make_session(path)
    depth_o, conf_o = sess.run(None, {"image": image.numpy(), "sparse_depth": sparse.numpy()})
    d_depth = float(np.abs(depth_o - depth_t.numpy()).max())
    d_conf = float(np.abs(conf_o - conf_t.numpy()).max())
    man = manifest(model, source)
    man["parity"] = {"frame": [h, w], "max_abs_diff_depth_m": d_depth, "max_abs_diff_confidence": d_conf,
                     "tolerance": tolerance}
    (out / "prefill.json").write_text(dump_json(man))
    if not (d_depth <= tolerance and d_conf <= tolerance):
        raise RuntimeError(f"parity failed: |d depth| {d_depth:.3g} m, |d conf| {d_conf:.3g} > {tolerance}")
    return man


def time_onnx(path: Path, height: int, width: int, runs: int = 20, threads: int = 2) -> dict:
    image, sparse = example_inputs(height, width)
    sess = make_session(path, threads=threads)
    feeds = {"image": image.numpy(), "sparse_depth": sparse.numpy()}
    return summarize(time_runs(sess, feeds, runs, warmup=3))


def parse_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")  # WxH, as "1248x384" is usually written
    return int(h), int(w)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--checkpoint", type=Path, help="train_prefill.py weights.pth / last.pth")
    p.add_argument("--random-seed", type=int, help="random weights instead of a checkpoint")
    p.add_argument("--parity-size", default="128x64", help="WxH of the parity frame (multiples of 32)")
    p.add_argument("--tolerance", type=float, default=TOLERANCE_M)
    p.add_argument("--time", metavar="WxH", help="also time ONNX Runtime (2 threads, median of --runs)")
    p.add_argument("--runs", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(2)
    if args.checkpoint:
        model = load_checkpoint(str(args.checkpoint))
        source = f"checkpoint {args.checkpoint.name} sha256 {hashlib.sha256(args.checkpoint.read_bytes()).hexdigest()}"
    elif args.random_seed is not None:
        torch.manual_seed(args.random_seed)
        model = PrefillNet(PrefillConfig()).eval()
        for mod in model.modules():  # non-trivial head so the parity check sees every branch
            if isinstance(mod, nn.Conv2d) and mod is model.head:
                nn.init.normal_(mod.weight, std=0.05)
        source = f"random weights, seed {args.random_seed}"
    else:
        p.error("give --checkpoint or --random-seed")
    try:
        man = export(model, args.out, source, parse_size(args.parity_size), args.tolerance)
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    par = man["parity"]
    print(f"exported {args.out / 'prefill.onnx'}: {man['params']} params; parity at {par['frame']}: "
          f"max |d depth| {par['max_abs_diff_depth_m']:.2e} m, |d conf| {par['max_abs_diff_confidence']:.2e}")
    if args.time:
        h, w = parse_size(args.time)
        t = time_onnx(args.out / "prefill.onnx", h, w, args.runs)
        macs = count_macs(model, h, w)
        print(f"{w}x{h}: {macs / 1e6:.0f} M MACs; ORT 2 threads: median {t['median']:.2f} ms "
              f"(min {t['min']:.2f}, max {t['max']:.2f}, {t['runs']} runs)")
        print(json.dumps({"macs": macs, "ort_ms": t}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
