"""A prepacked oneDNN bfloat16 program of a `MapEncoder`: the fast CPU path of bfloat16 encoding.

``FrozenEncoder.with_precision("bfloat16")`` on a CPU with native bfloat16 runs this instead of
an eager bfloat16 copy of the module. It computes the same function, h = encoder(maps / 255),
with three changes that only move work out of every call:

- **Prepacked weights.** The convolutions' and the first linear layer's bfloat16 weights are
  reordered once, at build time, into the blocked layout oneDNN computes in (for the batch
  size of the first call); the eager module reorders them on every call, which for this small
  batch (one map per scene) is a large part of the work. The first linear layer's columns are
  also permuted to the channels-last order the convolutions leave their output in, so the
  flatten copies nothing. The last linear layer (hidden → h, 33k weights) runs in float32:
  at this size it costs the same as a oneDNN bfloat16 call (measured), and leaving h
  unrounded cuts its deviation from the float32 h from about 0.5% to 0.1% of max |h|.
- **Fused activations.** Every conv and the first linear layer carry their LeakyReLU as a oneDNN
  post-op (``torch.ops.mkldnn._convolution_pointwise`` / ``_linear_pointwise``, the kernels
  ``torch.compile`` uses on CPU), so the activations are not written and read again.
- **No input scaling.** The uint8 values 0..255 are exact in bfloat16, and the 1/255 of
  `wm_encoder.model.maps_to_tensor` is folded into the first convolution's weights (scaled in
  float32, then rounded to bfloat16 like every other weight).

Measured on our 2-core CPU at batch 8 (``benchmarks/bench_model.py``): see docs/speed.md. The
result is bfloat16-accurate (within about 0.1% of the float32 h, against 0.5% for the eager
copy, whose last layer rounds h to bfloat16), not bit identical to either.

These are private PyTorch operators, so `PackedBFloat16Encoder.build` checks the program
against the float32 module on a fixed probe batch and raises `PackingUnavailableError` when the
operators are missing, fail or disagree; the caller then falls back to the eager copy. The
packed tensors are oneDNN tensors: they cannot be pickled or moved, so owners drop the program
when pickling and rebuild it at the next call.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from wm_encoder.model import MapEncoder, maps_to_tensor

PROBE_TOLERANCE = 0.02
"""Largest |h_packed - h_float32| accepted on the probe batch, as a fraction of max |h_float32|
(the bfloat16 tolerance the tests use for the eager copy too)."""


class PackingUnavailableError(RuntimeError):
    """The oneDNN program cannot be built or does not reproduce the float32 encoder."""


class PackedBFloat16Encoder:
    """uint8 maps (B, S, S, 3) tensor → float32 h (B, latent_dim), in prepacked bfloat16.

    Build it with `build` (which checks it); call it under ``torch.inference_mode``. Any batch
    size works; the weights are laid out for `batch_hint` maps, where it is fastest.
    """

    def __init__(self, encoder: MapEncoder, batch_hint: int) -> None:
        if batch_hint < 1:
            raise ValueError(f"batch_hint must be >= 1, got {batch_hint}")
        mkldnn = torch.ops.mkldnn
        config = encoder.config
        self.map_size = config.map_size
        self.negative_slope = float(config.negative_slope)
        self._convs: list[tuple[Tensor, Tensor, list[int], list[int], list[int], int]] = []
        side = config.map_size
        channels = 3
        with torch.inference_mode():
            for index, conv in enumerate(encoder.convs):
                weight = conv.weight.detach().float()
                if index == 0:
                    weight = weight / 255.0  # the maps enter as 0..255
                weight = weight.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
                padding, stride = list(conv.padding), list(conv.stride)
                dilation, groups = list(conv.dilation), int(conv.groups)
                packed = mkldnn._reorder_convolution_weight(
                    weight, padding, stride, dilation, groups,
                    [batch_hint, channels, side, side])
                self._convs.append((packed, conv.bias.detach().to(torch.bfloat16), padding,
                                    stride, dilation, groups))
                channels = conv.out_channels
                side = (side + 2 * padding[0] - dilation[0] * (conv.kernel_size[0] - 1)
                        - 1) // stride[0] + 1
            # fc1 reads the last conv's output in its channels-last memory order (h, w, c),
            # so its weight columns are permuted from PyTorch's (c, h, w) flatten order once.
            hidden = encoder.fc1.out_features
            fc1 = encoder.fc1.weight.detach().view(hidden, channels, side, side)
            fc1 = fc1.permute(0, 2, 3, 1).reshape(hidden, -1).to(torch.bfloat16)
            self._fc1 = (mkldnn._reorder_linear_weight(fc1, batch_hint),
                         encoder.fc1.bias.detach().to(torch.bfloat16))
            # fc2 (hidden → h) is tiny: float32 costs no more and leaves h unrounded
            self._fc2 = (encoder.fc2.weight.detach().float(), encoder.fc2.bias.detach().float())

    @classmethod
    def build(cls, encoder: MapEncoder, batch_hint: int) -> PackedBFloat16Encoder:
        """The checked program of `encoder` (float32 weights on the CPU).

        Raises `PackingUnavailableError` if the oneDNN operators are missing or fail, or if the
        program's h on a fixed probe batch differs from the float32 module's by more than
        `PROBE_TOLERANCE` of its largest value.
        """
        if next(encoder.parameters()).device.type != "cpu":
            raise PackingUnavailableError("the packed program runs on the CPU only")
        try:
            program = cls(encoder, batch_hint)
            probe = _probe_maps(encoder.config.map_size, batch_hint)
            with torch.inference_mode():
                exact = encoder(maps_to_tensor(probe)).float()
                packed = program(torch.from_numpy(probe))
        except (AttributeError, RuntimeError, NotImplementedError) as error:
            raise PackingUnavailableError(
                f"oneDNN bfloat16 operators unavailable: {error}") from error
        scale = float(exact.abs().max())
        error = float((packed - exact).abs().max())
        if not np.isfinite(error) or error > PROBE_TOLERANCE * max(scale, 1e-12):
            raise PackingUnavailableError(f"packed program differs from the float32 encoder "
                                          f"by {error:.3g} (largest |h| {scale:.3g})")
        return program

    def __call__(self, maps: Tensor) -> Tensor:
        """The latent h (B, latent_dim) float32 for a uint8 tensor of maps (B, S, S, 3)."""
        return self.features(maps)[0]

    def features(self, maps: Tensor, stage: int | None = None) -> tuple[Tensor, Tensor | None]:
        """(h (B, latent_dim) float32, conv activation enc<stage> or None), in one pass.

        The activation of conv stage `stage` (1..4) comes channels last, (B, s, s, C) float32
        (the bfloat16 values the next layer reads); `stage` None gives None.
        """
        mkldnn = torch.ops.mkldnn
        slope = [self.negative_slope]
        x = maps.permute(0, 3, 1, 2).to(torch.bfloat16)  # channels-last, values exact
        spatial = None
        for index, (weight, bias, padding, stride, dilation, groups) in enumerate(self._convs):
            x = mkldnn._convolution_pointwise(x, weight, bias, padding, stride, dilation,
                                              groups, "leaky_relu", slope, "")
            if index + 1 == stage:
                spatial = x.permute(0, 2, 3, 1).float()  # channels-last memory: (B, s, s, C)
        (w1, b1), (w2, b2) = self._fc1, self._fc2
        x = x.permute(0, 2, 3, 1).reshape(len(x), -1)  # (h, w, c) order: a view, no copy
        x = mkldnn._linear_pointwise(x, w1, b1, "leaky_relu", slope, "")
        return torch.nn.functional.linear(x.float(), w2, b2), spatial


def _probe_maps(map_size: int, count: int) -> np.ndarray:
    """A fixed batch of maps with black background, flat patches and noise (own RNG)."""
    rng = np.random.default_rng(0)
    maps = np.zeros((count, map_size, map_size, 3), np.uint8)
    quarter = map_size // 4
    maps[:, :quarter, :quarter] = 200
    maps[:, quarter:2 * quarter] = rng.integers(0, 256, (count, quarter, map_size, 3))
    return maps
