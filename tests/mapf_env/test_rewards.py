"""Reward terms on scripted scenes (thesis Table 3.1 weights)."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.metrics import episode_metrics
from tests.mapf_env.scripted import scripted_scene, step_forces


def test_progress_sign_follows_motion_toward_or_away_from_goal() -> None:
    env = scripted_scene([[-0.5, 0.0], [0.5, 0.0]], [[0.5, 0.5], [0.5, -0.5]])
    _, rewards, _, _, infos = step_forces(env, [[1.0, 0.0], [0.0, 1.0]])
    assert infos["agent_0"]["reward_progress"] > 0  # pushed toward its goal
    assert infos["agent_1"]["reward_progress"] < 0  # pushed away from its goal
    assert rewards["agent_0"] == pytest.approx(infos["agent_0"]["reward_progress"])


def test_progress_equals_distance_decrease() -> None:
    env = scripted_scene([[0.0, 0.0]], [[0.5, 0.0]])
    step_forces(env, [[1.0, 0.0]])
    before = 0.5 - env.positions[0, 0]
    _, _, _, _, infos = step_forces(env, [[1.0, 0.0]])
    after = 0.5 - env.positions[0, 0]
    assert infos["agent_0"]["reward_progress"] == pytest.approx(before - after, abs=1e-12)


def test_each_robot_of_a_colliding_pair_gets_minus_one() -> None:
    # surfaces 0.003 apart (< margin 0.005); a third robot far away is not penalised
    env = scripted_scene([[0.0, 0.0], [0.043, 0.0], [0.6, 0.6]],
                         [[-0.5, -0.5], [0.5, -0.5], [-0.6, 0.6]])
    _, _, _, _, infos = step_forces(env, np.zeros((3, 2)))
    assert [infos[a]["reward_collision"] for a in env.possible_agents] == [-1.0, -1.0, 0.0]
    assert infos["agent_0"]["in_collision"] and not infos["agent_2"]["in_collision"]


def test_goal_reward_exactly_once_on_arrival() -> None:
    env = scripted_scene([[0.0, 0.0], [-0.8, -0.8]], [[0.08, 0.0], [0.8, 0.8]], max_cycles=500)
    goal_rewards, on_goal = [], []
    for _ in range(60):
        _, _, _, _, infos = step_forces(env, [[0.3, 0.0], [0.0, 0.0]])
        goal_rewards.append(infos["agent_0"]["reward_goal"])
        on_goal.append(infos["agent_0"]["on_goal"])
    assert goal_rewards.count(10.0) == 1 and set(goal_rewards) == {0.0, 10.0}
    # it was on the goal at the rewarded step, and kept moving (off again) without more reward
    first = goal_rewards.index(10.0)
    assert on_goal[first] and not any(on_goal[:first]) and not on_goal[-1]


def test_team_reward_and_termination_when_all_arrive() -> None:
    env = scripted_scene([[0.0, 0.0], [0.5, 0.5]], [[0.06, 0.0], [0.56, 0.5]])
    for _ in range(100):
        _, _, terms, truncs, infos = step_forces(env, [[0.2, 0.0], [0.2, 0.0]])
        if any(terms.values()):
            break
    assert all(terms.values()) and not any(truncs.values())
    for agent in env.possible_agents:
        assert infos[agent]["reward_team"] == 10.0
        assert infos[agent]["TimeLimit.truncated"] is False
        assert episode_metrics(infos[agent])["episode_success"] == 1.0
    assert env.agents == []


def test_weights_scale_terms() -> None:
    env = scripted_scene([[0.0, 0.0], [0.043, 0.0]], [[0.5, 0.5], [0.5, -0.5]],
                         collision_reward=-3.0, progress_weight=0.0)
    _, rewards, _, _, infos = step_forces(env, np.zeros((2, 2)))
    assert infos["agent_0"]["reward_collision"] == -3.0
    assert infos["agent_0"]["reward_progress"] == 0.0
    assert rewards["agent_0"] == -3.0


def test_shared_progress_gives_every_robot_the_sum_of_all_progress() -> None:
    agents, goals = [[-0.5, 0.0], [0.5, 0.0], [0.0, 0.6]], [[0.5, 0.5], [0.5, -0.5], [0, -0.6]]
    forces = [[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
    own = step_forces(scripted_scene(agents, goals), forces)[4]
    shared = step_forces(scripted_scene(agents, goals, shared_progress=True), forces)[4]
    total = sum(info["reward_progress"] for info in own.values())
    assert len({info["reward_progress"] for info in own.values()}) == 3  # they differ
    for agent, info in shared.items():
        assert info["reward_progress"] == pytest.approx(total, abs=1e-12)
        assert info["reward_collision"] == own[agent]["reward_collision"]  # still per robot
