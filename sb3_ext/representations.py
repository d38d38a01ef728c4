"""Map representations without learning, for WM-MAPPO's communication block.

`DownsampledMap` satisfies `sb3_ext.observations.MapEncoderLike` with no weights: h is the
global map average-pooled to ``cells × cells × 3`` and scaled to [0, 1]. It is the trivial
second representation that proves the plug-in interface (anything with ``latent_dim``,
``map_size`` and ``encode``) and a baseline for the learned encoder: "does a coarse occupancy
picture help the critic as much as the autoencoder's h?".
"""

from __future__ import annotations

import numpy as np


class DownsampledMap:
    """Global map (S, S, 3) uint8 → h = average pool to (cells, cells, 3) / 255, flattened.

    Args:
        cells: cells per side of the pooled grid; ``latent_dim = cells * cells * 3``.
        map_size: side S of the maps; must be a multiple of `cells`.

    h is laid out row-major as (row, column, channel) and lies in [0, 1].
    """

    def __init__(self, cells: int = 4, map_size: int = 64) -> None:
        if cells < 1 or map_size < 1 or map_size % cells:
            raise ValueError(f"map_size={map_size} must be a positive multiple of "
                             f"cells={cells} >= 1")
        self.cells = cells
        self.map_size = map_size
        self.latent_dim = cells * cells * 3

    def encode(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) float32 for uint8 maps (B, S, S, 3) or one map (S, S, 3)."""
        maps = np.asarray(maps)
        if maps.ndim == 3:
            maps = maps[None]
        size = self.map_size
        if maps.dtype != np.uint8 or maps.ndim != 4 or maps.shape[1:] != (size, size, 3):
            raise ValueError(f"maps must be uint8 of shape (B, {size}, {size}, 3), got "
                             f"{maps.dtype} {maps.shape}")
        block, count, cells = size // self.cells, len(maps), self.cells
        # Exact integer block sums, one contiguous axis at a time (a float mean over two
        # strided axes at once is ~9x slower), then one correctly rounded division: the sums
        # (at most 255 * S²) are exact in float32.
        rows = maps.reshape(count, cells, block, size * 3).sum(axis=2, dtype=np.uint32)
        sums = rows.reshape(count, cells, cells, block, 3).sum(axis=3)
        return (sums.astype(np.float32) / np.float32(255 * block * block)).reshape(
            count, self.latent_dim)
