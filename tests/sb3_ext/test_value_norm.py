"""ValueNorm (sb3_ext.value_norm): its statistics, the value head, and ThesisPolicy with it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_ext.policies import ThesisPolicy
from sb3_ext.value_norm import NormalizedValueHead, ValueNorm

OBS = spaces.Box(-np.inf, np.inf, (14,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def _mean_std(norm: ValueNorm) -> tuple[float, float]:
    mean, std = norm.mean_std()
    return float(mean), float(std)


def test_statistics_after_known_returns() -> None:
    norm = ValueNorm(beta=0.5)
    norm.update(th.tensor([1.0, 2.0, 3.0, 4.0]))
    # one batch: the debiasing term makes them that batch's mean and (population) variance
    mean, std = _mean_std(norm)
    assert mean == pytest.approx(2.5, abs=1e-12) and std**2 == pytest.approx(1.25, abs=1e-12)
    assert float(norm.debiasing_term) == pytest.approx(1 - 0.5**4)
    norm.update(th.tensor([[10.0], [10.0]]))  # any shape: every element is one sample
    # per-sample decay: the first batch now weighs (1 - β⁴)·β² = 15/64, the second 1 - β² = 48/64
    expected_mean = (15 * 2.5 + 48 * 10.0) / 63
    expected_square = (15 * 7.5 + 48 * 100.0) / 63  # 7.5 = mean of 1, 4, 9, 16
    mean, std = _mean_std(norm)
    assert mean == pytest.approx(expected_mean, abs=1e-12)  # 8.214...
    assert std**2 == pytest.approx(expected_square - expected_mean**2, abs=1e-10)  # 10.50...
    assert float(norm.debiasing_term) == pytest.approx(63 / 64)


def test_statistics_have_a_floor_and_start_at_zero_mean() -> None:
    norm = ValueNorm()
    assert _mean_std(norm) == (0.0, pytest.approx(0.1))  # before any update: σ = √1e-2
    norm.update(th.full((100,), -3.0))  # constant returns: the variance floor, not 0
    mean, std = _mean_std(norm)
    assert mean == pytest.approx(-3.0) and std == pytest.approx(0.1)
    with pytest.raises(ValueError, match="at least one return"):
        norm.update(th.zeros(0))
    with pytest.raises(ValueError, match=r"beta must be in \(0, 1\)"):
        ValueNorm(beta=1.0)


def test_normalize_and_denormalize_are_inverse_and_keep_the_dtype() -> None:
    norm = ValueNorm()
    norm.update(th.tensor([-20.0, 0.0, 4.0, 100.0]))
    mean, std = _mean_std(norm)
    values = th.tensor([[-7.0], [1.5], [250.0]])
    normalized = norm.normalize(values)
    assert normalized.dtype == th.float32
    np.testing.assert_allclose(normalized.numpy(), (values.numpy() - mean) / std, rtol=1e-6)
    th.testing.assert_close(norm.denormalize(normalized), values)


def test_the_head_is_a_value_layer_with_statistics() -> None:
    th.manual_seed(3)
    plain = nn.Linear(8, 1)
    th.manual_seed(3)
    head = NormalizedValueHead(8)
    # the same parameters from the same draws, and SB3's init treats it as a Linear
    assert isinstance(head, nn.Linear)
    assert th.equal(head.weight, plain.weight) and th.equal(head.bias, plain.bias)
    assert list(head.state_dict()) == ["weight", "bias", "value_norm.running_mean",
                                       "value_norm.running_mean_sq",
                                       "value_norm.debiasing_term"]
    assert [name for name, _ in head.named_parameters()] == ["weight", "bias"]
    head.value_norm.update(th.tensor([10.0, 30.0]))  # μ = 20, σ = 10
    latent = th.randn(5, 8)
    raw = plain(latent)
    th.testing.assert_close(head(latent), raw * 10.0 + 20.0)
    with head.normalized_outputs():
        th.testing.assert_close(head(latent), raw)
    th.testing.assert_close(head(latent), raw * 10.0 + 20.0)
    with pytest.raises(RuntimeError), head.normalized_outputs():  # restored on errors too
        raise RuntimeError
    assert not head.normalized_output


def _policy(value_norm: bool) -> ThesisPolicy:
    th.manual_seed(0)
    return ThesisPolicy(OBS, ACT, lambda _: 3e-4, width=16, value_norm=value_norm)


def test_thesis_policy_with_value_norm() -> None:
    plain, normed = _policy(False), _policy(True)
    assert type(plain.value_net) is nn.Linear and isinstance(normed.value_net,
                                                              NormalizedValueHead)
    # same initial weights (SB3's orthogonal init included); the statistics come on top
    weights = plain.state_dict()
    state = normed.state_dict()
    assert set(state) - set(weights) == {f"value_net.value_norm.{name}" for name in (
        "running_mean", "running_mean_sq", "debiasing_term")}
    assert all(th.equal(state[k], v) for k, v in weights.items())
    assert sum(p.numel() for p in normed.parameters()) == sum(
        p.numel() for p in plain.parameters())  # the optimizer never sees the statistics
    assert normed._get_constructor_parameters()["value_norm"] is True

    normed.value_net.value_norm.update(th.tensor([-40.0, 0.0]))  # μ = -20, σ = 20
    obs = th.randn(6, 14)
    raw = plain.predict_values(obs)
    th.testing.assert_close(normed.predict_values(obs), raw * 20.0 - 20.0)
    _, values, _ = normed(obs)  # what rollouts store: denormalized
    th.testing.assert_close(values, raw * 20.0 - 20.0)
    actions = th.zeros(6, 2)
    with normed.value_net.normalized_outputs():  # what the update trains on
        values, log_prob, _ = normed.evaluate_actions(obs, actions)
    th.testing.assert_close(values, raw)
    th.testing.assert_close(log_prob, plain.evaluate_actions(obs, actions)[1])
    assert math.isclose(float(normed.value_net.value_norm.mean_std()[1]), 20.0)
