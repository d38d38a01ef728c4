"""Map representations without learning, for WM-MAPPO's communication block.

`DownsampledMap` satisfies `sb3_ext.map_to_latent.SpatialMapEncoderLike` with no weights: h is
the global map average-pooled to ``cells × cells × 3`` and scaled to [0, 1], and its spatial
feature map (for "wm-local") the map average-pooled to ``spatial_cells × spatial_cells × 3``.
It is the trivial second representation that proves the plug-in interface (anything with
``latent_dim``, ``map_size`` and ``encode``; ``spatial_*`` and ``encode_spatial`` for a
spatial output) and a baseline for the learned encoder: "does a coarse occupancy picture help
the critic as much as the autoencoder's h?".
"""

from __future__ import annotations

import numpy as np


class DownsampledMap:
    """Global map (S, S, 3) uint8 → h = average pool to (cells, cells, 3) / 255, flattened.

    Args:
        cells: cells per side of the pooled grid; ``latent_dim = cells * cells * 3``.
        map_size: side S of the maps; must be a multiple of `cells`.
        spatial_cells: cells per side of the spatial feature map of `encode_spatial` (the
            same pooling, channels last, ``spatial_dim = 3``); None: `cells`. Must divide
            `map_size`.

    h is laid out row-major as (row, column, channel) and lies in [0, 1]. A spatial cell
    averages a block of ``S / spatial_cells`` pixels, so its centre (``spatial_origin_px``)
    lies half a block from the block's top-left corner.
    """

    def __init__(self, cells: int = 4, map_size: int = 64, spatial_cells: int | None = None
                 ) -> None:
        spatial_cells = cells if spatial_cells is None else spatial_cells
        for name, value in (("cells", cells), ("spatial_cells", spatial_cells)):
            if value < 1 or map_size < 1 or map_size % value:
                raise ValueError(f"map_size={map_size} must be a positive multiple of "
                                 f"{name}={value} >= 1")
        self.cells = cells
        self.map_size = map_size
        self.latent_dim = cells * cells * 3
        self.spatial_size = spatial_cells
        self.spatial_dim = 3
        self.spatial_origin_px = 0.5 * map_size / spatial_cells

    def encode(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) float32 for uint8 maps (B, S, S, 3) or one map (S, S, 3)."""
        maps = self._checked(maps)
        return _pooled(maps, self.cells).reshape(len(maps), self.latent_dim)

    def encode_spatial(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (B, latent_dim), pooled map (B, spatial_cells, spatial_cells, 3)) float32."""
        maps = self._checked(maps)
        pooled = _pooled(maps, self.cells)
        spatial = pooled if self.spatial_size == self.cells else _pooled(maps, self.spatial_size)
        return pooled.reshape(len(maps), self.latent_dim), spatial

    def _checked(self, maps: np.ndarray) -> np.ndarray:
        maps = np.asarray(maps)
        if maps.ndim == 3:
            maps = maps[None]
        size = self.map_size
        if maps.dtype != np.uint8 or maps.ndim != 4 or maps.shape[1:] != (size, size, 3):
            raise ValueError(f"maps must be uint8 of shape (B, {size}, {size}, 3), got "
                             f"{maps.dtype} {maps.shape}")
        return maps


def _pooled(maps: np.ndarray, cells: int) -> np.ndarray:
    """(B, cells, cells, 3) float32 block means / 255 of uint8 maps (B, S, S, 3)."""
    count, size = len(maps), maps.shape[1]
    block = size // cells
    # Exact integer block sums, one contiguous axis at a time (a float mean over two strided
    # axes at once is ~9x slower), then one correctly rounded division: the sums (at most
    # 255 * S²) are exact in float32.
    rows = maps.reshape(count, cells, block, size * 3).sum(axis=2, dtype=np.uint32)
    sums = rows.reshape(count, cells, cells, block, 3).sum(axis=3)
    return sums.astype(np.float32) / np.float32(255 * block * block)
