"""ORCA and the safety filter: time per step, and the tuning of their parameters.

    python benchmarks/bench_orca.py                 # controller time per step, N = 20 and 150
    python benchmarks/bench_orca.py --tune          # the parameter grid on tuning seeds

Timing: for each N, one episode of the env driven by each controller, timing the controller
alone (its ``act``) and the env step beside it, in the same run: privileged ORCA
(`mapf_env.orca.OrcaController`), sensor-only ORCA (`mapf_env.orca.sensed`), the heuristic,
and the heuristic through the safety filter (`mapf_env.safety_filter`).

Tuning: collision-free agent success and agent success of each candidate at N = 20, 60 and
150 on ``open`` over `TUNE_EPISODES` episodes with the sweep's seeding at base seed `TUNE_SEED` = 0
(episode seeds N·10⁶ + i), disjoint from the evaluation seeds (from 10⁹, `mapf_experiment.sweep`)
that every reported number uses, so the defaults were never chosen on the episodes they are
judged on. The chosen rows are the defaults in `mapf_env.orca.config` (privileged:
`PRIVILEGED_ORCA`, sensor-only and filter: `SENSOR_ORCA`).
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import mapf_env
from mapf_env.heuristic import HeuristicController
from mapf_env.orca import OrcaConfig, OrcaController
from mapf_env.orca.sensed import SensorOrcaController
from mapf_env.safety_filter import SafetyFilter

TUNE_SEED = 0
TUNE_EPISODES = 8
TUNE_AGENTS = (20, 60, 150)


def _stack(env, observations) -> np.ndarray:
    return np.stack([observations[a] for a in env.possible_agents])


def time_controllers(n_agents: int, seed: int = 0) -> dict[str, tuple[float, float]]:
    """Per controller: (ms per act, ms per env step) over one episode at `n_agents`."""
    env = mapf_env.parallel_env(n_agents=n_agents)
    config = env.config
    heuristic = HeuristicController(config)
    safety = SafetyFilter(config)
    orca = OrcaController(config)
    sensed = SensorOrcaController(config)
    acts = {
        "orca (privileged)": lambda obs: orca.act_env(env),
        "orca (sensor-only)": sensed.act_batch,
        "heuristic": heuristic.act_batch,
        "heuristic + filter": lambda obs: safety.filter(obs, heuristic.act_batch(obs)),
    }
    results = {}
    for name, act in acts.items():
        observations, _ = env.reset(seed=seed)
        orca.reset(env)
        sensed.reset()
        safety.reset()
        obs = _stack(env, observations)
        acting = stepping = 0.0
        steps = 0
        while env.agents:
            start = time.perf_counter()
            actions = act(obs)
            middle = time.perf_counter()
            obs, *_ = env.step_arrays(actions)
            acting += middle - start
            stepping += time.perf_counter() - middle
            steps += 1
        results[name] = (1000 * acting / steps, 1000 * stepping / steps)
    return results


def tune() -> None:
    """Print the candidates' held-in results (module docstring)."""
    from mapf_experiment.reference_controllers import (
        OrcaBatchController,
        SensorOrcaBatchController,
    )
    from mapf_experiment.sweep import evaluate_sweep

    grids = {
        "privileged": (OrcaBatchController, [
            {"time_horizon": tau, "margin": margin}
            for tau, margin in itertools.product((0.5, 1.0, 2.0), (0.005, 0.01, 0.02))]),
        "sensor-only": (SensorOrcaBatchController, [
            {"time_horizon": tau, "margin": margin, "responsibility": share}
            for tau, margin, share in [
                *((1.0, margin, share) for margin, share in itertools.product(
                    (0.01, 0.03, 0.05, 0.07), (0.5, 1.0))),
                (0.5, 0.05, 1.0), (2.0, 0.05, 1.0)]]),
    }
    for kind, (make, candidates) in grids.items():
        print(f"\n{kind} ORCA, tuning seeds (base {TUNE_SEED}), {TUNE_EPISODES} episodes per N")
        print("| parameters | " + " | ".join(
            f"N={n} cf. agent success | N={n} agent success" for n in TUNE_AGENTS) + " |")
        print("|---|" + "---:|" * (2 * len(TUNE_AGENTS)))
        for options in candidates:
            rows = evaluate_sweep(make(params=OrcaConfig(**options)), TUNE_AGENTS,
                                  TUNE_EPISODES, seed=TUNE_SEED)
            cells = []
            for n in TUNE_AGENTS:
                at_n = [row for row in rows if row["n_agents"] == n]
                cells += [np.mean([r["agent_success_collision_free"] for r in at_n]),
                          np.mean([r["agent_success"] for r in at_n])]
            print(f"| {options} | " + " | ".join(f"{c:.3f}" for c in cells) + " |", flush=True)


def main() -> None:
    """Timing by default, the tuning grid with --tune."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tune", action="store_true", help="run the parameter grid")
    parser.add_argument("--agents", type=int, nargs="+", default=[20, 150])
    args = parser.parse_args()
    if args.tune:
        tune()
        return
    print("| N | controller | ms per act | ms per env step | act / env step |")
    print("|---:|---|---:|---:|---:|")
    for n in args.agents:
        for name, (act, step) in time_controllers(n).items():
            print(f"| {n} | {name} | {act:.3f} | {step:.3f} | {act / step:.2f} |", flush=True)


if __name__ == "__main__":
    main()
