"""The one progress bar of mmbench (training, evaluation, suites), built by ``rich``."""

from __future__ import annotations

from typing import Any


def progress_bar(*fields: str, console: Any = None, enabled: bool = True):
    """A bar with description, count and elapsed/remaining time; ``fields`` adds columns
    read from task fields (``"speed"`` -> "N steps/s", ``"ret"`` -> "return R")."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    extra = {"speed": TextColumn("{task.fields[speed]:.0f} steps/s"),
             "ret": TextColumn("return {task.fields[ret]}")}
    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               *(extra[f] for f in fields), TimeElapsedColumn(), TimeRemainingColumn()]
    return Progress(*columns, console=console, disable=not enabled, transient=False)
