"""OpenCV's rectification maps and bilinear remap for three cameras (plumb_bob,
rational_polynomial, equidistant), as stereo_image_proc computes them
(cv2.initUndistortRectifyMap / cv2.fisheye.initUndistortRectifyMap, CV_32FC1; cv2.remap,
INTER_LINEAR, BORDER_CONSTANT 0), for graft-bag's rectify test to compare with.

usage: rectify_reference.py OUT_DIR
Writes OUT_DIR/cases.json and per case NAME.map_x.f32, NAME.map_y.f32, NAME.raw.u8 (the
raw image, rgb8) and NAME.rect.u8 (OpenCV's rectified image).
"""

import json
import os
import sys

import cv2
import numpy as np


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    w, h = 640, 480
    k = np.array([[500.0, 0, 318.5], [0, 505.0, 241.25], [0, 0, 1]])
    r, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))
    p = np.array([[480.0, 0, 322.0, 0], [0, 480.0, 236.0, 0], [0, 0, 1, 0]])
    cases = {
        "plumb_bob": ("plumb_bob", [-0.28, 0.07, 0.0002, -0.0001, 0.01]),
        "rational": ("rational_polynomial", [-0.25, 0.06, 0.0003, -0.0002, 0.005, 0.02, -0.01, 0.004]),
        "equidistant": ("equidistant", [0.05, -0.01, 0.002, -0.0005]),
    }
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    # Smooth, so that OpenCV's 1/32 px fixed-point weights stay within a grey level of exact ones.
    raw = np.stack([127 + 100 * np.sin(xx / 11.0 + c) * np.cos(yy / 13.0 - c) for c in (0.0, 1.0, 2.0)], axis=-1)
    raw = np.clip(np.round(raw), 0, 255).astype(np.uint8)
    listed = []
    for name, (model, d) in cases.items():
        d = np.array(d)
        if model == "equidistant":
            mx, my = cv2.fisheye.initUndistortRectifyMap(k, d, r, p, (w, h), cv2.CV_32FC1)
        else:
            mx, my = cv2.initUndistortRectifyMap(k, d, r, p, (w, h), cv2.CV_32FC1)
        rect = cv2.remap(raw, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mx.astype("<f4").tofile(os.path.join(out, name + ".map_x.f32"))
        my.astype("<f4").tofile(os.path.join(out, name + ".map_y.f32"))
        raw.tofile(os.path.join(out, name + ".raw.u8"))
        rect.tofile(os.path.join(out, name + ".rect.u8"))
        listed.append({"name": name, "model": model, "width": w, "height": h, "d": d.tolist(),
                       "k": k.reshape(-1).tolist(), "r": r.reshape(-1).tolist(), "p": p.reshape(-1).tolist()})
    json.dump(listed, open(os.path.join(out, "cases.json"), "w"))


if __name__ == "__main__":
    main()
