"""Throughput of the SB3 VecEnv (sb3_ext.vec_env) per observation layout.

    python benchmarks/bench_vec_env.py [--agents 20] [--envs 1 4] [--steps 500]
                                       [--encoder encoder.pt]

One process (``num_cpus=0``), random actions (pre-drawn (num_envs, 2) arrays, as a policy's
output would be), SuperSuit's auto-reset included. Rows: the bare PettingZoo env (reference,
no SuperSuit), "ippo", "mappo", and "wm-mappo" with two encoders: `DownsampledMap` (4x4 cells)
and the world-model encoder (the trained file given by ``--encoder``, or else an untrained
``FrozenEncoder`` of the default ``ModelConfig``: same cost, meaningless h). env-steps/s
counts scene steps, agent-steps/s counts robot steps (env-steps/s x N).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

import mapf_env
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env


def measure_vec_env(algo: str, n_agents: int, n_envs: int, steps: int,
                    encoder: Any = None) -> dict[str, float]:
    """Scene steps/s and agent steps/s of `steps` vec-env steps after a short warm-up."""
    venv = make_mapf_vec_env(algo, n_agents, n_envs, encoder=encoder, seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, venv.num_envs, 2)).astype(
        np.float32)
    venv.reset()
    for action in actions[:10]:
        venv.step(action)
    start = time.perf_counter()
    for action in actions:
        venv.step(action)
    seconds = time.perf_counter() - start
    dim = venv.observation_space.shape[0]
    venv.close()
    env_steps = steps * n_envs / seconds
    return {"obs_dim": dim, "env_steps": env_steps, "agent_steps": env_steps * n_agents,
            "ms_per_vec_step": 1e3 * seconds / steps}


def measure_raw_env(n_agents: int, steps: int) -> dict[str, float]:
    """The same figures for the bare ParallelEnv (dict actions, no state()), after a warm-up."""
    env = mapf_env.parallel_env(n_agents=n_agents)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_agents, 2)).astype(np.float32)
    env.reset(seed=0)
    for action in actions[:10]:
        env.step(dict(zip(env.possible_agents, action, strict=True)))
    start = time.perf_counter()
    for action in actions:
        env.step(dict(zip(env.possible_agents, action, strict=True)))
        if not env.agents:
            env.reset()
    seconds = time.perf_counter() - start
    env_steps = steps / seconds
    return {"obs_dim": env.observation_space("agent_0").shape[0], "env_steps": env_steps,
            "agent_steps": env_steps * n_agents, "ms_per_vec_step": 1e3 * seconds / steps}


def world_model_encoder(path: str | None) -> tuple[Any, str]:
    """The trained encoder at `path`, or an untrained default one; and its label."""
    from wm_encoder.export import FrozenEncoder, load_encoder

    if path:
        return load_encoder(path), "FrozenEncoder (trained)"
    from wm_encoder.config import ModelConfig
    from wm_encoder.model import MapEncoder

    return FrozenEncoder(MapEncoder(ModelConfig())), "FrozenEncoder (untrained)"


def main(argv: list[str] | None = None) -> None:
    """Print the vec env's throughput per algo, encoder and n_envs, next to the raw env's."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--steps", type=int, default=500, help="vec-env steps per row")
    parser.add_argument("--encoder", default=None, help="a wm_encoder encoder file")
    args = parser.parse_args(argv)

    wm, wm_label = world_model_encoder(args.encoder)
    rows = [("raw PettingZoo env", "-", 1, measure_raw_env(args.agents, args.steps))]
    for n_envs in args.envs:
        for algo, encoder, label in [("ippo", None, "-"), ("mappo", None, "-"),
                                       ("wm-mappo", DownsampledMap(4), "DownsampledMap(4)"),
                                       ("wm-mappo", wm, wm_label)]:
            result = measure_vec_env(algo, args.agents, n_envs, args.steps, encoder)
            rows.append((algo, label, n_envs, result))

    print(f"N = {args.agents} agents, {args.steps} vec-env steps per row, one process\n")
    header = (f"{'algo':<19} {'encoder':<26} {'n_envs':>6} {'obs dim':>7} "
              f"{'ms/vec step':>11} {'env-steps/s':>11} {'agent-steps/s':>13}")
    print(header)
    print("-" * len(header))
    for algo, label, n_envs, r in rows:
        print(f"{algo:<19} {label:<26} {n_envs:>6} {r['obs_dim']:>7} "
              f"{r['ms_per_vec_step']:>11.2f} {r['env_steps']:>11.0f} {r['agent_steps']:>13.0f}")


if __name__ == "__main__":
    main()
