"""The frozen encoder: the plug-in interface between the world model and the RL policy.

The RL side needs exactly this::

    encoder = load_encoder("encoder.pt")          # FrozenEncoder, eval mode, no gradients
    h = encoder.encode(env.state()[None])         # uint8 (B, S, S, 3) maps -> float32 (B, D)
    encoder.latent_dim                            # D = dim(h), to size the policy's layers

`encode` takes the maps exactly as `mapf_env` produces them (uint8, (B, S, S, 3), values
0..255) and returns a (B, latent_dim) float32 numpy array, computed under
`torch.inference_mode`. A single map (S, S, 3) is accepted too and gives (1, latent_dim): the
result is always 2-D, so a batch of one never silently loses its batch axis. Inside a torch
policy, ``encoder(x)`` takes the float (B, 3, S, S) tensor in [0, 1] of
`wm_encoder.model.maps_to_tensor` and returns (B, latent_dim).

An encoder file (`export_encoder`) is ``torch.save`` of a plain dict::

    {"format": "mapf-wm-encoder", "version": 1,
     "model_config": ModelConfig.to_dict(),       # the whole autoencoder's config
     "state_dict": {name: tensor},                # MapEncoder weights only (no decoder)
     "data_summary": {...},                       # what it was trained on
     "train_summary": {"step": int, "val_loss": float | None, "train_loss": float | None,
                       "provenance": [...]}}      # the training code (wm_encoder.training)

`load_encoder` reads it with ``weights_only=True`` (never unpickling arbitrary objects) and
checks every part against the architecture, raising `ValueError` naming the file otherwise.

**Spatial feature map** (for sb3_ext's "wm-local"). ``encode_spatial(maps)`` returns h and,
from the same pass, the activation of conv stage `SPATIAL_STAGE` (enc3: 128 × 8 × 8 for the
default 64 × 64 maps), channels last (B, 8, 8, 128). Why enc3: its cells are 8 px = 0.25
world units apart (4 × 4 cells of enc4 would be 0.5) and each reads a 15-px (≈ 0.47 world
units) window, several LIDAR ranges (0.1) wide, so it can show a robot what lies beyond its
LIDAR around it; enc2 (16 × 16) would read only 7 px. Cell (i, j) is centred on input pixel
(8i, 8j), i.e. at continuous pixel coordinates 8 · (i, j) + 0.5 (``spatial_origin_px``; a
stride-2, padding-1 convolution's cell j reads the pixels centred on 2j). Nothing more is
stored in the encoder file: the conv weights it holds are what computes it.

**Inference precision.** `encode` runs in float32 by default. ``with_precision("bfloat16")``
gives an encoder whose `encode` computes in bfloat16 from the same weights (the float32 weights
stay untouched) and returns float32 h, within about 0.5% of max |h| of the float32 h
(bfloat16 keeps 8 significant bits). On CPUs with native bfloat16 (AVX512-BF16 or AMX, where
oneDNN runs it) it runs the prepacked oneDNN program of `wm_encoder.packed` (weights reordered
once, LeakyReLU fused, last layer in float32: about 0.1%), falling back to a bfloat16,
channels-last copy of the module where that program is unavailable (``packed=False`` asks for
the copy); ``benchmarks/bench_model.py`` gives the speeds and deviations of the three.
Elsewhere bfloat16 is emulated and slower, which is what ``resolve_precision("auto")`` decides
from (`native_bfloat16`). The float32 path is the reference: training, probes and the latent
report use it.
"""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from mapf_common.files import check_writable_target, write_atomic
from mapf_common.headers import check_header
from wm_encoder.checkpoints import load_checkpoint, plain_data, safe_torch_load, torch_bytes
from wm_encoder.config import ModelConfig
from wm_encoder.model import MapEncoder, check_maps, maps_to_tensor
from wm_encoder.packed import PackedBFloat16Encoder, PackingUnavailableError

ENCODER_FORMAT = "mapf-wm-encoder"
ENCODER_VERSION = 1
_PREFIX = "encoder."
PRECISIONS = ("float32", "bfloat16")
"""Inference precisions of `FrozenEncoder.encode` ("auto" resolves to one of them)."""
SPATIAL_STAGE = 3
"""The conv stage (1..4, enc1..enc4) whose activation `FrozenEncoder.encode_spatial` returns."""


def native_bfloat16() -> bool:
    """Whether torch runs bfloat16 convolutions natively on this CPU (oneDNN: AVX512-BF16/AMX)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def resolve_precision(precision: str) -> str:
    """Resolve `precision` to one of `PRECISIONS` ("auto" by what this CPU has).

    `precision` itself, or for "auto" "bfloat16" where this CPU has native bfloat16
    (`native_bfloat16`) and "float32" elsewhere. ValueError otherwise.
    """
    if precision == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be 'auto' or one of {list(PRECISIONS)}, "
                         f"got {precision!r}")
    return precision


def _check_state_dict(path: Path, config: ModelConfig, state_dict: Any) -> dict[str, Tensor]:
    """The encoder weights, checked against the architecture of `config` (ValueError if not)."""
    if not isinstance(state_dict, dict) or not all(
            isinstance(k, str) and isinstance(v, Tensor) for k, v in state_dict.items()):
        raise ValueError(f"{path}: state_dict must be a dict of str -> tensor")
    with torch.device("meta"):
        expected = MapEncoder(config).state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    wrong = [f"{k}: file {tuple(state_dict[k].shape)} {state_dict[k].dtype}, architecture "
             f"{tuple(v.shape)} {v.dtype}" for k, v in expected.items()
             if k in state_dict and (state_dict[k].shape != v.shape
                                     or state_dict[k].dtype != v.dtype)]
    if missing or unexpected or wrong:
        raise ValueError(f"{path}: encoder weights do not match the architecture of its "
                         f"model_config (missing {missing}, unexpected {unexpected}, "
                         f"mismatched {wrong})")
    bad = [k for k, v in state_dict.items() if not bool(torch.isfinite(v).all())]
    if bad:
        raise ValueError(f"{path}: encoder weights hold non-finite values in {bad}")
    return state_dict


class FrozenEncoder(nn.Module):
    """A trained `MapEncoder` frozen for use as a fixed feature extractor.

    Always in eval mode with ``requires_grad=False`` on every parameter. `train` is overridden
    to keep eval mode: Stable-Baselines3's ``policy.set_training_mode(True)`` calls
    ``module.train()`` on every submodule and would otherwise flip it.

    ``precision`` is the precision `encode` computes in ("float32"; see `with_precision`).
    ``packed`` (bfloat16 on the CPU only): run the prepacked oneDNN program of
    `wm_encoder.packed` where it builds and passes its check (True, the default), or always
    the eager bfloat16 copy of the module (False).
    """

    def __init__(self, encoder: MapEncoder, data_summary: dict[str, Any] | None = None,
                 train_summary: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.encoder = encoder
        self.model_config: ModelConfig = encoder.config
        self.latent_dim: int = encoder.config.latent_dim
        self.map_size: int = encoder.config.map_size
        self.data_summary: dict[str, Any] = dict(data_summary or {})
        self.train_summary: dict[str, Any] = dict(train_summary or {})
        self.precision: str = "float32"
        self.packed: bool = True
        # the spatial feature map of encode_spatial (module docstring): enc<SPATIAL_STAGE>
        self.spatial_dim: int = encoder.config.channels[SPATIAL_STAGE - 1]
        self.spatial_size: int = encoder.config.map_size >> SPATIAL_STAGE
        self.spatial_origin_px: float = 0.5
        for parameter in self.parameters():
            parameter.requires_grad_(False)
        super().train(False)

    def with_precision(self, precision: str, packed: bool = True) -> FrozenEncoder:
        """An encoder whose `encode` computes in `precision`, with ``packed`` as given.

        "auto" is resolved by `resolve_precision`; for ``packed`` see the class docstring. It is
        this encoder itself when it already does, else a new `FrozenEncoder` sharing these float32
        weights (the bfloat16 copy or program is made at its first `encode`).
        """
        precision = resolve_precision(precision)
        if precision == self.precision and packed == self.packed:
            return self
        other = FrozenEncoder(self.encoder, self.data_summary, self.train_summary)
        other.precision, other.packed = precision, bool(packed)
        return other

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the bfloat16 copy or program (rebuilt at the next `encode`)."""
        state = self.__dict__.copy()
        state.pop("_bfloat16_encoder", None)
        state.pop("_packed_program", None)
        return state

    def train(self, mode: bool = True) -> FrozenEncoder:
        """Stay in eval mode whatever `mode` is (see the class docstring)."""
        return super().train(False)

    @property
    def device(self) -> torch.device:
        """Where the weights live."""
        return next(self.parameters()).device

    def forward(self, x: Tensor) -> Tensor:
        """The latent h (B, latent_dim) for float maps x (B, 3, S, S) in [0, 1]."""
        return self.encoder(x)

    def encode(self, maps: np.ndarray) -> np.ndarray:
        """The latent h (B, latent_dim) float32 for uint8 maps (B, S, S, 3) or one map (S, S, 3).

        Wrong type, dtype, shape or size raise `ValueError` saying what was expected. A map's
        h agrees across batch sizes up to float rounding (about 1e-7), not bit for bit: the
        CPU kernels differ with the batch size.
        """
        return self._run(maps, spatial=False)[0]

    def encode_spatial(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (B, latent_dim), enc3 (B, s, s, spatial_dim)) float32 from ONE encoder pass.

        The maps are as for `encode`; h equals `encode`'s, the feature map is the activation of
        conv stage `SPATIAL_STAGE` channels last, in this encoder's precision (module
        docstring).
        """
        return self._run(maps, spatial=True)  # type: ignore[return-value]

    def _run(self, maps: np.ndarray, spatial: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(h, the spatial feature map or None) of one pass in ``precision``."""
        maps = check_maps(maps, self.map_size, allow_single=True)
        stage = SPATIAL_STAGE if spatial else None
        with torch.inference_mode():
            program = self._packed(len(maps)) if self.precision == "bfloat16" else None
            if program is not None:
                h, features = program.features(torch.from_numpy(np.ascontiguousarray(maps)),
                                               stage)
            else:
                if self.precision == "bfloat16":
                    # converted in channels-last layout, which the bfloat16 copy computes in
                    x = maps_to_tensor(maps, self.device, channels_last=True).to(torch.bfloat16)
                    module = self._bfloat16_copy()
                else:
                    x, module = maps_to_tensor(maps, self.device), self.encoder
                if spatial:
                    h, activations = module.features(x)
                    features = activations[SPATIAL_STAGE - 1].permute(0, 2, 3, 1)
                else:
                    h, features = module(x), None
        h = h.to("cpu", torch.float32).numpy()
        if features is None:
            return h, None
        return h, np.ascontiguousarray(features.to("cpu", torch.float32).numpy())

    def _packed(self, batch_hint: int) -> PackedBFloat16Encoder | None:
        """The prepacked oneDNN bfloat16 program (`wm_encoder.packed`).

        It is built at the first bfloat16 `encode` on a CPU with native bfloat16 for that call's
        batch size (and again when the weights change); None where it does not run or failed its
        check (the eager `_bfloat16_copy` is used then).
        """
        packed = getattr(self, "packed", True)  # absent from encoders pickled before it existed
        if not packed or self.device.type != "cpu":
            return None
        key = self._weights_key()
        cached = self.__dict__.get("_packed_program")
        if cached is None or cached[0] != key:
            program = None
            if native_bfloat16():
                try:
                    program = PackedBFloat16Encoder.build(self.encoder, batch_hint)
                except PackingUnavailableError as error:
                    warnings.warn(f"bfloat16 encoding falls back to the eager module: {error}",
                                  RuntimeWarning, stacklevel=3)
            cached = self.__dict__["_packed_program"] = (key, program)
        return cached[1]

    def _bfloat16_copy(self) -> MapEncoder:
        """The bfloat16, channels-last copy of the weights.

        It is kept outside the module tree (a plain ``__dict__`` entry: not a submodule, so not in
        ``state_dict`` or ``.to``) and made again when the weights change.
        """
        key = self._weights_key()
        cached = self.__dict__.get("_bfloat16_encoder")
        if cached is None or cached[0] != key:
            copied = copy.deepcopy(self.encoder).to(torch.bfloat16)
            copied = copied.to(memory_format=torch.channels_last).eval()
            cached = self.__dict__["_bfloat16_encoder"] = (key, copied)
        return cached[1]

    def _weights_key(self) -> tuple:
        """What the bfloat16 copy and program are derived from.

        The weights' device, storage and in-place version counters, which ``load_state_dict``,
        ``.to`` or an in-place edit change, so a stale copy is never used.
        """
        return (self.device, *((p.data_ptr(), p._version) for p in self.encoder.parameters()))


def export_encoder(checkpoint_path: str | os.PathLike, out_path: str | os.PathLike,
                   data_summary: dict | None = None) -> Path:
    """Write the encoder half of a training checkpoint as a frozen-encoder file (atomically).

    `data_summary` None keeps the checkpoint's. Returns `out_path` as a Path. An `out_path`
    that cannot be written (a device, a FIFO, a folder, an unwritable location) is refused
    before the checkpoint is read; a symlink is written through (`mapf_common.files`).
    """
    checkpoint_path, out_path = Path(checkpoint_path), Path(out_path)
    check_writable_target(out_path)
    checkpoint = load_checkpoint(checkpoint_path)
    config = ModelConfig.from_dict(checkpoint["model_config"])
    state = {k[len(_PREFIX):]: v.detach().cpu().clone()
             for k, v in checkpoint["model_state"].items() if k.startswith(_PREFIX)}
    _check_state_dict(checkpoint_path, config, state)
    history = checkpoint["history"]
    last = history[-1] if history else {}
    summary = checkpoint["data_summary"] if data_summary is None else data_summary
    data = {
        "format": ENCODER_FORMAT, "version": ENCODER_VERSION,
        "model_config": config.to_dict(), "state_dict": state,
        "data_summary": plain_data(summary if summary is not None else {}),
        "train_summary": {"step": checkpoint["step"],
                          "val_loss": last.get("val_loss"),
                          "train_loss": last.get("train_loss"),
                          "provenance": code_segments(plain_data(checkpoint.get("provenance"),
                                                                 "provenance"))},
    }
    write_atomic(out_path, torch_bytes(data))
    return out_path


def code_segments(segments: Any) -> Any:
    """The training segments with each run of consecutive same-code segments merged into one.

    A training resumed by the same code is bit-identical to one run straight through, so the
    encoder file (whose sha256 the policies trained on it record) must not say where it was
    interrupted: only where the code changed.
    """
    if not isinstance(segments, list):
        return segments
    merged: list[Any] = []
    for segment in segments:
        same = (merged and isinstance(segment, dict) and isinstance(merged[-1], dict)
                and {k: v for k, v in segment.items() if k != "from_step"}
                == {k: v for k, v in merged[-1].items() if k != "from_step"})
        if not same:
            merged.append(segment)
    return merged


def load_encoder(path: str | os.PathLike, device: str | torch.device = "cpu") -> FrozenEncoder:
    """Load a frozen-encoder file onto `device`, validating every part.

    ValueError naming the file on any problem.
    """
    path = Path(path)
    data = safe_torch_load(path, "encoder")
    check_header(data, path, "wm_encoder encoder file", ENCODER_FORMAT, ENCODER_VERSION)
    try:
        config = ModelConfig.from_dict(data["model_config"])
    except (KeyError, ValueError, TypeError, AttributeError) as error:
        raise ValueError(f"{path}: missing or invalid model_config ({error!r})") from error
    state = _check_state_dict(path, config, data.get("state_dict"))
    for key in ("data_summary", "train_summary"):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"{path}: {key} must be a dict")
    with torch.device("meta"):
        encoder = MapEncoder(config)
    encoder.load_state_dict(state, strict=True, assign=True)
    return FrozenEncoder(encoder, data.get("data_summary"), data.get("train_summary")).to(device)
