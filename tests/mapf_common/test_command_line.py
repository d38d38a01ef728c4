"""The shared command-line contract.

One ``prog: error:`` line and exit 2 for expected failures, tracebacks for bugs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from mapf_common.command_line import (
    TRACEBACK_VARIABLE,
    Extra,
    UserFacingError,
    command,
    missing_extra_message,
)
from mapf_common.folder_lock import FolderInUseError
from mapf_env.video import VIDEO
from mapf_experiment.cli import DISTRIBUTED
from sb3_ext.cli import RL
from wm_encoder.cli import WORLD_MODEL


def run(error: BaseException | None, capsys: pytest.CaptureFixture[str],
        extras: tuple[Extra, ...] = (WORLD_MODEL, RL)) -> tuple[int, str]:
    @command("prog", extras=extras, optional=(DISTRIBUTED,))
    def main(argv: list[str] | None = None) -> int | None:
        if error is not None:
            raise error
        return None

    status = main([])
    captured = capsys.readouterr()
    assert captured.out == ""
    return status, captured.err


def _open_missing(tmp_path: Path) -> OSError:
    try:
        (tmp_path / "missing.pt").read_bytes()
    except OSError as error:
        return error
    raise AssertionError("unreachable")


CASES: dict[str, tuple[Callable[[Path], BaseException], str]] = {
    "value": (lambda _: ValueError("n_agents must be >= 1,\n  got 0"),
              "prog: error: n_agents must be >= 1, got 0\n"),
    "missing file": (_open_missing, "prog: error: {tmp}/missing.pt: No such file or directory\n"),
    "permission": (lambda _: PermissionError("cannot write folder x: / is not writable"),
                   "prog: error: cannot write folder x: / is not writable\n"),
    "user-facing": (lambda _: UserFacingError("task 'train ippo' failed on 3 attempts;\n see "
                                              "logs/train_ippo.log"),
                    "prog: error: task 'train ippo' failed on 3 attempts; see "
                    "logs/train_ippo.log\n"),
    "busy": (lambda tmp: FolderInUseError(tmp, 1234),
             "prog: error: {tmp} is in use by another writer (pid 1234); wait for it to finish "
             "or choose another output folder\n"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_expected_failures_print_one_line_and_exit_2(case: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    make, expected = CASES[case]
    assert run(make(tmp_path), capsys) == (2, expected.format(tmp=tmp_path))


def test_missing_extra_names_the_extras_and_the_pip_command(
        capsys: pytest.CaptureFixture[str]) -> None:
    status, err = run(ModuleNotFoundError("No module named 'torch'", name="torch"), capsys)
    assert status == 2
    assert err == ('prog: error: No module named \'torch\': this command needs the "world-model" '
                   'and "rl" extras: pip install "mapf-env[world-model,rl]" (install the CPU '
                   "build of torch first: pip install torch --index-url "
                   "https://download.pytorch.org/whl/cpu)\n")
    assert missing_extra_message("imageio", (VIDEO,)) == (
        'No module named \'imageio\': this command needs the "video" extra: '
        'pip install "mapf-env[video]"')
    assert '"world-model" extra: pip install "mapf-env[world-model]"' in (
        missing_extra_message("tqdm.auto", (WORLD_MODEL,)))
    # an extra only some options need is named when its module is the missing one
    status, err = run(ModuleNotFoundError("No module named 'ray'", name="ray"), capsys)
    assert status == 2 and 'pip install "mapf-env[world-model,rl,distributed]"' in err


def test_the_extras_are_pyprojects() -> None:
    """Every declared extra names modules its pyproject.toml requirements provide."""
    import re

    text = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    for extra in (VIDEO, WORLD_MODEL, RL, DISTRIBUTED):
        line = re.search(rf'^{extra.name} = \[(.*)\]', text, re.M)
        assert line is not None, extra.name
        requirements = {re.split(r"[\[<>=]", item.strip().strip('"'))[0].replace("-", "_")
                        for item in line[1].split(",")}
        assert set(extra.modules) <= requirements, (extra.name, requirements)


@pytest.mark.parametrize("error", [TypeError("a bug"), AssertionError("a bug"),
                                   ModuleNotFoundError("No module named 'nosuch'", name="nosuch"),
                                   ModuleNotFoundError("No module named 'imageio'",
                                                       name="imageio"),  # not this command's
                                   ImportError("broken binary")])
def test_bugs_keep_their_traceback(error: BaseException,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(type(error)):
        run(error, capsys)


def test_success_statuses_and_argparse_exits_pass_through(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert run(None, capsys) == (0, "")

    @command("prog")
    def exits(argv: list[str] | None = None) -> int:
        raise SystemExit(2)

    @command("prog")
    def three(argv: list[str] | None = None) -> int:
        return 3

    with pytest.raises(SystemExit):
        exits([])
    assert three([]) == 3


def test_traceback_variable_lets_expected_errors_propagate(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv(TRACEBACK_VARIABLE, "1")
    with pytest.raises(ValueError, match="debug me"):
        run(ValueError("debug me"), capsys)


def test_parse_env_options_reads_json_values_and_keeps_other_strings() -> None:
    from mapf_common.command_line import parse_env_options

    assert parse_env_options(["max_cycles=200", "walls=false", "scenario=rooms",
                              "lidar_range=0.5", "name=a=b", "empty="]) == {
        "max_cycles": 200, "walls": False, "scenario": "rooms", "lidar_range": 0.5,
        "name": "a=b", "empty": ""}
    assert parse_env_options(["max_cycles=8", "max_cycles=9"]) == {"max_cycles": 9}
    for bad in ("max_cycles", "=3"):
        with pytest.raises(ValueError, match=f"--env-option must be key=value, got '{bad}'"):
            parse_env_options([bad])
