#!/usr/bin/env python3
"""Write IP-Basic reference cases for the Rust pre-fill (service/engine/tests/prefill_golden.rs).

Each case is a sparse depth map plus the outputs of `graft_models.ipbasic` (the OpenCV-based
port of kujason/ip_basic) for several variants, as raw little-endian float32 (row-major,
height x width) with a `manifest.json` describing them.

    # the committed synthetic cases (service/engine/tests/data/ipbasic/)
    models/.venv/bin/python models/tools/make_ipbasic_golden.py

    # a real case from a KITTI object frame (never committed: KITTI is CC BY-NC-SA), written
    # where asked; the Rust test does this itself when the sample and the venv are present
    models/.venv/bin/python models/tools/make_ipbasic_golden.py \
        --kitti ../shared/data/kitti-object-sample --frame 000001 --out /tmp/ipbasic-kitti

The KITTI case also holds the projection of the whole scan (nearest point per pixel), so the
Rust projection can be checked against this independent numpy one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

# The port alone (numpy + OpenCV): importing the graft_models package would load torch (~3 s).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "graft_models"))
import ipbasic  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "service" / "engine" / "tests" / "data" / "ipbasic"

# variant name -> (method, options) for graft_models.ipbasic
VARIANTS = {
    "fast": ("fast", {"extrapolate": False, "blur_type": "bilateral"}),
    "fast_gaussian": ("fast", {"extrapolate": False, "blur_type": "gaussian"}),
    "fast_extrapolate": ("fast", {"extrapolate": True, "blur_type": "bilateral"}),
    "multiscale": ("multiscale", {"extrapolate": False, "blur_type": "bilateral"}),
    "multiscale_gaussian": ("multiscale", {"extrapolate": False, "blur_type": "gaussian"}),
    "multiscale_extrapolate": ("multiscale", {"extrapolate": True, "blur_type": "bilateral"}),
    "nearest": ("nearest", {}),
    "fast_nearest": ("fast_nearest", {"extrapolate": False, "blur_type": "bilateral"}),
    "multiscale_nearest": ("multiscale_nearest", {"extrapolate": False, "blur_type": "bilateral"}),
}


def run_variant(method: str, options: dict, sparse: np.ndarray) -> np.ndarray:
    if method == "fast":
        return ipbasic.fill_in_fast(sparse, **options)
    if method == "multiscale":
        return ipbasic.fill_in_multiscale(sparse, **options)
    if method == "nearest":
        return ipbasic.nearest_fill(sparse)
    if method == "fast_nearest":
        return ipbasic.nearest_fill(ipbasic.fill_in_fast(sparse, **options))
    if method == "multiscale_nearest":
        return ipbasic.nearest_fill(ipbasic.fill_in_multiscale(sparse, **options))
    raise ValueError(method)


def write_f32(path: Path, array: np.ndarray) -> None:
    np.ascontiguousarray(array, dtype="<f4").tofile(path)


def write_case(out: Path, name: str, sparse: np.ndarray, variants: list[str], extra: dict | None = None) -> dict:
    height, width = sparse.shape
    write_f32(out / f"{name}.input.f32", sparse)
    outputs = []
    for variant in variants:
        method, options = VARIANTS[variant]
        filled = run_variant(method, options, sparse)
        write_f32(out / f"{name}.{variant}.f32", filled)
        outputs.append({"variant": variant, "method": method, **options, "file": f"{name}.{variant}.f32"})
    case = {"name": name, "width": width, "height": height, "input": f"{name}.input.f32", "outputs": outputs}
    case.update(extra or {})
    return case


def synthetic_scene(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A dense depth map: a ground plane receding to a horizon, a far wall above it, and two
    boxes at different depths (sharp depth edges for the closing and the blur to meet)."""
    rows = np.arange(height, dtype=np.float64)[:, None] + np.zeros((1, width))
    horizon = 0.3 * height
    ground = np.where(rows > horizon, 4.0 * height / np.maximum(rows - horizon, 1e-3), 120.0)
    depth = np.minimum(ground, 120.0)
    depth[:, : width // 5] = np.minimum(depth[:, : width // 5], 45.0)  # a far-ish wall, left
    y0, x0 = int(0.35 * height), int(0.45 * width)
    depth[y0 : y0 + height // 3, x0 : x0 + width // 6] = 8.0  # near box
    y1, x1 = int(0.25 * height), int(0.7 * width)
    depth[y1 : y1 + height // 4, x1 : x1 + width // 8] = 22.0  # mid box
    depth += rng.normal(0.0, 0.05, depth.shape)
    return depth.astype(np.float32)


def sample(dense: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    sparse = np.zeros_like(dense)
    picked = rng.choice(dense.size, size=count, replace=False)
    sparse.flat[picked] = dense.flat[picked]
    return sparse


def synthetic_cases(out: Path) -> list[dict]:
    rng = np.random.default_rng(20240611)
    cases = []

    # Clustered: ~8% of the pixels, so blobs merge; points on every border.
    dense = synthetic_scene(48, 80, rng)
    sparse = sample(dense, 300, rng)
    for y, x in [(0, 0), (0, 79), (47, 0), (47, 79), (0, 40), (47, 41), (20, 0), (21, 79)]:
        sparse[y, x] = dense[y, x]
    cases.append(write_case(out, "clustered", sparse, list(VARIANTS)))

    # Sparse: KITTI-like density (~0.6%), isolated blobs, depths in all three multiscale
    # bins, two beyond IP-Basic's 100 m inversion, a near/far pair on adjacent pixels.
    dense = synthetic_scene(48, 160, rng)
    sparse = sample(dense, 40, rng)
    sparse[10, 30] = 112.0
    sparse[30, 100] = 101.5
    sparse[25, 60], sparse[25, 61] = 6.0, 60.0
    sparse[0, 5], sparse[47, 150], sparse[12, 0], sparse[40, 159] = 14.0, 29.0, 31.0, 9.5
    cases.append(write_case(out, "sparse", sparse, list(VARIANTS)))

    # Band: points only in the middle rows, like a LiDAR's band of a camera frame (the Rust
    # port processes only the rows within reach of them; the rest must still come out 0).
    dense = synthetic_scene(96, 64, rng)
    sparse = np.zeros_like(dense)
    rows = rng.integers(40, 56, 30)
    cols = rng.integers(0, 64, 30)
    sparse[rows, cols] = dense[rows, cols]
    cases.append(write_case(out, "band", sparse, list(VARIANTS)))
    return cases


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    entries = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            entries[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            continue
    return entries


def velo_to_left_image(calib: dict[str, np.ndarray]) -> np.ndarray:
    """P2 . R0_rect . Tr_velo_to_cam as a 3x4 float64 matrix."""
    r0 = np.eye(4)
    r0[:3, :3] = calib["R0_rect"].reshape(3, 3)
    tr = np.eye(4)
    tr[:3, :4] = calib["Tr_velo_to_cam"].reshape(3, 4)
    return calib["P2"].reshape(3, 4) @ r0 @ tr


def project(points: np.ndarray, matrix: np.ndarray, width: int, height: int, min_depth: float,
            max_depth: float) -> tuple[np.ndarray, int]:
    """Sparse depth map (float32, 0 = none): each pixel keeps its nearest point (ties: the
    earlier point); pixel = round half up of the projected (u, v)."""
    xyz1 = np.concatenate([points[:, :3].astype(np.float64), np.ones((len(points), 1))], axis=1)
    proj = xyz1 @ matrix.T
    z = proj[:, 2]
    finite = np.isfinite(points[:, :3]).all(axis=1)
    keep = finite & (z > min_depth) & (z <= max_depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.floor(proj[:, 0] / z + 0.5)
        row = np.floor(proj[:, 1] / z + 0.5)
    keep &= (col >= 0) & (col < width) & (row >= 0) & (row < height)
    idx = np.flatnonzero(keep)
    pix = row[idx].astype(np.int64) * width + col[idx].astype(np.int64)
    depth = z[idx].astype(np.float32)
    order = np.lexsort((idx, depth))  # nearest first, then the earlier point
    pix, depth = pix[order], depth[order]
    first = np.unique(pix, return_index=True)[1]
    sparse = np.zeros(height * width, np.float32)
    sparse[pix[first]] = depth[first]
    return sparse.reshape(height, width), len(first)


def kitti_case(kitti: Path, frame: str, out: Path, points: int, seed: int) -> dict:
    calib = read_kitti_calib(kitti / "calib" / f"{frame}.txt")
    scan = np.fromfile(kitti / "velodyne" / f"{frame}.bin", dtype="<f4").reshape(-1, 4)
    image = cv2.imread(str(kitti / "image_2" / f"{frame}.png"), cv2.IMREAD_UNCHANGED)
    height, width = image.shape[:2]
    min_depth, max_depth = 0.1, 80.0
    projected, occupied = project(scan, velo_to_left_image(calib), width, height, min_depth, max_depth)
    name = f"kitti{frame}"
    write_f32(out / f"{name}.projected.f32", projected)

    rng = np.random.default_rng(seed)
    pixels = np.flatnonzero(projected > 0)
    guide = np.sort(rng.choice(pixels, size=min(points, pixels.size), replace=False))
    sparse = np.zeros_like(projected)
    sparse.flat[guide] = projected.flat[guide]
    extra = {
        "projection": {"file": f"{name}.projected.f32", "min_depth_m": min_depth, "max_depth_m": max_depth,
                       "occupied_pixels": occupied, "scan": f"velodyne/{frame}.bin"},
        "guidance_points": int(guide.size),
        "seed": seed,
    }
    variants = ["fast", "fast_gaussian", "multiscale", "nearest", "fast_nearest"]
    return write_case(out, name, sparse, variants, extra)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=None, help=f"output folder (default {DEFAULT_OUT})")
    parser.add_argument("--kitti", type=Path, help="KITTI object-layout folder: write its real case only")
    parser.add_argument("--frame", default="000001")
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    if args.kitti is not None and args.out is None:
        parser.error("--kitti needs an explicit --out (KITTI-derived files are not committed)")
    out = args.out or DEFAULT_OUT
    out.mkdir(parents=True, exist_ok=True)
    if args.kitti is not None:
        cases = [kitti_case(args.kitti, args.frame, out, args.points, args.seed)]
    else:
        cases = synthetic_cases(out)
    manifest = {
        "generator": "models/tools/make_ipbasic_golden.py",
        "port": "models/graft_models/ipbasic.py",
        "opencv": cv2.__version__,
        "numpy": np.__version__,
        "format": "raw little-endian float32, row-major, height x width; depth in metres, 0 = empty",
        "cases": cases,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"wrote {len(cases)} case(s) to {out}")


if __name__ == "__main__":
    main()
