"""h rescaled to the local observation's total variance (sb3_ext.latent_normalization)."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from sb3_ext.latent_normalization import LatentNormalization, fit_latent_normalization
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.representations import DownsampledMap


def _replay(n_agents: int, seed: int, episodes: int, steps: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """The fit's own data: (local observations, maps) of its random-policy episodes."""
    env = mapf_env.parallel_env(n_agents=n_agents)
    rng = np.random.default_rng(seed)
    local, maps = [], []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        for _ in range(steps):
            obs, *_ = env.step({a: rng.uniform(-1.0, 1.0, 2) for a in env.agents})
            local.append(np.stack([obs[a] for a in env.possible_agents]))
            maps.append(env.state())
    return np.concatenate(local), np.stack(maps)


def test_fit_matches_the_total_variance_of_the_observation_and_is_deterministic() -> None:
    raw = MapToLatent(DownsampledMap(cells=4))
    fitted = fit_latent_normalization(raw, 5, seed=3, episodes=2, steps=20)
    assert fitted == fit_latent_normalization(raw, 5, seed=3, episodes=2, steps=20)
    assert fitted != fit_latent_normalization(raw, 5, seed=4, episodes=2, steps=20)
    local, maps = _replay(5, 3, 2, 20)
    h = MapToLatent(DownsampledMap(cells=4), normalization=fitted).encode_maps(maps)
    np.testing.assert_allclose(h.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(h.var(axis=0).sum(), local.var(axis=0).sum(), rtol=1e-4)
    # the relative structure is kept: normalized h is an affine map of raw h
    np.testing.assert_allclose(h, (raw.encode_maps(maps) - np.float32(fitted.shift))
                               * np.float32(fitted.scale), rtol=1e-6, atol=1e-7)


def test_round_trip_and_bad_values() -> None:
    normalization = LatentNormalization((0.5, -1.0), 2.0)
    assert LatentNormalization.from_dict(normalization.to_dict()) == normalization
    np.testing.assert_array_equal(normalization.apply(np.array([[1.5, 1.0]], np.float32)),
                                  [[2.0, 4.0]])
    with pytest.raises(ValueError, match="scale must be a finite number > 0"):
        LatentNormalization((0.0,), 0.0)
    with pytest.raises(ValueError, match="shift must be"):
        LatentNormalization((float("nan"),), 1.0)
    with pytest.raises(ValueError, match="needs 'shift'"):
        LatentNormalization.from_dict({"scale": 1.0})
    with pytest.raises(ValueError, match="normalization has 2 dimensions"):
        MapToLatent(DownsampledMap(cells=4), normalization=normalization)
