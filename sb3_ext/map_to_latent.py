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

**Agent-specific context ("wm-local").** A representation may also offer a spatial feature
map (`SpatialMapEncoderLike`: ``spatial_dim`` C, ``spatial_size`` s, ``spatial_origin_px``,
``encode_spatial``), computed in the same pass as h. `MapToLatent.encode_local` then gives,
from ONE encoder call on B maps, h (B, L) and for M robots the local vector f (M, C): the
feature map of each robot's scene bilinearly sampled at the robot's own position.

The geometry (`feature_coordinates`, `sample_bilinear`: imported from `wm_encoder.spatial`,
which the spatial probe of `wm_encoder.probe` shares, so the probe scores what the policy
sees): a robot at normalized position (p_x, p_y) = (x, y) / half_size is at the continuous
pixel coordinates of ``mapf_env.global_map.GlobalMap.to_pixels``, column ``(p_x + 1) · S / 2``
and row ``(1 − p_y) · S / 2`` (row 0 the top, pixel k covering [k, k + 1)), the centre of its
own blob on the map. Feature cell (i, j) of an s × s map is centred at pixel coordinates
``origin + (i, j) · S / s`` (``spatial_origin_px`` = origin: 0.5 for stride-2 / padding-1
convolutions, whose cell j reads input pixels centred on ``2^k · j``; half a cell for average
pooling). `sample_bilinear` interpolates between the four nearest cell centres, in cell-index
units (grid_sample's ``align_corners=True`` reading of cell centres) and clamps to the
outermost centres (``padding_mode="border"``), so a robot between the last centre and the wall
reads the border cells.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from wm_encoder.spatial import feature_coordinates, sample_bilinear

if TYPE_CHECKING:
    from sb3_ext.latent_normalization import LatentNormalization

MAP_ENCODER_FIELDS = ("latent_dim", "map_size", "encode")
"""What a `MapEncoderLike` must have (`check_map_encoder`)."""

SPATIAL_FIELDS = ("spatial_dim", "spatial_size", "spatial_origin_px", "encode_spatial")
"""What a `SpatialMapEncoderLike` has beyond `MAP_ENCODER_FIELDS` (`check_spatial_encoder`)."""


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


@runtime_checkable
class SpatialMapEncoderLike(MapEncoderLike, Protocol):
    """A `MapEncoderLike` that also offers its spatial feature map, from the same pass.

    ``spatial_dim``: channels C of the feature map; ``spatial_size``: its side s;
    ``spatial_origin_px``: the continuous pixel coordinate (along rows and columns alike) of
    cell 0's centre, the cells being ``map_size / spatial_size`` pixels apart (see the module
    docstring). ``encode_spatial(maps)``: uint8 maps (B, S, S, 3) → (h (B, latent_dim),
    features (B, s, s, C)), float32, channels last, h equal to ``encode(maps)`` and both from
    ONE pass of the representation.
    """

    spatial_dim: int
    spatial_size: int
    spatial_origin_px: float

    def encode_spatial(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (B, latent_dim), features (B, s, s, C)) float32 for uint8 maps (B, S, S, 3)."""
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


def check_spatial_encoder(encoder: object, option: str) -> SpatialMapEncoderLike:
    """`encoder` if it (or the encoder a `MapToLatent` wraps) has a spatial feature map.

    Raises ValueError naming `option` (what asked for it, e.g. "algo 'wm-local'") and the
    missing fields of `SpatialMapEncoderLike` otherwise.
    """
    inner = _held_map_to_latent(encoder) or encoder
    inner = inner.encoder if isinstance(inner, MapToLatent) else inner
    missing = [name for name in (*MAP_ENCODER_FIELDS, *SPATIAL_FIELDS)
               if not hasattr(inner, name)]
    if missing:
        raise ValueError(f"{option} needs an encoder with a spatial feature map "
                         f"(SpatialMapEncoderLike: {', '.join(SPATIAL_FIELDS)}), such as "
                         "wm_encoder.export.FrozenEncoder or "
                         f"sb3_ext.representations.DownsampledMap; {type(inner).__name__} "
                         f"lacks {missing}")
    size, channels = inner.spatial_size, inner.spatial_dim
    if not (_is_count(size) and _is_count(channels)) or not np.isfinite(inner.spatial_origin_px):
        raise ValueError(f"{option}: {type(inner).__name__} has spatial_size={size!r}, "
                         f"spatial_dim={channels!r}, spatial_origin_px="
                         f"{inner.spatial_origin_px!r}; need ints >= 1 and a finite origin")
    return inner  # type: ignore[return-value]


def _is_count(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 1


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
        spatial_normalization: the same for every local vector f of `encode_local` (C
            dimensions); needs an encoder with a spatial feature map.

    ``spatial_dim`` is C for an encoder with a spatial feature map (`SpatialMapEncoderLike`),
    else None; only then does `encode_local` work.

    ``n_calls`` and ``n_maps`` count `encode_maps` calls and maps encoded by this object (a
    copy made by pickling, e.g. SuperSuit's one copy per scene, counts on its own).
    It satisfies `MapEncoderLike` itself (``encode`` is `encode_maps`), so it can be given
    wherever an encoder is expected; `MapToLatent.of` never wraps twice.
    """

    def __init__(self, encoder: MapEncoderLike, *, flush_denormal: bool = True,
                 precision: str = "auto",
                 normalization: LatentNormalization | None = None,
                 spatial_normalization: LatentNormalization | None = None) -> None:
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
        spatial = all(hasattr(encoder, name) for name in SPATIAL_FIELDS)
        self.spatial_dim: int | None = int(encoder.spatial_dim) if spatial else None
        if spatial_normalization is not None and (
                self.spatial_dim is None or len(spatial_normalization.shift) != self.spatial_dim):
            raise ValueError(f"spatial_normalization has {len(spatial_normalization.shift)} "
                             f"dimensions, the encoder's spatial_dim is {self.spatial_dim}")
        self.spatial_normalization = spatial_normalization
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
        maps = self._checked_maps(maps)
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

    def encode_local(self, maps: np.ndarray, positions: np.ndarray, scene: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(h (B, latent_dim), f (M, spatial_dim)) float32 from ONE encoder call on `maps`.

        Args:
            maps: uint8 (B, S, S, 3), as for `encode_maps`.
            positions: (M, 2) normalized robot positions (x, y) / half_size (the env's
                ``observe_position`` values).
            scene: (M,) index into `maps` of each robot's scene.

        f[m] is the encoder's spatial feature map of map ``scene[m]`` sampled bilinearly at
        robot m's position (module docstring); h and f are normalized when this object has
        normalizations. Counts as one call of ``n_calls``.
        """
        if self.spatial_dim is None:
            raise ValueError(f"encode_local needs an encoder with a spatial feature map; "
                             f"{type(self.encoder).__name__} has none")
        maps = self._checked_maps(maps)
        positions = np.asarray(positions)
        scene = np.asarray(scene)
        if positions.ndim != 2 or positions.shape[1] != 2 or not np.isfinite(positions).all():
            raise ValueError(f"positions must be finite (M, 2) normalized positions, got "
                             f"shape {positions.shape}")
        if scene.shape != (len(positions),) or not np.issubdtype(scene.dtype, np.integer) or (
                scene.size and (scene.min() < 0 or scene.max() >= len(maps))):
            raise ValueError(f"scene must be ({len(positions)},) ints in [0, {len(maps)}), "
                             f"got {scene.dtype} {scene.shape}")
        with self._fast_inference():
            h, features = self.encoder.encode_spatial(maps)
        h = np.asarray(h, dtype=np.float32)
        features = np.asarray(features, dtype=np.float32)
        side = int(self.encoder.spatial_size)
        expected = (len(maps), side, side, self.spatial_dim)
        if h.shape != (len(maps), self.latent_dim) or features.shape != expected:
            raise ValueError(f"{type(self.encoder).__name__}.encode_spatial returned shapes "
                             f"{h.shape}, {features.shape}; expected "
                             f"({len(maps)}, {self.latent_dim}), {expected}")
        rows, cols = feature_coordinates(positions, self.map_size, side,
                                         float(self.encoder.spatial_origin_px))
        f = sample_bilinear(features, scene, rows, cols)
        if self.normalization is not None:
            h = self.normalization.apply(h)
        if self.spatial_normalization is not None:
            f = self.spatial_normalization.apply(f)
        self.n_calls += 1
        self.n_maps += len(maps)
        return h, f

    def _checked_maps(self, maps: np.ndarray) -> np.ndarray:
        maps = np.asarray(maps)
        size = self.map_size
        if maps.dtype != np.uint8 or maps.ndim != 4 or maps.shape[1:] != (size, size, 3):
            raise ValueError(f"maps must be uint8 of shape (B, {size}, {size}, 3), got "
                             f"{maps.dtype} {maps.shape}")
        return maps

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
