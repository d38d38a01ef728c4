"""Training of the map autoencoder (thesis §4.3): BCE (or the thesis' MSE) loss, Adam, resumable.

Why one module above 450 lines: the loop and the state its checkpoints hold (model, Adam, the
torch RNG, running sums, history) are one unit that resumes bit-identically; the file formats
it writes are elsewhere (`wm_encoder.checkpoints`, `wm_encoder.figures`).

`train` runs ``train_config.steps`` optimizer steps; the batch of step t is
``train_source.batch(t, batch_size, seed)`` (see `wm_encoder.sources`), so the data order is
a function of the step alone. Together with checkpoints that hold the model, the optimizer,
the torch RNG state and the running loss sums, this makes resuming exact: on CPU, with the same
number of torch threads, k steps + resume to 2k gives bit-identical parameters to 2k steps
straight. The parameters are exact; log rows are exact too, except that a run stopped by
reaching its own ``steps`` (then extended) has an extra row at that step. (On CUDA the resumed
run is equivalent but not guaranteed bit-identical: cuDNN's fast kernels are left enabled.)

Disk: a checkpoint holds the model and Adam's two moments, about 65 MB for the default
model, so the thesis run (100k steps, one every 5000) keeps about 1.3 GB of step files.

Everything a run writes lives under ``out_dir``:

- ``log.csv``: one row per evaluation (at step 0, every ``eval_every`` steps and at the
  end): step, train_loss (the training objective, BCE or MSE per ``TrainConfig.loss``, mean
  since the previous row), val_loss (validation reconstruction MSE, whatever the objective,
  so runs compare), images_per_s (training steps only,
  without evaluation and file writing), seconds (wall time of the run, summed over
  resumes). Rewritten atomically from the checkpointed history, so the rows a crashed run
  wrote after its last checkpoint disappear on resume and are written again.
- ``tensorboard/``: the same scalars (loss/train, loss/val, throughput/images_per_s).
- ``checkpoints/step_{t:07d}.pt`` every ``checkpoint_every`` steps and at the end, and
  ``checkpoint.pt``, the latest. Each is a plain dict (the format of
  `wm_encoder.checkpoints`) loaded with ``weights_only=True``: nothing is ever unpickled. Its
  "provenance" lists the code of every training segment: ``{"from_step": s, "version",
  "commit", "dirty"}`` (`mapf_common.provenance`; the first segment from step 0, one more per
  resume; checkpoints of older versions have none).
- ``figures/reconstructions_step_{t:07d}.png`` at ``figure_steps`` and at the end (8 fixed
  validation maps above their reconstructions, thesis Fig 4.2) and ``figures/loss_curves.png``
  at the end (Fig 4.3).

Every file is written to a temporary name and renamed into place, so a crash never leaves a
half-written file behind. The run folder is locked while `train` runs
(`mapf_common.folder_lock`): a second writer of the same ``out_dir`` is refused at once.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor
from tqdm.auto import tqdm

from mapf_common.files import check_writable_target, remove_temporaries, write_atomic
from mapf_common.folder_lock import holds_folder_lock
from mapf_common.provenance import provenance
from wm_encoder.checkpoints import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    load_checkpoint,
    plain_data,
    torch_bytes,
)
from wm_encoder.config import ModelConfig, TrainConfig
from wm_encoder.figures import loss_curves_png, reconstructions_png
from wm_encoder.model import MapAutoencoder, denormals_flushed, maps_to_tensor
from wm_encoder.sources import MapSource

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

LOG_COLUMNS = ("step", "train_loss", "val_loss", "images_per_s", "seconds")
VAL_SEED_OFFSET = 10_000  # validation batches use seed 10_000 + train_config.seed
FIGURE_MAPS = 8


def resolve_device(name: str) -> torch.device:
    """'auto' → cuda when available else cpu; 'cpu'; 'cuda' (ValueError if unavailable)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device='cuda' was requested but torch.cuda.is_available() is False")
    if name not in ("cpu", "cuda"):
        raise ValueError(f"device={name!r}; allowed 'auto', 'cpu', 'cuda'")
    return torch.device(name)


def config_differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Keys whose values differ between two config dicts (missing counts as differing)."""
    missing = object()
    return sorted(key for key in set(a) | set(b) if a.get(key, missing) != b.get(key, missing))


@contextlib.contextmanager
def training_numerics(device: torch.device) -> Iterator[None]:
    """Deterministic kernels on CPU for the duration, with denormal floats flushed to zero.

    The caller's setting is restored afterwards. Denormals are flushed by
    `wm_encoder.model.denormals_flushed`.
    """
    if device.type != "cpu":
        yield
        return
    enabled = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        with denormals_flushed():
            yield
    finally:
        torch.use_deterministic_algorithms(enabled, warn_only=warn_only)


def _write_log(path: Path, history: list[dict[str, Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=LOG_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    write_atomic(path, buffer.getvalue().encode())


def _to_uint8(images: torch.Tensor) -> np.ndarray:
    """(B, 3, S, S) float in [0, 1] → (B, S, S, 3) uint8."""
    return (images.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


def reconstruction_loss(model: MapAutoencoder, x: Tensor, loss: str) -> Tensor:
    """The training loss of a batch: BCE on the logits, or MSE on the sigmoid output."""
    logits = model.decoder.logits(*model.encode(x))
    if loss == "bce":
        return F.binary_cross_entropy_with_logits(logits, x)
    return F.mse_loss(torch.sigmoid(logits), x)


@torch.no_grad()
def _evaluate(model: MapAutoencoder, batches: list[np.ndarray], device: torch.device) -> float:
    """Mean validation MSE over the fixed validation batches."""
    model.eval()
    losses = []
    for maps in batches:
        x = maps_to_tensor(maps, device)
        losses.append(F.mse_loss(model(x), x).item())
    model.train()
    return math.fsum(losses) / len(losses)


@torch.no_grad()
def _figure(model: MapAutoencoder, maps: np.ndarray, device: torch.device, path: Path,
            title: str) -> None:
    model.eval()
    reconstructions = _to_uint8(model(maps_to_tensor(maps, device)))
    model.train()
    write_atomic(path, reconstructions_png(maps, reconstructions, title))


def _metrics(history: list[dict[str, Any]], checkpoint: Path, device: torch.device
             ) -> dict[str, Any]:
    last = dict(history[-1]) if history else {key: None for key in LOG_COLUMNS}
    last.update(checkpoint=str(checkpoint), device=str(device))
    return last


@holds_folder_lock("out_dir")
def train(model_config: ModelConfig, train_config: TrainConfig, train_source: MapSource,
          val_source: MapSource, out_dir: str | os.PathLike, *, resume: bool = True,
          progress: bool = True, data_summary: dict | None = None) -> dict[str, Any]:
    """Train (or resume training) the autoencoder; return the final metrics.

    The result holds the last log row (step, train_loss, val_loss, images_per_s, seconds),
    the latest checkpoint path and the device. With `resume` and an existing
    ``out_dir/checkpoint.pt``, training continues from its step (a finished run does nothing);
    a checkpoint of a different model config raises `ValueError` naming the file and keys.
    `data_summary` (plain data describing the training set) is stored in every checkpoint;
    None on resume keeps the checkpoint's. Holds `out_dir`'s writer lock throughout
    (`mapf_common.folder_lock.FolderInUseError` if another writer has it); the temporary files of
    a killed run there are removed first (`mapf_common.files.remove_temporaries`).
    """
    out_dir = Path(out_dir)
    remove_temporaries(out_dir)  # a killed run's half-written checkpoint, figure or log
    latest = out_dir / "checkpoint.pt"
    device = resolve_device(train_config.device)
    summary = plain_data(data_summary) if data_summary is not None else None
    checkpoint = None
    if resume and latest.exists():
        checkpoint = load_checkpoint(latest)
        differing = config_differences(checkpoint["model_config"], model_config.to_dict())
        if differing:
            raise ValueError(f"{latest}: checkpoint was trained with a different model "
                             f"config (differing keys: {differing}); use another out_dir or "
                             "resume=False")
        changed = [k for k in config_differences(checkpoint["train_config"],
                                                 train_config.to_dict())
                   if k not in ("steps", "device")]
        if changed:
            warnings.warn(f"{latest}: resuming with changed train config keys {changed}; "
                          "the run will differ from an uninterrupted one", stacklevel=2)
        if summary is None:
            summary = checkpoint["data_summary"]
        elif summary != checkpoint["data_summary"]:
            warnings.warn(f"{latest}: resuming with a different data_summary", stacklevel=2)
        if checkpoint["step"] >= train_config.steps:
            return _metrics(checkpoint["history"], latest, device)

    cuda_devices = [device.index or torch.cuda.current_device()] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda_devices), training_numerics(device):
        return _run(model_config=model_config, train_config=train_config,
                    train_source=train_source, val_source=val_source, out_dir=out_dir,
                    device=device, checkpoint=checkpoint, data_summary=summary,
                    progress=progress)


@holds_folder_lock("out_dir")  # before the dataset is opened; `train` re-enters it
def train_on_dataset(model_config: ModelConfig, train_config: TrainConfig,
                     data_root: str | os.PathLike, out_dir: str | os.PathLike, *,
                     resume: bool = True, progress: bool = True) -> dict[str, Any]:
    """Run `train` on a collected dataset (`wm_encoder.dataset.MapDataset`), split by episode.

    The split uses ``train_config.val_fraction`` and ``split_seed``; the data summary records the
    collection and the split.
    """
    from wm_encoder.dataset import MapDataset  # the on-disk side, only when used

    dataset = MapDataset(data_root)
    if dataset.map_size != model_config.map_size:
        raise ValueError(f"{data_root} holds {dataset.map_size}px maps, the model expects "
                         f"map_size={model_config.map_size}")
    if not dataset.complete:
        warnings.warn(f"{data_root}: the collection is incomplete; batches will change if "
                      "it grows, so a resumed run would differ", stacklevel=2)
    train_subset, val_subset = dataset.split(train_config.val_fraction, train_config.split_seed)
    summary = {
        "root": str(Path(data_root).resolve()), "map_size": dataset.map_size,
        "n_frames": len(dataset), "n_episodes": len(dataset.episode_ids),
        "complete": dataset.complete, "collect_config": dataset.config.to_dict(),
        "split": {"val_fraction": train_config.val_fraction,
                  "split_seed": train_config.split_seed,
                  "train_frames": len(train_subset), "val_frames": len(val_subset),
                  "train_episodes": len(train_subset.episode_ids),
                  "val_episodes": len(val_subset.episode_ids)},
    }
    return train(model_config, train_config, train_subset, val_subset, out_dir, resume=resume,
                 progress=progress, data_summary=summary)


def _fresh_running() -> dict[str, float]:
    """The sums since the last log row, all zero: what a new log row starts from."""
    return {"loss_sum": 0.0, "steps": 0, "images": 0, "train_seconds": 0.0}


@dataclass(frozen=True)
class _RunSetup:
    """What stays fixed for one training segment.

    Configs, data, where to write, and the validation maps (drawn once, so every evaluation and
    figure sees the same ones).
    """

    model_config: ModelConfig
    train_config: TrainConfig
    train_source: MapSource
    out_dir: Path
    device: torch.device
    data_summary: Any
    """Plain data describing the training set, stored in every checkpoint."""
    val_batches: list[np.ndarray]
    """The ``eval_batches`` fixed validation batches of `_evaluate`."""
    figure_maps: np.ndarray
    """The `FIGURE_MAPS` validation maps of the reconstruction figures."""
    figure_steps: frozenset[int]
    """The steps of this run (0 < s <= steps) that get a reconstruction figure."""

    @classmethod
    def create(cls, *, model_config: ModelConfig, train_config: TrainConfig,
               train_source: MapSource, val_source: MapSource, out_dir: Path,
               device: torch.device, data_summary: Any) -> _RunSetup:
        """The setup of a run, drawing its validation batches and figure maps.

        They are drawn from `val_source` with the validation seed (``VAL_SEED_OFFSET + seed``).
        """
        cfg = train_config
        val_seed = VAL_SEED_OFFSET + cfg.seed
        val_batches = [val_source.batch(i, cfg.batch_size, val_seed)
                       for i in range(cfg.eval_batches)]
        return cls(model_config=model_config, train_config=cfg, train_source=train_source,
                   out_dir=out_dir, device=device, data_summary=data_summary,
                   val_batches=val_batches,
                   figure_maps=val_source.batch(0, FIGURE_MAPS, val_seed),
                   figure_steps=frozenset(s for s in cfg.figure_steps if 0 < s <= cfg.steps))

    @property
    def log_path(self) -> Path:
        """``out_dir/log.csv``."""
        return self.out_dir / "log.csv"

    @property
    def latest(self) -> Path:
        """``out_dir/checkpoint.pt``, the latest checkpoint."""
        return self.out_dir / "checkpoint.pt"


@dataclass
class _RunState:
    """What a run changes as it trains, and (with the setup) all a checkpoint holds.

    Resuming restores exactly these, so a resumed run continues as an uninterrupted one would.
    """

    model: MapAutoencoder
    optimizer: torch.optim.Optimizer
    step: int = 0
    """Optimizer steps done."""
    history: list[dict[str, Any]] = field(default_factory=list)
    """The log.csv rows so far."""
    running: dict[str, float] = field(default_factory=_fresh_running)
    """Loss, step, image and training-time sums since the last row."""
    seconds_before: float = 0.0
    """Wall time of the earlier segments of the run (before this resume)."""
    segments: list[dict[str, Any]] = field(default_factory=list)
    """Provenance of every training segment, ``{"from_step", "version", "commit", "dirty"}``."""
    clock_start: float = 0.0
    """``time.perf_counter()`` when this segment's timing began."""

    def seconds(self) -> float:
        """Wall time of the run so far, summed over resumes."""
        return self.seconds_before + time.perf_counter() - self.clock_start


def _initial_state(model_config: ModelConfig, cfg: TrainConfig, device: torch.device,
                   checkpoint: dict[str, Any] | None) -> _RunState:
    """A seeded new model and Adam, restored from `checkpoint` when there is one.

    This segment's provenance is appended.

    The model is built from ``cfg.seed`` also on resume; the restore then overwrites its
    parameters and the RNG state.
    """
    torch.manual_seed(cfg.seed)
    model = MapAutoencoder(model_config).to(device)
    state = _RunState(model=model,
                      optimizer=torch.optim.Adam(model.parameters(), lr=cfg.learning_rate))
    if checkpoint is not None:
        _restore(state, checkpoint, device)
    state.segments.append({"from_step": state.step, **provenance()})  # the code of this segment
    return state


def _restore(state: _RunState, checkpoint: dict[str, Any], device: torch.device) -> None:
    """Load a checkpoint (format of `wm_encoder.checkpoints`) into `state`.

    It restores the parameters, Adam's moments, the torch (and CUDA) RNG state, step, log history,
    running sums, wall time and the provenance of the earlier segments (none in checkpoints of
    older code).
    """
    state.segments = list(checkpoint.get("provenance") or [])
    state.model.load_state_dict(checkpoint["model_state"])
    state.optimizer.load_state_dict(checkpoint["optimizer_state"])
    torch.set_rng_state(checkpoint["rng_state"]["torch"])
    if device.type == "cuda" and checkpoint["rng_state"]["cuda"]:
        torch.cuda.set_rng_state(checkpoint["rng_state"]["cuda"][0], device)
    state.step, state.history = checkpoint["step"], list(checkpoint["history"])
    state.running = dict(checkpoint["running"])
    state.seconds_before = float(checkpoint["seconds"])


def _log_untrained(setup: _RunSetup, state: _RunState) -> None:
    """Log row 0: the untrained model's training loss on batch 0 and its validation MSE.

    This is the starting point of the loss curves.
    """
    cfg = setup.train_config
    first = setup.train_source.batch(0, cfg.batch_size, cfg.seed)
    with torch.no_grad():
        first_loss = reconstruction_loss(state.model, maps_to_tensor(first, setup.device),
                                         cfg.loss).item()
    state.history.append({"step": 0, "train_loss": first_loss,
                          "val_loss": _evaluate(state.model, setup.val_batches, setup.device),
                          "images_per_s": 0.0, "seconds": 0.0})
    _write_log(setup.log_path, state.history)


def _train_step(setup: _RunSetup, state: _RunState) -> None:
    """One optimizer step on the batch of step ``state.step``.

    It adds to the running sums (the timed part: the batch, forward, backward and update) and
    advances the step.
    """
    cfg, running = setup.train_config, state.running
    tick = time.perf_counter()
    x = maps_to_tensor(setup.train_source.batch(state.step, cfg.batch_size, cfg.seed),
                       setup.device)
    loss = reconstruction_loss(state.model, x, cfg.loss)
    state.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    state.optimizer.step()
    value = loss.item()
    running["train_seconds"] += time.perf_counter() - tick
    running["loss_sum"] += value
    running["steps"] += 1
    running["images"] += x.shape[0]
    state.step += 1


def _evaluate_and_log(setup: _RunSetup, state: _RunState, *, writer: SummaryWriter,
                      bar: tqdm) -> None:
    """Append a log row at the current step, reset the running sums, and write the row out.

    The row holds the mean training loss since the last row, the validation MSE, throughput and
    wall time; it goes to log.csv (rewritten whole), TensorBoard and the progress bar.
    """
    done, running = state.step, state.running
    row = {"step": done,
           "train_loss": running["loss_sum"] / running["steps"],
           "val_loss": _evaluate(state.model, setup.val_batches, setup.device),
           "images_per_s": running["images"] / max(running["train_seconds"], 1e-9),
           "seconds": state.seconds()}
    state.history.append(row)
    state.running = _fresh_running()
    _write_log(setup.log_path, state.history)
    writer.add_scalar("loss/train", row["train_loss"], done)
    writer.add_scalar("loss/val", row["val_loss"], done)
    writer.add_scalar("throughput/images_per_s", row["images_per_s"], done)
    writer.flush()
    bar.set_postfix(train=f"{row['train_loss']:.2e}", val=f"{row['val_loss']:.2e}")


def _write_reconstructions(setup: _RunSetup, state: _RunState) -> None:
    """Write ``figures/reconstructions_step_{t:07d}.png`` of the fixed figure maps.

    It is titled with the step and, when this step has a log row, its validation MSE.
    """
    done, history = state.step, state.history
    val = history[-1]["val_loss"] if history and history[-1]["step"] == done else None
    title = f"step {done}" + (f", validation MSE {val:.2e}" if val is not None else "")
    _figure(state.model, setup.figure_maps, setup.device,
            setup.out_dir / "figures" / f"reconstructions_step_{done:07d}.png", title)


def _write_loss_curves(setup: _RunSetup, state: _RunState) -> None:
    """``figures/loss_curves.png`` of the whole log history (thesis Fig 4.3)."""
    write_atomic(setup.out_dir / "figures" / "loss_curves.png", loss_curves_png(
        state.history, f"autoencoder, skip connections {setup.model_config.skip_connections}",
        train_label=f"train {setup.train_config.loss.upper()} (objective)"))


def _save_checkpoint(setup: _RunSetup, state: _RunState) -> None:
    """Write the checkpoint of the current step (format of `wm_encoder.checkpoints`).

    It goes to ``checkpoints/step_{t:07d}.pt`` and then to ``checkpoint.pt``, the same bytes.
    """
    device, step = setup.device, state.step
    checkpoint = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "step": step,
        "model_state": {k: v.detach().cpu() for k, v in state.model.state_dict().items()},
        "optimizer_state": state.optimizer.state_dict(),
        "model_config": setup.model_config.to_dict(),
        "train_config": setup.train_config.to_dict(),
        "data_summary": setup.data_summary,
        "rng_state": {"torch": torch.get_rng_state(),
                      "cuda": [torch.cuda.get_rng_state(device)]
                      if device.type == "cuda" else []},
        "history": list(state.history),
        "running": dict(state.running),
        "seconds": state.seconds(),
        "provenance": state.segments,
    }
    data = torch_bytes(checkpoint)
    write_atomic(setup.out_dir / "checkpoints" / f"step_{step:07d}.pt", data)
    write_atomic(setup.latest, data)


def _run(*, model_config: ModelConfig, train_config: TrainConfig, train_source: MapSource,
         val_source: MapSource, out_dir: Path, device: torch.device,
         checkpoint: dict[str, Any] | None, data_summary: Any,
         progress: bool) -> dict[str, Any]:
    """The training loop proper (inside `train`'s forked RNG and determinism settings).

    It runs from step 0 or `checkpoint`'s step to ``train_config.steps`` and returns `train`'s
    metrics.

    After every step, in this order: a log row every ``eval_every`` steps, a reconstruction
    figure at the figure steps, a checkpoint every ``checkpoint_every`` steps, all three at
    the last step; then the loss curves.
    """
    from torch.utils.tensorboard import SummaryWriter  # slow import, only when training

    cfg = train_config
    state = _initial_state(model_config, cfg, device, checkpoint)
    setup = _RunSetup.create(model_config=model_config, train_config=cfg,
                             train_source=train_source, val_source=val_source,
                             out_dir=out_dir, device=device, data_summary=data_summary)
    _write_log(setup.log_path, state.history)  # drops rows written after the checkpoint
    # TensorBoard writes its own files: its folder obeys the symlink rule (mapf_common.files)
    writer = SummaryWriter(str(check_writable_target(out_dir / "tensorboard", kind="folder")),
                           purge_step=state.step + 1 if state.step else 0)
    state.clock_start = time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=state.step, disable=not progress, desc="train",
               unit="step", dynamic_ncols=True)
    if state.step == 0:
        _log_untrained(setup, state)
    state.model.train()
    try:
        while state.step < cfg.steps:
            _train_step(setup, state)
            bar.update(1)
            final = state.step == cfg.steps
            if state.step % cfg.eval_every == 0 or final:
                _evaluate_and_log(setup, state, writer=writer, bar=bar)
            if state.step in setup.figure_steps or final:
                _write_reconstructions(setup, state)
            if state.step % cfg.checkpoint_every == 0 or final:
                _save_checkpoint(setup, state)
        _write_loss_curves(setup, state)
    finally:
        bar.close()
        writer.close()
    return _metrics(state.history, setup.latest, device)
