"""The hostile inputs of issue 39, built from one clean results folder and one finished
run: bundles whose names are paths or TeX/Markdown/HTML, pickles that run code when
loaded, and three decompression bombs. ``tests/test_untrusted.py`` runs them against this
checkout; ``bench/hostile.py`` runs them against another (the closing note's table).

Every bundle here has correct checksums (``mmbench.bundle.write_bundle`` packs it, or the
bomb's own manifest lists it): what refuses it must be the reader's bounds and cleaning,
not a checksum.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import os
import shutil
import sys
import tarfile
from pathlib import Path

import pandas as pd

#: the labels of the issue: a path, a climb out of the folder, TeX that runs a shell or
#: reads a file, Markdown that makes a heading, HTML that runs a script
ABSOLUTE = "{victim}/important"
CLIMB = "../../../../pwned"
TEX = "x}\\input{/etc/passwd}\\iffalse{"
SHELL = "\\immediate\\write18{touch pwned}"
SVG = "<svg onload=alert(1)>"
SCRIPT = "<script>alert(1)</script>"
HEADING = "a|b\n# heading"


def _edit(results: Path, out: Path, **columns: object) -> Path:
    """A copy of the results folder ``results`` with ``columns`` set on every row."""
    out.mkdir(parents=True, exist_ok=True)
    for f in sorted(Path(results).glob("*.parquet")):
        df = pd.read_parquet(f)
        for col, value in columns.items():
            df[col] = pd.Series([value] * len(df), dtype=df[col].dtype)
        df.to_parquet(out / f.name, index=False)
    return out


def bundle(results: Path, out: Path, **columns: object) -> Path:
    """A correctly checksummed bundle of ``results`` with ``columns`` set on every row."""
    from mmbench.bundle import write_bundle
    folder = _edit(results, out.with_suffix("").with_suffix(".d"), **columns)
    write_bundle(folder, out)
    shutil.rmtree(folder)
    return out


def hostile_bundles(results: Path, base: Path, victim: Path) -> dict[str, Path]:
    """Each hostile-label bundle of the issue by name, in ``base``."""
    base.mkdir(parents=True, exist_ok=True)
    return {
        "absolute": bundle(results, base / "absolute.tar.gz", task="",
                           variant=ABSOLUTE.format(victim=victim)),
        "climb": bundle(results, base / "climb.tar.gz", task="", variant=CLIMB),
        "tex": bundle(results, base / "tex.tar.gz", variant=TEX, model=SHELL),
        "markup": bundle(results, base / "markup.tar.gz", variant=SVG, corruption=SCRIPT,
                         model=HEADING),
    }


# -- pickles that run code -------------------------------------------------------------

class Planted:
    """An object whose unpickling runs ``touch <marker>`` (what the issue planted)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def plant(path: Path, marker: Path) -> Path:
    """``path`` (a checkpoint or snapshot) with a ``Planted`` object beside its content."""
    import torch
    state = torch.load(path, weights_only=False)  # our own file, made by the test
    state["planted"] = Planted(marker)
    torch.save(state, path)
    return path


# -- decompression bombs ---------------------------------------------------------------

def _tar_gz(path: Path, members: dict[str, bytes]) -> Path:
    with tarfile.open(path, "w:gz", format=tarfile.PAX_FORMAT) as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size, info.mode = len(data), 0o644
            tar.addfile(info, io.BytesIO(data))
    return path


def _manifest(files: dict[str, str]) -> dict[str, bytes]:
    text = json.dumps({"format": 1, "files": files}, sort_keys=True).encode()
    return {"manifest.json": text,
            "manifest.sha256": (hashlib.sha256(text).hexdigest() + "\n").encode()}


def sparse_bomb(path: Path, declared: int = 100 << 30) -> Path:
    """A GNU sparse member of ``declared`` bytes (100 GB) that holds no data: a bundle of
    about 150 bytes that expands to all of it (``tar -S`` over a file with one hole)."""
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "results").mkdir()
        with open(Path(tmp) / "results" / "big.parquet", "wb") as fh:
            fh.truncate(declared)
        subprocess.run(["tar", "-C", tmp, "-cSzf", str(Path(path).absolute()),
                        "results/big.parquet"], check=True)
    return path


def zeros_bomb(path: Path, size: int = 2 << 30) -> Path:
    """``size`` bytes of zeros (2 GB) in a gzip stream about a thousandth of that, listed in
    a manifest with its true checksum, streamed out without holding it."""
    chunk = b"\0" * (1 << 20)
    h = hashlib.sha256()
    for _ in range(size // len(chunk)):
        h.update(chunk)
    name = "results/zeros.parquet"
    with gzip.open(path, "wb", compresslevel=9) as gz:
        with tarfile.open(fileobj=gz, mode="w|", format=tarfile.PAX_FORMAT) as tar:
            info = tarfile.TarInfo(name)
            info.size, info.mode = size, 0o644

            class Zeros(io.RawIOBase):
                left = size

                def readable(self):
                    return True

                def readinto(self, b):
                    n = min(len(b), self.left)
                    b[:n] = b"\0" * n
                    self.left -= n
                    return n

            tar.addfile(info, io.BufferedReader(Zeros()))
            for mname, data in _manifest({name: h.hexdigest()}).items():
                mi = tarfile.TarInfo(mname)
                mi.size, mi.mode = len(data), 0o644
                tar.addfile(mi, io.BytesIO(data))
    return path


def rows_bomb(path: Path, results: Path, rows: int = 100_000_000) -> Path:
    """One Parquet member of ``rows`` result rows (100 M), each the first row of
    ``results``, written one row group at a time (run-length encoded: a few hundred KB),
    with correct checksums."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    first = pd.read_parquet(sorted(Path(results).glob("*.parquet"))[0]).iloc[:1]
    group = 1_000_000
    table = pa.Table.from_pandas(first.loc[first.index.repeat(group)].reset_index(drop=True),
                                 preserve_index=False)
    buf = io.BytesIO()
    with pq.ParquetWriter(buf, table.schema, compression="zstd") as w:
        for _ in range(rows // group):
            w.write_table(table, row_group_size=group)
    data = buf.getvalue()
    name = "results/rows.parquet"
    _tar_gz(path, {name: data, **_manifest({name: hashlib.sha256(data).hexdigest()})})
    return path


if __name__ == "__main__":  # python tests/hostile.py KIND OUT [RESULTS]: one bomb
    kind, out = sys.argv[1], Path(sys.argv[2])
    {"sparse": lambda: sparse_bomb(out), "zeros": lambda: zeros_bomb(out),
     "rows": lambda: rows_bomb(out, Path(sys.argv[3]))}[kind]()
    print(out, out.stat().st_size)
