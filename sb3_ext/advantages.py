"""Advantage standardization over the whole rollout or per agent, before PPO's epochs.

SB3's PPO standardizes the advantages of each minibatch (``PPOConfig.advantage_normalization
= "minibatch"``, its ``normalize_advantage=True``). The other modes are done once on the
rollout buffer's ``(n_steps, n_envs)`` advantage array, before SB3 flattens it for the
minibatches (`sb3_ext.normalizing_ppo.NormalizingPPO`):

- ``"batch"`` (MAPPO, Yu et al. 2022): one mean and standard deviation over the whole rollout.
- ``"agent"`` (ours): one per column, i.e. per SB3 sub-env, which SuperSuit makes one agent of
  one scene, over its ``n_steps`` time steps. An agent stuck in a dense, penalty-heavy spot
  then weighs as much in the gradient as one moving freely, instead of its −1-per-contact
  advantages swamping the others' small progress terms.
- ``"none"``: the raw advantages (nothing here, and SB3's own standardization off).

Standardized is ``(a − mean) / (std + 1e-8)`` with the unbiased standard deviation (ddof=1), as
SB3 computes it per minibatch, so "batch" with a single minibatch is SB3's minibatch mode.
Computed in float64, returned in the input's dtype.
"""

from __future__ import annotations

import numpy as np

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
