"""Random start and goal positions with a minimum separation, vectorized.

Robots and goals are drawn together as one set of 2N points, every two at least
`min_separation` apart (VMAS spawns its agents and goals the same way), so no robot starts on a
goal or touching another robot. Points also keep clear of the walls and of obstacles.

Sampling is random sequential adsorption done in rounds: each round draws a batch of uniform
candidates, drops those too close to an obstacle or to an accepted point, and among the
remaining candidates keeps each one that has no conflicting candidate of smaller index. Every
step is a numpy operation on the batch (neighbour search on a uniform grid), so a round costs
O(batch) and there is no per-point Python loop.

Two guards make impossible requests fail fast instead of hanging:

- `packing_capacity` is an upper bound (densest hexagonal packing); a request above it raises
  `ValueError` before any sampling, saying how many points could fit;
- sampling gives up after `max_rounds` and raises `ValueError` with the number it managed to
  place, which is what fits in practice at that density.

`max_rounds` is 2000: near the density where random sequential adsorption jams, the last few
points need many small rounds. With 200, 2 of 64 evaluation scenes of 140 robots (of the
default config, about 150 fit) failed to spawn; with 1000 or more none did, in the same time.
A scene that spawned within 200 rounds is unchanged (the loop ends as soon as every point is
placed, so the random stream up to there is the same).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from mapf_env.neighbors import radius_pairs, self_pairs


class SpawnOptions(Protocol):
    """The options of a `mapf_env.config.NavigationConfig` that spawning reads.

    A protocol rather than the config class itself, so that the config (which checks its
    scenario family, `mapf_env.scenarios`, on construction) can import the modules that
    draw layouts without those importing it back.
    """

    n_agents: int
    half_size: float
    agent_radius: float
    collision_margin: float

    @property
    def min_spawn_separation(self) -> float: ...  # noqa: D102 (the config's property)

    @property
    def spawn_half_size(self) -> float: ...  # noqa: D102


def packing_capacity(half_extent: float, min_separation: float) -> int:
    """Upper bound on the number of points at mutual distance >= `min_separation` in a square.

    Points `d` apart in a square of side `w` are centres of non-overlapping discs of diameter
    `d` inside a square of side `w + d`; no packing of discs beats the hexagonal density
    pi / (2 sqrt 3).
    """
    side = 2.0 * half_extent + min_separation
    return int(side * side * 2.0 / (math.sqrt(3.0) * min_separation * min_separation)) + 1


def check_spawnable(config: SpawnOptions) -> None:
    """ValueError naming n_agents when its robots and goals exceed `packing_capacity`.

    The env calls it when it is built; a trainer can call it on a config alone, to refuse a
    count before any environment exists.
    """
    capacity = packing_capacity(config.spawn_half_size, config.min_spawn_separation) // 2
    if config.n_agents > capacity:
        raise ValueError(
            f"n_agents={config.n_agents} cannot be spawned: robots and goals must be "
            f"{config.min_spawn_separation:g} apart inside half_size={config.half_size:g}, so "
            f"at most {capacity} fit even in the densest packing; lower n_agents or "
            "spawn_separation, or raise half_size")


def spawn_points(rng: np.random.Generator, n_points: int, half_extent: float,
                 min_separation: float, clearance: float,
                 disc_obstacles: np.ndarray, box_obstacles: np.ndarray,
                 max_rounds: int = 2000, oversample: int = 4) -> np.ndarray:
    """`n_points` (n, 2) positions in [-half_extent, half_extent]^2, pairwise >= min_separation.

    Each point is at least `clearance` from every obstacle's surface. Raises `ValueError` when
    the points cannot be placed (see module docstring).
    """
    capacity = packing_capacity(half_extent, min_separation)
    if n_points > capacity:
        raise ValueError(
            f"cannot place {n_points} spawn points (robots and goals) at least "
            f"{min_separation:g} apart in [-{half_extent:g}, {half_extent:g}]^2: at most "
            f"{capacity} fit even in the densest packing")
    return _adsorb(rng, n_points, -half_extent, half_extent, min_separation, clearance,
                   disc_obstacles, box_obstacles, max_rounds, oversample)


def spawn_in_region(rng: np.random.Generator, n_points: int, region: np.ndarray,
                    min_separation: float, clearance: float,
                    disc_obstacles: np.ndarray, box_obstacles: np.ndarray, *,
                    allowed: Callable[[np.ndarray], np.ndarray] | None = None,
                    avoid: np.ndarray | None = None, max_rounds: int = 2000,
                    oversample: int = 4) -> np.ndarray:
    """`spawn_points` in the box `region` (x_min, y_min, x_max, y_max), for scenario layouts.

    Besides the separation and the obstacle clearance, a point must be `allowed` (a vectorized
    predicate, (n, 2) points to (n,) bools: `mapf_env.scenarios` passes "in the reachable part
    of the free space") and at least `min_separation` from every point of `avoid` (goals drawn
    after their starts keep off them).
    """
    region = np.asarray(region, np.float64)
    return _adsorb(rng, n_points, region[:2], region[2:], min_separation, clearance,
                   disc_obstacles, box_obstacles, max_rounds, oversample, allowed=allowed,
                   avoid=np.empty((0, 2)) if avoid is None else np.asarray(avoid, np.float64))


def _adsorb(rng: np.random.Generator, n_points: int, low: float | np.ndarray,
            high: float | np.ndarray, min_separation: float, clearance: float,
            disc_obstacles: np.ndarray, box_obstacles: np.ndarray, max_rounds: int,
            oversample: int, allowed: Callable[[np.ndarray], np.ndarray] | None = None,
            avoid: np.ndarray | None = None) -> np.ndarray:
    """Random sequential adsorption in rounds in the box [low, high] (module docstring)."""
    accepted = np.empty((0, 2))
    for _ in range(max_rounds):
        missing = n_points - len(accepted)
        if missing == 0:
            break
        candidates = rng.uniform(low, high, size=(missing * oversample, 2))
        keep = clear_of_obstacles(candidates, clearance, disc_obstacles, box_obstacles)
        if allowed is not None:
            keep &= allowed(candidates)
        near_accepted, _ = radius_pairs(
            candidates, accepted if avoid is None else np.concatenate([avoid, accepted]),
            min_separation)
        keep[near_accepted] = False
        candidates = candidates[keep]
        i, j = self_pairs(candidates, min_separation)
        first_of_conflict = np.ones(len(candidates), dtype=bool)
        first_of_conflict[i[j < i]] = False
        accepted = np.concatenate([accepted, candidates[first_of_conflict][:missing]])
    if len(accepted) < n_points:
        raise ValueError(
            f"could place only {len(accepted)} of {n_points} spawn points (robots and goals) at "
            f"least {min_separation:g} apart after {max_rounds} rounds; about "
            f"{len(accepted) // 2} robots fit: lower n_agents or spawn_separation, or raise "
            "half_size")
    return accepted


def clear_of_obstacles(points: np.ndarray, clearance: float, disc_obstacles: np.ndarray,
                       box_obstacles: np.ndarray) -> np.ndarray:
    """True where a point is at least `clearance` from every obstacle's surface."""
    keep = np.ones(len(points), dtype=bool)
    if len(disc_obstacles):
        offset = points[:, None, :] - disc_obstacles[None, :, :2]
        reach = disc_obstacles[None, :, 2] + clearance
        keep &= ~np.any(np.einsum("nmk,nmk->nm", offset, offset) < reach * reach, axis=1)
    if len(box_obstacles):
        low = box_obstacles[None, :, :2] - clearance
        high = box_obstacles[None, :, 2:] + clearance
        inside = np.all((points[:, None, :] > low) & (points[:, None, :] < high), axis=2)
        keep &= ~np.any(inside, axis=1)
    return keep
