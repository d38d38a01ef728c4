"""``ThesisPolicy``: SB3's ``ActorCriticPolicy`` with the Fig 5.2 network and a Tanh-Normal.

It changes SB3 at its documented hooks only: ``_build_mlp_extractor`` builds a
:class:`~sb3_ext.networks.ThesisMlpExtractor`, ``_build`` creates the two actor heads (mean and a
state-dependent log-std) of :class:`~sb3_ext.distributions.TanhNormal` instead of SB3's
state-independent ``log_std`` parameter, and ``_get_action_dist_from_latent`` feeds both heads
to the distribution. Rollouts, ``evaluate_actions``, ``predict`` and saving are SB3's own.
With ``value_norm=True`` the value layer is a :class:`~sb3_ext.value_norm.NormalizedValueHead`
(MAPPO's ValueNorm: denormalized values everywhere, normalized ones inside
``normalized_outputs()``, which :class:`~sb3_ext.normalizing_ppo.NormalizingPPO` enters for its
update); it has the plain layer's parameters and initialization plus the statistics' buffers.

Observations stay a flat ``Box`` laid out ``[local obs | context h | critic-only part]``:

- IPPO: ``[local]`` (``context_dim=0``).
- WM-MAPPO: ``[local | h]`` (``context_dim=dim(h)``), actor and critic both read it.
- MAPPO: ``[local | critic input]`` with ``critic_slice=(obs_dim, total)``; the actor reads only
  ``local``, so actions never depend on the critic-only part.

The action space must be ``Box(-1, 1)``: actions are ``tanh`` outputs and SB3 then only clips
(a no-op), so ``predict(obs, deterministic=True)`` returns exactly ``tanh(mean)``. Wrap other
bounds with ``gymnasium.wrappers.RescaleAction``.

Orthogonal init (``ortho_init=True``) follows SB3's gains: √2 for the extractors, 0.01 for both
actor heads, 1 for the value layer; the log-std head's bias is then set to ``log_std_init``
(SB3's init zeroes biases), so the initial std is ``exp(log_std_init)`` for every state.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_ext.distributions import TanhNormal
from sb3_ext.networks import FeatureSlice, ThesisMlpExtractor, as_feature_slice
from sb3_ext.value_norm import NormalizedValueHead


class ThesisPolicy(ActorCriticPolicy):
    """Actor-critic policy of the thesis (Fig 5.2, Tanh-Normal actions).

    Args:
        observation_space: flat ``Box`` ``[local obs | context | critic-only part]``.
        action_space: ``Box(-1, 1, (action_dim,))``.
        lr_schedule: learning-rate schedule (given by the algorithm).
        obs_dim: size of the local obs. ``None``: all features not in the context, which
            needs ``critic_slice=None``.
        context_dim: size of the context ``h`` after the local obs; 0 for IPPO/MAPPO.
        width: trunk width when there is no context (see :mod:`sb3_ext.networks`).
        critic_slice: ``(start, stop)`` (or a step-1 ``slice``, e.g.
            ``sb3_ext.observations.layout_slices(...)["critic"]``) of the features the critic reads;
            ``None``: the actor's ``[local | h]``.
        log_std_init: initial log-std of the pre-tanh Gaussian (bias of the log-std head).
        activation_fn: trunk activation, LeakyReLU as in the thesis.
        value_norm: value layer with MAPPO's ValueNorm (needs ``NormalizingPPO`` to update
            its statistics and train on normalized targets).
        spatial_dim: size of "wm-local"'s f, the last values of the local obs part; read
            only with `spatial_projection`.
        spatial_projection: None, or k: f enters the trunks through a learned linear map to
            k values (``PPOConfig.f_projection``; :class:`~sb3_ext.networks.ThesisTrunk`).
        context_projection: None, or k: h enters the trunks through a learned linear map to
            k values (``PPOConfig.h_projection``). The observation is the same either way.
        kwargs: passed to ``ActorCriticPolicy`` (``ortho_init``, ``features_extractor_class``,
            ``optimizer_class``...). ``net_arch`` and ``use_sde`` are not supported.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        obs_dim: int | None = None,
        context_dim: int = 0,
        width: int = 128,
        critic_slice: FeatureSlice | slice | None = None,
        log_std_init: float = 0.0,
        activation_fn: type[nn.Module] = nn.LeakyReLU,
        value_norm: bool = False,
        spatial_dim: int = 0,
        spatial_projection: int | None = None,
        context_projection: int | None = None,
        **kwargs: Any,
    ) -> None:
        _check_action_space(action_space)
        if kwargs.get("net_arch") is not None:
            raise ValueError(
                "net_arch is not used: ThesisPolicy builds Fig 5.2; set width/context_dim"
            )
        if kwargs.get("use_sde"):
            raise ValueError("ThesisPolicy uses a Tanh-Normal distribution, not gSDE")
        if obs_dim is None and critic_slice is not None:
            raise ValueError("obs_dim is required when critic_slice is given")
        self.obs_dim = obs_dim
        self.context_dim = context_dim
        self.width = width
        self.critic_slice = None if critic_slice is None else as_feature_slice(critic_slice)
        self.value_norm = value_norm
        self.spatial_dim = spatial_dim
        self.spatial_projection = spatial_projection
        self.context_projection = context_projection
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            log_std_init=log_std_init,
            activation_fn=activation_fn,
            **kwargs,
        )

    def _build_mlp_extractor(self) -> None:
        obs_dim = self.features_dim - self.context_dim if self.obs_dim is None else self.obs_dim
        self.mlp_extractor = ThesisMlpExtractor(
            self.features_dim,
            obs_dim,
            context_dim=self.context_dim,
            width=self.width,
            critic_slice=self.critic_slice,
            activation_fn=self.activation_fn,
            spatial_dim=self.spatial_dim,
            spatial_projection=self.spatial_projection,
            context_projection=self.context_projection,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        self.action_dist = TanhNormal(get_action_dim(self.action_space))
        self._build_mlp_extractor()
        self.action_net, self.log_std_net = self.action_dist.proba_distribution_net(
            latent_dim=self.mlp_extractor.latent_dim_pi, log_std_init=self.log_std_init
        )
        latent_dim_vf = self.mlp_extractor.latent_dim_vf
        self.value_net = (NormalizedValueHead(latent_dim_vf) if self.value_norm
                          else nn.Linear(latent_dim_vf, 1))
        if self.ortho_init:
            self._init_weights_orthogonal()
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _init_weights_orthogonal(self) -> None:
        """SB3's orthogonal init with its gains, then restore the initial log-std bias."""
        module_gains: dict[nn.Module, float] = {
            self.pi_features_extractor: np.sqrt(2),
            self.vf_features_extractor: np.sqrt(2),
            self.mlp_extractor: np.sqrt(2),
            self.action_net: 0.01,
            self.log_std_net: 0.01,
            self.value_net: 1.0,
        }
        for module, gain in module_gains.items():
            module.apply(partial(self.init_weights, gain=gain))
        nn.init.constant_(self.log_std_net.bias, self.log_std_init)

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> TanhNormal:
        return self.action_dist.proba_distribution(
            self.action_net(latent_pi), self.log_std_net(latent_pi)
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        del data["net_arch"]  # SB3's default MLP architecture, unused here
        data.update(
            obs_dim=self.obs_dim,
            context_dim=self.context_dim,
            width=self.width,
            critic_slice=self.critic_slice,
            value_norm=self.value_norm,
            spatial_dim=self.spatial_dim,
            spatial_projection=self.spatial_projection,
            context_projection=self.context_projection,
        )
        return data


def _check_action_space(action_space: spaces.Space) -> None:
    if not (
        isinstance(action_space, spaces.Box)
        and np.all(action_space.low == -1.0)
        and np.all(action_space.high == 1.0)
    ):
        raise ValueError(
            f"ThesisPolicy needs a Box(-1, 1) action space, got {action_space}; "
            "wrap the env with gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)"
        )
