"""The per-agent observation layouts (sb3_ext.observations) and the DownsampledMap encoder."""

from __future__ import annotations

import warnings

import cloudpickle
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mapf_env
from sb3_ext.algos import ALGOS
from sb3_ext.observations import (
    LayoutWrapper,
    MapEncoderLike,
    layout_slices,
    rotation_indices,
)
from sb3_ext.representations import DownsampledMap

N = 4
D = 14


class CountingMap(DownsampledMap):
    """DownsampledMap that records the batch shape of every encode call."""

    def __init__(self, cells: int = 2, map_size: int = 64) -> None:
        super().__init__(cells, map_size)
        self.calls: list[tuple[int, ...]] = []

    def encode(self, maps: np.ndarray) -> np.ndarray:
        self.calls.append(np.shape(maps))
        return super().encode(maps)


def _env(**options) -> mapf_env.NavigationEnv:
    return mapf_env.parallel_env(n_agents=N, max_cycles=20, **options)


def _wrapped(layout: str, encoder=None) -> LayoutWrapper:
    options = {"observe_position": True} if layout == "wm-local" else {}
    return LayoutWrapper(_env(**options), layout,
                         encoder if encoder is not None else CountingMap())


def _actions(env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {agent: rng.uniform(-1, 1, 2).astype(np.float32) for agent in env.possible_agents}


@pytest.mark.parametrize(("layout", "dim"), [("ippo", D), ("mappo", D + N * D),
                                             ("wm-mappo", D + 12)])
def test_shapes_and_spaces(layout: str, dim: int) -> None:
    env = _wrapped(layout)
    space = env.observation_space("agent_0")
    assert space.shape == (dim,) and space.dtype == np.float32
    assert all(env.observation_space(a) is space for a in env.possible_agents)
    base = env.env.observation_space("agent_0")
    np.testing.assert_array_equal(space.low[:D], base.low)
    np.testing.assert_array_equal(space.high[:D], base.high)
    if layout == "mappo":
        np.testing.assert_array_equal(space.low, np.tile(base.low, N + 1))
    if layout == "wm-mappo":
        assert np.all(space.low[D:] == -np.inf) and np.all(space.high[D:] == np.inf)
    observations, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        for obs in observations.values():
            assert obs.shape == (dim,) and obs.dtype == np.float32 and space.contains(obs)
        observations, *_ = env.step(_actions(env, rng))
    with pytest.raises(KeyError):
        env.observation_space("agent_99")


def test_ippo_is_the_local_observation() -> None:
    raw, env = _env(), _wrapped("ippo")
    expected, _ = raw.reset(seed=1)
    observations, _ = env.reset(seed=1)
    for agent in raw.possible_agents:
        np.testing.assert_array_equal(observations[agent], expected[agent])


def test_mappo_critic_block_is_own_first_rotation() -> None:
    raw, env = _env(), _wrapped("mappo")
    expected, _ = raw.reset(seed=2)
    observations, _ = env.reset(seed=2)
    rng = np.random.default_rng(2)
    agents = raw.possible_agents
    for _ in range(4):
        for i, agent in enumerate(agents):
            obs = observations[agent]
            np.testing.assert_array_equal(obs[:D], expected[agent])
            block = obs[D:].reshape(N, D)
            for k in range(N):
                np.testing.assert_array_equal(block[k], expected[agents[(i + k) % N]])
        actions = _actions(raw, rng)
        expected, *_ = raw.step(actions)
        observations, *_ = env.step(actions)


def test_rotation_indices() -> None:
    np.testing.assert_array_equal(rotation_indices(3), [[0, 1, 2], [1, 2, 0], [2, 0, 1]])


def test_wm_mappo_h_once_per_step_and_shared() -> None:
    encoder = CountingMap()
    env = LayoutWrapper(_env(), "wm-mappo", encoder)
    observations, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    for step in range(5):
        assert encoder.calls == [(1, 64, 64, 3)] * (step + 1)
        h = encoder.encode(env.state()[None])[0]
        encoder.calls.pop()
        for obs in observations.values():
            np.testing.assert_array_equal(obs[D:], h)
        observations, *_ = env.step(_actions(env, rng))


def test_wm_mappo_with_the_frozen_encoder() -> None:
    from wm_encoder.config import ModelConfig
    from wm_encoder.export import FrozenEncoder
    from wm_encoder.model import MapEncoder

    encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    assert isinstance(encoder, MapEncoderLike)
    env = LayoutWrapper(_env(), "wm-mappo", encoder)
    observations, _ = env.reset(seed=4)
    assert observations["agent_0"].shape == (D + encoder.latent_dim,)
    used = encoder.with_precision(env.map_to_h.precision)  # "auto": bfloat16 where native
    np.testing.assert_allclose(observations["agent_1"][D:],
                               used.encode(env.state())[0], atol=1e-6)
    exact = encoder.encode(env.state())[0]  # float32 reference
    np.testing.assert_allclose(observations["agent_1"][D:], exact,
                               atol=0.02 * np.abs(exact).max())


def test_errors() -> None:
    with pytest.raises(ValueError, match=r"algo must be one of.*ippo.*mappo.*wm-mappo"):
        LayoutWrapper(_env(), "qmix")
    with pytest.raises(ValueError, match="needs an encoder"):
        LayoutWrapper(_env(), "wm-mappo")
    with pytest.raises(ValueError, match=r"map_size=32.*size 64"):
        LayoutWrapper(_env(), "wm-mappo", DownsampledMap(map_size=32))
    with pytest.raises(ValueError, match=r"map_size=64.*size 32"):
        LayoutWrapper(_env(map_resolution=32), "wm-mappo", DownsampledMap())
    with pytest.raises(ValueError, match="context_dim"):
        layout_slices("wm-mappo", D, N)
    with pytest.raises(ValueError, match="algo must be one of"):
        layout_slices("vdn", D, N)


def test_layout_slices() -> None:
    assert layout_slices("ippo", D, N) == {"actor": slice(0, D), "critic": slice(0, D),
                                           "local": slice(0, D), "context": slice(D, D)}
    mappo = layout_slices("mappo", D, N)
    assert mappo["actor"] == slice(0, D) and mappo["critic"] == slice(D, D + N * D)
    wm = layout_slices("wm-mappo", D, N, 64)
    assert wm["actor"] == wm["critic"] == slice(0, D + 64)
    assert wm["local"] == slice(0, D) and wm["context"] == slice(D, D + 64)
    env = _wrapped("mappo")
    assert env.slices == mappo and env.observation_space("agent_0").shape == (D + N * D,)


@pytest.mark.parametrize("layout", ALGOS)
def test_parallel_api(layout: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # PettingZoo's test resets with options={"options": 1}, which the env ignores with
        # its deliberate one-time warning (mapf_env.navigation: a typo must not go unnoticed)
        warnings.filterwarnings("ignore", message=r"reset options \['options'\] are ignored")
        parallel_api_test(_wrapped(layout), num_cycles=40)


@pytest.mark.parametrize("layout", ALGOS)
def test_pickled_copy_behaves_the_same(layout: str) -> None:
    env = _wrapped(layout)
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    a, _ = env.reset(seed=5)
    b, _ = copy.reset(seed=5)
    for agent in env.possible_agents:
        np.testing.assert_array_equal(a[agent], b[agent])


def test_downsampled_map() -> None:
    encoder = DownsampledMap(cells=4)
    assert isinstance(encoder, MapEncoderLike)
    assert (encoder.latent_dim, encoder.map_size) == (48, 64)
    maps = np.zeros((2, 64, 64, 3), np.uint8)
    maps[0, :16, :16, 1] = 255  # top-left cell, goal channel
    maps[1, 32:48, :, 2] = 51  # third row of cells, walls channel
    h = encoder.encode(maps)
    assert h.shape == (2, 48) and h.dtype == np.float32
    grid = h.reshape(2, 4, 4, 3)
    assert grid[0, 0, 0, 1] == 1.0 and grid[0].sum() == 1.0
    np.testing.assert_allclose(grid[1, 2, :, 2], 0.2, rtol=1e-6)
    assert grid[1].sum() == pytest.approx(0.8)
    np.testing.assert_array_equal(encoder.encode(maps[0]), h[:1])

    with pytest.raises(ValueError, match="uint8"):
        encoder.encode(maps.astype(np.float32))
    with pytest.raises(ValueError, match="multiple"):
        DownsampledMap(cells=5)


@pytest.mark.parametrize(("cells", "map_size"), [(4, 64), (8, 64), (3, 48), (1, 16)])
def test_downsampled_map_is_the_block_mean_over_255(cells: int, map_size: int) -> None:
    maps = np.random.default_rng(cells).integers(0, 256, (5, map_size, map_size, 3), np.uint8)
    block = map_size // cells
    expected = maps.reshape(5, cells, block, cells, block, 3).mean(axis=(2, 4)) / 255.0
    h = DownsampledMap(cells, map_size).encode(maps)
    np.testing.assert_allclose(h, expected.reshape(5, -1), rtol=1e-7, atol=0)
