"""One writer per folder: an exclusive advisory lock held for a writer's whole lifetime.

Two processes writing one run, dataset or experiment folder would interleave their files
silently (one run's config and early checkpoints, the other's final model). Every writer of
such a folder holds `folder_lock` while it works, so a second writer is refused at once with
`FolderInUseError`, naming the folder and the holder's process id.

How: ``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``<folder>/.lock``, a small file holding the
holder's pid as text. The kernel releases a flock when its file is closed, so the lock goes
away with its process however that ends (exit, exception, ``kill -9``); a ``.lock`` left by a
killed process is just a file, taken over by the next writer. On a normal release the lock file
is removed again, and so are the folders `folder_lock` created if they are still empty (a
refused or failed writer leaves nothing behind).

**The lock file is never followed.** A folder from git or a snapshot may hold a planted
``.lock``: a symlink to ``~/.bashrc`` (writing our pid would destroy it), a dangling link (it
would create its target), a FIFO or a device, or a hard link to another file. Each is refused
with `mapf_common.files.UnsafeTargetError` naming it, before anything is written: the lock file
is opened with ``O_NOFOLLOW`` and used only if it is a regular file with one link. While the
lock is held, writes inside the folder obey the symlink rule (`mapf_common.files.confine_writes`):
a symlink leading out of the folder is refused.

- Nested locks on different folders (an experiment folder, then a run folder inside it) are
  independent.
- The same thread taking the lock of a folder it already holds re-enters it (a count); another
  thread or process is refused, this process included.
- Advisory: it only stops writers that take it. Readers do not. A process forked while holding
  the lock shares it until the last copy of the descriptor closes.
- Where ``fcntl`` is missing (Windows) the lock does nothing.

No torch here: every package uses it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import functools
import inspect
import os
import stat
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from mapf_common.files import (
    UnsafeTargetError,
    check_writable_target,
    confine_writes,
    describe_mode,
)

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "FolderInUseError", "folder_lock", "holds_folder_lock"]

LOCK_NAME = ".lock"
"""The lock file inside a locked folder."""

F = TypeVar("F", bound=Callable[..., Any])


class FolderInUseError(RuntimeError):
    """Another writer holds the folder's lock."""

    def __init__(self, folder: Path, pid: int | None) -> None:
        self.folder, self.pid = folder, pid
        holder = f"pid {pid}" if pid is not None else "pid unknown"
        if pid == os.getpid():
            holder += ", this process"
        super().__init__(f"{folder} is in use by another writer ({holder}); wait for it to "
                         "finish or choose another output folder")


@dataclasses.dataclass
class _Hold:
    """A lock this process holds: who took it and how many times it was entered."""

    pid: int
    thread: int
    count: int = 1


_held: dict[str, _Hold] = {}
_registry = threading.Lock()


def _create_folders(folder: Path) -> list[Path]:
    """``mkdir -p`` `folder`; the folders it created, outermost first."""
    missing = []
    for candidate in (folder, *folder.parents):
        if candidate.exists():
            break
        missing.append(candidate)
    folder.mkdir(parents=True, exist_ok=True)
    return missing[::-1]


def _remove_if_empty(created: list[Path]) -> None:
    """Remove the folders of `created` that are empty, innermost first."""
    for path in reversed(created):
        try:
            path.rmdir()
        except OSError:
            return


def _holder_pid(descriptor: int) -> int | None:
    """The pid written in an open lock file, None if unreadable or not yet written."""
    try:
        return int(os.pread(descriptor, 32, 0).decode("ascii").strip())
    except (OSError, ValueError):
        return None


def _same_file(descriptor: int, path: Path) -> bool:
    """Whether `path` still names the open file (a releasing holder may have unlinked it)."""
    try:
        here, there = os.fstat(descriptor), os.lstat(path)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)


def _refusal(path: Path, what: str) -> UnsafeTargetError:
    """The one-line refusal of a lock file that is `what` (a symlink, a FIFO, ...)."""
    return UnsafeTargetError(f"refusing to use {path} as the lock file: it is {what}, not a "
                             "regular file of ours; remove it and run again")


def _open_lock_file(path: Path) -> int:
    """Open (or create) the regular file `path` read-write without following a symlink.

    UnsafeTargetError for a symlink (dangling or not), a FIFO, device, socket or folder, or a
    file with other hard links, before anything is written to it.
    """
    with contextlib.suppress(FileNotFoundError):
        mode = os.lstat(path).st_mode
        if stat.S_ISLNK(mode):
            raise _refusal(path, f"a symlink to {os.readlink(path)}")
        if not stat.S_ISREG(mode):
            raise _refusal(path, f"a {describe_mode(mode)}")
    flags = (os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        descriptor = os.open(path, flags, 0o644)
    except OSError as error:
        if error.errno == errno.ELOOP:  # a symlink swapped in after the check
            raise _refusal(path, "a symlink") from None
        raise
    status = os.fstat(descriptor)
    problem = (f"a {describe_mode(status.st_mode)}" if not stat.S_ISREG(status.st_mode) else
               f"a file with {status.st_nlink} hard links" if status.st_nlink > 1 else None)
    if problem is not None:
        os.close(descriptor)
        raise _refusal(path, problem)
    return descriptor


def _acquire(folder: Path) -> int:
    """Open and flock ``folder/.lock``, write our pid, and return the descriptor.

    Raises FolderInUseError if another open file holds it.
    """
    path = folder / LOCK_NAME
    while True:
        descriptor = _open_lock_file(path)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = _holder_pid(descriptor)
            os.close(descriptor)
            raise FolderInUseError(folder, pid) from None
        except BaseException:
            os.close(descriptor)
            raise
        if _same_file(descriptor, path):
            break
        os.close(descriptor)  # we locked a file the previous holder had just removed: retry
    os.ftruncate(descriptor, 0)
    os.pwrite(descriptor, f"{os.getpid()}\n".encode("ascii"), 0)
    return descriptor


def _release(descriptor: int, folder: Path) -> None:
    """Remove the lock file (still holding it, and only if it is ours), then unlock."""
    path = folder / LOCK_NAME
    try:
        if _same_file(descriptor, path):
            with contextlib.suppress(OSError):
                path.unlink()
    finally:
        os.close(descriptor)


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold the exclusive writer lock of `folder` (created if needed) while the body runs.

    Checks the folder first (`mapf_common.files.check_writable_target`), so an unusable path is
    an error before anything is created. Yields `folder` as a Path. While held, writes inside
    `folder` must not leave it through a symlink (`mapf_common.files.confine_writes`).

    Raises:
        FolderInUseError: another writer holds it (its pid is in the message and ``.pid``).
        UnsafeTargetError, PermissionError: `folder` cannot be a writable folder, or its
            ``.lock`` is not a regular file (a symlink, FIFO, device, hard link).
    """
    check_writable_target(folder, kind="folder")  # before Path(""), which is Path(".")
    folder = Path(folder)
    key = os.path.realpath(folder)
    me = (os.getpid(), threading.get_ident())
    with _registry:
        hold = _held.get(key)
        reentered = hold is not None and (hold.pid, hold.thread) == me
        if reentered:
            hold.count += 1
    if reentered:
        try:
            yield folder
        finally:
            with _registry:
                hold.count -= 1
        return
    created = _create_folders(folder)
    if fcntl is None:  # pragma: no cover - Windows: no locking
        yield folder
        return
    try:
        descriptor = _acquire(folder)
    except BaseException:
        _remove_if_empty(created)
        raise
    with _registry:
        _held[key] = _Hold(*me)
    try:
        with confine_writes(folder):
            yield folder
    finally:
        with _registry:
            _held.pop(key, None)
        _release(descriptor, folder)
        _remove_if_empty(created)


def holds_folder_lock(parameter: str) -> Callable[[F], F]:
    """Decorator: the function runs holding `folder_lock` on its argument `parameter`.

    For writers whose output folder is an argument (``@holds_folder_lock("out_dir")``): the
    lock is taken before the body reads or writes anything in the folder and released when
    it returns or raises.
    """
    def decorate(function: F) -> F:
        signature = inspect.signature(function)
        if parameter not in signature.parameters:
            raise TypeError(f"{function.__qualname__} has no parameter {parameter!r}")

        @functools.wraps(function)
        def locked(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            with folder_lock(bound.arguments[parameter]):
                return function(*args, **kwargs)

        return locked  # type: ignore[return-value]

    return decorate
