"""Controllers (mapf_experiment.controllers): B scenes per call, the world-model ablations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mapf_env
from mapf_env.rollout import random_policy
from mapf_experiment.batch_controller import Controller
from mapf_experiment.controllers import (
    HeuristicBatchController,
    RandomBatchController,
    TrainedBatchController,
    controller_from_spec,
)
from sb3_ext.config import PPOConfig
from sb3_ext.training import train
from tests.mapf_experiment.actors import SMALL_MAP, D, make_actor

MAP_OPTIONS = {"map_resolution": SMALL_MAP}


def scenes(n_agents: int, seeds: list[int], **options) -> tuple[list[np.ndarray], np.ndarray]:
    """(observations of each scene, their maps (B, S, S, 3)) after reset(seed)."""
    observations, maps = [], []
    for seed in seeds:
        env = mapf_env.parallel_env(n_agents=n_agents, **options)
        obs, _ = env.reset(seed=seed)
        observations.append(np.stack([obs[a] for a in env.possible_agents]))
        maps.append(env.state())
    return observations, np.stack(maps)


def test_random_draws_per_episode_like_random_policy() -> None:
    observations, _ = scenes(4, [1, 2, 3])
    controller = RandomBatchController()
    assert isinstance(controller, Controller) and not controller.needs_maps
    controller.start([10, 11, 12])
    first = controller.act(observations, None)
    second = controller.act([observations[0], None, observations[2]], None)
    assert second[1] is None
    for k, seed in enumerate([10, 11, 12]):
        policy = random_policy(np.random.default_rng(seed))
        np.testing.assert_array_equal(first[k], policy(observations[k]))
        if k != 1:
            np.testing.assert_array_equal(second[k], policy(observations[k]))
    controller.start([12])  # the same episode alone: the same draws
    np.testing.assert_array_equal(controller.act(observations[2:], None)[0], first[2])


def test_heuristic_acts_on_all_scenes_in_one_call() -> None:
    observations, _ = scenes(5, [1, 2, 3])
    controller = HeuristicBatchController({"n_agents": 5, "max_cycles": 9})
    controller.start([0, 1, 2])
    reference = mapf_env.HeuristicController(mapf_env.NavigationConfig())
    calls = []
    act_batch = controller.heuristic.act_batch
    controller.heuristic.act_batch = lambda obs: calls.append(len(obs)) or act_batch(obs)
    actions = controller.act([observations[0], None, observations[2]], None)
    assert calls == [10] and actions[1] is None
    for k in (0, 2):
        assert actions[k].dtype == np.float32
        np.testing.assert_array_equal(actions[k], reference.act_batch(observations[k]))
    controller.check_env(mapf_env.parallel_env(n_agents=2))
    with pytest.raises(ValueError, match=r"lidar_range = \(12, 0\.1\), the env has \(8"):
        controller.check_env(mapf_env.parallel_env(n_agents=2, n_lidar_rays=8))
    with pytest.raises(ValueError, match="config_or_options"):
        HeuristicBatchController("heuristic")  # type: ignore[arg-type]


WORLD_MODEL = ("wm-mappo", "wm-local")
LOCAL_OPTIONS = {**MAP_OPTIONS, "observe_position": True}


@pytest.mark.parametrize(("layout", "encoder"), [("ippo", ""), ("mappo", ""),
                                                 ("wm-mappo", "pooled"), ("wm-mappo", "conv"),
                                                 ("wm-local", "pooled"), ("wm-local", "conv")])
def test_trained_real_equals_the_actor_per_scene(layout: str, encoder: str) -> None:
    actor = make_actor(layout, encoder)
    options = {"wm-mappo": MAP_OPTIONS, "wm-local": LOCAL_OPTIONS}.get(layout, {})
    observations, maps = scenes(3, [4, 5, 6], **options)
    controller = TrainedBatchController(actor, layout)
    assert controller.needs_maps == (layout in WORLD_MODEL)
    controller.check_env(mapf_env.parallel_env(n_agents=9, **options))
    controller.start([0, 1, 2])
    forwards = []
    act_inputs = actor.act_inputs
    actor.act_inputs = lambda x, **kw: forwards.append(len(x)) or act_inputs(x, **kw)
    actions = controller.act(observations, maps if controller.needs_maps else None)
    assert forwards == [9]  # one actor forward for the 3 scenes' 9 agents
    for k in range(3):
        state_map = maps[k] if layout in WORLD_MODEL else None
        assert actions[k].shape == (3, 2) and actions[k].dtype == np.float32
        np.testing.assert_allclose(actions[k], actor(observations[k], state_map), atol=1e-6)
    alone = TrainedBatchController(actor, layout)  # a scene's actions do not depend on the batch
    alone.start([1])
    lone = alone.act(observations[1:2], maps[1:2] if controller.needs_maps else None)[0]
    if encoder == "conv":  # the encoder's rounding changes with the batch size (~1e-7)
        np.testing.assert_allclose(lone, actions[1], rtol=0, atol=1e-6)
    else:
        np.testing.assert_array_equal(lone, actions[1])


def test_ablations_of_h() -> None:
    actor = make_actor("wm-mappo")
    map_to_h = actor.map_to_h
    observations, maps = scenes(3, [4, 5, 6], **MAP_OPTIONS)
    real, zeros, shuffled = (TrainedBatchController(actor, "wm", mode)
                             for mode in ("real", "zeros", "shuffled"))
    assert (real.needs_maps, zeros.needs_maps, shuffled.needs_maps) == (True, False, True)
    for controller in (real, zeros, shuffled):
        controller.start([0, 1, 2])
    calls, maps_encoded = map_to_h.n_calls, map_to_h.n_maps
    playing = [observations[0], None, observations[2]]
    real_actions = real.act(playing, maps)
    assert (map_to_h.n_calls - calls, map_to_h.n_maps - maps_encoded) == (1, 2)
    zero_actions = zeros.act(playing, None)
    assert map_to_h.n_calls - calls == 1  # "zeros" never calls the encoder
    shuffled_actions = shuffled.act(playing, maps)
    assert map_to_h.n_calls - calls == 2
    h = map_to_h.encode_maps(maps)
    for k in (0, 2):
        rows = np.concatenate
        np.testing.assert_array_equal(
            zero_actions[k], actor.act_inputs(rows([observations[k], np.zeros((3, 48))], 1),
                                              float64=True))
        # scene k reads scene k+1's map; scene 2 reads scene 0's; scene 1 (finished) is
        # still in the pool: scene 0 gets its final map
        source = (k + 1) % 3
        np.testing.assert_allclose(shuffled_actions[k], actor(observations[k], maps[source]),
                                   atol=1e-6)
        np.testing.assert_allclose(
            shuffled_actions[k],
            actor.act_inputs(rows([observations[k], np.repeat(h[source:source + 1], 3, 0)],
                                  1), float64=True), atol=1e-6)
        assert not np.allclose(shuffled_actions[k], real_actions[k], atol=1e-4)
        assert not np.allclose(zero_actions[k], real_actions[k], atol=1e-4)
    assert shuffled_actions[1] is None and zero_actions[1] is None


def test_ablations_of_wm_local_take_f_with_h() -> None:
    actor = make_actor("wm-local")
    observations, maps = scenes(3, [4, 5, 6], **LOCAL_OPTIONS)
    zeros, shuffled = (TrainedBatchController(actor, "wl", mode) for mode in ("zeros", "shuffled"))
    for controller in (zeros, shuffled):
        controller.start([0, 1, 2])
    calls = actor.map_to_h.n_calls
    zero_actions = zeros.act(observations, None)
    shuffled_actions = shuffled.act(observations, maps)
    assert actor.map_to_h.n_calls - calls == 1  # one call for the 3 scenes, none for zeros
    width = actor.input_dim - actor.obs_dim
    for k in range(3):
        inputs = np.concatenate([observations[k], np.zeros((3, width))], axis=1)
        np.testing.assert_array_equal(zero_actions[k], actor.act_inputs(inputs, float64=True))
        source = (k + 1) % 3  # the other scene's map, sampled at this scene's own positions
        context = actor.context_rows(maps[source:source + 1], observations[k], np.zeros(3, int))
        inputs = np.concatenate([observations[k], context], axis=1)
        np.testing.assert_allclose(shuffled_actions[k], actor.act_inputs(inputs, float64=True),
                                   atol=1e-6)
        assert not np.allclose(shuffled_actions[k], actor(observations[k], maps[k]), atol=1e-4)


def test_bad_controllers_are_refused() -> None:
    wm, ippo = make_actor("wm-mappo"), make_actor("ippo")
    with pytest.raises(ValueError, match=r"actor must be an sb3_ext\.evaluate\.ActorPolicy"):
        TrainedBatchController(ippo.policy, "ippo")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="name must be a non-empty str"):
        TrainedBatchController(ippo, "")
    with pytest.raises(ValueError, match=r"h_mode must be one of \['real', 'zeros', 'shuffled'\]"):
        TrainedBatchController(wm, "wm", "noise")
    with pytest.raises(ValueError, match=r"needs a 'wm-mappo' or 'wm-local' actor; this one "
                                         r"is 'ippo'"):
        TrainedBatchController(ippo, "ippo", "zeros")
    with pytest.raises(ValueError, match=r"batches of >= 2 scenes"):
        TrainedBatchController(wm, "wm", "shuffled").start([0])
    with pytest.raises(ValueError, match=r"obs_dim=14.*size 18"):
        TrainedBatchController(ippo, "ippo").check_env(
            mapf_env.parallel_env(n_agents=2, observe_velocity=True, n_lidar_rays=14))
    with pytest.raises(ValueError, match=r"map_size=16 does not match the env's map size 64"):
        TrainedBatchController(wm, "wm").check_env(mapf_env.parallel_env(n_agents=2))
    controller = TrainedBatchController(ippo, "ippo")
    with pytest.raises(RuntimeError, match="start"):
        controller.act([np.zeros((2, D))], None)
    controller.start([0, 1])
    with pytest.raises(ValueError, match=r"one entry per scene of the batch \(2\)"):
        controller.act([np.zeros((2, D))], None)
    with pytest.raises(ValueError, match=r"\(N, 14\)"):
        controller.act([np.zeros((2, 5)), None], None)
    real = TrainedBatchController(wm, "wm")
    real.start([0, 1])
    with pytest.raises(ValueError, match="maps"):
        real.act([np.zeros((2, D)), None], None)


@pytest.fixture(scope="module")
def ippo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = PPOConfig(algo="ippo", n_agents=3, n_envs=1, n_steps=16, total_steps=48,
                       checkpoint_every=0, env_options={"max_cycles": 16})
    return train(config, tmp_path_factory.mktemp("runs") / "ippo", progress_bar=False).parent


def test_controller_from_spec(ippo_run: Path) -> None:
    assert isinstance(controller_from_spec("random"), RandomBatchController)
    heuristic = controller_from_spec("heuristic", env_options={"n_lidar_rays": 8},
                                     name="h8")
    assert isinstance(heuristic, HeuristicBatchController) and heuristic.name == "h8"
    heuristic.check_env(mapf_env.parallel_env(n_agents=2, n_lidar_rays=8))
    trained = controller_from_spec(ippo_run)
    assert isinstance(trained, TrainedBatchController) and trained.name == "ippo"
    assert trained.run_config.seed == 0 and trained.resumed_steps == ()
    observations, _ = scenes(4, [3])
    trained.start([3])
    np.testing.assert_allclose(trained.act(observations, None)[0],
                               trained.actor(observations[0]), atol=1e-6)
    with pytest.raises(ValueError, match="h_mode"):
        controller_from_spec("random", h_mode="zeros")
    with pytest.raises(ValueError, match="'wm-mappo' or 'wm-local' actor"):
        controller_from_spec(ippo_run / "model.zip", h_mode="shuffled")
    with pytest.raises(ValueError, match=r"'orca-sensor'\] nor an existing run"):
        controller_from_spec("heuristics")


def test_an_evaluation_gets_the_observation_options_a_run_was_trained_with() -> None:
    from types import SimpleNamespace

    from mapf_experiment.controllers import observation_options

    run = SimpleNamespace(run_config=SimpleNamespace(env_options={
        "lidar_history": 3, "observe_velocity": True, "observation_units": "unit",
        "collision_reward": -0.1}))
    # the observation's shape comes along (a stacked LIDAR included); the objective does not
    assert observation_options(run) == {"lidar_history": 3, "observe_velocity": True,
                                        "observation_units": "unit"}
    assert observation_options(HeuristicBatchController({"n_agents": 2})) == {}


def test_a_run_trained_with_respawn_is_evaluated_on_the_default_contact_response() -> None:
    from types import SimpleNamespace

    from mapf_experiment.controllers import observation_options

    run = SimpleNamespace(run_config=SimpleNamespace(env_options={
        "contact_response": "respawn", "contact_end_reward": -15.0, "lidar_history": 3}))
    # a training objective, not an observation option: evaluation keeps episodes as they are
    assert observation_options(run) == {"lidar_history": 3}
