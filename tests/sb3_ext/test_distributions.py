"""TanhNormal: change-of-variables log-density against float64, float32 edge cases, API."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_ext.distributions import (
    ACTION_EPS,
    LOG_STD_MAX,
    LOG_STD_MIN,
    TanhNormal,
    log_one_minus_tanh_squared,
)


def _gaussian_log_prob64(u: np.ndarray, mean: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    z = (u - mean) / np.exp(log_std)
    return -0.5 * z**2 - log_std - 0.5 * np.log(2.0 * np.pi)


def _params(batch: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    generator = th.Generator().manual_seed(seed)
    mean = 6.0 * th.rand(batch, 2, generator=generator) - 3.0
    log_std = 2.0 * th.rand(batch, 2, generator=generator) - 1.0
    return mean, log_std


def _u_grid(batch: int, seed: int = 1) -> th.Tensor:
    """Random u in [-12, 12] plus the saturating extremes."""
    generator = th.Generator().manual_seed(seed)
    u = 24.0 * th.rand(batch, 2, generator=generator) - 12.0
    u[:4] = th.tensor([[12.0, -12.0], [9.0, -9.0], [8.7, -8.7], [0.0, 1e-6]])
    return u


def test_pre_tanh_log_prob_matches_float64_reference_up_to_12() -> None:
    mean, log_std = _params(512)
    u = _u_grid(512)
    dist = TanhNormal(2).proba_distribution(mean, log_std)
    got = dist.log_prob_pre_tanh(u).numpy()
    u64, m64, s64 = (x.double().numpy() for x in (u, mean, log_std))
    # log(1 - tanh(u)^2) = -2 log cosh(u): an independent float64 formula
    expected = (_gaussian_log_prob64(u64, m64, s64) + 2.0 * np.log(np.cosh(u64))).sum(axis=1)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-4)


def test_action_log_prob_matches_float64_reference_at_the_stored_action() -> None:
    mean, log_std = _params(512)
    actions = th.tanh(_u_grid(512))  # float32: saturated entries are exactly +-1
    actions[4] = th.tensor([1.0, -1.0])
    assert (actions.abs() == 1.0).any()
    dist = TanhNormal(2).proba_distribution(mean, log_std)
    got = dist.log_prob(actions).numpy()
    a64 = np.clip(actions.double().numpy(), -1.0 + ACTION_EPS, 1.0 - ACTION_EPS)
    u64 = np.arctanh(a64)
    expected = (
        _gaussian_log_prob64(u64, mean.double().numpy(), log_std.double().numpy())
        - np.log1p(-(a64**2))
    ).sum(axis=1)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-4)


def test_action_and_pre_tanh_paths_agree_where_float32_resolves_u() -> None:
    mean, log_std = _params(256)
    u = 6.0 * th.rand(256, 2, generator=th.Generator().manual_seed(2)) - 3.0
    dist = TanhNormal(2).proba_distribution(mean, log_std)
    np.testing.assert_allclose(
        dist.log_prob(th.tanh(u)).numpy(), dist.log_prob_pre_tanh(u).numpy(), atol=2e-3
    )


def test_stable_log_det_matches_float64() -> None:
    u = th.linspace(-30.0, 30.0, 601)
    expected = -2.0 * np.log(np.cosh(u.double().numpy()))
    got = log_one_minus_tanh_squared(u).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-5)


def test_everything_is_finite_at_extreme_parameters_and_actions() -> None:
    mean = th.tensor([[20.0, -20.0], [0.0, 0.0], [12.0, -12.0], [1e-3, 5.0]], requires_grad=True)
    raw_log_std = th.tensor(
        [[-100.0, 100.0], [LOG_STD_MIN, LOG_STD_MAX], [0.0, -10.0], [50.0, -50.0]],
        requires_grad=True,
    )
    actions = th.tensor([[1.0, -1.0], [0.0, 1.0], [1.0 - ACTION_EPS, -1.0], [0.5, -0.999999]])
    dist = TanhNormal(2).proba_distribution(mean, raw_log_std)
    log_prob = dist.log_prob(actions)
    total = log_prob.sum() + dist.entropy().sum() + dist.log_prob_pre_tanh(12 * actions).sum()
    total.backward()
    assert th.isfinite(log_prob).all()
    assert th.isfinite(dist.entropy()).all()
    assert th.isfinite(mean.grad).all() and th.isfinite(raw_log_std.grad).all()
    assert th.isfinite(dist.log_prob(dist.sample())).all()


@pytest.mark.parametrize("mean_value", [0.0, 3.0, 20.0, -20.0])
def test_samples_lie_strictly_inside_the_box(mean_value: float) -> None:
    th.manual_seed(0)
    mean = th.full((4096, 2), mean_value)
    dist = TanhNormal(2).proba_distribution(mean, th.full((4096, 2), LOG_STD_MAX))
    actions = dist.sample()
    assert actions.dtype == th.float32
    assert actions.abs().max() <= 1.0 - ACTION_EPS
    assert dist.gaussian_actions is not None and dist.gaussian_actions.shape == actions.shape


def test_log_prob_is_bitwise_reproducible_from_the_stored_action() -> None:
    """The rollout log-prob and the update log-prob see the same float32 action."""
    th.manual_seed(0)
    mean = th.full((1024, 2), 8.0)
    dist = TanhNormal(2).proba_distribution(mean, th.full((1024, 2), 1.0))
    actions, rollout_log_prob = dist.log_prob_from_params(mean, th.full((1024, 2), 1.0))
    stored = th.as_tensor(actions.numpy().astype(np.float32))  # SB3's numpy rollout buffer
    update_log_prob = TanhNormal(2).proba_distribution(mean, th.ones(1024, 2)).log_prob(stored)
    assert th.equal(rollout_log_prob, update_log_prob)


def test_mode_is_tanh_of_the_mean() -> None:
    mean = th.tensor([[0.3, -2.0], [10.0, -0.0]])
    dist = TanhNormal(2).proba_distribution(mean, th.zeros(2, 2))
    assert th.equal(dist.mode(), th.tanh(mean))
    assert th.equal(dist.get_actions(deterministic=True), th.tanh(mean))
    assert th.equal(
        dist.actions_from_params(mean, th.zeros(2, 2), deterministic=True), th.tanh(mean)
    )


def test_log_std_is_clamped() -> None:
    log_std = th.tensor([[-100.0, 100.0], [0.5, LOG_STD_MIN - 1e-3]])
    dist = TanhNormal(2).proba_distribution(th.zeros(2, 2), log_std)
    expected = th.tensor([[LOG_STD_MIN, LOG_STD_MAX], [0.5, LOG_STD_MIN]]).exp()
    th.testing.assert_close(dist.distribution.stddev, expected)


def test_entropy_is_the_pre_tanh_gaussian_entropy() -> None:
    log_std = th.tensor([[0.0, -1.0], [1.0, 2.0]])
    dist = TanhNormal(2).proba_distribution(th.zeros(2, 2), log_std)
    expected = (0.5 + 0.5 * np.log(2 * np.pi) + log_std).sum(dim=1)
    th.testing.assert_close(dist.entropy(), expected)


def test_proba_distribution_net_makes_mean_and_log_std_heads() -> None:
    mean_net, log_std_net = TanhNormal(2).proba_distribution_net(latent_dim=16, log_std_init=-0.5)
    latent = th.randn(3, 16)
    assert mean_net(latent).shape == (3, 2) and log_std_net(latent).shape == (3, 2)
    assert th.equal(log_std_net.bias, th.full((2,), -0.5))
