"""One overall progress line for an experiment: how many tasks are done, running and left.

The executors (`mapf_experiment.executors`) tell a `Progress` when a task starts and when it
ends; it logs one line whenever that changes::

    [cpu] 12/40 done, 2 running, 26 left — running: train ippo N=20 seed 1, train mappo ...

The tasks' own output (progress bars, SB3 tables) goes to their log files instead, so this is
the only thing the terminal shows while tasks run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

SHOWN_NAMES = 4
"""Names of running tasks spelled out in a line; more are counted ("... and 3 more")."""


class Progress:
    """Counts the tasks of a whole experiment and logs a line on every change.

    Args:
        tag: the line's prefix in brackets (the budget name).
        total: tasks of the whole run, finished ones included.
        log: where the lines go (``print`` by default at the caller).
    """

    def __init__(self, tag: str, total: int, log: Callable[[str], None]) -> None:
        self.tag, self.total, self.log = tag, total, log
        self.done = 0
        self.running: list[str] = []

    def started(self, names: Iterable[str]) -> None:
        """Tasks `names` now run (one line for all of them)."""
        self.running += list(names)
        self._show()

    def finished(self, name: str, started: Iterable[str] = ()) -> None:
        """Task `name` ended; `started` took its place (one line for the change)."""
        self.running.remove(name)
        self.done += 1
        self.running += list(started)
        self._show()

    def line(self) -> str:
        """The current line (see the module docs)."""
        left = self.total - self.done - len(self.running)
        text = (f"[{self.tag}] {self.done}/{self.total} done, {len(self.running)} running, "
                f"{left} left")
        if self.running:
            shown = ", ".join(self.running[:SHOWN_NAMES])
            more = len(self.running) - SHOWN_NAMES
            text += f" — running: {shown}" + (f" ... and {more} more" if more > 0 else "")
        return text

    def _show(self) -> None:
        self.log(self.line())
