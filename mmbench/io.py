"""Files of run and results folders: atomic writes, clear errors for damaged files, and a
lock per folder.

Atomic writes: a reader sees the old file or the new one, never half of one.

Every file mmbench writes into a run or results folder goes through ``atomic_write``: the
content goes to a uniquely named temporary file beside the target (two processes never
share one), is flushed, and is renamed over the target; on any error the temporary file
is removed and the target is left as it was.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def temp_path(path: Path) -> Path:
    """A unique hidden name beside ``path`` (same folder: the rename stays atomic)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def atomic_write(path: Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` to fill a temporary file, then move it onto ``path``."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def load_torch(path: Path, map_location: Any = None) -> Any:
    """``torch.load`` of a file mmbench wrote; a truncated or foreign file is one clear error."""
    import torch

    path = Path(path)
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except FileNotFoundError:
        raise
    except Exception as e:  # zip/pickle errors of a truncated file come in many types
        raise ValueError(f"{path}: truncated or corrupt file ({type(e).__name__}); "
                         "delete it to redo that part") from None


def check_torch_file(path: Path) -> Path:
    """Refuse a truncated ``torch.save`` file before any work starts (its zip directory,
    written last, is missing), without loading it."""
    import zipfile

    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: truncated or corrupt file (not a complete torch archive); "
                         "delete it to redo that part")
    return Path(path)


def load_json(path: Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: truncated or corrupt JSON ({e})") from None


@contextmanager
def folder_lock(folder: Path, what: str, echo: Callable[[str], object] | None = None):
    """Hold ``folder/.lock`` while working in ``folder``: a second process on the same
    folder says so and waits for the first instead of racing it."""
    from filelock import FileLock, Timeout

    lock = FileLock(str(Path(folder) / ".lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        if echo is not None:
            echo(f"{what}: another mmbench process holds {folder}; waiting for it")
        lock.acquire()
    try:
        yield
    finally:
        lock.release()
