"""A killed and resumed experiment gives the uninterrupted one's results (issue 22, item 4).

The driver is killed with SIGKILL while a PPO run is mid-training (a checkpoint written, its
model not yet), then the experiment is run again. Everything `mapf_experiment.reproducibility`
compares must equal the uninterrupted smoke experiment (conftest.py), including the number
of training segments results.md reports. The two folders lie at different paths, so the
files that record the world-model data's path are compared by what they hold instead (the
encoders' sha256 in the WM-MAPPO runs' config.json and model record); the full byte-for-byte
comparison at one path, serial and Ray, killed at several points, is
``benchmarks/bench_interruptions.py``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapf_experiment.cli import experiment_main
from mapf_experiment.reproducibility import differences
from tests.commands import ROOT

PATH_DEPENDENT = re.compile(r"^differs: (world_model/encoder_\w+\.pt|\S*wm-mappo\S*/config\.json"
                            r"|\S*wm-mappo\S*/model\.zip \(mapf_run\.json\))$")
"""What differs between two identical runs at different paths: the recorded data path."""


def _mid_training(out: Path) -> bool:
    """Whether some PPO run has written a checkpoint but not yet its model."""
    return any(not (run / "model.zip").exists()
               for run in [*out.glob("runs/*"), *out.glob("return_runs/*")]
               if any(run.glob("checkpoints/*.zip")))


def _segments(results: Path) -> list[str]:
    return [line for line in results.read_text().splitlines() if "training segment" in line]


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_driver_killed_mid_training_resumes_to_the_same_results(
        smoke_experiment: Path, tmp_path: Path) -> None:
    out = tmp_path / "smoke"
    driver = subprocess.Popen(
        [sys.executable, "-m", "mapf_experiment.cli", "--budget", "smoke", "--out", str(out),
         "--no-progress"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    try:
        while driver.poll() is None and not _mid_training(out) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert driver.poll() is None, "the experiment ended before a PPO run was caught"
        assert _mid_training(out)
        os.killpg(driver.pid, signal.SIGKILL)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
        driver.wait()
    stale = out / "videos" / ".wm-mappo_n4_ep0.mp4.4242.0123abcd.tmp.mp4"  # a killed writer's
    stale.parent.mkdir(exist_ok=True)
    stale.write_bytes(b"half a video")
    assert experiment_main(["--budget", "smoke", "--out", str(out), "--no-progress"]) == 0
    assert not stale.exists()
    unexpected = [d for d in differences(smoke_experiment, out) if not PATH_DEPENDENT.match(d)]
    assert unexpected == []
    assert _segments(out / "results.md") == _segments(smoke_experiment / "results.md")
