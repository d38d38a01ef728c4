"""Training throughput of IPPO, MAPPO, WM-MAPPO and WM-local side by side (agent-steps/s).

    python benchmarks/bench_train.py [--agents 20] [--envs 8] [--threads 0] [--rollouts 2]
                                     [--rounds 3] [--encoder encoder.pt]

PPO(ThesisPolicy) with the training defaults (``PPOConfig`` through
``sb3_ext.builder.ppo_kwargs``: width 128 for IPPO/MAPPO, i.e. the hidden width of WM-MAPPO's
2·dim(h) layers; the Table 5.1 settings n_epochs 5, 2 minibatches, γ 0.9, λ 0.9, clip 0.2,
entropy 1e-4; value clipping 0.2; ``n_steps`` 128;
`sb3_ext.normalizing_ppo.GatherRolloutBuffer`), in one process (``num_cpus=0``). Each variant
first runs one rollout + update as warm-up, then ``--rollouts`` timed rollouts + updates;
agent-steps/s = timed agent steps / wall time, so it includes the env, the policy forward in the
rollout, the encoder (WM-MAPPO) and the PPO
updates. Variants: "ippo", "mappo", "wm-mappo" with the world-model encoder (the file given by
``--encoder``, else an untrained ``FrozenEncoder`` of the default ``ModelConfig``: same cost,
meaningless h) at the precision training uses by default (``encoder_precision="auto"``:
bfloat16 where the CPU runs it natively) and, for comparison, in float32, and "wm-mappo" with
`DownsampledMap`; "wm-local" (env option ``observe_position``; f = the encoder's enc3 map,
128 channels, sampled at each robot, from the same one encoder call per step) with the frozen
encoder at "auto" precision and with `DownsampledMap` (4 × 4 h, 8 × 8 spatial cells).
"ippo (avoidance preset)" is IPPO with the env options of the ``avoidance`` preset
(`sb3_ext.presets`: a contact ends the attempt, unit observations, near-miss cost;
`VARIANT_OPTIONS`): what the new objective costs; "ippo (avoidance-imitation preset)" adds that
preset's inputs (the previous scan, the own velocity). Its warm start, which runs once before
PPO, is not timed here: a run's warm_start.json records its seconds. ``--threads 0`` keeps
torch's default thread count. The variants run one after another in ``--rounds`` interleaved
rounds, and the table gives the median and range over the rounds of agent-steps/s, of the ratio
to IPPO *of the same round* (so a slow spell of a shared machine moves both), and of the share
of the time spent collecting rollouts (the rest is PPO's update).
"""

from __future__ import annotations

import argparse
import time
from statistics import median
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from sb3_ext.algos import uses_world_model
from sb3_ext.builder import build_ppo
from sb3_ext.config import PPOConfig, preset_config
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env
from wm_encoder.export import resolve_precision

VARIANT_OPTIONS = {"ippo (avoidance preset)": preset_config("avoidance").env_options,
                   "ippo (avoidance-imitation preset)":
                       preset_config("avoidance-imitation").env_options}
"""Env options of the variants that are IPPO on another objective (their cost vs plain IPPO)."""

N_STEPS = PPOConfig().n_steps  # the training default (one 128-step episode)
WIDTH = PPOConfig().width  # the training default (capacity matched: 2·dim(h))


class _RolloutClock(BaseCallback):
    """Wall time spent collecting rollouts (the rest of learn() is PPO's update)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollout_s = 0.0
        self._start = 0.0

    def _on_rollout_start(self) -> None:
        self._start = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.rollout_s += time.perf_counter() - self._start

    def _on_step(self) -> bool:
        return True


def world_model_encoder(path: str | None) -> Any:
    """The trained encoder file, or an untrained default FrozenEncoder (same cost)."""
    from wm_encoder.config import ModelConfig
    from wm_encoder.export import FrozenEncoder, load_encoder
    from wm_encoder.model import MapEncoder

    return load_encoder(path) if path else FrozenEncoder(MapEncoder(ModelConfig()))


def warmed_up_model(algo: str, n_agents: int, n_envs: int, encoder: Any = None,
                    env_options: dict[str, Any] | None = None) -> PPO:
    """NormalizingPPO(ThesisPolicy) as training builds it, after one warm-up rollout + update.

    It has the `ppo_kwargs` of the default `PPOConfig` and the training width, on a fresh vec env
    of `n_envs` scenes.
    """
    map_to_h = None if encoder is None else MapToLatent.of(encoder)
    # Table 5.1 and our defaults; the encoder here is in memory, not a file
    config = PPOConfig(algo=algo, n_agents=n_agents, n_envs=n_envs,
                       encoder_path="(in memory)" if uses_world_model(algo) else None,
                       env_options=env_options or {})
    venv = make_mapf_vec_env(algo, n_agents, n_envs, encoder=map_to_h, seed=0,
                             env_options=config.env_options)  # wm-local: observe_position
    model = build_ppo(config, venv, venv)  # seed 0 and device "cpu": the config's defaults
    model.learn(total_timesteps=config.rollout_size)
    return model


def measure(algo: str, n_agents: int, n_envs: int, rollouts: int,
            encoder: Any = None, env_options: dict[str, Any] | None = None) -> dict[str, float]:
    """agent-steps/s of `rollouts` PPO rollouts + updates after one warm-up."""
    model = warmed_up_model(algo, n_agents, n_envs, encoder, env_options)
    per_rollout = N_STEPS * model.env.num_envs
    clock = _RolloutClock()
    start = time.perf_counter()
    model.learn(total_timesteps=rollouts * per_rollout, reset_num_timesteps=False,
                callback=clock)
    seconds = time.perf_counter() - start
    model.env.close()
    return {"agent_steps_s": rollouts * per_rollout / seconds,
            "rollout_share": clock.rollout_s / seconds}


def main(argv: list[str] | None = None) -> None:
    """Print each variant's training throughput per thread count and n_envs, vs IPPO."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--envs", type=int, nargs="+", default=[8])
    parser.add_argument("--threads", type=int, nargs="+", default=[0],
                        help="torch threads; 0 = torch's default")
    parser.add_argument("--rollouts", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3,
                        help="interleaved rounds of all variants (figures are medians)")
    parser.add_argument("--encoder", default=None,
                        help="frozen-encoder file (wm-mappo, wm-local)")
    parser.add_argument("--only", nargs="+", default=None, metavar="ALGO",
                        help="measure only these algos (IPPO always runs: the ratios need it)")
    args = parser.parse_args(argv)
    default_threads = th.get_num_threads()
    encoder = world_model_encoder(args.encoder)
    precision = resolve_precision("auto")
    variants = [("ippo", None), *((name, None) for name in VARIANT_OPTIONS), ("mappo", None),
                (f"wm-mappo (FrozenEncoder, {precision} = auto)",
                 MapToLatent(encoder, precision=precision))]
    if precision != "float32":
        variants.append(("wm-mappo (FrozenEncoder, float32)",
                         MapToLatent(encoder, precision="float32")))
    variants.append(("wm-mappo (DownsampledMap)", DownsampledMap(cells=4)))
    variants.append((f"wm-local (FrozenEncoder, {precision} = auto)",
                     MapToLatent(encoder, precision=precision)))
    variants.append(("wm-local (DownsampledMap)", DownsampledMap(cells=4, spatial_cells=8)))
    if args.only:
        variants = [v for v in variants if v[0].split()[0] in ("ippo", *args.only)]
    print(f"N={args.agents}, n_steps={N_STEPS}, {args.rollouts} timed rollouts+updates per "
          f"measurement, {args.rounds} interleaved rounds, Table 5.1 PPO settings, torch "
          f"default threads={default_threads}. Figures: median over rounds [min, max]; the "
          "ratio is taken to IPPO of the same round.\n")
    print("| variant | n_envs | torch threads | agent-steps/s | vs IPPO | rollout share |")
    print("|---|---|---|---|---|---|")
    for threads in args.threads:
        th.set_num_threads(threads or default_threads)
        for n_envs in args.envs:
            rounds = [{name: measure(name.split()[0], args.agents, n_envs, args.rollouts,
                                     map_to_h, VARIANT_OPTIONS.get(name))
                       for name, map_to_h in variants} for _ in range(args.rounds)]
            for name, _ in variants:
                speeds = [r[name]["agent_steps_s"] for r in rounds]
                ratios = [r[name]["agent_steps_s"] / r["ippo"]["agent_steps_s"]
                          for r in rounds]
                shares = [r[name]["rollout_share"] for r in rounds]
                print(f"| {name} | {n_envs} | {threads or default_threads} | "
                      f"{median(speeds):,.0f} [{min(speeds):,.0f}, {max(speeds):,.0f}] | "
                      f"{median(ratios):.2f} [{min(ratios):.2f}, {max(ratios):.2f}] | "
                      f"{median(shares):.0%} |", flush=True)
    th.set_num_threads(default_threads)


if __name__ == "__main__":
    main()
