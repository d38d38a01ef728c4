"""Scripted scenes for the reward and objective tests: given starts and goals, given forces."""

from __future__ import annotations

import numpy as np

import mapf_env


def scripted_scene(agents, goals, **options):
    """A parallel env reset to the starts `agents` and the goals `goals` (seed 0)."""
    env = mapf_env.parallel_env(n_agents=len(agents), **options)
    env.reset(seed=0, options={"agent_positions": agents, "goal_positions": goals})
    return env


def step_forces(env, forces):
    """``env.step`` with row i of `forces` as agent i's action."""
    forces = np.asarray(forces, dtype=np.float64)
    return env.step(dict(zip(env.possible_agents, forces, strict=True)))
