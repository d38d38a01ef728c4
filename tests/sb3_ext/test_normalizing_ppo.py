"""NormalizingPPO (sb3_ext.normalizing_ppo): SB3's PPO unless asked, ValueNorm and advantages.

Each test builds the PPO of a small IPPO config as training does (`ppo_kwargs`,
`policy_kwargs`) and runs one rollout and one update.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sb3_ext.builder import policy_kwargs, ppo_kwargs
from sb3_ext.config import PPOConfig
from sb3_ext.normalizing_ppo import NormalizingPPO
from sb3_ext.policies import ThesisPolicy
from sb3_ext.vec_env import make_mapf_vec_env

N, SCENES, STEPS = 3, 2, 32
SUB_ENVS = N * SCENES  # SB3's columns: one per agent of each scene


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """One torch thread: the networks are tiny and the machine's cores are shared."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


class _ScaledRewards(VecEnvWrapper):
    """Rewards times `scale`: returns in the thousands instead of O(1)."""

    def __init__(self, venv: VecEnv, scale: float) -> None:
        super().__init__(venv)
        self.scale = scale

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        return observations, rewards * self.scale, dones, infos


class _Rollout(BaseCallback):
    """Copies of the rollout buffer as GAE left it, before the update transforms it.

    It also records the value layer's own output on the rollout's observations.
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.rollout_buffer
        self.advantages = buffer.advantages.copy()
        self.returns = buffer.returns.copy()
        self.values = buffer.values.copy()
        policy = self.model.policy
        if hasattr(policy.value_net, "normalized_outputs"):
            obs = th.as_tensor(buffer.observations.reshape(-1, buffer.observations.shape[-1]))
            with th.no_grad(), policy.value_net.normalized_outputs():
                self.raw_values = policy.predict_values(obs).numpy().reshape(buffer.values.shape)


def _config(**changes) -> PPOConfig:
    return PPOConfig(n_agents=N, n_envs=SCENES, n_steps=STEPS, seed=0, **changes)


def _trained(config: PPOConfig, cls: type[PPO] = NormalizingPPO, scale: float = 1.0,
             **overrides) -> tuple[PPO, _Rollout]:
    """`cls` built as training builds it, after one rollout and one update."""
    base = make_mapf_vec_env("ippo", N, SCENES, seed=0)
    venv = _ScaledRewards(base, scale) if scale != 1.0 else base
    kwargs = {**ppo_kwargs(config), **overrides}
    if cls is PPO:
        kwargs.pop("advantage_normalization")
    model = cls(ThesisPolicy, venv, seed=0, device="cpu", **kwargs,
                policy_kwargs=policy_kwargs(config, base))
    rollout = _Rollout()
    model.learn(config.rollout_size, callback=rollout)
    venv.close()
    return model, rollout


def _columns(flat: np.ndarray) -> np.ndarray:
    """A buffer array flattened by SB3's get() (env-major) back to (n_steps, n_envs)."""
    return flat.reshape(SUB_ENVS, STEPS).T


def _assert_same_weights(a: PPO, b: PPO) -> None:
    ours, theirs = a.policy.state_dict(), b.policy.state_dict()
    assert set(ours) == set(theirs)
    for name, tensor in theirs.items():
        assert th.equal(ours[name], tensor), name


@pytest.mark.parametrize(("mode", "normalize_advantage"), [("minibatch", True),
                                                           ("none", False)])
def test_without_transforms_it_trains_as_sb3s_ppo(mode: str, normalize_advantage: bool) -> None:
    config = _config(advantage_normalization=mode)
    ours, _ = _trained(config)
    assert ours.normalize_advantage is normalize_advantage
    reference, _ = _trained(config, PPO, normalize_advantage=normalize_advantage)
    _assert_same_weights(ours, reference)


@pytest.mark.parametrize("mode", ["batch", "agent"])
def test_advantages_are_standardized_before_the_epochs(mode: str) -> None:
    model, rollout = _trained(_config(advantage_normalization=mode))
    assert model.normalize_advantage is False  # SB3's per-minibatch standardization is off
    used = _columns(model.rollout_buffer.advantages)
    raw = rollout.advantages.astype(np.float64)
    axis = None if mode == "batch" else 0
    expected = (raw - raw.mean(axis=axis)) / (raw.std(axis=axis, ddof=1) + 1e-8)
    np.testing.assert_allclose(used, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(used.mean(axis=axis), 0.0, atol=1e-6)
    np.testing.assert_allclose(used.std(axis=axis, ddof=1), 1.0, atol=1e-5)
    if mode == "agent":  # the columns really had different scales
        assert raw.std(axis=0).max() > 2 * raw.std(axis=0).min()


def test_none_leaves_the_advantages_untouched() -> None:
    model, rollout = _trained(_config(advantage_normalization="none"))
    np.testing.assert_array_equal(_columns(model.rollout_buffer.advantages), rollout.advantages)


def test_the_update_trains_on_the_transformed_advantages() -> None:
    """With one minibatch, "batch" standardizes what SB3's "minibatch" does: same update.

    "none" on the same data gives another update, so the comparison can fail.
    """
    one_batch = {"n_minibatches": 1, "n_epochs": 1}
    batch, _ = _trained(_config(advantage_normalization="batch", **one_batch))
    minibatch, _ = _trained(_config(**one_batch))
    none, _ = _trained(_config(advantage_normalization="none", **one_batch))
    theirs = minibatch.policy.state_dict()
    for name, tensor in batch.policy.state_dict().items():
        th.testing.assert_close(tensor, theirs[name], rtol=1e-5, atol=1e-6)
    assert not th.allclose(none.policy.action_net.weight, minibatch.policy.action_net.weight)


def test_value_norm_trains_the_critic_on_normalized_returns() -> None:
    model, rollout = _trained(_config(value_norm=True))
    buffer, norm = model.rollout_buffer, model.policy.value_net.value_norm
    # one update: the statistics are the rollout's returns' mean and std (debiased)
    mean, std = (float(x) for x in norm.mean_std())
    assert mean == pytest.approx(rollout.returns.mean(), rel=1e-5)
    assert std == pytest.approx(max(rollout.returns.std(), 0.1), rel=1e-4)
    logged = model.logger.name_to_value
    assert (logged["train/value_norm_mean"], logged["train/value_norm_std"]) == (mean, std)
    # the targets are the normalized returns ...
    np.testing.assert_allclose(_columns(buffer.returns), (rollout.returns - mean) / std,
                               rtol=1e-4, atol=1e-5)
    # ... the clipping centre the value layer's own rollout outputs (normalized by the
    # statistics before the update), and the rollout stored their denormalized values
    np.testing.assert_allclose(_columns(buffer.values), rollout.raw_values, rtol=1e-4,
                               atol=1e-5)
    np.testing.assert_allclose(rollout.values, rollout.raw_values * 0.1, rtol=1e-5, atol=1e-7)
    assert not model.policy.value_net.normalized_output  # denormalized again for rollouts
    expected = 1 - np.var(rollout.returns - rollout.values) / np.var(rollout.returns)
    assert logged["train/explained_variance"] == pytest.approx(expected, rel=1e-4, abs=1e-5)


def test_value_loss_stays_order_one_on_returns_scaled_by_1000() -> None:
    """The logged value loss is on the critic's targets: normalized ones with ValueNorm.

    Measured: 383 without ValueNorm (the returns' std is about 20), 0.88 with.
    """
    losses = {}
    for value_norm in (False, True):
        model, rollout = _trained(_config(value_norm=value_norm), scale=1000.0)
        losses[value_norm] = model.logger.name_to_value["train/value_loss"]
        assert rollout.returns.std() > 10  # the rewards are scaled
    print(f"train/value_loss, returns x1000: {losses[False]:.4g} without ValueNorm, "
          f"{losses[True]:.4g} with")
    assert losses[True] < 2 and losses[False] > 100 * losses[True]


def test_bad_arguments_are_refused() -> None:
    venv = make_mapf_vec_env("ippo", N, 1, seed=0)
    with pytest.raises(ValueError, match=r"advantage_normalization must be one of "
                                         r"\['minibatch', 'batch', 'agent', 'none'\]"):
        NormalizingPPO(ThesisPolicy, venv, advantage_normalization="rollout")
    with pytest.raises(ValueError, match="not normalize_advantage"):
        NormalizingPPO(ThesisPolicy, venv, normalize_advantage=False)
    model = NormalizingPPO(ThesisPolicy, venv, n_steps=4, batch_size=6, seed=0,
                           advantage_normalization="agent")
    model.learn(4 * N)
    with pytest.raises(RuntimeError, match="freshly collected rollout buffer"):
        model.train()  # the buffer was flattened by the update
    venv.close()
