"""Fixtures of the graft_client tests: the graftd binary, a private iceoryx2 domain per test
(checked and cleaned when it ends) and a real graftd serving it.

graftd is found at $GRAFTD (a path), else $CARGO_TARGET_DIR/debug/graftd, else
<repo>/target/debug/graftd; build it with `cargo build -p graftd`. ONNX Runtime comes from
$ORT_DYLIB_PATH, else <repo>/.ort/lib (scripts/fetch-ort.sh).
"""

from __future__ import annotations

import gc
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
WIDTH, HEIGHT = 320, 96  # the Rust tests' frame size: debug graftd keeps up


def graftd_bin() -> Path:
    candidates = []
    if os.environ.get("GRAFTD"):
        candidates.append(Path(os.environ["GRAFTD"]))
    if os.environ.get("CARGO_TARGET_DIR"):
        candidates.append(Path(os.environ["CARGO_TARGET_DIR"]) / "debug/graftd")
    candidates.append(REPO / "target/debug/graftd")
    for path in candidates:
        if path.is_file():
            return path
    pytest.fail(f"graftd not found at {', '.join(map(str, candidates))}: run `cargo build -p graftd`")


def example_bin(name: str) -> Path:
    """A Rust example of the root package (`cargo build --example NAME`; `cargo test` builds them)."""
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "debug/examples" / name
    if not path.is_file():
        pytest.fail(f"{path} missing: run `cargo build --example {name}`")
    return path


def graftd_env() -> dict:
    env = dict(os.environ)
    env.setdefault("ORT_DYLIB_PATH", str(REPO / ".ort/lib/libonnxruntime.so"))
    env.setdefault("RUST_LOG", "info")
    return env


def kitti_sample() -> Path:
    shared = Path(os.environ.get("GRAFT_SHARED_DIR", REPO.parent / "shared"))
    path = shared / "data/kitti-object-sample"
    if not path.is_dir():
        pytest.fail(f"KITTI sample missing at {path} (set GRAFT_SHARED_DIR)")
    return path


def leftovers(prefix: str) -> list[str]:
    found = []
    for root in ("/dev/shm", "/tmp/iceoryx2"):
        for dirpath, dirnames, filenames in os.walk(root):
            for name in dirnames + filenames:
                if prefix in name:
                    found.append(os.path.join(dirpath, name))
    return found


class Domain:
    """A unique iceoryx2 prefix (shm_prefix) for one test."""

    def __init__(self, name: str):
        clean = "".join(c if c.isalnum() else "_" for c in name)[:40]
        self.prefix = f"graftpy_{clean}_{os.getpid()}_"
        self.scratch = Path(f"/tmp/graft-pytest-{self.prefix}")
        self.scratch.mkdir(parents=True, exist_ok=True)

    def finish(self) -> list[str]:
        """Removes the domain's files once no process of it is alive; returns what was left
        besides iceoryx2's persistent per-domain management segment (its node counter)."""
        gc.collect()  # ports held only by reference cycles (e.g. a caught exception's traceback)
        left = leftovers(self.prefix)
        unexpected = [p for p in left if not p.endswith(".global_mgmt")]
        for path in left:
            if os.path.isdir(path):
                shutil.rmtree(path, ignore_errors=True)
            elif os.path.exists(path):
                os.unlink(path)
        shutil.rmtree(self.scratch, ignore_errors=True)
        return unexpected


@pytest.fixture
def domain(request):
    d = Domain(request.node.name)
    yield d
    left = d.finish()
    assert not left, f"the test left iceoryx2 files behind: {left}"


class Graftd:
    """A running `graftd run` with a config written to the domain's scratch folder."""

    def __init__(self, domain: Domain, toml: str):
        self.domain = domain
        config = domain.scratch / "graftd.toml"
        config.write_text(toml)
        self.log_path = domain.scratch / "graftd.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen([str(graftd_bin()), "run", "--config", str(config)],
                                     stdout=self._log, stderr=subprocess.STDOUT, env=graftd_env())
        self.wait_for("graftd ready", 120)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.log():
                return
            if self.proc.poll() is not None:
                pytest.fail(f"graftd exited ({self.proc.returncode}) before `{needle}`:\n{self.log()}")
            time.sleep(0.05)
        pytest.fail(f"graftd did not log `{needle}` within {timeout} s:\n{self.log()}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def graftd_toml(domain: Domain, *, width: int = WIDTH, height: int = HEIGHT, max_iters: int = 4,
                budget_ms: float = 2000.0, extra: str = "", model: str = "models/golden") -> str:
    """The tests' graftd (as tests/common/mod.rs): the golden model (or ``model``) on one thread."""
    return (
        f'[service]\nshm_prefix = "{domain.prefix}"\n\n'
        f'[engine]\nmodel_dir = "{REPO / model}"\nintra_threads = 1\n'
        f"warm_up_size = [{width}, {height}]\n\n"
        f"[engine.policy]\nmax_iters = {max_iters}\n\n"
        f"[deadline]\nbudget_ms = {budget_ms}\n\n[stats]\ninterval_s = 1.0\n{extra}"
    )


@pytest.fixture
def make_node(domain):
    """make_node(**Node kwargs) -> a graft_client.Node on the test's domain, closed (with all
    its ports) before the domain is checked, even when the test failed."""
    import graft_client

    nodes = []

    def make(**kwargs):
        node = graft_client.Node(shm_prefix=domain.prefix, **kwargs)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.close()


@pytest.fixture
def start_graftd(domain):
    """start_graftd(**graftd_toml kwargs) -> Graftd; stopped (and checked) at the end."""
    started = []

    def start(**kwargs) -> Graftd:
        g = Graftd(domain, graftd_toml(domain, **kwargs))
        started.append(g)
        return g

    yield start
    for g in started:
        code = g.stop()
        assert code == 0, f"graftd exit {code}:\n{g.log()}"
