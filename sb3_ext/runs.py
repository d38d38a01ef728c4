"""The run folder of `sb3_ext.training.train`: its files, config.json, what a run is built from.

It serves training, loading, the experiment and the benchmarks alike.

What a run folder holds::

    out_dir/config.json                 # written atomically BEFORE training: the PPOConfig,
                                        # package versions, observation layout, encoder hash,
                                        # source provenance (mapf_env.provenance)
    out_dir/tensorboard/PPO_1/          # SB3's scalars + mapf/* (sb3_ext.callbacks)
    out_dir/diagnostics.csv             # one row per PPO rollout (sb3_ext.diagnostics)
    out_dir/checkpoints/ppo_<n>_steps.zip   # every checkpoint_every agent-steps
    out_dir/model.zip                   # the final model (with value_norm its policy.pth
                                        # also holds the ValueNorm statistics)
    out_dir/vecnormalize.json           # only with normalize_values (and one per checkpoint,
                                        # checkpoints/ppo_vecnormalize_<n>_steps.json)

Every file is written atomically (`mapf_env.files.write_atomic`). config.json and the
VecNormalize statistics are plain JSON. The ``.zip`` models are SB3's format plus our plain
JSON entry ``mapf_run.json``, the training-relevant part of config.json (`training_snapshot`)
and its sha256, so that a config.json edited after training is refused (here on resume, and by
`sb3_ext.loading.load_actor`) instead of silently changing what the weights are said to be.
Nothing in a run folder is ever unpickled, here or in ``load_actor``
(`sb3_ext.model_files`): ``PPO.load`` would unpickle the zip's "data" entry, so resuming does
not use it.

This module is the one home of that format and of what a run's config decides: the
`ThesisPolicy` arguments (`policy_kwargs`), the `sb3_ext.normalizing_ppo.NormalizingPPO`
arguments (`ppo_kwargs`) and the run's "map → h" (`load_run_encoder`, `run_map_to_latent`).
`sb3_ext.loading.load_actor` reads a run with it without importing the training loop.
"""

from __future__ import annotations

import importlib.metadata
import json
import platform
import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_ext.algos import uses_world_model
from sb3_ext.buffers import GatherRolloutBuffer
from sb3_ext.config import PPOConfig
from sb3_ext.extractors import extractor_kwargs
from sb3_ext.latent_normalization import (
    LatentNormalization,
    fit_latent_normalization,
    fit_spatial_normalization,
)
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.model_files import data_count, read_data_json
from wm_encoder.export import FrozenEncoder, load_encoder

if TYPE_CHECKING:
    from sb3_ext.vec_env import MapfVecEnv

RUN_FORMAT = "mapf-sb3-run"
RUN_VERSION = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.json"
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


def load_run_encoder(config: PPOConfig) -> FrozenEncoder | None:
    """The frozen encoder of a "wm-mappo" / "wm-local" config (None otherwise), map size checked.

    It computes in the config's ``encoder_precision`` ("auto" resolved on this machine).

    Raises ValueError when the file is not a valid encoder (`wm_encoder.export.load_encoder`)
    or when its ``map_size`` differs from the env's ``map_resolution``.
    """
    if not uses_world_model(config.algo):
        return None
    encoder = load_encoder(config.encoder_path)
    resolution = config.navigation.map_resolution
    if encoder.map_size != resolution:
        raise ValueError(f"encoder {config.encoder_path} has map_size={encoder.map_size} but "
                         f"the env's map_resolution={resolution}; set env_options"
                         f"['map_resolution']={encoder.map_size} or use an encoder trained "
                         f"on {resolution}x{resolution} maps")
    return encoder.with_precision(config.encoder_precision)


def run_map_to_latent(config: PPOConfig, encoder: FrozenEncoder | None,
                      stored: dict[str, Any] | None = None) -> MapToLatent | None:
    """The run's "map → h" (None without an encoder): `encoder` at its precision.

    It comes with an h normalization. `stored` is config.json's "encoder" block of an existing run
    (resumed or evaluated): its normalization is used as stored (none in it: raw h, as in runs
    from before ``normalize_h``). Without `stored`, ``normalize_h`` fits one on the training env
    (`sb3_ext.latent_normalization.fit_latent_normalization`, seeded with ``config.seed``; on
    every count of a mixed crowd). A "wm-local" run gets the normalization of its local vector f
    beside it the same way (``spatial_normalization``;
    `sb3_ext.latent_normalization.fit_spatial_normalization`).
    """
    if encoder is None:
        return None
    raw = MapToLatent(encoder, precision=encoder.precision)
    local = config.algo == "wm-local"
    if stored is not None:
        normalization = _stored_normalization(stored, "h_normalization")
        spatial = _stored_normalization(stored, "spatial_normalization") if local else None
    elif config.normalize_h:
        normalization = fit_latent_normalization(raw, config.agent_counts, config.env_options,
                                                 seed=config.seed)
        spatial = fit_spatial_normalization(raw, config.agent_counts, config.env_options,
                                            seed=config.seed) if local else None
    else:
        return raw
    if normalization is None and spatial is None:
        return raw
    return MapToLatent(encoder, precision=encoder.precision, normalization=normalization,
                       spatial_normalization=spatial)


def _stored_normalization(stored: dict[str, Any], key: str) -> LatentNormalization | None:
    """The normalization config.json's "encoder" block holds under `key` (None: none)."""
    return LatentNormalization.from_dict(stored[key]) if stored.get(key) else None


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


def read_run(out_dir: str | Path) -> dict[str, Any]:
    """The parsed config.json of a run folder; ValueError if it is not one of ours."""
    path = Path(out_dir) / CONFIG_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable run config ({error!r})") from error
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT:
        raise ValueError(f"{path}: not an sb3_ext run config (expected format {RUN_FORMAT!r})")
    if data.get("version") != RUN_VERSION:
        raise ValueError(f"{path}: unsupported run config version {data.get('version')!r} "
                         f"(supported: {RUN_VERSION})")
    data["config"] = PPOConfig.from_dict(data.get("config", {}))
    return data


def policy_kwargs(config: PPOConfig, venv: MapfVecEnv,
                  map_to_h: MapToLatent | None = None) -> dict[str, Any]:
    """The `ThesisPolicy` arguments of `config`'s variant on `venv`'s layout.

    They hold the actor/critic slices, dim(h), the trunk width and whether the value layer
    carries MAPPO's ValueNorm (``value_norm``): this is the one place a policy's architecture
    is decided.

    `venv` is the `sb3_ext.vec_env.MapfVecEnv` (or anything with its ``obs_dim``,
    ``context_dim``, ``spatial_dim`` and ``slices``, as a stored layout). For "wm-local" the
    trunk's "obs" part is ``[local | f]`` (``obs_dim + spatial_dim``; `sb3_ext.observations`)
    and its context h. With `map_to_h` the features
    extractor is a `sb3_ext.extractors.FrozenEncoderExtractor` holding it (the actor-only
    evaluation path); training leaves SB3's parameter-free flatten extractor, because its env
    already wrote h into the observations, and both give the same state dict.
    """
    kwargs: dict[str, Any] = {"obs_dim": venv.obs_dim + getattr(venv, "spatial_dim", 0),
                              "context_dim": venv.context_dim,
                              "width": config.width, "log_std_init": config.log_std_init,
                              "value_norm": config.value_norm}
    if config.algo == "mappo":
        kwargs["critic_slice"] = venv.slices["critic"]
    if map_to_h is not None:
        kwargs.update(extractor_kwargs(map_to_h))
    return kwargs


def ppo_kwargs(config: PPOConfig) -> dict[str, Any]:
    """The `sb3_ext.normalizing_ppo.NormalizingPPO` arguments of `config`.

    They are SB3's PPO arguments (Table 5.1 values, batch size, rate) plus
    ``advantage_normalization``, and select `sb3_ext.buffers.GatherRolloutBuffer` as the
    rollout buffer (same samples, fewer copies).
    """
    return {"rollout_buffer_class": GatherRolloutBuffer,
            "advantage_normalization": config.advantage_normalization,
            "n_steps": config.n_steps, "batch_size": config.batch_size,
            "n_epochs": config.n_epochs, "gamma": config.gamma,
            "gae_lambda": config.gae_lambda, "clip_range": config.clip_range,
            "clip_range_vf": config.clip_range_vf, "ent_coef": config.ent_coef,
            "vf_coef": config.vf_coef, "max_grad_norm": config.max_grad_norm,
            "learning_rate": config.learning_rate}
