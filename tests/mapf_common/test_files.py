"""Atomic writes and the target rule.

Regular files are replaced, symlinks written through, devices, FIFOs, sockets and folders
refused before anything is written.
"""

from __future__ import annotations

import os
import socket
import stat
from pathlib import Path

import pytest

from mapf_common import files
from mapf_common.files import (
    UnsafeTargetError,
    check_writable_target,
    file_sha256,
    replace_atomically,
    write_atomic,
)

DEVICES = [p for p in ("/dev/full", "/dev/null") if os.path.exists(p)]


@pytest.fixture
def no_replace_outside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Make ``os.replace`` refuse any destination outside tmp_path.

    A broken check must fail the test, never turn /dev/full into a file (the tests run as root in
    CI).
    """
    real = os.replace

    def guarded(source: str | os.PathLike, destination: str | os.PathLike) -> None:
        if not Path(os.path.realpath(destination)).is_relative_to(tmp_path.resolve()):
            raise AssertionError(f"os.replace onto {destination} outside the test folder")
        real(source, destination)

    monkeypatch.setattr(files.os, "replace", guarded)


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_write_atomic_creates_and_replaces_keeping_the_mode(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "out.txt"
    assert write_atomic(path, b"one") == path and path.read_bytes() == b"one"
    path.chmod(0o640)
    write_atomic(path, lambda handle: handle.write(b"two"))
    assert path.read_bytes() == b"two"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert _names(path.parent) == ["out.txt"]


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_bytes(b"old")

    def failing(handle) -> None:
        handle.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_atomic(path, failing)
    assert path.read_bytes() == b"old" and _names(tmp_path) == ["out.txt"]


def test_symlink_is_written_through(tmp_path: Path, no_replace_outside: None) -> None:
    (tmp_path / "real").mkdir()
    (tmp_path / "links").mkdir()
    target = tmp_path / "real" / "encoder.pt"
    target.write_bytes(b"old")
    link = tmp_path / "links" / "encoder.pt"
    link.symlink_to(target)
    write_atomic(link, b"new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_bytes() == b"new"
    assert _names(tmp_path / "real") == ["encoder.pt"]  # the temporary file was beside it
    assert _names(tmp_path / "links") == ["encoder.pt"]


def test_dangling_symlink_creates_its_target(tmp_path: Path, no_replace_outside: None) -> None:
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "made" / "file.json")
    write_atomic(link, b"{}")
    assert link.is_symlink() and (tmp_path / "made" / "file.json").read_bytes() == b"{}"


@pytest.mark.parametrize("kind", ["fifo", "folder", "socket", "link to fifo"])
def test_special_files_are_refused_and_kept(tmp_path: Path, kind: str,
                                            no_replace_outside: None) -> None:
    path = tmp_path / "out.bin"
    if kind in ("fifo", "link to fifo"):
        os.mkfifo(tmp_path / "fifo")
        if kind == "fifo":
            (tmp_path / "fifo").rename(path)
        else:
            path.symlink_to(tmp_path / "fifo")
    elif kind == "folder":
        path.mkdir()
    else:
        server = socket.socket(socket.AF_UNIX)
        server.bind(str(path))
        server.close()
    before = os.stat(path).st_mode
    expected = {"fifo": "FIFO", "link to fifo": "FIFO", "folder": "folder", "socket": "socket"}
    with pytest.raises(UnsafeTargetError, match=rf"refusing to replace .*out\.bin.*"
                                                rf"{expected[kind]}.*not a regular file"):
        check_writable_target(path)
    with pytest.raises(UnsafeTargetError):
        write_atomic(path, b"data")
    with pytest.raises(UnsafeTargetError), replace_atomically(path):
        raise AssertionError("the body must not run")
    assert os.stat(path).st_mode == before
    assert not [p for p in tmp_path.rglob("*.tmp*")]


@pytest.mark.skipif(not DEVICES, reason="no /dev/full or /dev/null here")
@pytest.mark.parametrize("how", ["direct", "symlink"])
def test_devices_are_refused_without_writing(tmp_path: Path, how: str,
                                             no_replace_outside: None) -> None:
    device = DEVICES[0]
    path = Path(device) if how == "direct" else tmp_path / "encoder.pt"
    if how == "symlink":
        path.symlink_to(device)
    with pytest.raises(UnsafeTargetError, match=f"refusing to replace {path}.*character device"):
        write_atomic(path, b"data")
    with pytest.raises(UnsafeTargetError, match="character device"):
        check_writable_target(path)
    with pytest.raises(UnsafeTargetError, match="as a folder: it is a character device"):
        check_writable_target(path, kind="folder")
    assert stat.S_ISCHR(os.stat(device).st_mode)


def test_check_writable_target_folders(tmp_path: Path) -> None:
    assert check_writable_target(tmp_path / "new" / "deeper", kind="folder") == \
        tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # it only looks
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(UnsafeTargetError, match="as a folder: it is a regular file"):
        check_writable_target(afile, kind="folder")
    with pytest.raises(UnsafeTargetError, match=r"cannot create folder .*afile is a regular "
                                                r"file, not a folder"):
        check_writable_target(afile / "run", kind="folder")
    with pytest.raises(UnsafeTargetError, match="afile is a regular file, not a folder"):
        check_writable_target(afile / "out.json")
    with pytest.raises(ValueError, match="kind"):
        check_writable_target(tmp_path, kind="fifo")  # type: ignore[arg-type]


def read_only_folder(tmp_path: Path) -> Path | None:
    """A folder this process cannot write: chmod 0555 (not for root) or a read-only mount."""
    if os.geteuid() != 0:
        folder = tmp_path / "read-only"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    for candidate in ("/proc/sys", "/sys"):
        if os.path.isdir(candidate) and not os.access(candidate, os.W_OK):
            return Path(candidate)
    return None


def test_read_only_folders_are_refused(tmp_path: Path) -> None:
    folder = read_only_folder(tmp_path)
    if folder is None:
        pytest.skip("no folder here that this process cannot write")
    try:
        with pytest.raises(PermissionError, match=f"{folder} is not writable"):
            check_writable_target(folder / "run", kind="folder")
        with pytest.raises(PermissionError, match="cannot write file"):
            check_writable_target(folder / "out.json")
    finally:
        if folder.is_relative_to(tmp_path):
            folder.chmod(0o755)


def test_file_sha256(tmp_path: Path) -> None:
    path = tmp_path / "x"
    path.write_bytes(b"abc")
    assert file_sha256(path) == \
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "outside" / "victim.txt"
    victim.parent.mkdir(exist_ok=True)
    victim.write_bytes(b"precious")
    return victim


@pytest.mark.parametrize("where", ["file", "folder on the way", "dangling"])
def test_a_symlink_leading_out_of_an_output_folder_is_refused(
        tmp_path: Path, where: str, no_replace_outside: None) -> None:
    out, victim = tmp_path / "out", _victim(tmp_path)
    out.mkdir()
    if where == "file":
        link, path = out / "results.md", out / "results.md"
        link.symlink_to(victim)
    elif where == "folder on the way":
        link, path = out / "runs", out / "runs" / "victim.txt"
        link.symlink_to(victim.parent)
    else:
        link, path = out / "results.md", out / "results.md"
        link.symlink_to(tmp_path / "outside" / "created.txt")
    message = (rf"refusing to write {path}: {link} is a symlink to .*outside\S*, outside the "
               rf"output folder {out}; a link inside an output folder must stay inside it")
    with files.confine_writes(out):
        with pytest.raises(UnsafeTargetError, match=message):
            write_atomic(path, b"results")
        with pytest.raises(UnsafeTargetError, match="is a symlink to"), replace_atomically(path):
            raise AssertionError("the body must not run")
        with pytest.raises(UnsafeTargetError, match="is a symlink to"):
            check_writable_target(path)
        with pytest.raises(UnsafeTargetError, match="is a symlink to"):
            files.open_append(path)
        with pytest.raises(UnsafeTargetError, match="is a symlink to"):
            check_writable_target(path.parent / "deeper" if where == "folder on the way"
                                  else path, kind="folder")
    assert victim.read_bytes() == b"precious"
    assert sorted(p.name for p in victim.parent.iterdir()) == ["victim.txt"]
    assert files.confinement_roots() == ()
    write_atomic(path, b"outside any output folder: written through")  # the user's own link
    assert (victim if where != "dangling" else tmp_path / "outside" / "created.txt").exists()


def test_links_staying_inside_and_a_linked_output_folder_are_followed(
        tmp_path: Path, no_replace_outside: None) -> None:
    real = tmp_path / "real"
    (real / "v2").mkdir(parents=True)
    (real / "latest").symlink_to(real / "v2")  # inside: fine
    named = tmp_path / "named"
    named.symlink_to(real)  # the folder itself may be a link
    with files.confine_writes(named):
        write_atomic(named / "latest" / "results.md", b"x")
        with files.open_append(named / "logs" / "task.log") as log:
            log.write(b"line\n")
    assert (real / "v2" / "results.md").read_bytes() == b"x"
    assert (real / "logs" / "task.log").read_bytes() == b"line\n"


def test_another_processes_roots_confine_writes_here(tmp_path: Path) -> None:
    out, victim = tmp_path / "out", _victim(tmp_path)
    with files.confine_writes(out):
        roots = files.confinement_roots()
    (tmp_path / "out").mkdir()
    (out / "logs").symlink_to(victim.parent)
    assert files.confinement_roots() == ()
    with files.confine_writes(*roots), pytest.raises(UnsafeTargetError, match="logs is a sym"):
        files.open_append(out / "logs" / "victim.txt")
    assert victim.read_bytes() == b"precious"


def test_open_append_refuses_special_files_and_appends(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(UnsafeTargetError, match="FIFO"):
        files.open_append(tmp_path / "fifo")
    for text in (b"a\n", b"b\n"):
        with files.open_append(tmp_path / "logs" / "x.log") as log:
            log.write(text)
    assert (tmp_path / "logs" / "x.log").read_bytes() == b"a\nb\n"
