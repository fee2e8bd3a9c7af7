"""The no-LiDAR stereo reference graftd has to beat on real frames.

OpenCV SGBM (3-way, 192 disparities, 5x5 blocks, the usual P1 = 8·3·5², P2 = 32·3·5²,
uniqueness 10, speckle filter 100 px / 2 px, left-right check 1 px), every hole (no
disparity) filled with its nearest valid pixel's disparity (exact Euclidean,
`graft_models.ipbasic.nearest_indices`), written as KITTI 16-bit disparity PNGs named like the
frames. `graftd eval --reference sgbm_nearest=OUT` scores them against the same held-out
LiDAR truth as every graftd row.

    models/.venv/bin/python models/tools/sgbm_reference.py \
        --dataset ../shared/data/kitti-object-sample --out out/sgbm-kitti-object
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from graft_models.ipbasic import nearest_indices

BLOCK = 5
MAX_DISPARITY = 192


def sgbm_nearest(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Disparity (px, float32) of a rectified BGR pair: SGBM, holes by nearest neighbour."""
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=MAX_DISPARITY,
        blockSize=BLOCK,
        P1=8 * 3 * BLOCK * BLOCK,
        P2=32 * 3 * BLOCK * BLOCK,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disparity = sgbm.compute(left, right).astype(np.float32) / 16.0  # fixed point, 4 bits
    valid = disparity > 0
    if not valid.any():
        return np.zeros_like(disparity)
    rows, cols = nearest_indices(valid)
    return disparity[rows, cols]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, required=True, help="a folder with image_2/ and image_3/")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    names = sorted(f.stem for f in (args.dataset / "image_2").glob("*.png"))
    if not names:
        sys.exit(f"no frames in {args.dataset / 'image_2'}")
    for name in names:
        left = cv2.imread(str(args.dataset / "image_2" / f"{name}.png"), cv2.IMREAD_COLOR)
        right = cv2.imread(str(args.dataset / "image_3" / f"{name}.png"), cv2.IMREAD_COLOR)
        start = time.perf_counter()
        disparity = sgbm_nearest(left, right)
        ms = (time.perf_counter() - start) * 1e3
        # KITTI's encoding: disparity × 256 in uint16, 0 = none.
        encoded = np.clip(np.round(disparity * 256.0), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(args.out / f"{name}.png"), encoded)
        print(f"{name}: {left.shape[1]}x{left.shape[0]}, {ms:.0f} ms", flush=True)


if __name__ == "__main__":
    main()
