"""Put h on the scale of the local observation before the policy concatenates them.

Why: the Fig 5.2 trunk concatenates h with the embedded local observation and carries it,
through the residual connection, straight into the actor's and critic's heads. The trained
encoder's h is large next to the observation (with the ``cpu`` experiment's encoder: mean
|h| ≈ 4.9 and ‖h‖ ≈ 50 against a 14-dim observation of total variance ≈ 1), and almost
constant between steps. Measured on 4 robots, 60k agent-steps, lr 1e-3 (IPPO reaches agent
success 1.00 there): WM-MAPPO on raw h stays at random level (0.03), also with h
standardized per dimension (0.03) or centred to unit overall std (0.05); h = 0 and the
weight-free `DownsampledMap` (values ≤ 1, mostly 0) both reach 1.00. Centred h with a total
variance comparable to the observation's reaches 0.94. The thesis concatenates h as it is;
this rescaling is ours (``PPOConfig.normalize_h``, on by default).

`fit_latent_normalization` plays a few random-policy episodes of the training env (seeded),
and returns the `LatentNormalization` ``h ↦ (h − mean h) · scale`` with
``scale = sqrt(total variance of the local observation / total variance of h)``: the two
concatenated blocks then carry the same total variance, and h's relative structure (which
dimension varies how much) is kept. It is stored in the run's config.json, reused on resume
and by `sb3_ext.loading.load_actor`, so training and evaluation see the same h.

"wm-local"'s local vector f (the encoder's spatial feature map at each robot's position) is
raw conv activations, as large next to the observation as h, so `fit_spatial_normalization`
fits the same kind of map for it on the same episodes: ``f ↦ (f − mean f) · scale`` with f
pooled over every robot of every map, and the scale that gives f the observation's total
variance. It is stored beside h's (config.json's "encoder" block, "spatial_normalization").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import mapf_env


@dataclass(frozen=True)
class LatentNormalization:
    """``h ↦ (h − shift) · scale``: shift (latent_dim,) float32, scale > 0."""

    shift: tuple[float, ...]
    scale: float

    def __post_init__(self) -> None:
        if not self.shift or not all(math.isfinite(v) for v in self.shift):
            raise ValueError(f"shift must be a non-empty sequence of finite numbers, got "
                             f"{self.shift!r}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be a finite number > 0, got {self.scale!r}")

    def apply(self, h: np.ndarray) -> np.ndarray:
        """(B, latent_dim) float32 normalized h."""
        if h.shape[-1] != len(self.shift):
            raise ValueError(f"h has {h.shape[-1]} dimensions, this normalization "
                             f"{len(self.shift)}")
        shift = np.asarray(self.shift, dtype=np.float32)
        return ((h - shift) * np.float32(self.scale)).astype(np.float32, copy=False)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (config.json)."""
        return {"shift": [float(v) for v in self.shift], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LatentNormalization:
        """The inverse of `to_dict`; ValueError on malformed data."""
        try:
            return cls(tuple(float(v) for v in data["shift"]), float(data["scale"]))
        except (KeyError, TypeError) as error:
            raise ValueError(f"a latent normalization needs 'shift' (list) and 'scale', "
                             f"got {data!r}") from error


def fit_latent_normalization(map_to_h: Any, n_agents: int | Sequence[int],
                             env_options: dict | None = None, seed: int = 0, episodes: int = 4,
                             steps: int = 64) -> LatentNormalization:
    """Fit the normalization on `episodes` × `steps` random-policy steps of the env.

    `map_to_h` is the (un-normalized) `sb3_ext.map_to_latent.MapToLatent`; the env is
    ``mapf_env.parallel_env(n_agents, **env_options)`` reset with seeds ``seed + e``, actions
    drawn from ``default_rng(seed)``. Deterministic for fixed arguments.

    `n_agents` may be a mixed crowd's counts: then `episodes` episodes are played at each count
    (the same seeds), the local observations pooled over all agent-steps and each map's h
    weighted by its scene's N, as PPO's batch holds one copy of h per agent.
    """
    if episodes < 1 or steps < 1:
        raise ValueError(f"episodes and steps must be >= 1, got {episodes}, {steps}")
    counts = [n_agents] if isinstance(n_agents, int) else list(n_agents)
    observations, maps, agents = [], [], []
    for count in counts:
        local, count_maps = _random_episodes(count, env_options, seed, episodes, steps)
        observations.append(local)
        maps.append(count_maps)
        agents.append(np.full(len(count_maps), count))
    local = np.concatenate(observations).astype(np.float64)
    h = np.asarray(map_to_h.encode_maps(np.concatenate(maps)), dtype=np.float64)
    weights = None if len(counts) == 1 else np.concatenate(agents)
    mean = np.average(h, axis=0, weights=weights)
    h_variance = float(np.average((h - mean) ** 2, axis=0, weights=weights).sum())
    if h_variance <= 0:
        raise ValueError("h does not vary over the fitting episodes; cannot normalize it")
    scale = math.sqrt(float(local.var(axis=0).sum()) / h_variance)
    return LatentNormalization(tuple(mean.astype(np.float32).tolist()), scale)


def fit_spatial_normalization(map_to_h: Any, n_agents: int | Sequence[int],
                              env_options: dict | None = None, seed: int = 0,
                              episodes: int = 4, steps: int = 64) -> LatentNormalization:
    """Fit the normalization of "wm-local"'s f, as `fit_latent_normalization` fits h's.

    The same episodes (same arguments, same seeds); f is sampled with
    ``map_to_h.encode_local`` (un-normalized) at every robot of every step, which needs the
    env option ``observe_position=True`` (the positions are the observations' last two
    values). Every robot-step counts once, as in PPO's batch.
    """
    if episodes < 1 or steps < 1:
        raise ValueError(f"episodes and steps must be >= 1, got {episodes}, {steps}")
    if not dict(env_options or {}).get("observe_position"):
        raise ValueError("fit_spatial_normalization needs env_options['observe_position'] = "
                         "True: f is sampled at the positions the observations carry")
    counts = [n_agents] if isinstance(n_agents, int) else list(n_agents)
    local_parts, f_parts = [], []
    for count in counts:
        local, maps = _random_episodes(count, env_options, seed, episodes, steps)
        scene = np.repeat(np.arange(len(maps)), count)  # rows are (step, agent) in order
        _, f = map_to_h.encode_local(maps, local[:, -2:], scene)
        local_parts.append(local)
        f_parts.append(f)
    local = np.concatenate(local_parts).astype(np.float64)
    f = np.concatenate(f_parts).astype(np.float64)
    mean = f.mean(axis=0)
    f_variance = float(((f - mean) ** 2).mean(axis=0).sum())
    if f_variance <= 0:
        raise ValueError("f does not vary over the fitting episodes; cannot normalize it")
    scale = math.sqrt(float(local.var(axis=0).sum()) / f_variance)
    return LatentNormalization(tuple(mean.astype(np.float32).tolist()), scale)


def _random_episodes(n_agents: int, env_options: dict | None, seed: int, episodes: int,
                     steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(local observations (agent-steps, D), maps (steps, S, S, 3)) of random-policy play."""
    env = mapf_env.parallel_env(n_agents=n_agents, **dict(env_options or {}))
    rng = np.random.default_rng(seed)
    observations, maps = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        for _ in range(steps):
            if not env.agents:
                break
            obs, *_ = env.step({a: rng.uniform(-1.0, 1.0, 2) for a in env.agents})
            observations.append(np.stack([obs[a] for a in env.possible_agents]))
            maps.append(env.state())
    env.close()
    return np.concatenate(observations), np.stack(maps)
