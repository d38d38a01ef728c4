"""Learning curves from diagnostics.csv (mapf_experiment.training_curves)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapf_experiment.training_curves import Curve, plot_training_curves, read_curve, smooth
from sb3_ext.diagnostics_file import write_diagnostics


def test_read_curve_skips_rollouts_without_the_metric(tmp_path: Path) -> None:
    path = write_diagnostics(tmp_path / "d.csv", [
        {"timesteps": 64.0, "train/value_loss": 1.0},
        {"timesteps": 128.0, "mapf/agent_success": 0.5, "train/value_loss": 0.5}])
    assert read_curve(path, "mapf/agent_success") == ([128.0], [0.5])
    assert read_curve(path, "train/value_loss") == ([64.0, 128.0], [1.0, 0.5])


def test_smooth_is_a_trailing_mean() -> None:
    assert smooth([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]
    with pytest.raises(ValueError, match="window must be >= 1"):
        smooth([1.0], 0)


def test_a_metric_no_row_has_is_an_error(tmp_path: Path) -> None:
    path = write_diagnostics(tmp_path / "d.csv", [{"timesteps": 64.0, "diag/log_std": 0.0}])
    with pytest.raises(ValueError, match="has no values of 'mapf/agent_success'"):
        plot_training_curves([Curve("N=4", path)], ["mapf/agent_success"], tmp_path / "a.png",
                             title="t")
    png = plot_training_curves([Curve("N=4", path, dashed=True)], ["diag/log_std"],
                               tmp_path / "b.png", title="t")
    assert png.read_bytes().startswith(b"\x89PNG")
