"""The plug-in interface of WM-MAPPO's communication block, and the one home of "map → h".

DESIGN ("Where the world model sits in training") asks for the frozen encoder to run **once
per environment step on the map**, never once per agent and never again in PPO's epochs. This
module is what both sides of that contract import, so neither imports the other:

- `MapEncoderLike` is the interface a representation offers (``latent_dim``, ``map_size``,
  ``encode``), and `check_map_encoder` its single check.
- `MapToLatent` owns one such encoder (the trained ``wm_encoder.export.FrozenEncoder`` or
  ``sb3_ext.representations.DownsampledMap``) and is the single place where maps become h:
  `MapToLatent.encode_maps`. It freezes a torch encoder (eval mode, ``requires_grad=False``),
  runs it under ``torch.inference_mode`` and checks the shapes.

The env side (`sb3_ext.observations.LayoutWrapper`, `sb3_ext.vec_env`) routes every encoding
through a `MapToLatent` once per env step and writes h into the observation; the policy side
(`sb3_ext.extractors.FrozenEncoderExtractor`) holds the same object outside the policy's module
tree. The module needs neither Stable-Baselines3 nor torch: torch is used only when it is
already loaded, which it is whenever the encoder is a torch module.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from sb3_ext.latent_normalization import LatentNormalization

MAP_ENCODER_FIELDS = ("latent_dim", "map_size", "encode")
"""What a `MapEncoderLike` must have (`check_map_encoder`)."""


@runtime_checkable
class MapEncoderLike(Protocol):
    """The plug-in interface of WM-MAPPO's communication block: global map → h.

    ``map_size``: side S of the square maps it accepts (must equal the env's ``state()``
    size). ``latent_dim``: length of h. ``encode(maps)``: uint8 maps (B, S, S, 3) with values
    0..255 → float32 array (B, latent_dim). It must be deterministic and must not need
    gradients: h is part of the observation and is stored in SB3's rollout buffer.
    """

    latent_dim: int
    map_size: int

    def encode(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) float32 for uint8 maps (B, S, S, 3)."""
        ...


def check_map_encoder(encoder: object) -> MapEncoderLike:
    """Return `encoder` if it has every field of `MapEncoderLike`.

    Raises ValueError naming the missing ones otherwise.
    """
    missing = [name for name in MAP_ENCODER_FIELDS if not hasattr(encoder, name)]
    if missing:
        raise ValueError(f"encoder {type(encoder).__name__} lacks {missing} of "
                         "MapEncoderLike (latent_dim, map_size, encode)")
    return encoder  # type: ignore[return-value]


class MapToLatent:
    """Global maps → h through one frozen `MapEncoderLike`: the one home of "map → h".

    Args:
        encoder: the representation (``latent_dim``, ``map_size``, ``encode``). A torch
            ``nn.Module`` is put in eval mode with ``requires_grad=False`` on every parameter
            (a ``FrozenEncoder`` already is; this makes any module safe).
        flush_denormal: run a torch encoder with ``torch.set_flush_denormal(True)`` (restored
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
        if isinstance(encoder, MapToLatent) or _held_map_to_latent(encoder) is not None:
            raise TypeError("use MapToLatent.of(...) to reuse an existing MapToLatent")
        check_map_encoder(encoder)
        torch = sys.modules.get("torch")
        if torch is not None and isinstance(encoder, torch.nn.Module):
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
    def of(cls, encoder: MapEncoderLike | MapToLatent) -> MapToLatent:
        """Return `encoder`'s existing `MapToLatent`, else a new one.

        The existing one is `encoder` itself, or the one a holder such as
        `sb3_ext.extractors.FrozenEncoderExtractor` keeps in ``map_to_h``.
        """
        if isinstance(encoder, MapToLatent):
            return encoder
        held = _held_map_to_latent(encoder)
        return held if held is not None else cls(encoder)

    def encode_maps(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) float32 for uint8 maps (B, S, S, 3), S = ``map_size``."""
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
    def _fast_inference(self) -> Iterator[None]:
        torch = sys.modules.get("torch")
        if torch is None:  # no torch loaded: the encoder cannot be a torch module
            yield
            return
        with contextlib.ExitStack() as stack:
            if self.flush_denormal:
                from wm_encoder.model import denormals_flushed

                stack.enter_context(denormals_flushed())
            with torch.inference_mode():
                yield


def _held_map_to_latent(holder: object) -> MapToLatent | None:
    """The `MapToLatent` an object keeps in ``map_to_h`` (an extractor), or None."""
    held = getattr(holder, "map_to_h", None)
    return held if isinstance(held, MapToLatent) else None


def _with_precision(encoder: MapEncoderLike, precision: str) -> MapEncoderLike:
    """`encoder` computing in `precision` (see `MapToLatent`); ValueError if it cannot."""
    if hasattr(encoder, "with_precision"):
        return encoder.with_precision(precision)
    if precision not in ("auto", "float32"):
        raise ValueError(f"precision={precision!r} needs an encoder with with_precision (e.g. "
                         f"wm_encoder.export.FrozenEncoder); {type(encoder).__name__} has "
                         "none: use 'auto' or 'float32'")
    return encoder


def freeze(module: object) -> object:
    """A torch `module` in eval mode with ``requires_grad=False`` on every parameter.

    The module is changed in place.
    """
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    return module.eval()
