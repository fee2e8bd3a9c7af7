#!/usr/bin/env python3
"""Architecture search: the Markdown tables of ARCH_SEARCH.md from the candidates' raw outputs.

    models/.venv/bin/python models/default-recipe/make_table.py --cost out/probe16/cost_1t.json \
        --runs out/probe16/runs > out/probe16/table.md

Cost table: cost_candidates.py's JSON. Accuracy table: each run's eval.json (eval_fine.py) and
log.jsonl (train_fine.py: steps, training minutes, last 40-step mean training loss).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ORDER = ["base", "census4", "census2", "fcorr8", "fcorr4", "census4-fcorr8"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--cost", type=Path, nargs="+", required=True, help="cost_candidates.py JSON files (medians pooled)")
    p.add_argument("--runs", type=Path, required=True)
    args = p.parse_args()
    costs = [json.loads(c.read_text()) for c in args.cost]
    res = costs[0]["results"]
    names = [n for n in ORDER if n in res] + [n for n in res if n not in ORDER]
    print(f"Cost at 1248x384, ONNX Runtime {costs[0]['threads']} intra-op thread(s), pinned to one core; "
          f"median over {len(costs)} file(s) x rounds x runs.\n")
    print("| candidate | params | corr ch (update input) | encoder GMAC | step GMAC | encoder ms | step ms | "
          "upsample ms | fine lookup ops / iter (Rust) | new per-frame tensors |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    import statistics
    for n in names:
        r = res[n]
        times = {g: [t for c in costs for t in c["results"][n]["times"].get(g, [])] for g in r["times"]}
        med = {g: statistics.median(t) for g, t in times.items() if t}
        up = f"{med['upsample']:.1f}" if "upsample" in med else "(= base)"
        print(f"| `{n}` | {r['params']:,} | {r['corr_channels']} | {r['enc_macs'] / 1e9:.3f} | {r['step_macs'] / 1e9:.3f} | "
              f"{med['encoder']:.1f} | {med['update']:.2f} | {up} | {r['lookup_ops_fine'] / 1e6:.2f} M | "
              f"{'; '.join(r['fine']) or '-'} |")
    print()
    print("Summary (held-out sim, seed 90210, 12 frames; zero init and IP-Basic 300 points):\n")
    print("| candidate | zero t=8 EPE / Bad1 / Bad3 | zero t=16 EPE / Bad3 | IP-Basic t=8 EPE / Bad1 / Bad3 | "
          "IP-Basic t=16 EPE / Bad1 / Bad3 |")
    print("|---|---|---|---|---|")
    for n in names:
        ev = args.runs / n / "eval.json"
        if not ev.exists():
            print(f"| `{n}` | not run | | | |")
            continue
        tb = json.loads(ev.read_text())["table"]
        z8, z16, i8, i16 = tb["none"]["8"], tb["none"]["16"], tb["ipbasic_300"]["8"], tb["ipbasic_300"]["16"]
        print(f"| `{n}` | {z8['epe']:.2f} / {z8['bad1']:.1f} / {z8['bad3']:.1f} | {z16['epe']:.2f} / {z16['bad3']:.1f} | "
              f"{i8['epe']:.2f} / {i8['bad1']:.1f} / {i8['bad3']:.1f} | {i16['epe']:.2f} / {i16['bad1']:.1f} / {i16['bad3']:.1f} |")
    print()
    print("| candidate | steps | train min | loss (last 40) | guidance | t | EPE px | Bad1 % | Bad2 % | Bad3 % |")
    print("|---|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for n in names:
        ev = args.runs / n / "eval.json"
        if not ev.exists():
            print(f"| `{n}` | - | - | - | (not run) | | | | | |")
            continue
        e = json.loads(ev.read_text())
        recs = [json.loads(line) for line in (args.runs / n / "log.jsonl").read_text().splitlines()]
        steps = [r for r in recs if "loss" in r]
        ck = [r for r in recs if "checkpoint" in r][-1]
        loss = sum(r["loss"] for r in steps[-2:]) / len(steps[-2:])
        head = f"| `{n}` | {ck['checkpoint']} | {ck['elapsed_s'] / 60:.1f} | {loss:.2f} "
        first = True
        for g, by_t in e["table"].items():
            for t in ["0", "1", "4", "8", "16"]:
                if t not in by_t:
                    continue
                m = by_t[t]
                lead = head if first else "| | | | "
                first = False
                label = "pre-fill alone" if t == "0" else t
                print(f"{lead}| {g} | {label} | {m['epe']:.2f} | {m['bad1']:.1f} | {m['bad2']:.1f} | {m['bad3']:.1f} |")


if __name__ == "__main__":
    main()
