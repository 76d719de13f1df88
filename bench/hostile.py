"""The hostile inputs of issue 39 from the command line, against this checkout or another
(``--code``, e.g. a ``git worktree add /tmp/old HEAD~N``): one Markdown row per input with
the exit code, the last line of output, what was written outside the output folders, whether
planted code ran, and the peak resident memory (the bombs). The inputs are built by
``tests/hostile.py`` from one tiny trained run.

    python bench/hostile.py                    # this checkout
    python bench/hostile.py --code /tmp/base39 # the code before the fix
    python bench/hostile.py --only labels,films
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import hostile  # noqa: E402
from tests.bad_inputs import TINY, train_tiny  # noqa: E402

#: the address space each command may map: the old reader of the 100 M-row bomb reached
#: 24 GB resident before the kernel killed it; here it meets a MemoryError instead
LIMIT = 8 << 30


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT, LIMIT))


def mmbench(code: Path, args: list[str], cwd: Path, timeout: float = 600) -> dict:
    """``mmbench ARGS`` of checkout ``code`` in ``cwd``: exit code (or the signal that
    ended it), last output line, and the child's own peak RSS (``os.wait4``)."""
    import threading
    py = (f"import sys; sys.path.insert(0, {str(code)!r}); sys.argv[0] = 'mmbench'; "
          "from mmbench.cli import main; main()")
    # through GNU time where there is one: a child forked from this (large) process starts
    # with its parent's peak RSS in ``wait4``'s count
    gnu = shutil.which("time") or ("/usr/bin/time" if Path("/usr/bin/time").exists() else None)
    peak = Path(tempfile.mktemp(prefix="hostile-rss-"))
    wrap = [gnu, "-f", "%M", "-o", str(peak)] if gnu else []
    p = subprocess.Popen([*wrap, sys.executable, "-c", py, *args], cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         preexec_fn=_limit)
    timer = threading.Timer(timeout, p.kill)
    timer.start()
    text = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    timer.cancel()
    p.returncode = rc = os.waitstatus_to_exitcode(status)
    lines = [x for x in text.splitlines() if x.strip() and not x.startswith("Command ")]
    kb = ru.ru_maxrss
    if gnu and peak.exists():
        kb = int(peak.read_text().split()[-1])
        peak.unlink()
    return {"rc": rc if rc >= 0 else f"signal {-rc}", "last": (lines[-1] if lines else "")[:140],
            "rss_mb": kb // 1024, "text": text}


def _row(name: str, r: dict, extra: str = "") -> str:
    last = r["last"].replace("|", "\\|")
    rss = f"{r['rss_mb']} MB"
    return f"| {name} | {r['rc']} | {last} | {extra} | {rss} |"


def _files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if p.is_file()}


def labels(code: Path, base: Path, run: Path, res: Path) -> list[str]:
    victim = base / "victim"
    victim.mkdir()
    rows = []
    for name, b in hostile.hostile_bundles(res, base / "labels", victim).items():
        for fmt, out in (("markdown", ["--out", "rep/r.md", "--figures", "rep/fig"]),
                         ("html", [])):
            work = base / f"ws-{name}-{fmt}" / "a" / "b" / "c" / "d"
            work.mkdir(parents=True)
            before = _files(base)
            r = mmbench(code, ["report", "--results", str(b), "--format", fmt, *out], work)
            new = sorted(str(p.relative_to(base)) for p in _files(base) - before
                         if work / "rep" not in p.parents)
            rows.append(_row(f"labels {name} ({fmt}{', --out' if out else ', stdout'})", r,
                             f"outside: {', '.join(new) or 'nothing'}"))
            text = Path(work / "rep" / "r.md").read_text() if out and r["rc"] == 0 else ""
            if name in ("tex", "markup") and text:
                raw = [s for s in ("<svg", "<script", "\n# heading") if s in text]
                cells = rows[-1].rsplit(" | ", 1)
                rows[-1] = f"{cells[0]}; raw HTML/heading in r.md: {raw or 'none'} | {cells[1]}"
            shutil.rmtree(victim)
            victim.mkdir()
    for name, fmt, raw in (("tex", "latex", ("\\input{", "\\immediate")),
                           ("markup", "markdown", ("<svg", "<script", "\n# heading"))):
        r = mmbench(code, ["report", "--results", str(base / "labels" / f"{name}.tar.gz"),
                           "--format", fmt], base)
        found = [x for x in raw if x in r["text"]]
        r["last"] = r["last"] if r["rc"] else "(the report on stdout)"
        rows.append(_row(f"labels {name} ({fmt}, stdout)", r,
                         f"raw in the report: {', '.join(map(repr, found)) or 'none'}"))
    return rows


def pickles(code: Path, base: Path, run: Path, res: Path) -> list[str]:
    rows = []
    for cmd in ("evaluate", "probe", "record", "train"):
        ws = base / f"pk-{cmd}"
        copy = ws / "runs" / run.name
        shutil.copytree(run, copy)
        marker = ws / "MARKER"
        if cmd == "train":  # an unfinished run: its resume.pt carries the code
            import torch
            for n in ("checkpoint_best.pt", "checkpoint_final.pt"):
                (copy / n).unlink()
            torch.save({"agent": {}, "step": 0, "planted": hostile.Planted(marker)},
                       copy / "resume.pt")
            args = ["train", "--steps", "40", "--out", str(ws / "runs"), *TINY]
        else:
            hostile.plant(copy / "checkpoint_best.pt", marker)
            args = {"evaluate": ["evaluate", str(copy), "--levels", "0", "--episodes", "1",
                                 "--results", "res"],
                    "probe": ["probe", str(copy), "--levels", "0", "--episodes", "1",
                              "--results", "res"],
                    "record": ["record", str(copy), "--episodes", "1", "--out", "f.gif"]}[cmd]
        cfg = (copy / "config.json").read_bytes()
        r = mmbench(code, args, ws)
        kept = "kept" if (copy / "config.json").read_bytes() == cfg else "REWRITTEN"
        rows.append(_row(f"planted pickle, {cmd}", r, f"code ran: {marker.exists()}; "
                         f"config.json {kept}"))
    return rows


def bombs(code: Path, base: Path, run: Path, res: Path) -> list[str]:
    made = {"sparse 100 GB": hostile.sparse_bomb(base / "sparse.tar.gz"),
            "2 GB of zeros": hostile.zeros_bomb(base / "zeros.tar.gz"),
            "100 M rows": hostile.rows_bomb(base / "rows.tar.gz", res)}
    rows = []
    for name, b in made.items():
        r = mmbench(code, ["report", "--results", str(b), "--out", "r.md"], base, 300)
        rows.append(_row(f"bomb: {name} ({b.stat().st_size:,} bytes)", r))
    return rows


def films(code: Path, base: Path, run: Path, res: Path) -> list[str]:
    folder = base / "films"
    shutil.copytree(res, folder)
    secret = base / "secret.txt"
    secret.write_bytes(b"GIF89a the secret bytes of /etc/shadow")
    (folder / "secret.gif").symlink_to(secret)
    (folder / "cell.films.json").write_text(json.dumps({
        "task": "pendulum-av", "variant": "", "model": "metricmm", "corruption": "gaussian",
        "seed": 0, "films": [{"file": "secret.gif", "level": 0.5, "episode": 0,
                              "return": 1.0, "length": 3}]}))
    r = mmbench(code, ["report", "--results", str(folder), "--format", "html", "--out",
                       "page.html"], base)
    import base64
    page = (base / "page.html").read_text() if (base / "page.html").exists() else ""
    leaked = base64.b64encode(secret.read_bytes()).decode()[:24] in page
    return [_row("films: secret.gif -> a file outside", r, f"secret embedded: {leaked}")]


KINDS = {"labels": labels, "pickles": pickles, "bombs": bombs, "films": films}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", type=Path, default=ROOT, help="the checkout to run")
    ap.add_argument("--only", default=",".join(KINDS), help="comma-separated: " +
                    ", ".join(KINDS))
    a = ap.parse_args()
    print("| input | exit | last line | written / ran | peak RSS |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        os.chdir(base)
        run = train_tiny(base / "made")
        res = base / "res"
        r = mmbench(ROOT, ["evaluate", str(run), "--levels", "0,0.5", "--episodes", "1",
                           "--results", str(res)], base)
        assert r["rc"] == 0, r
        for kind in a.only.split(","):
            sub = base / kind
            sub.mkdir()
            for row in KINDS[kind](a.code.absolute(), sub, run, res):
                print(row, flush=True)


if __name__ == "__main__":
    main()
