"""End to end on maps from the real environment: collect → train → export → encode → probe."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import mapf_env
from wm_encoder.cli import main as cli
from wm_encoder.dataset import MapDataset
from wm_encoder.export import load_encoder


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("pipeline")
    data = root / "data"
    assert cli(["collect", "--preset", "small", "--out", str(data), "--agent-counts", "4",
                "24", "--episodes", "10", "--steps", "16", "--no-progress"]) == 0
    runs = {"data": data}
    for label, extra in (("skip", []), ("no-skip", ["--no-skip"])):
        runs[label] = root / label
        assert cli(["train", "--data", str(data), "--out", str(runs[label]), "--steps", "120",
                    "--batch-size", "16", "--eval-every", "40", "--checkpoint-every", "60",
                    "--learning-rate", "0.002", "--no-progress", *extra]) == 0
    return runs


@pytest.mark.parametrize("label", ["skip", "no-skip"])
def test_training_on_real_maps_lowers_validation_loss(runs: dict[str, Path], label: str) -> None:
    with open(runs[label] / "log.csv") as stream:
        rows = list(csv.DictReader(stream))
    val = [float(row["val_loss"]) for row in rows]
    assert rows[0]["step"] == "0" and len(val) >= 4
    assert val[-1] < 0.2 * val[0], val  # from the untrained model's ~0.25
    # and below predicting an all-black map: it has learned part of the scene
    _, subset = MapDataset(runs["data"]).split(0.1, 0)
    maps = np.concatenate([chunk["maps"] for chunk in subset.iterate(64)]) / 255.0
    assert val[-1] < float((maps**2).mean()), val


def test_exported_encoder_encodes_env_maps(runs: dict[str, Path], tmp_path: Path) -> None:
    path = tmp_path / "encoder.pt"
    assert cli(["export", "--checkpoint", str(runs["skip"] / "checkpoint.pt"),
                "--out", str(path)]) == 0
    encoder = load_encoder(path)
    env = mapf_env.parallel_env(n_agents=30)
    env.reset(seed=123)
    maps = np.stack([env.state() for _ in range(3)])
    h = encoder.encode(maps)
    assert h.shape == (3, encoder.latent_dim) and h.dtype == np.float32
    assert np.isfinite(h).all()


def test_probe_report_for_skip_and_no_skip(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert cli(["probe", "--data", str(runs["data"]), "--model",
                f"skip={runs['skip'] / 'checkpoint.pt'}", "--model",
                f"no-skip={runs['no-skip'] / 'checkpoint.pt'}", "--out", str(out),
                "--decoder-steps", "30", "--max-train-frames", "200",
                "--max-val-frames", "100"]) == 0
    report = json.loads((out / "latent_report.json").read_text())
    models = report["models"]
    assert set(models) == {"skip", "no-skip", "random encoder (reference)"}
    skip, no_skip = models["skip"], models["no-skip"]
    for entry in (skip, no_skip):
        assert set(entry["probe_r2"]) == {"n_agents", "occupancy", "mean_goal_distance"}
        assert entry["recon_mse"] > 0 and entry["h_decoder_mse"] > 0
    # without skips, zeroing the (absent) skips changes nothing; with skips it must matter
    assert no_skip["h_only_mse"] == pytest.approx(no_skip["recon_mse"], rel=1e-6)
    assert skip["h_only_mse"] > skip["recon_mse"]
    # the two agent counts (4 and 24) are linearly separable from h of a trained encoder
    assert skip["probe_r2"]["n_agents"] > 0.5
    for entry in models.values():  # the spatial probe of enc3, for every model
        assert set(entry["spatial_r2"]) == {"local_robots", "local_obstacles"}
        assert entry["spatial_dim"] == 128
        assert "probe_r2_by_scenario" not in entry  # one family: no per-family table
    # local robot occupancy around a point is linearly readable from enc3 of a trained
    # encoder (its cells see 15 px around them), better than from a random encoder's
    random = models["random encoder (reference)"]["spatial_r2"]["local_robots"]
    assert skip["spatial_r2"]["local_robots"] > max(0.3, random)
    assert "| skip | yes |" in (out / "latent_report.md").read_text()
    assert "spatial R² local robots" in (out / "latent_report.md").read_text()


def test_probe_of_a_families_collection_reports_each_family(runs: dict[str, Path],
                                                            tmp_path: Path) -> None:
    from wm_encoder.probe import probe_report, report_markdown

    data = tmp_path / "families"
    assert cli(["collect", "--out", str(data), "--agent-counts", "4", "--episodes", "20",
                "--steps", "2", "--scenarios", "open", "rooms", "--no-progress"]) == 0
    report = probe_report(data, {"skip": runs["skip"] / "checkpoint.pt"},
                          max_train_frames=60, max_val_frames=40, decoder_steps=2)
    for entry in report["models"].values():
        assert set(entry["probe_r2_by_scenario"]) == {"open", "rooms"}
        assert set(entry["spatial_r2_by_scenario"]["rooms"]) == {"local_robots",
                                                                 "local_obstacles"}
    assert "| skip | rooms |" in report_markdown(report)
