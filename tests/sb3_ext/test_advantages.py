"""Advantage standardization over the rollout or per agent (sb3_ext.normalizing_ppo)."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_ext.normalizing_ppo import normalize_advantages


def _rollout() -> np.ndarray:
    """(n_steps=6, n_envs=3): agents on very different scales, as in a crowded scene."""
    rng = np.random.default_rng(0)
    return (rng.normal(size=(6, 3)) * [1.0, 50.0, 0.02] + [0.0, -30.0, 0.1]).astype(np.float32)


def test_batch_standardizes_the_whole_rollout() -> None:
    advantages = _rollout()
    out = normalize_advantages(advantages, "batch")
    assert out.shape == advantages.shape and out.dtype == np.float32
    assert abs(out.mean()) < 1e-6 and out.std(ddof=1) == pytest.approx(1.0, abs=1e-6)
    # one affine map for all: the order of the agents' advantages is kept, scales are not
    assert np.argsort(out, axis=None).tolist() == np.argsort(advantages, axis=None).tolist()
    assert out[:, 1].std() > 10 * out[:, 2].std()


def test_agent_standardizes_each_column() -> None:
    advantages = _rollout()
    out = normalize_advantages(advantages, "agent")
    np.testing.assert_allclose(out.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_allclose(out.std(axis=0, ddof=1), 1.0, atol=1e-6)
    column = advantages[:, 1].astype(np.float64)
    np.testing.assert_allclose(out[:, 1], (column - column.mean()) / (column.std(ddof=1) + 1e-8),
                               rtol=1e-6)


def test_bad_modes_and_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"over must be one of \['batch', 'agent'\], got 'none'"):
        normalize_advantages(_rollout(), "none")
    with pytest.raises(ValueError, match=r"\(n_steps, n_envs\) array"):
        normalize_advantages(_rollout().reshape(-1), "batch")
    with pytest.raises(ValueError, match="at least 2 advantages"):
        normalize_advantages(np.zeros((1, 4), np.float32), "agent")
