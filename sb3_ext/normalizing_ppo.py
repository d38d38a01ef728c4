"""`NormalizingPPO`: SB3's PPO with MAPPO's value normalization, other advantage modes, its buffer.

It is SB3's ``PPO`` with one hook: `NormalizingPPO.train` prepares the rollout buffer and then
runs SB3's own update (``super().train()``), so the update loop is SB3's, not a copy. Training
always builds it (`sb3_ext.training`, with `sb3_ext.builder.ppo_kwargs`); with the defaults
(``advantage_normalization="minibatch"``, a policy without ValueNorm) ``train`` is SB3's alone
and a run is bit-identical to one with SB3's ``PPO`` (tested).

**Advantages** (``advantage_normalization``, `normalize_advantages`): "minibatch" is SB3's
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

One concept, the PPO update's data: the rollout buffer (`GatherRolloutBuffer`) and what is done
to it before SB3's update (`normalize_advantages`, the ValueNorm targets); one module.

**Standardizing advantages** (`normalize_advantages`). SB3's PPO standardizes the advantages
of each minibatch (``PPOConfig.advantage_normalization = "minibatch"``, its
``normalize_advantage=True``). The other modes are done once on the rollout buffer's
``(n_steps, n_envs)`` advantage array, before SB3 flattens it for the minibatches:

- ``"batch"`` (MAPPO, Yu et al. 2022): one mean and standard deviation over the whole rollout.
- ``"agent"`` (ours): one per column, i.e. per SB3 sub-env, which SuperSuit makes one agent of
  one scene, over its ``n_steps`` time steps. An agent stuck in a dense, penalty-heavy spot
  then weighs as much in the gradient as one moving freely, instead of its −1-per-contact
  advantages swamping the others' small progress terms.
- ``"none"``: the raw advantages (nothing here, and SB3's own standardization off).

Standardized is ``(a − mean) / (std + 1e-8)`` with the unbiased standard deviation (ddof=1), as
SB3 computes it per minibatch, so "batch" with a single minibatch is SB3's minibatch mode.
Computed in float64, returned in the input's dtype.

**The rollout buffer** (`GatherRolloutBuffer`). SB3's ``RolloutBuffer._get_samples`` indexes
each flattened numpy array with the minibatch's indices (one single-threaded copy) and then
passes the result to ``th.tensor`` (a second copy). For MAPPO, whose per-agent observation
carries all agents' observations (294 floats at N=20), that is two 12 MB copies per minibatch.
On the CPU this buffer instead views each flattened array as a tensor (``th.from_numpy``, no
copy) and gathers the minibatch rows with ``index_select``: one copy, on torch's threads. The
samples are the same values in the same order (tested), so training is unchanged;
``benchmarks/bench_buffer.py`` measures the gain. Other devices keep SB3's path.

`sb3_ext.builder.ppo_kwargs` passes it to ``PPO(rollout_buffer_class=...)``, SB3's documented
hook for the rollout buffer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.utils import explained_variance
from stable_baselines3.common.vec_env import VecNormalize

from sb3_ext.config import ADVANTAGE_NORMALIZATIONS
from sb3_ext.value_norm import NormalizedValueHead

EPSILON = 1e-8
"""Added to the standard deviation, as in SB3's PPO."""
STANDARDIZE_OVER = ("batch", "agent")
"""The modes done on the rollout buffer (the others are SB3's "minibatch" and "none")."""


def normalize_advantages(advantages: np.ndarray, over: str) -> np.ndarray:
    """`advantages` of shape (n_steps, n_envs) standardized `over` "batch" or "agent".

    Raises:
        ValueError: `over` is not one of `STANDARDIZE_OVER`, `advantages` is not 2-D, or it has
            fewer than two entries to take each standard deviation over.
    """
    if over not in STANDARDIZE_OVER:
        raise ValueError(f"over must be one of {list(STANDARDIZE_OVER)}, got {over!r}")
    if advantages.ndim != 2:
        raise ValueError(f"advantages must be the rollout buffer's (n_steps, n_envs) array, "
                         f"got shape {advantages.shape}")
    axis = None if over == "batch" else 0
    samples = advantages.size if over == "batch" else advantages.shape[0]
    if samples < 2:
        raise ValueError(f"standardizing over {over!r} needs at least 2 advantages each, "
                         f"got shape {advantages.shape}")
    values = advantages.astype(np.float64)
    mean = values.mean(axis=axis, keepdims=True)
    std = values.std(axis=axis, ddof=1, keepdims=True)
    return ((values - mean) / (std + EPSILON)).astype(advantages.dtype)


_FIELDS = ("observations", "actions", "values", "log_probs", "advantages", "returns")


class GatherRolloutBuffer(RolloutBuffer):
    """A ``RolloutBuffer`` whose CPU minibatches are one torch gather per field."""

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None
                     ) -> RolloutBufferSamples:
        if self.device.type != "cpu":
            return super()._get_samples(batch_inds, env)
        index = th.from_numpy(np.ascontiguousarray(batch_inds, dtype=np.int64))
        observations, actions, values, log_probs, advantages, returns = (
            th.from_numpy(getattr(self, name)).index_select(0, index) for name in _FIELDS)
        return RolloutBufferSamples(observations, actions.float(), values.flatten(),
                                    log_probs.flatten(), advantages.flatten(),
                                    returns.flatten())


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
