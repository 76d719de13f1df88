"""Files of run and results folders: atomic writes, clear errors for damaged files, and a
lock per folder.

Atomic writes: a reader sees the old file or the new one, never half of one.

Every file mmbench writes (run and results folders, reports and their figures) goes
through ``atomic_write``: the content goes to a uniquely named temporary file beside the
target (two processes never share one), is flushed, and is renamed over the target; on any
error the temporary file is removed and the target is left as it was. A temporary name
carries its writer's pid and host, so a later process removes those of writers that died
(``remove_dead_temporaries``) and never those of a live one.

Output paths are checked before any work (``check_output``): a folder that is a file, a
path through a file, a name too long or a folder that cannot be written is one line naming
the path, instead of a fault after hours of work.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import pickle
import re
import shutil
import socket
import tempfile
import uuid
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: 8 hex digits of this machine's name, in every temporary name (pids are per machine)
HOST_TAG = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def temp_path(path: Path) -> Path:
    """A unique hidden name beside ``path`` (same folder: the rename stays atomic):
    ``.<name>.<pid>.<host tag><random>.tmp``."""
    return path.with_name(f".{path.name}.{os.getpid()}.{HOST_TAG}{uuid.uuid4().hex[:8]}.tmp")


def temp_dir(folder: Path, prefix: str) -> Path:
    """A new hidden folder in ``folder`` named like ``temp_path``'s files (pid, host)."""
    return Path(tempfile.mkdtemp(prefix=f".{prefix}-{os.getpid()}-{HOST_TAG}-", dir=folder))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _dead_writer(name: str) -> bool:
    """Whether a temporary name is one of ours whose writing process is gone: same host
    tag (or an old name without one) and no such pid."""
    import re
    m = (re.fullmatch(r"\..+\.(\d+)\.([0-9a-f]{8})?[0-9a-f]{8}\.tmp", name)
         or re.fullmatch(r".+\.parquet\.(\d+)\.tmp", name)  # an old failure record's
         or re.fullmatch(r"\.[a-z]+-(\d+)-([0-9a-f]{8})-.+", name))
    if m is None:
        return False
    host = m.group(2) if m.re.groups >= 2 else None
    if host is not None and host != HOST_TAG:
        return False  # another machine's writer: its pid means nothing here
    return not _pid_alive(int(m.group(1)))


def remove_dead_temporaries(folder: Path) -> list[Path]:
    """Remove the temporary files and folders that writers which died (SIGKILL, power
    loss) left in ``folder``; those of live processes stay. Returns what was removed."""
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir()) if folder.is_dir() else []
    except OSError:
        return removed
    for p in entries:
        if not _dead_writer(p.name):
            continue
        try:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
            removed.append(p)
        except OSError:
            pass  # gone meanwhile, or not ours to remove
    return removed


def _as_os_error(e: BaseException, path: Path) -> OSError | None:
    """A write failure as an ``OSError`` naming the target ``path``: the OS's own error, or
    torch's ``RuntimeError`` from its C++ writer (``inline_container.cc``), which carries
    no errno (a full disk is told by the free space left)."""
    if isinstance(e, OSError) and e.errno is not None:
        return OSError(e.errno, f"cannot write it: {e.strerror}", str(path))
    if isinstance(e, RuntimeError) and ("inline_container" in str(e)
                                        or "PytorchStreamWriter" in str(e)):
        try:
            full = shutil.disk_usage(path.parent).free < 1 << 20
        except OSError:
            full = False
        if full:
            return OSError(errno.ENOSPC, "cannot write it: No space left on device", str(path))
        return OSError(errno.EIO, f"cannot write it: {str(e).splitlines()[0][:120]}", str(path))
    return None


def atomic_write(path: Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` to fill a temporary file, then move it onto ``path``. A failure
    (a full disk, a read-only folder) is an ``OSError`` naming ``path``; the temporary file
    is removed and the previous ``path`` is left as it was."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        err = _as_os_error(e, path)
        if err is not None:
            raise err from None
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def read_text(path: Path) -> str:
    """A text file mmbench reads (a config, a suite); not UTF-8 is one line naming it."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset "
                         f"{e.start}); give a TOML file") from None


#: the longest file name of most file systems (ext4, xfs, tmpfs, btrfs)
NAME_MAX = 255
#: the characters a file name made from data keeps; any run of others becomes one "_"
_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]+")
#: the longest slug, leaving room for a suffix, an extension and a temporary name's tail
SLUG_MAX = 120


def safe_slug(name: object, max_len: int = SLUG_MAX) -> str:
    """A file name made from data (a task, variant, model or table label of a results
    bundle another lab made): no separator, no leading dot, only ``[A-Za-z0-9._=+-]``, at
    most ``max_len`` characters. A name changed on the way keeps 8 hex digits of its
    sha256, so two different names never share a slug; a clean name stays as it is."""
    text = str(name)
    slug = _UNSAFE.sub("_", text).strip("._-") or "unnamed"
    if slug == text and len(slug) <= max_len:
        return slug
    tag = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{slug[:max_len - 9].rstrip('._-')}-{tag}"


def inside(folder: Path, name: str) -> Path:
    """``folder / name``, refused unless it lands directly in ``folder`` (after resolving
    links): the last check before a file named from data is written."""
    folder = Path(folder)
    path = folder / name
    if path.resolve().parent != folder.resolve():
        raise ValueError(f"'{name}': a file name from the results would be written outside "
                         f"{folder} (refused)")
    return path


def check_output(path: Path, what: str, kind: str = "folder") -> Path:
    """Refuse an output path that cannot be written, before any work: ``kind`` is
    ``folder`` (made when missing) or ``file`` (its folder made when missing). A file where
    a folder is meant or the reverse, a path through a file, a name too long or a folder
    that cannot be written (permission, read-only file system, full) is a ``ValueError``
    naming the path and what failed."""
    path = Path(path)
    for part in path.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise ValueError(f"{what} {path}: the name '{part[:24]}...' is longer than "
                             f"{NAME_MAX} bytes (File name too long)")
    if path.exists():
        if kind == "folder" and not path.is_dir():
            raise ValueError(f"{what} {path}: is a file, not a folder")
        if kind == "file" and path.is_dir():
            raise ValueError(f"{what} {path}: is a folder, not a file")
    probe = path if kind == "folder" else path.parent
    here = probe.absolute()
    while not here.exists() and here != here.parent:
        here = here.parent
    if not here.is_dir():
        raise ValueError(f"{what} {path}: {here} is a file, not a folder (Not a directory)")
    try:  # the one test that is right for root, ACLs, read-only mounts and full disks
        fd, name = tempfile.mkstemp(prefix=".mmbench-probe-", dir=here)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot write in {here} ({e.strerror})") from None
    return path


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``), None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def file_digest(path: Path) -> str:
    """sha256 of a file (a finished run's checkpoints are checked against it)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _numpy_globals() -> list[Any]:
    """The numpy types a snapshot's arrays (the replay, the RNG states) pickle through: the
    whole allow-list ``load_torch`` adds to torch's tensors and containers. None of them
    calls anything but numpy's own array constructor."""
    import numpy as np
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]
    dtypes = [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    return [np.ndarray, np.dtype, _reconstruct, *dtypes]


def load_torch(path: Path, map_location: Any = None) -> Any:
    """``torch.load`` of a checkpoint or snapshot, never executing it: ``weights_only``
    (tensors, containers, numbers, strings and the numpy arrays of ``_numpy_globals``),
    since run folders are shared between labs and a pickle can carry any code. A file that
    needs anything else, or a truncated one, is one line naming it."""
    import torch

    path = Path(path)
    try:
        with torch.serialization.safe_globals(_numpy_globals()):
            return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except pickle.UnpicklingError as e:  # weights_only refused a global: code, not weights
        what = re.search(r"GLOBAL ([\w.]+)", str(e))
        raise ValueError(f"{path}: holds {what.group(1) if what else 'an object'} besides "
                         "tensors and arrays, which would run code when loaded (refused)"
                         ) from None
    except Exception as e:  # zip/pickle errors of a truncated file come in many types
        raise ValueError(f"{path}: truncated or corrupt file ({type(e).__name__}); "
                         "delete it to redo that part") from None


def _allowed_names() -> set[str]:
    return {f"{g.__module__}.{g.__qualname__}" for g in _numpy_globals()}


def check_torch_file(path: Path, scan: bool = True) -> Path:
    """Refuse a truncated ``torch.save`` file before any work starts (its zip directory,
    written last, is missing), or (``scan``) one whose pickle names anything ``load_torch``
    would refuse (code, not weights), without loading it: only the pickle's opcodes are
    read, none of its tensors."""
    import zipfile

    import torch

    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: truncated or corrupt file (not a complete torch archive); "
                         "delete it to redo that part")
    if not scan:
        return Path(path)
    try:
        unsafe = set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception as e:  # a damaged pickle inside a whole zip
        raise ValueError(f"{path}: truncated or corrupt file ({type(e).__name__}); "
                         "delete it to redo that part") from None
    unsafe -= _allowed_names()
    if unsafe:
        raise ValueError(f"{path}: holds {sorted(unsafe)[0]} besides tensors and arrays, "
                         "which would run code when loaded (refused)")
    return Path(path)


def read_parquet(path: Path, what: str = "results") -> Any:
    """One Parquet file as a frame; a damaged one is one line naming it (``what``: the
    kind of file, for the message), whatever pyarrow raised."""
    import pandas as pd
    try:
        return pd.read_parquet(path)
    except Exception as e:  # pyarrow raises several types for a damaged file
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ValueError(f"corrupt {what} file '{path}': {first}") from None


def load_json(path: Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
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


def save_torch(path: Path, obj: Any) -> None:
    """``torch.save`` through an open file: the archive's root folder is then always
    ``archive/`` (given a path, torch names it after the file, and ``atomic_write``'s
    temporary names are unique), so the same run saved twice gives the same bytes and a
    checkpoint's sha256 identifies its contents."""
    import torch

    with open(path, "wb") as fh:
        torch.save(obj, fh)
