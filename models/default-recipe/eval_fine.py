#!/usr/bin/env python3
"""Held-out sim EPE / Bad1 / Bad2 / Bad3 of a graft_models.fine checkpoint (PyTorch): the
candidates' screening and the default model's evaluations along its runs.

    OMP_NUM_THREADS=1 taskset -c 1 models/.venv/bin/python models/default-recipe/eval_fine.py \
        --checkpoint out/probe16/runs/census4/weights.pth --data out/probe16/data/heldout \
        --out out/probe16/runs/census4/eval.json

Full frames (1242x375 padded to 1248x384, as graftd), guidance `none` (zero init) and
`ipbasic_300` (the set's own sparse_uniform_300 points pre-filled with IP-Basic fast_nearest,
as models/evaluate.py), reported at t = 0 (pre-fill alone), 1, 4, 8, 16 (--iters).
Metrics on valid pixels (0 < GT < 192 px), mean over frames.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


from graft_models.anytime import Damping
from graft_models.fine import load_fine
from graft_models.data import MAX_DISP, SimDataset, initial_disparity
from graft_models.geometry import InputPadder


def metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    valid = (gt > 0) & (gt < MAX_DISP)
    err = np.abs(pred[valid] - gt[valid])
    return {"epe": float(err.mean()), "bad1": float((err > 1).mean() * 100),
            "bad2": float((err > 2).mean() * 100), "bad3": float((err > 3).mean() * 100)}


@torch.no_grad()
def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--iters", default="1,4,8,16")
    p.add_argument("--guidance", default="none,ipbasic_300")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--crop", default=None,
                   help="HxW: evaluate the centre crop of each frame (the training crop size, to tell "
                        "a frame-size effect from a guidance one)")
    p.add_argument("--damping", type=Damping.parse, default=None,
                   help="AFTER:RATE: damp the steps past AFTER as graftd does with a model's "
                        "anytime.damping (CONTRACT.md §4)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    model = load_fine(str(args.checkpoint))
    report = [int(t) for t in args.iters.split(",")]
    guidance = args.guidance.split(",")
    ds = SimDataset(args.data)
    ids = ds.ids[: args.frames] if args.frames else ds.ids
    per: dict[str, dict[int, list]] = {g: {t: [] for t in [0] + report} for g in guidance}
    t0 = time.time()
    for fid in ids:
        gt_full = ds.disparity(fid)
        window = (slice(None), slice(None))
        if args.crop:
            ch, cw = (int(v) for v in args.crop.lower().split("x"))
            y0, x0 = (gt_full.shape[0] - ch) // 2, (gt_full.shape[1] - cw) // 2
            window = (slice(y0, y0 + ch), slice(x0, x0 + cw))
        gt = gt_full[window]
        h, w = gt.shape
        padder = InputPadder(h, w, model.cfg.pad_multiple)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a[window].transpose(2, 0, 1).astype(np.float32)))[None]  # noqa: E731
        left, right = padder.pad(t(ds.left(fid)), t(ds.right(fid)))
        for g in guidance:
            # the guidance of the whole frame (as graftd), then its window
            init = initial_disparity(ds, fid, g, gt_full, 0)
            init = None if init is None else np.ascontiguousarray(init[window])
            if init is not None:
                per[g][0].append(metrics(init, gt))
            init_full = np.zeros_like(gt) if init is None else init
            (init_p,) = padder.pad(torch.from_numpy(init_full)[None, None])
            preds = model(left, right, init_p, iters=max(report), return_all=set(report),
                          damping=args.damping)
            for tt, pr in zip(report, preds):
                per[g][tt].append(metrics(padder.unpad(pr)[0, 0].numpy(), gt))
    table = {g: {str(tt): {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}
                 for tt, ms in by_t.items() if ms} for g, by_t in per.items()}
    res = {"checkpoint": str(args.checkpoint), "config": model.fcfg.name, "frames": len(ids),
           "data": str(args.data), "crop": args.crop,
           "damping": None if args.damping is None else args.damping.to_json(),
           "seconds": round(time.time() - t0, 1), "table": table}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    for g, by_t in table.items():
        for tt, m in by_t.items():
            print(f"{model.fcfg.name} {g} t={tt}: EPE {m['epe']:.3f} Bad1 {m['bad1']:.1f} "
                  f"Bad2 {m['bad2']:.1f} Bad3 {m['bad3']:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
