#!/usr/bin/env python3
"""Golden vectors for the Rust engine: models/golden/.

    models/.venv/bin/python models/make_golden.py            # (re)writes models/golden/
    models/.venv/bin/python models/make_golden.py --variant census2   # models/golden-census/
    models/.venv/bin/python models/make_golden.py --out DIR

The `census2` variant is the same case for graft-cpu with the fixed census matching term
(graft_models/fine.py): its looked-up taps carry the census taps after the pyramid's.

A small deterministic case of the CPU default configuration (random weights, fixed seed):
the exported graphs + model.json, every graph run's inputs and outputs over 8 iterations
from a non-zero initial disparity (feature-resolution and upsampled disparity after each
iteration), and stand-alone cases for the pieces the Rust side implements itself
(padding, initial disparity to feature resolution, correlation lookup, convex
upsampling, the 2x upscale, unpadding). Raw little-endian float32 .bin files, described
by golden.json (format in CONTRACT.md, "Golden vectors").
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


from graft_models.config import graft_cpu
from graft_models.fine import candidates
from graft_models.corr import corr_pyramid, correlation_volume, lookup
from graft_models.geometry import (
    InputPadder,
    convex_upsample,
    upscale_disparity,
)
from graft_models.onnx_export import GRAPH_FILES, GraphRunner, dump_json, export_graphs, fine_terms, model_manifest
from graft_models.random_init import random_model

SEED = 0
RAW_HW = (59, 251)  # padded to 64x256: uneven pads on both axes exercise InputPadder
ITERATIONS = 8
FORMAT = "graft-golden"
FORMAT_VERSION = 1
# variant -> (model config, default output folder)
VARIANTS = {
    "graft-cpu": (graft_cpu, "golden"),
    "census2": (lambda: candidates()["census2"], "golden-census"),
}


class Writer:
    def __init__(self, out: Path):
        self.out = out
        self.tensors: list[dict] = []
        self.names: set[str] = set()

    def add(self, name: str, value) -> str:
        array = np.ascontiguousarray(np.asarray(value, dtype=np.float32))
        if name in self.names:
            raise ValueError(f"duplicate tensor {name}")
        self.names.add(name)
        file = f"{name}.bin"
        (self.out / file).write_bytes(array.astype("<f4").tobytes())
        self.tensors.append({"name": name, "shape": list(array.shape), "dtype": "float32", "file": file})
        return name


def synthetic_pair(g: torch.Generator, height: int, width: int, shift: int) -> tuple[torch.Tensor, torch.Tensor]:
    """8-bit-valued textured left image and a right image shifted by `shift` px."""
    coarse = torch.rand(1, 3, height // 4 + 2, (width + shift) // 4 + 2, generator=g)
    texture = F.interpolate(coarse, size=(height, width + shift), mode="bilinear", align_corners=False)
    texture = texture * 0.7 + 0.3 * torch.rand(1, 3, height, width + shift, generator=g)
    image = torch.round(texture * 255).clamp(0, 255)
    left = image[..., shift:]
    right = image[..., :width]
    return left.contiguous(), right.contiguous()


def synthetic_init(g: torch.Generator, height: int, width: int) -> torch.Tensor:
    """A pre-filled-looking initial disparity with unknown (0) regions: a fully empty
    rectangle and scattered empty pixels, so the known-pixel block mean is exercised."""
    y = torch.linspace(0, 1, height).view(height, 1)
    x = torch.linspace(0, 1, width).view(1, width)
    disp = 8 + 14 * y + 4 * torch.sin(6 * x) + torch.rand(height, width, generator=g)
    disp[: height // 3, width // 2 :] = 0
    holes = torch.rand(height, width, generator=g) < 0.2
    disp[holes] = 0
    return disp.view(1, 1, height, width)


def generate(out: Path, graphs_from: Path | None = None, variant: str = "graft-cpu") -> dict:
    """Write the golden case to `out`. `graphs_from` may name a directory holding graphs
    already exported from the same model (the variant, random weights, seed SEED); the
    export is deterministic, so the tests use it to avoid exporting twice."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    model = random_model(VARIANTS[variant][0](), SEED)
    cfg = model.cfg
    name = "graft-cpu-golden" if variant == "graft-cpu" else f"graft-cpu-{variant}-golden"
    source = f"random weights, seed {SEED}"
    if graphs_from is None:
        export_graphs(model, out, name=name, source=source)
    else:
        for file in GRAPH_FILES.values():
            shutil.copyfile(graphs_from / file, out / file)
        (out / "model.json").write_text(dump_json(model_manifest(cfg, name, source, fine_terms(model))))
    w = Writer(out)
    g = torch.Generator().manual_seed(SEED + 100)

    # --- the frame: raw size -> padded (Rust pads; RAFT-Stereo InputPadder) ------------
    padder = InputPadder(*RAW_HW, divis_by=cfg.pad_multiple)
    left_raw, right_raw = synthetic_pair(g, *RAW_HW, shift=12)
    init_raw = synthetic_init(g, *RAW_HW)
    left, right, init_full = padder.pad(left_raw, right_raw, init_raw)
    pad_l, pad_r, pad_t, pad_b = padder.pads

    # --- the graph loop (ONNX Runtime, as the Rust engine runs it) ---------------------
    runner = GraphRunner(out, threads=1)
    record: list[dict] = []
    images = {"left": left.numpy(), "right": right.numpy()}
    results = runner.run(images, init_full.numpy(), ITERATIONS, record=record)
    with torch.no_grad():
        expected = model(left, right, init_disp=init_full, iters=ITERATIONS)
    torch_diff = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(results, expected))

    runs = []
    enc = record[0]
    w.add("frame.left", images["left"])
    w.add("frame.right", images["right"])
    enc_out = {k: w.add(f"encoder.{k}", v) for k, v in enc["outputs"].items()}
    runs.append({"graph": "encoder", "inputs": {"left": "frame.left", "right": "frame.right"}, "outputs": enc_out})
    w.add("init.disp_full", init_full)
    disp_name = w.add("init.disp", record[1]["outputs"]["disp"])
    hidden_names = {k: enc_out[k] for k in enc_out if k.startswith("hidden")}
    context_names = {k: enc_out[k] for k in enc_out if k[:2] in ("cz", "cr", "cq")}
    for entry in record[2:]:
        i = entry["iteration"]
        corr_name = w.add(f"iter{i}.corr", entry["inputs"]["corr"])
        outs = {k: w.add(f"iter{i}.{k}", v) for k, v in entry["outputs"].items()}
        runs.append({
            "graph": "update", "iteration": i,
            "inputs": {**hidden_names, **context_names, "corr": corr_name, "disp": disp_name},
            "outputs": outs,
        })
        next_disp = w.add(f"iter{i}.disp", entry["disp_next"])
        full = w.add(f"iter{i}.disp_full", entry["disp_full"])
        hidden_names = {k[: -len("_out")]: v for k, v in outs.items() if k.startswith("hidden")}
        runs.append({
            "graph": "upsample", "iteration": i,
            "inputs": {"hidden0": hidden_names["hidden0"], "disp": next_disp},
            "outputs": {"disp_full": full},
        })
        disp_name = next_disp
    final = padder.unpad(torch.from_numpy(results[-1]))
    w.add("final.disp", final)

    # --- stand-alone cases for code the Rust side writes itself ------------------------
    checks = {
        "padding": {
            "description": "frame.* and init.disp_full are the raw frame padded with edge replication; "
            "cropping the pads gives the raw frame back",
            "raw_hw": list(RAW_HW), "padded_hw": list(padder.padded_shape),
            "pads": {"left": pad_l, "right": pad_r, "top": pad_t, "bottom": pad_b},
        },
        "init_disparity": {
            "inputs": {"disp_full": "init.disp_full"}, "outputs": {"disp": "init.disp"},
            "feature_stride": cfg.feature_stride,
        },
        "unpad": {"inputs": {"disp_full": f"iter{ITERATIONS - 1}.disp_full"}, "outputs": {"disp": "final.disp"}},
    }
    if variant != "graft-cpu":  # the stand-alone cases below are the variant's too: once
        return finish(out, w, variant, runs, checks, torch_diff)
    # Lookup: a wide disparity range (negative, beyond both ends, exact integers) on a
    # pyramid whose coarsest level has width 2.
    fmap1 = torch.randn(1, 24, 3, 20, generator=g)
    fmap2 = torch.randn(1, 24, 3, 20, generator=g)
    pyramid = corr_pyramid(correlation_volume(fmap1, fmap2), cfg.corr_levels)
    disp = torch.rand(1, 1, 3, 20, generator=g) * 32 - 4
    disp[0, 0, 1, ::3] = torch.round(disp[0, 0, 1, ::3])
    taps = lookup(pyramid, disp, cfg.corr_radius)
    checks["lookup"] = {
        "radius": cfg.corr_radius,
        "inputs": {**{f"corr{i}": w.add(f"lookup.corr{i}", p[0]) for i, p in enumerate(pyramid)},
                   "disp": w.add("lookup.disp", disp)},
        "outputs": {"corr": w.add("lookup.taps", taps)},
    }
    f = cfg.upsample_factor
    small = torch.rand(1, 1, 4, 6, generator=g) * 20
    mask = torch.randn(1, 9 * f * f, 4, 6, generator=g) * 2
    up = convex_upsample(small, mask, f)
    checks["convex_upsample"] = {
        "factor": f,
        "inputs": {"disp": w.add("convex.disp", small), "mask": w.add("convex.mask", mask)},
        "outputs": {"disp_up": w.add("convex.disp_up", up)},
    }
    checks["upscale"] = {
        "factor": cfg.input_downscale,
        "inputs": {"disp": "convex.disp_up"},
        "outputs": {"disp": w.add("upscale.disp", upscale_disparity(up, cfg.input_downscale))},
    }

    return finish(out, w, variant, runs, checks, torch_diff)


def finish(out: Path, w: Writer, variant: str, runs: list, checks: dict, torch_diff: float) -> dict:
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "generator": "models/make_golden.py",
        "seed": SEED,
        "model": "model.json",
        "config": variant,
        "iterations": ITERATIONS,
        "ort_threads": 1,
        "torch_max_abs_diff_px": torch_diff,
        "runs": runs,
        "checks": checks,
        "tensors": w.tensors,
    }
    (out / "golden.json").write_text(dump_json(manifest))
    return manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="graft-cpu")
    parser.add_argument("--out", type=Path, help="default: models/golden (graft-cpu), models/golden-census")
    args = parser.parse_args()
    args.out = args.out or Path(__file__).resolve().parent / VARIANTS[args.variant][1]
    manifest = generate(args.out, variant=args.variant)
    size = sum(p.stat().st_size for p in args.out.iterdir())
    print(
        f"wrote {len(manifest['tensors'])} tensors + graphs to {args.out} ({size / 1e6:.2f} MB); "
        f"ONNX vs PyTorch max diff {manifest['torch_max_abs_diff_px']:.2e} px"
    )


if __name__ == "__main__":
    main()
