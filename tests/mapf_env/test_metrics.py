"""Episode metrics on scripted step sequences with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.metrics import EpisodeTracker

F, T = False, True


def _run(on_goal_steps, collisions=None, rewards=None) -> EpisodeTracker:
    tracker = EpisodeTracker(len(on_goal_steps[0]))
    for t, on in enumerate(on_goal_steps):
        n = len(on)
        tracker.update(np.ones(n) if rewards is None else np.asarray(rewards[t], float),
                       np.zeros(n, bool) if collisions is None else np.array(collisions[t]),
                       np.array(on))
    return tracker


def test_costs_makespan_and_sum_of_costs() -> None:
    # agent 0 arrives at step 2 and stays; agent 1 arrives at 1, leaves, comes back at 4;
    # agent 2 arrives at 3 and leaves (not finished: cost = episode length 5)
    tracker = _run([[F, T, F], [T, F, F], [T, F, T], [T, T, F], [T, T, F]])
    assert tracker.costs().tolist() == [2, 4, 5]
    summary = tracker.summary()
    assert summary["makespan"] == 5 and summary["sum_of_costs"] == 11
    assert summary["agent_success"] == 1.0  # all three reached their goal at some point
    assert summary["episode_success"] == 0.0  # never all at once


def test_episode_success_when_all_on_goal_at_once() -> None:
    summary = _run([[F, F], [T, F], [T, T]]).summary()
    assert summary["episode_success"] == 1.0
    assert summary["makespan"] == 3 and summary["sum_of_costs"] == 5


def test_collisions_and_returns_per_agent() -> None:
    tracker = _run([[F, F], [F, F], [F, F]], collisions=[[T, T], [T, F], [F, F]],
                   rewards=[[1, 2], [3, 4], [-1, 0]])
    summary = tracker.summary()
    assert summary["collisions_per_agent"] == pytest.approx(1.5)
    assert summary["return_per_agent"] == pytest.approx(4.5)
    assert summary["agent_success"] == 0.0
    agents = tracker.agent_summaries()
    assert agents[0] == {"return": 3.0, "reached_goal": False, "cost": 3.0,
                         "collision_steps": 2}
