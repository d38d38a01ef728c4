"""The local Ray's processes end with a killed driver (issue 22, item 6).

A ``kill -9`` of ``mapf-experiment --executor ray`` used to leave Ray's DashboardAgent and
RuntimeEnvAgent running for good.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mapf_experiment.ray_reaper import descendants, watch
from tests.commands import ROOT

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")

_TREE = ("import subprocess, sys, time\n"
         "child = subprocess.Popen([sys.executable, '-c', 'import signal, time\\n"
         "signal.signal(signal.SIGTERM, signal.SIG_IGN)\\ntime.sleep(300)'])\n"
         "print('ready', flush=True)\ntime.sleep(300)\n")
"""A driver with a child that ignores SIGTERM, as Ray's agents do."""

_DRIVER = ("import time\nfrom mapf_experiment.executors import RayExecutor\n"
           "RayExecutor(cpus_per_task=1).connect()\nprint('ready', flush=True)\n"
           "time.sleep(300)\n")


def _running(process: tuple[int, int]) -> bool:
    try:
        fields = Path(f"/proc/{process[0]}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z" and int(fields[19]) == process[1]


def _wait_until_gone(processes: set[tuple[int, int]], timeout: float) -> set[tuple[int, int]]:
    deadline = time.monotonic() + timeout
    while (left := {p for p in processes if _running(p)}) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def test_watch_ends_the_descendants_of_a_killed_driver() -> None:
    driver = subprocess.Popen([sys.executable, "-c", _TREE], stdout=subprocess.PIPE, text=True)
    try:
        assert driver.stdout is not None and driver.stdout.readline().strip() == "ready"
        tree = descendants([driver.pid])
        assert len(tree) == 1
        signalled: list = []
        watcher = threading.Thread(target=lambda: signalled.extend(
            watch(driver.pid, poll_s=0.05, grace_s=0.5)))
        watcher.start()
        time.sleep(0.3)
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        watcher.join(30)
        assert set(signalled) == tree  # it was left behind, and ignored SIGTERM
        assert _wait_until_gone(tree, 10) == set()
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()


def test_a_killed_driver_leaves_no_ray_process_behind() -> None:
    pytest.importorskip("ray")
    driver = subprocess.Popen([sys.executable, "-c", _DRIVER], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert driver.stdout is not None and driver.stdout.readline().strip() == "ready"
        time.sleep(2)  # Ray starts its agents just after ray.init returns
        ray_processes = descendants([driver.pid])
        assert len(ray_processes) >= 3
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        left = _wait_until_gone(ray_processes, 30)
        names = [Path(f"/proc/{pid}/cmdline").read_bytes()[:60] for pid, _ in left
                 if Path(f"/proc/{pid}/cmdline").exists()]
        assert left == set(), names
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
