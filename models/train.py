#!/usr/bin/env python3
"""Train a GRAFT model (default: preset graft-cpu) on graft-sim frames with LiDAR-guided
initialisation (GRAFT-Stereo late fusion), RAFT-Stereo's sequence loss, AdamW + one-cycle.

    target/release/graft-sim --out out/train5/train --frames 600 --seed 1 --guidance beams:4,beams:8,beams:16
    target/release/graft-sim --out out/train5/trainval --frames 8 --seed 2
    models/.venv/bin/python models/train.py --data out/train5/train --val out/train5/trainval \\
        --out out/train5/run --steps 4000
    # continue an interrupted run (same --out, same --steps):
    models/.venv/bin/python models/train.py ... --resume

Per sample: a random crop (frame resolution; the network downscales 2x itself), per-image
photometric jitter, and one guidance mode for the initial disparity:
  zero (p=0.25)   all-zero init (RAFT-Stereo's default),
  naive (p=0.15)  the sparse LiDAR disparities alone, 0 elsewhere,
  ipbasic (rest)  the sparse disparities pre-filled by IP-Basic fast_nearest (graftd's default).
The sparse points are N ground-truth pixels drawn uniformly, N log-uniform in 100..3000 per
frame (the crop gets its share N * valid_in_crop / valid_in_frame), or (p=0.2 of guided
samples) the projected points of 4/8/16 LiDAR beams written by `graft-sim --guidance`.
The pre-fill runs on the crop (only the points inside it), which makes it affordable.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


from graft_models import training
from graft_models.data import SimDataset
from graft_models.recipe import Sampler, load_val, parse_size, train_step, validate
from graft_models.training import build_optim
from graft_models.config import PRESETS, GraftConfig, preset
from graft_models.model import GraftStereo, save_checkpoint

def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="graft-sim training folder")
    p.add_argument("--val", type=Path, help="graft-sim validation folder (own seed; not the held-out test set)")
    p.add_argument("--val-frames", type=int, default=8)
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints + log.jsonl")
    p.add_argument("--config", default="graft-cpu", help=f"preset ({', '.join(PRESETS)}) or GraftConfig JSON")
    p.add_argument("--steps", type=int, default=4000, help="total steps (fixes the one-cycle schedule)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--crop", type=parse_size, default=(256, 640), help="HxW at frame resolution")
    p.add_argument("--iters", type=int, default=8)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--wd", type=float, default=1e-5)
    p.add_argument("--pct-start", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument("--amp", choices=("bf16", "none"), default="none",
                   help="bf16 autocast; measured 6x SLOWER than fp32 for graft-cpu on this CPU, so off")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--stop-after-minutes", type=float, default=None,
                   help="save and exit after this much wall time in this invocation (resume later)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pth")
    p.add_argument("--init", type=Path, default=None,
                   help="start from these weights (a checkpoint or weights.pth) with a fresh optimizer "
                        "and schedule: a second phase, e.g. with more --iters")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    cfg = preset(args.config) if args.config in PRESETS else GraftConfig.from_dict(json.loads(Path(args.config).read_text()))
    model = GraftStereo(cfg).to(device)
    optimizer, scheduler = build_optim(model, args.lr, args.wd, args.steps, args.pct_start)
    step, elapsed = 0, 0.0
    last = args.out / "last.pth"
    if args.init is not None and not (args.resume and last.exists()):
        data = torch.load(args.init, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        print(f"initialised from {args.init} (step {data.get('step', '?')} of its run)", flush=True)
    if args.resume and last.exists():
        data = torch.load(last, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        step, elapsed = training.restore_state(data, optimizer, scheduler, rng)
    n_params = sum(p.numel() for p in model.parameters())
    print(f"{args.config}: {n_params} parameters, device {device}, amp {args.amp}, "
          f"crop {args.crop}, batch {args.batch}, iters {args.iters}, steps {args.steps}", flush=True)

    sampler = Sampler(SimDataset(args.data), args.crop, rng)
    val_items = load_val(SimDataset(args.val), args.val_frames, seed=7) if args.val else []
    log = open(args.out / "log.jsonl", "a")

    def save(path: Path) -> None:
        training.save_state(save_checkpoint, model, path, optimizer, scheduler, step, elapsed, rng, args)

    def checkpoint(at_step: int, at_elapsed: float, final: bool = False) -> None:
        nonlocal step, elapsed
        step, elapsed = at_step, at_elapsed
        save(last)
        # weights only (small): what export.py reads
        save_checkpoint(model, str(args.out / "weights.pth"), step=step, elapsed_s=elapsed)
        if val_items:
            v = validate(model, val_items, args.iters, device)
            rec = {"step": step, "elapsed_s": round(elapsed, 1), "val": v, "final": final}
            log.write(json.dumps(rec) + "\n"); log.flush()
            print(f"[val] step {step}: " + " ".join(f"{k} {x:.3f}" for k, x in v.items()), flush=True)

    model.train()
    training.run(step=step, elapsed=elapsed, steps=args.steps,
                 next_batch=lambda: sampler.batch(args.batch, device),
                 train_step=lambda batch: train_step(model, optimizer, scheduler, batch, args.iters, args.amp, device),
                 lr=lambda: scheduler.get_last_lr()[0],
                 describe=lambda avg: f"loss {avg['loss']:.3f} epe {avg['epe']:.3f} bad1 {avg['bad1']:.1f}",
                 checkpoint=checkpoint, log=log, log_every=args.log_every,
                 ckpt_minutes=args.ckpt_minutes, stop_after_minutes=args.stop_after_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
