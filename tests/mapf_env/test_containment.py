"""The containment guarantee (issue #15, item 1): robots never leave the walls or enter obstacles.

After every step each robot's centre is >= (1 - penetration_tolerance) * agent_radius inside
the walls and outside every obstacle (mapf_env.world), whatever the actions and N; ordinary
trajectories, in which nobody is crushed into a wall, are untouched by the backstop and by the
walls' backing boxes.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import mapf_env
from mapf_env.world import PhysicsWorld

DISCS = ((0.3, 0.3, 0.15), (-0.5, 0.4, 0.1))
BOXES = ((-0.2, -0.7, 0.3, -0.5), (0.5, -0.2, 0.7, 0.1))


def _assert_contained(env: mapf_env.NavigationEnv, observations: dict, step: int) -> None:
    """Check that every robot and every observation is contained.

    Every centre is >= (1 - penetration_tolerance) r inside the walls and outside obstacles, and
    every observation inside observation_space (checked on the stacked array).
    """
    cfg = env.config
    clearance = (1.0 - cfg.penetration_tolerance) * cfg.agent_radius
    p = env.positions
    assert np.isfinite(p).all() and np.isfinite(env.velocities).all(), step
    if cfg.walls:
        worst = float(np.abs(p).max())
        assert worst <= cfg.half_size - clearance, (step, worst)
    discs = np.array(cfg.disc_obstacles).reshape(-1, 3)
    if len(discs):
        centre = np.linalg.norm(p[:, None] - discs[None, :, :2], axis=2)
        gap = float((centre - discs[:, 2]).min())
        assert gap >= clearance * (1 - 1e-9), (step, gap)
    boxes = np.array(cfg.box_obstacles).reshape(-1, 4)
    if len(boxes):
        outside = np.maximum(boxes[None, :, :2] - p[:, None], p[:, None] - boxes[None, :, 2:])
        gap = float(outside.max(axis=2).min())  # >= clearance <=> outside the grown box
        assert gap >= clearance - 1e-12, (step, gap)
    space = env.observation_space(env.possible_agents[0])
    obs = np.stack(list(observations.values()))
    assert obs.dtype == space.dtype and obs.shape[1:] == space.shape
    assert ((obs >= space.low) & (obs <= space.high)).all(), (step, obs.min(0), obs.max(0))


def test_fifty_robots_pushing_into_a_corner_stay_inside() -> None:
    # The reproduction of issue #15: largest |coordinate| was 4.04 at step 799.
    env = mapf_env.parallel_env(n_agents=50, max_cycles=10**5)
    env.reset(seed=0)
    ones = {agent: np.ones(2) for agent in env.possible_agents}
    for step in range(800):
        observations, *_ = env.step(ones)
        _assert_contained(env, observations, step)
    assert np.abs(env.positions).max() <= 1.0 - 0.01


@functools.cache
def _spawn_capacity(obstacles: bool) -> int:
    """The largest n_agents that reset(seed=0) can spawn with default spacing (bisection)."""
    extra = {"disc_obstacles": DISCS, "box_obstacles": BOXES} if obstacles else {}
    low, high = 1, 400
    while low < high:
        mid = (low + high + 1) // 2
        try:
            mapf_env.parallel_env(n_agents=mid, **extra).reset(seed=0)
            low = mid
        except ValueError:
            high = mid - 1
    return low


def _pattern_forces(pattern: str, n: int, step: int, rng: np.random.Generator) -> np.ndarray:
    if pattern == "corner":
        return np.ones((n, 2))
    if pattern == "walls":  # 15 steps into each wall in turn: left, top, right, bottom
        direction = ((-1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, -1.0))[(step // 15) % 4]
        return np.tile(direction, (n, 1))
    return rng.choice([-1.0, 1.0], size=(n, 2))


@pytest.mark.parametrize("obstacles", [False, True], ids=["open", "obstacles"])
@pytest.mark.parametrize("size", ["50", "200", "capacity"])
@pytest.mark.parametrize("pattern", ["corner", "walls", "random"])
def test_maximal_pushing_never_leaves_the_walls_or_enters_obstacles(
        pattern: str, size: str, obstacles: bool) -> None:
    # force_multiplier 5 piles the robots up within about 20 steps and presses five times
    # harder than full force at the default, so a short run is a hard one (the backstop
    # corrects robots in every one of these runs; at this force even plain wall impacts
    # overlap by more than half a radius).
    options: dict = {"force_multiplier": 5.0, "max_cycles": 10**5}
    if obstacles:
        options.update(disc_obstacles=DISCS, box_obstacles=BOXES)
    if size == "capacity":
        n = _spawn_capacity(obstacles)
    else:
        n = int(size)
        if n == 200:
            options["spawn_separation"] = 0.05  # the default spacing fits about 150
    env = mapf_env.parallel_env(n_agents=n, **options)
    observations, _ = env.reset(seed=0)
    _assert_contained(env, observations, -1)
    rng = np.random.default_rng(0)
    for step in range(60):
        forces = _pattern_forces(pattern, n, step, rng)
        observations, *_ = env.step(dict(zip(env.possible_agents, forces, strict=True)))
        _assert_contained(env, observations, step)
    space = env.observation_space(env.possible_agents[0])
    assert all(space.contains(obs) for obs in observations.values())


# --- the backstop, one robot at a time ----------------------------------------------------------

def _world(**options) -> PhysicsWorld:
    config = mapf_env.NavigationConfig(n_agents=1, **options)
    return PhysicsWorld(config, np.array([[-0.5, -0.5]]))


def _pushed(world: PhysicsWorld, came_from, now, velocity) -> tuple[np.ndarray, np.ndarray]:
    """Pretend pymunk moved robot 0 from `came_from` to `now`; run the backstop on that."""
    world.positions = np.array([now], dtype=np.float64)
    world.velocities = np.array([velocity], dtype=np.float64)
    corrections = world.corrections
    world._keep_clear(np.array([came_from], dtype=np.float64))
    if world.corrections > corrections:  # a corrected robot is written back into pymunk
        body = world._bodies[0]
        assert tuple(body.position) == tuple(world.positions[0])
        assert tuple(body.velocity) == tuple(world.velocities[0])
    return world.positions[0], world.velocities[0]


def test_backstop_puts_a_robot_past_a_wall_back_and_stops_it_going_out() -> None:
    world = _world()  # half_size 1, radius 0.02: the centre keeps 0.01 from the walls
    position, velocity = _pushed(world, (0.97, 0.3), (1.05, 0.3), (0.5, 0.2))
    assert position.tolist() == [0.99, 0.3]
    assert velocity.tolist() == [0.0, 0.2]  # the outward part removed, the tangential kept
    position, velocity = _pushed(world, (0.97, 0.97), (1.3, -1.2), (0.5, -0.4))
    assert position.tolist() == [0.99, -0.99] and velocity.tolist() == [0.0, 0.0]
    assert world.corrections == 2


def test_backstop_leaves_robots_within_the_tolerance_alone() -> None:
    world = _world()
    position, velocity = _pushed(world, (0.97, 0.3), (0.99, 0.3), (0.5, 0.2))
    assert position.tolist() == [0.99, 0.3] and velocity.tolist() == [0.5, 0.2]
    assert world.corrections == 0


def test_a_deep_push_never_flips_a_robot_through_a_thin_box() -> None:
    world = _world(box_obstacles=[(0.0, -0.5, 0.004, 0.5)])
    # from the left into the thin box, its centre already nearer the far face
    position, velocity = _pushed(world, (-0.04, 0.0), (0.012, 0.01), (0.3, 0.1))
    assert position.tolist() == [-0.01, 0.01]  # back out on the side it came from
    assert velocity.tolist() == [0.0, 0.1]


def test_a_deep_push_never_flips_a_robot_through_a_disc() -> None:
    world = _world(disc_obstacles=[(0.0, 0.0, 0.05)])
    position, _ = _pushed(world, (-0.08, 0.0), (0.01, 0.001), (0.3, 0.0))
    assert position[0] < 0 and np.isclose(np.hypot(*position), 0.06)
    position, velocity = _pushed(world, (-0.08, 0.0), (-0.03, 0.04), (0.3, -0.4))
    assert np.allclose(position, [-0.036, 0.048])  # out along the radius through the centre
    assert np.allclose(velocity, [0.0, 0.0])  # all of it pointed into the disc


def test_a_projection_into_another_obstacle_falls_back_to_the_previous_position() -> None:
    # a disc just under a box: leaving the box through its bottom face lands in the disc
    world = _world(box_obstacles=[(0.0, 0.0, 0.1, 0.1)], disc_obstacles=[(0.05, -0.03, 0.02)])
    position, velocity = _pushed(world, (-0.05, -0.05), (0.05, 0.005), (0.2, 0.2))
    assert position.tolist() == [-0.05, -0.05] and velocity.tolist() == [0.0, 0.0]


@pytest.mark.parametrize("backing", [True, False])
def test_backing_boxes_push_a_robot_in_the_corner_seam_back(monkeypatch, backing) -> None:
    # pymunk alone (no backstop): a centre inside the right wall box, nearer to its top face
    # (the seam with the top wall) than to its inner face, pushed on towards +x.
    monkeypatch.setattr(PhysicsWorld, "_keep_clear", lambda self, previous: None)
    if not backing:
        monkeypatch.setattr(PhysicsWorld, "_backing_boxes", lambda self: [])
    world = PhysicsWorld(mapf_env.NavigationConfig(n_agents=1), np.array([[1.01, 0.995]]))
    for _ in range(30):
        world.step(np.array([[1.0, 0.0]]))
    if backing:
        assert world.positions[0, 0] < 1.02  # held at the backing box
    else:
        assert world.positions[0, 0] > 1.3  # slides along the seam out of the world


# --- ordinary trajectories are untouched ------------------------------------------------------

def _episode(monkeypatch=None, *, n: int, policy: str, seed: int, **options) -> tuple:
    env = mapf_env.parallel_env(n_agents=n, max_cycles=128, **options)
    observations, _ = env.reset(seed=seed)
    controller = mapf_env.HeuristicController(env.config)
    rng = np.random.default_rng(seed)
    positions, nearest_wall = [], np.inf
    while env.agents:
        if policy == "heuristic":
            actions = controller(observations)
        else:
            forces = (rng.choice([-1.0, 1.0], (n, 2)) if policy == "pm1"
                      else rng.uniform(-1, 1, (n, 2)))
            actions = dict(zip(env.agents, forces, strict=True))
        observations, *_ = env.step(actions)
        positions.append(env.positions)
        gap = env.config.half_size - env.config.agent_radius - np.abs(env.positions).max()
        nearest_wall = min(nearest_wall, gap)
    return np.array(positions), env._world.corrections, nearest_wall


@pytest.mark.parametrize(("n", "policy", "options"), [
    (20, "heuristic", {}),
    (20, "uniform", {}),
    (20, "pm1", {"disc_obstacles": DISCS, "box_obstacles": BOXES}),
    (100, "pm1", {"half_size": 2.0}),
])
def test_the_backstop_never_acts_in_ordinary_episodes(n, policy, options) -> None:
    for seed in range(2):
        _, corrections, _ = _episode(n=n, policy=policy, seed=seed, **options)
        assert corrections == 0


def test_backing_boxes_leave_ordinary_wall_contacts_bit_identical(monkeypatch) -> None:
    with_backing, _, nearest_wall = _episode(n=20, policy="pm1", seed=2)
    assert nearest_wall < 0  # the robots did press into the walls
    monkeypatch.setattr(PhysicsWorld, "_backing_boxes", lambda self: [])
    without, _, _ = _episode(n=20, policy="pm1", seed=2)
    assert np.array_equal(with_backing, without)


def test_a_robot_pushed_right_through_a_thin_box_goes_back_to_its_side() -> None:
    world = _world(box_obstacles=[(0.0, -0.5, 0.004, 0.5)])
    # in one step from well left of the box to well right of it: it ends clear of the box
    position, velocity = _pushed(world, (-0.03, 0.1), (0.04, 0.12), (0.7, 0.2))
    assert position.tolist() == [-0.01, 0.12] and velocity.tolist() == [0.0, 0.2]


def test_a_robot_pushed_right_through_a_small_disc_goes_back_to_its_side() -> None:
    world = _world(disc_obstacles=[(0.0, 0.0, 0.004)])
    position, velocity = _pushed(world, (-0.05, 0.0), (0.05, 0.002), (0.7, 0.0))
    assert position[0] < 0 and np.isclose(np.hypot(*position), 0.014)
    assert np.dot(velocity, position) >= -1e-12  # nothing left towards the disc's centre


@pytest.mark.parametrize("force", [5.0, 20.0])
def test_no_robot_is_pushed_through_a_thin_barrier(force) -> None:
    # a box 0.001 wide across the whole world, and a disc smaller than a robot, in a crowd
    # pushed against them five and twenty times harder than full force
    env = mapf_env.parallel_env(n_agents=100, max_cycles=10**5, force_multiplier=force,
                                box_obstacles=[(0.3, -1.0, 0.301, 1.0)],
                                disc_obstacles=[(-0.5, 0.0, 0.002)])
    observations, _ = env.reset(seed=0)
    side = env.positions[:, 0] > 0.3
    push = dict.fromkeys(env.possible_agents, np.array([1.0, 0.3]))
    for step in range(100):
        observations, *_ = env.step(push)
        _assert_contained(env, observations, step)
        assert np.array_equal(env.positions[:, 0] > 0.3, side), step
    assert env._world.corrections > 0  # the crowd did push robots into the barrier
