"""The training loop shared by train.py, train_prefill.py and train_fusion.py: timed steps,
windowed logging (stdout + JSONL), time-based checkpoints and --stop-after-minutes."""

from __future__ import annotations

import json
import time
from typing import Callable, TextIO

import numpy as np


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
