"""The SB3 features extractor of WM-MAPPO, which carries the run's "map → h".

DESIGN ("Where the world model sits in training") asks for the frozen encoder to run **once
per environment step on the map**, never once per agent and never again in PPO's epochs.
`sb3_ext.map_to_latent.MapToLatent` is the single place where maps become h; the env side
(`sb3_ext.observations.LayoutWrapper`) routes every encoding through it, once per env step (and
on reset), and writes h into the observation, so h is stored once in SB3's rollout buffer and
never recomputed. This module is the policy side:

- `FrozenEncoderExtractor` is the SB3 ``BaseFeaturesExtractor`` of a WM-MAPPO policy. Its
  ``forward`` is the identity on the flat ``[local | h]`` observation (``features_dim`` = the
  observation size), so nothing runs an encoder inside PPO epochs. It holds the `MapToLatent`
  in a plain (non-``nn.Module``) attribute, so the encoder is outside the policy's module tree:
  SB3's orthogonal init (``module.apply``), ``set_training_mode(True)``, ``policy.to(device)``,
  the optimizer (``policy.parameters()``) and ``policy.state_dict()`` never see it.
  `FrozenEncoderExtractor.encode_maps` gives the actor-only evaluation path (`sb3_ext.evaluate`)
  the same "map → h" as training. A "wm-local" policy's observation is ``[local | f | h]``;
  the extractor is the identity on it just the same (f too is written by the env, from the
  same single encoder call).

Usage (`sb3_ext.builder.policy_kwargs` builds these kwargs for training and loading)::

    map_to_h = MapToLatent(load_encoder("encoder.pt"))
    venv = make_mapf_vec_env("wm-mappo", n_agents, encoder=map_to_h)
    model = PPO(ThesisPolicy, venv, policy_kwargs=dict(
        obs_dim=venv.obs_dim, context_dim=venv.context_dim,
        critic_slice=venv.slices["critic"], **extractor_kwargs(map_to_h)))

The extractor's kwargs hold the encoder, so ``model.save`` stores it (cloudpickled with the
policy kwargs) and ``PPO.load`` gives it back.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from sb3_ext.map_to_latent import MapEncoderLike, MapToLatent


class FrozenEncoderExtractor(BaseFeaturesExtractor):
    """SB3 features extractor of WM-MAPPO: identity on ``[local | h]``, encoder held aside.

    Args:
        observation_space: the flat ``Box`` of the "wm-mappo" layout.
        encoder: the `MapToLatent` the env uses (or a `MapEncoderLike`, wrapped), for
            `encode_maps`; None for a policy that only trains on stored observations.

    ``forward`` returns the observations flattened, unchanged: h is already in them, computed
    once per env step by the env's `MapToLatent`. The encoder is not a submodule (see the
    module docstring), so this extractor has no parameters at all.
    """

    def __init__(self, observation_space: spaces.Space,
                 encoder: MapEncoderLike | MapToLatent | None = None) -> None:
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        # a plain attribute: nn.Module registers only Modules, Parameters and buffers
        self.map_to_h: MapToLatent | None = None if encoder is None else MapToLatent.of(encoder)

    @property
    def latent_dim(self) -> int:
        """dim(h) of the held encoder."""
        return self._home().latent_dim

    def encode_maps(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) for uint8 maps (B, S, S, 3): `MapToLatent.encode_maps`."""
        return self._home().encode_maps(maps)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """The observations as (B, features_dim), values unchanged."""
        return th.flatten(observations, start_dim=1)

    def _home(self) -> MapToLatent:
        if self.map_to_h is None:
            raise ValueError("this FrozenEncoderExtractor holds no encoder; build the policy "
                             "with features_extractor_kwargs=extractor_kwargs(map_to_h)"
                             "['features_extractor_kwargs']")
        return self.map_to_h


def extractor_kwargs(encoder: MapEncoderLike | MapToLatent) -> dict[str, Any]:
    """The policy kwargs that make a policy's extractor a `FrozenEncoderExtractor` of `encoder`.

    Pass the same `MapToLatent` the env was built with.
    """
    return {"features_extractor_class": FrozenEncoderExtractor,
            "features_extractor_kwargs": {"encoder": MapToLatent.of(encoder)}}
