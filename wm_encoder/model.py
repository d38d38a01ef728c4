"""The convolutional autoencoder of thesis §4.2 (Fig 4.1) and its encoder half.

Encoder (`MapEncoder`): four Conv2d(kernel 3, stride 2, padding 1) + LeakyReLU layers with
``config.channels`` (32, 64, 128, 256) output channels, then flatten and two linear layers,
Linear(256·4·4 → hidden) → LeakyReLU → Linear(hidden → latent) = h, with no activation on h.
The encoder is what is exported and frozen for the policy (`wm_encoder.export`).

Decoder (`MapDecoder`), mirrored: Linear(latent → hidden) → LeakyReLU → Linear(hidden →
256·4·4) → LeakyReLU → reshape to 256×4×4, then four ConvTranspose2d(kernel 3, stride 2,
padding 1, output_padding 1) layers dec1..dec4 (4→8→16→32→64 px; 128, 64, 32, 3 channels),
LeakyReLU between them and a sigmoid at the end, so outputs lie in [0, 1] like the inputs.

Skip connections (``config.skip_connections``) concatenate an encoder activation onto a
decoder layer's input along channels: enc4 → dec1, enc3 → dec2, enc2 → dec3, enc1 → dec4
(thesis: "enc1 → last decoder layer, enc2 → dec3, enc3 → dec2, enc4 → dec1"); each decoder
layer then takes twice the channels. Without skips the decoder layers take the un-doubled
channels and must reconstruct from h alone. With skips, ``decode(h, None)`` feeds zero
tensors in place of the skips: the reconstruction from h alone, which the latent-quality probe
compares against.

Shape deviation from the thesis: for a 64×64 input the thesis lists feature maps 32×50×50 →
64×25×25 → 128×13×13 → 256×6×6, which kernel-3 / stride-2 / padding-1 convolutions cannot
produce (each halves the side). We follow the stated kernel, stride and padding, giving
32×32×32 → 64×16×16 → 128×8×8 → 256×4×4 (and map sizes that are multiples of 16).

Inputs are float (B, 3, S, S) tensors in [0, 1]; `maps_to_tensor` turns the env's uint8
(B, S, S, 3) maps into them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch
from torch import Tensor, nn

from wm_encoder.config import ModelConfig


@contextlib.contextmanager
def denormals_flushed() -> Iterator[None]:
    """Flush denormal floats to zero for the duration (CPU).

    The maps are mostly black, so many activations become denormal, which measured 2x slower
    training on this CPU (91 vs 190 images/s) with the same losses. PyTorch has no getter for
    the flag, so on exit it is reset to PyTorch's default, off.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def check_maps(maps: object, map_size: int | None = None, *,
               allow_single: bool = False) -> np.ndarray:
    """Validate uint8 maps as the env produces them; return them as a (B, S, S, 3) array.

    `map_size` None accepts any square size. With `allow_single`, one (S, S, 3) map is
    accepted and returned as a batch of one. Anything else raises `ValueError` saying what
    was expected, e.g. "maps must be uint8 of shape (B, 64, 64, 3), got float64
    (2, 64, 64, 3)".
    """
    side = "S" if map_size is None else str(map_size)
    expected = f"(B, {side}, {side}, 3)" + (f" or ({side}, {side}, 3)" if allow_single else "")
    if not isinstance(maps, np.ndarray):
        raise ValueError(f"maps must be a numpy uint8 array of shape {expected}, got "
                         f"{type(maps).__name__}")
    got = f"{maps.dtype} {maps.shape}"
    if allow_single and maps.ndim == 3:
        maps = maps[None]
    ok = (maps.dtype == np.uint8 and maps.ndim == 4 and maps.shape[3] == 3
          and maps.shape[1] == maps.shape[2]
          and (map_size is None or maps.shape[1] == map_size))
    if not ok:
        raise ValueError(f"maps must be uint8 of shape {expected}, got {got}")
    return maps


def maps_to_tensor(maps: np.ndarray, device: torch.device | str | None = None,
                   channels_last: bool = False) -> Tensor:
    """uint8 maps (B, S, S, 3) → float32 tensor (B, 3, S, S) in [0, 1] on `device`.

    The uint8 array is moved before the conversion, so a GPU transfer carries 1 byte a value.
    With `channels_last` the result keeps the maps' own (B, S, S, 3) memory order, which is
    torch's channels-last layout of (B, 3, S, S) (what oneDNN's bfloat16 convolutions want);
    otherwise it is made contiguous. The values are the same either way.
    """
    maps = check_maps(maps)
    x = torch.from_numpy(np.ascontiguousarray(maps))
    if device is not None:
        x = x.to(device)
    x = x.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
    return x if channels_last else x.contiguous()


def feature_shapes(config: ModelConfig) -> list[tuple[int, int, int]]:
    """(C, H, W) of the encoder activations enc1..enc4 for one map of `config.map_size`."""
    return [(c, config.map_size >> (i + 1), config.map_size >> (i + 1))
            for i, c in enumerate(config.channels)]


class MapEncoder(nn.Module):
    """Map → h: the conv stack and the two linear layers (the half that is exported)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        in_channels = (3, *config.channels[:3])
        self.convs = nn.ModuleList(
            nn.Conv2d(cin, cout, kernel_size=3, stride=2, padding=1)
            for cin, cout in zip(in_channels, config.channels, strict=True))
        c4, s4, _ = feature_shapes(config)[-1]
        self.fc1 = nn.Linear(c4 * s4 * s4, config.hidden_dim)
        self.fc2 = nn.Linear(config.hidden_dim, config.latent_dim)
        self.act = nn.LeakyReLU(config.negative_slope)

    def features(self, x: Tensor) -> tuple[Tensor, list[Tensor]]:
        """The latent h (B, latent) and the conv activations [enc1, enc2, enc3, enc4]."""
        size = self.config.map_size
        if x.ndim != 4 or tuple(x.shape[1:]) != (3, size, size):
            raise ValueError(f"x must be a float tensor of shape (B, 3, {size}, {size}), got "
                             f"{tuple(x.shape)}")
        skips = []
        for conv in self.convs:
            x = self.act(conv(x))
            skips.append(x)
        h = self.fc2(self.act(self.fc1(x.flatten(1))))
        return h, skips

    def forward(self, x: Tensor) -> Tensor:
        """The latent h (B, latent) for maps x (B, 3, S, S) in [0, 1]."""
        return self.features(x)[0]


class MapDecoder(nn.Module):
    """h (and, with skips, the encoder activations) → reconstructed map in [0, 1]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c1, c2, c3, c4 = config.channels
        self._shapes = feature_shapes(config)
        _, s4, _ = self._shapes[-1]
        self.fc1 = nn.Linear(config.latent_dim, config.hidden_dim)
        self.fc2 = nn.Linear(config.hidden_dim, c4 * s4 * s4)
        grow = 2 if config.skip_connections else 1
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(cin * grow, cout, kernel_size=3, stride=2, padding=1,
                               output_padding=1)
            for cin, cout in ((c4, c3), (c3, c2), (c2, c1), (c1, 3)))
        self.act = nn.LeakyReLU(config.negative_slope)

    def zero_skips(self, h: Tensor) -> list[Tensor]:
        """Zero tensors shaped like [enc1, enc2, enc3, enc4] for the batch of h."""
        return [h.new_zeros((h.shape[0], *shape)) for shape in self._shapes]

    def forward(self, h: Tensor, skips: list[Tensor] | None = None) -> Tensor:
        """The decoded maps (B, 3, S, S) in [0, 1].

        `skips` is [enc1..enc4]; ignored without skip connections, zeros when None with them.
        """
        return torch.sigmoid(self.logits(h, skips))

    def logits(self, h: Tensor, skips: list[Tensor] | None = None) -> Tensor:
        """The reconstruction before the output sigmoid (what a BCE-with-logits loss takes)."""
        c4, s4, _ = self._shapes[-1]
        x = self.act(self.fc2(self.act(self.fc1(h)))).view(h.shape[0], c4, s4, s4)
        if self.config.skip_connections:
            skips = self.zero_skips(h) if skips is None else skips
            if len(skips) != 4:
                raise ValueError(f"skips must be [enc1, enc2, enc3, enc4], got {len(skips)}")
        for i, deconv in enumerate(self.deconvs):
            if self.config.skip_connections:
                x = torch.cat([x, skips[3 - i]], dim=1)
            x = deconv(x)
            if i < 3:
                x = self.act(x)
        return x


class MapAutoencoder(nn.Module):
    """The full autoencoder: `encoder` (a `MapEncoder`) and `decoder` (a `MapDecoder`)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = MapEncoder(config)
        self.decoder = MapDecoder(config)

    def encode(self, x: Tensor) -> tuple[Tensor, list[Tensor]]:
        """Encode maps x (B, 3, S, S): h (B, latent) and the activations [enc1, ..., enc4]."""
        return self.encoder.features(x)

    def decode(self, h: Tensor, skips: list[Tensor] | None) -> Tensor:
        """Reconstruction (B, 3, S, S) in [0, 1].

        With skip connections, skips=None means zero skips (reconstruction from h alone); without
        them, skips are ignored.
        """
        return self.decoder(h, skips)

    def forward(self, x: Tensor) -> Tensor:
        """Reconstruction of x: ``decode(*encode(x))``."""
        return self.decode(*self.encode(x))


def count_parameters(module: nn.Module) -> int:
    """Number of scalar parameters in `module`."""
    return sum(p.numel() for p in module.parameters())
