"""What train.py, train_prefill.py and train_fusion.py share: the optimiser and schedule, the
resumable training state, and the loop (timed steps, windowed logging to stdout + JSONL,
time-based checkpoints, --stop-after-minutes)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable, TextIO

import numpy as np
import torch


def build_optim(model: torch.nn.Module, lr: float, wd: float, steps: int, pct_start: float):
    """AdamW with a linear one-cycle schedule over `steps` (+100, so the last steps keep a
    small non-zero rate)."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=wd, eps=1e-8)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, lr, total_steps=steps + 100, pct_start=pct_start,
        cycle_momentum=False, anneal_strategy="linear")
    return optimizer, scheduler


def save_state(save_checkpoint: Callable, model, path: Path, optimizer, scheduler, step: int,
               elapsed: float, rng: np.random.Generator, args) -> None:
    """Everything `--resume` needs, written atomically (temp file, then rename) with the
    model's own `save_checkpoint`."""
    tmp = path.with_suffix(".tmp")
    save_checkpoint(model, str(tmp), optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                    step=step, elapsed_s=elapsed, torch_rng=torch.get_rng_state(),
                    np_rng=json.dumps(rng.bit_generator.state), args=json.dumps(vars(args), default=str))
    os.replace(tmp, path)


def restore_state(data: dict, optimizer, scheduler, rng: np.random.Generator) -> tuple[int, float]:
    """The inverse of save_state (the model's weights are the caller's): returns the step
    and the training seconds reached."""
    optimizer.load_state_dict(data["optimizer"])
    scheduler.load_state_dict(data["scheduler"])
    torch.set_rng_state(data["torch_rng"])
    rng.bit_generator.state = json.loads(data["np_rng"])
    step, elapsed = int(data["step"]), float(data["elapsed_s"])
    print(f"resumed at step {step} ({elapsed / 60:.1f} min trained)", flush=True)
    return step, elapsed


def run(*, step: int, elapsed: float, steps: int, next_batch: Callable[[], dict],
        train_step: Callable[[dict], dict], lr: Callable[[], float], describe: Callable[[dict], str],
        checkpoint: Callable[[int, float, bool], None], log: TextIO, log_every: int,
        ckpt_minutes: float, stop_after_minutes: float | None) -> tuple[int, float]:
    """Trains from `step` (with `elapsed` seconds of training behind it) to `steps`.
    `train_step(batch)` returns metrics to average over each logging window, `describe(avg)`
    their part of the progress line; `checkpoint(step, elapsed, final)` saves (and
    validates). Returns the step and the training seconds reached."""
    t_start = t_ckpt = time.time()
    window: list[dict] = []
    while step < steps:
        t0 = time.time()
        batch = next_batch()
        t_data = time.time() - t0
        m = train_step(batch)
        step += 1
        dt = time.time() - t0
        elapsed += dt
        m.update(data_s=t_data, step_s=dt)
        window.append(m)
        if step % log_every == 0 or step == 1:
            avg = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            rec = {"step": step, "elapsed_s": round(elapsed, 1), "lr": lr(), **avg}
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(f"step {step} {describe(avg)} lr {rec['lr']:.2e} {avg['step_s']:.2f}s/step "
                  f"(data {avg['data_s']:.2f}s) {elapsed / 60:.1f} min", flush=True)
            window = []
        if time.time() - t_ckpt > ckpt_minutes * 60:
            checkpoint(step, elapsed, False)
            t_ckpt = time.time()
        if stop_after_minutes and time.time() - t_start > stop_after_minutes * 60:
            print("stopping on --stop-after-minutes", flush=True)
            break
    checkpoint(step, elapsed, step >= steps)
    print(f"done: step {step}, {elapsed / 60:.1f} min of training", flush=True)
    return step, elapsed
