"""Episode metrics on scripted step sequences with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.metrics import EpisodeTracker, episode_metrics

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


def _scripted_episode(agents, goals, max_cycles: int) -> dict[str, float]:
    """The end-of-episode metrics of a whole env episode with zero forces.

    The episode runs from a scripted layout; the robots never move (drag only).
    """
    import mapf_env

    env = mapf_env.parallel_env(n_agents=len(agents), max_cycles=max_cycles)
    env.reset(seed=0, options={"agent_positions": agents, "goal_positions": goals})
    while True:
        *_, terminations, truncations, infos = env.step(
            {agent: np.zeros(2) for agent in env.possible_agents})
        if terminations["agent_0"] or truncations["agent_0"]:
            return episode_metrics(infos["agent_0"])


def test_env_episode_everyone_starting_on_goal_ends_at_step_1() -> None:
    metrics = _scripted_episode([[-0.5, 0.0], [0.5, 0.0]], [[-0.5, 0.0], [0.5, 0.0]], 20)
    assert metrics["episode_success"] == 1.0 and metrics["agent_success"] == 1.0
    assert (metrics["makespan"], metrics["sum_of_costs"], metrics["episode_length"]) == (
        1.0, 2.0, 1.0)


def test_env_episode_with_a_robot_that_never_arrives() -> None:
    # robot 0 sits on its goal from the first step; robot 1 never reaches its goal
    metrics = _scripted_episode([[-0.5, 0.0], [0.5, 0.0]], [[-0.5, 0.0], [0.5, 0.6]], 20)
    assert metrics["episode_success"] == 0.0 and metrics["agent_success"] == 0.5
    assert metrics["episode_length"] == 20.0  # truncated at max_cycles
    assert (metrics["makespan"], metrics["sum_of_costs"]) == (20.0, 1.0 + 20.0)


def test_metric_list_names_every_summary_entry() -> None:
    """`mapf_env.metrics.METRICS`, the one list reporters use, is the summary's metrics."""
    from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS, EpisodeTracker

    tracker = EpisodeTracker(2)
    tracker.update(np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    assert set(tracker.summary()) - {"episode_length"} == set(METRICS) | set(DIAGNOSTIC_METRICS)


def test_per_term_returns_add_up_to_the_return() -> None:
    from mapf_env.rewards import RewardTerms

    tracker = EpisodeTracker(2)
    steps = [RewardTerms(np.array([0.1, -0.2]), np.array([-1.0, 0.0]), np.array([0.0, 10.0]),
                         np.array([0.0, 0.0])),
             RewardTerms(np.array([0.3, 0.0]), np.array([-1.0, -1.0]), np.array([10.0, 0.0]),
                         np.array([10.0, 10.0]))]
    for terms in steps:
        tracker.update(terms.total, terms.collision < 0, np.array([T, T]), terms)
    summary = tracker.summary()
    assert summary["return_progress"] == pytest.approx((0.4 - 0.2) / 2)
    assert summary["return_collision"] == pytest.approx(-3.0 / 2)
    assert summary["return_goal"] == pytest.approx(10.0)
    assert summary["return_team"] == pytest.approx(10.0)
    total = sum(summary[f"return_{t}"] for t in ("progress", "collision", "goal", "team"))
    assert total == pytest.approx(summary["return_per_agent"])


def test_env_episode_metrics_split_the_return_into_its_terms() -> None:
    import mapf_env

    env = mapf_env.parallel_env(n_agents=100, max_cycles=40)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    sums = dict.fromkeys(("progress", "collision", "goal", "team"), 0.0)
    while env.agents:
        actions = {agent: rng.uniform(-1, 1, 2) for agent in env.agents}
        infos = env.step(actions)[4]
        for info in infos.values():
            for term in sums:
                sums[term] += info[f"reward_{term}"]
    metrics = episode_metrics(next(iter(infos.values())))
    for term, total in sums.items():
        assert metrics[f"return_{term}"] == pytest.approx(total / 100)
    assert metrics["return_collision"] < 0  # 100 random robots in 40 steps do touch


def test_contacts_count_entries_into_collision() -> None:
    # robot 0: one contact of 3 steps; robot 1: two contacts of 1 step; robot 2: none
    collisions = [[T, T, F], [T, F, F], [T, T, F], [F, F, F]]
    summary = _run([[F, F, F]] * 4, collisions=collisions).summary()
    assert summary["contacts_per_agent"] == pytest.approx(3 / 3)
    assert summary["collisions_per_agent"] == pytest.approx(5 / 3)
