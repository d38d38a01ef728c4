"""The autoencoder's architecture: every layer's output shape, skips, parameter counts, inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wm_encoder.config import ModelConfig
from wm_encoder.model import (
    MapAutoencoder,
    MapEncoder,
    count_parameters,
    feature_shapes,
    maps_to_tensor,
)
from wm_encoder.sources import ArrayMapSource, MapSource


def _output_shapes(model: MapAutoencoder, x: torch.Tensor) -> dict[str, tuple[int, ...]]:
    """Output shape of every conv, linear and transposed-conv layer in one forward pass."""
    shapes: dict[str, tuple[int, ...]] = {}
    hooks = [module.register_forward_hook(
        lambda mod, inputs, out, name=name: shapes.__setitem__(name, tuple(out.shape)))
        for name, module in model.named_modules()
        if isinstance(module, (torch.nn.Conv2d, torch.nn.ConvTranspose2d, torch.nn.Linear))]
    with torch.no_grad():
        model(x)
    for hook in hooks:
        hook.remove()
    return shapes


@pytest.mark.parametrize("skips", [True, False])
def test_every_layer_output_shape_for_64x64(skips: bool) -> None:
    model = MapAutoencoder(ModelConfig(skip_connections=skips))
    shapes = _output_shapes(model, torch.rand(2, 3, 64, 64))
    assert shapes == {
        "encoder.convs.0": (2, 32, 32, 32),
        "encoder.convs.1": (2, 64, 16, 16),
        "encoder.convs.2": (2, 128, 8, 8),
        "encoder.convs.3": (2, 256, 4, 4),
        "encoder.fc1": (2, 512),
        "encoder.fc2": (2, 64),
        "decoder.fc1": (2, 512),
        "decoder.fc2": (2, 256 * 4 * 4),
        "decoder.deconvs.0": (2, 128, 8, 8),
        "decoder.deconvs.1": (2, 64, 16, 16),
        "decoder.deconvs.2": (2, 32, 32, 32),
        "decoder.deconvs.3": (2, 3, 64, 64),
    }
    grow = 2 if skips else 1
    assert [d.in_channels for d in model.decoder.deconvs] == [grow * c for c in (256, 128, 64,
                                                                                  32)]
    h, activations = model.encode(torch.rand(2, 3, 64, 64))
    assert h.shape == (2, 64)
    assert [tuple(a.shape[1:]) for a in activations] == feature_shapes(model.config)


def test_parameter_counts_differ_with_and_without_skips() -> None:
    with_skips = MapAutoencoder(ModelConfig(skip_connections=True))
    without = MapAutoencoder(ModelConfig(skip_connections=False))
    assert count_parameters(with_skips) == 5_429_539
    assert count_parameters(without) == 5_041_603
    assert count_parameters(with_skips.encoder) == count_parameters(without.encoder) \
        == count_parameters(MapEncoder(ModelConfig())) == 2_518_912


def test_decode_without_skips_means_zero_skips() -> None:
    torch.manual_seed(0)
    model = MapAutoencoder(ModelConfig())
    h, activations = model.encode(torch.rand(3, 3, 64, 64))
    zeros = [torch.zeros_like(a) for a in activations]
    with torch.no_grad():
        assert torch.equal(model.decode(h, None), model.decode(h, zeros))
        assert not torch.equal(model.decode(h, None), model.decode(h, activations))


def test_skips_are_ignored_without_skip_connections() -> None:
    model = MapAutoencoder(ModelConfig(skip_connections=False))
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        h, activations = model.encode(x)
        assert torch.equal(model.decode(h, activations), model.decode(h, None))
        assert torch.equal(model(x), model.decode(h, None))


def test_reconstruction_lies_in_unit_interval_and_encoder_matches() -> None:
    model = MapAutoencoder(ModelConfig(map_size=32, latent_dim=8))
    x = torch.rand(4, 3, 32, 32)
    with torch.no_grad():
        out = model(x)
        assert out.shape == x.shape and out.min() >= 0 and out.max() <= 1
        assert torch.equal(model.encoder(x), model.encode(x)[0])


def test_encoder_rejects_wrong_input_shape() -> None:
    model = MapEncoder(ModelConfig())
    with pytest.raises(ValueError, match=r"\(B, 3, 64, 64\)"):
        model(torch.rand(2, 64, 64, 3))


def test_maps_to_tensor_scales_and_permutes() -> None:
    maps = np.zeros((2, 16, 16, 3), np.uint8)
    maps[1, 3, 5, 2] = 255
    maps[0, 0, 0, 0] = 51
    x = maps_to_tensor(maps)
    assert x.dtype == torch.float32 and x.shape == (2, 3, 16, 16) and x.is_contiguous()
    assert x[1, 2, 3, 5] == 1.0 and x[0, 0, 0, 0] == pytest.approx(0.2)
    assert float(x.sum()) == pytest.approx(1.2)
    channels_last = maps_to_tensor(maps, channels_last=True)
    assert channels_last.is_contiguous(memory_format=torch.channels_last)
    assert not channels_last.is_contiguous() and torch.equal(channels_last, x)
    with pytest.raises(ValueError, match="uint8"):
        maps_to_tensor(maps.astype(np.float32))
    with pytest.raises(ValueError, match="uint8"):
        maps_to_tensor(maps[0])


def test_array_map_source_is_deterministic() -> None:
    maps = np.broadcast_to(np.arange(10, dtype=np.uint8)[:, None, None, None], (10, 16, 16, 3))
    source = ArrayMapSource(maps)
    assert isinstance(source, MapSource) and len(source) == 10
    a = source.batch(3, 5, seed=1)
    assert a.shape == (5, 16, 16, 3) and a.dtype == np.uint8
    assert np.array_equal(a, source.batch(3, 5, seed=1))
    assert not np.array_equal(a, source.batch(4, 5, seed=1))
    assert not np.array_equal(a, source.batch(3, 5, seed=2))
    with pytest.raises(ValueError, match="uint8"):
        ArrayMapSource(maps.astype(np.float32))
