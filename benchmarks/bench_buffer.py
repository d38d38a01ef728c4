"""Minibatch sampling of PPO's update: SB3's RolloutBuffer vs our `GatherRolloutBuffer`.

    python benchmarks/bench_buffer.py [--rounds 7]

One update's sampling as training does it (``PPOConfig`` defaults: n_steps 128, 8 scenes of 20
agents = 20,480 rows, 5 epochs × 2 minibatches of 10,240) for the per-agent observation sizes
of the three layouts: IPPO 14, WM-MAPPO 14 + 64 = 78, MAPPO 14 + 20·14 = 294. The buffers are
filled once and flattened by a first ``get``; each figure is the median over ``--rounds``
interleaved rounds of the milliseconds to draw all 10 minibatches (tensors on the CPU), and
the ratio is taken within each round.
"""

from __future__ import annotations

import argparse
import time
from statistics import median

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer

from sb3_ext.config import PPOConfig
from sb3_ext.normalizing_ppo import GatherRolloutBuffer

LAYOUT_SIZES = {"ippo": 14, "wm-mappo": 78, "mappo": 294}


def filled(cls: type[RolloutBuffer], obs_size: int, config: PPOConfig) -> RolloutBuffer:
    """A full buffer of random rollout data, already flattened for sampling."""
    rng = np.random.default_rng(0)
    n_envs = sum(config.scene_agents)  # sub-envs: n_envs · n_agents, or a mix's total
    buffer = cls(config.n_steps, spaces.Box(-np.inf, np.inf, (obs_size,), np.float32),
                 spaces.Box(-1.0, 1.0, (2,), np.float32), device="cpu",
                 gamma=config.gamma, gae_lambda=config.gae_lambda, n_envs=n_envs)
    for _ in range(config.n_steps):
        buffer.add(rng.random((n_envs, obs_size), np.float32),
                   rng.random((n_envs, 2), np.float32), rng.random(n_envs, np.float32),
                   np.zeros(n_envs, bool), th.zeros(n_envs), th.zeros(n_envs))
    buffer.compute_returns_and_advantage(th.zeros(n_envs), np.zeros(n_envs, bool))
    next(buffer.get(config.batch_size))  # flattens once, as the first epoch does
    return buffer


def sampling_ms(buffer: RolloutBuffer, config: PPOConfig) -> float:
    """Milliseconds to draw every minibatch of one update."""
    start = time.perf_counter()
    for _ in range(config.n_epochs):
        for batch in buffer.get(config.batch_size):
            del batch
    return 1e3 * (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    """Time both buffers' minibatch sampling for every layout and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args(argv)
    config = PPOConfig()
    print(f"{config.rollout_size:,} rows, {config.n_epochs} epochs x {config.n_minibatches} "
          f"minibatches of {config.batch_size:,}; ms per update, median of {args.rounds} "
          "rounds\n")
    print("| layout | obs size | SB3 RolloutBuffer | GatherRolloutBuffer | ratio |")
    print("|---|---|---|---|---|")
    for layout, size in LAYOUT_SIZES.items():
        buffers = [filled(cls, size, config) for cls in (RolloutBuffer, GatherRolloutBuffer)]
        rounds = [[sampling_ms(buffer, config) for buffer in buffers]
                  for _ in range(args.rounds)]
        sb3, ours = (median(r[i] for r in rounds) for i in range(2))
        ratio = median(r[1] / r[0] for r in rounds)
        print(f"| {layout} | {size} | {sb3:.1f} | {ours:.1f} | {ratio:.2f} |", flush=True)


if __name__ == "__main__":
    main()
