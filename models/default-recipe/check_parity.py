#!/usr/bin/env python3
"""Architecture search: the candidates' exported graphs (cost_candidates.py --keep-graphs DIR) vs PyTorch.

    taskset -c 1 models/.venv/bin/python models/default-recipe/check_parity.py out/probe16/graphs

Rebuilds each candidate with cost_candidates.py's seed (0), runs encoder.onnx and update.onnx
(1 thread) on the same inputs and prints max |ONNX - PyTorch| of every output.
"""
import sys
from pathlib import Path

import numpy as np
import torch

from graft_models.fine import FineStereo, candidates
from graft_models.fine_cost import FineEncoderGraph, FineUpdateGraph, measure_static
from graft_models.onnx_export import make_session

torch.set_num_threads(1)
root = Path(sys.argv[1])
for name, pc in candidates().items():
    d = root / name
    if not (d / "update.onnx").exists():
        continue
    torch.manual_seed(0)
    model = FineStereo(pc).eval()
    st = measure_static(model)
    left, right = st["images"]
    upd = st["update_inputs"]
    with torch.no_grad():
        enc_ref = FineEncoderGraph(model)(left, right)
        upd_ref = FineUpdateGraph(model)(*upd.values())
    enc_got = make_session(d / "encoder.onnx", 1).run(None, {"left": left.numpy(), "right": right.numpy()})
    upd_got = make_session(d / "update.onnx", 1).run(None, {k: v.numpy() for k, v in upd.items()})
    e = max(float(np.abs(a - b.numpy()).max() / (1 + np.abs(b.numpy()).max())) for a, b in zip(enc_got, enc_ref))
    u = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(upd_got, upd_ref))
    print(f"{name}: encoder max rel diff {e:.2e}, update max abs diff {u:.2e}", flush=True)
