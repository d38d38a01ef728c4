"""Tanh-Normal action distribution for PPO (thesis Eq 5.15–5.18).

An action is ``a = tanh(u)`` with ``u ~ N(mean, std)`` per dimension (independent dims). Both
``mean`` and ``log_std`` come from the network (a state-dependent log-std, one head each), and
the log-std is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``. The density follows from the change of
variables::

    log p(a) = sum_i [ log N(atanh(a_i); mean_i, std_i) - log(1 - a_i²) ]

Why not SB3's ``SquashedDiagGaussianDistribution``: its log-std is a state-independent
parameter, SB3's ``ActorCriticPolicy`` refuses ``squash_output`` without gSDE, and its
correction ``log(1 - a² + 1e-6)`` is biased exactly where actions saturate.

**float32 and the PPO ratio.** ``tanh(u)`` is exactly ±1 in float32 for ``|u|`` ≳ 9, and close
to ±1 few float32 values exist, so ``atanh(a)`` does not give back ``u``. PPO's ratio compares
the log-prob computed during the rollout with the one recomputed from the *stored* action at
update time; if the two used different inputs (``u`` vs ``atanh(a)``) the ratio would be biased
by up to ``1/(1 - a²)`` and blow up near ±1. So :meth:`TanhNormal.log_prob` always works from the
action only (the rollout log-prob is computed from the sampled, clamped action too):

1. ``a`` is clamped to ``±(1 - ACTION_EPS)`` with ``ACTION_EPS = 2**-24``, which makes
   ``1 - ACTION_EPS`` the largest float32 below 1: only exact ±1 are moved, and atanh stays finite
   (at most ``atanh(1 - 2**-24) ≈ 8.67``). :meth:`TanhNormal.sample` returns actions already
   clamped, so the stored action is the evaluated one.
2. ``u = atanh(a) = (log1p(a) - log1p(-a)) / 2`` and ``log(1 - a²) = log1p(a) + log1p(-a)``.
   For float32 ``a`` near 1, ``1 - a`` is exact, so both are accurate for the given ``a``.

The same inputs and the same operations give the same float32 result, so the ratio on the
first minibatch of an update is 1 up to the network's own float32 rounding (a matrix product
may round differently for a batch of 4 rollout rows than for a minibatch of 1024).

When ``u`` itself is known, :meth:`TanhNormal.log_prob_pre_tanh` uses the stable
``log(1 - tanh(u)²) = 2 (log 2 - u - softplus(-2u))`` and is exact for any ``u``; it is the true
density of the sample, but it must not be used for PPO's stored log-prob (see above).

**Entropy.** The tanh-normal entropy has no closed form. :meth:`TanhNormal.entropy` returns the
entropy of the pre-tanh Gaussian, ``sum_i (1/2 + log(2π)/2 + log std_i)``, as ML-Agents'
``TanhGaussianDistInstance`` does. It is analytic and noise-free, depends on ``log_std`` only
(so the bonus acts on the std head, bounded by ``LOG_STD_MAX``), and gives a readable
``train/entropy_loss``. Returning ``None`` instead would make SB3 use ``-mean(log_prob)`` at
buffer actions, a one-sample estimate whose tanh term carries no parameter gradient. With the
thesis' entropy coefficient of 1e-4 the choice barely changes training.

**Log-std bounds** ``[-5, 2]``: std between 0.0067 and 7.4. A std of 0.0067 is already action
noise below 1% of the range; smaller adds nothing to exploration and makes the log-prob of an
action very steep in the mean, which amplifies float32 rounding (near saturation float32
``tanh`` is coarse: neighbouring actions are up to ~0.3 apart in ``u``). Above 2 most samples
saturate, so more spread adds nothing either. SAC-style code uses ``[-20, 2]``; -5 is the
tighter, float32-aware lower bound.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.distributions import Distribution, sum_independent_dims
from torch import nn
from torch.distributions import Normal

LOG_STD_MIN = -5.0
"""Lower clamp of the log-std (std ≥ 0.0067)."""
LOG_STD_MAX = 2.0
"""Upper clamp of the log-std (std ≤ 7.39)."""
ACTION_EPS = float(np.finfo(np.float32).epsneg)
"""2**-24: actions are clamped to ±(1 - ACTION_EPS), the float32 values next to ±1."""

_LOG_2 = math.log(2.0)

SelfTanhNormal = TypeVar("SelfTanhNormal", bound="TanhNormal")


def log_one_minus_tanh_squared(u: th.Tensor) -> th.Tensor:
    """``log(1 - tanh(u)²)`` without cancellation: ``2 (log 2 - u - softplus(-2u))``."""
    return 2.0 * (_LOG_2 - u - nn.functional.softplus(-2.0 * u))


def clamp_action(actions: th.Tensor) -> th.Tensor:
    """Clamp squashed actions to ``±(1 - ACTION_EPS)`` so that ``atanh`` stays finite."""
    return actions.clamp(-1.0 + ACTION_EPS, 1.0 - ACTION_EPS)


class TanhNormal(Distribution):
    """Tanh-squashed diagonal Gaussian with a state-dependent, clamped log-std.

    Args:
        action_dim: number of independent action dimensions (2 for a planar force).
    """

    distribution: Normal

    def __init__(self, action_dim: int) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.gaussian_actions: th.Tensor | None = None

    def proba_distribution_net(
        self, latent_dim: int, log_std_init: float = 0.0
    ) -> tuple[nn.Linear, nn.Linear]:
        """Create the two heads on the actor latent: mean and log-std (of ``u``).

        Args:
            latent_dim: width of the actor latent.
            log_std_init: initial bias of the log-std head (the initial log-std).

        Returns:
            ``(mean_net, log_std_net)``.
        """
        mean_net = nn.Linear(latent_dim, self.action_dim)
        log_std_net = nn.Linear(latent_dim, self.action_dim)
        nn.init.constant_(log_std_net.bias, log_std_init)
        return mean_net, log_std_net

    def proba_distribution(
        self: SelfTanhNormal, mean_actions: th.Tensor, log_std: th.Tensor
    ) -> SelfTanhNormal:
        """Set the pre-tanh Gaussian; ``log_std`` is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``."""
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        self.distribution = Normal(mean_actions, log_std.exp())
        return self

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        """Log-density of squashed actions, computed from the actions alone (see module doc).

        Args:
            actions: actions in ``[-1, 1]``, shape ``(batch, action_dim)``.

        Returns:
            shape ``(batch,)``.
        """
        actions = clamp_action(actions)
        log1p_pos, log1p_neg = th.log1p(actions), th.log1p(-actions)
        gaussian_actions = 0.5 * (log1p_pos - log1p_neg)
        log_det = log1p_pos + log1p_neg
        return sum_independent_dims(self.distribution.log_prob(gaussian_actions) - log_det)

    def log_prob_pre_tanh(self, gaussian_actions: th.Tensor) -> th.Tensor:
        """Exact log-density of ``tanh(u)`` given ``u`` itself (not for PPO's stored log-prob).

        Args:
            gaussian_actions: pre-tanh samples ``u``, shape ``(batch, action_dim)``.

        Returns:
            shape ``(batch,)``.
        """
        log_det = log_one_minus_tanh_squared(gaussian_actions)
        return sum_independent_dims(self.distribution.log_prob(gaussian_actions) - log_det)

    def entropy(self) -> th.Tensor:
        """Entropy of the pre-tanh Gaussian (a proxy; see module doc), shape ``(batch,)``."""
        return sum_independent_dims(self.distribution.entropy())

    def sample(self) -> th.Tensor:
        """Reparametrised sample ``clamp(tanh(u))``; ``u`` is kept in ``gaussian_actions``."""
        self.gaussian_actions = self.distribution.rsample()
        return clamp_action(th.tanh(self.gaussian_actions))

    def mode(self) -> th.Tensor:
        """Deterministic action ``tanh(mean)``."""
        self.gaussian_actions = self.distribution.mean
        return th.tanh(self.gaussian_actions)

    def actions_from_params(
        self, mean_actions: th.Tensor, log_std: th.Tensor, deterministic: bool = False
    ) -> th.Tensor:
        """Set the parameters, then sample (or take the mode)."""
        self.proba_distribution(mean_actions, log_std)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(
        self, mean_actions: th.Tensor, log_std: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """Sample and return ``(actions, log_prob(actions))``, from the action as in PPO."""
        actions = self.actions_from_params(mean_actions, log_std)
        return actions, self.log_prob(actions)
