"""Where training maps come from: the `MapSource` protocol and an in-memory implementation.

`wm_encoder.training` never iterates over a data loader; it asks its source for the batch of
step t, ``source.batch(t, batch_size, seed)``. Because that batch is a deterministic function
of its arguments, a run resumed at step k sees exactly the batches an uninterrupted run would
have seen, with no sampler state to checkpoint. The on-disk dataset (`wm_encoder.dataset`)
implements the same protocol; `ArrayMapSource` serves tests and small runs from one array.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class MapSource(Protocol):
    """A collection of global maps that serves reproducible random batches."""

    def __len__(self) -> int:
        """Number of maps (frames)."""
        ...

    def batch(self, step: int, batch_size: int, seed: int) -> np.ndarray:
        """(batch_size, S, S, 3) uint8 maps, a deterministic function of the arguments."""
        ...


class ArrayMapSource:
    """A `MapSource` over an in-memory (N, S, S, 3) uint8 array.

    Batch `step` holds ``maps[i]`` for ``i = rng.integers(N, size=batch_size)`` with
    ``rng = np.random.default_rng((seed, step))``: uniform sampling with replacement.
    """

    def __init__(self, maps: np.ndarray) -> None:
        maps = np.asarray(maps)
        if (maps.dtype != np.uint8 or maps.ndim != 4 or maps.shape[3] != 3
                or maps.shape[1] != maps.shape[2] or maps.shape[0] < 1):
            raise ValueError("maps must be uint8 of shape (N, S, S, 3) with N >= 1, got "
                             f"{maps.dtype} {maps.shape}")
        self.maps = maps

    def __len__(self) -> int:
        return int(self.maps.shape[0])

    def batch(self, step: int, batch_size: int, seed: int) -> np.ndarray:
        """(batch_size, S, S, 3) uint8: maps drawn with the generator of (seed, step)."""
        if step < 0 or batch_size < 1 or seed < 0:
            raise ValueError(f"need step >= 0, batch_size >= 1, seed >= 0; got step={step}, "
                             f"batch_size={batch_size}, seed={seed}")
        rng = np.random.default_rng((seed, step))
        return self.maps[rng.integers(len(self), size=batch_size)]
