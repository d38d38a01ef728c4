"""A single-agent Gymnasium view of the navigation task: all robots as one joint agent.

``gymnasium.make("mapf_env/Navigation-v0", n_agents=...)`` controls every robot with one
policy: the observation is the robots' observations concatenated (N * obs_dim), the action is
their forces concatenated (N * 2), the reward is the sum of the robots' rewards. With
``n_agents=1`` this is the classic single-robot navigation task. Termination, truncation and
the episode metrics are those of the underlying ParallelEnv: the info holds its team entries
``metric_<name>`` and ``episode_over`` (0.0 and False until the episode ends;
`mapf_env.metrics.episode_metrics` reads them) and ``"TimeLimit.truncated"``, from reset on.

``env.spec.max_episode_steps`` is the env's own ``max_cycles`` (it truncates there itself, so
``gymnasium.make`` adds no ``TimeLimit``); ``spec`` is None for an env built without the
registry, as for any Gymnasium env.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np

from mapf_env.metrics import EPISODE_OVER, INFO_KEYS
from mapf_env.navigation import NavigationEnv

_TEAM_KEYS = (EPISODE_OVER, *INFO_KEYS.values(), "TimeLimit.truncated")


class NavigationGymEnv(gymnasium.Env):
    """Joint-action Gymnasium wrapper around `NavigationEnv`."""

    metadata = NavigationEnv.metadata
    _spec: gymnasium.envs.registration.EnvSpec | None = None

    @property
    def spec(self) -> gymnasium.envs.registration.EnvSpec | None:
        """The registry's spec (``gymnasium.make`` sets it), ``max_episode_steps=max_cycles``."""
        if self._spec is None:
            return None
        return dataclasses.replace(self._spec,
                                   max_episode_steps=self.parallel.config.max_cycles)

    @spec.setter
    def spec(self, value: gymnasium.envs.registration.EnvSpec | None) -> None:
        self._spec = value

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        self.parallel = NavigationEnv(render_mode=render_mode, **options)
        self.render_mode = render_mode
        agents = self.parallel.possible_agents
        single = self.parallel.observation_space(agents[0])
        n = len(agents)
        self.observation_space = gymnasium.spaces.Box(
            np.tile(single.low, n), np.tile(single.high, n), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2 * n,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Reset the underlying env; ``seed`` seeds it."""
        super().reset(seed=seed)
        observations, infos = self.parallel.reset(seed=seed, options=options)
        return self._joint(observations), self._team_info(infos)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Split the joint action into per-robot forces and step all robots."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got "
                             f"{action.shape}")
        agents = self.parallel.possible_agents
        actions = dict(zip(agents, action.reshape(len(agents), 2), strict=True))
        observations, rewards, terminations, truncations, infos = self.parallel.step(actions)
        return (self._joint(observations), float(sum(rewards.values())),
                bool(terminations[agents[0]]), bool(truncations[agents[0]]),
                self._team_info(infos))

    def render(self) -> np.ndarray | None:
        """The ParallelEnv's frame."""
        return self.parallel.render()

    def _team_info(self, infos: dict[str, dict]) -> dict:
        """The joint agent's info: the team metric entries and the truncation flag.

        Empty at a reset with ``reset_infos=False`` (its infos are empty).
        """
        first = infos[self.parallel.possible_agents[0]]
        return {key: first[key] for key in _TEAM_KEYS if key in first}

    def _joint(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([observations[a] for a in self.parallel.possible_agents])
