"""The writer lock.

A second writer is refused with the holder's pid, the lock is released however the holder
ends, locks nest and are re-entered, and nothing is left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from mapf_common.files import UnsafeTargetError
from mapf_common.folder_lock import LOCK_NAME, FolderInUseError, folder_lock, holds_folder_lock
from tests.commands import hold_lock, release


@pytest.fixture
def holder(tmp_path: Path) -> Iterator[tuple[Path, subprocess.Popen]]:
    folder = tmp_path / "runs" / "x"
    process = hold_lock(folder)
    yield folder, process
    release(process)


def test_second_writer_is_refused_with_the_holders_pid(
        holder: tuple[Path, subprocess.Popen]) -> None:
    folder, process = holder
    message = rf"{folder} is in use by another writer \(pid {process.pid}\); wait for it"
    with pytest.raises(FolderInUseError, match=message) as error, folder_lock(folder):
        raise AssertionError("the body must not run")
    assert error.value.pid == process.pid and error.value.folder == folder
    assert (folder / LOCK_NAME).read_text().strip() == str(process.pid)  # still the holder's


def test_lock_is_free_again_after_the_holder_is_killed(
        holder: tuple[Path, subprocess.Popen]) -> None:
    folder, process = holder
    (folder / "config.json").write_text("{}")
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert (folder / LOCK_NAME).exists()  # a stale lock file, no longer locked
    with folder_lock(folder):
        assert (folder / LOCK_NAME).read_text().strip() == str(os.getpid())
    assert sorted(p.name for p in folder.iterdir()) == ["config.json"]


def test_released_on_exception_and_nothing_left_behind(tmp_path: Path) -> None:
    folder = tmp_path / "a" / "b"
    with pytest.raises(RuntimeError), folder_lock(folder):
        assert (folder / LOCK_NAME).is_file()
        raise RuntimeError("crash")
    assert not (tmp_path / "a").exists()  # created by the lock, left empty: removed
    with folder_lock(tmp_path):
        (tmp_path / "kept.txt").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.txt"]


def test_nested_folders_and_reentry_in_one_thread(tmp_path: Path) -> None:
    with folder_lock(tmp_path) as outer:
        with folder_lock(tmp_path / "runs" / "a"), folder_lock(tmp_path / "runs" / "b"):
            pass
        with folder_lock(tmp_path):  # the same thread again: re-entered, not deadlocked
            pass
        assert (outer / LOCK_NAME).is_file()  # the inner exit did not release it
    assert not (tmp_path / LOCK_NAME).exists()


def test_another_thread_is_refused(tmp_path: Path) -> None:
    errors: list[BaseException] = []

    def second() -> None:
        try:
            with folder_lock(tmp_path):
                pass
        except FolderInUseError as error:
            errors.append(error)

    with folder_lock(tmp_path):
        thread = threading.Thread(target=second)
        thread.start()
        thread.join()
    assert len(errors) == 1 and "this process" in str(errors[0])


def test_unusable_folders_are_refused(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(UnsafeTargetError, match="as a folder"), folder_lock(afile):
        pass
    with pytest.raises(UnsafeTargetError, match="is a regular file, not a folder"), \
            folder_lock(afile / "run"):
        pass
    assert afile.read_text() == "x"


def test_decorator_locks_the_named_argument(tmp_path: Path) -> None:
    @holds_folder_lock("out_dir")
    def write(config: int, out_dir: Path, *, flag: bool = False) -> str:
        return (out_dir / LOCK_NAME).read_text().strip()

    assert write(1, tmp_path) == str(os.getpid())
    assert write(1, out_dir=tmp_path / "new", flag=True) == str(os.getpid())
    assert not (tmp_path / LOCK_NAME).exists()
    with pytest.raises(TypeError, match="no parameter 'folder'"):
        holds_folder_lock("folder")(write.__wrapped__)


def _plant_lock(folder: Path, kind: str, victim: Path) -> None:
    """A `kind` of planted ``.lock`` in `folder` (a symlink, a FIFO, a hard link, ...)."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / LOCK_NAME
    if kind == "symlink":
        lock.symlink_to(victim)
    elif kind == "dangling symlink":
        lock.symlink_to(victim.with_name("created-by-the-lock"))
    elif kind == "fifo":
        os.mkfifo(lock)
    elif kind == "hard link":
        os.link(victim, lock)
    elif kind == "device":
        lock.symlink_to("/dev/null")
    else:
        lock.mkdir()


LOCK_KINDS = {"symlink": "a symlink to", "dangling symlink": "a symlink to",
              "fifo": "a FIFO", "hard link": "a file with 2 hard links",
              "device": "a symlink to /dev/null", "folder": "a folder"}


@pytest.mark.parametrize("kind", list(LOCK_KINDS))
def test_a_planted_lock_file_is_refused_and_left_as_it_is(tmp_path: Path, kind: str) -> None:
    victim = tmp_path / "home" / ".bashrc"
    victim.parent.mkdir()
    victim.write_text("alias ll='ls -l'\n")
    folder = tmp_path / "experiment"
    _plant_lock(folder, kind, victim)
    lock = folder / LOCK_NAME
    before = os.lstat(lock)
    message = (rf"refusing to use {lock} as the lock file: it is {LOCK_KINDS[kind]}.*, not a "
               "regular file of ours; remove it and run again")
    with pytest.raises(UnsafeTargetError, match=message), folder_lock(folder):
        raise AssertionError("the body must not run")
    assert victim.read_text() == "alias ll='ls -l'\n"
    assert not victim.with_name("created-by-the-lock").exists()
    after = os.lstat(lock)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)  # still there
    assert sorted(p.name for p in victim.parent.iterdir()) == [".bashrc"]


def test_a_symlink_leading_out_is_refused_while_the_lock_is_held(tmp_path: Path) -> None:
    from mapf_common.files import write_atomic

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    folder = tmp_path / "copy"
    folder.mkdir()
    (folder / "results.md").symlink_to(victim)
    with folder_lock(folder):
        with pytest.raises(UnsafeTargetError, match=f"{folder / 'results.md'} is a symlink"):
            write_atomic(folder / "results.md", b"results")
        with pytest.raises(UnsafeTargetError, match="is a symlink"), folder_lock(
                folder / "results.md" / "inner"):
            raise AssertionError("the body must not run")
    assert victim.read_text() == "precious"
    write_atomic(folder / "results.md", b"the user's own link, lock released")
    assert victim.read_text() == "the user's own link, lock released"
