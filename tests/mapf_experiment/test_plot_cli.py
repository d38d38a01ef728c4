"""The ``mapf-plot`` command: eval folders and training runs to PNGs, bad input in one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapf_experiment.cli import eval_main
from mapf_experiment.plot_cli import main
from sb3_ext.config import PPOConfig
from sb3_ext.training import train

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def eval_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``mapf-eval heuristic --agents 4 8 --episodes 2 --out DIR``."""
    out = tmp_path_factory.mktemp("eval") / "heuristic"
    assert eval_main(["heuristic", "--agents", "4", "8", "--episodes", "2", "--quiet",
                      "--env-option", "max_cycles=40", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny IPPO run whose short episodes end within each rollout (mapf/ values logged)."""
    out = tmp_path_factory.mktemp("runs") / "tiny"
    train(PPOConfig(n_agents=2, n_envs=2, n_steps=16, total_steps=128, checkpoint_every=0,
                    env_options={"max_cycles": 8}), out, progress_bar=False)
    return out


def _png(path: Path) -> None:
    from matplotlib.image import imread

    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 1000
    assert imread(path).shape[0] > 100


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mapf-plot: error: "), err
    return err.removeprefix("mapf-plot: error: ").rstrip("\n")


def test_eval_plots_every_folder(eval_folder: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "success.png"
    assert main(["eval", str(eval_folder), "--out", str(out)]) == 0
    _png(out)
    assert capsys.readouterr().out.strip() == str(out)
    # the same controller in two folders: one line each, labelled with the folder
    again = tmp_path / "other" / "heuristic2"
    again.mkdir(parents=True)
    (again / "summary.json").write_bytes((eval_folder / "summary.json").read_bytes())
    out = tmp_path / "collisions.png"
    assert main(["eval", str(eval_folder), str(again), "--metric", "collisions_per_agent",
                 "--out", str(out)]) == 0
    _png(out)


def test_curves_plot_runs(run_folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "curves.png"
    assert main(["curves", str(run_folder), "--out", str(out)]) == 0
    _png(out)
    out = tmp_path / "more.png"
    assert main(["curves", str(run_folder), str(run_folder), "--metric", "return_per_agent",
                 "diag/log_std", "--window", "1", "--out", str(out)]) == 0
    _png(out)


@pytest.mark.parametrize("what", ["eval", "curves"])
def test_bad_input_is_one_line_and_writes_nothing(
        what: str, eval_folder: Path, run_folder: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    good = eval_folder if what == "eval" else run_folder
    other = run_folder if what == "eval" else eval_folder
    out = tmp_path / "fig.png"
    made_by = "mapf-eval --out" if what == "eval" else "mapf-train --out"
    name = "summary.json" if what == "eval" else "diagnostics.csv"
    cases = [
        ([str(tmp_path / "missing")], f"{tmp_path / 'missing'}: no such folder"),
        ([str(good), str(other)], f"{other} has no {name} (made by {made_by})"),
        ([str(good), "--metric", "bogus"], "unknown metric 'bogus'; the "),
    ]
    for argv, message in cases:
        assert main([what, *argv, "--out", str(out)]) == 2
        assert message in _error(capsys)
        assert not out.exists()
    assert main([what, str(good), "--metric", "bogus", "--out", str(out)]) == 2
    allowed = _error(capsys).split(": ", 1)[1]
    assert ("agent_success_collision_free" if what == "eval" else "mapf/agent_success") in allowed
    missing = tmp_path / "nowhere" / "fig.png"
    assert main([what, str(good), "--out", str(missing)]) == 2
    assert _error(capsys) == f"--out {missing}: the folder {missing.parent} does not exist"
    assert list(tmp_path.iterdir()) == []
