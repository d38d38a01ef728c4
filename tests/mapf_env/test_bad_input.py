"""Every invalid option and action gets a clear error and leaves the env unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env


@pytest.mark.parametrize(("options", "match"), [
    ({"n_agents": 0}, r"n_agents=0 is out of range; allowed \[1"),
    ({"n_agents": -3}, "n_agents"),
    ({"n_agents": 2.0}, "n_agents must be an int"),
    ({"n_agents": True}, "n_agents must be an int"),
    ({"agent_radius": 0.0}, r"agent_radius=0.0 is out of range; allowed \(0.0"),
    ({"lidar_range": -0.1}, "lidar_range"),
    ({"n_lidar_rays": 0}, "n_lidar_rays"),
    ({"max_cycles": 0}, "max_cycles"),
    ({"half_size": 0.02}, "half_size=0.02 is too small"),
    ({"drag": 1.5}, "drag"),
    ({"elasticity": 2.0}, "elasticity"),
    ({"map_resolution": 4}, "map_resolution"),
    ({"map_resolution": 10**5}, r"map_resolution=100000 is out of range; allowed \[8, 4096\]"),
    ({"scenario": "bottleneck", "walls": False}, "scenario 'bottleneck' needs walls=True"),
    ({"scenario": "rooms", "walls": False}, "scenario 'rooms' needs walls=True"),
    ({"dt": float("nan")}, "dt"),
    ({"lidar_range": "far"}, "lidar_range must be a number"),
    ({"walls": "yes"}, "walls must be a bool"),
    ({"n_robots": 3}, r"unknown option\(s\) \['n_robots'\]"),
    ({"disc_obstacles": [(0, 0)]}, "disc_obstacles"),
    ({"disc_obstacles": [(0, 0, -0.1)]}, "radius must be > 0"),
    ({"box_obstacles": [(0, 0, 0.1)]}, "box_obstacles"),
    ({"box_obstacles": [(0.2, 0, 0.1, 0.1)]}, "x_max > x_min"),
    ({"render_mode": "ansi"}, "render_mode=.ansi. is not supported"),
])
def test_invalid_options_raise_value_error_naming_the_option(options, match) -> None:
    with pytest.raises(ValueError, match=match):
        mapf_env.parallel_env(**options)


def test_too_many_agents_say_how_many_fit() -> None:
    with pytest.raises(ValueError, match=r"n_agents=2000 cannot be spawned.*at most \d+ fit"):
        mapf_env.parallel_env(n_agents=2000)


def test_crowded_but_possible_fails_at_reset_with_what_fits() -> None:
    env = mapf_env.parallel_env(n_agents=280)  # below the packing bound, above random packing
    with pytest.raises(ValueError, match=r"could place only \d+ of 560 .* about \d+ robots fit"):
        env.reset(seed=0)


def test_step_before_reset() -> None:
    env = mapf_env.parallel_env(n_agents=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    with pytest.raises(RuntimeError, match="reset"):
        env.state()


def test_step_after_episode_end() -> None:
    env = mapf_env.parallel_env(n_agents=2, max_cycles=1)
    env.reset(seed=0)
    env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})


def _good() -> dict:
    return {"agent_0": np.zeros(2), "agent_1": np.zeros(2)}


@pytest.mark.parametrize(("change", "match"), [
    (lambda a: a.pop("agent_1"), r"missing agents \['agent_1'\]"),
    (lambda a: a.update(agent_9=np.zeros(2)), r"unknown agents \['agent_9'\]"),
    (lambda a: a.update(agent_0=np.zeros(3)), "shape"),
    (lambda a: a.update(agent_0=np.zeros((2, 2))), "shape"),
    (lambda a: a.update(agent_0=np.array([np.nan, 0.0])),
     r"action of agent_0 must be 2 finite real numbers .*; got \[nan, 0.0\] \(NaN or inf\)"),
    (lambda a: a.update(agent_1=np.array([0.0, np.inf])), r"agent_1 .*\(NaN or inf\)"),
    (lambda a: a.update(agent_0="left"), r"agent_0 .*got dtype <U4 \('left'\)"),
])
def test_invalid_actions_raise_and_change_nothing(change, match) -> None:
    env = mapf_env.parallel_env(n_agents=2)
    env.reset(seed=0)
    env.step({"agent_0": np.ones(2), "agent_1": -np.ones(2)})
    before = (env.positions, env.velocities, env.state(), env._tracker.steps)
    actions = _good()
    change(actions)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    after = (env.positions, env.velocities, env.state(), env._tracker.steps)
    assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))
    env.step(_good())  # still usable


def test_actions_must_be_a_dict() -> None:
    env = mapf_env.parallel_env(n_agents=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be a dict"):
        env.step(np.zeros((2, 2)))


def test_out_of_range_actions_are_clipped() -> None:
    clipped = mapf_env.parallel_env(n_agents=2)
    clipped.reset(seed=4)
    unit = mapf_env.parallel_env(n_agents=2)
    unit.reset(seed=4)
    clipped.step({"agent_0": np.array([5.0, -7.0]), "agent_1": np.array([0.5, 1e9])})
    unit.step({"agent_0": np.array([1.0, -1.0]), "agent_1": np.array([0.5, 1.0])})
    assert np.array_equal(clipped.positions, unit.positions)


RULE = r"must be 2 finite real numbers \(Fx, Fy\), clipped to \[-1, 1\]; "


@pytest.mark.parametrize(("action", "problem"), [
    (np.array(["1", "0"]), r"got dtype <U1"),  # numpy would turn these strings into floats
    ([1.0 + 2.0j, 0.0], r"got dtype complex128"),
    (np.array([1.0, 0.0], dtype=np.complex64), r"got dtype complex64"),
    ([None, None], r"got dtype object \(\[None, None\]\)"),  # was "NaN or inf"
    (None, r"got None$"),
    (np.zeros(3), r"got shape \(3,\)$"),  # was numpy's "inhomogeneous shape" text
    ([[0.0, 0.0]], r"got shape \(1, 2\)$"),
    (0.5, r"got shape \(\)$"),
    ([0.0, [1.0, 2.0]], r"got \[0.0, \[1.0, 2.0\]\], which is not an array of numbers"),
    ([np.nan, 0.0], r"got \[nan, 0.0\] \(NaN or inf\)$"),
])
def test_each_bad_action_names_the_agent_and_the_problem(action, problem) -> None:
    env = mapf_env.parallel_env(n_agents=5)
    env.reset(seed=0)
    actions = {agent: np.zeros(2, np.float32) for agent in env.possible_agents}
    actions["agent_3"] = action
    before = env.positions
    with pytest.raises(ValueError, match="action of agent_3 " + RULE + problem):
        env.step(actions)
    assert np.array_equal(env.positions, before)
    with pytest.raises(ValueError, match="action of agent_3 " + RULE + problem):
        env.check_action("agent_3", action)  # the per-agent check the AEC view uses
    actions["agent_3"] = np.zeros(2)
    env.step(actions)  # still usable


def test_several_bad_actions_name_the_first_and_count_the_rest() -> None:
    env = mapf_env.parallel_env(n_agents=4)
    env.reset(seed=0)
    actions = {agent: np.zeros(3) for agent in env.possible_agents}  # stacks to (4, 3)
    with pytest.raises(ValueError, match=r"action of agent_0 .*got shape \(3,\) "
                                         r"\(and 3 more agents\)"):
        env.step(actions)


def test_integer_bool_and_float32_actions_are_accepted_as_their_values() -> None:
    ints = mapf_env.parallel_env(n_agents=3)
    ints.reset(seed=3)
    floats = mapf_env.parallel_env(n_agents=3)
    floats.reset(seed=3)
    ints.step({"agent_0": np.array([1, -1]), "agent_1": [0, 1], "agent_2": [True, False]})
    floats.step({"agent_0": np.array([1.0, -1.0], np.float32), "agent_1": (0.0, 1.0),
                 "agent_2": np.array([1.0, 0.0])})
    assert np.array_equal(ints.positions, floats.positions)


# --- the AEC view (issue #15, item 8) --------------------------------------------------------

@pytest.mark.parametrize("bad_agent", ["agent_1", "agent_2"])  # a middle one and the last
def test_aec_rejected_action_leaves_the_env_usable(bad_agent) -> None:
    aec = mapf_env.env(n_agents=3, max_cycles=10)
    aec.reset(seed=0)
    parallel = mapf_env.parallel_env(n_agents=3, max_cycles=10)
    parallel.reset(seed=0)
    rng = np.random.default_rng(0)
    for cycle in range(10):
        actions = {agent: rng.uniform(-1, 1, 2) for agent in parallel.possible_agents}
        for agent in aec.agent_iter(max_iter=len(actions)):
            if cycle in (0, 4) and agent == bad_agent:  # twice in the episode
                with pytest.raises(ValueError, match=f"action of {bad_agent} must be 2 finite"):
                    aec.step(np.array([np.nan, 0.0]))
                assert aec.agent_selection == bad_agent  # the same agent is still to act
            aec.step(actions[agent])
        observations, rewards, *_ = parallel.step(actions)
        for agent in parallel.possible_agents:
            assert np.array_equal(aec.observe(agent), observations[agent])
            assert aec.rewards[agent] == rewards[agent]
    assert not parallel.agents
    assert all(aec.truncations.values())


def test_aec_buffers_a_copy_of_each_action() -> None:
    aec = mapf_env.env(n_agents=2)
    aec.reset(seed=0)
    parallel = mapf_env.parallel_env(n_agents=2)
    parallel.reset(seed=0)
    action = np.array([0.5, -0.5])
    aec.step(action)
    action[:] = np.nan  # changing the caller's array afterwards changes nothing
    aec.step(np.array([0.2, 0.1]))
    observations, *_ = parallel.step({"agent_0": np.array([0.5, -0.5]),
                                      "agent_1": np.array([0.2, 0.1])})
    assert np.array_equal(aec.observe("agent_0"), observations["agent_0"])


# --- options given as numpy scalars (issue #15, item 10) ----------------------------------

def test_numpy_scalars_are_accepted_as_the_python_values_they_hold() -> None:
    env = mapf_env.parallel_env(n_agents=np.int64(20), max_cycles=np.uint16(9),
                                half_size=np.float32(1.5), agent_radius=np.float64(0.02),
                                walls=np.bool_(True), spawn_separation=np.int32(0.0) + 0.1)
    cfg = env.config
    assert (cfg.n_agents, cfg.max_cycles, cfg.half_size, cfg.walls) == (20, 9, 1.5, True)
    assert type(cfg.n_agents) is int and type(cfg.max_cycles) is int
    assert type(cfg.half_size) is float and type(cfg.walls) is bool
    assert type(cfg.spawn_separation) is float
    env.reset(seed=0)


@pytest.mark.parametrize(("options", "match"), [
    ({"n_agents": np.bool_(True)}, "n_agents must be an int, got True"),
    ({"n_agents": np.float64(20.0)}, "n_agents must be an int, got 20.0"),
    ({"n_agents": np.float32(2.5)}, "n_agents must be an int, got 2.5"),
    ({"walls": np.int64(1)}, "walls must be a bool"),
    ({"n_agents": np.int64(0)}, r"n_agents=0 is out of range"),
    ({"dt": np.float64("nan")}, "dt must be finite"),
])
def test_numpy_scalars_are_checked_like_python_scalars(options, match) -> None:
    with pytest.raises(ValueError, match=match):
        mapf_env.parallel_env(**options)


# --- scripted reset layouts (issue #15, item 10) ----------------------------------------------

STARTS = np.array([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0]])
GOALS = np.array([[0.0, 0.5], [0.5, 0.5], [-0.5, 0.5]])


def _with(array: np.ndarray, row: int, value) -> np.ndarray:
    array = array.copy()
    array[row] = value
    return array


@pytest.mark.parametrize(("starts", "goals", "match"), [
    (_with(STARTS, 1, [np.nan, 0.0]), GOALS,
     r"agent_positions must be finite; row 1 \(agent_1\) is \[nan, 0.0\]"),  # was "shape"
    (STARTS, _with(GOALS, 2, [np.inf, 0.0]), r"goal_positions must be finite; row 2"),
    (_with(STARTS, 2, [0.03, 0.0]), GOALS,
     r"agent_0 and agent_2 start 0.03 apart, closer than 2 \* agent_radius = 0.04"),
    (_with(STARTS, 1, [0.3, 0.3]), GOALS,
     r"agent_positions: row 1 \(agent_1\) at \[0.3, 0.3\] is inside an obstacle"),
    (STARTS, _with(GOALS, 0, [0.3, 0.3]), r"goal_positions: row 0 \(agent_0\) .* obstacle"),
    (_with(STARTS, 0, [-0.6, -0.5]), GOALS, r"agent_positions: row 0 .* inside an obstacle"),
    (STARTS, _with(GOALS, 1, [0.0, 0.99]), r"goal_positions: row 1 \(agent_1\) is "
     r"\[0.0, 0.99\], outside \[-0.975, 0.975\]\^2 \(inside the walls"),
    (np.array([["a", "b"]] * 3), GOALS, r"agent_positions must be a \(3, 2\) array of real "
     r"numbers, got dtype <U1"),
    ([[0.0, 0.0], [1.0], [0.5, 0.5]], GOALS, r"agent_positions must be a \(3, 2\) array of "
     "numbers"),
    (STARTS[:2], GOALS, r"agent_positions must have shape \(3, 2\), got shape \(2, 2\)"),
])
def test_bad_scripted_layouts_are_rejected_and_change_nothing(starts, goals, match) -> None:
    env = mapf_env.parallel_env(n_agents=3, box_obstacles=[(0.2, 0.2, 0.4, 0.4)],
                                disc_obstacles=[(-0.6, -0.5, 0.05)])
    env.reset(seed=0)
    before = env.positions
    with pytest.raises(ValueError, match=match):
        env.reset(options={"agent_positions": starts, "goal_positions": goals})
    assert np.array_equal(env.positions, before)
    env.step({agent: np.zeros(2) for agent in env.possible_agents})  # still usable
    env.reset(options={"agent_positions": STARTS, "goal_positions": GOALS})  # a good layout
    assert np.array_equal(env.positions, STARTS)


def test_touching_scripted_starts_are_allowed() -> None:
    env = mapf_env.parallel_env(n_agents=2)
    env.reset(options={"agent_positions": [[0.0, 0.0], [0.04, 0.0]],
                       "goal_positions": [[0.5, 0.5], [0.5, 0.5]]})  # goals may coincide


def test_scripted_positions_without_walls_stay_in_the_square_and_rewards_finite() -> None:
    env = mapf_env.parallel_env(n_agents=1, walls=False)
    with pytest.raises(ValueError, match=r"row 0 \(agent_0\) is \[1e\+300, 0.0\], outside "
                                         r"\[-1, 1\]\^2 \(the world square"):
        env.reset(options={"agent_positions": [[1e300, 0.0]], "goal_positions": [[0.0, 0.0]]})
    env.reset(options={"agent_positions": [[1.0, -1.0]], "goal_positions": [[-1.0, 1.0]]})
    for _ in range(20):
        _, rewards, *_ = env.step({"agent_0": np.array([1.0, -1.0])})  # away from the goal
        assert np.isfinite(rewards["agent_0"])
    assert np.abs(env.positions).max() > 1.0  # without walls robots may leave the square


@pytest.mark.parametrize("options", [
    {"agent_positions": np.zeros((3, 2))},
    {"agent_positions": np.zeros((2, 2)), "goal_positions": np.zeros((3, 2))},
    {"agent_positions": np.zeros((2, 2)), "goal_positions": np.full((2, 2), 5.0)},
])
def test_bad_reset_options(options) -> None:
    env = mapf_env.parallel_env(n_agents=2)
    with pytest.raises(ValueError, match="reset option"):
        env.reset(seed=0, options=options)


def test_an_action_tensor_that_requires_grad_is_one_clear_error() -> None:
    torch = pytest.importorskip("torch")
    env = mapf_env.parallel_env(n_agents=2, max_cycles=5)
    env.reset(seed=0)
    grad = torch.zeros(2, requires_grad=True)
    actions = {agent: np.zeros(2) for agent in env.agents} | {"agent_1": grad}
    with pytest.raises(ValueError, match=r"action of agent_1 must be 2 finite real numbers.*"
                                         r"got a tensor that requires grad; pass "
                                         r"action\.detach\(\)"):
        env.step(actions)
    env.step({agent: np.zeros(2) for agent in env.agents})  # unchanged and usable
    with pytest.raises(ValueError, match="requires grad"):
        env.check_action("agent_0", grad)


def test_unknown_reset_options_are_ignored_with_one_warning() -> None:
    """Gymnasium ignores unknown reset options; a typo must still be noticed (once)."""
    import warnings

    env = mapf_env.parallel_env(n_agents=2, max_cycles=5)
    with pytest.warns(UserWarning, match=r"reset options \['agent_postions'\] are ignored: "
                                         r"navigation_v0 reads only \['agent_positions', "
                                         r"'goal_positions'\]"):
        first, _ = env.reset(seed=3, options={"agent_postions": [[0, 0], [0.5, 0.5]]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again, _ = env.reset(seed=3, options={"agent_postions": [[0, 0], [0.5, 0.5]]})
        plain, _ = env.reset(seed=3)
    assert all(np.array_equal(first[a], plain[a]) and np.array_equal(again[a], plain[a])
               for a in plain)  # still ignored
