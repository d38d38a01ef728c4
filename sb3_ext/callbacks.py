"""`MapfMetricsCallback`: the navigation task's episode metrics in SB3's logger (TensorBoard).

SB3 only sees one agent per sub-env, so its own ``rollout/ep_rew_mean`` is a per-agent return.
The task's team metrics (`mapf_env.metrics.METRICS`: episode and agent success, each also
collision-free, collisions per agent, collision rate, makespan, sum of costs, return per agent;
and `DIAGNOSTIC_METRICS`: the return split into its reward terms, contacts per agent) arrive in
the info of **every** one of a scene's N agents at its last step (``metric_<name>``, read by
`mapf_env.metrics.episode_metrics`). This callback counts each scene's episode once (the first
of its sub-envs that carries them) and records the means over the episodes that ended during
the rollout as ``mapf/<name>``, plus ``mapf/episodes`` (how many ended), once per rollout; SB3
writes them at its next log dump.

In a mixed crowd (scenes of different N, `sb3_ext.vec_env`) sub-envs map to scenes through the
vec env's ``scene_of_env``, and each count N also gets its own means as ``mapf/n<N>/<name>``
(and ``mapf/n<N>/episodes``), e.g. ``mapf/n40/agent_success``, besides the overall means over
all episodes.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS, episode_metrics


class MapfMetricsCallback(BaseCallback):
    """Record the mean team metrics of the episodes that ended in each rollout.

    Args:
        n_agents: agents per scene (sub-env ``k·n_agents + i`` is agent i of scene k). None
            reads the scenes from the training env (`sb3_ext.vec_env.MapfVecEnv`, through any
            SB3 wrappers): its ``scene_sizes``, a mixed crowd included.
        prefix: logger key prefix.
        scene_sizes: agents of each scene, in sub-env order (instead of `n_agents`).
    """

    def __init__(self, n_agents: int | None = None, prefix: str = "mapf", verbose: int = 0,
                 *, scene_sizes: Sequence[int] | None = None) -> None:
        super().__init__(verbose)
        if n_agents is not None and n_agents < 1:
            raise ValueError(f"n_agents must be >= 1 or None, got {n_agents}")
        if n_agents is not None and scene_sizes is not None:
            raise ValueError("give n_agents or scene_sizes, not both")
        if scene_sizes is not None and (not scene_sizes or min(scene_sizes) < 1):
            raise ValueError(f"scene_sizes must be a non-empty list of ints >= 1, got "
                             f"{scene_sizes!r}")
        self.n_agents = n_agents
        self.scene_sizes = None if scene_sizes is None else tuple(int(n) for n in scene_sizes)
        self.prefix = prefix
        self._scene_of_env = np.zeros(0, dtype=int)
        self._values: dict[str, list[float]] = defaultdict(list)
        self._per_count: dict[int, dict[str, list[float]]] = {}

    def _on_training_start(self) -> None:
        num_envs = self.training_env.num_envs
        if self.scene_sizes is None:
            if self.n_agents is None:  # SB3 wrappers forward the attribute
                self.scene_sizes = tuple(int(n) for n in self.training_env.scene_sizes)
            else:
                self.scene_sizes = (self.n_agents,) * (num_envs // self.n_agents)
        if sum(self.scene_sizes) != num_envs:
            raise ValueError(f"scenes of {self.scene_sizes} agents do not make up the "
                             f"training env's {num_envs} sub-envs")
        self._scene_of_env = np.repeat(np.arange(len(self.scene_sizes)), self.scene_sizes)

    def _on_rollout_start(self) -> None:
        self._values = defaultdict(list)
        mixed = len(set(self.scene_sizes or ())) > 1
        self._per_count = {n: defaultdict(list) for n in self.scene_sizes} if mixed else {}

    def _on_step(self) -> bool:
        seen: set[int] = set()
        for index, info in enumerate(self.locals["infos"]):
            metrics = episode_metrics(info)
            scene = int(self._scene_of_env[index])
            if metrics is None or scene in seen:
                continue
            seen.add(scene)
            per_count = self._per_count.get(self.scene_sizes[scene])
            for name in (*METRICS, *DIAGNOSTIC_METRICS):
                if name in metrics:
                    self._values[name].append(float(metrics[name]))
                    if per_count is not None:
                        per_count[name].append(float(metrics[name]))
        return True

    def _on_rollout_end(self) -> None:
        self._record(f"{self.prefix}/", self._values)
        for n, values in self._per_count.items():
            self._record(f"{self.prefix}/n{n}/", values)

    def _record(self, prefix: str, values: dict[str, list[float]]) -> None:
        """``<prefix>episodes`` and ``<prefix><name>`` means, if any episode ended."""
        count = max((len(v) for v in values.values()), default=0)
        if count == 0:
            return
        self.logger.record(f"{prefix}episodes", count)
        for name, items in values.items():
            self.logger.record(f"{prefix}{name}", float(np.mean(items)))
