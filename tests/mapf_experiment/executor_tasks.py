"""Task functions for the executor tests: importable, so that Ray workers can run them."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from mapf_common.folder_lock import folder_lock


def die_once(marker: Path, folder: Path) -> str:
    """Die (``os._exit``, as a killed worker) holding `folder`'s lock on the first attempt.

    The retry must get the lock the dead attempt held; it returns "retried".
    """
    with folder_lock(folder):
        if not marker.exists():
            marker.write_text("died once\n", encoding="utf-8")
            os._exit(1)
        return "retried"


def fail(message: str) -> None:
    """Always raise ValueError(`message`)."""
    raise ValueError(message)


def talk_and_count_threads(text: str) -> int:
    """Write `text` through Python and through file descriptors 1 and 2; torch's threads."""
    import torch

    print(f"python stdout: {text}")
    print(f"python stderr: {text}", file=sys.stderr)
    os.write(1, f"fd 1: {text}\n".encode())
    os.write(2, f"fd 2: {text}\n".encode())
    return torch.get_num_threads()
