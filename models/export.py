#!/usr/bin/env python3
"""Checkpoint + config -> encoder.onnx, update.onnx, upsample.onnx and model.json.

    # this repo's checkpoint (the config is inside it)
    models/.venv/bin/python models/export.py --checkpoint run/ckpt.pth --out out/graft-cpu
    # an official RAFT-Stereo checkpoint: name its config
    models/.venv/bin/python models/export.py --checkpoint raftstereo-realtime.pth \\
        --config raft-stereo-realtime --out out/realtime
    # a checkpoint with fine matching terms (graft_models/fine.py, e.g. census2)
    models/.venv/bin/python models/export.py --checkpoint run/weights.pth --name graft-cpu-census2 --out out/c2
    # random weights (contract tests, cost measurements)
    models/.venv/bin/python models/export.py --config graft-cpu --random-seed 0 --out out/rand

After exporting, the script runs the graphs with Python onnxruntime in the loop the Rust
engine runs (encoder, then lookup + update per iteration, upsample) and compares the
full-resolution disparity of every iteration with the PyTorch forward pass from a
non-zero initial disparity; it fails (exit 1) above --tolerance. See models/CONTRACT.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from graft_models.anytime import Damping
from graft_models.config import PRESETS, GraftConfig, preset
from graft_models.fine import is_fine_checkpoint, load_fine
from graft_models.model import load_checkpoint
from graft_models.onnx_export import DOWNSCALE_BY, dump_json, export_graphs, parity_check
from graft_models.random_init import random_model

PARITY_ITERS = 8
PARITY_TOLERANCE_PX = 1e-3


def resolve_config(arg: str | None) -> GraftConfig | None:
    if arg is None:
        return None
    if arg in PRESETS:
        return preset(arg)
    return GraftConfig.from_dict(json.loads(Path(arg).read_text()))


def parse_size(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export(
    out: Path,
    config: GraftConfig | None = None,
    checkpoint: Path | None = None,
    random_seed: int | None = None,
    name: str | None = None,
    parity_size: tuple[int, int] | None = None,
    iters: int = PARITY_ITERS,
    tolerance: float = PARITY_TOLERANCE_PX,
    max_iters: int | None = None,
    damping: Damping | None = None,
    downscale_by: str = "engine",
) -> dict:
    """Export and verify; returns the written model.json content. Raises on a parity failure."""
    if max_iters is not None and max_iters < 1:
        raise ValueError(f"max_iters must be at least 1, got {max_iters}")
    if damping is not None and max_iters is None:
        raise ValueError("a damping is part of the model's anytime curve: give max_iters with it")
    if checkpoint is not None and is_fine_checkpoint(str(checkpoint)):
        if config is not None:
            raise ValueError("a checkpoint with fine terms carries its own config: drop --config")
        model = load_fine(str(checkpoint))
        source = f"checkpoint {checkpoint.name} sha256 {sha256(checkpoint)}"
    elif checkpoint is not None:
        model = load_checkpoint(str(checkpoint), cfg=config)
        source = f"checkpoint {checkpoint.name} sha256 {sha256(checkpoint)}"
    elif config is not None and random_seed is not None:
        model = random_model(config, random_seed)
        source = f"random weights, seed {random_seed}"
    else:
        raise ValueError("give --checkpoint, or --config with --random-seed")
    cfg = model.cfg
    default = getattr(getattr(model, "fcfg", None), "name", None)
    name = name or default or next((k for k, f in PRESETS.items() if f() == cfg), "custom")
    manifest = export_graphs(model, out, name=name, source=source, downscale_by=downscale_by)
    pm = cfg.pad_multiple
    height, width = parity_size or (2 * pm, 8 * pm)
    if height % pm or width % pm:
        raise ValueError(f"parity size must be a multiple of the pad multiple {pm}")
    diff = parity_check(model, out, height, width, iters=iters)
    manifest["parity"] = {
        "frame": [height, width],
        "iterations": iters,
        "init_disparity": "non-zero (random 4..24 px, top quarter 0 = unknown)",
        "max_abs_diff_px": diff,
        "tolerance_px": tolerance,
    }
    if max_iters is not None:
        # What the held-out anytime curve supports (CONTRACT.md): graftd's default cap.
        manifest["anytime"] = {"max_iters": max_iters}
        if damping is not None:
            # How graftd's loop damps the steps past `after` (CONTRACT.md §4).
            manifest["anytime"]["damping"] = damping.to_json()
    (out / "model.json").write_text(dump_json(manifest))
    if not diff <= tolerance:
        raise RuntimeError(f"parity check failed: max |onnx - torch| = {diff:.3g} px > {tolerance} px")
    return manifest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--config", help=f"preset ({', '.join(PRESETS)}) or a GraftConfig JSON file")
    parser.add_argument("--checkpoint", type=Path, help="this repo's checkpoint or an official RAFT-Stereo .pth")
    parser.add_argument("--random-seed", type=int, help="export random weights (no checkpoint)")
    parser.add_argument("--name", help="model name written to model.json")
    parser.add_argument("--parity-size", type=parse_size, help="HxW of the parity check frame (multiple of the pad multiple)")
    parser.add_argument("--iters", type=int, default=PARITY_ITERS)
    parser.add_argument("--tolerance", type=float, default=PARITY_TOLERANCE_PX)
    parser.add_argument("--max-iters", type=int,
                        help="the most iterations the model's held-out curve supports (model.json "
                             "anytime.max_iters; graftd's cap; absent: 8)")
    parser.add_argument("--damping", type=Damping.parse,
                        help="AFTER:RATE: the loop damps step AFTER + k by RATE^(k+1) (model.json "
                             "anytime.damping, CONTRACT.md §4; needs --max-iters)")
    parser.add_argument("--downscale-by", choices=DOWNSCALE_BY, default="engine",
                        help="who pools the images by network.input_downscale (CONTRACT.md §1): the "
                             "engine (default: cheaper) or the encoder graph (older models)")
    args = parser.parse_args()
    try:
        manifest = export(
            args.out, resolve_config(args.config), args.checkpoint, args.random_seed,
            args.name, args.parity_size, args.iters, args.tolerance, args.max_iters, args.damping,
            args.downscale_by,
        )
    except (RuntimeError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    p = manifest["parity"]
    print(
        f"exported {manifest['name']} to {args.out}: parity over {p['iterations']} iterations at "
        f"{p['frame'][0]}x{p['frame'][1]}: max |onnx - torch| = {p['max_abs_diff_px']:.2e} px"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
