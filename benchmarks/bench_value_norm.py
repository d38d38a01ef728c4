"""Value normalization on or off: what it does to learning, measured side by side.

    python benchmarks/bench_value_norm.py [--algo ippo] [--agents 4] [--steps 50000]
                                          [--seeds 0 1 2] [--episodes 16]

Trains `--algo` with ``PPOConfig(normalize_values=False)`` and ``True`` (SB3's
``VecNormalize(norm_reward=True)``, our stand-in for MAPPO's ValueNorm) for every seed, with
otherwise identical configs (lr 1e-3 as in the learning test), then evaluates each trained
actor on ``--episodes`` unseen episodes at the training N with deterministic actions
(`mapf_experiment.sweep.evaluate_sweep`). Prints per seed and on average: agent success,
episode success, return per agent, and the wall time of training.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mapf_experiment.controllers import controller_from_spec
from mapf_experiment.sweep import evaluate_sweep
from sb3_ext.config import PPOConfig
from sb3_ext.training import train


def measure(algo: str, n_agents: int, steps: int, seed: int, normalize: bool, episodes: int,
            root: Path) -> dict[str, float]:
    """Train one run and evaluate it; its mean metrics and training seconds."""
    config = PPOConfig(algo=algo, n_agents=n_agents, n_envs=4, total_steps=steps,
                       learning_rate=1e-3, seed=seed, checkpoint_every=0,
                       normalize_values=normalize)
    start = time.perf_counter()
    run = train(config, root / f"{algo}_{normalize}_{seed}", progress_bar=False).parent
    seconds = time.perf_counter() - start
    rows = evaluate_sweep(controller_from_spec(str(run)), (n_agents,), episodes)
    return {"seconds": seconds,
            **{key: float(np.mean([row[key] for row in rows]))
               for key in ("agent_success", "episode_success", "return_per_agent")}}


def main(argv: list[str] | None = None) -> None:
    """Train with and without value normalization on every seed and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", default="ippo")
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=16)
    args = parser.parse_args(argv)
    print(f"{args.algo}, N={args.agents}, {args.steps:,} agent-steps, lr 1e-3, "
          f"{args.episodes} evaluation episodes per run\n")
    print("| normalize_values | seed | agent success | episode success | return/agent | "
          "train s |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for normalize in (False, True):
            results = []
            for seed in args.seeds:
                result = measure(args.algo, args.agents, args.steps, seed, normalize,
                                 args.episodes, Path(tmp))
                results.append(result)
                print(f"| {normalize} | {seed} | {result['agent_success']:.3f} | "
                      f"{result['episode_success']:.3f} | {result['return_per_agent']:.2f} | "
                      f"{result['seconds']:.1f} |", flush=True)
            mean = {k: np.mean([r[k] for r in results]) for k in results[0]}
            print(f"| {normalize} | mean | {mean['agent_success']:.3f} | "
                  f"{mean['episode_success']:.3f} | {mean['return_per_agent']:.2f} | "
                  f"{mean['seconds']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
