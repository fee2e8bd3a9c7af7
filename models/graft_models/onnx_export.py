"""The ONNX contract (models/CONTRACT.md): three graphs + model.json, and the Python loop
over them that the Rust engine mirrors.

Graph wrappers call GraftStereo.encode / step / upsample, so the exported graphs and the
PyTorch model run the same code by construction; the parity check measures what ONNX
Runtime does with it.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.export import Dim

from .anytime import Damping
from .config import GraftConfig
from .corr import lookup
from .fine import census_codes, fine_disparity, fine_lookup
from .geometry import init_disparity_to_features
from .model import GraftStereo

OPSET = 18  # dynamo emits Split(num_outputs), which needs opset >= 18 (field notes)
FORMAT = "graft-model"
FORMAT_VERSION = 1
# Who average-pools the images by `network.input_downscale` (CONTRACT.md §1-2): the encoder
# graph itself ("graph", format_version 1's default), or the engine while it converts the
# camera bytes ("engine": the graph's image inputs are [1, 3, H/s, W/s]; the pool costs ONNX
# Runtime ~11 % of the encoder, the engine nothing, and 4x fewer floats are written).
DOWNSCALE_BY = ("graph", "engine")

GRAPH_FILES = {
    "encoder": "encoder.onnx",
    "update": "update.onnx",
    "upsample": "upsample.onnx",
    "mask": "mask.onnx",
}


# ---------------------------------------------------------------------------------------
# Tensor names and shapes
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TensorSpec:
    name: str
    shape: tuple  # ints and strings "H/s" / "W/s" (floor division of the padded frame size)
    role: str
    level: int | None = None

    def to_dict(self) -> dict:
        d = {"name": self.name, "shape": list(self.shape), "dtype": "float32", "role": self.role}
        if self.level is not None:
            d["level"] = self.level
        return d


def _hw(stride: int) -> tuple[str, str]:
    return (f"H/{stride}", f"W/{stride}") if stride > 1 else ("H", "W")


def fine_terms(model: nn.Module) -> list[dict]:
    """The fixed fine matching terms of `model` that the engine computes itself, as model.json
    lists them (CONTRACT.md, "Fine matching terms"); [] for a plain GraftStereo."""
    fcfg = getattr(model, "fcfg", None)
    if fcfg is None:
        return []
    terms = []
    for spec in fcfg.fine:
        if spec.kind != "census":
            raise ValueError(f"fine term {spec.kind!r} is not part of the contract (only census is: "
                             "a learned term would need the encoder to export its features)")
        cells = fcfg.cells(spec)
        terms.append({"kind": "census", "stride": spec.stride, "radius": spec.radius,
                      "window": spec.window, "cells": cells, "channels": spec.taps * cells * cells})
    return terms


def graph_specs(cfg: GraftConfig, fine: list[dict] | tuple = (),
                downscale_by: str = "graph") -> dict[str, dict[str, list[TensorSpec]]]:
    """Inputs and outputs of the three graphs, in graph order. `fine` (see fine_terms) adds
    its channels to the update graph's looked-up taps, after the pyramid's; `downscale_by`
    (DOWNSCALE_BY) says whether the image inputs are the frame or its pooled pair."""
    if downscale_by not in DOWNSCALE_BY:
        raise ValueError(f"downscale_by must be one of {DOWNSCALE_BY}, got {downscale_by!r}")
    fs = cfg.feature_stride
    hf, wf = _hw(fs)
    hidden, context, hidden_out = [], [], []
    for level, dim in enumerate(cfg.level_hidden_dims):
        h, w = _hw(fs * 2**level)
        hidden.append(TensorSpec(f"hidden{level}", (1, dim, h, w), "hidden", level))
        hidden_out.append(TensorSpec(f"hidden{level}_out", (1, dim, h, w), "hidden", level))
        for gate in "zrq":
            context.append(TensorSpec(f"c{gate}{level}", (1, dim, h, w), f"context_{gate}", level))
    corr_levels = [
        TensorSpec(f"corr{i}", (hf, wf, f"W/{fs * 2**i}"), "corr_level", i)
        for i in range(cfg.corr_levels)
    ]
    pooled = _hw(cfg.input_downscale) if downscale_by == "engine" else ("H", "W")
    images = [TensorSpec(n, (1, 3, *pooled), "image") for n in ("left", "right")]
    if cfg.extra_channels:
        images += [
            TensorSpec(n, (1, cfg.extra_channels, "H", "W"), "extra_channels")
            for n in ("left_xyz", "right_xyz")
        ]
    taps_channels = cfg.corr_channels + sum(t["channels"] for t in fine)
    taps = TensorSpec("corr", (1, taps_channels, hf, wf), "corr_taps")
    disp = TensorSpec("disp", (1, 1, hf, wf), "disparity")
    return {
        "encoder": {"inputs": images, "outputs": corr_levels + hidden + context},
        "update": {
            "inputs": hidden + context + [taps, disp],
            "outputs": hidden_out + [TensorSpec("delta_disp", (1, 1, hf, wf), "disparity")],
        },
        "upsample": {
            "inputs": [hidden[0], disp],
            "outputs": [TensorSpec("disp_full", (1, 1, "H", "W"), "disparity")],
        },
        # upsample's learned part alone: the engine does the convex combination and the
        # bilinear upscale in Rust, straight into the published frame (CONTRACT.md §6).
        "mask": {
            "inputs": [hidden[0]],
            "outputs": [TensorSpec("mask", (1, 9 * cfg.upsample_factor**2, hf, wf), "upsample_mask")],
        },
    }


def model_manifest(cfg: GraftConfig, name: str, source: str, fine: list[dict] | tuple = (),
                   downscale_by: str = "graph") -> dict:
    """The versioned model.json written next to the graphs (schema in CONTRACT.md)."""
    specs = graph_specs(cfg, fine, downscale_by)
    graphs = {}
    for graph, io_specs in specs.items():
        graphs[graph] = {
            "file": GRAPH_FILES[graph],
            "inputs": [t.to_dict() for t in io_specs["inputs"]],
            "outputs": [t.to_dict() for t in io_specs["outputs"]],
        }
    n = cfg.n_gru_layers
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": name,
        "source": source,
        "opset": OPSET,
        "input": {
            "layout": "NCHW",
            "dtype": "float32",
            "color": "RGB",
            "range": [0.0, 255.0],
            "pad_multiple": cfg.pad_multiple,
            "pad_mode": "replicate",
            "pad_split": "centered",
            "extra_channels": cfg.extra_channels,
        },
        "network": {
            "input_downscale": cfg.input_downscale,
            "n_downsample": cfg.n_downsample,
            "feature_stride": cfg.feature_stride,
            "upsample_factor": cfg.upsample_factor,
            "corr_levels": cfg.corr_levels,
            "corr_radius": cfg.corr_radius,
            "corr_channels": cfg.corr_channels,
            "n_gru_layers": n,
            "hidden_dims": list(cfg.level_hidden_dims),
        },
        "init_disparity": {
            "rule": "known_block_mean",
            "block": cfg.feature_stride,
            "divide_by": cfg.feature_stride,
            "unknown_value": 0.0,
        },
        "loop": {
            "constant_inputs": [t.name for t in specs["update"]["inputs"] if t.role.startswith("context")],
            "recurrent": {f"hidden{l}_out": f"hidden{l}" for l in range(n)},
            "disparity_update": "disp = disp + delta_disp",
        },
        "graphs": graphs,
        "config": cfg.to_dict(),
    }
    if fine:
        manifest["network"]["fine"] = list(fine)
    if downscale_by != "graph":  # format_version 1's default stays implicit (older readers)
        manifest["input"]["downscale_by"] = downscale_by
    return json.loads(json.dumps(manifest))  # plain JSON types (tuples -> lists)


def dump_json(value) -> str:
    """Indented JSON with lists of scalars (shapes) kept on one line."""

    def render(v, indent: int) -> str:
        pad = "  " * indent
        if isinstance(v, dict):
            flat = all(not isinstance(x, dict) and not (isinstance(x, (list, tuple)) and
                       any(isinstance(y, (dict, list, tuple)) for y in x)) for x in v.values())
            one_line = json.dumps(v)
            if flat and len(one_line) + len(pad) < 120:
                return one_line
            items = [f'{pad}  {json.dumps(k)}: {render(x, indent + 1)}' for k, x in v.items()]
            return "{\n" + ",\n".join(items) + f"\n{pad}}}"
        if isinstance(v, (list, tuple)):
            if all(not isinstance(x, (dict, list, tuple)) for x in v):
                return json.dumps(list(v))
            items = [f"{pad}  {render(x, indent + 1)}" for x in v]
            return "[\n" + ",\n".join(items) + f"\n{pad}]"
        return json.dumps(v)

    return render(value, 0) + "\n"


# ---------------------------------------------------------------------------------------
# Graph wrappers
# ---------------------------------------------------------------------------------------
class EncoderGraph(nn.Module):
    def __init__(self, model: GraftStereo, images_pooled: bool = False):
        super().__init__()
        self.model = model
        self.images_pooled = images_pooled

    def forward(self, *images):
        extra = images[2:] if len(images) > 2 else (None, None)
        enc = self.model.encode(images[0], images[1], *extra, images_pooled=self.images_pooled)
        context = [t for level in enc.context for t in level]
        return (*[c[0] for c in enc.pyramid], *enc.hidden, *context)


class UpdateGraph(nn.Module):
    def __init__(self, model: GraftStereo):
        super().__init__()
        self.model = model
        self.levels = model.cfg.n_gru_layers

    def forward(self, *tensors):
        n = self.levels
        hidden = list(tensors[:n])
        flat = tensors[n : 4 * n]
        context = [tuple(flat[3 * l : 3 * l + 3]) for l in range(n)]
        corr, disp = tensors[4 * n], tensors[4 * n + 1]
        hidden, delta = self.model.step(hidden, context, corr, disp)
        return (*hidden, delta)


class UpsampleGraph(nn.Module):
    def __init__(self, model: GraftStereo):
        super().__init__()
        self.model = model

    def forward(self, *tensors):  # (hidden0, disp); varargs like the other wrappers
        return self.model.upsample(*tensors)


class MaskGraph(nn.Module):
    """The convex-upsampling weights' logits (0.25 * mask head), as upsample uses them."""

    def __init__(self, model: GraftStereo):
        super().__init__()
        self.model = model

    def forward(self, *tensors):  # (hidden0,); varargs like the other wrappers
        return self.model.update_block.upsample_mask(*tensors)


def _dynamic_shapes(specs: list[TensorSpec], cfg: GraftConfig) -> tuple:
    """torch.export dims: the frame is H = pad_multiple * h_blocks, so every stride in the
    contract divides it exactly (lets the exporter prove pooled sizes match)."""
    pm = cfg.pad_multiple
    hb, wb = Dim("h_blocks", min=1, max=256), Dim("w_blocks", min=1, max=256)
    out = []
    for t in specs:
        dims = {}
        for axis, sym in enumerate(t.shape):
            if isinstance(sym, str):
                stride = int(sym.split("/")[1]) if "/" in sym else 1
                dims[axis] = (hb if sym.startswith("H") else wb) * (pm // stride)
        out.append(dims)
    return tuple(out)


def example_inputs(cfg: GraftConfig, height: int, width: int, seed: int = 0,
                   fine: list[dict] | tuple = (), downscale_by: str = "graph") -> dict[str, torch.Tensor]:
    """Random tensors shaped for every graph input at a padded frame size."""
    g = torch.Generator().manual_seed(seed)
    values = {}
    for graph in graph_specs(cfg, fine, downscale_by).values():
        for t in graph["inputs"]:
            shape = [_resolve(s, height, width) for s in t.shape]
            if t.role == "image":
                values[t.name] = torch.rand(shape, generator=g) * 255
            elif t.role == "disparity":
                values[t.name] = torch.rand(shape, generator=g) * 4
            else:
                values[t.name] = torch.randn(shape, generator=g) * 0.5
    return values


def _resolve(sym, height: int, width: int) -> int:
    if isinstance(sym, int):
        return sym
    base = height if sym.startswith("H") else width
    return base // int(sym.split("/")[1]) if "/" in sym else base


@contextlib.contextmanager
def _quiet():
    """The dynamo exporter prints progress and warnings; keep script output readable."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


KEPT_METADATA = {"pkg.torch.onnx.name_scopes"}  # module path of each node, for debugging


def _finish_graph(path: Path, specs: dict[str, list[TensorSpec]]) -> None:
    """Post-process an exported graph in place.

    - Name the dynamic axes of inputs and outputs as the contract does ("H", "W/16", ...)
      instead of the exporter's symbols ("32*h_blocks").
    - Drop the exporter's metadata except each node's module name: its stack traces carry
      absolute source paths and line numbers, and its graph-level range constraints are
      printed in an order that depends on Python's hash seed; either would break the
      byte-for-byte reproducibility of the golden graphs.
    """
    import onnx

    model = onnx.load(str(path))
    g = model.graph
    del g.metadata_props[:]  # torch.export range constraints, printed in hash-seed order
    for value, spec in zip([*g.input, *g.output], [*specs["inputs"], *specs["outputs"]]):
        assert value.name == spec.name, (value.name, spec.name)
        for dim, sym in zip(value.type.tensor_type.shape.dim, spec.shape):
            if isinstance(sym, str):
                dim.dim_param = sym
    for item in [*g.node, *g.input, *g.output, *g.initializer, *g.value_info]:
        kept = [(p.key, p.value) for p in item.metadata_props if p.key in KEPT_METADATA]
        del item.metadata_props[:]
        for key, value in kept:
            item.metadata_props.add(key=key, value=value)
        if hasattr(item, "doc_string"):
            item.doc_string = ""
    onnx.save(model, str(path))


def export_graphs(
    model: GraftStereo,
    out_dir: str | os.PathLike,
    name: str,
    source: str,
    sample_hw: tuple[int, int] | None = None,
    downscale_by: str = "graph",
) -> dict:
    """Export encoder/update/upsample/mask ONNX graphs and model.json into out_dir;
    `downscale_by = "engine"`: the encoder takes the pooled pair (DOWNSCALE_BY)."""
    cfg = model.cfg
    if cfg.input_downscale == 1:
        downscale_by = "graph"  # nothing to pool: the contract's default, unwritten
    model = model.eval()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pm = cfg.pad_multiple
    height, width = sample_hw or (2 * pm, 4 * pm)
    fine = fine_terms(model)
    values = example_inputs(cfg, height, width, fine=fine, downscale_by=downscale_by)
    specs = graph_specs(cfg, fine, downscale_by)
    wrappers = {
        "encoder": EncoderGraph(model, images_pooled=downscale_by == "engine"),
        "update": UpdateGraph(model),
        "upsample": UpsampleGraph(model),
        "mask": MaskGraph(model),
    }
    for graph, wrapper in wrappers.items():
        wrapper.eval()
        ins, outs = specs[graph]["inputs"], specs[graph]["outputs"]
        args = tuple(values[t.name] for t in ins)
        with _quiet(), torch.no_grad():
            torch.onnx.export(
                wrapper,
                args,
                str(out / GRAPH_FILES[graph]),
                input_names=[t.name for t in ins],
                output_names=[t.name for t in outs],
                dynamic_shapes=(_dynamic_shapes(ins, cfg),),
                opset_version=OPSET,
                external_data=False,
                dynamo=True,
                verbose=False,
            )
        _finish_graph(out / GRAPH_FILES[graph], specs[graph])
    manifest = model_manifest(cfg, name, source, fine, downscale_by)
    (out / "model.json").write_text(dump_json(manifest))
    return manifest


# ---------------------------------------------------------------------------------------
# Running the graphs (ONNX Runtime) the way the Rust engine does
# ---------------------------------------------------------------------------------------
def make_session(path: str | os.PathLike, threads: int = 2):
    """Session options of the product: N intra-op threads, 1 inter-op, no spinning,
    all graph optimisations."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


class GraphRunner:
    """Python twin of the Rust loop: encoder once, (lookup + update) per iteration,
    upsample when a result is wanted. Records every tensor for golden vectors."""

    def __init__(self, graph_dir: str | os.PathLike, threads: int = 2):
        d = Path(graph_dir)
        self.manifest = json.loads((d / "model.json").read_text())
        self.sessions = {g: make_session(d / f, threads) for g, f in GRAPH_FILES.items()}
        net = self.manifest["network"]
        self.levels = net["n_gru_layers"]
        self.radius = net["corr_radius"]
        self.stride = net["feature_stride"]
        self.fine = net.get("fine", [])
        damping = self.manifest.get("anytime", {}).get("damping")
        # The model's damping of the later steps, as graftd's loop applies it (CONTRACT.md §4).
        self.damping = None if damping is None else Damping(damping["after"], damping["rate"])

    def _names(self, graph: str, key: str) -> list[str]:
        return [t["name"] for t in self.manifest["graphs"][graph][key]]

    def encode(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The encoder on the padded frame's images (pooled here first where the model says
        the engine pools them, as graftd does)."""
        if self.manifest["input"].get("downscale_by", "graph") == "engine":
            s = self.manifest["network"]["input_downscale"]
            images = {k: (F.avg_pool2d(torch.from_numpy(v), s, stride=s).numpy() if k in ("left", "right") else v)
                      for k, v in images.items()}
        outs = self.sessions["encoder"].run(None, images)
        return dict(zip(self._names("encoder", "outputs"), outs))

    def census_codes(self, images: dict[str, np.ndarray]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per fine term, both images' census codes (once per frame, no ONNX: as the engine)."""
        left, right = torch.from_numpy(images["left"]), torch.from_numpy(images["right"])
        return [(census_codes(left, t["stride"], t["window"]), census_codes(right, t["stride"], t["window"]))
                for t in self.fine]

    def lookup(self, enc: dict[str, np.ndarray], disp: np.ndarray,
               codes: list[tuple[torch.Tensor, torch.Tensor]] = ()) -> np.ndarray:
        pyramid = [torch.from_numpy(enc[f"corr{i}"])[None] for i in range(self.manifest["network"]["corr_levels"])]
        d = torch.from_numpy(disp)
        taps = [lookup(pyramid, d, self.radius)]
        for term, (cl, cr) in zip(self.fine, codes):
            s = term["cells"]
            fine = fine_lookup(cl, cr, fine_disparity(d, s), term["radius"], 1.0 / cl.shape[1])
            taps.append(F.pixel_unshuffle(fine, s) if s > 1 else fine)
        return torch.cat(taps, dim=1).numpy()

    def update(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        outs = self.sessions["update"].run(None, feeds)
        return dict(zip(self._names("update", "outputs"), outs))

    def upsample(self, hidden0: np.ndarray, disp: np.ndarray) -> np.ndarray:
        return self.sessions["upsample"].run(None, {"hidden0": hidden0, "disp": disp})[0]

    def run(
        self,
        images: dict[str, np.ndarray],
        init_disp_full: np.ndarray | None,
        iters: int,
        record: list | None = None,
    ) -> list[np.ndarray]:
        """Returns the padded full-resolution disparity after each iteration. If `record` is
        a list, appends one dict per stage with every input and output."""
        enc = self.encode(images)
        codes = self.census_codes(images)
        if record is not None:
            record.append({"stage": "encoder", "inputs": dict(images), "outputs": dict(enc)})
        hidden = {f"hidden{l}": enc[f"hidden{l}"] for l in range(self.levels)}
        context = {k: v for k, v in enc.items() if k[:2] in ("cz", "cr", "cq")}
        h0 = enc["hidden0"]
        if init_disp_full is None:
            disp = np.zeros((1, 1, h0.shape[2], h0.shape[3]), np.float32)
        else:
            disp = init_disparity_to_features(torch.from_numpy(init_disp_full), self.stride).numpy()
        if record is not None:
            record.append({"stage": "init_disparity", "inputs": {"init_disp_full": init_disp_full}, "outputs": {"disp": disp}})
        results = []
        for itr in range(iters):
            corr = self.lookup(enc, disp, codes)
            feeds = {**hidden, **context, "corr": corr, "disp": disp}
            outs = self.update(feeds)
            scale = 1.0 if self.damping is None else self.damping.scale(itr)
            if scale < 1.0:
                s = np.float32(scale)
                hidden = {k: (h + s * (outs[f"{k}_out"] - h)).astype(np.float32) for k, h in hidden.items()}
                new_disp = (disp + outs["delta_disp"] * s).astype(np.float32)
            else:
                hidden = {f"hidden{l}": outs[f"hidden{l}_out"] for l in range(self.levels)}
                new_disp = (disp + outs["delta_disp"]).astype(np.float32)
            full = self.upsample(hidden["hidden0"], new_disp)
            if record is not None:
                record.append({"stage": "iteration", "iteration": itr, "inputs": feeds, "outputs": outs,
                               "disp_next": new_disp, "disp_full": full})
            disp = new_disp
            results.append(full)
        return results


def parity_check(
    model: GraftStereo,
    graph_dir: str | os.PathLike,
    height: int,
    width: int,
    iters: int = 8,
    seed: int = 0,
) -> float:
    """Max |disparity_onnx - disparity_torch| (frame pixels, padded full resolution) over
    `iters` iterations from a non-zero initial disparity."""
    cfg = model.cfg
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(1, 3, height, width, generator=g) * 255
    right = torch.roll(left, shifts=-(2 * cfg.feature_stride), dims=3)  # a plausible pair
    right = (right + torch.randn(right.shape, generator=g) * 8).clamp(0, 255)
    init = 4 + 20 * torch.rand(1, 1, height, width, generator=g)
    init[:, :, : height // 4] = 0  # a region without guidance (0 = unknown)
    images = {"left": left, "right": right}
    if cfg.extra_channels:
        # sparse points (metre-like values, distinct per point) at the same shift as the images
        xyz = torch.zeros(1, cfg.extra_channels, height, width)
        xyz[:, :, ::7, ::5] = torch.randn(xyz[:, :, ::7, ::5].shape, generator=g) * 5 + 10
        right_xyz = torch.roll(xyz, shifts=-(2 * cfg.feature_stride), dims=3)
        images.update(left_xyz=xyz, right_xyz=right_xyz)
    with torch.no_grad():
        expected = model.eval()(
            left, right, init_disp=init, iters=iters,
            left_xyz=images.get("left_xyz"), right_xyz=images.get("right_xyz"),
        )
    runner = GraphRunner(graph_dir)
    got = runner.run({k: v.numpy() for k, v in images.items()}, init.numpy(), iters)
    return max(float(np.abs(a - b.numpy()).max()) for a, b in zip(got, expected))
