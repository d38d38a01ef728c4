"""The files of a run folder, read without unpickling anything: model zips and value normalization.

**Model zips.** SB3's ``model.zip`` holds ``policy.pth`` and ``policy.optimizer.pth``
(``torch.save`` of state dicts) and a JSON "data" entry, in which the policy class, the
spaces, the schedules (``clip_range``, ``lr_schedule``), the last observations and the
episode buffers are cloudpickled base64 strings under ``":serialized:"`` keys. ``PPO.load``
unpickles every one of them, so a model zip from elsewhere can run code. Here instead:

- `read_data_json` parses "data" as JSON and nothing more: the ``":serialized:"`` strings stay
  strings; only plain values (``num_timesteps``, ``_n_updates``) are used;
- `read_torch_entry` reads a ``.pth`` entry with ``torch.load(weights_only=True)``, which
  refuses anything but tensors and plain containers;
- `read_training_state` gathers what resuming needs (`sb3_ext.training` rebuilds the PPO object
  from the run's own `PPOConfig` and loads these into it).

Each zip written by `save_model_zip` also holds our own entry `RECORD_ENTRY`
(``mapf_run.json``, plain JSON, ignored by SB3's loader)::

    {"format": "mapf-sb3-model-record", "version": 1,
     "config_sha256": "<sha256 of the canonical JSON of training_config>",
     "training_config": {"config": {...}, "layout": {...}, "encoder": {...} | null}}

``training_config`` is the part of config.json that decides what the weights mean
(`sb3_ext.runs.training_snapshot`), so that a config.json edited after training is noticed
(`check_training_config`) instead of relabelling the results. Being inside the zip, it is
written in the same atomic rename as the weights and travels with them.

**Value normalization** (``normalize_values``): SB3's ``VecNormalize.save`` pickles the
whole wrapper. `write_vecnormalize` stores its statistics as plain JSON instead
(`VECNORMALIZE_FORMAT`: the running mean, variance and count of the discounted return, the
clip values, gamma and epsilon; floats in JSON round-trip exactly), and `load_vecnormalize`
builds a fresh ``VecNormalize`` from them.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from mapf_common.files import write_atomic
from mapf_common.headers import check_header

POLICY_ENTRY = "policy.pth"  # SB3's th.save(policy.state_dict())
OPTIMIZER_ENTRY = "policy.optimizer.pth"  # SB3's th.save(policy.optimizer.state_dict())
DATA_ENTRY = "data"  # SB3's JSON of the algorithm's other attributes
RECORD_ENTRY = "mapf_run.json"
RECORD_FORMAT = "mapf-sb3-model-record"
RECORD_VERSION = 1
VECNORMALIZE_FORMAT = "mapf-sb3-vecnormalize"
VECNORMALIZE_VERSION = 1


def canonical_sha256(data: Any) -> str:
    """sha256 of `data` as canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------------------------
# model zips


def _read_entry(path: Path, entry: str) -> bytes:
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.read(entry)
    except (OSError, KeyError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: not an SB3 model zip with a {entry!r} entry "
                         f"({error!r})") from error


def read_data_json(path: str | os.PathLike) -> dict[str, Any]:
    """SB3's "data" entry of the zip at `path` as parsed JSON.

    ``":serialized:"`` values stay the base64 strings they are (nothing is unpickled). ValueError
    naming the file if it is not a zip with a JSON object there.
    """
    path = Path(path)
    raw = _read_entry(path, DATA_ENTRY)
    try:
        data = json.loads(raw)
    except ValueError as error:
        raise ValueError(f"{path}: its {DATA_ENTRY!r} entry is not JSON ({error})") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path}: its {DATA_ENTRY!r} entry is not a JSON object")
    return data


def read_torch_entry(path: str | os.PathLike, entry: str) -> Any:
    """The ``.pth`` `entry` of the zip at `path`, read as plain data on the CPU.

    It is read by ``torch.load(weights_only=True)``; ValueError naming the file and entry if it
    holds anything but plain data.
    """
    path = Path(path)
    raw = _read_entry(path, entry)
    try:
        return th.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises pickle, zip and runtime errors here
        from wm_encoder.checkpoints import load_failure

        raise ValueError(f"{path}: {entry} is not a plain tensor file "
                         f"({load_failure(error)})") from error


def read_policy_state(path: str | os.PathLike) -> dict[str, th.Tensor]:
    """The policy's state dict, ``policy.pth`` of the zip at `path` (weights only, on the CPU).

    ValueError naming the file unless it is a dict of str -> tensor.
    """
    path = Path(path)
    state = read_torch_entry(path, POLICY_ENTRY)
    if not isinstance(state, dict) or not all(
            isinstance(k, str) and isinstance(v, th.Tensor) for k, v in state.items()):
        raise ValueError(f"{path}: {POLICY_ENTRY} must hold a dict of str -> tensor")
    return state


def data_count(data: Mapping[str, Any], key: str, path: Path) -> int:
    """The non-negative integer `key` of a zip's parsed "data" (ValueError naming `path`)."""
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{path}: {DATA_ENTRY!r} has no valid {key!r} (found {value!r})")
    return value


@dataclass(frozen=True)
class TrainingState:
    """What continuing training from a model zip needs, read without unpickling.

    ``policy`` and ``optimizer`` are the state dicts of ``policy.pth`` and
    ``policy.optimizer.pth``; ``num_timesteps`` and ``n_updates`` (SB3's ``_n_updates``) are
    plain values of "data". Everything else PPO keeps either comes from the run's config
    (hyper-parameters, schedules, spaces) or is rebuilt by ``learn`` (the last observations:
    SB3 resets the env on load anyway; progress, timers). Not restored: SB3's episode-info
    buffer, i.e. the window of ``rollout/ep_rew_mean`` restarts after a resume (logging only).
    """

    policy: dict[str, th.Tensor]
    optimizer: dict[str, Any]
    num_timesteps: int
    n_updates: int


def read_training_state(path: str | os.PathLike) -> TrainingState:
    """The `TrainingState` of the model zip at `path`.

    ValueError naming the file when an entry is missing, not plain data, or malformed.
    """
    path = Path(path)
    data = read_data_json(path)
    policy = read_policy_state(path)
    optimizer = read_torch_entry(path, OPTIMIZER_ENTRY)
    if not isinstance(optimizer, dict) or not {"state", "param_groups"} <= set(optimizer):
        raise ValueError(f"{path}: {OPTIMIZER_ENTRY} is not an optimizer state dict")
    return TrainingState(policy, optimizer, data_count(data, "num_timesteps", path),
                         data_count(data, "_n_updates", path))


def load_training_state(model: BaseAlgorithm, state: TrainingState, path: Path) -> None:
    """Put `state` into `model`: policy weights (strict), optimizer state and the step counters.

    `model` is built from the run's config, as a fresh run builds it. ValueError naming `path`
    when they do not fit.
    """
    try:
        model.policy.load_state_dict(state.policy, strict=True)
    except RuntimeError as error:
        raise ValueError(f"{path}: the weights do not fit the policy rebuilt from the run's "
                         f"config ({error})") from error
    try:
        model.policy.optimizer.load_state_dict(state.optimizer)
    except (ValueError, KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"{path}: the optimizer state does not fit the policy rebuilt from "
                         f"the run's config ({error!r})") from error
    model.num_timesteps = state.num_timesteps
    model._n_updates = state.n_updates


def save_model_zip(model: BaseAlgorithm, path: str | os.PathLike,
                   training_config: Mapping[str, Any] | None = None) -> Path:
    """``model.save`` into `path` atomically (SB3's zip format).

    `RECORD_ENTRY` is added when `training_config` is given (see the module docstring).
    """
    buffer = io.BytesIO()
    model.save(buffer)
    if training_config is not None:
        record = {"format": RECORD_FORMAT, "version": RECORD_VERSION,
                  "config_sha256": canonical_sha256(training_config),
                  "training_config": training_config}
        with zipfile.ZipFile(buffer, "a") as archive:
            archive.writestr(RECORD_ENTRY, json.dumps(record, indent=2, sort_keys=True) + "\n")
    return write_atomic(path, buffer.getvalue())


def policy_zip_bytes(source: str | os.PathLike) -> bytes:
    """The model zip `source` without its optimizer state, as bytes (`write_policy_zip`).

    ValueError naming `source` if it is not a model zip with a `POLICY_ENTRY`.
    """
    buffer = io.BytesIO()
    try:
        with (zipfile.ZipFile(source) as original,
                zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as slim):
            if POLICY_ENTRY not in original.namelist():
                raise ValueError(f"{source}: not an SB3 model zip (no {POLICY_ENTRY!r} entry)")
            for info in original.infolist():
                if info.filename != OPTIMIZER_ENTRY:
                    slim.writestr(info, original.read(info))
    except (OSError, zipfile.BadZipFile) as error:
        raise ValueError(f"{source}: not a readable model zip ({error!r})") from error
    return buffer.getvalue()


def write_policy_zip(source: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Copy the model zip `source` to `target` without its optimizer state, atomically.

    Every entry but `OPTIMIZER_ENTRY` is kept as it is, so `sb3_ext.loading.load_actor`,
    `sb3_ext.runs.model_timesteps` and the training-config check read it as the original,
    at about a third of its size; its training cannot be resumed (the optimizer is gone).
    ValueError naming `source` if it is not a model zip with a `POLICY_ENTRY`.
    """
    return write_atomic(target, policy_zip_bytes(source))


def read_record(path: str | os.PathLike) -> dict[str, Any] | None:
    """The `RECORD_ENTRY` of the model zip at `path`.

    None if it has none (a zip written before records existed). ValueError naming the file if it
    is not a zip or the record is malformed.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            if RECORD_ENTRY not in archive.namelist():
                return None
            raw = archive.read(RECORD_ENTRY)
    except (OSError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: not an SB3 model zip ({error!r})") from error
    try:
        record = json.loads(raw)
    except ValueError as error:
        raise ValueError(f"{path}: {RECORD_ENTRY} is not JSON ({error})") from error
    check_header(record, path, f"{RECORD_ENTRY} record", RECORD_FORMAT, RECORD_VERSION)
    if not isinstance(record.get("training_config"), dict):
        raise ValueError(f"{path}: {RECORD_ENTRY} has no training_config")
    if record.get("config_sha256") != canonical_sha256(record["training_config"]):
        raise ValueError(f"{path}: {RECORD_ENTRY}'s config_sha256 does not match its "
                         "training_config (a damaged or hand-edited record)")
    return record


def _differences(trained: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """The differing fields, as "block.key: trained with A, config.json has B" strings.

    One for each key of `trained`'s blocks whose value differs in `current` (keys `current` adds,
    e.g. fields of a newer PPOConfig, are not compared: the weights were trained without them).
    """
    missing = "(missing)"
    out = []
    for block, values in trained.items():
        now = current.get(block)
        if isinstance(values, dict) and isinstance(now, dict):
            pairs = [(f"{block}.{key}", value, now.get(key, missing))
                     for key, value in values.items()]
        else:
            pairs = [(block, values, now)]
        out += [f"{name}: trained with {old!r}, config.json has {new!r}"
                for name, old, new in pairs if old != new]
    return out


TRUST_UNRECORDED_VARIABLE = "MAPF_TRUST_UNRECORDED_MODELS"
"""Set to 1 to load or resume a model zip without `RECORD_ENTRY` (with a warning)."""


def check_training_config(path: str | os.PathLike, current: Mapping[str, Any],
                          config_path: str | os.PathLike) -> None:
    """Refuse a model zip whose recorded training config differs from `current`.

    `current` is what the run's config.json says now (`sb3_ext.runs.training_snapshot`).

    ValueError naming both files and every differing field. A zip without a record is
    refused too: deleting the entry must not turn the check off (an IPPO policy whose
    config.json was edited to say "mappo" would then be evaluated as MAPPO). A zip written
    before records existed, from a run the user trusts, loads with a warning when the
    environment variable `TRUST_UNRECORDED_VARIABLE` is 1.
    """
    path = Path(path)
    record = read_record(path)
    if record is None:
        if os.environ.get(TRUST_UNRECORDED_VARIABLE, "") in ("", "0"):
            raise ValueError(f"{path} records no training config (no {RECORD_ENTRY}: a model "
                             "written before records existed, or the entry was removed), so "
                             f"nothing shows that {config_path} was not edited after "
                             f"training; refusing it (if you trust this run folder, set "
                             f"{TRUST_UNRECORDED_VARIABLE}=1)")
        warnings.warn(f"{path} records no training config (a model written before "
                      f"{RECORD_ENTRY} existed): cannot check that {config_path} was not "
                      f"edited after training; trusting it ({TRUST_UNRECORDED_VARIABLE}=1)",
                      stacklevel=3)
        return
    current = json.loads(json.dumps(current))  # tuples → lists, as in the stored JSON
    changed = _differences(record["training_config"], current)
    if changed:
        raise ValueError(f"{config_path} was changed after training (or {path.name} comes "
                         f"from another run): it no longer matches the configuration {path} "
                         f"was trained with ({'; '.join(changed)}). Restore "
                         f"{Path(config_path).name}: results under the edited settings would "
                         "be mislabelled; to train with other settings, start a new run")


# --------------------------------------------------------------------------------------------
# value normalization


def vecnormalize_to_dict(normalizer: VecNormalize) -> dict[str, Any]:
    """The statistics and settings of `normalizer` (norm_obs=False) as JSON data."""
    if normalizer.norm_obs:
        raise ValueError("only VecNormalize(norm_obs=False) is stored (sb3_ext.training's)")
    rms = normalizer.ret_rms
    return {"format": VECNORMALIZE_FORMAT, "version": VECNORMALIZE_VERSION,
            "norm_obs": False, "norm_reward": bool(normalizer.norm_reward),
            "training": bool(normalizer.training), "gamma": float(normalizer.gamma),
            "epsilon": float(normalizer.epsilon), "clip_obs": float(normalizer.clip_obs),
            "clip_reward": float(normalizer.clip_reward),
            "ret_rms": {"mean": float(rms.mean), "var": float(rms.var),
                        "count": float(rms.count)}}


def write_vecnormalize(normalizer: VecNormalize, path: str | os.PathLike) -> Path:
    """`vecnormalize_to_dict` of `normalizer` written to `path` atomically."""
    text = json.dumps(vecnormalize_to_dict(normalizer), indent=2) + "\n"
    return write_atomic(path, text.encode("utf-8"))


def _number(data: Mapping[str, Any], key: str, path: Path, low: float = -math.inf) -> float:
    value = data.get(key)
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or value < low):
        raise ValueError(f"{path}: {key!r} must be a finite number >= {low}, got {value!r}")
    return float(value)


def load_vecnormalize(path: str | os.PathLike, venv: VecEnv) -> VecNormalize:
    """A ``VecNormalize(norm_obs=False)`` around `venv` with the statistics of a JSON file.

    The file at `path` is one `write_vecnormalize` wrote; ValueError naming the file if it is
    not one.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable VecNormalize statistics file "
                         f"({error!r})") from error
    check_header(data, path, "VecNormalize statistics file", VECNORMALIZE_FORMAT,
                 VECNORMALIZE_VERSION)
    if (data.get("norm_obs") is not False or not isinstance(data.get("norm_reward"), bool)
            or not isinstance(data.get("training"), bool)):
        raise ValueError(f"{path}: norm_obs must be false, norm_reward and training booleans")
    rms = data.get("ret_rms")
    if not isinstance(rms, dict):
        raise ValueError(f"{path}: 'ret_rms' must be an object of mean, var and count")
    normalizer = VecNormalize(venv, training=data["training"], norm_obs=False,
                              norm_reward=data["norm_reward"],
                              clip_obs=_number(data, "clip_obs", path, 0.0),
                              clip_reward=_number(data, "clip_reward", path, 0.0),
                              gamma=_number(data, "gamma", path, 0.0),
                              epsilon=_number(data, "epsilon", path, 0.0))
    normalizer.ret_rms.mean = np.float64(_number(rms, "mean", path))
    normalizer.ret_rms.var = np.float64(_number(rms, "var", path, 0.0))
    normalizer.ret_rms.count = _number(rms, "count", path, 0.0)
    return normalizer
