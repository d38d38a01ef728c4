"""Kill an experiment at several points, resume it, and compare it with an uninterrupted run.

    python benchmarks/bench_interruptions.py [--budget smoke] [--kills 3]
        [--executors serial ray] [--work DIR]

The promise of docs/files.md ("Reproducibility"): a run's results are a function of
its budget and seeds, not of the executor, the number of workers or where it was interrupted.
This script checks it end to end, byte for byte (`mapf_experiment.reproducibility`), at one
path so that recorded paths agree:

1. ``mapf-experiment --budget <budget> --out <work>/experiment`` runs uninterrupted (serial,
   its defaults), is timed (T) and moved to ``<work>/reference``;
2. for each executor: an uninterrupted run (Ray: item 5 of issue 22), then ``--kills`` runs
   killed at T·k/(kills+1), k = 1..kills: the driver and every process below it (Ray's
   workers, raylet, agents) get SIGKILL at once; the same command then runs to the end;
3. each finished folder is compared with the reference and moved aside.

It prints one line per run (what differs, if anything) and exits with status 1 if any run
differs. The smoke budget takes about 7 minutes on 2 cores. Not in CI; CI runs the short
version (tests/mapf_experiment/test_interruptions.py: one kill mid-PPO, serial).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mapf_experiment.ray_reaper import descendants
from mapf_experiment.reproducibility import compared_files, differences


def _command(budget: str, out: Path, executor: str) -> list[str]:
    return [sys.executable, "-m", "mapf_experiment.cli", "--budget", budget, "--out", str(out),
            "--no-progress", "--executor", executor]


def run(budget: str, out: Path, executor: str, kill_after: float | None = None) -> float:
    """Run the experiment; with `kill_after`, SIGKILL it and its processes then, first.

    Returns the wall seconds of the last (complete) run.
    """
    if kill_after is not None:
        driver = subprocess.Popen(_command(budget, out, executor), start_new_session=True,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(kill_after)
        below = descendants([driver.pid])
        for pid in [driver.pid, *(pid for pid, _ in below)]:  # processes this script started
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        driver.wait()
        time.sleep(1.0)  # the killed processes' flocks go with them
    start = time.perf_counter()
    subprocess.run(_command(budget, out, executor), check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    """Run the comparisons of the command line; 0 when every run matches the reference."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="smoke")
    parser.add_argument("--kills", type=int, default=3, help="kill points per executor")
    parser.add_argument("--executors", nargs="+", default=["serial", "ray"],
                        choices=["serial", "ray"])
    parser.add_argument("--work", type=Path, default=None,
                        help="working folder (default: a fresh temporary one, removed after)")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-interruptions-"))
    out, reference = work / "experiment", work / "reference"
    try:
        seconds = run(args.budget, out, "serial")
        out.rename(reference)
        print(f"reference: serial, uninterrupted, {seconds:.0f} s, "
              f"{len(compared_files(reference))} files compared", flush=True)
        failed = 0
        for executor in args.executors:
            uninterrupted = [] if executor == "serial" else [None]  # serial: the reference
            points = uninterrupted + [seconds * k / (args.kills + 1)
                                      for k in range(1, args.kills + 1)]
            for kill_after in points:
                run(args.budget, out, executor, kill_after)
                found = differences(reference, out)
                failed += bool(found)
                when = "uninterrupted" if kill_after is None else f"killed at {kill_after:.0f} s"
                print(f"{executor}, {when}: " + ("identical" if not found else
                                                 f"{len(found)} differ: {found}"), flush=True)
                shutil.rmtree(out)
        return 1 if failed else 0
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
