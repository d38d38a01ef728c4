"""Lazy access to a collected map dataset: episode splits, resumable batches, full passes.

`MapDataset` reads and checks the manifest of a collection (`wm_encoder.shards`) but opens
no shard until frames are asked for. `MapDataset.split` holds episodes out (never frames: the
maps of one episode are strongly correlated, so a frame split would leak). A `MapSubset`
serves

- ``batch(step, batch_size, seed)``: random training batches, a pure function of the
  arguments, so training resumes at any step with no iterator state (the `MapSource`
  protocol of `wm_encoder.sources`), while decompressing only a few shards per block of steps;
- ``iterate(batch_size, fields)``: one ordered pass over every frame, for evaluation and
  probes, with the ground truth alongside the maps if asked;
- ``ground_truth()``: the small arrays of every frame, without inflating a single map.

Sampling scheme of `MapSubset.batch`
------------------------------------
Let K be the number of shards holding frames of the subset and G = min(4, K) the group size.
The K shards are dealt into ceil(K / G) groups by a permutation drawn from
``default_rng((seed, 1, epoch))``; a *block* is ``steps_per_block = max(1, round(G * (subset
frames / K) / batch_size))`` consecutive steps, so one block draws about as many maps as its
group holds. Step t belongs to block ``b = t // steps_per_block``, i.e. to group ``b %
n_groups`` of the permutation of epoch ``b // n_groups``. Its maps are drawn from the subset's
frames inside that group (uniformly, without replacement unless the batch is larger than the
group) by ``default_rng((seed, 2, t))``. Consequences: each step decompresses nothing new
except at a block's first step (the group's subset maps stay in a small LRU cache); every
epoch of blocks visits every shard exactly once, so every frame of the subset is reachable
and, over many blocks, shards are sampled in proportion to their subset frames (exactly so
when groups hold equal numbers of frames; a frame in a smaller group, e.g. the last group of
an epoch when G does not divide K, is drawn slightly more often). Frames of the other split
are never returned, because only the subset's rows of a shard are ever indexed.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from wm_encoder.config import CollectConfig
from wm_encoder.shards import (
    FIELDS,
    GROUND_TRUTH_FIELDS,
    check_shards,
    read_manifest,
    read_shard,
    shard_scenario,
)

__all__ = ["SHARDS_PER_BLOCK", "MapDataset", "MapSubset", "split_episodes"]

SHARDS_PER_BLOCK = 4
"""Shards whose maps one block of training steps draws from (see the module docstring)."""


def split_episodes(episode_ids: Iterable[int], val_fraction: float = 0.1, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Split the unique episode ids into (train ids, val ids), each sorted.

    A seeded shuffle of the unique ids; the first ``round(val_fraction * n)`` go to validation
    (8064 episodes, 0.1 → 7258 / 806).
    """
    ids = np.unique(np.asarray(list(episode_ids), dtype=np.int64))
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction={val_fraction} must be in (0, 1)")
    n_val = round(val_fraction * len(ids))
    if n_val < 1 or n_val >= len(ids):
        raise ValueError(f"val_fraction={val_fraction} of {len(ids)} episodes gives {n_val} "
                         "validation episodes; both splits need at least one")
    order = np.random.default_rng(seed).permutation(ids)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class MapDataset:
    """A collection folder written by `wm_encoder.collect`, checked on opening.

    Opening validates ``manifest.json`` and that every listed shard exists with its recorded
    size (``verify=True`` also checks every sha256, reading all files); ``ValueError`` names
    the file at fault. Shards are read only when frames are asked for.

    Attributes: ``root``, ``manifest``, ``config`` (the `CollectConfig`), ``map_size``,
    ``occupancy_cells``, ``complete`` (False for a collection still in progress), ``n_frames``,
    ``episode_ids`` (unique, sorted int64) and ``shards`` (the manifest's shard entries).
    """

    def __init__(self, root: str | Path, verify: bool = False) -> None:
        self.root = Path(root)
        self.manifest: dict[str, Any] = read_manifest(self.root)
        check_shards(self.root, self.manifest, verify=verify)
        self.config = CollectConfig.from_dict(self.manifest["config"])
        self.map_size: int = self.manifest["map_size"]
        self.occupancy_cells: int = self.manifest["occupancy_cells"]
        self.complete: bool = self.manifest["complete"]
        self.shards: list[dict[str, Any]] = self.manifest["shards"]
        self._frame_episodes = [
            np.repeat(np.asarray(s["episode_ids"], np.int64), s["episode_frames"])
            for s in self.shards]
        self.n_frames = int(sum(s["n_frames"] for s in self.shards))
        self.episode_ids = np.unique(np.concatenate(
            [np.asarray(s["episode_ids"], np.int64) for s in self.shards] or
            [np.empty(0, np.int64)]))

    def __len__(self) -> int:
        return self.n_frames

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple[MapSubset, MapSubset]:
        """(train, val) subsets by episode; see `split_episodes`."""
        train, val = split_episodes(self.episode_ids, val_fraction, seed)
        return self.subset(train), self.subset(val)

    def subset(self, episode_ids: Iterable[int]) -> MapSubset:
        """The frames of the given episodes (ids must exist in the collection)."""
        return MapSubset(self, episode_ids)

    def read(self, shard: int, fields: Iterable[str]) -> dict[str, np.ndarray]:
        """Fields of the shard at position `shard` of the manifest, checked against it."""
        entry = self.shards[shard]
        fields = list(fields)
        path = self.root / entry["file"]
        arrays = read_shard(path, [*fields, "episode_id"])
        if not np.array_equal(arrays["episode_id"], self._frame_episodes[shard]):
            raise ValueError(f"shard {path} does not hold the episodes and frames that "
                             "manifest.json lists for it")
        if "maps" in arrays and arrays["maps"].shape[1] != self.map_size:
            raise ValueError(f"shard {path} holds {arrays['maps'].shape[1]}px maps, "
                             f"manifest.json says {self.map_size}")
        if "occupancy" in arrays and arrays["occupancy"].shape[1] != self.occupancy_cells:
            raise ValueError(f"shard {path} has a {arrays['occupancy'].shape[1]}-cell "
                             f"occupancy grid, manifest.json says {self.occupancy_cells}")
        return {name: arrays[name] for name in fields}


class MapSubset:
    """The frames of some episodes of a `MapDataset` (see the module docstring for `batch`)."""

    def __init__(self, dataset: MapDataset, episode_ids: Iterable[int],
                 shards_per_block: int = SHARDS_PER_BLOCK,
                 cache_shards: int | None = None) -> None:
        ids = np.unique(np.asarray(list(episode_ids), dtype=np.int64))
        unknown = np.setdiff1d(ids, dataset.episode_ids)
        if unknown.size:
            raise ValueError(f"episode ids {unknown[:5].tolist()} are not in {dataset.root}")
        if shards_per_block < 1:
            raise ValueError(f"shards_per_block={shards_per_block} must be >= 1")
        self.dataset = dataset
        self.episode_ids = ids
        shard_list, rows = [], []
        for position, frame_episodes in enumerate(dataset._frame_episodes):
            selected = np.flatnonzero(np.isin(frame_episodes, ids))
            if selected.size:
                shard_list.append(position)
                rows.append(selected)
        self._shards = np.asarray(shard_list, np.int64)
        self._rows = rows
        self._counts = np.asarray([r.size for r in rows], np.int64)
        self._length = int(self._counts.sum())
        self.group_size = max(1, min(shards_per_block, len(rows)))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_shards = cache_shards if cache_shards is not None else self.group_size

    def __len__(self) -> int:
        """Number of frames."""
        return self._length

    # --- random batches -------------------------------------------------------------------
    def steps_per_block(self, batch_size: int) -> int:
        """Consecutive steps that draw from the same group of shards."""
        mean_frames = self._length / max(1, len(self._rows))
        return max(1, round(self.group_size * mean_frames / batch_size))

    def _draw(self, step: int, batch_size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(positions in the subset's shard list, indices into those shards' subset rows)."""
        if isinstance(step, bool) or step < 0 or batch_size < 1 or seed < 0:
            raise ValueError(f"need step >= 0, batch_size >= 1, seed >= 0; got step={step}, "
                             f"batch_size={batch_size}, seed={seed}")
        if not self._length:
            raise ValueError("the subset holds no frames")
        n_groups = math.ceil(len(self._rows) / self.group_size)
        epoch, group = divmod(step // self.steps_per_block(batch_size), n_groups)
        order = np.random.default_rng((seed, 1, epoch)).permutation(len(self._rows))
        members = np.sort(order[group * self.group_size:(group + 1) * self.group_size])
        ends = np.cumsum(self._counts[members])
        total = int(ends[-1])
        picks = np.random.default_rng((seed, 2, step)).choice(
            total, size=batch_size, replace=batch_size > total)
        where = np.searchsorted(ends, picks, side="right")
        local = picks - (ends[where] - self._counts[members][where])
        return members[where], local

    def sample_indices(self, step: int, batch_size: int, seed: int
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Which frames ``batch(step, batch_size, seed)`` returns.

        (position of the shard in ``dataset.shards``, row in that shard file), each (batch_size,)
        int64.
        """
        members, local = self._draw(step, batch_size, seed)
        rows = np.array([self._rows[m][i] for m, i in zip(members, local, strict=True)],
                        dtype=np.int64).reshape(-1)
        return self._shards[members], rows

    def batch(self, step: int, batch_size: int, seed: int) -> np.ndarray:
        """(batch_size, S, S, 3) uint8 maps: a deterministic function of the arguments."""
        members, local = self._draw(step, batch_size, seed)
        size = self.dataset.map_size
        out = np.empty((batch_size, size, size, 3), np.uint8)
        for member in np.unique(members):
            mask = members == member
            out[mask] = self._subset_maps(int(member))[local[mask]]
        return out

    def _subset_maps(self, member: int) -> np.ndarray:
        """The subset's maps of one of its shards, through the LRU cache."""
        if member in self._cache:
            self._cache.move_to_end(member)
            return self._cache[member]
        maps = self.dataset.read(int(self._shards[member]), ("maps",))["maps"]
        rows = self._rows[member]
        maps = maps if rows.size == maps.shape[0] else maps[rows]
        self._cache[member] = maps
        while len(self._cache) > max(1, self._cache_shards):
            self._cache.popitem(last=False)
        return maps

    # --- ordered passes -------------------------------------------------------------------
    def iterate(self, batch_size: int, fields: Iterable[str] = ("maps",)
                ) -> Iterator[dict[str, np.ndarray]]:
        """One pass over every frame, shard by shard in manifest order, rows in file order.

        It yields dicts of the requested fields with `batch_size` frames each (the last may hold
        fewer). Only the requested fields are decompressed.
        """
        fields = list(dict.fromkeys(fields))
        unknown = sorted(set(fields) - set(FIELDS))
        if unknown or not fields:
            raise ValueError(f"fields must be a non-empty selection of {sorted(FIELDS)}, got "
                             f"{fields}")
        if batch_size < 1:
            raise ValueError(f"batch_size={batch_size} must be >= 1")
        carry: dict[str, np.ndarray] | None = None
        for member, shard in enumerate(self._shards):
            arrays = self.dataset.read(int(shard), fields)
            rows = self._rows[member]
            current = {k: v if rows.size == v.shape[0] else v[rows] for k, v in arrays.items()}
            start = 0
            if carry is not None:
                start = min(batch_size - len(carry[fields[0]]), rows.size)
                carry = {k: np.concatenate([carry[k], current[k][:start]]) for k in fields}
                if len(carry[fields[0]]) < batch_size:
                    continue
                yield carry
                carry = None
            while start + batch_size <= rows.size:
                yield {k: v[start:start + batch_size] for k, v in current.items()}
                start += batch_size
            if start < rows.size:
                carry = {k: v[start:] for k, v in current.items()}
        if carry is not None:
            yield carry

    def ground_truth(self) -> dict[str, np.ndarray]:
        """The ground truth of every frame, in `iterate` order.

        Its fields are episode_id, step, n_agents, occupancy and mean_goal_distance, read without
        decompressing any map.
        """
        parts: dict[str, list[np.ndarray]] = {k: [] for k in GROUND_TRUTH_FIELDS}
        for member, shard in enumerate(self._shards):
            arrays = self.dataset.read(int(shard), GROUND_TRUTH_FIELDS)
            for name, array in arrays.items():
                parts[name].append(array[self._rows[member]])
        cells = self.dataset.occupancy_cells
        empty = {"occupancy": (0, cells, cells)}
        return {k: np.concatenate(v) if v else np.empty(empty.get(k, (0,)), FIELDS[k])
                for k, v in parts.items()}

    def frame_scenarios(self) -> np.ndarray:
        """(F,) str: the scenario family of every frame, in `iterate` order.

        From the manifest alone (each shard holds one family; ``open`` for entries written
        before families), so nothing is read from the shards.
        """
        names = [np.full(rows.size, shard_scenario(self.dataset.shards[int(shard)]))
                 for shard, rows in zip(self._shards, self._rows, strict=True)]
        return np.concatenate(names) if names else np.empty(0, str)
