"""README.md's "Use it from Python" producer and consumer, run as they stand there: in the
KITTI sample's folder (the paths they name), on the test's iceoryx2 domain through
$GRAFT_SHM_PREFIX, against a real graftd."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from conftest import REPO, kitti_sample


def readme_snippets() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Use it from Python", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_readme_producer_and_consumer_get_depth_from_graftd(domain, start_graftd):
    producer, consumer = readme_snippets()
    assert "CameraPublisher" in producer and "DisparitySubscriber" in consumer
    graftd = start_graftd(width=1242, height=375, max_iters=2)
    env = dict(os.environ, GRAFT_SHM_PREFIX=domain.prefix)
    run = lambda code: subprocess.Popen([sys.executable, "-c", code], cwd=kitti_sample(), env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    consumer_proc = run(consumer)
    producer_proc = run(producer)
    out, _ = consumer_proc.communicate(timeout=180)
    produced, _ = producer_proc.communicate(timeout=180)
    assert consumer_proc.returncode == 0, f"consumer:\n{out}\nproducer:\n{produced}\ngraftd:\n{graftd.log()}"
    assert producer_proc.returncode == 0, f"producer:\n{produced}"
    lines = [line for line in out.splitlines() if "median depth" in line]
    assert len(lines) == 3, out
    for line in lines:
        depth = float(line.split("median depth ")[1].split(" m")[0])
        assert 3.0 < depth < 60.0, f"a street scene's median depth: {line}"
        assert "missing_calibration" not in line and "missing_lidar" not in line, line
