"""Training: the loss falls, every output file is written, resuming is bit-exact on CPU."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from matplotlib.image import imread

from wm_encoder.checkpoints import load_checkpoint
from wm_encoder.config import ModelConfig, TrainConfig
from wm_encoder.sources import ArrayMapSource
from wm_encoder.training import LOG_COLUMNS, train

SMALL = ModelConfig(map_size=16, channels=(8, 16, 32, 64), hidden_dim=64, latent_dim=16)


def disc_maps(n: int, size: int = 16, seed: int = 0) -> np.ndarray:
    """(n, size, size, 3) uint8 maps, black with 3 bright discs on random channels."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:size, 0:size] + 0.5
    maps = np.zeros((n, size, size, 3), np.uint8)
    for m in maps:
        for _ in range(3):
            r, c = rng.uniform(0, size, 2)
            inside = (rows - r) ** 2 + (cols - c) ** 2 <= rng.uniform(2.5, 5.0) ** 2
            m[inside, rng.integers(3)] = 255
    return maps


TRAIN = ArrayMapSource(disc_maps(128, seed=0))
VAL = ArrayMapSource(disc_maps(32, seed=1))


class CrashingSource(ArrayMapSource):
    """Raises at one step, as a killed process would stop there."""

    def __init__(self, maps: np.ndarray, crash_at: int) -> None:
        super().__init__(maps)
        self.crash_at = crash_at

    def batch(self, step: int, batch_size: int, seed: int) -> np.ndarray:
        if step == self.crash_at:
            raise KeyboardInterrupt
        return super().batch(step, batch_size, seed)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Bit-exactness needs a fixed thread count; one thread is also fastest for tiny models."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _config(**changes) -> TrainConfig:
    options = dict(steps=20, batch_size=8, eval_every=4, eval_batches=2, checkpoint_every=5,
                   figure_steps=(4, 1000), device="cpu")
    options.update(changes)
    return TrainConfig(**options)


def _rows(out_dir: Path) -> list[dict[str, float]]:
    with open(out_dir / "log.csv", newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _parameters(out_dir: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(out_dir / "checkpoint.pt")["model_state"]


@pytest.mark.parametrize("skips", [True, False])
def test_loss_decreases_with_and_without_skips(tmp_path: Path, skips: bool) -> None:
    model = ModelConfig(**dict(SMALL.to_dict(), skip_connections=skips))
    options = dict(batch_size=16, eval_every=10, figure_steps=(), learning_rate=3e-3)
    start = train(model, _config(steps=1, **options), TRAIN, VAL, tmp_path / "start",
                  progress=False)
    end = train(model, _config(steps=150, **options), TRAIN, VAL, tmp_path / "end",
                progress=False)
    assert end["step"] == 150
    assert end["val_loss"] < 0.6 * start["val_loss"]
    rows = _rows(tmp_path / "end")
    assert rows[-1]["train_loss"] < 0.6 * rows[0]["train_loss"]
    if skips:  # far below predicting the all-black map: the discs are reconstructed
        zero_mse = float(np.mean((np.stack([VAL.batch(i, 16, 10_000) for i in range(2)])
                                  / 255.0) ** 2))
        assert end["val_loss"] < 0.3 * zero_mse


def test_writes_log_tensorboard_figures_and_checkpoints(tmp_path: Path) -> None:
    metrics = train(SMALL, _config(steps=12), TRAIN, VAL, tmp_path, progress=False,
                    data_summary={"frames": len(TRAIN), "agent_counts": (2, 4)})
    rows = _rows(tmp_path)
    assert list(rows[0]) == list(LOG_COLUMNS)
    assert [row["step"] for row in rows] == [0, 4, 8, 12]  # step 0: the untrained model
    assert all(row["images_per_s"] > 0 and row["val_loss"] > 0 for row in rows[1:])
    assert rows[-1]["val_loss"] < rows[0]["val_loss"]
    assert [row["seconds"] for row in rows] == sorted(row["seconds"] for row in rows)
    assert metrics["step"] == 12 and metrics["val_loss"] == rows[-1]["val_loss"]
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    figures = tmp_path / "figures"
    names = sorted(p.name for p in figures.iterdir())
    assert names == ["loss_curves.png", "reconstructions_step_0000004.png",
                     "reconstructions_step_0000012.png"]
    for name in names:
        image = imread(figures / name)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "step_0000005.pt", "step_0000010.pt", "step_0000012.pt"]
    latest = load_checkpoint(tmp_path / "checkpoint.pt")
    assert latest["step"] == 12 and latest["model_config"] == SMALL.to_dict()
    assert latest["train_config"] == _config(steps=12).to_dict()
    assert latest["data_summary"] == {"frames": 128, "agent_counts": [2, 4]}
    assert [row["step"] for row in latest["history"]] == [0, 4, 8, 12]
    assert isinstance(latest["rng_state"]["torch"], torch.Tensor)
    assert set(latest["optimizer_state"]) == {"state", "param_groups"}
    assert load_checkpoint(tmp_path / "checkpoints" / "step_0000010.pt")["step"] == 10
    assert not list(tmp_path.rglob("*.tmp"))


def test_resume_after_crash_is_bit_exact(tmp_path: Path) -> None:
    straight = tmp_path / "straight"
    train(SMALL, _config(), TRAIN, VAL, straight, progress=False)
    crashed = tmp_path / "crashed"
    with pytest.raises(KeyboardInterrupt):  # stops in step 14, the last checkpoint is step 10
        train(SMALL, _config(), CrashingSource(TRAIN.maps, crash_at=13), VAL, crashed,
              progress=False)
    assert load_checkpoint(crashed / "checkpoint.pt")["step"] == 10
    assert [row["step"] for row in _rows(crashed)] == [0, 4, 8, 12]  # row 12 will be redone
    train(SMALL, _config(), TRAIN, VAL, crashed, progress=False)
    a, b = _parameters(straight), _parameters(crashed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    keep = ("step", "train_loss", "val_loss")
    assert [[r[k] for k in keep] for r in _rows(straight)] == \
        [[r[k] for k in keep] for r in _rows(crashed)]
    state_a = load_checkpoint(straight / "checkpoint.pt")["optimizer_state"]["state"]
    state_b = load_checkpoint(crashed / "checkpoint.pt")["optimizer_state"]["state"]
    assert all(torch.equal(state_a[i][k], state_b[i][k]) for i in state_a for k in state_a[i])


def test_k_steps_then_resume_to_2k_equals_2k_straight(tmp_path: Path) -> None:
    train(SMALL, _config(steps=20), TRAIN, VAL, tmp_path / "straight", progress=False)
    train(SMALL, _config(steps=10), TRAIN, VAL, tmp_path / "split", progress=False)
    train(SMALL, _config(steps=20), TRAIN, VAL, tmp_path / "split", progress=False)
    a, b = _parameters(tmp_path / "straight"), _parameters(tmp_path / "split")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_checkpoints_record_the_code_of_every_segment(tmp_path: Path) -> None:
    from mapf_common.provenance import provenance
    from wm_encoder.export import export_encoder, load_encoder

    train(SMALL, _config(steps=10), TRAIN, VAL, tmp_path, progress=False)
    train(SMALL, _config(steps=20), TRAIN, VAL, tmp_path, progress=False)
    here = provenance()
    expected = [{"from_step": 0, **here}, {"from_step": 10, **here}]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["provenance"] == expected
    assert load_checkpoint(tmp_path / "checkpoints" / "step_0000010.pt")["provenance"] == \
        expected[:1]
    encoder = export_encoder(tmp_path / "checkpoint.pt", tmp_path / "encoder.pt")
    # the export merges consecutive segments of the same code (an interrupted training
    # exports the uninterrupted one's bytes), so one code is one segment there
    assert load_encoder(encoder).train_summary["provenance"] == expected[:1]


def test_finished_run_resumed_does_nothing(tmp_path: Path) -> None:
    first = train(SMALL, _config(steps=5), TRAIN, VAL, tmp_path, progress=False)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    again = train(SMALL, _config(steps=5), TRAIN, VAL, tmp_path, progress=False)
    assert again == first
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()} == before


def test_resume_with_another_model_config_raises(tmp_path: Path) -> None:
    train(SMALL, _config(steps=5), TRAIN, VAL, tmp_path, progress=False)
    other = ModelConfig(**dict(SMALL.to_dict(), latent_dim=8, skip_connections=False))
    with pytest.raises(ValueError, match=r"checkpoint\.pt.*\['latent_dim', 'skip_connections'\]"):
        train(other, _config(steps=10), TRAIN, VAL, tmp_path, progress=False)
    fresh = train(other, _config(steps=2), TRAIN, VAL, tmp_path, resume=False, progress=False)
    assert fresh["step"] == 2


def test_load_checkpoint_rejects_other_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.pt"):
        load_checkpoint(junk)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor)
    with pytest.raises(ValueError, match=r"tensor\.pt.*not a wm_encoder checkpoint"):
        load_checkpoint(tensor)
    with pytest.raises(ValueError, match=r"missing\.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_data_summary_must_be_plain_data(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="plain data"):
        train(SMALL, _config(steps=1), TRAIN, VAL, tmp_path, progress=False,
              data_summary={"path": Path("/x")})


def test_a_resume_removes_the_temporary_files_of_a_killed_run(tmp_path: Path) -> None:
    """A kill during a checkpoint write leaves ``.checkpoint.pt.<pid>.<hex>.tmp`` (item 7)."""
    train(SMALL, _config(steps=10), TRAIN, VAL, tmp_path, progress=False)
    stale = [tmp_path / ".checkpoint.pt.4242.0123abcd.tmp",
             tmp_path / "checkpoints" / ".step_0000015.pt.4242.89abcdef.tmp",
             tmp_path / "figures" / ".loss_curves.png.4242.00ff00ff.tmp"]
    for path in stale:
        path.write_bytes(b"half a checkpoint")
    kept = [tmp_path / "notes.tmp", tmp_path / "nested" / ".x.pt.1.0123abcd.tmp"]
    kept[0].write_text("not ours")
    kept[1].parent.mkdir()
    (kept[1].parent / ".lock").write_text("1\n")  # another writer's folder: left alone
    kept[1].write_text("another writer's")
    train(SMALL, _config(steps=20), TRAIN, VAL, tmp_path, progress=False)
    assert not any(path.exists() for path in stale)
    assert all(path.exists() for path in kept)
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 20


@pytest.mark.parametrize("content", ["random bytes", "a pickle"])
def test_unreadable_files_never_get_torchs_advice_to_load_unsafely(
        tmp_path: Path, content: str) -> None:
    """The advice weights_only=False would run the file's code: never given (item 10)."""
    import os
    import pickle

    from sb3_ext.model_files import read_torch_entry
    from wm_encoder.export import load_encoder

    path = tmp_path / "file.pt"
    path.write_bytes(os.urandom(2000) if content == "random bytes"
                     else pickle.dumps({"payload": os.system}))
    archive = tmp_path / "model.zip"
    import zipfile

    with zipfile.ZipFile(archive, "w") as zipped:
        zipped.write(path, "policy.pth")
    for load in (lambda: load_checkpoint(path), lambda: load_encoder(path),
                 lambda: read_torch_entry(archive, "policy.pth")):
        with pytest.raises(ValueError) as error:
            load()
        message = str(error.value)
        assert "weights_only" not in message and "will likely succeed" not in message, message
        assert "\n" not in message and ("not plain tensor data" in message
                                        or "Error" in message), message


def test_an_interrupted_training_exports_the_uninterrupted_encoder_byte_for_byte(
        tmp_path: Path) -> None:
    """The encoder's sha256 is recorded by every policy trained on it (issue 22, item 4)."""
    from wm_encoder.export import export_encoder

    straight, crashed = tmp_path / "straight", tmp_path / "crashed"
    train(SMALL, _config(), TRAIN, VAL, straight, progress=False)
    with pytest.raises(KeyboardInterrupt):
        train(SMALL, _config(), CrashingSource(TRAIN.maps, crash_at=13), VAL, crashed,
              progress=False)
    train(SMALL, _config(), TRAIN, VAL, crashed, progress=False)
    assert len(load_checkpoint(crashed / "checkpoint.pt")["provenance"]) == 2  # two segments
    a = export_encoder(straight / "checkpoint.pt", tmp_path / "a.pt").read_bytes()
    b = export_encoder(crashed / "checkpoint.pt", tmp_path / "b.pt").read_bytes()
    assert a == b


def test_code_segments_keep_every_change_of_code() -> None:
    from wm_encoder.export import code_segments

    a = {"version": "0.1.0", "commit": "a" * 40, "dirty": False}
    b = {**a, "commit": "b" * 40}
    segments = [{"from_step": 0, **a}, {"from_step": 10, **a}, {"from_step": 20, **b},
                {"from_step": 30, **a}]
    assert code_segments(segments) == [segments[0], segments[2], segments[3]]
    assert code_segments(None) is None  # a checkpoint from before provenance records
