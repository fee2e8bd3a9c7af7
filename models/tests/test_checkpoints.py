"""The committed checkpoints: shipped weights stay, a resume checkpoint (optimiser state) is
committed only while its training run is paused with steps left (one file, replaced) and is
removed when the run ends (MODEL_CARD.md, "Checkpoints in the repo")."""

import subprocess
from pathlib import Path

import pytest
import torch

from conftest import MODELS_DIR

ROOT = MODELS_DIR.parent

# Resume state kept on purpose, with why. Add a paused run's one file here while it is paused.
KEPT_WITH_OPTIMISER = {
    # The main run's final state (step 8,000 of 8,000): its weights are the drift fine-tune's
    # start (train_drift.sh --init), the only committed copy of them.
    "models/default-recipe/checkpoints/main-census2-last.pth",
    # The sim-to-real fine-tune (issue 36, train_sim2real.sh), paused at step 390 of 600:
    # remove it (and this line) when the run ends.
    "models/default-recipe/checkpoints/sim2real-last.pth",
}
RESUME_KEYS = ("optimizer", "scheduler")


def tracked_checkpoints() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "*.pth"], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return sorted(out.stdout.split())


def test_no_resume_state_of_ended_runs_is_committed():
    paths = tracked_checkpoints()
    assert "models/default/checkpoint.pth" in paths
    with_state = []
    for rel in paths:
        data = torch.load(ROOT / rel, map_location="cpu", weights_only=True)
        if isinstance(data, dict) and any(k in data for k in RESUME_KEYS):
            with_state.append(rel)
    unexpected = sorted(set(with_state) - KEPT_WITH_OPTIMISER)
    assert not unexpected, (f"resume checkpoints (optimiser state) committed: {unexpected}; commit one "
                            "only while its run is paused with steps left, remove it when the run ends")


def test_the_kept_files_exist():
    paths = set(tracked_checkpoints())
    assert KEPT_WITH_OPTIMISER <= paths, KEPT_WITH_OPTIMISER - paths
