"""The exported frozen encoder: same outputs as training, frozen, strict loading, no pickle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from wm_encoder.checkpoints import load_checkpoint
from wm_encoder.config import ModelConfig, TrainConfig
from wm_encoder.export import (
    ENCODER_FORMAT,
    FrozenEncoder,
    export_encoder,
    load_encoder,
)
from wm_encoder.model import MapAutoencoder, MapEncoder, maps_to_tensor
from wm_encoder.sources import ArrayMapSource
from wm_encoder.training import train

SMALL = ModelConfig(map_size=16, channels=(8, 16, 32, 64), hidden_dim=64, latent_dim=16)
MAPS = np.random.default_rng(0).integers(0, 256, (24, 16, 16, 3), dtype=np.uint8)
UNPICKLED: list[str] = []


def _record(tag: str) -> str:
    UNPICKLED.append(tag)
    return tag


class Sneaky:
    """Unpickling it would call `_record`: code execution, which weights_only must refuse."""

    def __reduce__(self) -> tuple:
        return (_record, ("unpickled",))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(checkpoint, exported encoder file) of a 6-step run."""
    out = tmp_path_factory.mktemp("run")
    source = ArrayMapSource(MAPS)
    config = TrainConfig(steps=6, batch_size=4, eval_every=3, eval_batches=1,
                         checkpoint_every=3, figure_steps=(), device="cpu")
    train(SMALL, config, source, source, out, progress=False, data_summary={"frames": 24})
    return out / "checkpoint.pt", export_encoder(out / "checkpoint.pt", out / "encoder.pt")


def test_export_writes_through_a_symlink(trained: tuple[Path, Path], tmp_path: Path) -> None:
    checkpoint, _ = trained
    target = tmp_path / "encoders" / "encoder_v2.pt"
    target.parent.mkdir()
    link = tmp_path / "encoder.pt"
    link.symlink_to(target)
    assert export_encoder(checkpoint, link) == link
    assert link.is_symlink() and load_encoder(target).latent_dim == SMALL.latent_dim


def test_exported_encoder_matches_the_trained_one(trained: tuple[Path, Path]) -> None:
    checkpoint, path = trained
    model = MapAutoencoder(SMALL)
    model.load_state_dict(load_checkpoint(checkpoint)["model_state"])
    model.eval()
    frozen = load_encoder(path)
    x = maps_to_tensor(MAPS)
    with torch.no_grad():
        expected = model.encode(x)[0]
    assert torch.equal(frozen(x), expected)
    h = frozen.encode(MAPS)
    assert h.dtype == np.float32 and h.shape == (24, 16)
    assert np.array_equal(h, expected.numpy())
    # one map -> (1, latent); the batch size changes the kernels, so float rounding only
    np.testing.assert_allclose(frozen.encode(MAPS[3]), h[3:4], rtol=1e-5, atol=1e-6)
    assert frozen.latent_dim == 16 and frozen.map_size == 16 and frozen.model_config == SMALL
    assert frozen.data_summary == {"frames": 24}
    assert frozen.train_summary["step"] == 6
    assert frozen.train_summary["val_loss"] == load_checkpoint(checkpoint)["history"][-1][
        "val_loss"]


def test_file_is_a_plain_dict_with_encoder_weights_only(trained: tuple[Path, Path],
                                                        tmp_path: Path) -> None:
    checkpoint, path = trained
    data = torch.load(path, weights_only=True)
    assert set(data) == {"format", "version", "model_config", "state_dict", "data_summary",
                         "train_summary"}
    assert data["format"] == ENCODER_FORMAT and data["version"] == 1
    assert data["model_config"] == SMALL.to_dict()
    assert set(data["state_dict"]) == set(MapEncoder(SMALL).state_dict())
    other = export_encoder(checkpoint, tmp_path / "sub" / "other.pt", {"note": "override"})
    assert load_encoder(other).data_summary == {"note": "override"}
    assert not list(tmp_path.rglob("*.tmp"))


def test_frozen_encoder_stays_frozen(trained: tuple[Path, Path]) -> None:
    frozen = load_encoder(trained[1])
    assert not frozen.training
    assert all(not p.requires_grad for p in frozen.parameters())
    policy = torch.nn.Sequential(frozen, torch.nn.Linear(16, 2))
    policy.train()  # what SB3's set_training_mode(True) does
    assert policy[1].training and not frozen.training
    assert all(not m.training for m in frozen.modules())
    assert frozen.train(True) is frozen and not frozen.training
    out = policy(maps_to_tensor(MAPS[:2]))
    out.sum().backward()
    assert all(p.grad is None for p in frozen.parameters())


def test_bfloat16_precision_is_close_and_leaves_the_float32_weights(
        trained: tuple[Path, Path]) -> None:
    import pickle

    from wm_encoder.export import native_bfloat16, resolve_precision

    frozen = load_encoder(trained[1])
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    assert frozen.precision == "float32" and frozen.with_precision("float32") is frozen
    fast = frozen.with_precision("bfloat16")
    assert fast.precision == "bfloat16" and fast.encoder is frozen.encoder
    exact, approx = frozen.encode(MAPS), fast.encode(MAPS)
    assert approx.dtype == np.float32 and approx.shape == exact.shape
    assert not np.array_equal(approx, exact)  # it really computes in bfloat16
    np.testing.assert_allclose(approx, exact, atol=0.02 * np.abs(exact).max())
    assert all(torch.equal(before[k], v) and v.dtype == torch.float32
               for k, v in fast.state_dict().items())  # the copy is not in the state dict
    assert set(fast.state_dict()) == set(before)
    clone = pickle.loads(pickle.dumps(fast))  # pickled without its bfloat16 copy
    assert "_bfloat16_encoder" not in clone.__dict__
    np.testing.assert_array_equal(clone.encode(MAPS), approx)
    assert resolve_precision("auto") == ("bfloat16" if native_bfloat16() else "float32")
    with pytest.raises(ValueError, match=r"precision must be 'auto' or one of"):
        frozen.with_precision("float16")


def test_load_leaves_the_global_rng_alone(trained: tuple[Path, Path]) -> None:
    before = torch.get_rng_state()
    load_encoder(trained[1])
    assert torch.equal(before, torch.get_rng_state())


def test_encode_rejects_bad_maps(trained: tuple[Path, Path]) -> None:
    frozen = load_encoder(trained[1])
    for bad in (MAPS.astype(np.float64), MAPS[:, :8], MAPS[..., :2], MAPS[0, 0],
                np.zeros((2, 32, 32, 3), np.uint8), MAPS.tolist(), torch.from_numpy(MAPS)):
        with pytest.raises(ValueError, match=r"maps must be .*uint8.*\(B, 16, 16, 3\)"):
            frozen.encode(bad)
    default = FrozenEncoder(MapEncoder(ModelConfig()))
    with pytest.raises(ValueError) as error:
        default.encode(np.zeros((2, 64, 64, 3)))
    assert str(error.value) == ("maps must be uint8 of shape (B, 64, 64, 3) or (64, 64, 3), "
                                "got float64 (2, 64, 64, 3)")
    assert default.encode(np.zeros((64, 64, 3), np.uint8)).shape == (1, 64)


def _rewrite(source: Path, target: Path, **changes) -> Path:
    data = torch.load(source, weights_only=True)
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    torch.save(data, target)
    return target


def test_load_encoder_rejects_bad_files(trained: tuple[Path, Path], tmp_path: Path) -> None:
    good = trained[1]
    data = torch.load(good, weights_only=True)
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(1).bytes(4096))
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(4), tensor)
    config32 = dict(data["model_config"], latent_dim=32)
    wider = dict(data["model_config"], channels=[16, 16, 32, 64])
    weights = dict(data["state_dict"])
    weights.pop("fc2.bias")
    cases = {
        noise: "not a readable encoder file",
        tmp_path / "absent.pt": "not a readable encoder file",
        tensor: "not a wm_encoder encoder file .*found Tensor",
        _rewrite(good, tmp_path / "format.pt", format="mapf-wm-checkpoint"): "expected format",
        _rewrite(good, tmp_path / "noformat.pt", format=None): "expected format",
        _rewrite(good, tmp_path / "version.pt", version=2):
            "unsupported wm_encoder encoder file version",
        _rewrite(good, tmp_path / "noconfig.pt", model_config=None): "model_config",
        _rewrite(good, tmp_path / "badconfig.pt",
                 model_config=dict(config32, colour=True)): "model_config",
        _rewrite(good, tmp_path / "latent.pt", model_config=config32): r"fc2\.weight",
        _rewrite(good, tmp_path / "arch.pt", model_config=wider): r"convs\.0\.weight",
        _rewrite(good, tmp_path / "missing.pt", state_dict=weights): r"missing \['fc2\.bias'\]",
        _rewrite(good, tmp_path / "nan.pt", state_dict=dict(
            data["state_dict"], **{"fc1.bias": torch.full((64,), float("nan"))})): "non-finite",
    }
    for path, message in cases.items():
        with pytest.raises(ValueError, match=message) as error:
            load_encoder(path)
        assert str(path) in str(error.value)


def test_pickled_objects_are_never_unpickled(trained: tuple[Path, Path], tmp_path: Path) -> None:
    data = torch.load(trained[1], weights_only=True)
    path = tmp_path / "sneaky.pt"
    torch.save(dict(data, data_summary={"x": Sneaky()}), path)
    with pytest.raises(ValueError, match=r"sneaky\.pt"):
        load_encoder(path)
    with pytest.raises(ValueError, match=r"sneaky\.pt"):
        export_encoder(path, tmp_path / "out.pt")
    assert UNPICKLED == []
    torch.load(path, weights_only=False)  # control: an unsafe load does run the code
    assert UNPICKLED == ["unpickled"]
