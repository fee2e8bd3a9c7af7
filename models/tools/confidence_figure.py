"""The README's confidence picture: one frame's disparity, its confidence and its error, side by side.

Runs ``graftd infer`` (the product's engine, the model's confidence.json) on a KITTI-layout
frame with dense truth (a graft-sim frame: ``disp_occ_0``) and stacks three panels: the
disparity (the workspace's colour map: near warm), the confidence (black 0 .. white 1) and
|error| against the truth (black 0 .. white >= 3 px; truth-less pixels dark blue).

    models/.venv/bin/python models/tools/confidence_figure.py \\
        --data out/heldout-seed90210 --frame 000000 --out docs/confidence.png
"""

import argparse
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout folder with disp_occ_0 (graft-sim's)")
    ap.add_argument("--frame", default="000000")
    ap.add_argument("--graftd", type=Path, default=REPO / "target/release/graftd")
    ap.add_argument("--budget-ms", default="100")
    ap.add_argument("--scale", type=float, default=0.5, help="size of the picture (the README's: half)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    d, f = args.data, args.frame
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run(
            [str(args.graftd), "infer", "--left", str(d / f"image_2/{f}.png"), "--right", str(d / f"image_3/{f}.png"),
             "--velodyne", str(d / f"velodyne/{f}.bin"), "--calib", str(d / f"calib/{f}.txt"), "--points", "300",
             "--budget-ms", args.budget_ms, "--out", str(tmp / "d.png"), "--raw-out", str(tmp / "d.f32"),
             "--confidence-out", str(tmp / "c.png")],
            check=True)
        colour = cv2.imread(str(tmp / "d.color.png"))
        h, w = colour.shape[:2]
        disparity = np.fromfile(tmp / "d.f32", dtype=np.float32).reshape(h, w)
        confidence = np.fromfile(tmp / "c.f32", dtype=np.float32).reshape(h, w)
    truth = cv2.imread(str(d / f"disp_occ_0/{f}.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
    valid = truth > 0
    conf_img = cv2.cvtColor((confidence * 255).clip(0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    error = np.abs(disparity - truth)
    err_img = cv2.cvtColor((error / 3.0 * 255).clip(0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    err_img[~valid] = (60, 0, 0)
    def label(img, text):
        cv2.putText(img, text, (8, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (0, 255, 255), 2, cv2.LINE_AA)
        return img
    right = (error <= 1) & valid
    top = confidence[valid] >= np.quantile(confidence[valid], 0.5)
    print(f"mean confidence {confidence[valid].mean():.3f}, share within 1 px {right[valid].mean():.3f}; "
          f"Bad1 of the 50 % most confident {100 * (~right[valid][top]).mean():.1f} %, "
          f"of all {100 * (~right[valid]).mean():.1f} %")
    panel = np.vstack([label(colour, "disparity"), label(conf_img, "confidence P(|error| <= 1 px)"),
                       label(err_img, "|error| (white: 3 px or more)")])
    if args.scale != 1.0:
        panel = cv2.resize(panel, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_AREA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), panel, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
