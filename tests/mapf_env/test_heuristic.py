"""The heuristic controller solves the task far better than random actions."""

from __future__ import annotations

import numpy as np

import mapf_env
from mapf_env.heuristic import HeuristicController
from mapf_env.rollout import random_policy, run_episode


def test_heuristic_beats_random_with_20_agents() -> None:
    env = mapf_env.parallel_env(n_agents=20)
    heuristic = HeuristicController(env.config).act_batch
    rand = random_policy(np.random.default_rng(0))
    h = [run_episode(env, heuristic, seed=s) for s in range(3)]
    r = [run_episode(env, rand, seed=s) for s in range(3)]
    h_success = np.mean([m["agent_success"] for m in h])
    r_success = np.mean([m["agent_success"] for m in r])
    assert h_success >= 0.8, h_success
    assert r_success <= 0.2, r_success
    assert np.mean([m["return_per_agent"] for m in h]) > np.mean([m["return_per_agent"]
                                                                   for m in r])


def test_actions_are_bounded_and_batch_matches_dict() -> None:
    env = mapf_env.parallel_env(n_agents=7)
    observations, _ = env.reset(seed=1)
    controller = HeuristicController(env.config)
    actions = controller(observations)
    batch = controller.act_batch(np.stack(list(observations.values())))
    assert set(actions) == set(env.agents)
    assert np.array_equal(np.stack(list(actions.values())), batch)
    assert np.abs(batch).max() <= 1.0 and batch.dtype == np.float32
