"""Record the world model's training data: global maps of random-action `mapf_env` rollouts.

The plan is fixed by the `CollectConfig`: for each scenario family of ``scenarios`` (in
order) and each of its N (in order: ``agent_counts``; for ``dense`` only its capacity
`mapf_env.max_agents`, since below it ``dense`` is the open map), ``episodes_per_count``
episodes, cut into shards of ``episodes_per_shard`` consecutive episodes of one family and one
N. An episode's global id is its position in that plan (``index of the (family, N) group *
episodes_per_count + episode index``). Each episode's randomness comes from
``SeedSequence(config.seed, spawn_key=(N, episode index))`` for ``open`` and
``spawn_key=(N, episode index, crc32(family name))`` for the other families: its first child
gives the ``env.reset`` seed, its second the generator of the actions. So any shard can be
recomputed alone, in any order, bit for bit: this is what makes collection resumable. The
default ``scenarios=("open",)`` gives the plan, the shard names and the shard bytes of the
collection before families existed.

Capacity: an N of ``agent_counts`` above a generated family's `mapf_env.max_agents` raises
``ValueError`` before anything is written (rather than silently skipping it, which would make
the families' N ranges differ unnoticed); at the default options every family holds the
thesis' 64 robots (obstacles 100, rooms 121, bottleneck 141, open/dense 150).

Every robot's action is uniform in [-1, 1]^2 at every step; the map ``env.state()`` and the
ground truth (robots per occupancy cell, mean goal distance) are recorded after each step. An
episode that ends early (all robots on their goals at once) simply records fewer maps.

After each shard, the shard file and then ``manifest.json`` are written atomically, so an
interruption loses at most the shard in progress. Calling `collect` again with the same
config skips the shards the manifest lists when their files are present with the recorded
size and sha256 (hashing the whole collection: about 0.11 s per 100 MB here, under a second
for the thesis' 0.8 GB once cached), and recollects the rest, saying which and why: a
recollected shard has exactly the content it should have had, since every episode is a
function of (seed, N, episode). A different config raises ``ValueError``. The folder is
locked for the whole collection (`mapf_common.folder_lock`): a second collector is refused.

This is the only module of `wm_encoder` that imports `mapf_env`.
"""

from __future__ import annotations

import json
import sys
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import mapf_env
from mapf_common.folder_lock import holds_folder_lock
from wm_encoder.config import COLLECT_PRESETS, CollectConfig
from wm_encoder.shards import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_NAME,
    file_sha256,
    read_manifest,
    shard_problem,
    shard_scenario,
    write_manifest,
    write_shard,
)

__all__ = ["collect", "collect_preset", "episode_randomness", "family_counts", "occupancy_grid",
           "plan_shards", "shard_file_name"]


def collect_preset(name: str) -> CollectConfig:
    """The `CollectConfig` of a named preset of `COLLECT_PRESETS`."""
    try:
        return COLLECT_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown collect preset {name!r}; presets are "
                         f"{sorted(COLLECT_PRESETS)}") from None


def shard_file_name(index: int, n_agents: int, scenario: str = "open") -> str:
    """File name of the shard at position `index` of the plan (the family named unless open)."""
    family = "" if scenario == "open" else f"{scenario}-"
    return f"shard-{index:05d}-{family}n{n_agents:03d}.npz"


def family_counts(config: CollectConfig) -> list[tuple[str, int]]:
    """The (family, N) groups of the plan, in order; ``ValueError`` for an N over capacity.

    ``dense`` gets its capacity only; the other families every N of ``agent_counts``. A
    generated family (not ``open`` / ``dense``) refuses an N above `mapf_env.max_agents`. An
    unknown family name is refused here too (`CollectConfig` checks only the names' form, so
    that wm_encoder imports mapf_env only to collect).
    """
    unknown = [name for name in config.scenarios if name not in mapf_env.SCENARIOS]
    if unknown:
        raise ValueError(f"scenarios must be scenario families from "
                         f"{sorted(mapf_env.SCENARIOS)}, got {unknown} in "
                         f"{config.scenarios!r}")
    groups = []
    for name in config.scenarios:
        env_config = mapf_env.NavigationConfig.from_options(
            **{**config.env_options, "scenario": name})
        if name == "dense":
            groups.append((name, env_config.n_agents))  # from_options filled its capacity
            continue
        if mapf_env.SCENARIOS[name].generated:
            limit = mapf_env.max_agents(env_config)
            over = [n for n in config.agent_counts if n > limit]
            if over:
                raise ValueError(
                    f"agent_counts {over} exceed scenario {name!r}'s capacity of {limit} robots "
                    "(mapf_env.max_agents) with these env_options; lower agent_counts or "
                    "leave the family out of scenarios")
        groups.extend((name, n) for n in config.agent_counts)
    return groups


def plan_shards(config: CollectConfig) -> list[dict[str, Any]]:
    """Every shard of the collection in order: file, family, N, episode indices and global ids."""
    plan = []
    per = config.episodes_per_shard
    for group_index, (scenario, n_agents) in enumerate(family_counts(config)):
        for first in range(0, config.episodes_per_count, per):
            episodes = list(range(first, min(first + per, config.episodes_per_count)))
            plan.append({
                "file": shard_file_name(len(plan), n_agents, scenario),
                "scenario": scenario,
                "n_agents": n_agents,
                "episodes": episodes,
                "episode_ids": [group_index * config.episodes_per_count + e for e in episodes],
            })
    return plan


def episode_randomness(config: CollectConfig, n_agents: int, episode: int,
                       scenario: str = "open") -> tuple[int, np.ndarray]:
    """The env seed and the (steps_per_episode, N, 2) float32 actions of one episode."""
    key = ((n_agents, episode) if scenario == "open" else
        (n_agents, episode, zlib.crc32(scenario.encode())))
    env_child, action_child = np.random.SeedSequence(config.seed, spawn_key=key).spawn(2)
    env_seed = int(env_child.generate_state(1, np.uint32)[0])
    actions = np.random.default_rng(action_child).uniform(
        -1.0, 1.0, size=(config.steps_per_episode, n_agents, 2)).astype(np.float32)
    return env_seed, actions


def occupancy_grid(positions: np.ndarray, half_size: float, cells: int) -> np.ndarray:
    """(cells, cells) uint16 robot count per cell of the world square, row 0 at the top.

    ``row = floor((half_size - y) / (2 half_size) * cells)``, ``col = floor((x + half_size) /
    (2 half_size) * cells)``, the map's convention; positions outside the square (possible
    without walls) count in the nearest border cell.
    """
    scale = cells / (2.0 * half_size)
    rows = np.clip(np.floor((half_size - positions[:, 1]) * scale), 0, cells - 1).astype(np.intp)
    cols = np.clip(np.floor((positions[:, 0] + half_size) * scale), 0, cells - 1).astype(np.intp)
    counts = np.bincount(rows * cells + cols, minlength=cells * cells)
    return counts.reshape(cells, cells).astype(np.uint16)


def _record_shard(env: mapf_env.NavigationEnv, config: CollectConfig, shard: dict[str, Any],
                  bar: tqdm) -> tuple[dict[str, np.ndarray], list[int]]:
    """Roll out the shard's episodes; return its arrays and the frames of each episode."""
    steps, n, cells = config.steps_per_episode, shard["n_agents"], config.occupancy_cells
    size, half_size = env.config.map_resolution, env.config.half_size
    capacity = steps * len(shard["episodes"])
    maps = np.empty((capacity, size, size, 3), np.uint8)
    occupancy = np.empty((capacity, cells, cells), np.uint16)
    distance = np.empty(capacity, np.float32)
    step_index = np.empty(capacity, np.int32)
    episode_id = np.empty(capacity, np.int64)
    agents = env.possible_agents
    frames, row = [], 0
    for episode, global_id in zip(shard["episodes"], shard["episode_ids"], strict=True):
        env_seed, actions = episode_randomness(config, n, episode, shard["scenario"])
        env.reset(seed=env_seed)
        start = row
        for t in range(steps):
            _, _, terminations, _, _ = env.step(dict(zip(agents, actions[t], strict=True)))
            maps[row] = env.state()
            positions = env.positions
            occupancy[row] = occupancy_grid(positions, half_size, cells)
            offset = env.goals - positions
            distance[row] = np.sqrt(np.einsum("nk,nk->n", offset, offset)).mean()
            step_index[row] = t + 1
            episode_id[row] = global_id
            row += 1
            if terminations[agents[0]]:
                break
        frames.append(row - start)
        bar.update(row - start)
    arrays = {"maps": maps[:row], "episode_id": episode_id[:row], "step": step_index[:row],
              "n_agents": np.full(row, n, np.int32), "occupancy": occupancy[:row],
              "mean_goal_distance": distance[:row]}
    return arrays, frames


def _same_config(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Config dicts compared in their JSON form (tuples and lists alike).

    Both are read through `CollectConfig.from_dict` first, so a manifest written before a
    field existed (``scenarios``) equals a config holding that field's default.
    """
    a, b = (CollectConfig.from_dict(d).to_dict() for d in (a, b))
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _to_stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _resume(config: CollectConfig, root: Path, log: Callable[[str], None]
            ) -> dict[str, dict[str, Any]]:
    """Entries of shards already done, by file name.

    Done means listed, present, with the recorded size and sha256; each listed shard that is not
    is logged as being collected again.
    """
    if not (root / MANIFEST_NAME).exists():
        return {}
    manifest = read_manifest(root)
    if not _same_config(manifest["config"], config.to_dict()):
        raise ValueError(
            f"{root / MANIFEST_NAME} was written by a different collect config "
            f"({manifest['config']}) than the one given ({config.to_dict()}); use another "
            "folder or delete that one")
    planned = {shard["file"]: shard for shard in plan_shards(config)}
    done = {}
    for entry in manifest["shards"]:
        plan = planned.get(entry["file"])
        if (not plan or entry["episode_ids"] != plan["episode_ids"]
                or shard_scenario(entry) != plan["scenario"]):
            continue
        problem = shard_problem(root, entry, verify=True)
        if problem is None:
            done[entry["file"]] = entry
        else:
            log(f"{problem}; collecting it again")
    return done


@holds_folder_lock("root")
def collect(config: CollectConfig, root: str | Path, progress: bool = True,
            log: Callable[[str], None] = _to_stderr) -> dict[str, Any]:
    """Collect (or finish collecting) `config`'s maps into folder `root`; return the manifest.

    The manifest (also in ``root/manifest.json``) holds the config, the format name and
    version, the map size, the occupancy grid size, whether the collection is complete, and
    per shard: file name, scenario family, N, episode ids, frames per episode, frames, byte
    size and sha256.
    `log` receives a line for every listed shard found missing or corrupted (collected again).
    Holds `root`'s writer lock throughout: `mapf_common.folder_lock.FolderInUseError` if another
    writer has it.
    """
    if not isinstance(config, CollectConfig):
        raise ValueError(f"config must be a CollectConfig, got {type(config).__name__}")
    plan = plan_shards(config)  # before any write: an N over a family's capacity raises here
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    done = _resume(config, root, log)
    for stale in [*root.glob(".shard-*.tmp"), *root.glob(f".{MANIFEST_NAME}.*.tmp")]:
        stale.unlink()  # an interrupted write's temporary files (mapf_common.files.write_atomic)
    env_config = mapf_env.NavigationConfig.from_options(
        n_agents=config.agent_counts[0], max_cycles=config.steps_per_episode,
        **config.env_options)
    manifest: dict[str, Any] = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION, "config": config.to_dict(),
        "map_size": env_config.map_resolution,
        "occupancy_cells": config.occupancy_cells, "complete": False,
        "shards": [done[s["file"]] for s in plan if s["file"] in done]}
    write_manifest(root, manifest)
    envs: dict[tuple[str, int], mapf_env.NavigationEnv] = {}
    initial = sum(entry["n_frames"] for entry in manifest["shards"])
    with tqdm(total=config.n_frames, initial=initial, unit="map", disable=not progress,
              desc="collect", smoothing=0.05) as bar:
        for shard in plan:
            if shard["file"] in done:
                continue
            n, scenario = shard["n_agents"], shard["scenario"]
            if (scenario, n) not in envs:
                envs.clear()  # one env alive at a time; the plan visits each (family, N) once
                envs[scenario, n] = mapf_env.parallel_env(
                    n_agents=n, max_cycles=config.steps_per_episode, scenario=scenario,
                    **config.env_options)
            arrays, frames = _record_shard(envs[scenario, n], config, shard, bar)
            path = root / shard["file"]
            write_shard(path, arrays)
            done[shard["file"]] = {
                "file": shard["file"], "scenario": scenario, "n_agents": n,
                "episode_ids": shard["episode_ids"],
                "episode_frames": frames, "n_frames": sum(frames),
                "bytes": path.stat().st_size, "sha256": file_sha256(path)}
            manifest["shards"] = [done[s["file"]] for s in plan if s["file"] in done]
            write_manifest(root, manifest)
        manifest["complete"] = len(done) == len(plan)
        write_manifest(root, manifest)
        bar.total = sum(entry["n_frames"] for entry in manifest["shards"])
        bar.refresh()
    return manifest
