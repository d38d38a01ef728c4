"""Training figures as PNG bytes: reconstructions (thesis Fig 4.2) and loss curves (Fig 4.3).

The reconstructions figure shows validation originals vs their reconstructions.

Figures are drawn on a bare `matplotlib.figure.Figure` (the Agg renderer), never through
pyplot, so the library neither needs a display nor changes the caller's matplotlib backend.
They are returned as bytes so that the caller writes them atomically
(`mapf_common.files.write_atomic`).
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

TILE_PX = 256  # maps are upscaled (nearest neighbour) to about this many pixels a side


def _png(fig: Figure, dpi: int) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def mosaic(rows: Sequence[np.ndarray], scale: int, gap: int = 2) -> np.ndarray:
    """One RGB image of rows of maps.

    Each of `rows` is (N, S, S, 3) uint8, upscaled `scale` times (nearest neighbour), with `gap`
    white pixels between tiles.
    """
    n, size = rows[0].shape[:2]
    tile = size * scale
    pitch = tile + gap
    out = np.full((len(rows) * pitch - gap, n * pitch - gap, 3), 255, np.uint8)
    for r, maps in enumerate(rows):
        big = maps.repeat(scale, axis=1).repeat(scale, axis=2)
        for c in range(n):
            out[r * pitch:r * pitch + tile, c * pitch:c * pitch + tile] = big[c]
    return out


def reconstructions_png(originals: np.ndarray, reconstructions: np.ndarray,
                        title: str = "") -> bytes:
    """PNG of originals (N, S, S, 3) uint8 in the top row, their reconstructions below."""
    if originals.shape != reconstructions.shape or originals.ndim != 4:
        raise ValueError(f"need two (N, S, S, 3) arrays of one shape, got {originals.shape} "
                         f"and {reconstructions.shape}")
    scale = max(1, TILE_PX // originals.shape[1])
    image = mosaic([originals, reconstructions], scale)
    dpi, left, top, pad = 100, 0.3, 0.4, 0.1  # margins in inches: row labels, title, edge
    width, height = image.shape[1] / dpi, image.shape[0] / dpi
    fig_w, fig_h = left + width + pad, top + height + pad
    fig = Figure(figsize=(fig_w, fig_h), dpi=dpi)
    ax = fig.add_axes((left / fig_w, pad / fig_h, width / fig_w, height / fig_h))
    ax.imshow(image, interpolation="nearest")  # one image pixel per output pixel
    ax.set_axis_off()
    for row, name in enumerate(("original", "reconstruction")):
        fig.text(0.5 * left / fig_w, 1 - (top + (row + 0.5) * height / 2) / fig_h, name,
                 rotation=90, ha="center", va="center")
    if title:
        fig.suptitle(title, y=1 - 0.5 * top / fig_h, va="center")
    return _png(fig, dpi)


def loss_curves_png(history: Sequence[dict], title: str = "",
                    train_label: str = "train MSE") -> bytes:
    """PNG of the training loss and the validation MSE against step, log y axis.

    It is drawn from the rows of log.csv.
    """
    steps = [row["step"] for row in history]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    ax.plot(steps, [row["train_loss"] for row in history], label=train_label)
    ax.plot(steps, [row["val_loss"] for row in history], label="validation MSE")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.92)
    return _png(fig, 120)
