"""Where a PPO rollout + update goes, per variant: env, SuperSuit, layout, encoder, policy, update.

    python benchmarks/bench_train_split.py [--agents 20] [--envs 8] [--rounds 4]

The companion of ``bench_train.py`` (the same models, from its ``warmed_up_model``:
``PPOConfig`` width, Table 5.1 settings, n_steps 128, one process). Each variant is built once
and warmed up with one rollout + update; then the variants take turns for ``--rounds`` rounds
of one rollout + one update each, with timers around the functions below. The table gives, per
variant, the median over the rounds of the milliseconds spent per rollout + update of ``n_steps
· n_envs · n_agents`` agent-steps:

- **env**: ``mapf_env.NavigationEnv.step`` (physics, LIDAR, rewards, dicts), all scenes;
- **map**: ``NavigationEnv.state`` (drawing the global map; WM-MAPPO only);
- **layout**: ``LayoutWrapper._transform`` without the map (building each agent's vector);
- **encoder**: ``MapToLatent.encode_maps`` (the one batched call per step; WM-MAPPO only);
- **vec rest**: the rest of ``MapfVecEnv.step_wait``: SuperSuit's per-agent dict round trips
  and concatenations (``pettingzoo_env_to_vec_env_v1``, ``concat_vec_envs_v1``);
- **policy**: ``ThesisPolicy.forward`` in the rollout (actor, critic, sampling);
- **SB3 rollout rest**: the rest of ``collect_rollouts`` (buffer, infos, bootstrapping);
- **update**: ``PPO.train`` (5 epochs × 2 minibatches).

Variants: IPPO, MAPPO, WM-MAPPO with the frozen encoder (the ``--encoder`` file, else an
untrained default one: same cost) at the "auto" precision, and WM-MAPPO with `DownsampledMap`,
which is WM-MAPPO's pipeline (map, layout, one call per step) with an almost free encoder.

The timers cost a few percent; ``bench_train.py`` gives the uninstrumented throughput. The
machine's noise shows in the [min, max] of the total.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from collections.abc import Callable
from statistics import median
from typing import Any

from bench_train import N_STEPS, warmed_up_model, world_model_encoder
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from mapf_env.navigation import NavigationEnv
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.observations import LayoutWrapper
from sb3_ext.policies import ThesisPolicy
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import MapfVecEnv
from wm_encoder.export import resolve_precision

TIMED = {  # part name -> (class, method)
    "env": (NavigationEnv, "step"),
    "map": (NavigationEnv, "state"),
    "layout+map": (LayoutWrapper, "_transform"),
    "encoder": (MapToLatent, "encode_maps"),
    "vec step": (MapfVecEnv, "step_wait"),
    "policy": (ThesisPolicy, "forward"),
    "rollout": (OnPolicyAlgorithm, "collect_rollouts"),
    "update": (PPO, "train"),
}
COLUMNS = ("env", "map", "layout", "encoder", "vec rest", "policy", "SB3 rollout rest",
           "update", "total")


class Timers:
    """Wall time accumulated per part while `install`ed (wrapping the TIMED methods)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._originals: list[tuple[type, str, Callable]] = []

    def install(self) -> None:
        """Wrap every TIMED method so that its wall time adds up in `seconds`."""
        for part, (owner, name) in TIMED.items():
            original = getattr(owner, name)
            self._originals.append((owner, name, original))
            setattr(owner, name, self._timed(part, original))

    def uninstall(self) -> None:
        """Put the original methods back."""
        for owner, name, original in reversed(self._originals):
            setattr(owner, name, original)
        self._originals.clear()

    def _timed(self, part: str, original: Callable) -> Callable:
        seconds = self.seconds

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[part] += time.perf_counter() - start

        return timed


def one_round(model: PPO, timers: Timers) -> dict[str, float]:
    """Milliseconds per part of one rollout + update (the COLUMNS)."""
    timers.seconds.clear()
    callback = model._init_callback(CallbackList([]))
    start = time.perf_counter()
    model.collect_rollouts(model.env, callback, model.rollout_buffer, N_STEPS)
    model.train()
    total = time.perf_counter() - start
    s = timers.seconds
    layout = s["layout+map"] - s["map"]
    vec_rest = s["vec step"] - s["env"] - s["map"] - layout - s["encoder"]
    rollout_rest = s["rollout"] - s["vec step"] - s["policy"]
    parts = {"env": s["env"], "map": s["map"], "layout": layout, "encoder": s["encoder"],
             "vec rest": vec_rest, "policy": s["policy"], "SB3 rollout rest": rollout_rest,
             "update": s["update"], "total": total}
    return {name: 1e3 * value for name, value in parts.items()}


def main(argv: list[str] | None = None) -> None:
    """Print the ms per rollout + update of each variant, split by part."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--encoder", default=None, help="frozen-encoder file (wm-mappo)")
    args = parser.parse_args(argv)
    precision = resolve_precision("auto")
    map_to_h = MapToLatent(world_model_encoder(args.encoder), precision=precision)
    models = {"ippo": warmed_up_model("ippo", args.agents, args.envs),
              "mappo": warmed_up_model("mappo", args.agents, args.envs),
              f"wm-mappo ({precision})": warmed_up_model("wm-mappo", args.agents, args.envs,
                                                         map_to_h),
              "wm-mappo (DownsampledMap)": warmed_up_model("wm-mappo", args.agents, args.envs,
                                                           DownsampledMap(cells=4))}
    timers = Timers()
    timers.install()
    try:
        rounds = [{name: one_round(model, timers) for name, model in models.items()}
                  for _ in range(args.rounds)]
    finally:
        timers.uninstall()
    steps = N_STEPS * args.envs * args.agents
    print(f"N={args.agents}, n_envs={args.envs}: ms per rollout + update of {steps:,} "
          f"agent-steps, median of {args.rounds} interleaved rounds (total: [min, max])\n")
    print("| variant | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name in models:
        cells = []
        for column in COLUMNS:
            values = [r[name][column] for r in rounds]
            cell = f"{median(values):,.0f}"
            if column == "total":
                cell += f" [{min(values):,.0f}, {max(values):,.0f}]"
            cells.append(cell)
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
