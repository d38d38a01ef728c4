"""What the hard-contact rule does: heuristic and random agents with on_collision none vs stop.

    python benchmarks/bench_hard_contacts.py [--agents 20 100] [--episodes 8]

Plays the same evaluation episodes (`mapf_experiment.sweep.evaluate_sweep`, default world
[-1, 1]^2, 128 steps) with ``on_collision="none"`` (elastic contacts, today's default) and
``"stop"`` (robots in collision end the step at rest, `mapf_env.config.NavigationConfig`),
and prints the episode means of the success metrics, the collision-aware ones and the
makespan, so that the cost the rule puts on pushing through can be read off.
"""

from __future__ import annotations

import argparse
import time

from mapf_experiment.controllers import HeuristicBatchController, RandomBatchController
from mapf_experiment.stats import summarize
from mapf_experiment.sweep import evaluate_sweep

SHOWN = ("agent_success", "agent_success_collision_free", "episode_success",
         "episode_success_collision_free", "collision_rate", "collisions_per_agent",
         "makespan")


def main() -> None:
    """Print one line per (controller, rule, N)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[20, 100])
    parser.add_argument("--episodes", type=int, default=8)
    args = parser.parse_args()
    print(f"{'controller':<10} {'rule':<5} {'N':>4} " + " ".join(f"{m:>16.16}" for m in SHOWN))
    for rule in ("none", "stop"):
        options = {"on_collision": rule}
        for controller in (HeuristicBatchController(options), RandomBatchController()):
            start = time.perf_counter()
            rows = evaluate_sweep(controller, args.agents, args.episodes, env_options=options)
            for summary in summarize(rows, metrics=SHOWN):
                print(f"{summary['controller']:<10} {rule:<5} {summary['n_agents']:>4} "
                      + " ".join(f"{summary[m]:>16.3f}" for m in SHOWN), flush=True)
            print(f"  ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
