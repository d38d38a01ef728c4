"""contact_response="respawn": a contact ends a robot's attempt, the scene goes on (issue 23)."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.neighbors import radius_pairs
from mapf_env.spawn import clear_of_obstacles

CROWD = {"n_agents": 12, "half_size": 0.4}
"""Many robots in a tiny square: random pushes make contacts within a few steps."""


def _env(**options):
    return mapf_env.parallel_env(**{**CROWD, "contact_response": "respawn", **options})


def _step_until_respawn(env, rng: np.random.Generator, limit: int = 120):
    """Random full-force steps until a step ends some attempt; (before, after, step output)."""
    for _ in range(limit):
        before = (env.positions, env.goals.copy())
        actions = {agent: rng.choice([-1.0, 1.0], 2) for agent in env.agents}
        output = env.step(actions)
        if env.attempts_ended.any() and env.agents:
            return before, output
    raise AssertionError("no contact in the crowd")


def test_a_contact_ends_the_attempt_and_respawns_both_robots_of_the_pair() -> None:
    env = _env(lidar_history=3, reset_infos=True)
    env.reset(seed=3)
    (positions, goals), (obs, _, terms, truncs, infos) = _step_until_respawn(
        env, np.random.default_rng(0))
    ended = env.attempts_ended
    assert ended.sum() >= 2 and len(env.agents) == env.config.n_agents  # N constant
    cfg = env.config
    for index in range(cfg.n_agents):
        agent, info = f"agent_{index}", infos[f"agent_{index}"]
        assert terms[agent] == bool(ended[index]) and not truncs[agent]
        assert info["in_collision"] == bool(ended[index])  # each of a pair is in collision
        if ended[index]:
            assert info["reward_collision"] == cfg.collision_reward + cfg.contact_end_reward
            assert not info["on_goal"] and not info["TimeLimit.truncated"]
        else:
            assert info["reward_collision"] == 0.0
            np.testing.assert_array_equal(env.goals[index], goals[index])  # others unaffected
    moved = np.flatnonzero(ended)
    assert np.all(np.linalg.norm(env.positions[moved] - positions[moved], axis=1) > 0)
    assert np.all(env.velocities[moved] == 0.0)
    assert np.all(np.linalg.norm(env.goals[moved] - goals[moved], axis=1) > 0)
    # the observation returned is the first of the new attempt: what a reset would show there
    fresh = np.stack([obs[f"agent_{i}"] for i in moved])
    r = cfg.n_lidar_rays
    np.testing.assert_allclose(fresh[:, :2], env.goals[moved] - env.positions[moved],
                               rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(fresh[:, 2:2 + r], fresh[:, 2 + r:2 + 2 * r])  # history
    np.testing.assert_array_equal(fresh[:, 2:2 + r], fresh[:, 2 + 2 * r:])  # restarted
    # the episode goes on; the metrics count the respawn
    env.step({agent: np.zeros(2) for agent in env.agents})
    assert env.agents and env.episode_summary()["respawns_per_agent"] >= 2 / cfg.n_agents


def test_same_seed_same_trajectory() -> None:
    def play() -> tuple[list[np.ndarray], int]:
        env = _env()
        env.reset(seed=5)
        rng, frames, respawns = np.random.default_rng(1), [], 0
        while env.agents:
            env.step({agent: rng.uniform(-1, 1, 2) for agent in env.agents})
            frames.append(np.concatenate([env.positions, env.goals]))
            respawns += int(env.attempts_ended.sum())
        return frames, respawns

    (first, respawns), (second, _) = play(), play()
    assert respawns > 0
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("family", ["open", "obstacles", "bottleneck", "rooms"])
def test_respawned_starts_are_clear_of_every_robot_and_obstacle(family: str) -> None:
    options = CROWD if family == "open" else {"n_agents": 40, "scenario": family}
    env = mapf_env.parallel_env(**{**options, "contact_response": "respawn"})
    env.reset(seed=2)
    cfg, rng, checked = env.config, np.random.default_rng(0), 0
    discs, boxes = env.obstacles
    while env.agents and checked < 4:
        goals_before = env.goals.copy()
        env.step({agent: rng.choice([-1.0, 1.0], 2) for agent in env.agents})
        moved = np.flatnonzero(env.attempts_ended)
        if not (len(moved) and env.agents):
            continue
        checked += 1
        starts, positions = env.positions[moved], env.positions
        others = np.setdiff1d(np.arange(cfg.n_agents), moved)
        separation = cfg.min_spawn_separation
        near, _ = radius_pairs(starts, np.concatenate([positions[others], env.goals[others]]),
                               separation)
        assert len(near) == 0
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=2)[np.triu_indices(
            len(moved), 1)]
        assert np.all(gaps >= separation)
        clearance = cfg.agent_radius + cfg.collision_margin
        assert clear_of_obstacles(starts, clearance, discs, boxes).all()
        assert clear_of_obstacles(env.goals[moved], clearance, discs, boxes).all()
        assert np.all(np.abs(starts) <= cfg.spawn_half_size)
        assert not np.any(np.all(env.goals[moved] == goals_before[moved], axis=1))
        if family == "bottleneck":  # starts stay on the start side, goals on the other
            layout = env._episode_layout
            start_box, goal_box = layout.start_region, layout.goal_region
            # (x0, y0, x1, y1) boxes on either side of the wall
            assert goal_box is not None and (start_box[2] < goal_box[0]
                                             or goal_box[2] < start_box[0])
            assert np.all((starts >= start_box[:2]) & (starts <= start_box[2:]))
            goals = env.goals[moved]
            assert np.all((goals >= goal_box[:2]) & (goals <= goal_box[2:]))
    assert checked, f"no respawn in {family}"


def test_geodesic_progress_restarts_with_the_new_goal() -> None:
    env = mapf_env.parallel_env(n_agents=40, scenario="rooms", contact_response="respawn",
                                progress_metric="geodesic", reset_infos=True)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    while env.agents:
        env.step({agent: rng.choice([-1.0, 1.0], 2) for agent in env.agents})
        moved = np.flatnonzero(env.attempts_ended)
        if len(moved) and env.agents:
            break
    assert len(moved), "no respawn"
    *_, infos = env.step({agent: np.zeros(2) for agent in env.agents})
    # at rest one step after the respawn, the progress of a moved robot is tiny, not the jump
    # between its old and its new goal
    for index in moved.tolist():
        assert abs(infos[f"agent_{index}"]["reward_progress"]) < 0.05


def test_default_is_unchanged_and_ends_nothing() -> None:
    plain, explicit = (mapf_env.parallel_env(**CROWD, **extra)
                       for extra in ({}, {"contact_response": "none"}))
    for env in (plain, explicit):
        env.reset(seed=3)
    rng = np.random.default_rng(0)
    contacts = 0
    while plain.agents:
        actions = {agent: rng.choice([-1.0, 1.0], 2) for agent in plain.agents}
        _, rewards, terms, _, infos = plain.step(actions)
        _, rewards_2, terms_2, _, _ = explicit.step(actions)
        assert rewards == rewards_2 and terms == terms_2
        np.testing.assert_array_equal(plain.positions, explicit.positions)
        contacts += sum(info["in_collision"] for info in infos.values())
        assert not any(terms.values()) or all(terms.values())
        assert not plain.attempts_ended.any()
    assert contacts > 0 and plain.episode_summary()["respawns_per_agent"] == 0.0


def test_bad_input_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match=r"contact_response='freeze' is not allowed; choose "
                                         r"one of \['none', 'respawn'\]"):
        mapf_env.parallel_env(contact_response="freeze")
    with pytest.raises(ValueError, match=r"contact_end_reward=1.0 is out of range; allowed "
                                         r"\(-inf, 0.0\]"):
        mapf_env.parallel_env(contact_end_reward=1.0)
    env = _env()
    layout = np.column_stack([np.linspace(-0.3, 0.3, 12), np.zeros(12)])
    with pytest.raises(ValueError, match=r"scripted layout.*contact_response='respawn'"):
        env.reset(seed=0, options={"agent_positions": layout, "goal_positions": layout})
    with pytest.raises(RuntimeError, match="reset"):  # refused before any work: no episode
        env.step({})


def test_the_aec_view_refuses_respawn() -> None:
    with pytest.raises(ValueError, match=r"contact_response='respawn' is a training mode.*"
                                         r"AEC env \(mapf_env\.env\) needs"):
        mapf_env.env(n_agents=4, contact_response="respawn")
    mapf_env.env(n_agents=4, contact_response="none").reset(seed=0)  # the default still works
