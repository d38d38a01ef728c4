"""The prepacked oneDNN bfloat16 program: the encoder's h, used by encode, safe fallback."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

import mapf_env
from wm_encoder.config import ModelConfig
from wm_encoder.export import FrozenEncoder, native_bfloat16
from wm_encoder.model import MapEncoder, maps_to_tensor
from wm_encoder.packed import PackedBFloat16Encoder, PackingUnavailableError

CONFIG = ModelConfig(map_size=32, channels=(8, 16, 32, 64), hidden_dim=64, latent_dim=16)
needs_native = pytest.mark.skipif(not native_bfloat16(),
                                  reason="the packed program runs where bfloat16 is native")


def _encoder() -> MapEncoder:
    torch.manual_seed(3)
    return MapEncoder(CONFIG).eval()


def _env_maps(count: int) -> np.ndarray:
    """Real global maps (black background, discs, goals) of a few scenes."""
    env = mapf_env.parallel_env(n_agents=6, map_resolution=CONFIG.map_size)
    maps = []
    for seed in range(count):
        env.reset(seed=seed)
        maps.append(env.state())
    return np.stack(maps)


@needs_native
@pytest.mark.parametrize("batch", [1, 8, 11])
def test_packed_program_gives_the_encoders_h_at_any_batch(batch: int) -> None:
    encoder = _encoder()
    program = PackedBFloat16Encoder.build(encoder, batch_hint=8)
    assert all(weight.is_mkldnn for weight, *_ in program._convs)  # really prepacked
    maps = _env_maps(batch)
    with torch.inference_mode():
        exact = encoder(maps_to_tensor(maps)).numpy()
        packed = program(torch.from_numpy(maps)).numpy()
        eager_copy = encoder.to(torch.bfloat16)(
            maps_to_tensor(maps).to(torch.bfloat16)).float().numpy()
    scale = np.abs(exact).max()
    assert packed.dtype == np.float32 and packed.shape == (batch, CONFIG.latent_dim)
    assert not np.array_equal(packed, exact)  # it computes in bfloat16
    np.testing.assert_allclose(packed, exact, atol=0.02 * scale)
    # as close to the float32 h as the eager bfloat16 module is (both round to bfloat16)
    assert np.abs(packed - exact).max() <= 2 * np.abs(eager_copy - exact).max() + 1e-3 * scale


@needs_native
def test_bfloat16_encode_runs_the_packed_program_and_pickles_without_it() -> None:
    frozen = FrozenEncoder(_encoder())
    fast = frozen.with_precision("bfloat16")
    eager = frozen.with_precision("bfloat16", packed=False)
    assert eager.packed is False and eager.with_precision("bfloat16", packed=False) is eager
    maps = _env_maps(5)
    h = fast.encode(maps)
    program = fast._packed(len(maps))
    assert isinstance(program, PackedBFloat16Encoder)
    with torch.inference_mode():
        np.testing.assert_array_equal(h, program(torch.from_numpy(maps)).numpy())
    assert eager._packed(len(maps)) is None
    np.testing.assert_allclose(h, eager.encode(maps), atol=0.02 * np.abs(h).max())
    clone = pickle.loads(pickle.dumps(fast))  # oneDNN tensors cannot be pickled: dropped
    assert "_packed_program" not in clone.__dict__
    np.testing.assert_array_equal(clone.encode(maps), h)


def test_failed_packing_falls_back_to_the_eager_copy_with_a_warning(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def unavailable(*args: object, **kwargs: object) -> None:
        raise PackingUnavailableError("no oneDNN here")

    monkeypatch.setattr(PackedBFloat16Encoder, "build", unavailable)
    monkeypatch.setattr("wm_encoder.export.native_bfloat16", lambda: True)
    frozen = FrozenEncoder(_encoder())
    maps = _env_maps(3)
    with pytest.warns(RuntimeWarning, match="falls back to the eager module: no oneDNN here"):
        h = frozen.with_precision("bfloat16").encode(maps)
    np.testing.assert_array_equal(h, frozen.with_precision("bfloat16", packed=False)
                                  .encode(maps))


def test_the_probe_check_rejects_a_program_that_disagrees(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(PackedBFloat16Encoder, "__init__", lambda self, *args: None)
    monkeypatch.setattr(PackedBFloat16Encoder, "__call__",
                        lambda self, maps: torch.ones(len(maps), CONFIG.latent_dim))
    with pytest.raises(PackingUnavailableError, match="differs from the float32 encoder"):
        PackedBFloat16Encoder.build(_encoder(), batch_hint=4)


def test_packing_needs_a_positive_batch_hint() -> None:
    with pytest.raises(ValueError, match="batch_hint must be >= 1, got 0"):
        PackedBFloat16Encoder(_encoder(), batch_hint=0)


@pytest.mark.parametrize("packed", [True, False])
def test_the_bfloat16_copy_follows_new_weights(packed: bool) -> None:
    frozen = FrozenEncoder(_encoder())
    fast = frozen.with_precision("bfloat16", packed=packed)
    maps = _env_maps(4)
    before = fast.encode(maps)
    torch.manual_seed(11)
    frozen.encoder.load_state_dict(MapEncoder(CONFIG).state_dict())  # shared weights, in place
    after = fast.encode(maps)
    exact = frozen.encode(maps)
    assert not np.allclose(after, before)
    np.testing.assert_allclose(after, exact, atol=0.02 * np.abs(exact).max())
