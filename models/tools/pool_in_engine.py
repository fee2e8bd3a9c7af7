#!/usr/bin/env python3
"""Re-export an exported model's encoder so that the engine pools the images
(`input.downscale_by = "engine"`, CONTRACT.md §1-2), without touching its other graphs.

    models/.venv/bin/python models/tools/pool_in_engine.py models/default     # checkpoint.pth

It re-exports every graph from the same weights into a scratch folder the old way and checks
that they come out byte-identical to the committed ones (so the weights and the exporter are
the same), then exports the encoder taking the pooled pair, checks on an integer-valued frame
(what camera bytes give) that it computes what the old one did, and replaces encoder.onnx and
its entry in model.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from graft_models.fine import load_any
from graft_models.onnx_export import GRAPH_FILES, GraphRunner, dump_json, export_graphs

# Both encoders see bit-identical pooled values (means of 4 integers are exact in float32);
# what is left is ONNX Runtime fusing the first nodes differently.
MAX_REL_DIFF = 1e-5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model_dir", type=Path)
    args = parser.parse_args()
    d = args.model_dir
    manifest = json.loads((d / "model.json").read_text())
    if manifest["input"].get("downscale_by", "graph") == "engine":
        print(f"{d}: the engine pools its images already")
        return 0
    model = load_any(str(d / "checkpoint.pth"))
    with tempfile.TemporaryDirectory() as scratch:
        old, new = Path(scratch) / "graph", Path(scratch) / "engine"
        export_graphs(model, old, name=manifest["name"], source=manifest["source"])
        for graph, file in GRAPH_FILES.items():
            if (old / file).read_bytes() != (d / file).read_bytes():
                print(f"{d / file}: the re-export differs: not the same weights or exporter", file=sys.stderr)
                return 1
        fresh = export_graphs(model, new, name=manifest["name"], source=manifest["source"], downscale_by="engine")
        for graph in ("update", "upsample", "mask"):
            if (old / GRAPH_FILES[graph]).read_bytes() != (new / GRAPH_FILES[graph]).read_bytes():
                print(f"{graph}: changed with the encoder's inputs (it must not)", file=sys.stderr)
                return 1
        # The old and the new encoder on the same integer-valued frame (the runner pools
        # for the new one, as the engine does).
        pm = model.cfg.pad_multiple
        g = torch.Generator().manual_seed(0)
        frame = {k: torch.randint(0, 256, (1, 3, 4 * pm, 12 * pm), generator=g).float().numpy()
                 for k in ("left", "right")}
        extra = model.cfg.extra_channels
        if extra:
            for k in ("left_xyz", "right_xyz"):
                xyz = torch.zeros(1, extra, 4 * pm, 12 * pm)
                xyz[:, :, ::7, ::5] = torch.rand(1, extra, *xyz[:, :, ::7, ::5].shape[2:], generator=g) * 20
                frame[k] = xyz.numpy()
        ref = GraphRunner(old).encode(frame)
        got = GraphRunner(new).encode(frame)
        for name, r in ref.items():
            rel = float(np.abs(got[name] - r).max() / max(np.abs(r).max(), 1e-12))
            if not rel <= MAX_REL_DIFF:
                print(f"encoder output {name}: relative difference {rel:.3g} > {MAX_REL_DIFF}", file=sys.stderr)
                return 1
        shutil.copy(new / GRAPH_FILES["encoder"], d / GRAPH_FILES["encoder"])
    manifest["input"]["downscale_by"] = "engine"
    manifest["graphs"]["encoder"] = fresh["graphs"]["encoder"]
    (d / "model.json").write_text(dump_json(manifest))
    print(f"{d}: encoder.onnx now takes the pooled pair (input.downscale_by = engine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
