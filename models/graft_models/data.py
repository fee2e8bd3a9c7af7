"""graft-sim datasets for training and evaluation (KITTI layout written by `graft-sim`).

Shared by train.py and evaluate.py: frame loading, the guidance (sparse LiDAR disparity),
and the IP-Basic pre-fill exactly as graftd does it (disparity -> depth f*b/d ->
`ipbasic.prefill(method="fast_nearest")` -> disparity f*b/Z).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


from graft_models import ipbasic

MAX_DISP = 192.0  # valid ground truth: 0 < d < MAX_DISP (RAFT-Stereo's convention)


def read_calib_projections(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """P2, P3 (3x4, float64) from a KITTI object calib file."""
    rows = {}
    for line in Path(path).read_text().splitlines():
        if ":" in line:
            key, vals = line.split(":", 1)
            rows[key.strip()] = np.array([float(v) for v in vals.split()])
    return rows["P2"].reshape(3, 4), rows["P3"].reshape(3, 4)


def read_calib_focal_baseline(path: Path) -> float:
    """f * b (px * m) from a KITTI object calib file: P2, P3 share f; b = (P2[0,3]-P3[0,3]) / f."""
    p2, p3 = read_calib_projections(path)
    return float(p2[0, 3] - p3[0, 3])  # = f * b (the f cancels)


def read_disp_png(path: Path) -> np.ndarray:
    """uint16 PNG disparity x 256 -> float32 px, 0 = invalid."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise FileNotFoundError(path)
    return d.astype(np.float32) / 256.0


def read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class SimDataset:
    """A graft-sim output folder: frames named 000000.png, ... in image_2/, image_3/, ..."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.ids = sorted(p.stem for p in (self.root / "image_2").glob("*.png"))
        if not self.ids:
            raise FileNotFoundError(f"no frames under {self.root}/image_2")
        self._fb: dict[str, float] = {}

    def __len__(self) -> int:
        return len(self.ids)

    def focal_baseline(self, fid: str) -> float:
        if fid not in self._fb:
            self._fb[fid] = read_calib_focal_baseline(self.root / "calib" / f"{fid}.txt")
        return self._fb[fid]

    def projections(self, fid: str) -> tuple[np.ndarray, np.ndarray]:
        """P2, P3 (3x4) of the frame (early fusion's XYZ channels)."""
        return read_calib_projections(self.root / "calib" / f"{fid}.txt")

    def left(self, fid: str) -> np.ndarray:
        return read_rgb(self.root / "image_2" / f"{fid}.png")

    def right(self, fid: str) -> np.ndarray:
        return read_rgb(self.root / "image_3" / f"{fid}.png")

    def disparity(self, fid: str) -> np.ndarray:
        """Ground truth (disp_occ_0), px, 0 = invalid (sky)."""
        return read_disp_png(self.root / "disp_occ_0" / f"{fid}.png")

    def sparse(self, fid: str, setting: str) -> np.ndarray | None:
        """Pre-computed guidance `sparse_<setting>/` (e.g. 'beams_8', 'uniform_300'), or None."""
        path = self.root / f"sparse_{setting}" / f"{fid}.png"
        return read_disp_png(path) if path.exists() else None

    def has_setting(self, setting: str) -> bool:
        return (self.root / f"sparse_{setting}").is_dir()


def uniform_sparse(gt: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n ground-truth pixels drawn uniformly (without replacement) from the valid ones."""
    out = np.zeros_like(gt)
    ys, xs = np.nonzero(gt > 0)
    if len(ys) == 0 or n <= 0:
        return out
    pick = rng.choice(len(ys), size=min(n, len(ys)), replace=False)
    out[ys[pick], xs[pick]] = gt[ys[pick], xs[pick]]
    return out


def prefill_disparity(sparse_disp: np.ndarray, focal_baseline: float,
                      method: str = ipbasic.DEFAULT_METHOD) -> np.ndarray:
    """Sparse disparity (0 = none) -> dense IP-Basic pre-filled disparity, as graftd does:
    through depth, because IP-Basic works on depth in metres."""
    depth = np.zeros_like(sparse_disp, dtype=np.float32)
    known = sparse_disp > 0
    depth[known] = (np.float32(focal_baseline) / sparse_disp[known]).astype(np.float32)
    filled = ipbasic.prefill(depth, method)
    return ipbasic.depth_to_disparity(filled, focal_baseline)


# ---------------------------------------------------------------------------------------
# the evaluation's guidance (models/evaluate.py, default-recipe/eval_fine.py)
def sparse_for(ds: SimDataset, fid: str, source: str, gt: np.ndarray, seed: int) -> np.ndarray:
    """source: '300', '1000', 'beams8', ... -> sparse disparity map of this frame."""
    setting = f"beams_{source[5:]}" if source.startswith("beams") else f"uniform_{source}"
    s = ds.sparse(fid, setting)
    if s is not None:
        return s
    if source.startswith("beams"):
        raise FileNotFoundError(f"{ds.root}/sparse_{setting}: generate the set with --guidance {setting.replace('_', ':')}")
    rng = np.random.default_rng([seed, int(fid), int(source)])  # deterministic fallback
    return uniform_sparse(gt, int(source), rng)


def initial_disparity(ds, fid, guidance: str, gt: np.ndarray, seed: int) -> np.ndarray | None:
    if guidance == "none":
        return None
    kind, source = guidance.split("_", 1)
    sparse = sparse_for(ds, fid, source, gt, seed)
    if kind == "naive":
        return sparse
    if kind == "ipbasic":
        return prefill_disparity(sparse, ds.focal_baseline(fid))
    raise ValueError(guidance)
