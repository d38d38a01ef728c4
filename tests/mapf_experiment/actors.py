"""Untrained actors for the controller and sweep tests (imported as a plain module)."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from sb3_ext.evaluate import ActorPolicy
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.observations import layout_dim
from sb3_ext.policies import ThesisPolicy
from sb3_ext.representations import DownsampledMap
from wm_encoder.config import ModelConfig
from wm_encoder.export import FrozenEncoder
from wm_encoder.model import MapEncoder

D = 14
SMALL_MAP = 16
TINY = ModelConfig(map_size=SMALL_MAP, channels=(4, 8, 8, 8), hidden_dim=16, latent_dim=8)


def make_encoder(kind: str) -> MapToLatent:
    """A `MapToLatent` of `kind`, "pooled" or "conv".

    "pooled": the map average-pooled (h varies a lot between scenes; spatial map 8 × 8);
    "conv": an untrained frozen encoder (h varies little, and with the batch size by float
    rounding; spatial map enc3, 8 channels × 2 × 2).
    """
    torch.manual_seed(1)
    if kind == "pooled":
        return MapToLatent(DownsampledMap(cells=4, map_size=SMALL_MAP, spatial_cells=8))
    return MapToLatent(FrozenEncoder(MapEncoder(TINY)))


def make_actor(layout: str, encoder: str = "pooled", seed: int = 0) -> ActorPolicy:
    """An untrained actor with PyTorch's default init (actions far from 0, so h matters).

    A "wm-local" actor reads local observations of D + 2 (env option observe_position).
    """
    map_to_h = make_encoder(encoder) if layout in ("wm-mappo", "wm-local") else None
    torch.manual_seed(seed)
    context_dim = map_to_h.latent_dim if map_to_h is not None else 0
    spatial_dim = map_to_h.spatial_dim if layout == "wm-local" else 0
    local = D + 2 if layout == "wm-local" else D
    size = layout_dim(layout, local, 3, context_dim, spatial_dim)
    kwargs: dict = {"obs_dim": local + spatial_dim, "context_dim": context_dim,
                    "ortho_init": False}
    if layout == "mappo":
        kwargs["critic_slice"] = (D, size)
    policy = ThesisPolicy(spaces.Box(-np.inf, np.inf, (size,), np.float32),
                          spaces.Box(-1.0, 1.0, (2,), np.float32), lambda _: 3e-4, **kwargs)
    return ActorPolicy(policy.eval(), layout, map_to_h)
