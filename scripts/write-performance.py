#!/usr/bin/env python3
"""Writes docs/performance.md from what scripts/bench-report.sh left in out/report/.

Standard library only. Each figure in the page comes from a file of that run; nothing is
typed by hand, so the page is only ever as old as the last report.
    scripts/write-performance.py [REPORT_DIR (out/report)] [OUT (docs/performance.md)]
"""
import json
import pathlib
import sys

report = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/report")
out = pathlib.Path(sys.argv[2] if len(sys.argv) > 2 else "docs/performance.md")

# The end-to-end runs bench-report makes, in the order the page shows them.
E2E_RUNS = [
    ("idle", "idle, default model"),
    ("idle-1-pixel-thread", "idle, one pixel thread"),
    ("load", "other core busy (`--load`)"),
    ("load-1-pixel-thread", "`--load`, one pixel thread"),
    ("full-idle", "idle, full model (`--model models/full --guidance neural`)"),
    ("slow-idle", "emulated slower machine, idle"),
    ("slow-load", "emulated slower machine, `--load`"),
]


def text(name):
    path = report / name
    return path.read_text().strip() if path.exists() else None


def block(title, body, note=""):
    if body is None:
        return []
    return [f"### {title}", "", *( [note, ""] if note else [] ), "```text", body, "```", ""]


def e2e_table():
    rows = [
        "| run | frames | p50 | p90 | p99 | p99.9 | max | late | median iterations | graftd CPU / frame | peak RSS |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, label in E2E_RUNS:
        path = report / f"e2e-{name}.json"
        if not path.exists():
            continue
        r = json.loads(path.read_text())
        lat = r["latency_ms"]
        share = r.get("slow_cpu_share_left")
        if share:
            label += f" ({share:.0%} of each core left)"
        rows.append(
            f"| {label} | {r['frames_received']}/{r['frames_sent']} | {lat['p50']:.1f} | {lat['p90']:.1f} "
            f"| {lat['p99']:.1f} | {lat['p999']:.1f} | {lat['max']:.1f} | {r['deadline_misses']} "
            f"| {r['iterations_median']} | {r['cpu_ms_per_frame']:.0f} ms | {r['peak_rss_mib']:.0f} MiB |"
        )
    return rows if len(rows) > 2 else []


machine = text("machine.txt") or "(machine.txt missing)"
budget = next(
    (json.loads((report / f"e2e-{n}.json").read_text())["budget_ms"] for n, _ in E2E_RUNS if (report / f"e2e-{n}.json").exists()),
    None,
)
lines = [
    "# Performance",
    "",
    "Written by `scripts/bench-report.sh` (through `scripts/write-performance.py`) from its raw",
    "output in `out/report/`; rerun it to refresh this page. One run on one shared cloud VM:",
    "noisy (the same bench can move by 20 % within an hour), so trust ratios measured side by",
    "side, not last digits. Earlier measurements and what each change bought:",
    "[performance-record.md](performance-record.md).",
    "",
    "Machine (architecture, CPU, cores, date, load):",
    "",
    "```text",
    machine,
    "```",
    "",
    "## End to end",
    "",
    "`cargo bench --bench end_to_end`: a real graftd process behind a simulated rig publishing",
    f"graft-sim frames at 10 Hz with 300 LiDAR points; latency (ms) from frame set complete to result received, budget {budget} ms.",
    "",
    *e2e_table(),
    "",
]
lines += block("Per stage, one real KITTI frame: IP-Basic pre-fill", text("stages-late-ipbasic.txt"),
               "`graftd infer --repeat 30 --iters 8` on KITTI object 000001 (1242x375), 300 points.")
lines += block("Per stage: the neural pre-fill", text("stages-late-neural.txt"))
lines += block("Per stage: the full model", text("stages-full.txt"))
lines += block("Python client: the receive path", text("python-receive.txt"),
               "`client/python/bench/receive.py`: try_receive + numpy view + release of graftd's KITTI-size results (release graftd, a producer at 10 Hz).")
lines += block("Micro benches", text("micro.txt"), "`cargo bench --bench micro` (divan; pixel stages on one core unless the argument says 2).")
lines += block("Real frames on the emulated slower machine, 100 ms budget", text("kitti-slow.txt"),
               "`graft-slow-cpu --share-left 0.5 -- graftd eval --dataset ../shared/data/kitti-object-sample --budget-ms 100 ...`")
skipped = text("slow-skipped.txt")
if skipped:
    lines += [f"Emulated slower machine: not run ({skipped}).", ""]
out.write_text("\n".join(lines).rstrip() + "\n")
print(f"wrote {out}")
