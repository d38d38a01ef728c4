"""Throughput of a mixed-crowd vec env against a single-N one with as many robots per step.

    python benchmarks/bench_mixed_crowd.py [--rounds 5] [--steps 300] [--encoder encoder.pt]

Mixed: `sb3_ext.vec_env.make_mapf_vec_env` with ``n_agents=(10, 20, 40)`` and 6 scenes (10, 20, 40,
10, 20, 40: 140 robots per step). Single-N: 7 scenes of 20 (140 robots). Both in one process
(``num_cpus=0``), random actions pre-drawn, SuperSuit's auto-reset included, for "ippo" and for
"wm-mappo" with the world-model encoder (the trained file given by ``--encoder``, or else an
untrained ``FrozenEncoder`` of the default ``ModelConfig``: same cost, meaningless h; one call
per step for all scenes), and "wm-mappo" with `DownsampledMap` (its pipeline at a negligible
encoder cost). Each measurement steps the vec envs in alternating chunks of 20 steps, so that
the machine's drift hits all of them alike; the table gives each row's median agent-steps/s and
the median over rounds of the mixed / single-N ratio of the same round and algo.

The per-robot cost of a scene depends on its N (denser scenes: more LIDAR hits and contacts;
smaller ones: the per-scene overhead shared by fewer robots), so the same measurement is also
made for one vec env per count (``--counts-alone``): the mix's expected time per step is then
the sum of those, scaled to its scenes, which tells the mix's own overhead apart from the cost
of its scenes.
"""

from __future__ import annotations

import argparse
import time
from statistics import median
from typing import Any

import numpy as np
from bench_vec_env import world_model_encoder

from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env

MIX = (10, 20, 40)
MIX_SCENES = 6
SINGLE, SINGLE_SCENES = 20, 7


def seconds_per_step(builds: dict[str, tuple[Any, int]], algo: str, steps: int,
                     encoder: Any = None, chunk: int = 20) -> dict[str, tuple[float, int]]:
    """{name: (seconds per vec-env step, robots per step)} of the vec envs of `builds`.

    `builds` maps a name to make_mapf_vec_env's (n_agents, n_envs). All vec envs are built and
    warmed up (10 steps) first, then stepped in alternating chunks of `chunk` steps until each
    made `steps`, so that a change in the machine's load hits all of them alike.
    """
    venvs = {name: make_mapf_vec_env(algo, n_agents, n_envs, encoder=encoder, seed=0)
             for name, (n_agents, n_envs) in builds.items()}
    rng = np.random.default_rng(0)
    actions = {name: rng.uniform(-1, 1, (steps + 10, venv.num_envs, 2)).astype(np.float32)
               for name, venv in venvs.items()}
    seconds = dict.fromkeys(venvs, 0.0)
    for name, venv in venvs.items():
        venv.reset()
        for action in actions[name][:10]:
            venv.step(action)
    for first in range(10, steps + 10, chunk):
        for name, venv in venvs.items():
            start = time.perf_counter()
            for action in actions[name][first:first + chunk]:
                venv.step(action)
            seconds[name] += time.perf_counter() - start
    out = {name: (seconds[name] / steps, venv.num_envs) for name, venv in venvs.items()}
    for venv in venvs.values():
        venv.close()
    return out


def main(argv: list[str] | None = None) -> None:
    """Print agent-steps/s of the mixed and the single-N vec env and their ratio per algo."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=300, help="vec-env steps per measurement")
    parser.add_argument("--encoder", default=None, help="a wm_encoder encoder file")
    parser.add_argument("--counts-alone", action="store_true",
                        help="also time one vec env per count (2 scenes of it each)")
    args = parser.parse_args(argv)

    wm, wm_label = world_model_encoder(args.encoder)
    algos = {"ippo": None, "wm-mappo": wm, "wm-mappo (DownsampledMap)": DownsampledMap()}
    rows: dict[tuple[str, str], list[float]] = {}  # (algo, row) -> agent-steps/s per round
    ratios: dict[str, list[float]] = {algo: [] for algo in algos}
    expected: dict[str, list[float]] = {algo: [] for algo in algos}
    builds = {"single": (SINGLE, SINGLE_SCENES), "mixed": (MIX, MIX_SCENES)}
    if args.counts_alone:  # 2 scenes of each count: the mix's 6 scenes, apart
        builds |= {f"n{n}": (n, MIX_SCENES // len(MIX)) for n in MIX}
    for _ in range(args.rounds):
        for algo, encoder in algos.items():
            timed = seconds_per_step(builds, algo.split()[0], args.steps, encoder)
            (single, single_robots), (mixed, mixed_robots) = timed["single"], timed["mixed"]
            rows.setdefault((algo, "single"), []).append(single_robots / single)
            rows.setdefault((algo, "mixed"), []).append(mixed_robots / mixed)
            ratios[algo].append(single / mixed)  # same robots per step
            if args.counts_alone:
                expected[algo].append(sum(timed[f"n{n}"][0] for n in MIX) / mixed)

    print(f"{args.rounds} interleaved rounds, {args.steps} vec-env steps per measurement, one "
          f"process; wm-mappo encoder: {wm_label}\n")
    header = f"{'algo':<26} {'vec env':<34} {'agent-steps/s (median)':>23} {'mixed / single':>15}"
    print(header)
    print("-" * len(header))
    for algo in algos:
        single = rows[algo, "single"]
        mixed = rows[algo, "mixed"]
        print(f"{algo:<26} {f'single-N: {SINGLE} x {SINGLE_SCENES} scenes':<34} "
              f"{median(single):>23,.0f}")
        print(f"{algo:<26} {f'mixed: {MIX} x {MIX_SCENES} scenes':<34} {median(mixed):>23,.0f} "
              f"{median(ratios[algo]):>15.2f}  "
              f"[{min(ratios[algo]):.2f}, {max(ratios[algo]):.2f}]")
        if expected[algo]:
            print(f"{algo:<26} {'  mixed vs its counts apart':<34} {'':>23} "
                  f"{median(expected[algo]):>15.2f}  (time of the counts' vec envs / mix's)")


if __name__ == "__main__":
    main()
