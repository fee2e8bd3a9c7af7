from pathlib import Path

import pytest
import torch

MODELS_DIR = Path(__file__).resolve().parents[1]

from graft_models import graft_cpu, preset
from graft_models.fine import candidates

# Configurations exported by the tests (random weights, seed 0).
EXPORT_CONFIGS = {
    "graft-cpu": graft_cpu(),
    "graft-cpu-xyz": graft_cpu().replace(extra_channels=3),
    "raft-stereo-realtime": preset("raft-stereo-realtime"),
    "raft-stereo": preset("raft-stereo"),
    # graft-cpu + the fixed census term (graft_models.fine): the contract's fine terms
    "census2": candidates()["census2"],
}


@pytest.fixture(autouse=True, scope="session")
def _two_threads():
    # The CI machine has 2 cores; more threads only add contention.
    torch.set_num_threads(2)


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """exported(name, downscale_by="engine") -> (directory, model.json): export.py's export +
    parity check, run once per session and pooling (exports take seconds; test_export and
    test_golden share them; the committed golden vectors are of graph-pooling encoders)."""
    import export as export_script

    cache = {}

    def get(name, downscale_by="engine"):
        key = (name, downscale_by)
        if key not in cache:
            out = tmp_path_factory.mktemp(f"{name}-{downscale_by}")
            manifest = export_script.export(
                out, config=EXPORT_CONFIGS[name], random_seed=0, name=name, parity_size=(64, 256), iters=8,
                downscale_by=downscale_by,
            )
            cache[key] = (out, manifest)
        return cache[key]

    return get
