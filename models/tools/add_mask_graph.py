#!/usr/bin/env python3
"""Add `mask.onnx` (the convex-upsampling mask head alone, CONTRACT.md §6) to an exported
model directory, without touching its other graphs.

    models/.venv/bin/python models/tools/add_mask_graph.py models/default            # checkpoint.pth
    models/.venv/bin/python models/tools/add_mask_graph.py models/golden-fusion \\
        --config graft-cpu --extra-channels 3 --random-seed 0                      # random weights

It re-exports every graph from the same weights into a scratch folder, checks that
encoder/update/upsample come out byte-identical to the committed ones (so the weights are
the same), then copies mask.onnx and adds its entry to model.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path


from graft_models import preset
from graft_models.fine import load_any
from graft_models.onnx_export import GRAPH_FILES, dump_json, export_graphs
from graft_models.random_init import random_model


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model_dir", type=Path)
    parser.add_argument("--config", help="preset, for --random-seed")
    parser.add_argument("--extra-channels", type=int, default=0)
    parser.add_argument("--random-seed", type=int)
    args = parser.parse_args()
    manifest = json.loads((args.model_dir / "model.json").read_text())
    if args.random_seed is not None:
        model = random_model(preset(args.config).replace(extra_channels=args.extra_channels), args.random_seed)
    else:
        model = load_any(str(args.model_dir / "checkpoint.pth"))
    with tempfile.TemporaryDirectory() as scratch:
        fresh = export_graphs(model, scratch, name=manifest["name"], source=manifest["source"],
                              downscale_by=manifest["input"].get("downscale_by", "graph"))
        for graph in ("encoder", "update", "upsample"):
            ours, theirs = Path(scratch) / GRAPH_FILES[graph], args.model_dir / GRAPH_FILES[graph]
            if ours.read_bytes() != theirs.read_bytes():
                print(f"{theirs}: the re-export differs: not the same weights or exporter", file=sys.stderr)
                return 1
        shutil.copy(Path(scratch) / GRAPH_FILES["mask"], args.model_dir / GRAPH_FILES["mask"])
    manifest["graphs"]["mask"] = fresh["graphs"]["mask"]
    (args.model_dir / "model.json").write_text(dump_json(manifest))
    print(f"{args.model_dir}: added {GRAPH_FILES['mask']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
