"""WM-local (issue 13): f, the encoder's spatial feature map sampled at each robot's position.

The sampling is checked against a brute-force per-robot lookup written independently of
`sb3_ext.map_to_latent.sample_bilinear`, and against torch's ``grid_sample``; the geometry
against where the env draws each robot and which pixels a conv cell reads; the vec env
against one encoder call per step.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import mapf_env
from mapf_env.global_map import GlobalMapRenderer
from sb3_ext.config import PPOConfig
from sb3_ext.map_to_latent import (
    MapToLatent,
    SpatialMapEncoderLike,
    check_spatial_encoder,
    feature_coordinates,
    sample_bilinear,
)
from sb3_ext.observations import LayoutWrapper
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env
from wm_encoder.config import ModelConfig
from wm_encoder.export import FrozenEncoder
from wm_encoder.model import MapEncoder, maps_to_tensor

SPATIAL_CALLS: list[int] = []  # batch sizes of CountingSpatial.encode_spatial, all copies


class CountingSpatial(DownsampledMap):
    """A DownsampledMap (8 × 8 spatial cells) recording every encoder call."""

    def __init__(self) -> None:
        super().__init__(cells=4, map_size=64, spatial_cells=8)

    def encode(self, maps: np.ndarray) -> np.ndarray:
        SPATIAL_CALLS.append(-len(maps))  # a call of encode (h only): must not happen
        return super().encode(maps)

    def encode_spatial(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        SPATIAL_CALLS.append(len(maps))
        return super().encode_spatial(maps)


class NoSpatial:
    """A MapEncoderLike without a spatial feature map."""

    latent_dim, map_size = 4, 64

    def encode(self, maps: np.ndarray) -> np.ndarray:
        return np.zeros((len(maps), 4), np.float32)


def brute_force(features: np.ndarray, scene: int, world_xy: tuple[float, float],
                half_size: float, origin_px: float) -> np.ndarray:
    """One robot's f by hand: pixel of its blob centre → cell coordinates → 4 corners."""
    side, map_size = features.shape[1], 64
    geometry = GlobalMapRenderer(resolution=map_size, half_size=half_size, agent_radius=0.02,
                         goal_radius=0.05, min_radius_px=1.0, walls=False,
                         disc_obstacles=np.zeros((0, 3)), box_obstacles=np.zeros((0, 4)))
    col_px, row_px = geometry.to_pixels(np.array(world_xy))
    cell = map_size / side
    row = min(max((row_px - origin_px) / cell, 0.0), side - 1.0)
    col = min(max((col_px - origin_px) / cell, 0.0), side - 1.0)
    out = np.zeros(features.shape[-1])
    for i in range(side):
        for j in range(side):
            weight = max(0.0, 1 - abs(row - i)) * max(0.0, 1 - abs(col - j))
            out += weight * features[scene, i, j].astype(np.float64)
    return out


def test_sampling_equals_a_brute_force_lookup() -> None:
    rng = np.random.default_rng(0)
    features = rng.normal(size=(3, 8, 8, 5)).astype(np.float32)
    half_size = 2.0  # positions are normalized: the world's size must not matter
    origin = 0.5
    # exact cell centres, the map's corners and edges (clamped), random points
    centres = [((8 * j + origin) / 32 - 1, 1 - (8 * i + origin) / 32) for i, j in
               [(0, 0), (3, 5), (7, 7), (7, 0)]]
    borders = [(-1.0, 1.0), (1.0, -1.0), (1.0, 0.3), (-0.2, -1.0), (0.0, 0.0)]
    points = np.array(centres + borders + rng.uniform(-1, 1, (20, 2)).tolist())
    scene = rng.integers(0, 3, len(points))
    rows, cols = feature_coordinates(points, 64, 8, origin)
    f = sample_bilinear(features, scene, rows, cols)
    assert f.shape == (len(points), 5) and f.dtype == np.float32
    for m, ((px, py), k) in enumerate(zip(points, scene, strict=True)):
        expected = brute_force(features, k, (px * half_size, py * half_size), half_size,
                               origin)
        np.testing.assert_allclose(f[m], expected, rtol=0, atol=1e-5)
    for m, (i, j) in enumerate([(0, 0), (3, 5), (7, 7), (7, 0)]):  # centres: exact values
        np.testing.assert_array_equal(f[m], features[scene[m], i, j])
    np.testing.assert_array_equal(f[4], features[scene[4], 0, 0])  # top-left corner, clamped
    np.testing.assert_array_equal(f[5], features[scene[5], 7, 7])  # bottom-right corner
    # torch's grid_sample reads the same: align_corners=True on cell centres, border padding
    grid = torch.tensor(np.stack([cols, rows], axis=1) / 7 * 2 - 1, dtype=torch.float64)
    sampled = torch.nn.functional.grid_sample(
        torch.from_numpy(features[scene]).double().permute(0, 3, 1, 2),
        grid[:, None, None, :], mode="bilinear", padding_mode="border", align_corners=True)
    np.testing.assert_allclose(f, sampled[:, :, 0, 0].numpy(), rtol=0, atol=1e-5)


def test_the_sampling_point_is_the_robots_own_blob() -> None:
    env = mapf_env.parallel_env(n_agents=1, half_size=1.5, observe_position=True,
                                goal_radius=0.001, min_map_radius_px=0.75)
    observations, _ = env.reset(seed=3, options={"agent_positions": [[0.4, -0.9]],
                                                 "goal_positions": [[-1.0, 1.0]]})
    robots = env.state()[..., 0].astype(np.float64)
    rows, cols = np.indices(robots.shape) + 0.5  # pixel k covers [k, k + 1)
    centre = (np.sum(rows * robots) / robots.sum(), np.sum(cols * robots) / robots.sum())
    position = observations["agent_0"][-2:]
    np.testing.assert_allclose(position, np.array([0.4, -0.9]) / 1.5, rtol=1e-6)
    row, col = feature_coordinates(position[None], 64, 64, 0.5)  # one cell per pixel
    np.testing.assert_allclose((row[0] + 0.5, col[0] + 0.5), centre, atol=0.05)


def test_frozen_encoder_cells_sit_on_their_receptive_fields() -> None:
    """enc3 cell i is centred on pixel 8i: a pixel q changes the cells with |q - 8i| <= 7."""
    torch.manual_seed(0)
    encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    assert (encoder.spatial_dim, encoder.spatial_size) == (128, 8)
    assert isinstance(encoder, SpatialMapEncoderLike)
    maps = np.zeros((2, 64, 64, 3), np.uint8)
    q = 21
    maps[1, q, q] = 255
    _, features = encoder.encode_spatial(maps)
    changed = np.abs(features[1] - features[0]).max(axis=-1) > 0
    centres = encoder.spatial_origin_px - 0.5 + 8 * np.arange(8)  # pixel index of each centre
    reads = np.abs(q - centres) <= 7
    np.testing.assert_array_equal(changed, reads[:, None] & reads[None, :])


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_encode_spatial_is_the_same_pass_as_encode(precision: str) -> None:
    torch.manual_seed(0)
    encoder = FrozenEncoder(MapEncoder(ModelConfig())).with_precision(precision)
    maps = np.random.default_rng(1).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    h, features = encoder.encode_spatial(maps)
    np.testing.assert_array_equal(h, encoder.encode(maps))
    with torch.no_grad():
        exact_h, skips = encoder.encoder.features(maps_to_tensor(maps))
    exact = skips[2].permute(0, 2, 3, 1).numpy()
    assert features.shape == (3, 8, 8, 128) and features.dtype == np.float32
    tolerance = 0 if precision == "float32" else 0.02 * np.abs(exact).max()
    np.testing.assert_allclose(features, exact, rtol=0, atol=tolerance)
    np.testing.assert_allclose(h, exact_h.numpy(), rtol=0, atol=tolerance)


def test_downsampled_map_spatial_output() -> None:
    encoder = DownsampledMap(cells=2, spatial_cells=4)
    maps = np.zeros((1, 64, 64, 3), np.uint8)
    maps[0, 16:32, 48:, 0] = 255  # spatial cell (1, 3)
    h, features = encoder.encode_spatial(maps)
    np.testing.assert_array_equal(h, encoder.encode(maps))
    assert features.shape == (1, 4, 4, 3) and features[0, 1, 3, 0] == 1.0
    assert features.sum() == 1.0 and encoder.spatial_origin_px == 8.0
    # a robot at the centre of that block reads exactly it
    rows, cols = feature_coordinates(np.array([[0.75, 0.25]]), 64, 4, 8.0)
    assert (rows[0], cols[0]) == (1.0, 3.0)


def test_encode_local_is_one_call_and_normalizes_both() -> None:
    from sb3_ext.latent_normalization import LatentNormalization

    torch.manual_seed(0)
    encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    maps = np.random.default_rng(2).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    positions = np.array([[0.1, 0.2], [-0.5, 0.9], [1.0, -1.0]], np.float32)
    scene = np.array([1, 0, 1])
    raw = MapToLatent(encoder, precision="float32")
    h, f = raw.encode_local(maps, positions, scene)
    assert raw.n_calls == 1 and raw.n_maps == 2
    h_ref, features = encoder.encode_spatial(maps)
    np.testing.assert_array_equal(h, h_ref)
    np.testing.assert_array_equal(
        f, sample_bilinear(features, scene, *feature_coordinates(positions, 64, 8, 0.5)))
    normalized = MapToLatent(encoder, precision="float32",
                             normalization=LatentNormalization((1.0,) * 64, 2.0),
                             spatial_normalization=LatentNormalization((0.5,) * 128, 3.0))
    h2, f2 = normalized.encode_local(maps, positions, scene)
    np.testing.assert_allclose(h2, (h - 1.0) * 2.0, rtol=1e-6)
    np.testing.assert_allclose(f2, (f - 0.5) * 3.0, rtol=1e-6)
    with pytest.raises(ValueError, match="scene"):
        raw.encode_local(maps, positions, np.array([0, 2, 1]))
    with pytest.raises(ValueError, match="positions"):
        raw.encode_local(maps, positions[:, :1], scene)
    with pytest.raises(ValueError, match="spatial_dim"):
        MapToLatent(NoSpatial(), spatial_normalization=LatentNormalization((0.0,), 1.0))


def test_vec_env_one_call_per_step_and_f_at_each_robot() -> None:
    SPATIAL_CALLS.clear()
    options = {"observe_position": True, "max_cycles": 4}
    venv = make_mapf_vec_env("wm-local", 3, 2, env_options=options, encoder=CountingSpatial(),
                             seed=1)
    D, F, L = 16, 3, 48  # noqa: N806
    assert (venv.obs_dim, venv.spatial_dim, venv.context_dim) == (D, F, L)
    assert venv.observation_space.shape == (D + F + L,)
    assert venv.slices["spatial"] == slice(D, D + F)
    assert venv.slices["h"] == slice(D + F, D + F + L)
    scenes = [markov.par_env for markov in venv.venv.venv.vec_envs]
    observations = venv.reset()
    rng = np.random.default_rng(0)
    terminal = []
    for _ in range(6):
        maps = np.stack([scene.env.state() for scene in scenes])
        positions = np.concatenate([scene.env.unwrapped._world.positions for scene in scenes])
        reference = DownsampledMap(cells=4, spatial_cells=8)  # not counted
        h, features = reference.encode_spatial(maps)
        for row, (x, y) in enumerate(positions):
            scene = row // 3
            np.testing.assert_allclose(observations[row, D - 2:D], (x, y), rtol=1e-6)
            np.testing.assert_allclose(
                observations[row, D:D + F],
                brute_force(features, scene, (x, y), 1.0, reference.spatial_origin_px),
                rtol=0, atol=1e-5)
            np.testing.assert_array_equal(observations[row, D + F:], h[scene])
        observations, _, _, infos = venv.step(rng.uniform(-1, 1, (6, 2)).astype(np.float32))
        terminal += [info["terminal_observation"] for info in infos
                     if "terminal_observation" in info]
    venv.close()
    assert len(terminal) == 6 and not np.isnan(np.stack(terminal)).any()
    # one call per reset/step for both scenes (+1 terminal map per scene that ended)
    assert SPATIAL_CALLS == [2, 2, 2, 2, 4, 2, 2]


def test_batched_equals_per_scene_encoding() -> None:
    def run(batch_maps: bool) -> list[np.ndarray]:
        venv = make_mapf_vec_env("wm-local", 3, 3, env_options={"observe_position": True,
                                                                "max_cycles": 5},
                                 encoder=DownsampledMap(cells=4, spatial_cells=8), seed=4,
                                 batch_maps=batch_maps)
        out = [venv.reset()]
        rng = np.random.default_rng(1)
        for _ in range(8):
            observations, _, _, infos = venv.step(rng.uniform(-1, 1, (9, 2)).astype(np.float32))
            out += [observations] + [info["terminal_observation"] for info in infos
                                     if "terminal_observation" in info]
        venv.close()
        return out

    for a, b in zip(run(True), run(False), strict=True):
        assert not np.isnan(a).any()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_bad_input_names_the_option() -> None:
    env = mapf_env.parallel_env(n_agents=2, observe_position=True)
    with pytest.raises(ValueError, match=r"algo 'wm-local' needs an encoder with a spatial"
                                         r".*NoSpatial lacks \['spatial_dim'"):
        LayoutWrapper(env, "wm-local", NoSpatial())
    with pytest.raises(ValueError, match="algo 'wm-local' needs an encoder with a spatial"):
        LayoutWrapper(env, "wm-local", MapToLatent(NoSpatial()))
    with pytest.raises(ValueError, match="observe_position=True"):
        LayoutWrapper(mapf_env.parallel_env(n_agents=2), "wm-local", DownsampledMap())
    LayoutWrapper(env, "wm-mappo", NoSpatial())  # wm-mappo needs no spatial output
    assert check_spatial_encoder(MapToLatent(DownsampledMap()), "x").spatial_dim == 3
    with pytest.raises(ValueError, match="algo 'wm-local' needs encoder_path"):
        PPOConfig(algo="wm-local")
    with pytest.raises(ValueError, match=r"env_options\['observe_position'\] = True"):
        PPOConfig(algo="wm-local", encoder_path="e.pt",
                  env_options={"observe_position": False})
    config = PPOConfig(algo="wm-local", encoder_path="e.pt", env_options={"max_cycles": 9})
    assert config.env_options == {"max_cycles": 9, "observe_position": True}
    assert PPOConfig.from_dict(config.to_dict()) == config
