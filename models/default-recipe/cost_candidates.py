#!/usr/bin/env python3
"""Architecture search: parameters, MACs and ONNX Runtime timings of the candidates (graft_models/fine.py).

    taskset -c 1 models/.venv/bin/python models/default-recipe/cost_candidates.py --threads 1 \
        --out out/probe16/cost.json

Random weights. Exports encoder.onnx and update.onnx of each candidate at the padded KITTI
frame 1248x384 (static shapes, dynamo exporter, opset 18: the contract's exporter settings
minus dynamic axes) and times them with the product's session options (N intra-op threads,
inter-op 1, no spinning, ORT_ENABLE_ALL): median of --runs runs after 2 warm-ups, for
--rounds rounds interleaved over the candidates.

What each graph contains:
- encoder: as graft-cpu (trunk, context, coarse correlation pyramid) plus, per learned fine
  term, its head and either the all-pairs volume (stride 8) or the features (stride 4, for an
  on-the-fly lookup). Census codes are NOT in the graph (the Rust engine would compute them).
- update: graft-cpu's update graph with the wider `corr` input (coarse taps + fine taps).
The per-iteration Rust lookup of the fine terms is not timed; its operation count is given.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
import torch.nn as nn


from graft_models.fine import FineStereo, candidates
from graft_models.fine_cost import HEIGHT, WIDTH, FineEncoderGraph, FineUpdateGraph, measure_static
from graft_models.onnx_export import OPSET, UpsampleGraph, _quiet, make_session

def export(wrapper: nn.Module, args: tuple, names_in: list[str], path: Path) -> None:
    wrapper.eval()
    with _quiet(), torch.no_grad():
        torch.onnx.export(wrapper, args, str(path), input_names=names_in, opset_version=OPSET,
                          external_data=False, dynamo=True, verbose=False)


def timed(session, feeds, runs: int) -> list[float]:
    for _ in range(2):
        session.run(None, feeds)
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        session.run(None, feeds)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", nargs="*", default=None)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--keep-graphs", type=Path, default=None, help="write the ONNX files here")
    args = p.parse_args()
    torch.set_num_threads(1)
    cands = candidates()
    names = args.configs or list(cands)
    tmp = Path(args.keep_graphs or tempfile.mkdtemp())
    results, sessions = {}, {}
    for name in names:
        torch.manual_seed(0)
        model = FineStereo(cands[name]).eval()
        st = measure_static(model)
        d = tmp / name
        d.mkdir(parents=True, exist_ok=True)
        left, right = st.pop("images")
        upd = st.pop("update_inputs")
        t0 = time.time()
        export(FineEncoderGraph(model), (left, right), ["left", "right"], d / "encoder.onnx")
        export(FineUpdateGraph(model), tuple(upd.values()), list(upd), d / "update.onnx")
        if name == names[0]:
            export(UpsampleGraph(model), (upd["hidden0"], upd["disp"]), ["hidden0", "disp"], d / "upsample.onnx")
        print(f"{name}: exported in {time.time() - t0:.0f} s", flush=True)
        sess = {"encoder": (make_session(d / "encoder.onnx", args.threads),
                            {"left": left.numpy(), "right": right.numpy()}),
                "update": (make_session(d / "update.onnx", args.threads),
                           {k: v.numpy() for k, v in upd.items()})}
        if (d / "upsample.onnx").exists():
            sess["upsample"] = (make_session(d / "upsample.onnx", args.threads),
                                {"hidden0": upd["hidden0"].numpy(), "disp": upd["disp"].numpy()})
        sessions[name] = sess
        results[name] = {**st, "note": cands[name].note, "times": {g: [] for g in sess}}
    for rnd in range(args.rounds):
        for name in names:
            for graph, (s, feeds) in sessions[name].items():
                runs = max(3, args.runs // 3) if graph == "encoder" else args.runs
                results[name]["times"][graph] += timed(s, feeds, runs)
        print(f"round {rnd + 1}/{args.rounds} done", flush=True)
    for name in names:
        r = results[name]
        r["median_ms"] = {g: statistics.median(t) for g, t in r["times"].items()}
        print(f"{name}: params {r['params']} enc {r['enc_macs'] / 1e9:.3f} GMAC step {r['step_macs'] / 1e9:.3f} GMAC "
              f"| enc {r['median_ms']['encoder']:.1f} ms step {r['median_ms']['update']:.2f} ms "
              f"({args.threads} thread) | fine lookup ops {r['lookup_ops_fine'] / 1e6:.2f} M", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"threads": args.threads, "frame": [HEIGHT, WIDTH], "results": results}, indent=1))


if __name__ == "__main__":
    main()
