#!/usr/bin/env python3
"""Regenerate models/COST.md: MACs and ONNX Runtime timings of each configuration.

    models/.venv/bin/python models/cost_report.py            # all configs, writes COST.md
    models/.venv/bin/python models/cost_report.py --configs graft-cpu --out /tmp/c.md

For every configuration: random weights, export with the contract's exporter, then time
encoder.onnx, update.onnx and upsample.onnx at the padded KITTI frame (1248x384, i.e. a
1242x375 frame padded to a multiple of 32) with 1 and 2 intra-op threads (inter-op 1,
spinning off, ORT_ENABLE_ALL: the product's session options). Reported times are medians
of repeated runs on a shared, noisy machine.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import tempfile
from pathlib import Path

import numpy as np
import torch


from graft_models.random_init import random_model
from graft_models.config import GraftConfig, MotionDims, graft_cpu, preset
from graft_models.cost import count_macs, summarize, time_runs, wait_for_quiet
from graft_models.onnx_export import example_inputs, export_graphs, graph_specs, make_session

HEIGHT, WIDTH = 384, 1248
BUDGET_ENCODER_MS, BUDGET_STEP_MS = 40.0, 7.0


def alternatives() -> dict[str, tuple[GraftConfig, str]]:
    """Configurations measured to choose graft-cpu (name -> (config, what changes))."""
    cpu = graft_cpu()
    return {
        "cpu-2blocks": (
            cpu.replace(layer_blocks=(2, 2, 2, 0, 0)),
            "graft-cpu with the official 2 residual blocks per trunk layer",
        ),
        "cpu-context-blocks": (
            cpu.replace(context_head_blocks=1),
            "graft-cpu with the official residual block in each context head",
        ),
        "cpu-instance-norm": (
            cpu.replace(feature_norm="instance"),
            "graft-cpu with RAFT-Stereo's InstanceNorm in the feature head (not foldable)",
        ),
        "cpu-no-layer1": (
            cpu.replace(trunk_dims=(24, 24, 32, 48), layer_blocks=(0, 1, 1, 0, 0)),
            "graft-cpu without the block at 1/4 of the frame, 24-channel stem",
        ),
        "cpu-s2d4-stem": (
            cpu.replace(stem="space_to_depth", stem_factor=4, trunk_dims=(32, 32, 32, 48), layer_blocks=(1, 0, 1, 0, 0)),
            "graft-cpu with a space-to-depth(4) + 3x3 stem straight to 1/8 of the frame",
        ),
        "cpu-hidden48": (
            cpu.replace(hidden_dims=(48,), motion=MotionDims(48, 48, 32, 32, 64), flow_head_dim=48),
            "graft-cpu with 48 hidden channels and a wider motion encoder",
        ),
        "cpu-2gru": (
            cpu.replace(hidden_dims=(32, 32), n_gru_layers=2, layer_blocks=(1, 1, 1, 1, 0)),
            "graft-cpu with a second GRU level at 1/32 of the frame",
        ),
        "cpu-full-res": (
            cpu.replace(input_downscale=1, stem="space_to_depth", stem_factor=4, trunk_dims=(32, 32, 32, 48), layer_blocks=(1, 0, 1, 0, 0)),
            "no 2x input downscale: space-to-depth(4) stem, features at 1/8 of the frame",
        ),
    }


def configs(names: list[str] | None) -> dict[str, tuple[GraftConfig, str]]:
    all_cfgs = {
        "raft-stereo-realtime": (preset("raft-stereo-realtime"), "official realtime model"),
        "graft-cpu": (graft_cpu(), "graft's CPU default (chosen)"),
        **alternatives(),
    }
    if not names:
        return all_cfgs
    return {n: all_cfgs[n] for n in names}


def measure(name: str, cfg: GraftConfig, tmp: Path) -> dict:
    """MACs and export (timing happens later, in rounds over all configurations)."""
    model = random_model(cfg, 0)
    macs = count_macs(model, HEIGHT, WIDTH)
    export_graphs(model, tmp, name, "random weights (cost report)")
    return {"macs": macs, "dir": tmp, "times": {}, "loads": []}


MAIN_CONFIGS = ("raft-stereo-realtime", "graft-cpu")  # timed with every thread count; others with 2


def time_round(name: str, cfg: GraftConfig, result: dict, threads: list[int], runs: int) -> None:
    """One round: every graph with every thread count, each after waiting for the machine
    to be quiet (other processes share its 2 cores)."""
    heavy = result["macs"]["encoder"] > 20e9
    values = {k: v.numpy() for k, v in example_inputs(cfg, HEIGHT, WIDTH).items()}
    specs = graph_specs(cfg)
    for n_threads in threads if name in MAIN_CONFIGS else [max(threads)]:
        for graph in ("encoder", "update", "upsample"):
            session = make_session(Path(result["dir"]) / f"{graph}.onnx", n_threads)
            feeds = {t.name: values[t.name] for t in specs[graph]["inputs"]}
            n = runs if graph == "update" else max(2, runs // 3)
            if heavy:
                n = max(2, n // 5)
            result["loads"].append(wait_for_quiet(max_wait_s=15))
            times = time_runs(session, feeds, n)
            result["times"].setdefault(n_threads, {}).setdefault(graph, []).extend(times)
            del session


def calibration(threads: list[int], runs: int = 10) -> dict[int, float]:
    """The field notes' roofline probe: 4 x (3x3 conv 128->128) on 1x128x48x156
    (4.4 GMAC), median ms, to compare this machine with others."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    nodes, inits = [], []
    for i in range(4):
        w = numpy_helper.from_array((rng.standard_normal((128, 128, 3, 3)) * 0.03).astype(np.float32), f"w{i}")
        inits.append(w)
        nodes.append(helper.make_node("Conv", [f"x{i}", f"w{i}"], [f"x{i + 1}"], pads=[1, 1, 1, 1]))
    graph = helper.make_graph(
        nodes, "probe", [helper.make_tensor_value_info("x0", TensorProto.FLOAT, [1, 128, 48, 156])],
        [helper.make_tensor_value_info("x4", TensorProto.FLOAT, [1, 128, 48, 156])], inits,
    )
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "probe.onnx"
        probe = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
        probe.ir_version = 10  # what ORT 1.31 reads (onnx 1.23 defaults to a newer IR)
        onnx.save(probe, str(path))
        x = rng.random((1, 128, 48, 156), dtype=np.float32)
        for n_threads in threads:
            wait_for_quiet(max_wait_s=15)
            out[n_threads] = summarize(time_runs(make_session(path, n_threads), {"x0": x}, runs))["median"]
    return out


def describe(cfg: GraftConfig) -> str:
    gru = f"{cfg.n_gru_layers} GRU level(s) {list(cfg.level_hidden_dims)}"
    if cfg.n_gru_layers > 1:
        gru += ", slow-fast" if cfg.slow_fast_gru else ""
    stem = "7x7/2 conv" if cfg.stem == "conv7" else f"space-to-depth({cfg.stem_factor}) + 3x3 conv"
    m = cfg.motion
    return (
        f"input downscale {cfg.input_downscale}, n_downsample {cfg.n_downsample} (features at 1/{cfg.feature_stride}), "
        f"{'shared backbone' if cfg.shared_backbone else 'separate fnet/cnet'}, stem {stem}, "
        f"trunk {list(cfg.trunk_dims)} with {list(cfg.layer_blocks[:3])} blocks, "
        f"norms context={cfg.context_norm} feature={cfg.feature_norm}, corr features {cfg.feature_dim}, "
        f"{gru}, motion encoder {m.corr1}/{m.corr2}/{m.flow1}/{m.flow2}->{m.out}, flow head {cfg.flow_head_dim}, "
        f"mask head {cfg.mask_head_dim}, corr {cfg.corr_levels} levels r={cfg.corr_radius}"
    )


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                return ", ".join(f for f in ("avx2", "avx512f", "avx512_vnni", "amx_tile") if f in flags)
    except OSError:
        pass
    return "unknown"


def write_report(results: dict, cfgs: dict, path: Path, threads: list[int], rounds: int, probe: dict[int, float]) -> None:
    loads = [x for r in results.values() for x in r["loads"]]
    stats = {name: {t: {g: summarize(v) for g, v in r["times"][t].items()} for t in r["times"]} for name, r in results.items()}
    lines = [
        "# Cost of the GRAFT configurations",
        "",
        f"Generated by `models/.venv/bin/python models/cost_report.py` on {datetime.date.today().isoformat()};",
        "do not edit by hand. Random weights (cost does not depend on them).",
        "",
        f"- Frame: KITTI 1242x375 padded to {WIDTH}x{HEIGHT} (multiple of 32).",
        "- MACs: every convolution plus the correlation matmul (norms, activations, pooling not counted).",
        "  The encoder includes the input downscale/normalisation and the correlation pyramid. The step is one",
        "  update.onnx run; the Rust lookup is not included (~67k taps at 1/16 of the frame). The upsample",
        "  (mask head + convex upsampling + the 2x bilinear upscale of downscaled configs) runs once per published frame.",
        f"- Timings: ONNX Runtime {_ort_version()} CPU EP, `intra_op_num_threads` 1 or 2 (1T / 2T), inter-op 1,",
        "  `session.intra_op.allow_spinning=0`, ORT_ENABLE_ALL, sequential; 1 warm-up run per session, then",
        f"  {rounds} rounds over all configurations (each graph waits before it runs until other processes use",
        "  < 15% of the machine, at most 15 s). **Median** over all timed runs; the spread table gives min / max.",
        "  The realtime model and graft-cpu are timed with 1 and 2 threads, the alternatives with 2 only.",
        f"- Machine: {cpu_model()} ({cpu_flags()}), {os.cpu_count()} cores shared with other engineers' builds",
        f"  and tests. Load from other processes just before each timing: median {100 * statistics.median(loads):.0f}%,",
        f"  max {100 * max(loads):.0f}% of the machine. Timings are noisy: trust ratios and orders of magnitude.",
        "- Calibration: the field notes' probe, 4 x (3x3 conv 128->128) on 1x128x48x156 (4.4 GMAC), took "
        + ", ".join(f"{v:.1f} ms ({t}T)" for t, v in probe.items())
        + " here; the field notes measured 52.8 ms (1T) and 28.1 ms (2T) on a Sapphire Rapids (AVX-512/AMX) machine.",
        "",
        f"Budget: encoder <= {BUDGET_ENCODER_MS:.0f} ms and one step <= {BUDGET_STEP_MS:.0f} ms with 2 threads.",
        "",
        "| config | params | encoder GMAC | step GMAC | upsample GMAC | "
        + " | ".join(f"encoder ms {t}T | step ms {t}T | upsample ms {t}T" for t in threads)
        + " | GMAC/s 2T (enc / step) | fits |",
        "|---|---|---|---|---|" + "---|---|---|" * len(threads) + "---|---|",
    ]
    for name, res in results.items():
        macs = res["macs"]
        row = [
            f"`{name}`",
            f"{macs['params'] / 1e6:.2f}M",
            f"{macs['encoder'] / 1e9:.2f}",
            f"{macs['step'] / 1e9:.3f}",
            f"{macs['upsample'] / 1e9:.3f}",
        ]
        for t in threads:
            tm = stats[name].get(t)
            if tm is None:  # alternatives are timed with 2 threads only
                row += ["-", "-", "-"]
                continue
            row += [f"{tm['encoder']['median']:.1f}", f"{tm['update']['median']:.2f}", f"{tm['upsample']['median']:.2f}"]
        two = stats[name].get(2) or stats[name][threads[-1]]
        fits = two["encoder"]["median"] <= BUDGET_ENCODER_MS and two["update"]["median"] <= BUDGET_STEP_MS
        rate = [macs[k] / two[g]["median"] / 1e6 for k, g in (("encoder", "encoder"), ("step", "update"))]
        row.append(f"{rate[0]:.0f} / {rate[1]:.0f}")
        row.append("**yes**" if fits else "no")
        lines.append("| " + " | ".join(row) + " |")
    if "graft-cpu" in results:
        base = stats["graft-cpu"].get(2) or stats["graft-cpu"][threads[-1]]
        lines += [
            "",
            "## How graft-cpu was chosen",
            "",
            "Each alternative changes one thing of `graft-cpu`; ratios are 2-thread medians against it.",
            "The frame budget behind the limits: 100 ms for the encoder, >= 8 steps and the upsample.",
            "",
        ]
        for name, (cfg, note) in cfgs.items():
            if name == "graft-cpu":
                continue
            tm = stats[name].get(2) or stats[name][threads[-1]]
            ratios = ", ".join(
                f"{label} x{tm[g]['median'] / base[g]['median']:.2f}"
                for g, label in (("encoder", "encoder"), ("update", "step"), ("upsample", "upsample"))
            )
            lines.append(f"- `{name}`: {note}: {ratios}.")
        lines += [
            "",
            "What the measurements say: time follows MACs (the GMAC/s column is about the same for every",
            "small configuration), so the step budget is a MAC budget of roughly 0.2 GMAC per iteration. The",
            "per-iteration MACs scale with the feature grid, so the features sit at 1/16 of the frame (2x input",
            "downscale + RAFT-Stereo's n_downsample 3; at 1/8 every stage costs ~4x). One GRU level with 32",
            "channels: 48 channels or a second level both break the 7 ms step. In the encoder the high-resolution",
            "layers dominate, so the trunk keeps one residual block per resolution (the official two cost ~1.5x)",
            "and the context heads lose theirs (+12% with them, still within budget: the cheapest way to spend",
            "encoder margin later). The trunk's norm is BatchNorm, which ORT folds into the convolutions;",
            "InstanceNorm only in the small feature head measured no difference (`cpu-instance-norm`), so that",
            "choice is open to the training issue. The upsample is outside the step budget but is paid once per",
            "published frame: encoder + 8 steps + upsample is the frame cost to plan with.",
        ]
    lines += ["", "## Configurations", ""]
    for name, (cfg, note) in cfgs.items():
        fh, fw = results[name]["macs"]["feature_hw"]
        lines.append(f"- `{name}` ({note}): {describe(cfg)}; feature grid {fw}x{fh}.")
    lines += [
        "",
        "## Spread",
        "",
        "min / median / max ms (number of timed runs), 2 threads:",
        "",
        "| config | encoder | step | upsample |",
        "|---|---|---|---|",
    ]
    for name in results:
        tm = stats[name].get(2) or stats[name][threads[-1]]
        cells = [f"{tm[g]['min']:.1f} / {tm[g]['median']:.1f} / {tm[g]['max']:.1f} ({tm[g]['runs']})" for g in ("encoder", "update", "upsample")]
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def _ort_version() -> str:
    import onnxruntime

    return onnxruntime.__version__


def save_raw(path: Path, args, rounds_done: int, probe: dict, results: dict) -> None:
    raw = {"threads": args.threads, "rounds": rounds_done, "probe": probe,
           "results": {n: {k: v for k, v in r.items() if k != "dir"} for n, r in results.items()}}
    path.write_text(json.dumps(raw))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="*", help="subset of configurations (default: all)")
    parser.add_argument("--threads", nargs="*", type=int, default=[1, 2])
    parser.add_argument("--runs", type=int, default=15, help="timed update.onnx runs per round (encoder: a third)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "COST.md")
    parser.add_argument("--save-raw", type=Path, help="also write every measurement to this JSON file")
    parser.add_argument("--render", type=Path, help="write the report from a --save-raw file, measuring nothing")
    args = parser.parse_args()
    torch.set_num_threads(2)
    cfgs = configs(args.configs)
    if args.render:
        raw = json.loads(args.render.read_text())
        results = {n: {**r, "times": {int(t): v for t, v in r["times"].items()}} for n, r in raw["results"].items()}
        cfgs = {n: cfgs[n] for n in results}
        write_report(results, cfgs, args.out, raw["threads"], raw["rounds"], {int(t): v for t, v in raw["probe"].items()})
        print(f"wrote {args.out} from {args.render}")
        return
    probe = calibration(args.threads)  # first: cheap, and fails fast
    print("calibration " + ", ".join(f"{t}T {ms:.1f} ms" for t, ms in probe.items()), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        results = {}
        for name, (cfg, _) in cfgs.items():
            (Path(tmp) / name).mkdir()
            results[name] = measure(name, cfg, Path(tmp) / name)
            print(f"exported {name}", flush=True)
        for r in range(args.rounds):
            for name, (cfg, _) in cfgs.items():
                time_round(name, cfg, results[name], args.threads, args.runs)
                t = results[name]["times"]
                print(f"round {r} {name:22s} " + "  ".join(
                    f"{n}T enc {statistics.median(t[n]['encoder']):7.1f} step {statistics.median(t[n]['update']):6.2f}"
                    for n in t), flush=True)
            if args.save_raw:  # after every round, so an interrupted run keeps its data
                save_raw(args.save_raw, args, r + 1, probe, results)
    write_report(results, cfgs, args.out, args.threads, args.rounds, probe)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
