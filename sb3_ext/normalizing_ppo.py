"""`NormalizingPPO`: SB3's PPO with MAPPO's value normalization and other advantage modes.

It is SB3's ``PPO`` with one hook: `NormalizingPPO.train` prepares the rollout buffer and then
runs SB3's own update (``super().train()``), so the update loop is SB3's, not a copy. Training
always builds it (`sb3_ext.training`, with `sb3_ext.runs.ppo_kwargs`); with the defaults
(``advantage_normalization="minibatch"``, a policy without ValueNorm) ``train`` is SB3's alone
and a run is bit-identical to one with SB3's ``PPO`` (tested).

**Advantages** (``advantage_normalization``, `sb3_ext.advantages`): "minibatch" is SB3's
``normalize_advantage=True``; "batch" and "agent" standardize the buffer's (n_steps, n_envs)
advantages once, before the epochs, with SB3's per-minibatch standardization off; "none"
turns it off and leaves them as they are.

**ValueNorm** (a policy built with ``value_norm=True``, `sb3_ext.value_norm`): during the rollout
the critic's outputs are denormalized, so SB3's GAE, its bootstrap ``γ·V(terminal obs)`` at
time-outs and the last-value bootstrap are on the true return scale. Before SB3's update this
hook

1. turns the buffer's values back into the value layer's own outputs, normalizing them with the
   statistics they were denormalized with (these are the "old values" value clipping is
   centred on);
2. updates the statistics with the rollout's returns, once per rollout;
3. replaces the buffer's returns by their normalization under the updated statistics (the
   targets, as MAPPO's ``normalize(return)`` after ``update``);

and runs SB3's update with the value layer's outputs normalized. Two choices differ from
MAPPO's code, which updates the statistics on every minibatch of every epoch (counting each
sample n_epochs times): here every minibatch and epoch of an update sees the same statistics.
And the clipping centre is the value layer's rollout output, as in MAPPO: SB3 clips without
the unclipped term, so a centre moved by the statistics' update (the old value re-normalized
with the new statistics) would leave samples with no value gradient at all. SB3's
``train/explained_variance`` is recomputed on the true scale (targets and old values are
normalized with different statistics), and ``train/value_norm_mean`` / ``train/value_norm_std``
are logged.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance

from sb3_ext.advantages import STANDARDIZE_OVER, normalize_advantages
from sb3_ext.config import ADVANTAGE_NORMALIZATIONS
from sb3_ext.value_norm import NormalizedValueHead


class NormalizingPPO(PPO):
    """SB3's PPO with ``advantage_normalization`` and, for a ValueNorm policy, value targets.

    Args:
        policy: the policy class (``ThesisPolicy``) or SB3's policy name.
        env: the training env.
        advantage_normalization: one of `sb3_ext.config.ADVANTAGE_NORMALIZATIONS`.
        kwargs: SB3's ``PPO`` arguments but ``normalize_advantage``, which
            `advantage_normalization` decides.
    """

    def __init__(self, policy: Any, env: Any, *, advantage_normalization: str = "minibatch",
                 **kwargs: Any) -> None:
        if advantage_normalization not in ADVANTAGE_NORMALIZATIONS:
            raise ValueError(f"advantage_normalization must be one of "
                             f"{list(ADVANTAGE_NORMALIZATIONS)}, got {advantage_normalization!r}")
        if "normalize_advantage" in kwargs:
            raise ValueError("pass advantage_normalization ('minibatch' is SB3's "
                             "normalize_advantage=True, 'none' its False), not "
                             "normalize_advantage")
        self.advantage_normalization = advantage_normalization
        super().__init__(policy, env, normalize_advantage=advantage_normalization == "minibatch",
                         **kwargs)

    def train(self) -> None:
        """Prepare the rollout buffer (see the module docstring), then SB3's PPO update."""
        head = self.policy.value_net
        value_norm = isinstance(head, NormalizedValueHead)
        transforms = self.advantage_normalization in STANDARDIZE_OVER or value_norm
        buffer = self.rollout_buffer
        if transforms and buffer.generator_ready:
            raise RuntimeError("NormalizingPPO.train needs a freshly collected rollout buffer "
                               "(its arrays were already flattened by an update)")
        if self.advantage_normalization in STANDARDIZE_OVER:
            buffer.advantages = normalize_advantages(buffer.advantages,
                                                     self.advantage_normalization)
        if not value_norm:
            super().train()
            return
        values, returns = buffer.values, buffer.returns
        norm = head.value_norm
        device = norm.running_mean.device
        buffer.values = norm.normalize(th.as_tensor(values, device=device)).cpu().numpy()
        norm.update(th.as_tensor(returns, device=device))
        buffer.returns = norm.normalize(th.as_tensor(returns, device=device)).cpu().numpy()
        with head.normalized_outputs():
            super().train()
        mean, std = norm.mean_std()
        self.logger.record("train/explained_variance",
                           float(explained_variance(values.flatten(), returns.flatten())))
        self.logger.record("train/value_norm_mean", float(mean))
        self.logger.record("train/value_norm_std", float(std))
