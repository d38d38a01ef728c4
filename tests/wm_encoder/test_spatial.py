"""The shared feature-map sampler, the local ground truth from the map, and the spatial probe.

The probe is checked where its answer is known: features that ARE the local occupancy give
R² near 1, random features near 0 (or below).
"""

from __future__ import annotations

import numpy as np
import pytest

import sb3_ext.map_to_latent as map_to_latent
from wm_encoder import probe, spatial


def test_sb3_ext_samples_with_the_shared_functions() -> None:
    assert map_to_latent.sample_bilinear is spatial.sample_bilinear
    assert map_to_latent.feature_coordinates is spatial.feature_coordinates


def test_disc_means_counts_the_pixels_within_the_radius() -> None:
    maps = np.zeros((2, 16, 16, 3), np.uint8)
    maps[0, 4, 4, 0] = 255  # one robot pixel, centre (4.5, 4.5)
    maps[1, :, 8:, 2] = 255  # right half obstacle
    rows, cols = np.array([4.5, 4.5, 8.0]), np.array([4.5, 12.0, 8.0])
    out = spatial.disc_means(maps, np.array([0, 0, 1]), rows, cols, radius_px=1.0)
    # radius 1 around a pixel centre: that pixel and its 4 neighbours
    assert out[0].tolist() == [pytest.approx(1 / 5), 0.0]
    assert out[1].tolist() == [0.0, 0.0]
    # on the boundary between columns 7 and 8: half of the disc's pixels are obstacle
    assert out[2, 1] == pytest.approx(0.5)
    # near the edge only the pixels inside the map count
    corner = spatial.disc_means(np.full((1, 8, 8, 3), 255, np.uint8), np.array([0]),
                                np.array([0.0]), np.array([0.0]), radius_px=3.0)
    assert corner.tolist() == [[1.0, 1.0]]


def _blobs(count: int, rng: np.random.Generator) -> np.ndarray:
    """Maps with random robot squares and obstacle boxes."""
    maps = np.zeros((count, 64, 64, 3), np.uint8)
    for m in range(count):
        for r, c in rng.integers(0, 60, size=(rng.integers(2, 30), 2)):
            maps[m, r:r + 3, c:c + 3, 0] = 255
        r, c = rng.integers(0, 48, size=2)
        maps[m, r:r + rng.integers(4, 16), c:c + rng.integers(4, 16), 2] = 255
    return maps


def _truth_as_features(maps: np.ndarray) -> np.ndarray:
    """(B, 64, 64, 2) 'features': the local means at every pixel centre, one cell per pixel."""
    count = len(maps)
    grid = (np.arange(64) + 0.5)
    rows, cols = (a.ravel() for a in np.meshgrid(grid, grid, indexing="ij"))
    scene = np.repeat(np.arange(count), 64 * 64)
    local = spatial.disc_means(maps, scene, np.tile(rows, count), np.tile(cols, count),
                               probe.LOCAL_RADIUS_PX)
    return local.reshape(count, 64, 64, 2).astype(np.float32)


def test_spatial_probe_is_one_for_the_truth_and_zero_for_noise(
        monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    maps = _blobs(24, rng)
    # a 64 x 64 feature map, cell j centred on pixel j (origin 0.5, 1 px apart)
    truth = _truth_as_features(maps)
    f, local = probe.spatial_samples(truth, maps, np.random.default_rng(1), points_per_frame=40)
    assert f.shape == (24 * 40, 2) and local.shape == (24 * 40, 2)
    fit, test = slice(0, 600), slice(600, None)
    for k in range(2):
        r2 = probe._ridge_r2(f[fit].astype(float), local[fit, k], f[test].astype(float),
                             local[test, k])
        assert r2 > 0.97, (k, r2)  # bilinear between pixel centres: nearly the truth itself
    noise = np.random.default_rng(2).normal(size=(24, 8, 8, 16)).astype(np.float32)
    f, local = probe.spatial_samples(noise, maps, np.random.default_rng(1), points_per_frame=40)
    for k in range(2):
        r2 = probe._ridge_r2(f[fit].astype(float), local[fit, k], f[test].astype(float),
                             local[test, k])
        assert r2 < 0.1, (k, r2)


def test_per_group_r2_scores_each_group_with_one_fit() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 3))
    y = x[:, 0] * 2.0
    groups = np.where(np.arange(400) % 2, "rooms", "open")
    y_test = y.copy()
    y_test[groups == "rooms"] = rng.normal(size=200)  # unrelated to x in one group
    pooled, per = probe._ridge_r2_groups(x, y, x, y_test, groups)
    assert per["open"] > 0.99 and per["rooms"] < 0.0
    assert per["rooms"] < pooled < per["open"]
    _, constant = probe._ridge_r2_groups(x, y, x, np.zeros(400), groups)
    assert np.isnan(constant["open"])  # no variation: no R²
