"""The error contract shared by every command.

The commands are ``mapf-env-demo``, ``wm-encoder``, ``mapf-train``, ``mapf-eval``,
``mapf-experiment`` and ``mapf-plot``.

An expected failure (bad input, an unusable or busy path, a missing optional dependency) ends a
command with **one line on stderr**, ``prog: error: message``, and exit status 2, as argparse
does for bad options; no traceback. Expected failures are:

- `ValueError` (bad input; `mapf_common.files.UnsafeTargetError` is one),
- `OSError` (missing files, permissions, a full disk, ...),
- `mapf_common.folder_lock.FolderInUseError` (another writer holds the output folder),
- `ModuleNotFoundError` of a module that an optional extra of the command provides: the line
  names the extras the command needs and the pip command that installs them. Each command
  declares its extras (`Extra`: name, modules, install hint) where it is defined, so that this
  module knows nothing of the packages above it.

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
from dataclasses import dataclass

from mapf_common.folder_lock import FolderInUseError

__all__ = ["TRACEBACK_VARIABLE", "Extra", "UserFacingError", "command", "error_message",
           "missing_extra_message", "parse_env_options", "require_modules"]


@dataclass(frozen=True)
class Extra:
    """An optional extra of the distribution (pyproject.toml), as a command names it.

    Attributes:
        name: the extra's name, as in ``pip install "mapf-env[name]"``.
        modules: the top-level modules it provides.
        hint: what else to do when it is installed (appended in parentheses), or "".
    """

    name: str
    modules: tuple[str, ...]
    hint: str = ""


TRACEBACK_VARIABLE = "MAPF_TRACEBACK"

Main = Callable[[Sequence[str] | None], "int | None"]


class UserFacingError(Exception):
    """Base of errors whose message is complete for a user: a command prints it as one line.

    E.g. `mapf_experiment.executors.TaskFailedError` (a task failed on every attempt; its
    traceback is in the task's log file, which the message names).
    """


def provider(module: str, extras: Sequence[Extra]) -> Extra | None:
    """The first of `extras` that provides `module` (by its top-level name), or None."""
    top = module.split(".")[0]
    return next((extra for extra in extras if top in extra.modules), None)


def missing_extra_message(module: str, extras: Sequence[Extra],
                          optional: Sequence[Extra] = ()) -> str:
    """What to install when `module` is missing, for a command needing `extras`.

    The extra providing `module` (among `extras`, else among the command's `optional`
    extras, which only some of its options need) is added to `extras` if not among them.
    """
    found = provider(module, [*extras, *optional])
    needed = list(dict.fromkeys([*extras, *([found] if found else [])]))
    names = " and ".join(f'"{extra.name}"' for extra in needed)
    message = (f"No module named {module!r}: this command needs the {names} "
               f"extra{'s' if len(needed) > 1 else ''}: pip install "
               f'"mapf-env[{",".join(extra.name for extra in needed)}]"')
    hints = [extra.hint for extra in needed if extra.hint]
    if hints:
        message += f" ({'; '.join(hints)})"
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


def error_message(error: BaseException, extras: Sequence[Extra] = (),
                  optional: Sequence[Extra] = ()) -> str | None:
    """The one-line message of an expected failure; None for anything else (a bug).

    A missing module is expected when one of the command's `extras` or `optional` extras
    provides it.
    """
    if isinstance(error, ModuleNotFoundError):
        module = (error.name or "").split(".")[0]
        if provider(module, [*extras, *optional]) is None:
            return None
        return missing_extra_message(module, extras, optional)
    if isinstance(error, OSError) and error.strerror and error.filename is not None:
        where = str(error.filename) + (f" -> {error.filename2}" if error.filename2 else "")
        return _one_line(f"{where}: {error.strerror}")
    if isinstance(error, (ValueError, OSError, FolderInUseError, UserFacingError)):
        return _one_line(str(error)) or type(error).__name__
    return None


def command(prog: str, extras: Sequence[Extra] = (), optional: Sequence[Extra] = ()
            ) -> Callable[[Main], Callable[..., int]]:
    """Decorator for a command's ``main(argv=None)``: the shared error contract.

    The decorated function returns the exit status: `main`'s (None counts as 0), or 2 after
    printing ``prog: error: message`` to stderr for an expected failure (`error_message`).
    `extras` are the optional extras the command needs, named when a module is missing;
    `optional` those that only some of its options need (named only when they are the
    missing module's). argparse's own exits (``--help``, bad options) pass through as
    ``SystemExit``.
    """
    def decorate(main: Main) -> Callable[..., int]:
        @functools.wraps(main)
        def run(argv: Sequence[str] | None = None) -> int:
            try:
                status = main(argv)
            except Exception as error:
                message = error_message(error, extras, optional)
                if message is None or os.environ.get(TRACEBACK_VARIABLE, "") not in ("", "0"):
                    raise
                print(f"{prog}: error: {message}", file=sys.stderr)
                return 2
            return 0 if status is None else int(status)

        return run

    return decorate
