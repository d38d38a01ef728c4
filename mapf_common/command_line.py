"""The error contract shared by every command.

The commands are ``mapf-env-demo``, ``wm-encoder``, ``mapf-train``, ``mapf-eval``,
``mapf-experiment`` and ``mapf-plot``.

An expected failure (bad input, an unusable or busy path, a missing optional dependency) ends a
command with **one line on stderr**, ``prog: error: message``, and exit status 2, as argparse
does for bad options; no traceback. Expected failures are:

- `ValueError` (bad input; `mapf_env.files.UnsafeTargetError` is one),
- `OSError` (missing files, permissions, a full disk, ...),
- `mapf_env.folder_lock.FolderInUseError` (another writer holds the output folder),
- `ModuleNotFoundError` of a module that an optional extra provides (torch, tqdm, SB3, ...):
  the line names the extras the command needs and the pip command that installs them.

Anything else (TypeError, AssertionError, an ImportError of a broken install, ...) is a bug or
an environment problem worth a traceback and propagates. Setting ``MAPF_TRACEBACK=1`` makes
expected failures propagate too, with their traceback, for debugging.

`parse_env_options` turns the repeatable ``--env-option KEY=VALUE`` of ``mapf-train`` and
``mapf-eval`` into env options (one parser for both).

Commands must import lightly for this to work: a module-level ``import torch`` in a command's
module fails before the command runs. Heavy imports belong inside the functions.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import sys
from collections.abc import Callable, Sequence

from mapf_env.folder_lock import FolderInUseError

__all__ = ["EXTRA_OF_MODULE", "TRACEBACK_VARIABLE", "UserFacingError", "command",
           "error_message", "missing_extra_message", "parse_env_options", "require_modules"]

EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "world-model",
    "tqdm": "world-model",
    "tensorboard": "world-model",
    "matplotlib": "world-model",
    "stable_baselines3": "rl",
    "supersuit": "rl",
    "rich": "rl",
    "imageio": "video",
    "ray": "distributed",
}
"""Top-level modules of the optional extras (pyproject.toml) and the extra providing each."""

TORCH_HINT = ("install the CPU build of torch first: pip install torch --index-url "
              "https://download.pytorch.org/whl/cpu")
TRACEBACK_VARIABLE = "MAPF_TRACEBACK"

Main = Callable[[Sequence[str] | None], "int | None"]


class UserFacingError(Exception):
    """Base of errors whose message is complete for a user: a command prints it as one line.

    E.g. `mapf_experiment.executors.TaskFailedError` (a task failed on every attempt; its
    traceback is in the task's log file, which the message names).
    """


def missing_extra_message(module: str, extras: Sequence[str]) -> str:
    """What to install when `module` is missing, for a command needing `extras`.

    The extra providing `module` is added to `extras` if it is not among them.
    """
    needed = list(dict.fromkeys([*extras, EXTRA_OF_MODULE.get(module, extras[-1]
                                                               if extras else "")]))
    needed = [extra for extra in needed if extra]
    names = " and ".join(f'"{extra}"' for extra in needed)
    message = (f"No module named {module!r}: this command needs the {names} "
               f"extra{'s' if len(needed) > 1 else ''}: pip install "
               f'"mapf-env[{",".join(needed)}]"')
    if "world-model" in needed:
        message += f" ({TORCH_HINT})"
    return message


def require_modules(*modules: str) -> None:
    """Raise ModuleNotFoundError for the first of `modules` that cannot be imported.

    For commands whose later stages need an extra: checking up front makes a missing extra an
    error before any work (`command` turns it into the one-line install hint) rather than
    after the first stages ran.
    """
    for module in modules:
        if importlib.util.find_spec(module) is None:
            raise ModuleNotFoundError(f"No module named {module!r}", name=module)


def parse_env_options(pairs: Sequence[str]) -> dict:
    """``--env-option`` values, ``key=value`` each, → env options (later keys win).

    A value is parsed as JSON when it can be (``max_cycles=200`` an int, ``walls=false`` a
    bool), else kept as a string (``scenario=rooms``). ValueError for a pair without ``=`` or
    key; the option names and values themselves are checked by whoever builds the env
    (`mapf_env.config.NavigationConfig.from_options`: an unknown key, a bad value).
    """
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-option must be key=value, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return options


def _one_line(text: str) -> str:
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def error_message(error: BaseException, extras: Sequence[str] = ()) -> str | None:
    """The one-line message of an expected failure; None for anything else (a bug)."""
    if isinstance(error, ModuleNotFoundError):
        module = (error.name or "").split(".")[0]
        return missing_extra_message(module, extras) if module in EXTRA_OF_MODULE else None
    if isinstance(error, OSError) and error.strerror and error.filename is not None:
        where = str(error.filename) + (f" -> {error.filename2}" if error.filename2 else "")
        return _one_line(f"{where}: {error.strerror}")
    if isinstance(error, (ValueError, OSError, FolderInUseError, UserFacingError)):
        return _one_line(str(error)) or type(error).__name__
    return None


def command(prog: str, extras: Sequence[str] = ()) -> Callable[[Main], Callable[..., int]]:
    """Decorator for a command's ``main(argv=None)``: the shared error contract.

    The decorated function returns the exit status: `main`'s (None counts as 0), or 2 after
    printing ``prog: error: message`` to stderr for an expected failure (`error_message`).
    `extras` are the optional extras the command needs, named when a module is missing.
    argparse's own exits (``--help``, bad options) pass through as ``SystemExit``.
    """
    def decorate(main: Main) -> Callable[..., int]:
        @functools.wraps(main)
        def run(argv: Sequence[str] | None = None) -> int:
            try:
                status = main(argv)
            except Exception as error:
                message = error_message(error, extras)
                if message is None or os.environ.get(TRACEBACK_VARIABLE, "") not in ("", "0"):
                    raise
                print(f"{prog}: error: {message}", file=sys.stderr)
                return 2
            return 0 if status is None else int(status)

        return run

    return decorate
