"""Wall time of one small experiment, serial executor vs Ray, in one run of this script.

    python benchmarks/bench_executor.py [--steps 100000] [--seeds 2] [--workers 2]

A budget between ``smoke`` and ``cpu`` (`mapf_experiment.budgets`): the smoke world model,
IPPO/MAPPO/WM-MAPPO trained on 20 robots for ``--steps`` agent-steps with ``--seeds`` seeds
(no Fig 5.3 runs, no ablations), swept at N = 20 and 40 over 8 episodes. It runs in fresh
temporary folders three times: serially at torch's default threads (``mapf-experiment``'s
default before issue 22), serially at one thread per task (its default now), and with
``--executor ray`` at one CPU per task on a local Ray of ``--workers`` CPUs (Ray's start-up
included). The printed ratios come from the same run, so the machine's load affects all three
alike (run it on a quiet machine; every training is a separate task, so the policies
dominate).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from mapf_experiment.budgets import Budget, get_budget
from mapf_experiment.executors import Executor, RayExecutor, SerialExecutor
from mapf_experiment.pipeline import run_experiment


def timed_run(budget: Budget, executor: Executor, root: Path) -> float:
    """Seconds of `run_experiment` with `executor` in a fresh folder under `root`."""
    start = time.perf_counter()
    run_experiment(budget, root / "experiment", progress=False, log=lambda _: None,
                   executor=executor)
    return time.perf_counter() - start


def main() -> None:
    """Time the three executors on the budget of the command line and print a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="agent-steps per policy")
    parser.add_argument("--seeds", type=int, default=2, help="training seeds")
    parser.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray")
    args = parser.parse_args()
    budget = dataclasses.replace(
        get_budget("smoke"), name="bench-executor", train_agents=20, ppo_steps=args.steps,
        seeds=tuple(range(args.seeds)), eval_agents=(20, 40), eval_episodes=8,
        return_agents=(), ablations=False, n_envs=8)
    import ray

    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    rows = []
    try:
        for label, executor in (
                ("serial, torch's default threads", SerialExecutor(None)),
                ("serial, 1 thread per task", SerialExecutor(cpus_per_task=1)),
                (f"ray, {args.workers} workers, 1 CPU per task",
                 RayExecutor(cpus_per_task=1))):
            with tempfile.TemporaryDirectory() as root:
                rows.append((label, timed_run(budget, executor, Path(root))))
    finally:
        ray.shutdown()
    print(f"budget: {3 * args.seeds} policies x {args.steps:,} agent-steps at N=20, "
          f"{3 * args.seeds + 2} controllers swept at N = 20, 40")
    print("| executor | wall s | vs serial (default threads) |")
    print("|---|---|---|")
    for label, seconds in rows:
        print(f"| {label} | {seconds:.1f} | {rows[0][1] / seconds:.2f}x |")


if __name__ == "__main__":
    main()
