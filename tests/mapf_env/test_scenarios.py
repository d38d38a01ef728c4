"""Scenario families: PettingZoo API and determinism per family, reachability, capacity, errors."""

from __future__ import annotations

import re

import gymnasium
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import mapf_env
from mapf_env.config import NavigationConfig
from mapf_env.free_space import FreeSpace
from mapf_env.scenarios import SCENARIOS, max_agents


def obstacle_distance(xs: np.ndarray, ys: np.ndarray, disc_obstacles: np.ndarray,
                      box_obstacles: np.ndarray) -> np.ndarray:
    """Reference distance from each point (xs, ys broadcast) to the nearest obstacle surface.

    0 inside an obstacle, inf where there is none; independent of `mapf_env.free_space`.
    """
    shape = np.broadcast_shapes(np.shape(xs), np.shape(ys))
    nearest = np.full(shape, np.inf)
    discs = np.asarray(disc_obstacles, np.float64).reshape(-1, 3)
    if len(discs):
        cx, cy, r = (discs[:, k].reshape(-1, *([1] * len(shape))) for k in range(3))
        surface = np.hypot(xs - cx, ys - cy) - r
        nearest = np.minimum(nearest, np.maximum(surface, 0.0).min(axis=0))
    boxes = np.asarray(box_obstacles, np.float64).reshape(-1, 4)
    if len(boxes):
        x0, y0, x1, y1 = (boxes[:, k].reshape(-1, *([1] * len(shape))) for k in range(4))
        dx = np.maximum(np.maximum(x0 - xs, xs - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - ys, ys - y1), 0.0)
        nearest = np.minimum(nearest, np.hypot(dx, dy).min(axis=0))
    return nearest


FAMILIES = sorted(SCENARIOS)
GENERATED = [name for name in FAMILIES if SCENARIOS[name].generated]
NO_DISCS = np.empty((0, 3))


@pytest.mark.parametrize("family", FAMILIES)
def test_family_passes_the_pettingzoo_api_tests(family: str) -> None:
    parallel_api_test(mapf_env.parallel_env(scenario=family, n_agents=5, max_cycles=30),
                      num_cycles=40)
    api_test(mapf_env.env(scenario=family, n_agents=4, max_cycles=20), num_cycles=25)
    parallel_seed_test(lambda: mapf_env.parallel_env(scenario=family, n_agents=4,
                                                     max_cycles=20), num_cycles=20)


def _trajectory(family: str, seed: int, steps: int = 40) -> list[np.ndarray]:
    env = mapf_env.parallel_env(scenario=family, n_agents=10, max_cycles=500,
                                lidar_noise_std=0.01)
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(99)
    record = [env.state(), np.stack(list(observations.values()))]
    for _ in range(steps):
        observations, rewards, *_ = env.step(
            {a: rng.uniform(-1, 1, 2) for a in env.agents})
        record += [np.stack(list(observations.values())), np.array(list(rewards.values())),
                   env.state()]
    return record


@pytest.mark.parametrize("family", FAMILIES)
def test_family_is_deterministic_and_seeds_differ(family: str) -> None:
    first = _trajectory(family, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(first, _trajectory(family, 3), strict=True))
    other = _trajectory(family, seed=4, steps=0)
    assert not np.array_equal(first[0], other[0])


def test_default_is_the_open_family_whatever_the_family_options() -> None:
    """Family options must not touch the open map (its spawn is the one before families)."""
    env_default = mapf_env.parallel_env(n_agents=8)
    with pytest.warns(UserWarning, match="scenario 'open' ignores the option"):
        env_open = mapf_env.parallel_env(n_agents=8, scenario="open", obstacle_fraction=0.35,
                                         n_doors=3, door_width=0.3)
    for env in (env_default, env_open):
        env.reset(seed=11)
    for _ in range(30):
        actions = {a: np.array([0.7, -0.4]) for a in env_default.agents}
        a, b = env_default.step(actions)[0], env_open.step(actions)[0]
        assert all(np.array_equal(a[k], b[k]) for k in a)
    assert np.array_equal(env_default.state(), env_open.state())


@pytest.mark.parametrize("family", GENERATED)
def test_layout_is_redrawn_every_episode_and_drawn_into_state(family: str) -> None:
    env = mapf_env.parallel_env(scenario=family, n_agents=10)
    env.reset(seed=0)
    boxes, first_map = env.unwrapped._boxes.copy(), env.state()
    env.reset()
    assert not (boxes.shape == env.unwrapped._boxes.shape
                and np.allclose(boxes, env.unwrapped._boxes))
    assert not np.array_equal(first_map[..., 2], env.state()[..., 2])
    # a pixel whose centre is inside an obstacle by 1/4 px is mostly covered (>= 3/4 of it
    # along an edge, 0.05-wide walls included); robots keep clear of obstacles
    discs, boxes = env.unwrapped._discs, env.unwrapped._boxes
    centres = (np.arange(64) + 0.5) / 32 - 1.0
    depth = -_signed_distance(centres[None, :], centres[::-1, None], discs, boxes)
    inside = depth > 0.25 / 32
    assert inside.any() and (env.state()[..., 2][inside] >= 128).all()
    clear = obstacle_distance(env.unwrapped.positions[:, :1], env.unwrapped.positions[:, 1:],
                              discs, boxes)
    assert (clear >= env.unwrapped.config.agent_radius).all()


def _signed_distance(xs, ys, discs, boxes) -> np.ndarray:
    """Negative inside obstacles: the depth below the nearest surface (for the map test)."""
    depth = np.zeros(np.broadcast_shapes(xs.shape, ys.shape))
    for cx, cy, r in discs:
        depth = np.maximum(depth, r - np.hypot(xs - cx, ys - cy))
    for x0, y0, x1, y1 in boxes:
        depth = np.maximum(depth, np.minimum(np.minimum(xs - x0, x1 - xs),
                                             np.minimum(ys - y0, y1 - ys)))
    return np.where(depth > 0, -depth, obstacle_distance(xs, ys, discs, boxes))


@pytest.mark.parametrize("family", GENERATED)
def test_render_draws_the_layout(family: str) -> None:
    env = mapf_env.parallel_env(scenario=family, n_agents=4, render_mode="rgb_array",
                                render_resolution=512)
    env.reset(seed=1)
    frame = env.render()
    boxes = env.unwrapped._boxes
    cols = ((boxes[:, 0] + boxes[:, 2]) / 2 + 1.0) * 256
    rows = (1.0 - (boxes[:, 1] + boxes[:, 3]) / 2) * 256
    grey = (frame[rows.astype(int), cols.astype(int)] == 150).all(axis=1)  # frame._OBSTACLE
    assert grey.mean() >= 0.8  # a goal's ring or a robot may be drawn over a thin wall


@pytest.mark.parametrize("family", GENERATED)
def test_every_goal_is_reachable_on_generated_layouts(family: str) -> None:
    env = mapf_env.parallel_env(scenario=family, n_agents=30)
    cfg = env.unwrapped.config
    for seed in range(12):
        env.reset(seed=seed)
        free = FreeSpace(half_size=cfg.half_size, agent_radius=cfg.agent_radius,
                         walls=cfg.walls, disc_obstacles=env.unwrapped._discs,
                         box_obstacles=env.unwrapped._boxes)
        assert free.connected(env.unwrapped.positions, env.unwrapped.goals).all(), seed


def test_bottleneck_robots_must_cross_the_wall() -> None:
    env = mapf_env.parallel_env(scenario="bottleneck", n_agents=40)
    for seed in range(8):
        env.reset(seed=seed)
        starts, goals = env.unwrapped.positions, env.unwrapped.goals
        crosses = [(np.sign(starts[:, k]) != np.sign(goals[:, k])).all() for k in (0, 1)]
        assert any(crosses), seed


def test_reachability_check_sees_walls_and_doors() -> None:
    def free_space(boxes: list) -> FreeSpace:
        return FreeSpace(half_size=1.0, agent_radius=0.02, walls=True, disc_obstacles=NO_DISCS,
                         box_obstacles=np.array(boxes, dtype=float).reshape(-1, 4))

    left, right = np.array([[-0.5, 0.0]]), np.array([[0.5, 0.0]])
    assert free_space([]).connected(left, right).all()
    wall = [[-0.025, -1.0, 0.025, 1.0]]
    assert not free_space(wall).connected(left, right).any()
    for width, passable in ((0.03, False), (0.12, True)):  # a robot is 0.04 wide
        door = [[-0.025, -1.0, 0.025, -width / 2], [-0.025, width / 2, 0.025, 1.0]]
        assert free_space(door).connected(left, right).all() == passable, width
    ring = [[0.3, -0.2, 0.7, -0.15], [0.3, 0.15, 0.7, 0.2], [0.3, -0.2, 0.35, 0.2],
            [0.65, -0.2, 0.7, 0.2]]  # a closed box around (0.5, 0)
    assert not free_space(ring).connected(left, right).any()


@pytest.mark.parametrize("family", FAMILIES)
def test_max_agents_spawn(family: str) -> None:
    cfg = NavigationConfig(scenario=family)
    limit = max_agents(cfg)
    assert 20 <= limit <= 160, limit  # 150 on the open map at the default separation
    env = mapf_env.parallel_env(scenario=family, n_agents=limit)
    for seed in range(2):
        env.reset(seed=seed)
        assert len(env.agents) == limit


def test_dense_defaults_to_its_capacity() -> None:
    assert len(mapf_env.parallel_env(scenario="dense").possible_agents) == \
        max_agents(NavigationConfig(scenario="dense")) == 150
    assert len(mapf_env.parallel_env(scenario="dense", n_agents=12).possible_agents) == 12
    assert max_agents(NavigationConfig(scenario="dense", spawn_separation=0.18)) < 50


def test_obstacles_cover_the_fraction() -> None:
    for fraction in (0.1, 0.3):
        env = mapf_env.parallel_env(scenario="obstacles", obstacle_fraction=fraction,
                                    n_agents=10)
        env.reset(seed=2)
        centres = (np.arange(200) + 0.5) / 100 - 1.0
        covered = obstacle_distance(centres[None, :], centres[:, None], env.unwrapped._discs,
                                    env.unwrapped._boxes) == 0
        assert fraction - 0.02 <= covered.mean() <= fraction + 0.06, (fraction, covered.mean())
    assert max_agents(NavigationConfig(scenario="obstacles", obstacle_fraction=0.4)) < \
        max_agents(NavigationConfig(scenario="obstacles", obstacle_fraction=0.1))


@pytest.mark.parametrize("family", FAMILIES)
def test_registered_ids_make_each_family(family: str) -> None:
    pz_id, gym_id = mapf_env.FAMILY_IDS[family]
    for env_type in ("parallel", "aec"):
        env = pettingzoo.make(env_type, pz_id, n_agents=3, max_cycles=5)
        env.reset(seed=0)
        assert env.unwrapped.config.scenario == family
    joint = gymnasium.make(gym_id, n_agents=2).unwrapped
    assert joint.parallel.config.scenario == family


def test_scripted_layout_gets_the_seeds_obstacles_and_is_checked_against_them() -> None:
    env = mapf_env.parallel_env(scenario="rooms", n_agents=2)
    env.reset(seed=5)
    boxes = env.unwrapped._boxes.copy()
    scripted = {"agent_positions": [[-0.8, -0.8], [0.8, 0.8]],
                "goal_positions": [[-0.8, 0.8], [0.8, -0.8]]}
    env.reset(seed=5, options=scripted)
    assert np.array_equal(env.unwrapped._boxes, boxes)
    assert np.array_equal(env.unwrapped.positions, scripted["agent_positions"])
    state = env.unwrapped.np_random.bit_generator.state
    x0, y0, x1, y1 = boxes[0]
    inside = {**scripted, "goal_positions": [[(x0 + x1) / 2, (y0 + y1) / 2], [0.8, -0.8]]}
    with pytest.raises(ValueError, match=r"goal_positions: row 0.*inside an obstacle"):
        env.reset(options=inside)
    assert env.unwrapped.np_random.bit_generator.state == state
    assert np.array_equal(env.unwrapped.positions, scripted["agent_positions"])


@pytest.mark.parametrize(("options", "message"), [
    ({"scenario": "maze"}, r"scenario='maze' is not a scenario family; valid: \['bottleneck', "
                           r"'dense', 'obstacles', 'open', 'rooms'\]"),
    ({"scenario": 3}, "scenario must be a str"),
    ({"obstacle_fraction": 0.5}, r"obstacle_fraction=0.5 is out of range; allowed \[0.0, 0.4\]"),
    ({"scenario": "obstacles", "obstacle_fraction": 0.4, "n_agents": 40},
     r"n_agents=40 does not fit scenario 'obstacles'.*at most \d+ robots.*"
     r"obstacle_fraction=0.4"),
    ({"scenario": "bottleneck", "door_width": 0.1}, "door_width=0.1 is too narrow.*0.12"),
    ({"scenario": "bottleneck", "n_doors": 6}, r"n_doors \* door_width = 6 \* 0.2 must be at "
                                               "most half_size"),
    ({"scenario": "rooms", "door_width": 0.5}, "door_width=0.5 does not fit a room's wall"),
    ({"n_doors": 0}, r"n_doors=0 is out of range"),
])
def test_bad_family_options_name_the_option(options: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        mapf_env.parallel_env(**options)


def test_layout_without_reachable_room_fails_after_the_redraws() -> None:
    # a static cross over the middle closes every door of the wall, whichever way it turns
    env = mapf_env.parallel_env(scenario="bottleneck", n_agents=10,
                                box_obstacles=[(-0.2, -1.0, 0.2, 1.0), (-1.0, -0.2, 1.0, 0.2)])
    with pytest.raises(ValueError, match=r"none of 100 layouts had room for n_agents=10.*"
                                         r"roomiest had 0% of the reachable area"):
        env.reset(seed=0)


@pytest.mark.parametrize(("options", "ignored"), [
    ({"scenario": "rooms", "obstacle_fraction": 0.3}, "obstacle_fraction (obstacles only)"),
    ({"scenario": "open", "door_width": 0.3}, "door_width (bottleneck and rooms only)"),
    ({"scenario": "obstacles", "n_doors": 2}, "n_doors (bottleneck only)"),
])
def test_another_familys_options_are_ignored_with_one_warning(options: dict,
                                                              ignored: str) -> None:
    import warnings

    with pytest.warns(UserWarning, match=rf"scenario '{options['scenario']}' ignores the "
                                         rf"option\(s\) {re.escape(ignored)}"):
        NavigationConfig.from_options(**options)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the family's own options: no warning
        NavigationConfig.from_options(scenario="rooms", door_width=0.25)
        NavigationConfig.from_options(scenario="obstacles", obstacle_fraction=0.1)
