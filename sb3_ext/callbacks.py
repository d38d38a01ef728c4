"""`MapfMetricsCallback`: the navigation task's episode metrics in SB3's logger (TensorBoard).

SB3 only sees one agent per sub-env, so its own ``rollout/ep_rew_mean`` is a per-agent return.
The task's team metrics (`mapf_env.metrics`: episode success, agent success, collisions per
agent, makespan, sum of costs, return per agent; and `DIAGNOSTIC_METRICS`: the return split into
its reward terms, contacts per agent) arrive in ``info["metrics"]`` at a scene's last step,
in the info of **every** one of its N agents. This callback counts each scene's episode once
(the first of its sub-envs that carries the metrics) and records the means over the episodes
that ended during the rollout as ``mapf/<name>``, plus ``mapf/episodes`` (how many ended), once
per rollout; SB3 writes them at its next log dump.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS


class MapfMetricsCallback(BaseCallback):
    """Record the mean team metrics of the episodes that ended in each rollout.

    Args:
        n_agents: agents per scene (sub-env ``k·n_agents + i`` is agent i of scene k). None
            reads ``n_agents`` from the training env (`sb3_ext.vec_env.MapfVecEnv`, through
            any SB3 wrappers).
        prefix: logger key prefix.
    """

    def __init__(self, n_agents: int | None = None, prefix: str = "mapf", verbose: int = 0
                 ) -> None:
        super().__init__(verbose)
        if n_agents is not None and n_agents < 1:
            raise ValueError(f"n_agents must be >= 1 or None, got {n_agents}")
        self.n_agents = n_agents
        self.prefix = prefix
        self._values: dict[str, list[float]] = defaultdict(list)

    def _on_training_start(self) -> None:
        if self.n_agents is None:
            self.n_agents = int(self.training_env.n_agents)  # SB3 wrappers forward it

    def _on_rollout_start(self) -> None:
        self._values = defaultdict(list)

    def _on_step(self) -> bool:
        seen: set[int] = set()
        for index, info in enumerate(self.locals["infos"]):
            scene = index // self.n_agents
            metrics = info.get("metrics")
            if metrics is None or scene in seen:
                continue
            seen.add(scene)
            for name in (*METRICS, *DIAGNOSTIC_METRICS):
                if name in metrics:
                    self._values[name].append(float(metrics[name]))
        return True

    def _on_rollout_end(self) -> None:
        count = max((len(v) for v in self._values.values()), default=0)
        if count == 0:
            return
        self.logger.record(f"{self.prefix}/episodes", count)
        for name, values in self._values.items():
            self.logger.record(f"{self.prefix}/{name}", float(np.mean(values)))
