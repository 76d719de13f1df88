"""``mmbench run`` / ``mmbench status``: a suite's units planned, run, and accounted for.

The plan is every training run and every evaluation cell of the suite (a cell needs its
run's checkpoint; nothing else orders the units). ``run`` does what is not done, on a
backend, in two stages (train, then evaluate), then writes the report; ``--dry-run`` and
``status`` read the same plan and the artefacts on disk and start nothing.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmbench.io import check_output, remove_dead_temporaries, temp_dir
from mmbench.suite.loader import Suite, SuiteError, load_suite
from mmbench.suite.units import (
    Claim,
    EvalUnit,
    ProbeUnit,
    TrainUnit,
    describe_holder,
    group_seeds,
    held,
    is_held,
    read_failure,
    run_dir_for,
    unrecorded_failure,
)
from mmbench.tasks import task_modalities

POLL_S = 1.0


@dataclass
class Plan:
    suite: Suite
    train: list[TrainUnit]
    cells: list[EvalUnit]
    probes: list[ProbeUnit] = field(default_factory=list)  # the [[probe]] cells


def plan_suite(suite: Suite) -> Plan:
    """Every unit of the suite, in a stable order; paths absolute (workers anywhere)."""
    out, results = suite.out.absolute(), suite.results.absolute()
    train = [TrainUnit(cfg, run_dir_for(out, cfg)) for cfg in suite.runs]
    cells: dict[str, EvalUnit] = {}
    for i, g in enumerate(suite.grids):
        for t in train:
            kinds = task_modalities(t.cfg.task.name)
            for m in g.mods:
                for c in g.families(kinds, m):
                    for k in g.persist:
                        for mod, (adv, b) in ((mod, ab) for mod in g.modality
                                              for ab in g.adversarial()):
                            u = EvalUnit(t, c, int(m), int(k), mod,
                                         [] if adv else list(g.levels), int(g.episodes),
                                         g.checkpoint, int(g.eval_seed), results,
                                         adversary=adv or "none", budget=-1 if adv is None
                                         else int(b))
                            old = cells.get(u.name)
                            if old is not None and (old.levels, old.episodes) != (
                                    u.levels, u.episodes):
                                raise SuiteError(suite.path, f"evaluate[{i}]", f"cell {u.name} "
                                                 "is planned twice with different levels or "
                                                 "episodes; give each cell once")
                            cells.setdefault(u.name, u)
    return Plan(suite, train, list(cells.values()), _plan_probes(suite, train, results))


def _plan_probes(suite: Suite, train: list[TrainUnit], results: Path) -> list[ProbeUnit]:
    """Every probe cell of the suite's ``[[probe]]`` blocks, each once."""
    probes: dict[str, ProbeUnit] = {}
    for i, pg in enumerate(suite.probes):
        g = pg.grid
        for t in train:
            kinds = task_modalities(t.cfg.task.name)
            for m in g.mods:
                for c in g.families(kinds, m):
                    for mod in g.modality:
                        u = ProbeUnit(t, c, int(m), mod, list(g.levels), int(g.episodes),
                                      pg.horizon, g.checkpoint, int(g.eval_seed),
                                      pg.fit_seed, results)
                        old = probes.get(u.name)
                        if old is not None and (old.levels, old.episodes) != (
                                u.levels, u.episodes):
                            raise SuiteError(suite.path, f"probe[{i}]", f"probe cell {u.name} "
                                             "is planned twice with different levels or "
                                             "episodes; give each cell once")
                        probes.setdefault(u.name, u)
    return list(probes.values())


def _stages(plan: Plan) -> tuple[tuple[str, str], ...]:
    """The stages ``status`` and ``--dry-run`` show: the probe's only where it has cells."""
    stages = (("train", "training runs"), ("eval", "evaluation cells"))
    return stages + ((("probe", "probe cells"),) if plan.probes else ())


# -- accounting ----------------------------------------------------------------------------

def unit_state(u: TrainUnit | EvalUnit) -> dict[str, Any]:
    """done | running | failed | left (new, partial or stale), with what status shows."""
    st = u.state()
    if st == "done":
        return {"state": "done"}
    holder = is_held(u.lock)
    if holder is not None:
        return {"state": "running", "holder": holder, "progress": u.progress()}
    fail = read_failure(u)
    if fail is not None:
        return {"state": "failed", "failure": fail}
    if unrecorded_failure(u):  # failed where its error could not be written (a full disk)
        return {"state": "unknown"}
    return {"state": "left", "detail": st, "progress": u.progress()}


def account(plan: Plan) -> dict[str, list[tuple[TrainUnit | EvalUnit, dict[str, Any]]]]:
    out: dict[str, list] = {"train": [], "eval": []}
    for u in plan.train:
        out["train"].append((u, unit_state(u)))
    for u in plan.cells:
        out["eval"].append((u, unit_state(u)))
    if plan.probes:
        out["probe"] = [(u, unit_state(u)) for u in plan.probes]
    return out


def _counts(rows: list[tuple[Any, dict[str, Any]]]) -> dict[str, int]:
    c = {"done": 0, "running": 0, "failed": 0, "left": 0, "unknown": 0}
    for _, s in rows:
        c[s["state"]] += 1
    return c


def status_text(path: Path) -> str:
    """``mmbench status SUITE``: done, running (who, since when, how far), failed (the
    error's last lines) and left, per stage."""
    plan = plan_suite(load_suite(path))
    acc = account(plan)
    lines = [f"suite {plan.suite.name} ({plan.suite.path})"]
    for stage, title in _stages(plan):
        rows = acc[stage]
        c = _counts(rows)
        lines.append(f"{title}: {len(rows)} — done {c['done']}, running {c['running']}, "
                     f"failed {c['failed']}, left {c['left']}"
                     + (f", unknown {c['unknown']} (failed; the error could not be "
                        "recorded: a full disk?)" if c["unknown"] else ""))
        for u, s in rows:
            if s["state"] == "running":
                prog = f"; {s['progress']}" if s.get("progress") else ""
                lines.append(f"  running  {u.name} ({describe_holder(s['holder'])}{prog})")
            elif s["state"] == "failed":
                f = s["failure"]
                lines.append(f"  failed   {u.name}: {f['error']}")
                lines += [f"           | {x}" for x in f["tail"][-5:]]
            elif s["state"] == "left" and s["detail"] in ("partial", "stale"):
                prog = f", {s['progress']}" if s.get("progress") else ""
                what = "resumes" if s["detail"] == "partial" else "another code version: redone"
                lines.append(f"  left     {u.name} ({what}{prog})")
    return "\n".join(lines) + "\n"


def status_data(path: Path) -> dict[str, Any]:
    """``mmbench status SUITE --json``: what ``status_text`` says, as data: per stage the
    counts and every unit with its state (and holder, progress or failure)."""
    plan = plan_suite(load_suite(path))
    acc = account(plan)
    out: dict[str, Any] = {"suite": plan.suite.name, "path": str(plan.suite.path)}
    for stage, _ in _stages(plan):
        rows = acc[stage]
        units = []
        for u, st in rows:
            unit = {"name": u.name, **st}
            if "holder" in st:
                unit["holder_text"] = describe_holder(st["holder"])
            units.append(unit)
        out[stage] = {"total": len(rows), **_counts(rows), "units": units}
    return out


def settled(plan: Plan) -> set[Path]:
    """The run folders that need no training although they are not trained here: every
    evaluation and probe cell of theirs is done (cells extracted from a committed bundle,
    ``mmbench unbundle``), so a study resumes from what was committed."""
    out = set()
    for u in plan.train:
        if u.state() != "new":
            continue  # trained or being trained here: the usual path
        mine = [c for c in (*plan.cells, *plan.probes) if c.run.run_dir == u.run_dir]
        if mine and all(c.done() for c in mine):
            out.add(u.run_dir)
    return out


def _seed_counts(runs: list) -> str:
    """The seeds per model: ``10`` when every model has as many, else ``5-10``."""
    counts = {len({r.seed for r in runs if r.model.name == m})
              for m in {r.model.name for r in runs}} or {0}
    return f"{min(counts)}-{max(counts)}" if len(counts) > 1 else str(min(counts))


def dry_run_text(path: Path, models: list[str] | None = None,
                 seeds: list[int] | None = None) -> str:
    """``mmbench run SUITE --dry-run``: the grid, what is done and left, and its cost."""
    from mmbench.suite.cost import estimate_plan
    plan = plan_suite(load_suite(path, models, seeds))
    acc = account(plan)
    s = plan.suite
    lines = [f"suite {s.name} ({s.path}): {len(s.runs)} training runs "
             f"({len({r.task.name for r in s.runs})} task(s) x "
             f"{len({r.model.name for r in s.runs})} model(s) x "
             f"{_seed_counts(s.runs)} seed(s) x "
             f"{len({r.variant for r in s.runs})} variant(s)), "
             f"{len(plan.cells)} evaluation cells"]
    if s.description:
        lines.append(f"  {s.description}")
    # an adversary's cell (no levels) plays its episodes once
    episodes = sum(max(1, len(u.levels)) * u.episodes for u in plan.cells)
    for stage, title in _stages(plan):
        c = _counts(acc[stage])
        todo = c["left"] + c["failed"] + c["unknown"]
        lines.append(f"{title}: {todo} to do, {c['done']} done, {c['running']} running")
    lines.append(f"evaluation episodes (all cells): {episodes:,}")
    if plan.probes:  # each probe cell also plays its clean fitting episodes
        n = sum((len(u.levels) + 1) * u.episodes for u in plan.probes)
        lines.append(f"probe episodes (all probe cells, fitting included): {n:,}")
    todo_units = [u for st in ("train", "eval") for u, x in acc[st] if x["state"] != "done"]
    est = estimate_plan(todo_units)
    for line in est.lines():
        lines.append(line)
    lines.append(f"runs under {s.out}/, results under {s.results}/, report {s.report}")
    return "\n".join(lines) + "\n"


# -- running -------------------------------------------------------------------------------

def _wait_free(units: list[TrainUnit | EvalUnit]) -> None:
    while any(held(u) is not None for u in units):
        time.sleep(POLL_S)


def _stage(units: list[TrainUnit | EvalUnit], backend, label: str, console
           ) -> list[dict[str, Any]]:
    """Run the units not done; units another runner holds are waited for and taken over
    if that runner dies before finishing them. Returns the failures."""
    from mmbench.progress import progress_bar
    failures: list[dict[str, Any]] = []
    pending = [u for u in units if not u.done()]
    others = [(u, h) for u in pending if (h := held(u)) is not None]
    if others:
        who = sorted({describe_holder(h) for _, h in others})
        console.print(f"{label}: another runner ({'; '.join(who)}) is working on "
                      f"{len(others)} of the {len(pending)} unit(s) left; this one takes the "
                      f"others and then waits for those", highlight=False)
    while pending:
        with progress_bar(console=console) as bar:
            t = bar.add_task(label, total=len(pending))
            outcomes = backend.run([u.spec() for u in pending],
                                   lambda _, t=t: bar.advance(t))
        busy = [u for u, o in zip(pending, outcomes, strict=True) if o["outcome"] == "busy"]
        failures += [o for o in outcomes if o["outcome"] == "failed"]
        if not busy:
            break
        who = sorted({describe_holder(o["holder"]) for o in outcomes
                      if o["outcome"] == "busy" and o.get("holder")})
        console.print(f"{label}: waiting for {len(busy)} unit(s) held by another runner "
                      f"({'; '.join(who) or 'unknown'}): {', '.join(u.name for u in busy[:4])}"
                      f"{' ...' if len(busy) > 4 else ''}", highlight=False)
        _wait_free(busy)
        pending = [u for u in busy if not u.done()]  # its holder died: this runner takes it
    return failures


def _replace_into(src_dir: Path, dst_dir: Path) -> None:
    if not src_dir.is_dir():
        return
    dst_dir.mkdir(parents=True, exist_ok=True)
    for p in src_dir.iterdir():
        os.replace(p, dst_dir / p.name)


def report_key(plan: Plan) -> str:
    """The report's own unit key: the keys of the done cells it is made of, and its
    ``see_also`` line (a changed line remakes the report)."""
    from mmbench.suite.units import _digest
    return _digest([plan.suite.see_also,
                    *sorted((u.name, u.key) for u in [*plan.cells, *plan.probes] if u.done())])


def _see_also(plan: Plan, fmt: str, text: str) -> str:
    """The report with the suite's ``see_also`` line under its title, quoted as text (a
    suite file may come from elsewhere)."""
    from mmbench.report.tables import md_text, tex
    if not plan.suite.see_also:
        return text
    line = (f"> {md_text(plan.suite.see_also)}" if fmt == "markdown"
            else f"\\noindent {tex(plan.suite.see_also)}")
    title, _, rest = text.partition("\n")
    if title.startswith(("# ", "\\section")):
        return f"{title}\n\n{line}\n{rest}"
    return f"{line}\n\n{text}"


def write_report(plan: Plan, console) -> Path:
    """The report of the suite's own done cells (and the learning curves of its runs' logs),
    each file written atomically, under a claim so two runners never interleave their
    figures; skipped when it already shows exactly these cells."""
    import pandas as pd

    from mmbench.report import figures, render
    from mmbench.store import read_results
    report = plan.suite.report.absolute()
    report.parent.mkdir(parents=True, exist_ok=True)
    lock = report.parent / ".locks" / f"{report.name}.lock"
    stamp = lock.with_suffix(".key")
    while True:
        with Claim(lock) as claim:
            if claim.acquired:
                key = report_key(plan)
                if report.exists() and stamp.exists() and stamp.read_text() == key:
                    console.print(f"report: {plan.suite.report} is up to date")
                    return report
                console.print(f"report: writing {plan.suite.report}")
                files = [u.path for u in plan.cells if u.path.exists()]
                if not files:
                    raise FileNotFoundError("no evaluated cells to report")
                df = pd.concat([read_results(f) for f in files], ignore_index=True)
                remove_dead_temporaries(report.parent)  # what killed attempts left
                remove_dead_temporaries(report.with_suffix(""))
                tmp = temp_dir(report.parent, "report")
                try:
                    runs = plan.suite.out.absolute()  # the cost table and learning curves
                    (tmp / "r.md").write_text(
                        _see_also(plan, "markdown", render(df, "markdown", runs=runs)))
                    (tmp / "r.tex").write_text(
                        _see_also(plan, "latex", render(df, "latex", runs=runs)))
                    figures(df, tmp / "fig", runs=runs)  # + learning curves, cost figure
                    _add_probe(plan, tmp)  # the [[probe]] cells done: their section
                    _replace_into(tmp / "fig", report.with_suffix(""))
                    os.replace(tmp / "r.tex", report.with_suffix(".tex"))
                    os.replace(tmp / "r.md", report)
                    (tmp / "key").write_text(key)
                    os.replace(tmp / "key", stamp)
                except OSError as e:  # a full disk: name the report, not its staging folder
                    if e.errno is None:
                        raise
                    raise OSError(e.errno, f"cannot write it: {e.strerror}",
                                  str(plan.suite.report)) from None
                finally:
                    shutil.rmtree(tmp, ignore_errors=True)
                return report
        console.print(f"report: another runner ({describe_holder(claim.holder)}) is writing "
                      "it; waiting", highlight=False)
        _wait_free_lock(lock)


def _add_probe(plan: Plan, tmp: Path) -> None:
    """The probe's tables and figures added to the report being written in ``tmp``."""
    import pandas as pd

    from mmbench.report.probe import probe_figures, with_probe
    files = [u.path for u in plan.probes if u.path.exists()]
    if not files:
        return
    probe = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    for name, fmt in (("r.md", "markdown"), ("r.tex", "latex")):
        (tmp / name).write_text(with_probe((tmp / name).read_text(), probe, fmt))
    probe_figures(probe, tmp / "fig")


def _wait_free_lock(lock: Path) -> None:
    while is_held(lock) is not None:
        time.sleep(POLL_S)


class SuiteFailed(RuntimeError):
    """Some units failed; the rest ran and the report covers what is done."""


def run_suite(path: Path, jobs: int | None = None, console=None, backend: str = "local",
              address: str | None = None, models: list[str] | None = None,
              seeds: list[int] | None = None) -> Path:
    """Train, evaluate and report everything not done yet; return the report path
    (``models``: these in place of the suite's, ``load_suite``)."""
    from rich.console import Console

    from mmbench.suite.backends import make_backend
    console = console or Console()
    suite = load_suite(path, models, seeds)
    for what, p, kind in (("suite.out", suite.out, "folder"),
                          ("suite.results", suite.results, "folder"),
                          ("suite.report", suite.report, "file")):
        try:  # writable, a folder where one is meant: before any unit runs
            check_output(p, what, kind)
        except ValueError as e:
            raise SuiteError(path, "", str(e)) from None
    plan = plan_suite(suite)
    for u in plan.train:  # a folder holding another config: refused before any work
        u.state()
    be = make_backend(backend, int(jobs or suite.jobs), address, suite.gpus_per_run,
                      suite.gpus_per_cell)
    done = sum(u.done() for u in plan.train)
    console.print(f"suite [bold]{suite.name}[/]: {len(plan.train)} runs ({done} already "
                  f"trained), {len(plan.cells)} cells; {be.describe()}", highlight=False)
    done_elsewhere = settled(plan)
    if done_elsewhere:
        console.print(f"{len(done_elsewhere)} run(s) need no training: every cell of theirs "
                      "is done (extracted from a bundle)")
    train = [u for u in plan.train if u.run_dir not in done_elsewhere]
    runs = group_seeds(train) if suite.stack_seeds else train
    failures = _stage(runs, be, "train", console)
    ready = {u.run_dir for u in plan.train if u.done()} | done_elsewhere
    cells = [c for c in plan.cells if c.run.run_dir in ready]
    console.print(f"evaluating {sum(not c.done() for c in cells)} cell(s)"
                  + (f" ({len(plan.cells) - len(cells)} wait for failed runs)"
                     if len(cells) < len(plan.cells) else ""))
    failures += _stage(cells, be, "evaluate", console)
    probes = [p for p in plan.probes if p.run.run_dir in ready]
    if probes:
        console.print(f"probing {sum(not p.done() for p in probes)} cell(s)")
        failures += _stage(probes, be, "probe", console)
    report = write_report(plan, console) if any(u.done() for u in plan.cells) else None
    if failures:
        names = ", ".join(f["name"] for f in failures[:3]) + (" ..." if len(failures) > 3 else "")
        raise SuiteFailed(f"{len(failures)} unit(s) failed ({names}); "
                          f"`mmbench status {path}` shows their errors"
                          + ("; the report covers what is done" if report else ""))
    assert report is not None  # no failure: every cell is done
    return report
