"""A watchdog that ends a local Ray's processes when the driver that started them dies.

``mapf-experiment --executor ray`` without ``--ray-address`` starts a local Ray (GCS, raylet,
workers, agents) from the driver. On a normal exit Ray shuts them down; after ``kill -9`` of
the driver most of them follow it, but Ray's DashboardAgent and RuntimeEnvAgent stay alive for
good (they even ignore SIGTERM). So before the local Ray starts, `start_reaper` launches this
module in its own session::

    python -m mapf_experiment.ray_reaper <driver pid>

It records, twice a second, every process descended from the driver (with its start time, so
that a reused pid is never mistaken for one of them); once the driver is gone it sends
SIGTERM to the recorded processes still alive, then SIGKILL to those left after a grace
period, and exits. It only ever signals processes it saw descend from the driver. Linux only
(it reads ``/proc``); elsewhere `start_reaper` does nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

POLL_S = 0.5
"""How often the driver's descendants are recorded."""
GRACE_S = 3.0
"""How long the processes get between SIGTERM and SIGKILL."""

Process = tuple[int, int]
"""(pid, start time in clock ticks since boot): one process, even after its pid is reused."""


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time) of `pid` from /proc, None if it is gone (or a zombie)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # the name in (...) may hold spaces
    if fields[0] == "Z":
        return None
    return int(fields[1]), int(fields[19])


def _table() -> dict[int, tuple[int, int]]:
    """Every live process: its pid -> (parent pid, start time)."""
    table = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (status := _stat(int(entry))) is not None:
            table[int(entry)] = status
    return table


def descendants(roots: Iterable[int]) -> set[Process]:
    """Every live process below `roots` (children, their children, ...)."""
    table = _table()
    children: dict[int, list[int]] = {}
    for pid, (parent, _) in table.items():
        children.setdefault(parent, []).append(pid)
    found: set[Process] = set()
    frontier = list(roots)
    while frontier:
        for child in children.get(frontier.pop(), []):
            process = (child, table[child][1])
            if process not in found:
                found.add(process)
                frontier.append(child)
    return found


def _alive(processes: Iterable[Process]) -> list[Process]:
    return [(pid, start) for pid, start in processes
            if (status := _stat(pid)) is not None and status[1] == start]


def _signal(processes: Iterable[Process], number: int) -> None:
    for pid, _ in processes:
        with contextlib.suppress(OSError):  # gone meanwhile
            os.kill(pid, number)


def watch(driver: int, poll_s: float = POLL_S, grace_s: float = GRACE_S) -> list[Process]:
    """Record `driver`'s descendants until it dies, then end them; the ones signalled."""
    me = os.getpid()
    known: set[Process] = set()
    while _stat(driver) is not None:
        known |= {p for p in descendants([driver]) if p[0] != me}
        time.sleep(poll_s)
    known |= {p for p in descendants(pid for pid, _ in _alive(known)) if p[0] != me}
    left = _alive(known)
    _signal(left, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while _alive(left) and time.monotonic() < deadline:
        time.sleep(0.1)
    _signal(_alive(left), signal.SIGKILL)
    return left


def start_reaper(driver: int | None = None) -> subprocess.Popen | None:
    """Launch the watchdog for `driver` (default: this process); None where /proc is missing."""
    if not sys.platform.startswith("linux") or not Path("/proc/self/stat").exists():
        return None
    driver = os.getpid() if driver is None else driver
    return subprocess.Popen([sys.executable, "-m", "mapf_experiment.ray_reaper", str(driver)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point: watch the driver pid given as the only argument."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python -m mapf_experiment.ray_reaper <driver pid>", file=sys.stderr)
        return 2
    watch(int(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
