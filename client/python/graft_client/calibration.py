"""The stereo rig's calibration: KITTI files or numpy matrices, checked as graft checks them.

Conventions are KITTI's (``schemas/src/calib.rs``): ``p_left``/``p_right`` are the rectified
3x4 projections ``P2``/``P3``, ``r0_rect`` the 3x3 rectifying rotation, ``velo_to_cam`` the
3x4 LiDAR → camera 0 transform; on the wire every matrix is row-major.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import InvalidCalibration
from .wire import CalibrationWire

#: Baselines a rig may have (metres), as ``BASELINE_RANGE_M``.
BASELINE_RANGE_M = (0.01, 10.0)


def _matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    m = np.array(value, dtype=np.float64)
    if m.size != shape[0] * shape[1]:
        raise InvalidCalibration(f"{name} has {m.size} values, expected {shape[0]}x{shape[1]}")
    return m.reshape(shape)


@dataclass
class StereoCalibration:
    """A rectified stereo rig with a LiDAR (numpy float64 matrices)."""

    p_left: np.ndarray
    p_right: np.ndarray
    r0_rect: np.ndarray
    velo_to_cam: np.ndarray

    def __post_init__(self) -> None:
        self.p_left = _matrix("p_left (P2)", self.p_left, (3, 4))
        self.p_right = _matrix("p_right (P3)", self.p_right, (3, 4))
        self.r0_rect = _matrix("r0_rect (R0_rect)", self.r0_rect, (3, 3))
        self.velo_to_cam = _matrix("velo_to_cam (Tr_velo_to_cam)", self.velo_to_cam, (3, 4))

    @classmethod
    def from_kitti_file(cls, path: str | os.PathLike) -> "StereoCalibration":
        """Reads a KITTI object-benchmark ``calib/*.txt`` (P2, P3, R0_rect, Tr_velo_to_cam)."""
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise InvalidCalibration(f"cannot read {path}: {e}") from e
        return cls.from_kitti_str(text)

    @classmethod
    def from_kitti_str(cls, text: str) -> "StereoCalibration":
        """Parses the text of a KITTI object-benchmark calibration file."""
        entries: dict[str, tuple[int, list[str]]] = {}
        for i, line in enumerate(text.splitlines()):
            key, sep, rest = line.partition(":")
            if sep:
                entries[key.strip()] = (i + 1, rest.split())

        def values(key: str, count: int) -> list[float]:
            if key not in entries:
                raise InvalidCalibration(f"missing entry `{key}`")
            line, raw = entries[key]
            out = []
            for v in raw:
                try:
                    out.append(float(v))
                except ValueError:
                    raise InvalidCalibration(f"line {line}: `{v}` is not a number") from None
            if len(out) != count:
                raise InvalidCalibration(f"line {line}: `{key}` has {len(out)} values, expected {count}")
            return out

        calib = cls(
            p_left=values("P2", 12),
            p_right=values("P3", 12),
            r0_rect=values("R0_rect", 9),
            velo_to_cam=values("Tr_velo_to_cam", 12),
        )
        calib.check()
        return calib

    @property
    def focal_px(self) -> float:
        """Left focal length in pixels (``fx`` of P2)."""
        return float(self.p_left[0, 0])

    @property
    def baseline_m(self) -> float:
        """Baseline in metres: ``(P2[0,3] - P3[0,3]) / fx``."""
        return float((self.p_left[0, 3] - self.p_right[0, 3]) / self.focal_px)

    def velo_to_left_image(self) -> np.ndarray:
        """LiDAR → left image, 3x4: ``P2 · R0_rect · Tr_velo_to_cam``."""
        r0 = np.eye(4)
        r0[:3, :3] = self.r0_rect
        tr = np.eye(4)
        tr[:3, :] = self.velo_to_cam
        return self.p_left @ r0 @ tr

    def check(self) -> None:
        """Raises :class:`InvalidCalibration` unless graft can use the rig: the checks of
        ``StereoCalibration::check`` (finite, positive focal length and baseline, rectified
        ``K [I | t]`` projections sharing one ``K``, orthonormal rotations, a baseline in
        0.01..=10 m, ``f·b`` finite in f32)."""

        def bad(what: str):
            raise InvalidCalibration(f"the calibration is implausible: {what}")

        mats = (self.p_left, self.p_right, self.r0_rect, self.velo_to_cam)
        if not all(np.isfinite(m).all() for m in mats):
            raise InvalidCalibration("the calibration is degenerate: non-finite entry")
        if self.focal_px <= 0.0:
            raise InvalidCalibration("the calibration is degenerate: focal length must be positive")
        if self.baseline_m <= 0.0:
            raise InvalidCalibration(
                "the calibration is degenerate: baseline must be positive (is P3 left of P2?)"
            )
        p2, p3 = self.p_left, self.p_right
        fy = p2[1, 1]
        if fy <= 0.0:
            bad(f"fy = {fy} must be positive")

        def close(a: float, b: float) -> bool:
            return abs(a - b) <= 1e-6 * max(abs(a), abs(b), 1.0)

        for name, p in (("P2", p2), ("P3", p3)):
            row = p[2, :3]
            if not (close(row[0], 0.0) and close(row[1], 0.0) and close(row[2], 1.0)):
                bad(f"{name}'s third row starts {list(row)}, not [0, 0, 1] (not rectified)")
            if not (close(p[1, 0], 0.0) and close(p[0, 1], 0.0)):
                bad(f"{name} has skew or rotation terms ({p[0, 1]}, {p[1, 0]})")
        for r, c in ((0, 0), (1, 1), (0, 2), (1, 2)):
            if not close(p2[r, c], p3[r, c]):
                bad(f"P3's intrinsics differ from P2's at ({r}, {c}): {p3[r, c]} vs {p2[r, c]}")
        for name, rot in (("R0_rect", self.r0_rect), ("the rotation of Tr_velo_to_cam", self.velo_to_cam[:, :3])):
            error = np.abs(rot @ rot.T - np.eye(3)).max()
            if np.isnan(error) or error > 1e-3:
                bad(f"{name} is not orthonormal (|R Rᵀ - I| = {error:.2e})")
        baseline = self.baseline_m
        lo, hi = BASELINE_RANGE_M
        if not lo <= baseline <= hi:
            bad(f"baseline {baseline:.4e} m is outside {lo}..={hi} m")
        with np.errstate(over="ignore"):
            fb = np.float32(p2[0, 0] * baseline)
        if not np.isfinite(fb):
            bad(f"f·b = {p2[0, 0] * baseline:.4e} overflows f32")

    def to_wire(self, stamp_ns: int = 0) -> CalibrationWire:
        """The zero-copy form (row-major)."""
        w = CalibrationWire()
        w.stamp_ns = stamp_ns
        w.p_left[:] = self.p_left.ravel().tolist()
        w.p_right[:] = self.p_right.ravel().tolist()
        w.r0_rect[:] = self.r0_rect.ravel().tolist()
        w.velo_to_cam[:] = self.velo_to_cam.ravel().tolist()
        return w
