"""The bad inputs of issue 22 from the command line, as a new user types them: each case
of ``tests/bad_inputs.py`` in a fresh workspace, ``python -m mmbench.cli ARGS`` in a
subprocess (killed after ``--timeout`` seconds: "ran until killed"), and a Markdown row of
what happened: exit code, the first line of the error (or of the output), what was
created, modified or removed.

Faults are real where this machine allows (root with ``mount``): ``{full}`` is a 256 KiB
tmpfs, ``{ro}`` a read-only bind mount. Elsewhere those cases are skipped (the tests
patch the writes instead).

    python bench/bad_inputs.py                 # the code of this checkout
    python bench/bad_inputs.py --code /tmp/old # another checkout (git worktree add ...)
    python bench/bad_inputs.py --only report-ro-html,steps-huge
    python bench/bad_inputs.py --table more    # the 20+ further inputs of the note
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.bad_inputs import (  # noqa: E402
    CASES,
    MORE,
    TINY,
    Case,
    apply_setup,
    argv_of,
    changes,
    prepare,
    snapshot,
)


def _mount(args: list[str]) -> bool:
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _faults(case: Case, base: Path) -> list[Path] | None:
    """Mount the case's fault; the mount points to undo, None when not possible here."""
    if not case.fault:
        return []
    kind, _, rel = case.fault.partition(":")
    folder = base / rel
    folder.mkdir(exist_ok=True)  # a suite's results folder, made here to be mounted
    if kind == "full":
        keep = [(p, p.read_bytes()) for p in folder.rglob("*") if p.is_file()]
        if not _mount(["-t", "tmpfs", "-o", "size=256k", "tmpfs", str(folder)]):
            return None
        for p, data in keep:  # the earlier report stays, then the disk is filled
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        try:  # unbuffered: the last short write fails here, not at close
            with open(folder / ".filler", "wb", buffering=0) as fh:
                while True:
                    fh.write(b"\0" * 4096)
        except OSError:
            pass
        return [folder]
    if not (_mount(["--bind", str(folder), str(folder)])
            and _mount(["-o", "remount,bind,ro", str(folder)])):
        return None
    return [folder]


def _py(code: Path) -> list[str]:
    return [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(code)!r}); "
            "from mmbench.cli import main; sys.argv[0] = 'mmbench'; main()"]


def run_case(case: Case, made: tuple[Path, Path], code: Path, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as tmp:
        base = Path(tmp)
        fields = prepare(base, *made)
        apply_setup(case, base, fields)
        mounts = _faults(case, base)
        if mounts is None:
            return {"id": case.id, "exit": "skipped (no mount here)", "line": "", "left": ""}
        before = snapshot(base)
        try:
            return _run(case, base, fields, code, timeout, before)
        finally:
            for m in mounts:
                subprocess.run(["umount", "-l", str(m)], capture_output=True)


def _run(case: Case, base: Path, fields: dict[str, str], code: Path, timeout: float,
         before: dict) -> dict:
    """Run the command, compare the workspace before and after: the table's row."""
    try:
        p = subprocess.run([*_py(code), *argv_of(case, fields)], cwd=base,
                           capture_output=True, text=True, timeout=timeout,
                           env={**os.environ, "MMBENCH_NO_RICH_WRAP": "1"})
        rc, out = str(p.returncode), (p.stderr.strip() or p.stdout.strip())
        tb = "Traceback" in p.stderr
        if tb:
            last = [x for x in p.stderr.strip().splitlines() if x.strip()][-1]
            out = f"Traceback ... {last}"
        lines = [x for x in (p.stderr + p.stdout).splitlines() if x.strip()]
    except subprocess.TimeoutExpired:
        rc, out, lines = f"killed at {timeout:g} s (still running)", "", []
    after = snapshot(base)
    created, modified, removed = changes(before, after)
    created = [c for c in created if not c.endswith(".filler")]
    first = out.splitlines()[0] if out else ""
    left = []
    if created:
        left.append(f"created {len(created)}: {', '.join(created[:3])}"
                    + (" ..." if len(created) > 3 else ""))
    if modified:
        left.append(f"modified: {', '.join(modified[:3])}")
    if removed:
        left.append(f"removed: {', '.join(removed[:3])}")
    temps = [c for c in created if c.endswith(".tmp") or "/.report-" in c]
    if temps:
        left.append(f"temporaries: {', '.join(temps[:2])}")
    return {"id": case.id, "exit": rc, "line": first[:160].replace("|", "\\|"),
            "lines": len(lines), "left": "; ".join(left) or "nothing"}


def make_fixtures(code: Path, where: Path) -> tuple[Path, Path]:
    runs, res = where / "runs", where / "res"
    subprocess.run([*_py(code), "train", "--steps", "40", "--out", str(runs), *TINY],
                   check=True, capture_output=True)
    run = runs / "pendulum-av__metricmm__seed0"
    subprocess.run([*_py(code), "evaluate", str(run), "--levels", "0,0.5", "--episodes", "1",
                    "--results", str(res)], check=True, capture_output=True)
    return run, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", type=Path, default=ROOT, help="checkout whose mmbench runs")
    ap.add_argument("--only", default="", help="comma-separated case ids")
    ap.add_argument("--table", choices=("issue", "more"), default="issue",
                    help="the issue's cases, or the 20+ more found trying the commands")
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()
    only = {x for x in args.only.split(",") if x}
    cases = [c for c in (CASES if args.table == "issue" else MORE) if not only or c.id in only]
    with tempfile.TemporaryDirectory() as tmp:
        made = make_fixtures(args.code.resolve(), Path(tmp))
        print("| case | the issue | exit | first line | output lines | left behind |")
        print("|---|---|---|---|---|---|")
        for c in cases:
            r = run_case(c, made, args.code.resolve(), args.timeout)
            print(f"| `{c.id}` | {c.issue} | {r['exit']} | {r['line']} | {r.get('lines', '')} "
                  f"| {r['left']} |", flush=True)


if __name__ == "__main__":
    main()
