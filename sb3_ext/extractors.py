"""The one home of "map → h" for WM-MAPPO, and the SB3 features extractor that carries it.

DESIGN ("Where the world model sits in training") asks for the frozen encoder to run **once
per environment step on the map**, never once per agent and never again in PPO's epochs. Two
small classes split that job:

- `MapToLatent` owns the encoder (any `sb3_ext.observations.MapEncoderLike`: the trained
  ``wm_encoder.export.FrozenEncoder`` or ``sb3_ext.representations.DownsampledMap``) and is the
  single place where maps become h: `MapToLatent.encode_maps`. It freezes a torch encoder
  (eval mode, ``requires_grad=False``), runs it under ``torch.inference_mode`` and checks the
  shapes. `sb3_ext.observations.LayoutWrapper` routes every encoding through it, once per env
  step (and on reset), and writes h into the observation, so h is stored once in SB3's rollout
  buffer and never recomputed.
- `FrozenEncoderExtractor` is the SB3 ``BaseFeaturesExtractor`` of a WM-MAPPO policy. Its
  ``forward`` is the identity on the flat ``[local | h]`` observation (``features_dim`` = the
  observation size), so nothing runs an encoder inside PPO epochs. It holds the `MapToLatent`
  in a plain (non-``nn.Module``) attribute, so the encoder is outside the policy's module tree:
  SB3's orthogonal init (``module.apply``), ``set_training_mode(True)``, ``policy.to(device)``,
  the optimizer (``policy.parameters()``) and ``policy.state_dict()`` never see it.
  `FrozenEncoderExtractor.encode_maps` gives the actor-only evaluation path (`sb3_ext.evaluate`)
  the same "map → h" as training.

Usage::

    map_to_h = MapToLatent(load_encoder("encoder.pt"))
    venv = make_vec_env("wm-mappo", n_agents, encoder=map_to_h)
    model = PPO(ThesisPolicy, venv, policy_kwargs=dict(
        obs_dim=venv.obs_dim, context_dim=venv.context_dim,
        **extractor_kwargs(map_to_h)))

The extractor's kwargs hold the encoder, so ``model.save`` stores it (cloudpickled with the
policy kwargs) and ``PPO.load`` gives it back.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from wm_encoder.model import denormals_flushed

if TYPE_CHECKING:
    from sb3_ext.latent_normalization import LatentNormalization
    from sb3_ext.observations import MapEncoderLike


class MapToLatent:
    """Global maps → h through one frozen `MapEncoderLike`: the one home of "map → h".

    Args:
        encoder: the representation (``latent_dim``, ``map_size``, ``encode``). A torch
            ``nn.Module`` is put in eval mode with ``requires_grad=False`` on every parameter
            (a ``FrozenEncoder`` already is; this makes any module safe).
        flush_denormal: run the encoder with ``torch.set_flush_denormal(True)`` (restored
            afterwards): denormal activations from sparse maps are slow on x86 CPUs.
        precision: inference precision of an encoder that offers ``with_precision`` (the
            ``FrozenEncoder``): "auto" (default: bfloat16 where the CPU runs it natively,
            float32 elsewhere; ``wm_encoder.export.resolve_precision``), "float32" or
            "bfloat16". Encoders without it compute as they do; only "auto" and "float32"
            are accepted for them. ``precision`` then holds what is used.
        normalization: a `sb3_ext.latent_normalization.LatentNormalization` applied to every
            h (``(h - shift) · scale``), or None for the encoder's raw h.

    ``n_calls`` and ``n_maps`` count `encode_maps` calls and maps encoded by this object (a
    copy made by pickling, e.g. SuperSuit's one copy per scene, counts on its own).
    It satisfies `MapEncoderLike` itself (``encode`` is `encode_maps`), so it can be given
    wherever an encoder is expected; `MapToLatent.of` never wraps twice.
    """

    def __init__(self, encoder: MapEncoderLike, *, flush_denormal: bool = True,
                 precision: str = "auto",
                 normalization: LatentNormalization | None = None) -> None:
        if isinstance(encoder, MapToLatent | FrozenEncoderExtractor):
            raise TypeError("use MapToLatent.of(...) to reuse an existing MapToLatent")
        missing = [name for name in ("latent_dim", "map_size", "encode")
                   if not hasattr(encoder, name)]
        if missing:
            raise ValueError(f"encoder {type(encoder).__name__} lacks {missing} of "
                             "MapEncoderLike (latent_dim, map_size, encode)")
        if isinstance(encoder, nn.Module):
            freeze(encoder)
        encoder = _with_precision(encoder, precision)
        self.precision: str = getattr(encoder, "precision", "float32")
        self.encoder = encoder
        self.latent_dim = int(encoder.latent_dim)
        self.map_size = int(encoder.map_size)
        self.flush_denormal = flush_denormal
        if normalization is not None and len(normalization.shift) != self.latent_dim:
            raise ValueError(f"normalization has {len(normalization.shift)} dimensions, the "
                             f"encoder's latent_dim is {self.latent_dim}")
        self.normalization = normalization
        self.n_calls = 0
        self.n_maps = 0

    @classmethod
    def of(cls, encoder: MapEncoderLike | MapToLatent | FrozenEncoderExtractor) -> MapToLatent:
        """`encoder`'s existing `MapToLatent` (itself, or an extractor's), else a new one."""
        if isinstance(encoder, FrozenEncoderExtractor):
            return encoder.map_to_h
        return encoder if isinstance(encoder, MapToLatent) else cls(encoder)

    def encode_maps(self, maps: np.ndarray) -> np.ndarray:
        """h (B, latent_dim) float32 for uint8 maps (B, S, S, 3) with S = ``map_size``."""
        maps = np.asarray(maps)
        size = self.map_size
        if maps.dtype != np.uint8 or maps.ndim != 4 or maps.shape[1:] != (size, size, 3):
            raise ValueError(f"maps must be uint8 of shape (B, {size}, {size}, 3), got "
                             f"{maps.dtype} {maps.shape}")
        with self._fast_inference():
            h = np.asarray(self.encoder.encode(maps), dtype=np.float32)
        if h.shape != (len(maps), self.latent_dim):
            raise ValueError(f"{type(self.encoder).__name__}.encode returned shape {h.shape} "
                             f"for {len(maps)} maps; expected ({len(maps)}, {self.latent_dim})")
        if self.normalization is not None:
            h = self.normalization.apply(h)
        self.n_calls += 1
        self.n_maps += len(maps)
        return h

    encode = encode_maps  # MapEncoderLike

    @contextlib.contextmanager
    def _fast_inference(self) -> Any:
        with contextlib.ExitStack() as stack:
            if self.flush_denormal:
                stack.enter_context(denormals_flushed())
            with th.inference_mode():
                yield


def _with_precision(encoder: MapEncoderLike, precision: str) -> MapEncoderLike:
    """`encoder` computing in `precision` (see `MapToLatent`); ValueError if it cannot."""
    if hasattr(encoder, "with_precision"):
        return encoder.with_precision(precision)
    if precision not in ("auto", "float32"):
        raise ValueError(f"precision={precision!r} needs an encoder with with_precision (e.g. "
                         f"wm_encoder.export.FrozenEncoder); {type(encoder).__name__} has "
                         "none: use 'auto' or 'float32'")
    return encoder


def freeze(module: nn.Module) -> nn.Module:
    """`module` in eval mode with ``requires_grad=False`` on every parameter (in place)."""
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    return module.eval()


class FrozenEncoderExtractor(BaseFeaturesExtractor):
    """SB3 features extractor of WM-MAPPO: identity on ``[local | h]``, encoder held aside.

    :param observation_space: the flat ``Box`` of the "wm-mappo" layout.
    :param encoder: the `MapToLatent` the env uses (or a `MapEncoderLike`, wrapped), for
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
        """h (B, latent_dim) for uint8 maps (B, S, S, 3): `MapToLatent.encode_maps`."""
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
    """The policy kwargs that make a policy's extractor a `FrozenEncoderExtractor` of
    `encoder` (pass the same `MapToLatent` the env was built with)."""
    return {"features_extractor_class": FrozenEncoderExtractor,
            "features_extractor_kwargs": {"encoder": MapToLatent.of(encoder)}}
