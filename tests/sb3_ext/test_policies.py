"""Fig 5.2 network and ThesisPolicy: shapes, residual, slices, init, PPO ratio, saving."""

from __future__ import annotations

from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import mapf_env  # noqa: F401  (registers mapf_env/Navigation-v0)
from sb3_ext.distributions import ACTION_EPS, TanhNormal
from sb3_ext.networks import ThesisMlpExtractor, ThesisTrunk
from sb3_ext.policies import ThesisPolicy

D = 14  # local observation of mapf_env
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)


def _policy(obs_size: int, **kwargs) -> ThesisPolicy:
    observations = spaces.Box(-np.inf, np.inf, (obs_size,), np.float32)
    return ThesisPolicy(observations, ACTIONS, lambda _: 3e-4, **kwargs)


# --- network -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("context_dim", "width", "out_dim"), [(0, 64, 64), (0, 32, 32), (48, 64, 96)]
)
def test_trunk_shapes(context_dim: int, width: int, out_dim: int) -> None:
    trunk = ThesisTrunk(D, context_dim, width)
    assert trunk.out_dim == out_dim and trunk.in_dim == D + context_dim
    assert trunk.fc1.out_features == (context_dim or width)
    assert trunk(th.randn(5, D + context_dim)).shape == (5, out_dim)
    with pytest.raises(ValueError, match="last axis"):
        trunk(th.randn(5, D + context_dim + 1))


def test_trunk_computes_the_documented_residual() -> None:
    trunk = ThesisTrunk(D, 8)
    x = th.randn(7, D + 8)
    act = th.nn.functional.leaky_relu
    z = th.cat((act(trunk.fc1(x[:, :D])), x[:, D:]), dim=1)
    th.testing.assert_close(trunk(x), act(trunk.fc3(act(trunk.fc2(z))) + z))


@pytest.mark.parametrize("context_dim", [0, 8])
def test_in_place_trunk_has_the_out_of_place_values_and_gradients(context_dim: int) -> None:
    trunk = ThesisTrunk(D, context_dim, width=16)
    x = th.randn(9, D + context_dim, requires_grad=True)
    x_before = x.detach().clone()
    act = th.nn.functional.leaky_relu

    def reference(inputs: th.Tensor) -> th.Tensor:
        embedded = act(trunk.fc1(inputs[:, :D]))
        z = th.cat((embedded, inputs[:, D:]), dim=1) if context_dim else embedded
        return act(trunk.fc3(act(trunk.fc2(z))) + z)

    weights = th.randn(9, trunk.out_dim)
    grads = th.autograd.grad((trunk(x) * weights).sum(), [x, *trunk.parameters()])
    expected = th.autograd.grad((reference(x) * weights).sum(), [x, *trunk.parameters()])
    assert th.equal(x.detach(), x_before)  # the input is never written to
    for got, want in zip(grads, expected, strict=True):
        th.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
    assert all(layer.inplace for layer in (trunk.act1, trunk.act2, trunk.act3))
    assert not hasattr(ThesisTrunk(D, 0, 8, th.nn.Tanh).act1, "inplace")  # no such option


def test_residual_passes_the_input_through_when_the_layers_are_zero() -> None:
    trunk = ThesisTrunk(D, 8)
    for layer in (trunk.fc2, trunk.fc3):
        th.nn.init.zeros_(layer.weight)
        th.nn.init.zeros_(layer.bias)
    x = th.randn(7, D + 8)
    act = th.nn.functional.leaky_relu
    expected = act(th.cat((act(trunk.fc1(x[:, :D])), x[:, D:]), dim=1))
    th.testing.assert_close(trunk(x), expected)
    assert not th.allclose(trunk(x), th.zeros_like(expected))


def test_extractor_slices_and_latent_dims() -> None:
    extractor = ThesisMlpExtractor(D + 3 * D, D, critic_slice=slice(D, 4 * D), width=32)
    assert extractor.actor_slice == (0, D) and extractor.critic_slice == (D, 4 * D)
    assert (extractor.latent_dim_pi, extractor.latent_dim_vf) == (32, 32)
    latent_pi, latent_vf = extractor(th.randn(3, 4 * D))
    assert latent_pi.shape == (3, 32) and latent_vf.shape == (3, 32)
    assert extractor.actor is not extractor.critic
    with pytest.raises(ValueError, match="critic_slice"):
        ThesisMlpExtractor(D, D, critic_slice=(0, D + 1))
    with pytest.raises(ValueError, match="actor_slice"):
        ThesisMlpExtractor(2 * D, D, actor_slice=(0, D + 1))


# --- policy --------------------------------------------------------------------------------


def test_actor_ignores_the_critic_only_part_and_the_critic_reads_it() -> None:
    policy = _policy(D + 8 + 3 * D, obs_dim=D, context_dim=8, critic_slice=(D + 8, 4 * D + 8))
    obs = th.randn(16, 4 * D + 8)
    perturbed = obs.clone()
    perturbed[:, D + 8 :] += 5.0 * th.randn(16, 3 * D)

    # the policy reuses one distribution object: read its parameters right away
    def mean_and_std(x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        dist = policy.get_distribution(x).distribution
        return dist.mean.clone(), dist.stddev.clone()

    with th.no_grad():
        actions, _ = policy.predict(obs.numpy(), deterministic=True)
        actions_perturbed, _ = policy.predict(perturbed.numpy(), deterministic=True)
        (mean, std), (mean_p, std_p) = mean_and_std(obs), mean_and_std(perturbed)
        values, values_perturbed = policy.predict_values(obs), policy.predict_values(perturbed)
        context_perturbed = obs.clone()
        context_perturbed[:, D : D + 8] += 1.0
        mean_context, _ = mean_and_std(context_perturbed)
    np.testing.assert_array_equal(actions, actions_perturbed)
    assert th.equal(mean, mean_p) and th.equal(std, std_p)
    assert not th.allclose(values, values_perturbed)
    assert not th.allclose(mean, mean_context)  # the actor does read h


def test_predict_deterministic_is_tanh_of_the_mean() -> None:
    policy = _policy(D + 8, context_dim=8)
    with th.no_grad():
        policy.action_net.bias.fill_(2.0)
    obs = th.randn(9, D + 8)
    actions, _ = policy.predict(obs.numpy(), deterministic=True)
    with th.no_grad():
        mean = policy.action_net(policy.mlp_extractor.forward_actor(obs))
    np.testing.assert_array_equal(actions, th.tanh(mean).numpy())
    assert isinstance(policy.action_dist, TanhNormal)


def test_orthogonal_init_and_initial_log_std() -> None:
    policy = _policy(D, log_std_init=-0.7)
    fc2 = policy.mlp_extractor.actor.fc2.weight.detach()
    width = policy.mlp_extractor.actor.out_dim
    th.testing.assert_close(fc2 @ fc2.T, 2.0 * th.eye(width), atol=1e-5, rtol=0)  # gain sqrt(2)
    head = policy.action_net.weight.detach()
    th.testing.assert_close(head @ head.T, 1e-4 * th.eye(2), atol=1e-9, rtol=0)  # gain 0.01
    assert th.equal(policy.mlp_extractor.critic.fc1.bias, th.zeros(width))
    assert th.equal(policy.log_std_net.bias, th.full((2,), -0.7))
    std = policy.get_distribution(th.randn(32, D)).distribution.stddev
    th.testing.assert_close(
        std, th.full((32, 2), np.exp(-0.7), dtype=th.float32), atol=0.05, rtol=0
    )
    assert not hasattr(policy, "log_std")  # PPO.train would log exp(policy.log_std)
    _policy(D, ortho_init=False)  # builds without SB3's init too


def test_policy_rejects_unsupported_settings() -> None:
    observations = spaces.Box(-1.0, 1.0, (D,), np.float32)
    with pytest.raises(ValueError, match="RescaleAction"):
        ThesisPolicy(observations, spaces.Box(-2.0, 2.0, (1,), np.float32), lambda _: 1e-3)
    with pytest.raises(ValueError, match="net_arch"):
        _policy(D, net_arch=[64])
    with pytest.raises(ValueError, match="obs_dim"):
        _policy(2 * D, critic_slice=(D, 2 * D))


# --- PPO -----------------------------------------------------------------------------------


class RatioProbePPO(PPO):
    """PPO recording max |ratio - 1| on the first minibatch of every update (before any step).

    It wraps the rollout buffer's minibatch generator for the first epoch of each ``train()``
    and evaluates that first minibatch with the current (not yet updated) policy, exactly as
    ``PPO.train`` is about to. It also re-evaluates the whole rollout in the rollout's own
    batch shape (one step of all envs at a time) and records whether that reproduces the
    stored log-probs bitwise: then any ratio deviation is the network's float32 rounding for a
    different batch shape, not a mismatch between the rollout and update log-prob formulas.
    """

    def _setup_model(self) -> None:
        super()._setup_model()
        self.first_minibatch_ratio_deviation: list[float] = []
        self.saturated_fraction: list[float] = []
        self.losses: list[float] = []
        self.log_prob_reproduced: list[bool] = []

    def train(self) -> None:
        buffer = self.rollout_buffer
        self.log_prob_reproduced.append(self._rollout_log_prob_reproduced())
        unprobed_get = buffer.get

        def probed_get(batch_size: int | None = None):
            buffer.get = unprobed_get  # only the first epoch's first minibatch
            minibatches = unprobed_get(batch_size)
            first = next(minibatches)
            with th.no_grad():
                _, log_prob, _ = self.policy.evaluate_actions(first.observations, first.actions)
            ratio = th.exp(log_prob - first.old_log_prob)
            self.first_minibatch_ratio_deviation.append((ratio - 1).abs().max().item())
            self.saturated_fraction.append((first.actions.abs() >= 1 - 1e-6).float().mean().item())
            yield first
            yield from minibatches

        buffer.get = probed_get
        try:
            super().train()
        finally:
            buffer.get = unprobed_get
        self.losses.append(self.logger.name_to_value["train/loss"])

    def _rollout_log_prob_reproduced(self) -> bool:
        buffer = self.rollout_buffer  # still (n_steps, n_envs, ...) before the first get()
        with th.no_grad():
            for step in range(buffer.buffer_size):
                _, log_prob, _ = self.policy.evaluate_actions(
                    th.as_tensor(buffer.observations[step]), th.as_tensor(buffer.actions[step])
                )
                if not th.equal(log_prob, th.as_tensor(buffer.log_probs[step])):
                    return False
        return True


def _navigation_env(n_envs: int = 2):
    return make_vec_env(
        lambda: gymnasium.make("mapf_env/Navigation-v0", n_agents=1, max_cycles=40),
        n_envs=n_envs,
        seed=0,
    )


def _ratio_probe_run(log_std_init: float, mean_bias: float, **policy_kwargs) -> RatioProbePPO:
    """Thesis PPO settings (5 epochs, 2 minibatches), 4 updates on mapf_env with 1 agent."""
    model = RatioProbePPO(
        ThesisPolicy,
        _navigation_env(),
        n_steps=64,
        batch_size=64,  # 2 envs x 64 steps = 2 minibatches
        n_epochs=5,
        gamma=0.9,
        gae_lambda=0.9,
        ent_coef=1e-4,
        learning_rate=1e-3,
        policy_kwargs={"log_std_init": log_std_init, **policy_kwargs},
        seed=0,
    )
    with th.no_grad():
        model.policy.action_net.bias.fill_(mean_bias)  # pre-tanh mean ~ mean_bias everywhere
    model.learn(total_timesteps=4 * 128)
    assert len(model.first_minibatch_ratio_deviation) == 4
    assert all(model.log_prob_reproduced)
    assert np.all(np.isfinite(model.losses))
    assert np.all(np.abs(model.rollout_buffer.actions) <= 1.0 - ACTION_EPS)
    return model


@pytest.mark.parametrize(
    ("log_std_init", "mean_bias", "min_saturated"),
    [(0.0, 0.0, 0.0), (2.0, 0.0, 0.1), (0.0, 10.0, 0.9)],
    ids=["default", "wide-std", "saturated-mean"],
)
def test_ppo_ratio_is_one_on_the_first_minibatch_of_every_update(
    log_std_init: float, mean_bias: float, min_saturated: float
) -> None:
    model = _ratio_probe_run(log_std_init, mean_bias)
    deviations = model.first_minibatch_ratio_deviation
    assert max(deviations) <= 1e-5, deviations
    assert min(model.saturated_fraction) >= min_saturated, model.saturated_fraction


def test_ppo_log_prob_stays_consistent_with_a_tiny_std_at_saturation() -> None:
    """A std of exp(-5), with the mean at the edge of float32 tanh.

    The log-prob is very steep in the mean, so float32 rounding of a different batch shape moves
    the ratio by ~1e-3; the log-prob formula itself still reproduces the rollout's values bitwise
    (checked inside).
    """
    # width 64: at the default 128 these adversarial settings (lr 1e-3, means pinned at the
    # tanh edge, std exp(-5)) make a later update overflow PPO's ratio exp(log_prob -
    # old_log_prob) to inf and the weights to NaN: a divergence of the optimisation after the
    # probed first minibatch, not a log-prob mismatch (which this test is about)
    model = _ratio_probe_run(log_std_init=-5.0, mean_bias=8.0, width=64)
    assert min(model.saturated_fraction) >= 0.9
    assert max(model.first_minibatch_ratio_deviation) < 0.05


def test_ppo_save_load_round_trip_gives_identical_deterministic_actions(tmp_path: Path) -> None:
    observations = spaces.Box(-np.inf, np.inf, (D + 3 * D,), np.float32)
    env = _navigation_env(1)
    model = PPO(
        ThesisPolicy,
        env,
        n_steps=32,
        batch_size=16,
        n_epochs=1,
        policy_kwargs={"obs_dim": D, "width": 32, "log_std_init": -0.5},
        seed=0,
    )
    model.learn(total_timesteps=32)
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    obs = np.random.default_rng(0).normal(size=(11, D)).astype(np.float32)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    assert isinstance(loaded.policy, ThesisPolicy) and loaded.policy.width == 32

    policy = ThesisPolicy(
        observations, ACTIONS, lambda _: 3e-4, obs_dim=D, critic_slice=(D, 4 * D), width=16
    )
    policy.save(str(tmp_path / "policy.pt"))
    reloaded = ThesisPolicy.load(str(tmp_path / "policy.pt"))
    assert reloaded.mlp_extractor.critic_slice == (D, 4 * D)
    many = np.random.default_rng(1).normal(size=(5, 4 * D)).astype(np.float32)
    np.testing.assert_array_equal(
        policy.predict(many, deterministic=True)[0], reloaded.predict(many, deterministic=True)[0]
    )
