"""MAPPO's ValueNorm (Yu et al. 2022): the critic learns returns normalized by running statistics.

With raw returns the critic's targets, and so its loss and gradients, scale with the reward:
at 40+ robots a contact costs −1 per step while progress earns at most 0.02. MAPPO instead
keeps running statistics of the returns and trains the value layer on
``(return − μ) / σ``; wherever a value is used as a value (GAE, bootstrapping at time-outs and
at the end of a rollout) the layer's output ``y`` is denormalized to ``y·σ + μ``, so
advantages stay on the true return scale.

`ValueNorm` holds the statistics. After a batch ``x_1 … x_n`` of returns (a per-sample
update: the batch weighs as much as n single samples)::

    w = β**n
    m ← w·m + (1 − w)·mean(x)          # running mean
    s ← w·s + (1 − w)·mean(x²)         # running mean of squares
    d ← w·d + (1 − w)                  # debiasing term: 1 − β**(samples seen)
    μ = m / max(d, 1e-5),   σ² = max(s / max(d, 1e-5) − μ², 1e-2)

Dividing by ``d`` removes the bias towards the zero start (as Adam's moments do): after the
first batch μ and σ² are that batch's mean and (population) variance. σ is at least 0.1, so a
nearly constant return does not blow the targets up; before any update μ = 0 and σ = 0.1. β
is MAPPO's 0.99999, i.e. a memory of about 10⁵ samples (a few rollouts at N=20).

`NormalizedValueHead` is SB3's value layer (a ``Linear(latent, 1)``) carrying a `ValueNorm`:
it outputs denormalized values unless inside `NormalizedValueHead.normalized_outputs`, which
`sb3_ext.normalizing_ppo.NormalizingPPO` enters for the PPO update. Being an ``nn.Linear``, it
has the same parameters, initialization (same random draws, SB3's orthogonal init) and
state-dict keys as the plain layer, plus the statistics as buffers (``value_net.value_norm.*``),
so they are saved in ``policy.pth`` and restored on resume like the weights. The statistics
are float64, since the variance is the difference of two running averages, which float32 would
round coarsely where the mean is large against the spread; they never reach the optimizer.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch as th
from torch import nn

BETA = 0.99999
"""Decay of the running statistics per sample (MAPPO's)."""
DEBIAS_FLOOR = 1e-5
"""Lower bound of the debiasing term in the division (MAPPO's epsilon)."""
VAR_FLOOR = 1e-2
"""Lower bound of the variance (MAPPO's): σ ≥ 0.1."""


class ValueNorm(nn.Module):
    """Running, debiased mean and variance of returns; normalizes and denormalizes values.

    Args:
        beta: decay per sample, in (0, 1).
    """

    running_mean: th.Tensor
    running_mean_sq: th.Tensor
    debiasing_term: th.Tensor

    def __init__(self, beta: float = BETA) -> None:
        super().__init__()
        if not 0.0 < beta < 1.0:
            raise ValueError(f"beta must be in (0, 1), got {beta!r}")
        self.beta = beta
        for name in ("running_mean", "running_mean_sq", "debiasing_term"):
            self.register_buffer(name, th.zeros((), dtype=th.float64))

    @th.no_grad()
    def update(self, returns: th.Tensor) -> None:
        """Fold a batch of returns (any shape, every element one sample) into the statistics."""
        if returns.numel() == 0:
            raise ValueError("ValueNorm.update needs at least one return")
        x = returns.detach().to(self.running_mean.device, th.float64).flatten()
        weight = self.beta ** x.numel()
        self.running_mean.mul_(weight).add_((1.0 - weight) * x.mean())
        self.running_mean_sq.mul_(weight).add_((1.0 - weight) * x.square().mean())
        self.debiasing_term.mul_(weight).add_(1.0 - weight)

    def mean_std(self) -> tuple[th.Tensor, th.Tensor]:
        """(μ, σ): the debiased running mean and standard deviation (float64 scalars)."""
        debias = self.debiasing_term.clamp(min=DEBIAS_FLOOR)
        mean = self.running_mean / debias
        var = (self.running_mean_sq / debias - mean.square()).clamp(min=VAR_FLOOR)
        return mean, var.sqrt()

    def normalize(self, values: th.Tensor) -> th.Tensor:
        """``(values − μ) / σ``, in the dtype of `values`."""
        mean, std = self.mean_std()
        return ((values.to(th.float64) - mean) / std).to(values.dtype)

    def denormalize(self, values: th.Tensor) -> th.Tensor:
        """``values · σ + μ``, in the dtype of `values` (the inverse of `normalize`)."""
        mean, std = self.mean_std()
        return (values.to(th.float64) * std + mean).to(values.dtype)


class NormalizedValueHead(nn.Linear):
    """The value layer ``Linear(in_features, 1)`` whose outputs are denormalized by a `ValueNorm`.

    Args:
        in_features: size of the critic's latent.
        beta: decay of the `ValueNorm`.
    """

    def __init__(self, in_features: int, beta: float = BETA) -> None:
        super().__init__(in_features, 1)
        self.value_norm = ValueNorm(beta)
        self.normalized_output = False

    def forward(self, latent: th.Tensor) -> th.Tensor:
        """The value of `latent`: denormalized, or the layer's own (normalized) output."""
        value = super().forward(latent)
        return value if self.normalized_output else self.value_norm.denormalize(value)

    @contextmanager
    def normalized_outputs(self) -> Iterator[None]:
        """Within it, `forward` returns normalized values (what the critic is trained on)."""
        previous, self.normalized_output = self.normalized_output, True
        try:
            yield
        finally:
            self.normalized_output = previous
