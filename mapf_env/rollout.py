"""Run whole episodes of a ParallelEnv with a batch policy and collect the end-of-episode metrics.

A batch policy maps the (N, obs_dim) observation array to (N, 2) actions, which is how the
heuristic controller, random actions and a trained SB3 actor all act on every robot at once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mapf_env.metrics import episode_metrics
from mapf_env.navigation import NavigationEnv

BatchPolicy = Callable[[np.ndarray], np.ndarray]


def random_policy(rng: np.random.Generator) -> BatchPolicy:
    """Uniform random forces in [-1, 1]^2 for every robot, drawn from `rng`."""
    return lambda observations: rng.uniform(-1.0, 1.0, size=(len(observations), 2))


def run_episode(env: NavigationEnv, policy: BatchPolicy, seed: int,
                frames: list[np.ndarray] | None = None) -> dict[str, float]:
    """Play one episode from ``reset(seed)`` to its end; return the team metrics.

    With a `frames` list, ``env.render()`` is appended after reset and after every step.
    """
    observations, _ = env.reset(seed=seed)
    agents = env.possible_agents
    if frames is not None:
        frames.append(env.render())
    while True:
        actions = policy(np.stack([observations[a] for a in agents]))
        step = env.step(dict(zip(agents, actions, strict=True)))
        observations, _, terminations, truncations, infos = step
        if frames is not None:
            frames.append(env.render())
        if terminations[agents[0]] or truncations[agents[0]]:
            return episode_metrics(infos[agents[0]])
