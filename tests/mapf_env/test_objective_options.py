"""Objective options of issue 23: near-miss shaping, a LIDAR history, geodesic progress.

Each is off by default (today's trajectories; `test_determinism` holds them), refused with
a message naming it when out of range, and does what it says on scripted scenes.
"""

from __future__ import annotations

import heapq

import numpy as np
import pytest

import mapf_env
from mapf_env.free_space import FreeSpace
from mapf_env.geodesic import GoalDistances
from mapf_env.metrics import episode_metrics
from tests.mapf_env.scripted import scripted_scene, step_forces


@pytest.mark.parametrize(("options", "match"), [
    ({"near_miss_penalty": -0.1}, r"near_miss_penalty=-0.1 is out of range; allowed \[0.0, inf\)"),
    ({"near_miss_penalty": "big"}, "near_miss_penalty must be a number"),
    ({"near_miss_distance": 0.0}, r"near_miss_distance=0.0 is out of range; allowed \(0.0, inf\)"),
    ({"near_miss_distance": 0.2}, r"near_miss_distance=0.2 is out of range; allowed "
                                  r"\(0, lidar_range=0.1\]"),
    ({"near_miss_penalty": 0.1, "lidar_range": 0.03},
     r"near_miss_distance=0.04 \(None: 2 \* agent_radius\) is out of range"),
    ({"lidar_history": 0}, r"lidar_history=0 is out of range; allowed \[1, 16\]"),
    ({"lidar_history": 2.0}, "lidar_history must be an int"),
    ({"progress_metric": "manhattan"}, r"progress_metric='manhattan' is not allowed; choose "
                                       r"one of \['euclidean', 'geodesic'\]"),
])
def test_bad_values_are_refused_naming_the_option(options, match) -> None:
    with pytest.raises(ValueError, match=match):
        mapf_env.parallel_env(n_agents=2, **options)


# --- near misses ---------------------------------------------------------------------------

def test_a_near_miss_costs_the_penalty_and_is_its_own_term() -> None:
    # agent 0 and 1 with a surface gap of 0.01 (readings 0.03 < 2 r = 0.04); agent 2 alone
    agents, goals = [[0.0, 0.0], [0.05, 0.0], [0.5, 0.5]], [[0.0, 0.5], [0.05, 0.5], [0.5, -0.5]]
    env = scripted_scene(agents, goals, near_miss_penalty=0.25)
    _, rewards, _, _, infos = step_forces(env, np.zeros((3, 2)))
    assert [infos[a]["reward_near_miss"] for a in env.possible_agents] == [-0.25, -0.25, 0.0]
    for agent, info in infos.items():
        terms = ("progress", "collision", "goal", "team", "near_miss")
        assert rewards[agent] == pytest.approx(sum(info[f"reward_{t}"] for t in terms))
    plain = scripted_scene(agents, goals)  # default: no such term, the same rewards otherwise
    _, plain_rewards, _, _, plain_infos = step_forces(plain, np.zeros((3, 2)))
    assert all(info["reward_near_miss"] == 0.0 for info in plain_infos.values())
    assert plain_rewards["agent_0"] == pytest.approx(rewards["agent_0"] + 0.25)
    assert plain_rewards["agent_2"] == rewards["agent_2"]


def test_near_miss_distance_sets_the_reading_and_walls_count() -> None:
    agents, goals = [[0.0, 0.0], [0.05, 0.0], [0.95, 0.0]], [[0.0, 0.5], [0.05, 0.5], [0.5, 0.5]]
    tight = scripted_scene(agents, goals, near_miss_penalty=1.0, near_miss_distance=0.025)
    _, _, _, _, infos = step_forces(tight, np.zeros((3, 2)))
    assert [infos[a]["reward_near_miss"] for a in tight.possible_agents] == [0.0, 0.0, 0.0]
    wide = scripted_scene(agents, goals, near_miss_penalty=1.0, near_miss_distance=0.06)
    _, _, _, _, infos = step_forces(wide, np.zeros((3, 2)))  # the wall is 0.05 from agent 2
    assert [infos[a]["reward_near_miss"] for a in wide.possible_agents] == [-1.0, -1.0, -1.0]


def test_near_miss_returns_reach_the_episode_metrics() -> None:
    env = scripted_scene([[0.0, 0.0], [0.05, 0.0]], [[0.0, 0.5], [0.05, 0.5]],
                         near_miss_penalty=0.5, max_cycles=3)
    for _ in range(3):
        _, _, _, _, infos = step_forces(env, np.zeros((2, 2)))
    assert episode_metrics(infos["agent_0"])["return_near_miss"] == pytest.approx(-1.5)


# --- LIDAR history -------------------------------------------------------------------------

def _rollout(steps: int, **options) -> list[np.ndarray]:
    env = mapf_env.parallel_env(n_agents=6, lidar_noise_std=0.01, **options)
    observations, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    record = [np.stack(list(observations.values()))]
    for _ in range(steps):
        observations = step_forces(env, rng.uniform(-1, 1, (6, 2)))[0]
        record.append(np.stack(list(observations.values())))
    return record


def test_lidar_history_stacks_the_last_scans_newest_first_copy_padded() -> None:
    rays, k = 12, 3
    options = {"observe_velocity": True, "observe_position": True}
    single = _rollout(5, **options)
    stacked = _rollout(5, lidar_history=k, **options)
    env = mapf_env.parallel_env(n_agents=6, lidar_history=k, **options)
    assert env.observation_space("agent_0").shape == (2 + k * rays + 4,)
    assert env.config.obs_dim == 2 + k * rays + 4
    for t, (one, many) in enumerate(zip(single, stacked, strict=True)):
        assert many.shape == (6, 2 + k * rays + 4)
        assert np.array_equal(many[:, :2 + rays], one[:, :2 + rays])  # goal, current scan
        assert np.array_equal(many[:, -4:], one[:, -4:])  # velocity, position: still last
        for back in range(1, k):  # scan t - back, or the first scan before the episode had it
            scan = many[:, 2 + back * rays:2 + (back + 1) * rays]
            assert np.array_equal(scan, single[max(t - back, 0)][:, 2:2 + rays])
        assert all(env.observation_space("agent_0").contains(row) for row in many)
    assert not np.array_equal(stacked[3][:, 2:14], stacked[3][:, 14:26])  # it moved


# --- geodesic progress ---------------------------------------------------------------------

def _plain_dijkstra(free: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """Path lengths (cells) from every cell to `goal`: 8-connected, no corner cutting."""
    g = free.shape[0]
    best = np.full(free.shape, np.inf)
    best[goal] = 0.0
    queue = [(0.0, goal)]
    while queue:
        length, (r, c) = heapq.heappop(queue)
        if length > best[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= nr < g and 0 <= nc < g) or not free[nr, nc]:
                    continue
                if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                    continue
                step = length + (2 ** 0.5 if dr and dc else 1.0)
                if step < best[nr, nc]:
                    best[nr, nc] = step
                    heapq.heappush(queue, (step, (nr, nc)))
    return best


WALL = (-0.3, -0.02, 0.15, 0.02)
"""A wall across a small world (half_size 0.3) with one door on the right, x in (0.15, 0.3)."""


def test_geodesic_distance_matches_a_brute_force_search() -> None:
    free = FreeSpace(half_size=0.3, agent_radius=0.02, walls=True, disc_obstacles=np.zeros((0, 3)),
                     box_obstacles=np.array([WALL]))
    g, cell = free.cells, free.cell
    goal_cell = (4, 6)  # above the wall
    centre = np.array([-0.3 + (goal_cell[1] + 0.5) * cell, 0.3 - (goal_cell[0] + 0.5) * cell])
    distances = GoalDistances(free, centre[None])
    expected = _plain_dijkstra(free.free, goal_cell) * cell
    assert np.array_equal(np.isfinite(distances.fields[0]), np.isfinite(expected))
    finite = np.isfinite(expected)
    assert np.allclose(distances.fields[0][finite], expected[finite], atol=1e-12)
    below = np.array([-0.1, -0.1])  # straight up is blocked: the path goes round by the door
    assert distances.path_distance(below[None])[0] > np.linalg.norm(centre - below) + 0.2
    rows, cols = np.nonzero(free.free)  # at free cells' centres path_distance is the field
    points = np.stack([-0.3 + (cols + 0.5) * cell, 0.3 - (rows + 0.5) * cell], axis=1)
    along = GoalDistances(free, np.repeat(centre[None], len(points), axis=0)).path_distance(points)
    assert np.allclose(along, expected[rows, cols], atol=1e-12)
    assert g == 30


def test_geodesic_progress_follows_the_path_not_the_straight_line() -> None:
    # the robot is below the wall, its goal above on the left; the door is on the right:
    # driving left brings it nearer in a straight line and farther along the free space
    agents, goals = [[0.05, -0.1]], [[-0.15, 0.15]]
    options = {"half_size": 0.3, "box_obstacles": [WALL]}
    straight = scripted_scene(agents, goals, **options)
    geodesic = scripted_scene(agents, goals, progress_metric="geodesic", **options)
    free = FreeSpace(half_size=0.3, agent_radius=0.02, walls=True, disc_obstacles=np.zeros((0, 3)),
                     box_obstacles=np.array([WALL]))
    path = GoalDistances(free, np.array(goals))
    before = path.path_distance(geodesic.positions)[0]
    _, _, _, _, infos_straight = step_forces(straight, [[-1.0, 0.0]])
    _, _, _, _, infos_geodesic = step_forces(geodesic, [[-1.0, 0.0]])
    assert np.array_equal(straight.positions, geodesic.positions)  # the same motion
    assert infos_straight["agent_0"]["reward_progress"] > 0
    assert infos_geodesic["agent_0"]["reward_progress"] < 0
    after = path.path_distance(geodesic.positions)[0]
    assert infos_geodesic["agent_0"]["reward_progress"] == pytest.approx(before - after,
                                                                         abs=1e-12)


def test_geodesic_progress_without_obstacles_is_the_straight_line() -> None:
    agents, goals = [[0.0, 0.0], [0.3, 0.3]], [[0.5, 0.0], [-0.5, 0.3]]
    plain = scripted_scene(agents, goals)
    geodesic = scripted_scene(agents, goals, progress_metric="geodesic")
    for _ in range(3):
        a = step_forces(plain, [[1.0, 0.2], [-1.0, 0.0]])[1]
        b = step_forces(geodesic, [[1.0, 0.2], [-1.0, 0.0]])[1]
        assert a == b
