"""The one progress display of mmbench (training, evaluation, suites) and the console's
conventions: ``--quiet`` (no progress, no informational lines), ``-v`` (debug lines on
stderr), ``NO_COLOR`` (``rich`` honours it), and output that is not a terminal.

On a terminal the bar is ``rich``'s, redrawn in place. Piped into a file, a CI log or a
notebook cell, redraws would be noise (``rich`` prints the bar once, at the end, in block
characters): there the display is plain lines instead, one when a task starts, one every
``LINE_EVERY_S`` seconds and one when it ends, with no escape codes.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

#: seconds between two plain progress lines of one task (not a terminal)
LINE_EVERY_S = 30.0

_state = {"quiet": False, "verbose": False}


class _Stderr(logging.Handler):
    """``level: message`` on whatever ``sys.stderr`` is when the line is written."""

    def emit(self, record: logging.LogRecord) -> None:
        sys.stderr.write(f"{record.levelname.lower()}: {record.getMessage()}\n")


def configure(quiet: bool = False, verbose: bool = False, console: Any = None) -> None:
    """The command line's ``--quiet`` / ``-v``: progress and ``console``'s informational
    lines off, or debug lines on; mmbench's log lines go to stderr as ``level: message``."""
    _state.update(quiet=bool(quiet), verbose=bool(verbose))
    if console is not None:
        console.quiet = bool(quiet)
    log = logging.getLogger("mmbench")
    log.setLevel(logging.ERROR if quiet else logging.DEBUG if verbose else logging.WARNING)
    if not any(isinstance(h, _Stderr) for h in log.handlers):
        log.addHandler(_Stderr())
        log.propagate = False  # one line, not a second one from the root logger


def quiet() -> bool:
    return _state["quiet"]


class LineProgress:
    """``rich.progress.Progress``'s calls used here (``add_task``, ``advance``, ``update``)
    as plain, throttled lines: what a log should hold of a progress bar."""

    def __init__(self, fields: tuple[str, ...], write: Any, every_s: float = LINE_EVERY_S):
        self.fields, self.write, self.every_s = fields, write, every_s
        self.tasks: dict[int, dict[str, Any]] = {}

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: Any) -> None:
        for t in self.tasks.values():
            if not t["ended"]:
                self._line(t)

    def add_task(self, description: str, total: float | None = None, completed: float = 0,
                 **fields: Any) -> int:
        tid = len(self.tasks)
        now = time.monotonic()
        self.tasks[tid] = {"description": description, "total": total, "completed": completed,
                           "fields": fields, "start": now, "last": now, "ended": False}
        self._line(self.tasks[tid])
        return tid

    def advance(self, task_id: int, advance: float = 1) -> None:
        self.update(task_id, advance=advance)

    def update(self, task_id: int, *, description: str | None = None,
               completed: float | None = None, advance: float | None = None,
               total: float | None = None, **fields: Any) -> None:
        t = self.tasks[task_id]
        if description is not None:
            t["description"] = description
        if total is not None:
            t["total"] = total
        if completed is not None:
            t["completed"] = completed
        t["completed"] += advance or 0
        t["fields"].update(fields)
        done = t["total"] is not None and t["completed"] >= t["total"]
        if done or time.monotonic() - t["last"] >= self.every_s:
            self._line(t)
            t["ended"] = done

    def _line(self, t: dict[str, Any]) -> None:
        t["last"] = time.monotonic()
        elapsed = int(t["last"] - t["start"])
        count = f"{t['completed']:g}" + (f"/{t['total']:g}" if t["total"] is not None else "")
        extra = {"speed": lambda v: f"{v:.0f} steps/s", "ret": lambda v: f"return {v}"}
        parts = [extra[f](t["fields"][f]) for f in self.fields if f in t["fields"]]
        self.write(f"{t['description']}: {count} ({elapsed // 60}:{elapsed % 60:02d} elapsed"
                   + "".join(f", {p}" for p in parts) + ")")


class _Off(LineProgress):
    def _line(self, t: dict[str, Any]) -> None:
        return None


def progress_bar(*fields: str, console: Any = None, enabled: bool = True):
    """A bar with description, count and elapsed/remaining time; ``fields`` adds columns
    read from task fields (``"speed"`` -> "N steps/s", ``"ret"`` -> "return R"). Plain
    lines where the console is not a terminal; nothing under ``--quiet``."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    if not enabled or _state["quiet"]:
        return _Off(fields, print)
    console = console or Console()
    if not console.is_terminal:
        return LineProgress(fields, lambda line: console.print(line, markup=False,
                                                               highlight=False, soft_wrap=True))
    extra = {"speed": TextColumn("{task.fields[speed]:.0f} steps/s"),
             "ret": TextColumn("return {task.fields[ret]}")}
    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               *(extra[f] for f in fields), TimeElapsedColumn(), TimeRemainingColumn()]
    return Progress(*columns, console=console, transient=False)
