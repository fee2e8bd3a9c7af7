#!/usr/bin/env python3
"""Issue 16 probe: the exported probe graphs (cost_probe.py --keep-graphs DIR) vs PyTorch.

    taskset -c 1 models/.venv/bin/python models/probe/check_parity.py out/probe16/graphs

Rebuilds each candidate with cost_probe.py's seed (0), runs encoder.onnx and update.onnx
(1 thread) on the same inputs and prints max |ONNX - PyTorch| of every output.
"""
import sys
from pathlib import Path

import numpy as np
import torch

from graft_models.fine import ProbeStereo, candidates
from graft_models.fine_cost import ProbeEncoderGraph, ProbeUpdateGraph, measure_static
from graft_models.onnx_export import make_session

torch.set_num_threads(1)
root = Path(sys.argv[1])
for name, pc in candidates().items():
    d = root / name
    if not (d / "update.onnx").exists():
        continue
    torch.manual_seed(0)
    model = ProbeStereo(pc).eval()
    st = measure_static(model)
    left, right = st["images"]
    upd = st["update_inputs"]
    with torch.no_grad():
        enc_ref = ProbeEncoderGraph(model)(left, right)
        upd_ref = ProbeUpdateGraph(model)(*upd.values())
    enc_got = make_session(d / "encoder.onnx", 1).run(None, {"left": left.numpy(), "right": right.numpy()})
    upd_got = make_session(d / "update.onnx", 1).run(None, {k: v.numpy() for k, v in upd.items()})
    e = max(float(np.abs(a - b.numpy()).max() / (1 + np.abs(b.numpy()).max())) for a, b in zip(enc_got, enc_ref))
    u = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(upd_got, upd_ref))
    print(f"{name}: encoder max rel diff {e:.2e}, update max abs diff {u:.2e}", flush=True)
