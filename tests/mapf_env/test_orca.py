"""ORCA on hand cases: head-on, crossing, walls, obstacles, infeasible programs, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.orca import OrcaConfig, OrcaController
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.orca.program import closest_feasible, least_violating
from mapf_env.orca.sensed import SensorOrcaController


def _play(env, controller, options=None, seed=0, sensed=False):
    """One episode with `controller`; (summary, closest surface gap seen, positions log)."""
    observations, _ = env.reset(seed=seed, options=options)
    obs = np.stack([observations[a] for a in env.possible_agents])
    if sensed:
        controller.reset()
    else:
        controller.reset(env)
    gap = np.inf
    trail = [env.positions]
    while env.agents:
        actions = controller.act_batch(obs) if sensed else controller.act_env(env)
        assert np.isfinite(actions).all() and np.abs(actions).max() <= 1.0
        obs, *_ = env.step_arrays(actions)
        p = env.positions
        trail.append(p)
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 9
        gap = min(gap, d.min() - 2 * env.config.agent_radius)
    return env.episode_summary(), gap, np.array(trail)


@pytest.mark.parametrize("sensed", [False, True])
def test_two_robots_head_on_pass_without_contact(sensed: bool) -> None:
    env = mapf_env.parallel_env(n_agents=2, max_cycles=200)
    controller = (SensorOrcaController(env.config) if sensed
                  else OrcaController(env.config))
    layout = {"agent_positions": [[-0.5, 0.0], [0.5, 0.0]],
              "goal_positions": [[0.5, 0.0], [-0.5, 0.0]]}
    summary, gap, trail = _play(env, controller, layout, sensed=sensed)
    assert summary["episode_success_collision_free"] == 1.0
    assert gap > env.config.collision_margin
    assert np.abs(trail[:, :, 1]).max() > 0.01  # they stepped aside, not through each other


@pytest.mark.parametrize("sensed", [False, True])
def test_four_robots_crossing_at_one_point(sensed: bool) -> None:
    env = mapf_env.parallel_env(n_agents=4, max_cycles=250)
    controller = (SensorOrcaController(env.config) if sensed
                  else OrcaController(env.config))
    starts = [[-0.4, 0.0], [0.4, 0.0], [0.0, -0.4], [0.0, 0.4]]
    goals = [[0.4, 0.0], [-0.4, 0.0], [0.0, 0.4], [0.0, -0.4]]
    summary, gap, _ = _play(env, controller, {"agent_positions": starts,
                                              "goal_positions": goals}, sensed=sensed)
    assert summary["agent_success_collision_free"] == 1.0
    assert summary["safe_rate"] == 1.0
    assert gap > env.config.collision_margin


def test_a_robot_driven_at_a_wall_stops_before_it() -> None:
    """The goal lies beyond the wall (outside the world): ORCA stops at the wall."""
    env = mapf_env.parallel_env(n_agents=1, max_cycles=80, walls=True)
    controller = OrcaController(env.config)
    env.reset(seed=0, options={"agent_positions": [[0.7, 0.0]],
                               "goal_positions": [[0.0, 0.9]]})  # the env's goal: far away
    controller.reset(env)
    closest = np.inf
    while env.agents:
        env.step_arrays(controller.act(env.positions, env.velocities, np.array([[1.5, 0.0]])))
        closest = min(closest, env.config.half_size - env.positions[0, 0])
    radius, margin = env.config.agent_radius, controller.params.margin
    assert closest > radius  # never touched the wall
    assert closest < radius + margin + 0.01  # but drove up to its inflated radius
    assert env.velocities[0, 0] == pytest.approx(0.0, abs=1e-3)


def test_a_robot_never_enters_an_obstacle_and_goes_around_it() -> None:
    """A box between start and goal: the free-space waypoint leads around it."""
    box = (-0.1, -0.5, 0.1, 0.5)
    env = mapf_env.parallel_env(n_agents=1, max_cycles=300, box_obstacles=[box])
    controller = OrcaController(env.config)
    summary, _, trail = _play(env, controller, {"agent_positions": [[-0.4, 0.0]],
                                                "goal_positions": [[0.4, 0.0]]})
    assert summary["agent_success"] == 1.0
    x, y = trail[:, 0, 0], trail[:, 0, 1]
    dx = np.maximum(np.maximum(box[0] - x, x - box[2]), 0.0)
    dy = np.maximum(np.maximum(box[1] - y, y - box[3]), 0.0)
    assert np.hypot(dx, dy).min() > env.config.agent_radius


def test_the_free_space_guide_leads_orca_out_of_its_room() -> None:
    """With the free-space waypoints ORCA leaves its room; straight at the goal it does not.

    In ``rooms`` most goals lie in another room, behind a wall with one door.
    """
    env = mapf_env.parallel_env(n_agents=6, scenario="rooms", max_cycles=300)
    guided, _, _ = _play(env, OrcaController(env.config), seed=1)

    class Straight(OrcaController):
        def reset(self, env) -> None:
            super().reset(env)
            self._guide = None  # obstacles stay (their half-planes), the waypoints go

    straight, _, _ = _play(env, Straight(env.config), seed=1)
    assert guided["agent_success"] >= 5 / 6
    assert straight["agent_success"] < guided["agent_success"]


def test_the_program_returns_the_preferred_velocity_when_it_is_safe() -> None:
    model = VelocityModel.of(mapf_env.NavigationConfig())
    velocities = np.zeros((3, 2))
    preferred = np.array([[0.05, 0.0], [0.0, -0.05], [0.01, 0.02]])
    soft = np.zeros((3, 2, 3))  # unused rows only
    chosen, infeasible = closest_feasible(preferred, soft, model.reachable_box(velocities))
    assert np.array_equal(chosen, preferred) and not infeasible.any()


def test_the_program_projects_onto_the_nearest_boundary_and_corner() -> None:
    hard = VelocityModel.of(mapf_env.NavigationConfig()).reachable_box(np.zeros((2, 2)))
    # robot 0: v_x <= 0.01 -> projection (0.01, 0.03); robot 1: also v_y <= 0.0 -> corner
    soft = np.array([[[1.0, 0.0, 0.01], [0.0, 0.0, 0.0]],
                     [[1.0, 0.0, 0.01], [0.0, 1.0, 0.0]]])
    chosen, infeasible = closest_feasible(np.array([[0.05, 0.03], [0.05, 0.03]]), soft, hard)
    np.testing.assert_allclose(chosen, [[0.01, 0.03], [0.01, 0.0]], atol=1e-15)
    assert not infeasible.any()


def test_an_infeasible_program_falls_back_without_nan() -> None:
    """Two contradicting rows (v_x <= -0.05 and v_x >= 0.05): the least violation splits them."""
    hard = VelocityModel.of(mapf_env.NavigationConfig()).reachable_box(np.zeros((1, 2)))
    soft = np.array([[[1.0, 0.0, -0.05], [-1.0, 0.0, -0.05]]])
    chosen, infeasible = closest_feasible(np.array([[0.1, 0.0]]), soft, hard)
    assert infeasible.tolist() == [True]
    assert np.isfinite(chosen).all()
    assert chosen[0, 0] == pytest.approx(0.0, abs=1e-12)  # both violated by 0.05, no more
    # the fallback stays inside the reachable box even when the soft rows push out of it
    far = np.array([[[-1.0, 0.0, -5.0], [1.0, 0.0, -4.0]]])
    inside = least_violating(far, hard)
    assert np.all((hard[0, :, :2] @ inside[0]) <= hard[0, :, 2] + 1e-12)


def test_an_overcrowded_scene_gives_finite_forces_in_range() -> None:
    """150 robots in the open map: some programs are infeasible, no force is NaN or > 1."""
    env = mapf_env.parallel_env(n_agents=150, max_cycles=20)
    controller = OrcaController(env.config)
    env.reset(seed=3)
    controller.reset(env)
    seen_infeasible = False
    while env.agents:
        actions = controller.act_env(env)
        assert np.isfinite(actions).all() and np.abs(actions).max() <= 1.0
        seen_infeasible |= bool(controller.last.infeasible.any())
        env.step_arrays(actions)
    assert seen_infeasible


def test_the_velocity_model_matches_the_physics() -> None:
    env = mapf_env.parallel_env(n_agents=1, max_cycles=20)
    env.reset(seed=0, options={"agent_positions": [[0.0, 0.0]],
                               "goal_positions": [[0.9, 0.9]]})
    model = VelocityModel.of(env.config)
    rng = np.random.default_rng(0)
    for _ in range(5):
        before_v, before_x = env.velocities, env.positions
        action = rng.uniform(-1, 1, (1, 2))
        env.step_arrays(action)
        assert env.velocities == pytest.approx(model.predicted(before_v, action), abs=1e-12)
        moved = env.positions - before_x
        assert model.velocity_from_displacement(moved, action) == pytest.approx(
            env.velocities, abs=1e-12)


@pytest.mark.parametrize(("options", "message"), [
    ({"time_horizon": 0.0}, r"time_horizon=0\.0 is out of range; allowed \(0\.0, inf\)"),
    ({"time_horizon": -1.0}, "time_horizon"),
    ({"margin": -0.01}, r"margin=-0\.01 is out of range; allowed \[0\.0, inf\)"),
    ({"max_neighbors": 0}, r"max_neighbors=0 is out of range; allowed \[1, inf\)"),
    ({"max_neighbors": 2.5}, "max_neighbors must be an int"),
    ({"responsibility": 1.5}, r"responsibility=1\.5 is out of range; allowed \(0, 1\]"),
    ({"max_speed": float("nan")}, "max_speed must be finite"),
])
def test_bad_parameters_are_refused_in_one_line(options, message) -> None:
    with pytest.raises(ValueError, match=message):
        OrcaConfig(**options)


def test_a_neighbor_distance_below_the_diameter_is_refused() -> None:
    config = mapf_env.NavigationConfig()
    with pytest.raises(ValueError, match=r"neighbor_distance=0\.03 is below the robots' "
                                         r"diameter 0\.04"):
        OrcaController(config, OrcaConfig(neighbor_distance=0.03))


def test_observations_without_the_lidar_are_refused() -> None:
    """Rows of another layout (here the goal vector alone) cannot be read as the env's."""
    controller = SensorOrcaController(mapf_env.NavigationConfig())
    with pytest.raises(ValueError, match=r"observations must be \(N, 14\) rows of the env "
                                         r"\(goal vector, 12 LIDAR distances"):
        controller.act_batch(np.zeros((3, 2)))


def test_orca_on_a_scripted_layout_with_obstacles_in_a_generated_family() -> None:
    env = mapf_env.parallel_env(n_agents=2, scenario="obstacles", max_cycles=40)
    env.reset(seed=5)
    starts, goals = env.positions, env.goals  # positions the family accepts
    summary, _, _ = _play(env, OrcaController(env.config), {
        "agent_positions": starts, "goal_positions": goals[::-1]}, seed=5)
    assert summary["episode_length"] >= 1
