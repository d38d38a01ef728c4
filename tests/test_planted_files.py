"""The symlink rule for every writer: planted lock files and planted output links are refused.

An output folder may come from elsewhere (git, a snapshot, a colleague) holding ``.lock ->
~/.bashrc`` or ``results.md -> <victim>``. Every command that writes a folder must refuse
both with one line naming the file, and leave the victim as it was (`mapf_common.files`,
`mapf_common.folder_lock`). A device, FIFO or symlink where the snapshot writes a model is
refused too.
"""

from __future__ import annotations

import json
import os
import stat
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest

from mapf_common.folder_lock import LOCK_NAME
from mapf_experiment import snapshot
from mapf_experiment.cli import eval_main, experiment_main
from sb3_ext import cli as train_cli
from wm_encoder.cli import main as wm_cli

COLLECT = ["--agent-counts", "2", "--episodes", "10", "--steps", "4", "--no-progress"]
TRAIN = ["--algo", "ippo", "--agents", "2", "--steps", "8", "--n-envs", "1", "--no-progress",
         "--checkpoint-every", "0"]
PRECIOUS = "alias ll='ls -l'\n"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny world-model dataset for ``wm-encoder train``."""
    root = tmp_path_factory.mktemp("planted") / "data"
    assert wm_cli(["collect", "--out", str(root), *COLLECT]) == 0
    return root


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A minimal experiment folder for the snapshot: budget.json and one finished run."""
    root = tmp_path_factory.mktemp("planted") / "experiment"
    run = root / "runs" / "ippo_n2_seed0"
    run.mkdir(parents=True)
    (root / "budget.json").write_text(json.dumps({"name": "smoke"}))
    (run / "config.json").write_text("{}")
    with zipfile.ZipFile(run / "model.zip", "w") as archive:
        archive.writestr("policy.pth", b"weights")
        archive.writestr("policy.optimizer.pth", b"optimizer")
        archive.writestr("data", "{}")
    return root


Writer = Callable[[Path, Path, Path], int]
WRITERS: dict[str, tuple[str, Writer]] = {
    "mapf-train": ("mapf-train", lambda out, data, exp: train_cli.main([*TRAIN, "--out",
                                                                       str(out)])),
    "mapf-eval": ("mapf-eval", lambda out, data, exp: eval_main(
        ["heuristic", "--agents", "2", "--episodes", "1", "--env-option", "max_cycles=5", "--quiet",
         "--out", str(out)])),
    "wm-encoder collect": ("wm-encoder", lambda out, data, exp: wm_cli(
        ["collect", "--out", str(out), *COLLECT])),
    "wm-encoder train": ("wm-encoder", lambda out, data, exp: wm_cli(
        ["train", "--data", str(data), "--out", str(out), "--steps", "2", "--no-progress"])),
    "mapf-experiment": ("mapf-experiment", lambda out, data, exp: experiment_main(
        ["--budget", "smoke", "--out", str(out), "--no-progress", "--cpus-per-task", "1"])),
    "snapshot": ("snapshot", lambda out, data, exp: snapshot.main([str(exp), str(out)])),
}
"""Every command that writes a folder: (its prog in the error line, how to run it on out)."""

PLANTED_OUTPUT = {
    "mapf-train": "tensorboard",
    "mapf-eval": "summary.md",
    "wm-encoder collect": "shard-00000-n002.npz",
    "wm-encoder train": "log.csv",
    "mapf-experiment": "logs",
    "snapshot": "runs",
}
"""For each writer, a path it writes in its folder, where a link leading out is planted."""


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "home" / ".bashrc"
    victim.parent.mkdir()
    victim.write_text(PRECIOUS)
    return victim


def _one_error_line(prog: str, err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    return lines[0].removeprefix(f"{prog}: error: ")


@pytest.mark.parametrize("dangling", [False, True], ids=["to a file", "dangling"])
@pytest.mark.parametrize("writer", list(WRITERS))
def test_every_writer_refuses_a_planted_lock_symlink(
        writer: str, dangling: bool, tmp_path: Path, data: Path, experiment: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    victim = _victim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    target = victim.with_name("created") if dangling else victim
    (out / LOCK_NAME).symlink_to(target)
    prog, run = WRITERS[writer]
    assert run(out, data, experiment) == 2
    assert _one_error_line(prog, capsys.readouterr().err) == (
        f"refusing to use {out / LOCK_NAME} as the lock file: it is a symlink to {target}, "
        "not a regular file of ours; remove it and run again")
    assert victim.read_text() == PRECIOUS and not victim.with_name("created").exists()
    assert (out / LOCK_NAME).is_symlink() and sorted(os.listdir(out)) == [LOCK_NAME]


@pytest.mark.parametrize("writer", list(WRITERS))
def test_every_writer_refuses_a_planted_output_symlink_leading_out(
        writer: str, tmp_path: Path, data: Path, experiment: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    victim = _victim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    link = out / PLANTED_OUTPUT[writer]
    is_folder = "." not in link.name
    link.symlink_to(victim.parent if is_folder else victim)
    prog, run = WRITERS[writer]
    assert run(out, data, experiment) == 2
    message = _one_error_line(prog, capsys.readouterr().err)
    assert f"{link} is a symlink to {victim.parent if is_folder else victim}, outside the " \
           f"output folder {out}" in message, message
    assert victim.read_text() == PRECIOUS and os.listdir(victim.parent) == [".bashrc"]
    assert link.is_symlink() and not (out / LOCK_NAME).exists()


@pytest.mark.parametrize("kind", ["fifo", "device", "symlink"])
def test_snapshot_never_replaces_what_is_at_a_models_path(
        kind: str, tmp_path: Path, experiment: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "copy"
    model = copy / "runs" / "ippo_n2_seed0" / "model.zip"
    model.parent.mkdir(parents=True)
    victim = _victim(tmp_path)
    if kind == "fifo":
        os.mkfifo(model)
    elif kind == "device":
        try:
            os.mknod(model, 0o600 | stat.S_IFCHR, os.makedev(1, 3))  # /dev/null's numbers
        except PermissionError:
            pytest.skip("creating a device needs root")
    else:
        model.symlink_to(victim)
    before = os.lstat(model)
    assert snapshot.main([str(experiment), str(copy)]) == 2
    message = _one_error_line("snapshot", capsys.readouterr().err)
    expected = {"fifo": "it is a FIFO (named pipe), not a regular file",
                "device": "it is a character device, not a regular file",
                "symlink": f"{model} is a symlink to {victim}, outside the output folder"}
    assert expected[kind] in message, message
    after = os.lstat(model)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    assert victim.read_text() == PRECIOUS


def test_snapshot_onto_a_regular_file_is_one_line(tmp_path: Path, experiment: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "afile"
    target.write_text("x")
    assert snapshot.main([str(experiment), str(target)]) == 2
    assert _one_error_line("snapshot", capsys.readouterr().err) == (
        f"cannot use {target} as a folder: it is a regular file")
    assert target.read_text() == "x"


@pytest.mark.parametrize("writer", list(WRITERS))
def test_every_writer_refuses_an_empty_out(writer: str, tmp_path: Path, data: Path,
                                           experiment: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``--out ''`` used to mean the current folder (issue 22, item 10)."""
    here = tmp_path / "cwd"
    here.mkdir()
    monkeypatch.chdir(here)
    prog, run = WRITERS[writer]
    try:
        status = run("", data, experiment)  # type: ignore[arg-type]
    except SystemExit as exit_info:  # argparse's own error exit (mapf-train, wm-encoder)
        status = exit_info.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"{prog}") and "''" in err and "current folder" in err, err
    assert os.listdir(here) == []


def test_snapshot_without_torch_is_one_line(tmp_path: Path, experiment: Path) -> None:
    """It used to end with an import traceback (issue 22, item 11)."""
    from tests.commands import NO_TORCH, run_command

    copy = tmp_path / "copy"
    result = run_command("mapf_experiment.snapshot:main", [experiment, copy], missing=NO_TORCH)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.startswith(
        "snapshot: error: No module named 'torch': this command needs the \"world-model\" and "
        "\"rl\" extras"), result.stderr
    assert not copy.exists()
