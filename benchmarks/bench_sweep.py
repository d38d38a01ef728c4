"""Evaluation-sweep throughput: agent-steps/s of `evaluate_sweep` for an IPPO actor vs the env.

    python benchmarks/bench_sweep.py [--agents 100] [--episodes 16] [--batch-scenes 16]
                                     [--rounds 3]

The IPPO run is trained here, in a temporary folder, by `sb3_ext.training.train` for a few
steps (its weights are nearly fresh; speed does not depend on them as long as episodes run
to the step limit, which untrained ones do), and loaded back through
`mapf_experiment.controllers.controller_from_spec`, as ``mapf-eval`` loads a run. Per round,
in this order, so that the machine's load affects all alike:

- **env**: the env alone at N robots, random actions (pre-drawn, turned into the action dict
  each step, as a policy's output would be) through the PettingZoo ``step``, episodes reset
  when they end; no ``state()`` (an IPPO sweep never draws the map);
- **sweep**: ``evaluate_sweep(controller, (N,), episodes, batch_scenes=...)`` with the
  controller's default (the actor on one torch thread), everything included: env building,
  the check reset, resets, the float64 actor, the metrics;
- **sweep, torch's threads**: the same with ``torch_threads=None`` (torch's own setting,
  ``torch.get_num_threads()``), which the sweep used before; on a machine whose cores are
  busy it is many times slower.

Agent-steps are the episodes' ``episode_length`` times N. The figures are the median over
rounds; the "actor" column is the share of the sweep's time spent in ``controller.act``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import mapf_env
from mapf_experiment.controllers import TrainedBatchController, controller_from_spec
from mapf_experiment.sweep import evaluate_sweep
from sb3_ext.config import PPOConfig
from sb3_ext.training import train


def tiny_ippo_run(folder: Path) -> Path:
    """A real IPPO run folder (config.json, model.zip) after a few training steps."""
    config = PPOConfig(algo="ippo", n_agents=4, n_envs=1, n_steps=16, total_steps=16,
                       checkpoint_every=0, env_options={"max_cycles": 16})
    return train(config, folder / "ippo", progress_bar=False).parent


def env_speed(n_agents: int, steps: int, seed: int = 0) -> float:
    """Agent-steps/s of the env alone with random actions through the dict API."""
    env = mapf_env.parallel_env(n_agents=n_agents)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(64, n_agents, 2)).astype(np.float32)
    agents = env.possible_agents
    env.reset(seed=seed)
    episode = 0
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminations, truncations, _ = env.step(
            dict(zip(agents, actions[t % 64], strict=True)))
        if terminations[agents[0]] or truncations[agents[0]]:
            episode += 1
            env.reset(seed=seed + episode)
    return steps * n_agents / (time.perf_counter() - start)


def sweep_speed(controller: TrainedBatchController, n_agents: int, episodes: int,
                batch_scenes: int) -> tuple[float, float]:
    """Agent-steps/s of one sweep at N = `n_agents`, and the share of time in act()."""
    act = controller.act
    acting = [0.0]

    def timed_act(*args, **kwargs):
        begin = time.perf_counter()
        try:
            return act(*args, **kwargs)
        finally:
            acting[0] += time.perf_counter() - begin

    controller.act = timed_act
    try:
        start = time.perf_counter()
        rows = evaluate_sweep(controller, (n_agents,), episodes, batch_scenes=batch_scenes)
        seconds = time.perf_counter() - start
    finally:
        del controller.act  # back to the class's method
    agent_steps = sum(row["episode_length"] for row in rows) * n_agents
    return agent_steps / seconds, acting[0] / seconds


def main() -> None:
    """Parse the arguments, train the tiny run, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--batch-scenes", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--env-steps", type=int, default=1000)
    args = parser.parse_args()
    n = args.agents
    with tempfile.TemporaryDirectory() as folder:
        run = tiny_ippo_run(Path(folder))
        controller = controller_from_spec(run)
    default_threads = TrainedBatchController(controller.actor, "ippo", torch_threads=None)
    print(f"N = {n}, {args.episodes} episodes in batches of {args.batch_scenes}, "
          f"{args.rounds} rounds; torch threads: {torch.get_num_threads()}")
    figures: dict[str, list[tuple[float, float]]] = {
        "env (random actions, dict API)": [], "sweep (IPPO, actor on 1 torch thread)": [],
        f"sweep (IPPO, torch's {torch.get_num_threads()} threads)": []}
    rows = list(figures.values())
    for _ in range(args.rounds):
        rows[0].append((env_speed(n, args.env_steps), float("nan")))
        rows[1].append(sweep_speed(controller, n, args.episodes, args.batch_scenes))
        rows[2].append(sweep_speed(default_threads, n, args.episodes, args.batch_scenes))
    env = statistics.median(speed for speed, _ in rows[0])
    print(f"{'':40s} {'agent-steps/s':>14s} {'/ env':>6s} {'actor':>6s}")
    for label, results in figures.items():
        speed = statistics.median(s for s, _ in results)
        share = statistics.median(a for _, a in results)
        actor = "" if np.isnan(share) else f"{share:6.0%}"
        print(f"{label:40s} {speed:14,.0f} {speed / env:6.2f} {actor:>6s}")


if __name__ == "__main__":
    main()
