"""Safe file writing for every package: targets checked first, files replaced atomically.

Every file the packages write (videos, shards, manifests, checkpoints, encoder files, logs,
figures, reports, run configs) goes through `replace_atomically` or `write_atomic`: the bytes go
to a uniquely named temporary file beside the target, are fsynced, and the temporary file is
renamed over the target with ``os.replace``, which is atomic on POSIX and Windows. An
interruption leaves at worst a ``.<name>.<pid>.<hex>.tmp`` file behind, never a half-written
target, and a failed write leaves the old file as it was.

**What is at the path** decides what a write does (`write_target`):

- nothing: the file is created (its folder too);
- a regular file: it is replaced; the new file keeps the old one's permission bits;
- a symlink: the link is followed and its final target is written (atomically, the temporary
  file in the target's folder), so the link stays a link, as with a plain ``open(path, "w")``,
  **unless the path lies inside an output folder and the link leads out of it** (below);
- anything else (a character or block device such as ``/dev/full``, a FIFO, a socket, a
  folder): the write is refused with `UnsafeTargetError` before anything is written. A rename
  over ``/dev/full`` would otherwise silently turn the device into a regular file.

**The symlink rule for output folders.** A folder a writer works in (every folder held with
`mapf_common.folder_lock.folder_lock`, which calls `confine_writes`) may have come from
elsewhere: git, a snapshot, a colleague. Inside such a folder a symlink whose target leaves
the folder is refused, with one line naming the link, before anything is written; a link
that stays inside it is followed. A symlink the user names (``--video link.mp4`` outside any
output folder) is written through as above. The folder's own path may be a symlink (it is
resolved first). The lock file itself is never followed (`mapf_common.folder_lock`).

Commands call `check_writable_target` on their output paths **before doing any work**, so that
an unusable ``--out`` (a device, a file where a folder is expected, a folder that cannot be
written) is an error at once rather than after an hour of training. It only inspects: it
creates, replaces and writes nothing.

No torch here: `mapf_env` and every package above it share these helpers.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import stat
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO, Literal

__all__ = [
    "Root",
    "UnsafeTargetError",
    "check_confined",
    "check_writable_target",
    "confine_writes",
    "confinement_roots",
    "file_sha256",
    "open_append",
    "remove_temporaries",
    "replace_atomically",
    "temporary_name",
    "write_atomic",
    "write_target",
]

Root = tuple[str, str]
"""An output folder as (absolute path as named, real path with symlinks resolved)."""

_roots: dict[Root, int] = {}  # output folders of this process (any thread) -> nesting count
_roots_lock = threading.Lock()


class UnsafeTargetError(ValueError):
    """The path holds something a write must not replace (a device, a FIFO, a folder, ...)."""


def describe_mode(mode: int) -> str:
    """What kind of file an ``st_mode`` is, in words ("character device", "FIFO", ...)."""
    kinds = ((stat.S_ISREG, "regular file"), (stat.S_ISDIR, "folder"),
             (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
             (stat.S_ISFIFO, "FIFO (named pipe)"), (stat.S_ISSOCK, "socket"),
             (stat.S_ISLNK, "symlink"))
    return next((name for test, name in kinds if test(mode)), "special file")


def _existing_mode(path: Path) -> int | None:
    """``st_mode`` of what `path` points to (links followed), None if nothing is there."""
    try:
        return os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # ENOTDIR: a file on the way to it
        return None


def _shown(path: Path, real: Path) -> str:
    """`path`, plus where it leads when it is (or passes through) a symlink."""
    return str(path) if os.path.abspath(path) == str(real) else f"{path} (-> {real})"


def _within(path: str, folder: str) -> bool:
    """Whether the absolute `path` is `folder` or lies below it (lexically)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


@contextlib.contextmanager
def confine_writes(*folders: str | os.PathLike | Root) -> Iterator[None]:
    """While the body runs, no write inside `folders` may leave them through a symlink.

    Each folder is a path or a `Root` from `confinement_roots` (another process's, e.g. the
    driver's, handed to a worker). Re-entering a folder nests. See the module docs.
    """
    roots = [folder if isinstance(folder, tuple) else
             (os.path.abspath(folder), os.path.realpath(folder)) for folder in folders]
    with _roots_lock:
        for root in roots:
            _roots[root] = _roots.get(root, 0) + 1
    try:
        yield
    finally:
        with _roots_lock:
            for root in roots:
                _roots[root] -= 1
                if not _roots[root]:
                    del _roots[root]


def confinement_roots() -> tuple[Root, ...]:
    """The output folders this process confines writes to now (`confine_writes`)."""
    with _roots_lock:
        return tuple(_roots)


def _leaving_link(absolute: str, base: str, real_root: str) -> str:
    """The first path component below `base` that is a symlink leading out of `real_root`."""
    current = base
    for part in Path(os.path.relpath(absolute, base)).parts:
        current = os.path.join(current, part)
        if os.path.islink(current) and not _within(os.path.realpath(current), real_root):
            return current
    return absolute


def check_confined(path: str | os.PathLike, roots: Iterable[Root] | None = None) -> None:
    """UnsafeTargetError naming the link if `path` lies in an output folder but leads out.

    `roots` defaults to this process's output folders (`confinement_roots`).
    """
    absolute = os.path.abspath(path)
    real = None
    for lexical, real_root in confinement_roots() if roots is None else roots:
        for base in dict.fromkeys((lexical, real_root)):
            if not _within(absolute, base):
                continue
            real = os.path.realpath(absolute) if real is None else real
            if not _within(real, real_root):
                link = _leaving_link(absolute, base, real_root)
                raise UnsafeTargetError(
                    f"refusing to write {path}: {link} is a symlink to "
                    f"{os.path.realpath(link)}, outside the output folder {lexical}; a "
                    "link inside an output folder must stay inside it (remove the link or "
                    "choose another output folder)")


def write_target(path: str | os.PathLike) -> Path:
    """The regular file a write to `path` should replace or create (symlinks resolved).

    Raises:
        UnsafeTargetError: something other than a regular file is there (a device, FIFO,
            socket or folder, possibly behind a symlink), or `path` lies inside an output
            folder and a symlink leads it out (`confine_writes`).
    """
    path = Path(path)
    real, mode = _resolved(path)
    if mode is not None and not stat.S_ISREG(mode):
        raise UnsafeTargetError(f"refusing to replace {_shown(path, real)}: it is a "
                                f"{describe_mode(mode)}, not a regular file")
    return real


def _resolved(path: Path) -> tuple[Path, int | None]:
    """(`path` with its links followed, the mode found there or None), after `check_confined`."""
    check_confined(path)
    real = Path(os.path.realpath(path))
    return real, _existing_mode(real)


def _nearest_existing(path: Path) -> Path:
    """`path` or its closest ancestor that exists (links followed)."""
    for candidate in (path, *path.parents):
        if _existing_mode(candidate) is not None:
            return candidate
    return Path(path.anchor or ".")


def _require_writable_folder(folder: Path, what: str) -> None:
    """PermissionError naming `what` unless files can be created in the existing `folder`."""
    effective = os.access in os.supports_effective_ids
    if os.access(folder, os.W_OK | os.X_OK, effective_ids=effective):
        return
    reason = "permission denied"
    with contextlib.suppress(OSError, AttributeError):
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            reason = "read-only file system"
    raise PermissionError(f"cannot write {what}: {folder} is not writable ({reason})")


def check_writable_target(path: str | os.PathLike,
                          kind: Literal["file", "folder"] = "file") -> Path:
    """Check, without writing anything, that `path` can be written as a `kind`; return it.

    ``kind="file"``: `path` (after symlinks) is absent or a regular file, and its folder is
    writable or can be created. ``kind="folder"``: `path` is absent or a folder; it must be
    writable, or its closest existing ancestor must be a writable folder so that it can be
    created. Call it before any expensive work.

    Raises:
        ValueError: `path` is empty ("" would silently mean the current folder).
        UnsafeTargetError: a device, FIFO, socket or folder where a file is expected; a file
            or special file where a folder is expected or on the way to one.
        PermissionError: the folder (or the existing ancestor it would be created in) cannot
            be written: permissions, or a read-only file system.
    """
    if kind not in ("file", "folder"):
        raise ValueError(f"kind must be 'file' or 'folder', got {kind!r}")
    if os.fspath(path) == "":
        raise ValueError(f"an empty path names no {kind} ('' would be the current folder); "
                         "give a path")
    path = Path(path)
    if kind == "file":
        real = write_target(path)
        folder = real.parent
        what = f"file {_shown(path, real)}"
    else:
        real, mode = _resolved(path)
        if mode is not None and not stat.S_ISDIR(mode):
            raise UnsafeTargetError(f"cannot use {_shown(path, real)} as a folder: it is a "
                                    f"{describe_mode(mode)}")
        folder = real
        what = f"folder {_shown(path, real)}"
    existing = _nearest_existing(folder)
    mode = _existing_mode(existing)
    if mode is not None and not stat.S_ISDIR(mode):
        raise UnsafeTargetError(f"cannot create {what}: {existing} is a {describe_mode(mode)}, "
                                "not a folder")
    _require_writable_folder(existing, what)
    return path


def temporary_name(path: Path, suffix: str = "") -> Path:
    """A fresh temporary path beside `path`: hidden, ``.tmp`` then `suffix` at the end."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{suffix}")


_TEMPORARY = re.compile(r"^\..+\.\d+\.[0-9a-f]{8}\.tmp")
"""What `temporary_name` makes: ``.<name>.<pid>.<8 hex>.tmp`` and perhaps a suffix."""


def remove_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files an interrupted write left in `folder`; return them.

    For a writer holding `folder`'s lock (`mapf_common.folder_lock`), before it resumes: no
    other writer of ours can be writing there, so every temporary file is stale (a killed
    ``wm-encoder train`` leaves a 48 MB ``.checkpoint.pt.<pid>.<hex>.tmp``). Sub-folders are
    searched too, except those holding a ``.lock`` (another writer's folder, nested) and
    symlinks (never followed); only regular files are removed.
    """
    removed = []
    for here, folders, names in os.walk(folder):
        folders[:] = [name for name in folders if not os.path.lexists(
            os.path.join(here, name, ".lock"))]
        for name in names:
            path = Path(here, name)
            if _TEMPORARY.match(name) and stat.S_ISREG(os.lstat(path).st_mode):
                path.unlink()
                removed.append(path)
    return sorted(removed)


def _fsync_folder(folder: Path) -> None:
    """Make a rename in `folder` durable where folders can be synced (not on Windows)."""
    with contextlib.suppress(OSError):
        descriptor = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


@contextlib.contextmanager
def replace_atomically(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a fresh temporary path to write; on success it atomically replaces `path`.

    The body writes the new content to the yielded path (by any means: `open`, OpenCV, a
    library that wants a file name; `suffix`, e.g. ".mp4", ends the temporary name for
    writers that choose the format from it). When the body returns, the file is fsynced and
    renamed onto `write_target(path)`, keeping an existing file's permission bits; when it
    raises, the temporary file is removed and `path` is untouched. The folder is created if
    needed. Raises `UnsafeTargetError` before the body runs if `path` holds a device, FIFO,
    socket or folder.
    """
    target = write_target(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_name(target, suffix)
    try:
        yield temporary
        with open(temporary, "rb") as handle:
            os.fsync(handle.fileno())
        with contextlib.suppress(FileNotFoundError):
            os.chmod(temporary, stat.S_IMODE(os.stat(target).st_mode))
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    _fsync_folder(target.parent)


def write_atomic(path: str | os.PathLike, data: bytes | Callable[[BinaryIO], None]) -> Path:
    """Write `data` (bytes, or a function writing to a binary file) to `path` atomically.

    See `replace_atomically` for what happens to what is at `path` (symlinks are written
    through; devices, FIFOs, sockets and folders are refused). New files' permissions follow
    the umask, as with a plain `open`. Returns `path` as given.
    """
    path = Path(path)
    with replace_atomically(path) as temporary, open(temporary, "xb") as handle:
        if isinstance(data, bytes):
            handle.write(data)
        else:
            data(handle)
    return path


def open_append(path: str | os.PathLike) -> BinaryIO:
    """`path` opened to append bytes (created if missing), under the same target rule.

    For log files, which grow rather than being replaced: the file (after symlinks, and
    subject to `confine_writes`) must be absent or a regular file; the final open does not
    follow a symlink swapped in after the check. The folder is created if needed.
    """
    target = write_target(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = (os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0))
    descriptor = os.open(target, flags, 0o666)
    mode = os.fstat(descriptor).st_mode
    if not stat.S_ISREG(mode):
        os.close(descriptor)
        raise UnsafeTargetError(f"refusing to append to {path}: it is a "
                                f"{describe_mode(mode)}, not a regular file")
    return os.fdopen(descriptor, "ab")


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
