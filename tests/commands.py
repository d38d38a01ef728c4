"""Helpers for command-line tests: run a command in a fresh interpreter, hold a writer lock.

The command can run with some modules made unimportable, as if an extra were not installed;
a folder's writer lock is held from another process.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NO_TORCH = ("torch", "tqdm", "tensorboard", "matplotlib", "stable_baselines3", "supersuit")
"""The modules of the world-model and rl extras: `pip install mapf-env` without extras."""

_HOLDER = ("import sys, time\nfrom mapf_common.folder_lock import folder_lock\n"
           "with folder_lock(sys.argv[1]):\n    print('locked', flush=True)\n    time.sleep(300)\n")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def run_command(entry: str, args: Sequence[str], missing: Sequence[str] = (),
                timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run ``module:function`` (a command's main) on `args` in a new interpreter.

    Every module of `missing` is made unimportable (``sys.modules[name] = None``).
    """
    module, function = entry.split(":")
    code = ("import sys\n"
            f"for name in {list(missing)!r}:\n    sys.modules[name] = None\n"
            f"from {module} import {function}\nsys.exit({function}(sys.argv[1:]))\n")
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=_env(), cwd=ROOT)


def hold_lock(folder: Path) -> subprocess.Popen[str]:
    """A process holding `folder`'s writer lock (until killed); returns once it holds it."""
    process = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], env=_env(),
                               stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None and process.stdout.readline().strip() == "locked"
    return process


def release(process: subprocess.Popen[str]) -> None:
    """Kill a `hold_lock` process (SIGKILL: the lock must go with it) and reap it."""
    if process.poll() is None:
        process.kill()
    process.wait()
