"""Suite files: TOML that describes one experiment, checked whole before any work starts.

A suite names a grid (tasks x models x seeds, times each ``[[variants]]`` table), the config
overrides of every run, and one or more evaluation grids::

    include = "mujoco.toml"      # optional: start from another suite (path relative to
                                 # this file; a list is applied in order), then override
    [suite]      name, tasks, models, seeds, jobs, out, results, report,
                 gpus_per_run, gpus_per_cell, stack_seeds, plugins
    [task.params] [train] [sac] [model] [corruption]   overrides of mmbench/config.py
    [[variants]] name = "...", optionally models = [...] (a variant of those only), plus
                 overrides (e.g. task.params.sigma = 0.5, train.corruption.level = 0.5)
    [evaluate]   corruptions (list or "all"), mods, persist, levels, episodes, checkpoint,
                 eval_seed, modality        (or [[evaluate]]: several grids)
                 adversary (a name or a list) and budgets: a budgeted adversary's cells
                 (one per budget) instead of levels (docs/adversary.md)
    [[probe]]    corruptions, mods, modality, levels, episodes, horizon, checkpoint,
                 eval_seed, fit_seed        (optional: ``mmbench probe`` cells of every run)

An included file's tables are merged key by key under this file's (lists and values are
replaced, tables merged); ``suite.name`` is never inherited (it defaults to this file's
stem), so a CPU sibling is the paper suite plus a few lines. Every mistake (syntax, an
unknown key, task, model or family, an impossible combination, an empty list, a missing
include) is a ``SuiteError``: one line naming the file, the key and the valid choices.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmbench.config import (
    EPISODES_MAX,
    PERSIST_MAX,
    SEED_MAX,
    Config,
    ConfigError,
    check_levels,
    check_seeds,
    deep_update,
)
from mmbench.corruptions import CORRUPTIONS
from mmbench.corruptions.registry import families_for
from mmbench.models import MODELS
from mmbench.protocol import CHECKPOINTS, PAPER_LEVELS
from mmbench.registry import Registry, UnknownName
from mmbench.resolve import resolve
from mmbench.tasks import TASKS, task_modalities

OVERRIDE_SECTIONS = ("task", "train", "sac", "model", "corruption")
TOP_KEYS = ("include", "suite", "variants", "evaluate", "probe", *OVERRIDE_SECTIONS)
SUITE_KEYS = {
    "name": "the suite's name (default: the file's stem); never inherited",
    "description": "one line shown by dry-run and status",
    "tasks": "registered task names",
    "models": "registered model names",
    "seeds": "training seeds",
    "seeds_by_model": "a table of model = [seeds]: those models' training seeds in place of "
                      "seeds (more seeds for the models the verdicts compare)",
    "jobs": "parallel workers of the local backend",
    "out": "folder of the run folders (default runs/<name>)",
    "results": "folder of the result cells (default results/<name>)",
    "report": "report path (default reports/<name>.md)",
    "see_also": "one line the suite's report opens with (where results of the same settings "
                "are read against it, e.g. the shipped reference study's verdicts)",
    "gpus_per_run": "GPUs a CUDA training unit asks of Ray (fractions share a device)",
    "gpus_per_cell": "GPUs a CUDA evaluation unit asks of Ray",
    "stack_seeds": "train each (task, variant, model)'s seeds in one process as one vmapped "
                   "stack (mmbench.seedstack; pays on CUDA, not on a CPU)",
    "plugins": "plugin files (paths relative to this file) or modules to load before the "
               "names are checked (installed packages need none: entry points)",
}
EVAL_DEFAULTS: dict[str, Any] = {
    "corruptions": ["gaussian"], "mods": [1], "persist": [1], "episodes": 50,
    "levels": list(PAPER_LEVELS), "checkpoint": "best", "eval_seed": 0,
    "modality": ["any"], "adversary": ["none"], "budgets": [],
}


#: a ``[[probe]]`` block's keys and defaults (``mmbench probe``'s options)
PROBE_DEFAULTS: dict[str, Any] = {
    "corruptions": ["gaussian"], "mods": [1], "modality": ["any"], "levels": [0.0, 0.5],
    "episodes": 10, "horizon": 10, "checkpoint": "best", "eval_seed": 0, "fit_seed": 1,
}


class SuiteError(ValueError):
    """A bad suite file: ``file: key: what is wrong; valid choices: ...`` on one line."""

    def __init__(self, path: Path | str, key: str, msg: str):
        self.path, self.key = str(path), key
        super().__init__(f"{path}: {key}: {msg}" if key else f"{path}: {msg}")


@dataclass
class EvalGrid:
    """One evaluation grid: every (corruption, mods, persist, modality) cell of every run."""

    corruptions: list[str] | str
    mods: list[int]
    persist: list[int]
    levels: list[float]
    episodes: int
    checkpoint: str
    eval_seed: int
    modality: list[str]
    #: budgeted adversaries (``none``: the random schedule at ``levels``) and their budgets
    adversary: list[str] = field(default_factory=lambda: ["none"])
    budgets: list[int] = field(default_factory=list)

    def families(self, kinds: dict[str, str], mods: int) -> list[str]:
        """The grid's families on a task of these modalities at ``mods``: its list, or for
        ``all`` every family that applies."""
        if self.corruptions == "all":
            return list(families_for(kinds, mods))
        return list(self.corruptions)

    def adversarial(self) -> list[tuple[str | None, int | None]]:
        """(adversary, budget) of each cell of a (corruption, mods, persist, modality):
        ``(None, None)`` for the random schedule's one cell."""
        if self.adversary == ["none"]:
            return [(None, None)]
        return [(a, b) for a in self.adversary for b in self.budgets]


@dataclass
class ProbeGrid:
    """One ``[[probe]]`` block: a probe cell per (corruption, mods, modality) of every run."""

    grid: EvalGrid  # its corruptions, mods, modality, levels, episodes, checkpoint, eval seed
    horizon: int
    fit_seed: int


@dataclass
class Suite:
    name: str
    path: Path
    runs: list[Config]
    grids: list[EvalGrid]
    out: Path
    results: Path
    report: Path
    jobs: int = 1
    description: str = ""
    gpus_per_run: float = 1.0
    gpus_per_cell: float = 0.25
    files: list[Path] = field(default_factory=list)  # this file and what it includes
    stack_seeds: bool = False
    probes: list[ProbeGrid] = field(default_factory=list)  # the [[probe]] blocks
    see_also: str = ""  # the report's opening line (``suite.see_also``)


# -- reading and merging -------------------------------------------------------------------

def _read(path: Path, key: str, origin: Path | None) -> dict[str, Any]:
    if not path.is_file():
        where = origin or path
        raise SuiteError(where, key, f"no such file '{path}'" if origin else "no such file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(path, "", f"TOML syntax error: {e}") from None
    except UnicodeDecodeError as e:
        raise SuiteError(path, "", f"not UTF-8 text (byte 0x{e.object[e.start]:02x} at "
                         f"offset {e.start}); a suite is a TOML file") from None


def read_spec(path: Path, _stack: tuple[Path, ...] = (), _origin: Path | None = None
              ) -> tuple[dict[str, Any], list[Path]]:
    """The merged spec of ``path`` with its includes applied, and every file read."""
    path = Path(path)
    spec = _read(path, "include", _origin)
    _anchor_plugins(path, spec)
    for k in spec:
        if k not in TOP_KEYS:
            raise SuiteError(path, k, f"unknown section; valid choices: {', '.join(TOP_KEYS)}")
    inc = spec.pop("include", [])
    inc = [inc] if isinstance(inc, str) else inc
    if not isinstance(inc, list) or not all(isinstance(i, str) for i in inc):
        raise SuiteError(path, "include", "must be a file name or a list of file names")
    merged: dict[str, Any] = {}
    files = [path]
    for name in inc:
        child = (path.parent / name).resolve()
        if child in _stack or child == path.resolve():
            raise SuiteError(path, "include", f"'{name}' includes itself (a cycle)")
        sub, sub_files = read_spec(child, (*_stack, path.resolve()), path)
        sub.get("suite", {}).pop("name", None)  # never inherited
        sub.get("suite", {}).pop("description", None)
        merged = _merge(merged, sub)
        files += sub_files
    return _merge(merged, spec), files


def _anchor_plugins(path: Path, spec: dict[str, Any]) -> None:
    """Plugin files named relative to the file that names them, whoever includes it."""
    table = spec.get("suite")
    specs = table.get("plugins") if isinstance(table, dict) else None
    if isinstance(specs, list):
        table["plugins"] = [str((path.parent / p).resolve())
                            if isinstance(p, str) and p.endswith(".py") else p for p in specs]


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = deep_update(base, {k: v for k, v in over.items() if k != "evaluate"})
    if "evaluate" in over:  # a table merges over one table; a list of grids replaces
        ev = over["evaluate"]
        if isinstance(ev, dict) and isinstance(base.get("evaluate"), dict):
            out["evaluate"] = deep_update(base["evaluate"], ev)
        else:
            out["evaluate"] = ev
    return out


# -- checking ------------------------------------------------------------------------------

def _names(path: Path, key: str, value: Any, registry: Registry) -> list[str]:
    vals = _list(path, key, value, str)
    for v in vals:
        try:
            registry.entry(v)
        except UnknownName as e:
            raise SuiteError(path, key, str(e)) from None
    return vals


def _list(path: Path, key: str, value: Any, typ: type) -> list[Any]:
    if not isinstance(value, list):
        raise SuiteError(path, key, f"must be a list, got {value!r}")
    if not value:
        raise SuiteError(path, key, "empty list; give at least one value")
    for v in value:
        ok = isinstance(v, typ) and not isinstance(v, bool) if typ is not float else (
            isinstance(v, int | float) and not isinstance(v, bool))
        if not ok:
            kind = {int: "an integer", float: "a number", str: "a name"}.get(
                typ, f"a {typ.__name__}")
            raise SuiteError(path, key, f"{v!r} is not {kind}")
    return [typ(v) for v in value]


def _positive_int(path: Path, key: str, value: Any, minimum: int = 1,
                  maximum: int = 1024) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise SuiteError(path, key, f"{value!r}: must be an integer >= {minimum}")
    if value > maximum:
        raise SuiteError(path, key, f"{value!r}: must be an integer <= {maximum}")
    return value


def _checked(path: Path, fn: Any, *args: Any) -> Any:
    """A check of ``mmbench.config`` as a ``SuiteError`` naming the file."""
    try:
        return fn(*args)
    except ConfigError as e:
        raise SuiteError(path, "", str(e)) from None


def _grid(path: Path, key: str, raw: Any, tasks: list[str]) -> EvalGrid:
    """One ``[evaluate]`` table: its values checked, then against each task's modalities."""
    if not isinstance(raw, dict):
        raise SuiteError(path, key, "must be a table")
    for k in raw:
        if k not in EVAL_DEFAULTS:
            raise SuiteError(path, f"{key}.{k}", f"unknown key; valid choices: "
                             f"{', '.join(EVAL_DEFAULTS)}")
    ev = {**EVAL_DEFAULTS, **raw}
    fams = ev["corruptions"]
    if fams != "all":
        fams = _names(path, f"{key}.corruptions", fams, CORRUPTIONS)
    mods = _list(path, f"{key}.mods", ev["mods"], int)
    persist = _list(path, f"{key}.persist", ev["persist"], int)
    for m in mods:
        _positive_int(path, f"{key}.mods", m, maximum=64)
    for k in persist:
        _positive_int(path, f"{key}.persist", k, maximum=PERSIST_MAX)
    _list(path, f"{key}.levels", ev["levels"], float)
    levels = _checked(path, check_levels, f"{key}.levels", ev["levels"])
    episodes = _positive_int(path, f"{key}.episodes", ev["episodes"], maximum=EPISODES_MAX)
    if ev["checkpoint"] not in CHECKPOINTS:
        raise SuiteError(path, f"{key}.checkpoint", f"'{ev['checkpoint']}'; valid choices: "
                         f"{', '.join(CHECKPOINTS)}")
    seed = _positive_int(path, f"{key}.eval_seed", ev["eval_seed"], 0, maximum=SEED_MAX)
    mraw = ev["modality"]
    modality = _list(path, f"{key}.modality", [mraw] if isinstance(mraw, str) else mraw, str)
    if any(mod != "any" for mod in modality) and mods != [1]:
        raise SuiteError(path, f"{key}.mods", f"{mods}: a named evaluate.modality is the "
                         "one modality corrupted; valid choices: [1]")
    adversary, budgets = _adversary(path, key, raw, ev, persist, fams)
    grid = EvalGrid(fams, mods, persist, levels, episodes, ev["checkpoint"], seed, modality,
                    adversary, budgets)
    for task in tasks:  # impossible combinations, before any work
        _check_grid_on(path, key, grid, task)
    return grid


def _probe_grid(path: Path, key: str, raw: Any, tasks: list[str]) -> ProbeGrid:
    """One ``[[probe]]`` table: its keys, then the evaluation grid's checks on the keys it
    shares with ``[evaluate]``, the horizon and the fitting seed."""
    if not isinstance(raw, dict):
        raise SuiteError(path, key, "must be a table")
    for k in raw:
        if k not in PROBE_DEFAULTS:
            raise SuiteError(path, f"{key}.{k}", f"unknown key; valid choices: "
                             f"{', '.join(PROBE_DEFAULTS)}")
    pr = {**PROBE_DEFAULTS, **raw}
    from mmbench.probe import HORIZON_MAX
    horizon = _positive_int(path, f"{key}.horizon", pr.pop("horizon"), maximum=HORIZON_MAX)
    fit = _positive_int(path, f"{key}.fit_seed", pr.pop("fit_seed"), 0, maximum=SEED_MAX)
    grid = _grid(path, key, {**pr, "persist": [1]}, tasks)
    if fit == grid.eval_seed:
        raise SuiteError(path, f"{key}.fit_seed", f"{fit}: the ridge is fitted on another "
                         f"evaluation seed than the probed one (eval_seed {grid.eval_seed}); "
                         "give a different one")
    return ProbeGrid(grid, horizon, fit)


def _adversary(path: Path, key: str, raw: dict[str, Any], ev: dict[str, Any],
               persist: list[int], fams: list[str] | str) -> tuple[list[str], list[int]]:
    """``adversary`` (a name or a list; ``none``: the random schedule) and ``budgets``."""
    from mmbench.adversary import ADVERSARIES, check_budgets, check_family
    araw = ev["adversary"]
    names = _list(path, f"{key}.adversary", [araw] if isinstance(araw, str) else araw, str)
    if names == ["none"]:
        if raw.get("budgets"):
            raise SuiteError(path, f"{key}.budgets", "budgets without an adversary; give "
                             f"adversary = one of {', '.join(ADVERSARIES.names())}")
        return names, []
    for n in names:
        if n not in ADVERSARIES:
            raise SuiteError(path, f"{key}.adversary", f"unknown adversary '{n}'; valid "
                             f"choices: {', '.join(ADVERSARIES.names())}")
    for n in names:
        for f in CORRUPTIONS.names() if fams == "all" else fams:
            try:
                check_family(n, f)
            except ValueError as e:
                raise SuiteError(path, f"{key}.adversary", str(e)) from None
    if "levels" in raw:
        raise SuiteError(path, f"{key}.levels", "an adversary spends budgets, not levels; "
                         "give budgets only")
    if persist != [1]:
        raise SuiteError(path, f"{key}.persist", f"{persist}: an adversary chooses every "
                         "corrupted step itself; valid choices: [1]")
    budgets = _list(path, f"{key}.budgets", ev["budgets"], int)
    try:
        return names, check_budgets(budgets)
    except ValueError as e:
        raise SuiteError(path, f"{key}.budgets", str(e).removeprefix("--budget ")) from None


def _check_budgets_fit(path: Path, runs: list[Config], grids: list[EvalGrid],
                       raw: Any) -> None:
    """Each grid's budgets within the episodes of every run it evaluates (``H - 1`` at
    most, ``evaluate.check_budget_fits``): refused at loading, before a run is trained."""
    from mmbench.evaluate import check_budget_fits, episode_length
    for i, grid in enumerate(grids):
        key = f"evaluate[{i}]" if isinstance(raw, list) else "evaluate"
        for cfg in runs:
            for b in grid.budgets:
                try:
                    check_budget_fits(b, episode_length(cfg), f"{cfg.task.name}:")
                except ValueError as e:
                    raise SuiteError(path, f"{key}.budgets", str(e)) from None


def _check_grid_on(path: Path, key: str, grid: EvalGrid, task: str) -> None:
    """Refuse a grid cell that ``task`` cannot have: a modality it lacks, a family that
    cannot corrupt the named modality, more modalities at once than it or the family has."""
    kinds = task_modalities(task)
    named = grid.corruptions != "all"
    for mod in grid.modality:
        if mod != "any" and mod not in kinds:
            raise SuiteError(path, f"{key}.modality", f"'{mod}' is not a modality of "
                             f"{task}; valid choices: any, {', '.join(kinds)}")
        able = families_for(kinds, 1, None if mod == "any" else mod)
        for f in (grid.corruptions if named and mod != "any" else []):
            if f not in able:
                raise SuiteError(path, f"{key}.modality", f"'{f}' cannot corrupt '{mod}' "
                                 f"({kinds[mod]}) of {task}")
    for m in grid.mods:
        if m > len(kinds):
            raise SuiteError(path, f"{key}.mods", f"{m} is more than the {len(kinds)} "
                             f"modalities of {task} ({', '.join(kinds)}); valid choices: "
                             f"{', '.join(str(i) for i in range(1, len(kinds) + 1))}")
        able = families_for(kinds, m)
        for f in (grid.corruptions if named else []):
            if f not in able:
                cands = CORRUPTIONS.get(f).candidates(kinds)
                raise SuiteError(path, f"{key}.corruptions", f"'{f}' at mods {m}: it can "
                                 f"corrupt only {len(cands)} modality of {task} "
                                 f"({', '.join(cands) or 'none'}); valid choices at mods "
                                 f"{m}: {', '.join(able)}")


def _resolved(path: Path, key: str, *overrides: dict[str, Any]) -> Config:
    try:
        return resolve(*overrides)
    except (ValueError, UnknownName) as e:
        raise SuiteError(path, key, str(e)) from None


def load_suite(path: Path | str, models: list[str] | None = None,
               seeds_only: list[int] | None = None) -> Suite:
    """Read, merge and check a suite; nothing is written and no run is started.
    ``models`` (``mmbench run --models``): these registered models in place of the suite's,
    with every other setting the suite's, e.g. a new model trained and evaluated exactly
    as a shipped reference's baselines were; ``seeds_only`` (``--seeds``): only the runs of
    these seeds (a slice of a long study, finished and committed before the next). The
    report gets them in its file name."""
    path = Path(path)
    spec, files = read_spec(path)
    s = _suite_table(path, spec)
    _load_plugins(path, s.get("plugins", []))
    name = str(s.get("name", path.stem))
    tasks = _names(path, "suite.tasks", s["tasks"], TASKS)
    suite_models = _names(path, "suite.models", s["models"], MODELS)
    _list(path, "suite.seeds", s.get("seeds", [0]), int)
    seeds = _checked(path, check_seeds, "suite.seeds", s.get("seeds", [0]))
    jobs = _positive_int(path, "suite.jobs", s.get("jobs", 1))
    seeds_by = _seeds_by_model(path, s, suite_models)
    report = Path(s.get("report", f"reports/{name}.md"))
    if models is None:
        models = suite_models
    else:
        models = _names(path, "--models", models, MODELS)
        report = report.with_name(f"{report.stem}--{'+'.join(models)}{report.suffix}")
    runs = _runs(path, spec, tasks, models, seeds, seeds_by)
    if seeds_only is not None:
        _checked(path, check_seeds, "--seeds", seeds_only)
        have = sorted({r.seed for r in runs})
        runs = [r for r in runs if r.seed in seeds_only]
        if not runs:
            raise SuiteError(path, "--seeds", f"{seeds_only}: no run of the suite has these "
                             f"seeds; valid choices: {', '.join(map(str, have))}")
        report = report.with_name(f"{report.stem}--s{'+'.join(map(str, seeds_only))}"
                                  f"{report.suffix}")
    raw = spec.get("evaluate", {})
    if isinstance(raw, list):
        if not raw:
            raise SuiteError(path, "evaluate", "empty list; give at least one [[evaluate]]")
        grids = [_grid(path, f"evaluate[{i}]", g, tasks) for i, g in enumerate(raw)]
    else:
        grids = [_grid(path, "evaluate", raw, tasks)]
    _check_budgets_fit(path, runs, grids, raw)
    gpr, gpc = (_gpus(path, s, k, d) for k, d in (("gpus_per_run", 1.0),
                                                  ("gpus_per_cell", 0.25)))
    stack = s.get("stack_seeds", False)
    if not isinstance(stack, bool):
        raise SuiteError(path, "suite.stack_seeds", f"{stack!r}: valid choices: true, false")
    praw = spec.get("probe", [])
    praw = [praw] if isinstance(praw, dict) else praw
    if not isinstance(praw, list):
        raise SuiteError(path, "probe", "must be a table or a list of [[probe]] tables")
    probes = [_probe_grid(path, f"probe[{i}]", g, tasks) for i, g in enumerate(praw)]
    return Suite(name, path, runs, grids, Path(s.get("out", f"runs/{name}")),
                 Path(s.get("results", f"results/{name}")),
                 report, jobs,
                 str(s.get("description", "")), gpr, gpc, files, stack, probes,
                 str(s.get("see_also", "")))


def _suite_table(path: Path, spec: dict[str, Any]) -> dict[str, Any]:
    """The ``[suite]`` table: known keys, the required ones, strings where strings go."""
    s = spec.get("suite", {})
    if not isinstance(s, dict):
        raise SuiteError(path, "suite", "must be a table")
    for k in s:
        if k not in SUITE_KEYS:
            raise SuiteError(path, f"suite.{k}", f"unknown key; valid choices: "
                             f"{', '.join(SUITE_KEYS)}")
    for k in ("tasks", "models"):
        if k not in s:
            raise SuiteError(path, f"suite.{k}", "missing; give a list of names")
    for k in ("out", "results", "report", "name", "description", "see_also"):
        if k in s and not isinstance(s[k], str):
            raise SuiteError(path, f"suite.{k}", f"{s[k]!r} is not a string")
    return s


def _load_plugins(path: Path, specs: Any) -> None:
    """``suite.plugins``: each file (relative to the suite file) or module, loaded."""
    from mmbench import plugins
    if specs == []:
        return
    for spec in _list(path, "suite.plugins", specs, str):
        try:
            plugins.load(spec)  # files: anchored to their suite file by read_spec
        except plugins.PluginError as e:
            raise SuiteError(path, "suite.plugins", str(e)) from None


def _gpus(path: Path, s: dict[str, Any], key: str, default: float) -> float:
    v = s.get(key, default)
    if not isinstance(v, int | float) or isinstance(v, bool) or not 0 < v <= 1024:
        raise SuiteError(path, f"suite.{key}", f"{v!r}: must be a finite number in (0, "
                         "1024] (e.g. 0.25)")
    return float(v)


def _seeds_by_model(path: Path, s: dict[str, Any], models: list[str]) -> dict[str, list[int]]:
    """``suite.seeds_by_model``: each named model's seeds (a model of the suite, a valid
    seed list)."""
    raw = s.get("seeds_by_model", {})
    if not isinstance(raw, dict):
        raise SuiteError(path, "suite.seeds_by_model", "must be a table of model = [seeds]")
    out = {}
    for model, seeds in raw.items():
        if model not in models:
            raise SuiteError(path, f"suite.seeds_by_model.{model}", "not in suite.models; "
                             f"valid choices: {', '.join(models)}")
        _list(path, f"suite.seeds_by_model.{model}", seeds, int)
        out[model] = _checked(path, check_seeds, f"suite.seeds_by_model.{model}", seeds)
    return out


def _runs(path: Path, spec: dict[str, Any], tasks: list[str], models: list[str],
          seeds: list[int], seeds_by: dict[str, list[int]] | None = None) -> list[Config]:
    """Every (variant, task, model, seed) run config of the suite, resolved (a model's
    seeds: ``seeds_by[model]`` where given, else ``seeds``)."""
    seeds_by = seeds_by or {}
    base = {k: spec[k] for k in OVERRIDE_SECTIONS if k in spec}
    variants = spec.get("variants", [{"name": ""}])
    if not isinstance(variants, list) or not variants:
        raise SuiteError(path, "variants", "empty list; give at least one [[variants]] table")
    runs, seen = [], set()
    for i, var in enumerate(variants):
        vname = var.get("name", "") if isinstance(var, dict) else None
        if not isinstance(vname, str):
            raise SuiteError(path, f"variants[{i}].name", "each [[variants]] needs a name")
        if vname in seen:
            raise SuiteError(path, f"variants[{i}].name", f"'{vname}' appears twice")
        seen.add(vname)
        over = {k: v for k, v in var.items() if k not in ("name", "models")}
        for k in over:
            if k not in OVERRIDE_SECTIONS:
                raise SuiteError(path, f"variants[{i}].{k}", f"unknown key; valid choices: "
                                 f"name, models, {', '.join(OVERRIDE_SECTIONS)}")
        where = f"variants[{i}]" if "variants" in spec else ""
        runs += [_resolved(path, where, base, over, {
            "task": {"name": task}, "model": {"name": model}, "seed": seed, "variant": vname})
            for task in tasks for model in _variant_models(path, i, var, models)
            for seed in seeds_by.get(model, seeds)]
    return runs


def _variant_models(path: Path, i: int, var: dict[str, Any], models: list[str]) -> list[str]:
    """The suite's models a variant trains (``models = [...]``: some only, e.g. trained
    with noise)."""
    if "models" not in var:
        return models
    listed = _names(path, f"variants[{i}].models", var["models"], MODELS)
    vmodels = [m for m in models if m in listed]
    if not vmodels:
        raise SuiteError(path, f"variants[{i}].models", f"none of {', '.join(listed)} "
                         f"is in suite.models; valid choices: {', '.join(models)}")
    return vmodels


# -- a suite's run tables, and suites by name ------------------------------------------------

#: the top-level keys that make a TOML file a suite rather than a file of run overrides
SUITE_MARKS = ("suite", "include", "variants")


def is_suite_spec(spec: dict[str, Any]) -> bool:
    return any(k in spec for k in SUITE_MARKS)


def run_tables(path: Path | str, variant: str | None = None
               ) -> tuple[list[dict[str, Any]], list[str]]:
    """What ``mmbench train --config SUITE`` trains like: the suite's run tables
    (``[task]``, ``[train]``, ``[sac]``, ``[model]``, ``[corruption]``, includes applied),
    then the named variant's over them (its name as the run's variant), as layers for
    ``resolve``; and the suite's tasks. A suite of variants needs one named (each of its
    runs is of a variant); its plugins are loaded, as ``mmbench run`` would."""
    path = Path(path)
    spec, _ = read_spec(path)
    s = _suite_table(path, spec)
    _load_plugins(path, s.get("plugins", []))
    tasks = _names(path, "suite.tasks", s["tasks"], TASKS)
    layers = [{k: spec[k] for k in OVERRIDE_SECTIONS if k in spec}]
    variants = spec.get("variants")
    if not variants:
        if variant:
            raise SuiteError(path, "variants", f"no variants; --set variant={variant} names "
                             "none (leave it out)")
        return layers, tasks
    names = [v.get("name", "") for v in variants if isinstance(v, dict)]
    if variant is None or variant not in names:
        what = "pick one" if variant is None else f"no variant '{variant}'"
        raise SuiteError(path, "variants", f"{what} with --set variant=<name>; valid "
                         f"choices: {', '.join(map(str, names))}")
    var = variants[names.index(variant)]
    over = {k: v for k, v in var.items() if k in OVERRIDE_SECTIONS}
    return [*layers, over, {"variant": variant}], tasks


#: the suites shipped inside the package (``suites/*.toml`` of the checkout, as package
#: data), found by name: ``mmbench run quickstart`` without a checkout
SHIPPED = "suites"


def shipped_suites() -> dict[str, Path]:
    """The suite files the package holds, by name (their file stem)."""
    from importlib import resources
    folder = Path(str(resources.files("mmbench") / SHIPPED))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))} if folder.is_dir() else {}


def find_suite(arg: Path | str) -> Path:
    """A suite argument as a file: a path that exists, else the name of a shipped suite
    (``quickstart``, ``quickstart.toml``); neither is one line naming the shipped ones."""
    path = Path(arg)
    if path.exists() or len(path.parts) > 1:
        return path
    shipped = shipped_suites()
    name = path.name.removesuffix(".toml")
    if name in shipped:
        return shipped[name]
    raise FileNotFoundError(f"suite '{arg}': no such file, nor a shipped suite; shipped: "
                            f"{', '.join(shipped) or 'none (an incomplete install)'}")
