"""`load_actor`: a trained actor from a run folder, without unpickling anything.

``PPO.load`` cloudpickles its way through a model zip: SB3's "data" entry is JSON, but the
policy class, its kwargs (for WM-MAPPO possibly the whole encoder), the spaces and the
schedules are base64 pickles inside it, and SB3 unpickles every one of them on load. A model
zip from elsewhere can therefore run arbitrary code. Evaluation must not, so `load_actor`
never reads "data" at all; it rebuilds the policy from our own plain files:

- the zip's ``mapf_run.json`` entry (`sb3_ext.model_files`): the training-relevant part of
  config.json as it was when the weights were saved (`sb3_ext.runs.training_snapshot`). If
  config.json says otherwise now (another algorithm, other env options or hyper-parameters,
  another layout or encoder), the load is refused with the differing fields: results under
  the edited settings would be mislabelled. A zip without the entry (written before it
  existed) is loaded with a warning;

- ``config.json`` (`sb3_ext.runs.read_run`): the `PPOConfig` and the "layout" block that
  `sb3_ext.training` writes before training (observation size, obs_dim, context_dim, slices);
  the `ThesisPolicy` is rebuilt by `sb3_ext.builder.build_policy` (the kwargs training uses), on the
  action space ``Box(-1, 1, (2,), float32)`` of ``mapf_env`` and an unbounded float32
  observation ``Box`` of the stored size (the bounds play no part in the actor's forward);
- the zip's "policy.pth" entry: SB3 writes ``policy.state_dict()`` there with ``torch.save``;
  it is read with ``torch.load(weights_only=True)`` and loaded with ``strict=True``;
- for "wm-mappo" and "wm-local", the frozen-encoder file (`wm_encoder.export.load_encoder`, also
  ``weights_only``), whose sha256 must equal the one config.json recorded at training time.

What a run folder looks like is described in `sb3_ext.runs`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th

from mapf_common.files import file_sha256
from sb3_ext.algos import uses_world_model
from sb3_ext.builder import build_policy, run_map_to_latent
from sb3_ext.config import PPOConfig
from sb3_ext.evaluate import ActorPolicy
from sb3_ext.model_files import check_training_config, read_policy_state
from sb3_ext.policies import ThesisPolicy
from sb3_ext.runs import (
    CHECKPOINT_DIR,
    CONFIG_FILE,
    MODEL_FILE,
    StoredLayout,
    read_run,
    training_snapshot,
)
from wm_encoder.export import FrozenEncoder, load_encoder


@dataclass(frozen=True)
class LoadedActor:
    """A trained actor and where it came from.

    ``actor``: the deterministic `ActorPolicy` (its ``policy`` is the rebuilt `ThesisPolicy`,
    in eval mode on the requested device); ``algo``: one of `sb3_ext.algos.ALGOS`;
    ``config``: the run's `PPOConfig`; ``run``: the whole parsed config.json; ``model_path``:
    the zip the weights came from; ``run_dir``: its run folder; ``encoder_path``: the encoder
    file used ("wm-mappo" and "wm-local" only, else None).
    """

    actor: ActorPolicy
    algo: str
    config: PPOConfig
    run: dict[str, Any]
    model_path: Path
    run_dir: Path
    encoder_path: Path | None = None


def run_dir_of(model_path: Path) -> Path:
    """The run folder of a model zip: its folder, or the folder above ``checkpoints/``."""
    parent = model_path.parent
    return parent.parent if parent.name == CHECKPOINT_DIR else parent


def load_actor(path: str | os.PathLike, *, encoder_path: str | os.PathLike | None = None,
               device: str | th.device = "cpu") -> LoadedActor:
    """Load the actor of a trained run without unpickling (see the module docstring).

    Args:
        path: a run folder (its ``model.zip`` is loaded) or a model zip inside one
            (``model.zip`` or ``checkpoints/ppo_<n>_steps.zip``).
        encoder_path: "wm-mappo" and "wm-local" only: the encoder file to use instead of
            the path stored in config.json (e.g. after moving the files); its sha256 must
            still match.
        device: torch device of the policy and the encoder.

    Raises:
        ValueError (naming the path) when the path does not exist, the run folder has no
        readable config.json of ours, the zip is not a zip or has no "policy.pth", config.json
        was edited after the zip was saved (its recorded training config differs), the
        weights do not fit the rebuilt policy, or the encoder file is missing, invalid or not
        the one the run was trained with.
    """
    device = _device(device)
    model_path, run_dir = _locate(Path(path))
    run = read_run(run_dir)
    check_training_config(model_path, training_snapshot(run), run_dir / CONFIG_FILE)
    config: PPOConfig = run["config"]
    layout = StoredLayout.from_run(run, run_dir / CONFIG_FILE)
    encoder_file, map_to_h = None, None
    if uses_world_model(config.algo):
        encoder_file, sha256 = _encoder_file(run, run_dir, encoder_path)
        encoder = _checked_encoder(encoder_file, sha256, config, layout, device)
        # the precision and h normalization training used, as config.json records them
        block = run.get("encoder") or {}
        encoder = encoder.with_precision(block.get("precision", config.encoder_precision))
        map_to_h = run_map_to_latent(config, encoder, block)
    policy = build_policy(config, layout, map_to_h)
    policy.load_state_dict(_read_weights(model_path, policy), strict=True)
    policy.to(device)
    policy.set_training_mode(False)
    actor = ActorPolicy(policy, config.algo, map_to_h)
    return LoadedActor(actor, config.algo, config, run, model_path, run_dir, encoder_file)


def _device(device: str | th.device) -> th.device:
    try:
        return th.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda:0', got "
                         f"{device!r}") from error


def _locate(path: Path) -> tuple[Path, Path]:
    """(model zip, run folder) of a run folder or model path; ValueError if neither."""
    if not path.exists():
        raise ValueError(f"{path}: no such run folder or model zip")
    if path.is_dir():
        model_path = path / MODEL_FILE
        if not model_path.is_file():
            raise ValueError(f"{path}: the run folder holds no {MODEL_FILE} (an unfinished "
                             f"run? pass a checkpoint from {CHECKPOINT_DIR}/ instead)")
        return model_path, path
    return path, run_dir_of(path)


def _read_weights(model_path: Path, policy: ThesisPolicy) -> dict[str, th.Tensor]:
    """The zip's policy.pth (weights_only, on the CPU), checked to fit `policy`.

    It is checked key by key and shape.
    """
    state = read_policy_state(model_path)
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k}: zip {tuple(state[k].shape)}, policy {tuple(v.shape)}"
             for k, v in expected.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or wrong:
        raise ValueError(f"{model_path}: the weights do not fit the policy rebuilt from "
                         f"{CONFIG_FILE} (missing {missing}, unexpected {unexpected}, "
                         f"mismatched {wrong})")
    return state


def _encoder_file(run: dict[str, Any], run_dir: Path,
                  encoder_path: str | os.PathLike | None) -> tuple[Path, str]:
    """(encoder file to load, the sha256 config.json recorded).

    The file is `encoder_path`, else the recorded path.
    """
    stored = run.get("encoder")
    if not isinstance(stored, dict) or not isinstance(stored.get("sha256"), str):
        raise ValueError(f"{run_dir / CONFIG_FILE}: a {run['config'].algo!r} run must record "
                         "its encoder file and sha256 under 'encoder'")
    path = Path(encoder_path if encoder_path is not None else stored.get("path") or "")
    if not path.is_file():
        raise ValueError(f"encoder file {path} of run {run_dir} not found; pass "
                         "encoder_path= to give its current location")
    return path, stored["sha256"]


def _checked_encoder(path: Path, sha256: str, config: PPOConfig, layout: StoredLayout,
                     device: th.device) -> FrozenEncoder:
    """`load_encoder(path)` once its sha256 equals the run's; sizes checked against the run."""
    try:
        found = file_sha256(path)
    except OSError as error:
        raise ValueError(f"encoder file {path}: unreadable ({error!r})") from error
    if found != sha256:
        raise ValueError(f"encoder file {path} is not the one this run was trained with: "
                         f"sha256 {found} differs from {sha256} recorded in {CONFIG_FILE}")
    encoder = load_encoder(path, device=device)
    if encoder.latent_dim != layout.context_dim:
        raise ValueError(f"encoder file {path} has latent_dim={encoder.latent_dim}, the run's "
                         f"context_dim is {layout.context_dim}")
    if config.algo == "wm-local" and encoder.spatial_dim != layout.spatial_dim:
        raise ValueError(f"encoder file {path} has spatial_dim={encoder.spatial_dim}, the "
                         f"run's spatial_dim is {layout.spatial_dim}")
    if encoder.map_size != config.navigation.map_resolution:
        raise ValueError(f"encoder file {path} has map_size={encoder.map_size}, the run's "
                         f"map_resolution is {config.navigation.map_resolution}")
    return encoder
