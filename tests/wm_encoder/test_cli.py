"""The ``wm-encoder`` command's contract.

``verify``, unusable outputs refused before any work, one error line instead of a traceback,
the writer lock, a missing extra named.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from mapf_common import files
from tests.commands import NO_TORCH, hold_lock, release, run_command
from wm_encoder.cli import main as cli
from wm_encoder.shards import read_manifest

COLLECT = ["--agent-counts", "2", "3", "--episodes", "10", "--steps", "4", "--no-progress"]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cli") / "data"
    assert cli(["collect", "--out", str(root), *COLLECT]) == 0
    return root


@pytest.fixture
def no_replace_outside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A broken check must fail the test, never rename a file over /dev/full (CI is root)."""
    real = os.replace

    def guarded(source: str, destination: str) -> None:
        assert Path(os.path.realpath(destination)).is_relative_to(tmp_path.resolve()), \
            destination
        real(source, destination)

    monkeypatch.setattr(files.os, "replace", guarded)


def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("wm-encoder: error: "), err
    assert "Traceback" not in err
    return err.removeprefix("wm-encoder: error: ").rstrip("\n")


def test_verify_finds_corrupted_and_missing_shards_and_collect_repairs_them(
        data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "data"
    copy.mkdir()
    for path in data.iterdir():
        (copy / path.name).write_bytes(path.read_bytes())
    capsys.readouterr()
    assert cli(["verify", "--data", str(copy)]) == 0
    shards = read_manifest(copy)["shards"]
    maps = sum(s["n_frames"] for s in shards)
    assert capsys.readouterr().out == (f"{copy}: 6 shards, {maps} maps, every size and sha256 "
                                       "matches manifest.json; the collection is complete\n")

    first, second = copy / shards[1]["file"], copy / shards[4]["file"]
    corrupted = bytearray(first.read_bytes())
    corrupted[100] ^= 0x01  # one bit, same size
    first.write_bytes(bytes(corrupted))
    second.unlink()
    assert cli(["verify", "--data", str(copy)]) == 2
    message = _one_error_line(capsys.readouterr().err)
    assert message.startswith(f"{copy}: 2 of 6 shards do not match manifest.json: "
                              f"{first.name} (checksum mismatch (sha256 ")
    assert f"; {second.name} (missing); rerun the wm-encoder collect command" in message

    assert cli(["collect", "--out", str(copy), *COLLECT]) == 0
    log = capsys.readouterr().err.splitlines()
    assert [line.split(": ", 1)[0] for line in log] == ["wm-encoder", "wm-encoder"]
    assert "checksum mismatch" in log[0] and "is missing" in log[1]
    assert all(line.endswith("collecting it again") for line in log)
    assert first.read_bytes() == (data / first.name).read_bytes()
    assert cli(["verify", "--data", str(copy)]) == 0


def test_verify_of_a_folder_without_a_manifest(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["verify", "--data", str(tmp_path)]) == 2
    assert "is not a map collection" in _one_error_line(capsys.readouterr().err)


def _unusable(kind: str, tmp_path: Path) -> Path:
    if kind == "fifo":
        os.mkfifo(tmp_path / "encoder.pt")
        return tmp_path / "encoder.pt"
    if kind == "folder":
        (tmp_path / "encoder.pt").mkdir()
        return tmp_path / "encoder.pt"
    if kind == "symlink to /dev/null":
        (tmp_path / "encoder.pt").symlink_to("/dev/null")
        return tmp_path / "encoder.pt"
    return Path("/dev/full")


@pytest.mark.parametrize("kind", ["fifo", "folder", "symlink to /dev/null", "/dev/full"])
def test_export_refuses_an_unusable_out_before_reading_the_checkpoint(
        kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        no_replace_outside: None) -> None:
    if kind.endswith(("/dev/null", "/dev/full")) and not os.path.exists(kind.split()[-1]):
        pytest.skip(f"no {kind.split()[-1]} here")
    out = _unusable(kind, tmp_path)
    before = os.lstat(out).st_mode
    missing = tmp_path / "no-such-checkpoint.pt"  # reading it first would fail differently
    assert cli(["export", "--checkpoint", str(missing), "--out", str(out)]) == 2
    message = _one_error_line(capsys.readouterr().err)
    assert message.startswith(f"refusing to replace {out}")
    assert message.endswith("not a regular file")
    assert os.lstat(out).st_mode == before
    if kind in ("symlink to /dev/null", "/dev/full"):
        assert stat.S_ISCHR(os.stat(out).st_mode)


def test_export_of_a_missing_checkpoint_is_one_line(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "runs" / "checkpoint.pt"
    assert cli(["export", "--checkpoint", str(missing), "--out", str(tmp_path / "e.pt")]) == 2
    assert _one_error_line(capsys.readouterr().err).startswith(
        f"{missing}: not a readable checkpoint file")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_train_out_under_a_file_is_refused_before_training(
        data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "run"
    assert cli(["train", "--data", str(data), "--out", str(out), "--steps", "2"]) == 2
    assert _one_error_line(capsys.readouterr().err) == (
        f"cannot create folder {out}: {tmp_path / 'afile'} is a regular file, not a folder")


def test_a_second_writer_is_refused_with_the_holders_pid(
        data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run, dataset = tmp_path / "run", tmp_path / "data"
    holders = [hold_lock(run), hold_lock(dataset)]
    try:
        assert cli(["train", "--data", str(data), "--out", str(run), "--steps", "2",
                    "--no-progress"]) == 2
        assert _one_error_line(capsys.readouterr().err) == (
            f"{run} is in use by another writer (pid {holders[0].pid}); wait for it to "
            "finish or choose another output folder")
        assert cli(["collect", "--out", str(dataset), *COLLECT]) == 2
        assert f"(pid {holders[1].pid})" in _one_error_line(capsys.readouterr().err)
        assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing written
    finally:
        for holder in holders:
            release(holder)


def test_without_the_world_model_extra(data: Path, tmp_path: Path) -> None:
    help_run = run_command("wm_encoder.cli:main", ["train", "--help"], missing=NO_TORCH)
    assert help_run.returncode == 0 and "--no-skip" in help_run.stdout
    for args, module in ((["train", "--data", data, "--out", tmp_path / "run"], "torch"),
                         (["collect", "--out", tmp_path / "data", *COLLECT], "tqdm"),
                         (["verify", "--data", data], None)):
        result = run_command("wm_encoder.cli:main", args, missing=NO_TORCH)
        if module is None:  # verify needs neither torch nor tqdm
            assert result.returncode == 0, result.stderr
            continue
        assert result.returncode == 2, result.stderr
        assert result.stderr == (
            f"wm-encoder: error: No module named {module!r}: this command needs the "
            '"world-model" extra: pip install "mapf-env[world-model]" (install the CPU build '
            "of torch first: pip install torch --index-url "
            "https://download.pytorch.org/whl/cpu)\n")
    assert not (tmp_path / "run").exists() and not (tmp_path / "data").exists()


def test_collect_scenarios_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "families"
    assert cli(["collect", "--out", str(root), "--agent-counts", "2", "--episodes", "1",
                "--steps", "1", "--scenarios", "rooms", "bottleneck", "--no-progress"]) == 0
    manifest = read_manifest(root)
    assert manifest["config"]["scenarios"] == ["rooms", "bottleneck"]
    assert [s["scenario"] for s in manifest["shards"]] == ["rooms", "bottleneck"]
    capsys.readouterr()
    assert cli(["collect", "--out", str(tmp_path / "bad"), *COLLECT,
                "--scenarios", "mazes"]) == 2
    assert "scenarios must be" in _one_error_line(capsys.readouterr().err)
