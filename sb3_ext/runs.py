"""The run folder of `sb3_ext.training.train`: its files, config.json, what a run is built from.

It serves training, loading, the experiment and the benchmarks alike.

What a run folder holds::

    out_dir/config.json                 # written atomically BEFORE training: the PPOConfig,
                                        # package versions, observation layout, encoder hash,
                                        # source provenance (mapf_common.provenance)
    out_dir/tensorboard/PPO_1/          # SB3's scalars + mapf/* (sb3_ext.callbacks)
    out_dir/diagnostics.csv             # one row per PPO rollout (sb3_ext.diagnostics)
    out_dir/checkpoints/ppo_<n>_steps.zip   # every checkpoint_every agent-steps
    out_dir/model.zip                   # the final model (with value_norm its policy.pth
                                        # also holds the ValueNorm statistics)
    out_dir/vecnormalize.json           # only with normalize_values (and one per checkpoint,
                                        # checkpoints/ppo_vecnormalize_<n>_steps.json)

Every file is written atomically (`mapf_common.files.write_atomic`). config.json and the
VecNormalize statistics are plain JSON. The ``.zip`` models are SB3's format plus our plain
JSON entry ``mapf_run.json``, the training-relevant part of config.json (`training_snapshot`)
and its sha256, so that a config.json edited after training is refused (here on resume, and by
`sb3_ext.loading.load_actor`) instead of silently changing what the weights are said to be.
Nothing in a run folder is ever unpickled, here or in ``load_actor``
(`sb3_ext.model_files`): ``PPO.load`` would unpickle the zip's "data" entry, so resuming does
not use it.

This module is the one home of that format; what a run's config builds (the policy, the PPO
object, the run's encoder and "map → h") is `sb3_ext.builder`. `sb3_ext.loading.load_actor`
reads a run with both without importing the training loop.
"""

from __future__ import annotations

import importlib.metadata
import json
import platform
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapf_common.headers import check_header
from sb3_ext.config import PPOConfig
from sb3_ext.model_files import data_count, read_data_json

RUN_FORMAT = "mapf-sb3-run"
RUN_VERSION = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.json"
WARM_START_FILE = "warm_start.json"  # what the imitation warm start did (sb3_ext.imitation)
LEGACY_VECNORMALIZE_SUFFIX = ".pkl"  # SB3's pickle, written by versions before the JSON file
CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_PREFIX = "ppo"
TB_LOG_NAME = "PPO"
# fields a resumed run may change: they do not alter what is being learned
RESUMABLE_FIELDS = ("total_steps", "checkpoint_every", "num_cpus", "device")
# config fields a model's record leaves out besides those: the encoder is identified by its
# sha256 (the file may move), not by its path
UNRECORDED_FIELDS = (*RESUMABLE_FIELDS, "encoder_path")
_PACKAGES = ("mapf-env", "numpy", "torch", "stable_baselines3", "supersuit", "gymnasium",
             "pettingzoo")
_CHECKPOINT_NAME = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip")


def versions() -> dict[str, str]:
    """Python's and the relevant packages' versions ("missing" where not installed)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def model_timesteps(path: str | Path) -> int:
    """``num_timesteps`` of an SB3 model zip, read from its JSON "data" entry (no unpickling).

    ValueError when the file is not a readable SB3 zip (`sb3_ext.model_files`).
    """
    path = Path(path)
    return data_count(read_data_json(path), "num_timesteps", path)


def latest_model(out_dir: str | Path) -> Path | None:
    """The model of `out_dir` with the most steps: model.zip or a checkpoint; None if none.

    Unreadable files are skipped (with a warning); on equal steps model.zip wins.
    """
    out_dir = Path(out_dir)
    checkpoints = sorted((out_dir / CHECKPOINT_DIR).glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"))
    best: tuple[int, int] | None = None
    best_path = None
    for rank, path in enumerate([out_dir / MODEL_FILE, *checkpoints]):
        if not path.is_file():
            continue
        try:
            steps = model_timesteps(path)
        except ValueError as error:
            warnings.warn(f"skipping {error}", stacklevel=2)
            continue
        if best is None or (steps, -rank) > best:
            best, best_path = (steps, -rank), path
    return best_path


def checkpoint_path(out_dir: str | Path, steps: int) -> Path:
    """The checkpoint of `out_dir` at `steps` agent-steps (the name SB3's callback writes)."""
    return Path(out_dir) / CHECKPOINT_DIR / f"{CHECKPOINT_PREFIX}_{steps}_steps.zip"


def vecnormalize_path(model_path: Path) -> Path:
    """Where the VecNormalize statistics belonging to `model_path` live."""
    match = _CHECKPOINT_NAME.fullmatch(model_path.name)
    if match is None:
        return model_path.with_name(VECNORMALIZE_FILE)
    return model_path.with_name(f"{CHECKPOINT_PREFIX}_vecnormalize_{match[1]}_steps.json")


def training_snapshot(run: dict[str, Any]) -> dict[str, Any]:
    """The part of a run's config.json that decides what its weights mean, as JSON data.

    `run` is config.json's content (its "config" a `PPOConfig` or its dict). Recorded in
    every model zip (`sb3_ext.model_files`) and compared with config.json when the model is
    resumed or loaded: "config" holds every `PPOConfig` field but `UNRECORDED_FIELDS`,
    "layout" the observation layout, "encoder" the encoder's sha256 and h normalization
    (None without an encoder; a "wm-local" run's also f's "spatial_normalization"). Not in
    it: what may change without changing the weights' meaning (`RESUMABLE_FIELDS`, the
    encoder's path, its inference precision, versions).
    """
    config = run["config"]
    if not isinstance(config, PPOConfig):
        config = PPOConfig.from_dict(config)
    encoder = run.get("encoder")
    recorded = None
    if isinstance(encoder, dict):
        recorded = {"sha256": encoder.get("sha256"),
                    "h_normalization": encoder.get("h_normalization")}
        if "spatial_normalization" in encoder:  # "wm-local" only: older snapshots stay equal
            recorded["spatial_normalization"] = encoder["spatial_normalization"]
    snapshot = {
        "config": {k: v for k, v in config.to_dict().items() if k not in UNRECORDED_FIELDS},
        "layout": run.get("layout"),
        "encoder": recorded,
    }
    return json.loads(json.dumps(snapshot))


@dataclass(frozen=True)
class StoredLayout:
    """The observation layout of a run as config.json's "layout" block records it.

    It has the attributes `sb3_ext.builder.policy_kwargs` reads from a `MapfVecEnv`
    (``obs_dim``, ``context_dim``, ``spatial_dim``, ``slices``), so the policy is rebuilt with
    exactly the kwargs it was trained with. ``spatial_dim`` is recorded by "wm-local" runs
    only (0 when absent).
    """

    observation_size: int
    obs_dim: int
    context_dim: int
    slices: dict[str, slice]
    spatial_dim: int = 0

    @classmethod
    def from_run(cls, run: dict[str, Any], config_path: Path) -> StoredLayout:
        """The layout block of a parsed config.json; ValueError naming the file if bad."""
        block = run.get("layout")
        try:
            sizes = [block[key] for key in ("observation_size", "obs_dim", "context_dim")]
            spatial_dim = block.get("spatial_dim", 0)
            slices = {name: slice(int(pair[0]), int(pair[1]))
                      for name, pair in block["slices"].items()}
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise ValueError(f"{config_path}: missing or malformed 'layout' block "
                             f"({error!r})") from error
        if not all(isinstance(v, int) and not isinstance(v, bool)
                   for v in (*sizes, spatial_dim)) or not (
                sizes[0] >= sizes[1] + sizes[2] + spatial_dim and sizes[1] >= 1
                and sizes[2] >= 0 and spatial_dim >= 0):
            raise ValueError(f"{config_path}: bad layout sizes observation_size, obs_dim, "
                             f"context_dim, spatial_dim = {[*sizes, spatial_dim]}")
        if block.get("algo") != run["config"].algo:
            raise ValueError(f"{config_path}: layout algo {block.get('algo')!r} differs from "
                             f"the config's algo {run['config'].algo!r}")
        return cls(*sizes, slices=slices, spatial_dim=spatial_dim)


def read_run(out_dir: str | Path) -> dict[str, Any]:
    """The parsed config.json of a run folder; ValueError if it is not one of ours."""
    path = Path(out_dir) / CONFIG_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable run config ({error!r})") from error
    check_header(data, path, "sb3_ext run config", RUN_FORMAT, RUN_VERSION)
    data["config"] = PPOConfig.from_dict(data.get("config", {}))
    return data
