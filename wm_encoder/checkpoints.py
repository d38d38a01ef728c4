"""The autoencoder's checkpoint file format, and safe torch file reading for all of wm_encoder.

A training checkpoint (written by `wm_encoder.training`, read by training on resume, by
`wm_encoder.export` and by `wm_encoder.probe`) is a plain dict saved with ``torch.save``:
tensors, and otherwise only dicts, lists, numbers, strings, booleans and None, so that it loads
with ``torch.load(weights_only=True)``: no arbitrary object is ever unpickled. This module is the
one home of that format, so that loading a checkpoint never imports the training loop (tqdm,
matplotlib, TensorBoard).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapf_common.headers import check_header
from wm_encoder.config import ModelConfig

CHECKPOINT_FORMAT = "mapf-wm-checkpoint"
CHECKPOINT_VERSION = 1
CHECKPOINT_KEYS = ("format", "version", "step", "model_state", "optimizer_state",
                   "model_config", "train_config", "data_summary", "rng_state", "history",
                   "running", "seconds")
"""The keys every checkpoint holds (`load_checkpoint`)."""


def plain_data(obj: Any, what: str = "data_summary") -> Any:
    """`obj` as plain dicts (str keys), lists, ints, floats, bools, str and None.

    Tuples and numpy arrays become lists, numpy scalars Python scalars; anything else raises
    `ValueError`, so that files stay loadable with ``weights_only=True``.
    """
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [plain_data(v, what) for v in obj]
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise ValueError(f"{what}: keys must be str, got {key!r}")
            out[key] = plain_data(value, f"{what}[{key!r}]")
        return out
    raise ValueError(f"{what} must hold only plain data (dict, list, int, float, str, bool, "
                     f"None), got {type(obj).__name__}")


def torch_bytes(obj: Any) -> bytes:
    """The bytes `torch.save` writes for `obj`."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def load_failure(error: BaseException) -> str:
    """Why ``torch.load(weights_only=True)`` failed, in a few words, never torch's advice.

    torch's message for a file it will not unpickle suggests re-running with
    ``weights_only=False``, which would run whatever code the file holds: that advice must
    never reach a user of ours. What is left is its gist ("Unsupported operand 181", "failed
    finding central directory") and what the file is not.
    """
    text = str(error)
    if "Weights only load failed" in text:
        detail = text.partition("WeightsUnpickler error:")[2].strip().split("\n")[0].strip()
        return ("it is not plain tensor data (random bytes, or a pickle of other objects, "
                "which is never unpickled here" + (f": {detail}" if detail else "") + ")")
    lines = [line.strip() for line in text.splitlines()
             if line.strip() and "weights_only" not in line]
    return f"{type(error).__name__}: {lines[0] if lines else 'unreadable'}"


def safe_torch_load(path: Path, what: str) -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)``, failures as `ValueError`.

    Any failure (missing, not a torch file, a pickled object that is not plain data) → `ValueError`
    naming it, in one line without torch's advice to load unsafely (`load_failure`).
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types here: pickle, zip, OS errors
        raise ValueError(f"{path}: not a readable {what} file ({load_failure(error)})"
                         ) from error


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load and validate a training checkpoint (tensors on CPU).

    A checkpoint is a dict: format "mapf-wm-checkpoint", version 1, step, model_state,
    optimizer_state, model_config (ModelConfig.to_dict), train_config (TrainConfig.to_dict),
    data_summary, rng_state {"torch": ByteTensor, "cuda": [ByteTensor] or []}, history (the
    log.csv rows so far), running (the sums since the last row) and seconds (wall time).
    Anything else raises `ValueError` naming the file.
    """
    path = Path(path)
    data = safe_torch_load(path, "checkpoint")
    check_header(data, path, "wm_encoder checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION)
    missing = [key for key in CHECKPOINT_KEYS if key not in data]
    if missing:
        raise ValueError(f"{path}: checkpoint lacks {missing}")
    if not isinstance(data["step"], int) or data["step"] < 0:
        raise ValueError(f"{path}: bad step {data['step']!r}")
    try:
        ModelConfig.from_dict(data["model_config"])
    except (ValueError, TypeError, AttributeError) as error:
        raise ValueError(f"{path}: invalid model_config ({error})") from error
    return data
