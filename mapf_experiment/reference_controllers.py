"""The classical references of a sweep: ORCA (privileged and sensor-only) and the safety filter.

Batch forms (`mapf_experiment.batch_controller.Controller`) of `mapf_env.orca` and
`mapf_env.safety_filter`, one controller instance per scene of a batch (each keeps its own
episode state: a layout's free-space guide, the previous LIDAR scan):

- `OrcaBatchController`, "orca (privileged)": reads every robot's true position and velocity
  and the layout, so it sets ``needs_envs``: the sweep then passes the scenes' envs to `act`
  (``envs=``), which no policy gets. The ceiling of a reactive controller.
- `SensorOrcaBatchController`, "orca (sensor-only)": acts on the observations alone (goal
  vector and LIDAR, this step and the last), exactly what a policy sees.
- `FilteredBatchController`, "<name> + filter": any controller with its actions passed
  through the safety filter, which reads the same observations.

Each reads its env's configuration (LIDAR layout, physics) in ``check_env``, before any
episode; a controller that needs a LIDAR refuses an env without one there.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.orca import OrcaConfig, OrcaController
from mapf_env.orca.sensed import SensorOrcaController
from mapf_env.safety_filter import SafetyFilter
from mapf_experiment.batch_controller import Actions, Controller, check_batch, checked_name

if TYPE_CHECKING:
    from mapf_env.navigation import NavigationEnv

PRIVILEGED_NAME = "orca (privileged)"
SENSOR_NAME = "orca (sensor-only)"
FILTER_SUFFIX = " + filter"


class _PerScene:
    """What the three share: a config read in `check_env`, one instance per scene."""

    needs_maps = False
    needs_envs = False

    def __init__(self, name: str, params: OrcaConfig | None) -> None:
        self.name = checked_name(name)
        if params is not None and not isinstance(params, OrcaConfig):
            raise ValueError(f"params must be an OrcaConfig, got {type(params).__name__}")
        self.params = params
        self._config: NavigationConfig | None = None
        self._scenes: list[Any] = []

    def check_env(self, env: NavigationEnv) -> None:
        """Keep the env's configuration (every N of a sweep differs in n_agents only)."""
        self._config = env.config

    def _require_config(self) -> NavigationConfig:
        if self._config is None:
            raise RuntimeError(f"controller {self.name!r}: call check_env(env) before start()")
        return self._config


class OrcaBatchController(_PerScene):
    """Privileged ORCA (`mapf_env.orca.OrcaController`) on B scenes; reads their envs."""

    needs_envs = True

    def __init__(self, name: str = PRIVILEGED_NAME, params: OrcaConfig | None = None) -> None:
        super().__init__(name, params)
        self._fresh: list[bool] = []

    def check_env(self, env: NavigationEnv) -> None:
        """Keep the config; ValueError if the parameters do not fit it."""
        OrcaController(env.config, self.params)  # validates the parameters against the env
        super().check_env(env)

    def start(self, episode_seeds: Sequence[int]) -> None:
        """One controller per scene; each reads its layout at the first `act`."""
        config = self._require_config()
        self._scenes = [OrcaController(config, self.params) for _ in episode_seeds]
        self._fresh = [True] * len(episode_seeds)

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None,
            envs: Sequence[NavigationEnv | None] | None = None) -> Actions:
        """(N, 2) float32 ORCA forces for every playing scene, from its env's true state."""
        check_batch(self.name, observations, len(self._scenes))
        if envs is None or len(envs) != len(self._scenes):
            raise ValueError(f"controller {self.name!r} reads the true state: act() needs "
                             f"envs=, one env per scene of the batch ({len(self._scenes)})")
        actions: Actions = []
        for k, (obs, env, orca) in enumerate(zip(observations, envs, self._scenes,
                                                 strict=True)):
            if obs is None or env is None:
                actions.append(None)
                continue
            if self._fresh[k]:
                orca.reset(env)
                self._fresh[k] = False
            actions.append(orca.act_env(env))
        return actions


class SensorOrcaBatchController(_PerScene):
    """Sensor-only ORCA (`mapf_env.orca.sensed.SensorOrcaController`) on B scenes."""

    def __init__(self, name: str = SENSOR_NAME, params: OrcaConfig | None = None) -> None:
        super().__init__(name, params)

    def start(self, episode_seeds: Sequence[int]) -> None:
        """One controller per scene, every robot at rest."""
        config = self._require_config()
        self._scenes = [SensorOrcaController(config, self.params)
                        for _ in episode_seeds]

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None
            ) -> Actions:
        """(N, 2) float32 ORCA forces for every playing scene, from its observations."""
        check_batch(self.name, observations, len(self._scenes))
        return [None if obs is None else orca.act_batch(obs)
                for obs, orca in zip(observations, self._scenes, strict=True)]


class FilteredBatchController(_PerScene):
    """Any controller's actions through the safety filter (`mapf_env.safety_filter`).

    Args:
        inner: the controller whose actions are filtered.
        name: default ``"<inner.name> + filter"``.
        params: the filter's ORCA parameters (default `mapf_env.orca.config.SENSOR_ORCA`).

    `run_config` and `resumed_steps` are the inner controller's, so a sweep checks a trained
    actor's seeds and observation options as for the raw actor.
    """

    def __init__(self, inner: Controller, name: str | None = None,
                 params: OrcaConfig | None = None) -> None:
        super().__init__(name or f"{inner.name}{FILTER_SUFFIX}", params)
        self.inner = inner
        self.needs_maps = inner.needs_maps
        self.needs_envs = getattr(inner, "needs_envs", False)
        self.run_config = getattr(inner, "run_config", None)
        self.resumed_steps = getattr(inner, "resumed_steps", ())

    def check_env(self, env: NavigationEnv) -> None:
        """The inner controller's checks; keep the env's config for the filters."""
        self.inner.check_env(env)
        super().check_env(env)

    def start(self, episode_seeds: Sequence[int]) -> None:
        """A new batch for the inner controller; one fresh filter per scene."""
        self.inner.start(episode_seeds)
        config = self._require_config()
        self._scenes = [SafetyFilter(config, self.params) for _ in episode_seeds]

    def act(self, observations: Sequence[np.ndarray | None], maps: np.ndarray | None = None,
            envs: Sequence[NavigationEnv | None] | None = None) -> Actions:
        """The inner controller's actions, filtered scene by scene."""
        check_batch(self.name, observations, len(self._scenes))
        raw = (self.inner.act(observations, maps, envs=envs) if self.needs_envs
               else self.inner.act(observations, maps))
        return [None if obs is None or actions is None else safety.filter(obs, actions)
                for obs, actions, safety in zip(observations, raw, self._scenes, strict=True)]
