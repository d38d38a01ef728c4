"""Positions on a spatial feature map, and what the map shows around them (numpy only).

The one home of the geometry that samples an encoder's spatial feature map (enc3) at a point:
`feature_coordinates` turns normalized world positions into continuous cell indices and
`sample_bilinear` reads the feature map there. ``sb3_ext.map_to_latent`` (the "wm-local"
observation) and `wm_encoder.probe` (the spatial probe) import these same functions, so what
the probe scores is exactly what the policy sees. This module imports numpy only (no torch, no
`mapf_env`): sb3_ext imports it without the world-model extra's torch being loaded.

Geometry. A point at normalized position (p_x, p_y) = (x, y) / half_size is at the continuous
pixel coordinates of ``mapf_env.global_map.GlobalMap.to_pixels``, column ``(p_x + 1) · S / 2``
and row ``(1 − p_y) · S / 2`` (row 0 the top, pixel k covering [k, k + 1)). Feature cell
(i, j) of an s × s map is centred at pixel coordinates ``origin + (i, j) · S / s``.
`sample_bilinear` interpolates between the four nearest cell centres (grid_sample's
``align_corners=True`` reading of cell centres) and clamps to the outermost centres
(``padding_mode="border"``).

Local ground truth. `disc_means` is the mean of map channels over the pixels whose centres lie
within a radius of a point: with channel 0 (robots) the local robot occupancy, with channel 2
(walls and obstacles) the local obstacle presence, exact for what the map shows.
"""

from __future__ import annotations

import numpy as np

__all__ = ["disc_means", "feature_coordinates", "pixel_coordinates", "sample_bilinear"]


def pixel_coordinates(positions: np.ndarray, map_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) float64 (M,) continuous pixel coordinates of normalized `positions` (M, 2)."""
    points = np.asarray(positions, np.float64)
    half = 0.5 * map_size
    return (1.0 - points[:, 1]) * half, (points[:, 0] + 1.0) * half


def feature_coordinates(positions: np.ndarray, map_size: int, spatial_size: int,
                        origin_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) float64 (M,) on an s × s feature grid of robots at `positions` (M, 2).

    `positions` are normalized, (x, y) / half_size. Cell (i, j)'s centre is at (i, j); the
    pixel convention is ``mapf_env.global_map``'s (module docstring).
    """
    row_px, col_px = pixel_coordinates(positions, map_size)
    cell_px = map_size / spatial_size
    return (row_px - origin_px) / cell_px, (col_px - origin_px) / cell_px


def sample_bilinear(features: np.ndarray, scene: np.ndarray, rows: np.ndarray,
                    cols: np.ndarray) -> np.ndarray:
    """(M, C) float32: `features` (B, s, s, C) of map ``scene[m]`` at (rows[m], cols[m]).

    Bilinear between the four nearest cell centres (cell (i, j) at (i, j)), coordinates
    clamped to [0, s − 1] (the border cells beyond the outermost centres). One vectorized
    gather of the four corners for all M points.
    """
    count, side, _, channels = features.shape
    rows = np.clip(rows, 0.0, side - 1.0)
    cols = np.clip(cols, 0.0, side - 1.0)
    r0 = np.floor(rows).astype(np.intp)
    c0 = np.floor(cols).astype(np.intp)
    r1 = np.minimum(r0 + 1, side - 1)
    c1 = np.minimum(c0 + 1, side - 1)
    wr = (rows - r0).astype(np.float32)[:, None]
    wc = (cols - c0).astype(np.float32)[:, None]
    flat = features.reshape(count * side * side, channels)
    base = np.asarray(scene, np.intp) * side
    top, bottom = (base + r0) * side, (base + r1) * side
    upper = flat[top + c0] * (1 - wc) + flat[top + c1] * wc
    lower = flat[bottom + c0] * (1 - wc) + flat[bottom + c1] * wc
    return (upper * (1 - wr) + lower * wr).astype(np.float32, copy=False)


def disc_means(maps: np.ndarray, scene: np.ndarray, rows: np.ndarray, cols: np.ndarray,
               radius_px: float, channels: tuple[int, ...] = (0, 2)) -> np.ndarray:
    """(M, len(channels)) float64 in [0, 1]: mean of ``maps[scene[m], ..., channel] / 255``.

    Over the pixels of map ``scene[m]`` whose centres (k + 0.5) lie within `radius_px` of the
    continuous pixel coordinates (rows[m], cols[m]) and inside the map (a point near the
    edge averages the pixels it has). Why from the image: the shards do not record robot
    positions, and the map is exactly what the encoder saw.
    """
    maps = np.asarray(maps)
    size = maps.shape[1]
    reach = int(np.ceil(radius_px)) + 1
    offsets = np.arange(-reach, reach + 1)
    rows = np.asarray(rows, np.float64)[:, None, None]
    cols = np.asarray(cols, np.float64)[:, None, None]
    pixel_rows = np.floor(rows).astype(np.intp) + offsets[None, :, None]
    pixel_cols = np.floor(cols).astype(np.intp) + offsets[None, None, :]
    inside = (((pixel_rows + 0.5 - rows) ** 2 + (pixel_cols + 0.5 - cols) ** 2
               <= radius_px ** 2) & (pixel_rows >= 0) & (pixel_rows < size)
              & (pixel_cols >= 0) & (pixel_cols < size))
    r = np.clip(pixel_rows, 0, size - 1)
    c = np.clip(pixel_cols, 0, size - 1)
    which = np.asarray(scene, np.intp)[:, None, None]
    counts = np.maximum(inside.sum(axis=(1, 2)), 1)
    out = np.empty((len(counts), len(channels)))
    for k, channel in enumerate(channels):
        values = maps[which, r, c, channel].astype(np.float64) / 255.0
        out[:, k] = (values * inside).sum(axis=(1, 2)) / counts
    return out
