"""``mmbench bundle``: a suite's results as one archive another lab can report on without
the run folders: the Parquet files, the resolved configs of the runs they came from, the
versions and machine that made them, and a sha256 of every file, so that what is read
back is what was packed (``read_bundle`` refuses a bundle whose files do not match).

An archive holds ``manifest.json`` (what made it and the checksum of every other file),
``manifest.sha256`` (the manifest's own checksum), ``results/*.parquet`` and
``configs/<run_id>.json`` (each run's ``config.json``, its cost record included), and
what the report reads beside a results folder: ``probe/*.parquet`` (``mmbench probe``'s
cells) and ``films/`` (``evaluate --record``'s films with their indexes).
"""

from __future__ import annotations

import hashlib
import io
import json
import platform
import re
import tarfile
import zlib
from pathlib import Path
from typing import Any

import pandas as pd

from mmbench import results as schema
from mmbench.config import typed
from mmbench.io import atomic_write
from mmbench.report.load import Run, config_files, is_bundle, label_of, load_results, normalise
from mmbench.train import cpu_kind
from mmbench.version import __version__

FORMAT = 1
MANIFEST, MANIFEST_SUM = "manifest.json", "manifest.sha256"
PACKAGES = ("torch", "numpy", "pandas", "pyarrow", "gymnasium", "mujoco")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def source_of(arg: Path, runs: Path | None = None) -> tuple[Path, Path | None]:
    """(results folder or file, where run folders are) for a suite file or a results path;
    a suite's run folders are its own ``out``."""
    if arg.suffix == ".toml":
        from mmbench.suite import load_suite
        suite = load_suite(arg)
        return suite.results, runs or suite.out
    return arg, runs


def _git_commit() -> str:
    """The commit of the mmbench checkout that packs, "unknown" off a git checkout."""
    from mmbench.inventory import checkout_commit
    return checkout_commit() or "unknown"


def _versions() -> dict[str, str]:
    """mmbench's version and each installed package's as it reports itself (torch with
    its build's tag: ``inventory.package_version``)."""
    from mmbench.inventory import package_version
    out = {"mmbench": __version__}
    for name in PACKAGES:
        if (v := package_version(name)) != "not installed":
            out[name] = v
    return out


def _machine() -> dict[str, Any]:
    import torch
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"platform": platform.platform(), "machine": platform.machine(),
            "python": platform.python_version(), "cpu": cpu_kind(), "gpu": gpu}


def _configs(run_ids: set[str], runs: Path | None) -> dict[str, bytes]:
    """Each named run's ``config.json`` found under ``runs`` (any depth)."""
    found: dict[str, bytes] = {}
    if runs is None:
        return found
    for path in config_files(Path(runs)):
        try:
            rid = json.loads(path.read_text()).get("run_id", path.parent.name)
        except (OSError, ValueError, AttributeError):
            continue
        if rid in run_ids and rid not in found:
            found[rid] = path.read_bytes()
    return found


def _result_files(results: Path) -> list[Path]:
    results = Path(results)
    files = [results] if results.is_file() else sorted(results.glob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"no results (*.parquet) under '{results}'")
    return files


def _plugins(df: pd.DataFrame) -> list[str]:
    seen: set[str] = set()
    for text in df.get("plugins", pd.Series(dtype=str)).dropna().unique():
        try:
            seen |= set(json.loads(text).values())
        except (ValueError, AttributeError):
            continue
    return sorted(seen)


def _beside(results: Path) -> dict[str, bytes]:
    """What the report reads beside a results folder, packed so that a bundle's report
    has it too: the probe's cells (``probe/*.parquet``) and the films ``evaluate
    --record`` left (``films/``: each cell's ``*.films.json`` index and the GIF / MP4 files
    it names). A results file has none beside it."""
    from mmbench.probe import probe_folder
    from mmbench.store import FILMS_SUFFIX
    results = Path(results)
    if not results.is_dir():
        return {}
    probe = probe_folder(results)
    out = {f"probe/{f.name}": f.read_bytes()
           for f in sorted(probe.glob("*.parquet")) if probe.is_dir() and f.is_file()}
    for idx in sorted(results.glob(f"*{FILMS_SUFFIX}")):
        try:
            films = list(json.loads(idx.read_text(encoding="utf-8"))["films"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not an index of ours: the report would show no film of it either
        names = [Path(str(f.get("file", ""))).name for f in films if isinstance(f, dict)]
        found = [results / n for n in names
                 if Path(n).suffix in (".gif", ".mp4") and (results / n).is_file()]
        if found:
            out[f"films/{idx.name}"] = idx.read_bytes()
            out |= {f"films/{p.name}": p.read_bytes() for p in found}
    return out


def _run_commits(configs: dict[str, bytes]) -> dict[str, str | None]:
    """Each packed run's training commit (``config.json``'s ``"git_commit"``; None where
    it was trained off a checkout or before commits were recorded)."""
    out: dict[str, str | None] = {}
    for rid, data in configs.items():
        try:
            commit = json.loads(data).get("git_commit")
        except (ValueError, AttributeError):
            commit = None
        out[rid] = commit if isinstance(commit, str) else None
    return out


def _created() -> str:
    """When the bundle was packed (UTC, to the second)."""
    import datetime
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _command() -> str:
    """The command line that packed it (what a reader reruns to remake it)."""
    import shlex
    import sys
    return shlex.join(["mmbench", *sys.argv[1:]]) if sys.argv[1:] else "mmbench.bundle"


def _seeds(df: pd.DataFrame) -> dict[str, list[int]]:
    """Each model's training seeds in the packed rows."""
    return {str(m): sorted(int(s) for s in g.unique())
            for m, g in df.groupby(df["model"].astype(str))["seed"]}


def members(results: Path, runs: Path | None = None) -> dict[str, bytes]:
    """Every file of the bundle by its name in the archive, the manifest last.
    ``git_commit``: the checkout that packed; ``run_commits``: the one that trained each
    packed run."""
    files = {f"results/{f.name}": f.read_bytes() for f in _result_files(results)}
    df = load_results(results)
    run_ids = set(df["run_id"].astype(str)) - {""}
    configs = _configs(run_ids, runs)
    files |= {f"configs/{rid}.json": data for rid, data in sorted(configs.items())}
    files |= _beside(results)
    manifest = {"format": FORMAT, "source": str(results), "versions": _versions(),
                "plugins": _plugins(df), "git_commit": _git_commit(),
                "run_commits": _run_commits(configs),
                "machine": _machine(), "runs": sorted(run_ids),
                "runs_without_config": sorted(run_ids - set(configs)),
                "created": _created(), "command": _command(), "seeds": _seeds(df),
                "files": {name: _sha(data) for name, data in files.items()}}
    text = json.dumps(manifest, indent=2, sort_keys=True).encode()
    return {**files, MANIFEST: text, MANIFEST_SUM: (_sha(text) + "\n").encode()}


def _write_tar(path: Path, files: dict[str, bytes]) -> None:
    with tarfile.open(path, "w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size, info.mode = len(data), 0o644
            tar.addfile(info, io.BytesIO(data))


def write_bundle(source: Path, out: Path, runs: Path | None = None) -> dict[str, Any]:
    """Pack ``source`` (a suite file or a results path) into ``out``, written whole or not
    at all; the manifest."""
    if not is_bundle(out):
        raise ValueError(f"--out '{out}': a bundle is a .tar.gz file")
    results, runs = source_of(Path(source), runs)
    files = members(results, runs)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(Path(out), lambda p: _write_tar(p, files))
    return json.loads(files[MANIFEST])


#: the most a bundle may unpack to, all members together (a results bundle of the paper's
#: whole grid is a few MB): a bomb's declared size is refused at its header, before reading
MAX_BYTES = 1 << 30
#: the most result rows a bundle may hold (read from each Parquet footer before its rows)
MAX_ROWS = 2_000_000
_CHUNK = 1 << 20


def _read_members(path: Path, max_bytes: int | None = None) -> dict[str, bytes]:
    """Every regular file of the archive by name, streamed: each member's size (its header)
    is checked against ``MAX_BYTES`` for all members together before any of its bytes is
    read, and no more than that size is read; anything but a regular file is a refusal."""
    cap = MAX_BYTES if max_bytes is None else max_bytes
    files: dict[str, bytes] = {}
    total = 0
    try:
        with tarfile.open(path, "r:gz") as tar:
            for m in tar:  # lazily: a header is checked before the next one is sought
                if not m.isfile() or m.name in files:
                    raise ValueError(f"bundle '{path}': unexpected entry '{m.name}' (refused)")
                total += m.size
                if total > cap:
                    raise ValueError(f"bundle '{path}': '{m.name}' would unpack past "
                                     f"{cap >> 20} MiB ({m.size} bytes declared; refused: "
                                     "not a results bundle)")
                fh = tar.extractfile(m)
                buf = bytearray()
                while fh is not None and (block := fh.read(min(_CHUNK, m.size - len(buf)))):
                    buf += block
                files[m.name] = bytes(buf)
    except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
        if isinstance(e, FileNotFoundError):
            raise FileNotFoundError(f"bundle '{path}' not found") from None
        raise ValueError(f"bundle '{path}': not a readable .tar.gz ({e}) (refused)") from None
    return files


def _frames(path: Path, files: dict[str, bytes]) -> list[pd.DataFrame]:
    """The ``results/*.parquet`` members as frames, their row counts read from each footer
    and held to ``MAX_ROWS`` before any row is; a damaged member is one line naming it."""
    import pyarrow.parquet as pq
    names = [n for n in sorted(files) if n.startswith("results/") and n.endswith(".parquet")]
    rows = 0
    for name in names:
        try:
            rows += pq.ParquetFile(io.BytesIO(files[name])).metadata.num_rows
        except Exception as e:  # pyarrow raises several types for a damaged file
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ValueError(f"bundle '{path}': corrupt results file '{name}': {first}") from None
        if rows > MAX_ROWS:
            raise ValueError(f"bundle '{path}': '{name}' brings the result rows past {MAX_ROWS:,} "
                             f"({rows:,} so far; refused: not a results bundle)")
    frames = []
    for name in names:
        try:
            frames.append(pd.read_parquet(io.BytesIO(files[name])))
        except Exception as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ValueError(f"bundle '{path}': corrupt results file '{name}': {first}") from None
    return frames


def verify(path: Path, files: dict[str, bytes]) -> dict[str, Any]:
    """The manifest, once every file matches its checksum and nothing is missing or extra."""
    def refuse(why: str) -> ValueError:
        return ValueError(f"bundle '{path}': {why} (refused: damaged, edited or not a bundle)")
    if MANIFEST not in files or MANIFEST_SUM not in files:
        raise refuse(f"no {MANIFEST} / {MANIFEST_SUM}")
    if files[MANIFEST_SUM].decode(errors="replace").strip() != _sha(files[MANIFEST]):
        raise refuse(f"{MANIFEST} does not match its checksum")
    try:
        manifest = json.loads(files[MANIFEST])
        listed = dict(manifest["files"])
    except (ValueError, KeyError, TypeError):
        raise refuse(f"{MANIFEST} is not a bundle manifest") from None
    if manifest.get("format") != FORMAT:
        raise refuse(f"format {manifest.get('format')!r}, this mmbench reads {FORMAT}")
    present = set(files) - {MANIFEST, MANIFEST_SUM}
    for name in sorted(present ^ set(listed)):
        raise refuse(f"'{name}' is {'not listed' if name in present else 'missing'}")
    for name in sorted(listed):
        if _sha(files[name]) != listed[name]:
            raise refuse(f"checksum mismatch for '{name}'")
    return manifest


def read_bundle(path: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The bundle's result rows (normalised as a results folder's are) and its manifest,
    after ``verify``."""
    files = _read_members(Path(path))
    manifest = verify(path, files)
    frames = _frames(path, files)
    if not frames:
        raise ValueError(f"bundle '{path}' holds no results")
    df = pd.concat([schema.with_legacy(f) for f in frames], ignore_index=True)
    try:
        df = normalise(df)
    except (ValueError, TypeError) as e:  # columns missing or of another type
        raise ValueError(f"bundle '{path}': {e}") from None
    _check_values(path, df)
    return df, manifest


def _check_values(path: Path, df: pd.DataFrame) -> None:
    """Values no run writes, refused in one line naming the bundle and the first bad row:
    a return that is not finite (NaN, inf: every mean and interval after it) and a seed
    outside ``[0, SEED_MAX]`` (no run trains with one)."""
    import numpy as np

    from mmbench.config import SEED_MAX
    bad = ~np.isfinite(df["return"].to_numpy(dtype=float))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"bundle '{path}': return {df['return'].iloc[i]} in {int(bad.sum())} "
                         f"row(s) (model {df['model'].iloc[i]!r}, seed {df['seed'].iloc[i]}); "
                         "a return is a finite number (refused)")
    seeds = df["seed"].to_numpy()
    off = (seeds < 0) | (seeds > SEED_MAX)
    if off.any():
        raise ValueError(f"bundle '{path}': seed {seeds[off][0]} outside [0, {SEED_MAX}] "
                         "(refused: no run trains with it)")


def load_sources(paths: list[Path]) -> pd.DataFrame:
    """The rows of each results folder, file or bundle; from more than one, each model
    and run named with its source (``concat @ lab-x``), so they sit side by side."""
    labels = [label_of(p) for p in paths]
    for i, name in enumerate(labels):
        if name in labels[:i]:
            raise ValueError(f"--results {paths[labels.index(name)]} and {paths[i]}: both "
                             f"named '{name}'; rename one to tell them apart")
    frames = []
    for p in paths:
        df = read_bundle(p)[0] if is_bundle(p) else load_results(p)
        if len(paths) > 1:
            df = df.copy()
            df["model"] = df["model"].astype(str) + f" @ {label_of(p)}"
            df["run_id"] = f"{label_of(p)}/" + df["run_id"].astype(str)
        frames.append(df)
    return normalise(pd.concat(frames, ignore_index=True))


def verified_members(path: Path) -> dict[str, bytes]:
    """Every file of the bundle by name, once ``verify`` passed: for readers of what it
    packs beside the results (the probe's cells)."""
    files = _read_members(Path(path))
    verify(path, files)
    return files


#: a packed film's or film index's name: one plain name, never a path
_FILM_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=+-]{0,200}\.(gif|mp4|json)")


def unpack_films(path: Path, folder: Path) -> Path | None:
    """The films a verified bundle packed (``films/``: the indexes and the files they name)
    written into ``folder`` for the HTML page; None when it packed none. A member whose
    name is not one plain file name is left out."""
    films = {name[len("films/"):]: data for name, data in verified_members(path).items()
             if name.startswith("films/")}
    kept = {n: d for n, d in films.items() if _FILM_NAME.fullmatch(n)}
    if not kept:
        return None
    for name, data in kept.items():
        (Path(folder) / name).write_bytes(data)
    return Path(folder)


def cost_runs(paths: list[Path]) -> list[Run]:
    """The runs packed in the bundles among ``paths`` (their configs, each with its cost
    record), named as ``load_sources`` names their rows, for the report's cost table and
    figure; a results folder or file adds none (its run folders are given with ``--runs``).
    A bundle is verified again here: what is priced is what was checked."""
    out = []
    several = len(paths) > 1
    for p in paths:
        if not is_bundle(p):
            continue
        files = _read_members(Path(p))
        verify(p, files)
        label = label_of(p)
        for name, data in sorted(files.items()):
            if not (name.startswith("configs/") and name.endswith(".json")):
                continue
            try:
                meta = json.loads(data)
                cfg = typed(meta["config"])
            except (ValueError, KeyError, TypeError, AttributeError):
                continue  # not an mmbench run config: nothing to price (as ``find_runs``)
            rid = str(meta.get("run_id", Path(name).stem))
            out.append(Run(Path(p), f"{label}/{rid}" if several else rid, cfg.task.name,
                           cfg.variant, cfg.model.name + (f" @ {label}" if several else ""),
                           cfg.seed, pd.DataFrame(columns=["step", "eval_return"]),
                           meta.get("cost") or {}, dict(meta["config"])))
    return out


__all__ = ["cost_runs", "is_bundle", "load_sources", "read_bundle", "verified_members",
           "verify", "write_bundle"]
