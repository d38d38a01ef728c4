"""GatherRolloutBuffer: SB3's samples exactly, and PPO trains identically with it."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer

from sb3_ext.builder import ppo_kwargs
from sb3_ext.config import PPOConfig
from sb3_ext.normalizing_ppo import GatherRolloutBuffer, NormalizingPPO
from sb3_ext.policies import ThesisPolicy
from sb3_ext.vec_env import make_mapf_vec_env

OBS = spaces.Box(-np.inf, np.inf, (9,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def _filled(cls: type[RolloutBuffer], seed: int = 0) -> RolloutBuffer:
    rng = np.random.default_rng(seed)
    buffer = cls(6, OBS, ACT, device="cpu", gamma=0.9, gae_lambda=0.9, n_envs=4)
    for _ in range(6):
        buffer.add(rng.normal(size=(4, 9)).astype(np.float32),
                   rng.uniform(-1, 1, (4, 2)).astype(np.float32),
                   rng.normal(size=4).astype(np.float32), rng.random(4) < 0.2,
                   th.as_tensor(rng.normal(size=4)), th.as_tensor(rng.normal(size=4)))
    buffer.compute_returns_and_advantage(th.as_tensor(rng.normal(size=4)), np.zeros(4, bool))
    return buffer


def test_samples_equal_sb3s() -> None:
    np.random.seed(5)
    ours = list(_filled(GatherRolloutBuffer).get(batch_size=7))
    np.random.seed(5)  # get() permutes with numpy's global RNG, as SB3 does
    reference = list(_filled(RolloutBuffer).get(batch_size=7))
    assert len(ours) == len(reference) == 4  # 24 rows: 7, 7, 7, 3
    for mine, theirs in zip(ours, reference, strict=True):
        for a, b in zip(mine, theirs, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape and th.equal(a, b)


def test_ppo_learns_the_same_with_it() -> None:
    def trained(with_gather: bool) -> dict[str, th.Tensor]:
        config = PPOConfig(n_agents=3, n_envs=2, n_steps=16, n_epochs=2)
        venv = make_mapf_vec_env("mappo", config.n_agents, config.n_envs, seed=0)
        kwargs = ppo_kwargs(config)
        if not with_gather:
            kwargs.pop("rollout_buffer_class")
        model = NormalizingPPO(ThesisPolicy, venv, seed=0, device="cpu", **kwargs,
                               policy_kwargs={"obs_dim": venv.obs_dim, "width": 16,
                                              "critic_slice": venv.slices["critic"]})
        assert isinstance(model.rollout_buffer, GatherRolloutBuffer) == with_gather
        model.learn(total_timesteps=2 * 16 * venv.num_envs)
        venv.close()
        return model.policy.state_dict()

    ours, reference = trained(True), trained(False)
    assert all(th.equal(ours[k], reference[k]) for k in reference)
