#!/usr/bin/env python3
"""Train one FineStereo candidate of graft_models/fine.py (the default model is census2) with
train.py's recipe (resumable).

    OMP_NUM_THREADS=1 taskset -c 1 models/.venv/bin/python models/default-recipe/train_fine.py \
        --config census4 --data out/probe16/data/train --out out/probe16/runs/census4 \
        --steps 300 --crop 192x448 --batch 4 --iters 8 --threads 1

Same data pipeline, loss, optimiser and schedule as models/train.py (its Sampler,
sequence_loss, train_step; AdamW + one-cycle over --steps; seed 1234), only the network
differs. Recipe knobs for the longer run (defaults = train.py's recipe):
  --zero-p / --naive-p   guidance mode probabilities (train.py: 0.25 / 0.15)
  --iters-schedule       e.g. "0:8,1500:12": training iterations from a given step on
  --zero-p-schedule      e.g. "0:0.5,1000:0.25": zero-init probability from a given step on
                         (overrides --zero-p; naive stays --naive-p, the rest is ipbasic)
  --settle-weight        price of the late iterations' updates (recipe.sequence_loss)
  --augment              basic (train.py's photometric jitter) or sim2real (recipe.Augment:
                         camera and LiDAR defects, issue 36)
Writes OUT/last.pth (resume state, atomic), OUT/weights.pth and OUT/log.jsonl.
--resume continues from OUT/last.pth (same --steps). --init W starts from the weights W
(fresh optimiser and schedule). SIGTERM / SIGINT (`kill PID`) finish the current step, save
OUT/last.pth + OUT/weights.pth and exit 0, so a run can be stopped without losing work.
last.pth goes into the repo only while its run is paused with steps left (one file, replaced)
and leaves it when the run ends (MODEL_CARD.md, "Checkpoints in the repo").
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch


from graft_models.fine import FineStereo, candidates, save_fine
from graft_models import recipe
from graft_models.data import SimDataset
from graft_models import training
from graft_models.training import build_optim


def parse_schedule(text: str, kind=int) -> list[tuple[int, float]]:
    out = []
    for part in text.split(","):
        s, n = part.split(":")
        out.append((int(s), kind(n)))
    return sorted(out)


def value_at(schedule, step: int):
    n = schedule[0][1]
    for s, k in schedule:
        if step >= s:
            n = k
    return n


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, help=f"one of {', '.join(candidates())}")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--crop", type=recipe.parse_size, default=(192, 448))
    p.add_argument("--iters", type=int, default=8)
    p.add_argument("--iters-schedule", default=None, help='e.g. "0:8,1500:12" (overrides --iters)')
    p.add_argument("--zero-p", type=float, default=0.25)
    p.add_argument("--zero-p-schedule", default=None, help='e.g. "0:0.5,1000:0.25" (overrides --zero-p)')
    p.add_argument("--naive-p", type=float, default=0.15)
    p.add_argument("--settle-weight", type=float, default=0.0,
                   help="price of late updates (recipe.sequence_loss's settle; 0 = train.py's loss)")
    p.add_argument("--augment", choices=[a.value for a in recipe.Augment], default=recipe.Augment.BASIC.value,
                   help="the Sampler's augmentation (recipe.Augment)")
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--wd", type=float, default=1e-5)
    p.add_argument("--pct-start", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--stop-after-minutes", type=float, default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--init", type=Path, default=None, help="start from these weights (fresh optimiser)")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    recipe.GUIDANCE_P["zero"] = args.zero_p
    recipe.GUIDANCE_P["naive"] = args.naive_p
    schedule = parse_schedule(args.iters_schedule) if args.iters_schedule else [(0, args.iters)]
    zero_sched = parse_schedule(args.zero_p_schedule, float) if args.zero_p_schedule else [(0, args.zero_p)]

    model = FineStereo(candidates()[args.config]).to(device)
    optimizer, scheduler = build_optim(model, args.lr, args.wd, args.steps, args.pct_start)
    step, elapsed = 0, 0.0
    last = args.out / "last.pth"
    if args.init is not None and not (args.resume and last.exists()):
        model.load_state_dict(torch.load(args.init, map_location=device, weights_only=True)["model"])
        print(f"initialised from {args.init}", flush=True)
    if args.resume and last.exists():
        data = torch.load(last, map_location=device, weights_only=True)
        model.load_state_dict(data["model"])
        step, elapsed = training.restore_state(data, optimizer, scheduler, rng)
    n_params = sum(q.numel() for q in model.parameters())
    print(f"{args.config}: {n_params} parameters, crop {args.crop}, batch {args.batch}, "
          f"iters {schedule}, steps {args.steps}, zero p {zero_sched}, naive p {args.naive_p}, "
          f"settle {args.settle_weight}, augment {args.augment}, threads {args.threads}", flush=True)
    sampler = recipe.Sampler(SimDataset(args.data), args.crop, rng, recipe.Augment(args.augment))
    log = open(args.out / "log.jsonl", "a")
    state = {"step": step, "elapsed": elapsed}

    def save_ckpt(model_, path, **extra):
        save_fine(model_, path, **extra)

    def checkpoint(at_step: int, at_elapsed: float, final: bool = False) -> None:
        training.save_state(save_ckpt, model, last, optimizer, scheduler, at_step, at_elapsed, rng, args)
        save_fine(model, str(args.out / "weights.pth"), step=at_step, elapsed_s=at_elapsed)
        log.write(json.dumps({"checkpoint": at_step, "elapsed_s": round(at_elapsed, 1), "final": final}) + "\n")
        log.flush()

    stop = {"flag": False}

    def on_signal(signum, _frame):
        stop["flag"] = True
        print(f"signal {signum}: stopping after this step", flush=True)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def step_fn(batch):
        t0 = time.time()
        n = value_at(schedule, state["step"])
        state["step"] += 1
        m = recipe.train_step(model, optimizer, scheduler, batch, n, "none", device,
                               settle=args.settle_weight)
        m["iters"] = n
        state["elapsed"] += time.time() - t0
        if stop["flag"]:
            checkpoint(state["step"], state["elapsed"], False)
            print(f"saved {last} at step {state['step']}; resume with --resume", flush=True)
            sys.exit(0)
        return m

    def next_batch():
        recipe.GUIDANCE_P["zero"] = value_at(zero_sched, state["step"])
        return sampler.batch(args.batch, device)

    state["step"] = step
    model.train()
    training.run(step=step, elapsed=elapsed, steps=args.steps,
                 next_batch=next_batch,
                 train_step=step_fn, lr=lambda: scheduler.get_last_lr()[0],
                 describe=lambda a: f"loss {a['loss']:.3f} epe {a['epe']:.3f} bad1 {a['bad1']:.1f} iters {a['iters']:.0f}",
                 checkpoint=checkpoint, log=log, log_every=args.log_every,
                 ckpt_minutes=args.ckpt_minutes, stop_after_minutes=args.stop_after_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
