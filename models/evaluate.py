#!/usr/bin/env python3
"""Evaluate an exported GRAFT model on a held-out graft-sim set, per guidance and iteration.

    target/release/graft-sim --out out/train5/val --frames 30 --seed 90210 \\
        --guidance uniform:300,uniform:1000,uniform:3000,beams:4,beams:8,beams:16
    models/.venv/bin/python models/evaluate.py --model models/default --data out/train5/val \\
        --out models/eval

Runs the exported ONNX graphs with Python onnxruntime in the engine's loop (encoder once,
correlation lookup + update.onnx per iteration, upsample.onnx at each reported t; 2 intra-op
threads), i.e. the product's path, not the PyTorch module. `--checkpoint` runs the PyTorch
model instead (same numbers up to the export's parity tolerance).

Guidance (the sparse points are graft-sim's own `--guidance` maps, `sparse_*/`, so they are
fixed by the dataset; uniform:N draws N ground-truth pixels, beams:N projects N LiDAR rings):
  none             zero initial disparity (RAFT-Stereo's default)
  naive_300        the 300 sparse disparities alone, 0 elsewhere
  ipbasic_N        the N sparse points pre-filled with IP-Basic fast_nearest (graftd's default)
  ipbasic_beamsN   the points of N beams, pre-filled the same way
t = 0 is the pre-fill alone (no network), reported for the ipbasic rows only.

Metrics on valid ground-truth pixels (disp_occ_0 > 0 and < 192 px), mean over frames:
Bad1/Bad2 = % of pixels with |error| > 1 / 2 px, EPE = mean |error| px; depth MAE/RMSE in mm
of Z = f*b/d over the valid pixels whose true depth is <= 80 m (KITTI depth-completion
convention), predicted disparity clamped to >= 0.5 px.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch


from graft_models.data import MAX_DISP, SimDataset, initial_disparity
from graft_models.geometry import InputPadder

DEFAULT_GUIDANCE = ["none", "naive_300", "ipbasic_300", "ipbasic_1000", "ipbasic_3000",
                    "ipbasic_beams4", "ipbasic_beams8", "ipbasic_beams16"]
DEFAULT_ITERS = [0, 1, 2, 4, 8, 16, 32]
DEPTH_CAP_M = 80.0
MIN_PRED_DISP = 0.5


def metrics(pred: np.ndarray, gt: np.ndarray, fb: float) -> dict[str, float]:
    valid = (gt > 0) & (gt < MAX_DISP)
    err = np.abs(pred[valid] - gt[valid])
    z_gt = fb / gt[valid]
    z_pred = fb / np.maximum(pred[valid], MIN_PRED_DISP)
    near = z_gt <= DEPTH_CAP_M
    dz = (z_pred[near] - z_gt[near]) * 1000.0
    return {"bad1": float((err > 1).mean() * 100), "bad2": float((err > 2).mean() * 100),
            "epe": float(err.mean()), "mae_mm": float(np.abs(dz).mean()),
            "rmse_mm": float(np.sqrt((dz ** 2).mean()))}


class OnnxModel:
    """The engine's loop through the exported graphs (GraphRunner's pieces)."""

    def __init__(self, model_dir: Path, threads: int):
        from graft_models.onnx_export import GraphRunner
        self.runner = GraphRunner(model_dir, threads)
        self.pad_multiple = self.runner.manifest["input"]["pad_multiple"]

    def run(self, left, right, init_full, report: list[int]) -> dict[int, np.ndarray]:
        from graft_models.geometry import init_disparity_to_features
        r = self.runner
        enc = r.encode({"left": left, "right": right})
        hidden = {f"hidden{l}": enc[f"hidden{l}"] for l in range(r.levels)}
        context = {k: v for k, v in enc.items() if k[:2] in ("cz", "cr", "cq")}
        disp = init_disparity_to_features(torch.from_numpy(init_full), r.stride).numpy()
        out = {}
        for t in range(1, max(report) + 1):
            outs = r.update({**hidden, **context, "corr": r.lookup(enc, disp), "disp": disp})
            hidden = {f"hidden{l}": outs[f"hidden{l}_out"] for l in range(r.levels)}
            disp = (disp + outs["delta_disp"]).astype(np.float32)
            if t in report:
                out[t] = r.upsample(hidden["hidden0"], disp)
        return out


class TorchModel:
    def __init__(self, checkpoint: Path, threads: int):
        from graft_models.model import load_checkpoint
        torch.set_num_threads(threads)
        self.model = load_checkpoint(str(checkpoint)).eval()
        self.pad_multiple = self.model.cfg.pad_multiple

    @torch.no_grad()
    def run(self, left, right, init_full, report: list[int]) -> dict[int, np.ndarray]:
        preds = self.model(torch.from_numpy(left), torch.from_numpy(right),
                           torch.from_numpy(init_full), iters=max(report))
        return {t: preds[t - 1].numpy() for t in report}


def evaluate(net, ds: SimDataset, guidance: list[str], iters: list[int], frames: int | None,
             seed: int) -> dict:
    report = [t for t in iters if t > 0]
    per: dict[str, dict[int, list[dict]]] = {g: {t: [] for t in iters} for g in guidance}
    ids = ds.ids[:frames] if frames else ds.ids
    t_start = time.time()
    for n, fid in enumerate(ids):
        gt, fb = ds.disparity(fid), ds.focal_baseline(fid)
        h, w = gt.shape
        padder = InputPadder(h, w, net.pad_multiple)
        left, right = padder.pad(torch.from_numpy(ds.left(fid).transpose(2, 0, 1).astype(np.float32))[None],
                                 torch.from_numpy(ds.right(fid).transpose(2, 0, 1).astype(np.float32))[None])
        left, right = left.numpy(), right.numpy()
        for g in guidance:
            init = initial_disparity(ds, fid, g, gt, seed)
            if 0 in iters and g.startswith("ipbasic"):
                per[g][0].append(metrics(init, gt, fb))
            init_full = np.zeros_like(gt) if init is None else init
            (init_pad,) = padder.pad(torch.from_numpy(init_full)[None, None])
            preds = net.run(left, right, init_pad.numpy(), report)
            for t, p in preds.items():
                per[g][t].append(metrics(padder.unpad(torch.from_numpy(p))[0, 0].numpy(), gt, fb))
        print(f"frame {fid} ({n + 1}/{len(ids)}, {time.time() - t_start:.0f} s)", file=sys.stderr, flush=True)
    table = {g: {str(t): {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}
                 for t, ms in by_t.items() if ms} for g, by_t in per.items()}
    return {"frames": len(ids), "table": table}


def markdown(result: dict, iters: list[int]) -> str:
    lines = ["| guidance | t | Bad1 % | Bad2 % | EPE px | depth MAE mm | depth RMSE mm |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for g, by_t in result["table"].items():
        for t in iters:
            m = by_t.get(str(t))
            if m is None:
                continue
            label = f"{t} (pre-fill alone)" if t == 0 else str(t)
            lines.append(f"| {g} | {label} | {m['bad1']:.2f} | {m['bad2']:.2f} | {m['epe']:.3f} | "
                         f"{m['mae_mm']:.0f} | {m['rmse_mm']:.0f} |")
    return "\n".join(lines) + "\n"


def plot(result: dict, iters: list[int], path: Path, key: str = "epe") -> None:
    """Anytime curve (EPE vs iterations, log2 x axis) drawn with OpenCV."""
    W, H, L, R, T, B = 900, 560, 80, 230, 40, 60
    img = np.full((H, W, 3), 255, np.uint8)
    ts = [t for t in iters if t > 0]
    xs = {t: L + (np.log2(t) / np.log2(max(ts))) * (W - L - R) for t in ts}
    vals = [m[key] for by_t in result["table"].values() for t, m in by_t.items() if int(t) > 0]
    ymax = max(vals) * 1.05
    ymin = 0.0
    y = lambda v: int(T + (1 - (v - ymin) / (ymax - ymin)) * (H - T - B))  # noqa: E731
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.line(img, (L, H - B), (W - R, H - B), (0, 0, 0), 1)
    cv2.line(img, (L, T), (L, H - B), (0, 0, 0), 1)
    for t in ts:
        cv2.line(img, (int(xs[t]), H - B), (int(xs[t]), H - B + 5), (0, 0, 0), 1)
        cv2.putText(img, str(t), (int(xs[t]) - 8, H - B + 22), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(6):
        v = ymin + (ymax - ymin) * k / 5
        cv2.line(img, (L - 5, y(v)), (L, y(v)), (0, 0, 0), 1)
        cv2.putText(img, f"{v:.1f}", (L - 50, y(v) + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "iterations t", (L + (W - L - R) // 2 - 50, H - 15), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{key.upper()} (px) on held-out graft-sim frames, {result['frames']} frames",
                (L, 25), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    colours = [(0, 0, 0), (40, 40, 220), (200, 80, 0), (0, 160, 0), (160, 0, 160), (0, 140, 200),
               (120, 120, 0), (100, 100, 100)]
    for n, (g, by_t) in enumerate(result["table"].items()):
        c = colours[n % len(colours)]
        pts = [(int(xs[t]), y(by_t[str(t)][key])) for t in ts if str(t) in by_t]
        for a, b in zip(pts, pts[1:]):
            cv2.line(img, a, b, c, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, c, -1, cv2.LINE_AA)
        if "0" in by_t:  # pre-fill alone: dashed level line
            v = y(by_t["0"][key])
            for x0 in range(L, W - R, 14):
                cv2.line(img, (x0, v), (min(x0 + 7, W - R), v), c, 1)
        ly = T + 20 + 24 * n
        cv2.line(img, (W - R + 15, ly), (W - R + 40, ly), c, 2)
        cv2.putText(img, g, (W - R + 45, ly + 5), font, 0.5, c, 1, cv2.LINE_AA)
    ly = T + 20 + 24 * len(result["table"]) + 10
    cv2.putText(img, "dashed: pre-fill alone", (W - R + 15, ly), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, help="exported model directory (ONNX, the product's path)")
    p.add_argument("--checkpoint", type=Path, help="or: a checkpoint, run in PyTorch")
    p.add_argument("--data", type=Path, required=True, help="held-out graft-sim folder")
    p.add_argument("--frames", type=int, help="first N frames only (default all)")
    p.add_argument("--guidance", default=",".join(DEFAULT_GUIDANCE))
    p.add_argument("--iters", default=",".join(map(str, DEFAULT_ITERS)))
    p.add_argument("--seed", type=int, default=0, help="for uniform points when the set has no sparse_uniform_N/")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, required=True, help="writes eval.json, eval.md, anytime.png here")
    args = p.parse_args()
    if (args.model is None) == (args.checkpoint is None):
        p.error("give exactly one of --model and --checkpoint")
    torch.set_num_threads(args.threads)
    iters = [int(t) for t in args.iters.split(",")]
    guidance = args.guidance.split(",")
    net = OnnxModel(args.model, args.threads) if args.model else TorchModel(args.checkpoint, args.threads)
    ds = SimDataset(args.data)
    result = evaluate(net, ds, guidance, iters, args.frames, args.seed)
    result.update(data=str(args.data), model=str(args.model or args.checkpoint),
                  path="onnxruntime" if args.model else "pytorch", max_disp=MAX_DISP,
                  depth_cap_m=DEPTH_CAP_M, min_pred_disp=MIN_PRED_DISP)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "eval.json").write_text(json.dumps(result, indent=1) + "\n")
    md = markdown(result, iters)
    (args.out / "eval.md").write_text(md)
    plot(result, iters, args.out / "anytime.png")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
