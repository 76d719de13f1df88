"""The ``mmbench`` command line. Bad input gets one line naming the bad value and the
valid choices, exit code 2, and nothing written."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from typer.core import TyperGroup

from mmbench.config import Config, typed
from mmbench.progress import progress_bar
from mmbench.protocol import PAPER_LEVELS
from mmbench.registry import UnknownName

# typer vendors click; its exception classes, found from the ones typer exports
UsageError = typer.BadParameter.__mro__[1]
ClickException = typer.BadParameter.__mro__[2]


class OneLineErrors(TyperGroup):
    """Usage errors (an unknown option, a value that is not an integer) as the project's
    one line naming the option, exit 2, instead of click's usage box."""

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: Any = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        args = _hoist_global_options(sys.argv[1:] if args is None else list(args))
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except UsageError as e:
            if type(e).__name__ == "NoArgsIsHelpError":  # a bare command: its help, shown
                sys.exit(e.exit_code)
            where = f"{e.ctx.command_path}: " if e.ctx else ""
            hint = f" (see '{e.ctx.command_path} --help')" if e.ctx else ""
            typer.echo(f"error: {where}{e.format_message()}{hint}".replace("\n", " "),
                       err=True)
            sys.exit(2)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        except ClickException as e:
            typer.echo(f"error: {e.format_message()}", err=True)
            sys.exit(e.exit_code)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


#: options of every command, accepted before or after the command's name
GLOBAL_FLAGS = ("--quiet", "-q", "--verbose", "-v")
GLOBAL_VALUED = ("--plugin",)


def _hoist_global_options(args: list[str]) -> list[str]:
    """``mmbench train --plugin x.py`` read as ``mmbench --plugin x.py train``: the global
    options moved before the command (up to a ``--``), so every command takes them."""
    head, rest, i = [], [], 0
    while i < len(args):
        a = args[i]
        if a == "--":
            rest += args[i:]
            break
        if a in GLOBAL_FLAGS or a.split("=")[0] in GLOBAL_VALUED:
            take = 2 if a in GLOBAL_VALUED and i + 1 < len(args) else 1
            head += args[i:i + take]
            i += take
            continue
        rest.append(a)
        i += 1
    return head + rest


EXIT_CODES = ("Exit codes: 0 ok; 1 a unit or run failed (the rest ran; `mmbench status` "
              "names it); 2 bad input (a value, a name, a file, a plugin that does not load) "
              "or a fault (a full disk, a damaged file), one line on stderr. Colour follows "
              "NO_COLOR; output that is not a terminal gets plain progress lines, no escape "
              "codes or redraws.")
app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  cls=OneLineErrors, epilog=EXIT_CODES,
                  help="mmbench: robust multimodal state estimation benchmarks for RL.")
corruptions_app = typer.Typer(no_args_is_help=True, help="Inspect corruption families.")
app.add_typer(corruptions_app, name="corruptions")
console = Console(soft_wrap=True)  # result lines never hard-wrapped: logs and CI stay grep-able


def fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)  # plain: never wrapped, one line
    raise typer.Exit(2)


class _Guard:
    """Turn the project's input errors into ``fail``."""

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            return False
        if issubclass(et, (UnknownName, ValueError, FileNotFoundError)):
            fail(str(ev))
        if issubclass(et, OSError):  # a full or read-only disk, a path that is a file, ...
            where = f"{ev.filename}: " if getattr(ev, "filename", None) else ""
            fail(f"{where}{ev.strerror or ev}")
        return False


def _levels(text: str) -> list[float]:
    """``--levels``: distinct finite numbers in [0, 1], comma-separated, at least one."""
    try:
        levels = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        levels = []
    if not levels:
        fail(f"--levels '{text}' is not a comma-separated list of numbers in [0, 1]")
    bad = [x for x in levels if not 0.0 <= x <= 1.0]
    if bad:
        fail(f"--levels '{text}': level {bad[0]:g} outside [0, 1]")
    if len(set(levels)) != len(levels):
        twice = sorted({x for x in levels if levels.count(x) > 1})
        fail(f"--levels '{text}' repeats {', '.join(f'{x:g}' for x in twice)}")
    return levels


def _created_folders(path: Path) -> list[Path]:
    """The folders ``path.mkdir(parents=True)`` would create, deepest first."""
    missing, p = [], path.absolute()
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing


def _remove_made(folders: list[Path]) -> None:
    """Undo the folders a failed command made, and what it put in them: nothing in a
    folder this call created was there before it."""
    import shutil
    for f in sorted(folders, key=lambda f: -len(f.parts)):
        shutil.rmtree(f, ignore_errors=True)


def _remove_if_empty(folders: list[Path]) -> None:
    """Undo the folders a failed command created, where nothing else was put in them."""
    for f in folders:
        try:
            f.rmdir()
        except OSError:
            return


def _version(value: bool) -> None:
    if value:
        from mmbench.inventory import versions
        typer.echo("  ".join(f"{k} {v}" for k, v in versions().items()))
        raise typer.Exit(0)


@app.callback()
def _global(
    plugin: Annotated[list[str] | None, typer.Option(
        "--plugin", help="a plugin file (path/to/file.py) or module (dotted name) to load "
        "first; repeatable, and accepted after any command's name too")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress or "
                                        "informational lines; results and errors only")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="debug lines "
                                          "(plugins loaded, ...) on stderr")] = False,
    version: Annotated[bool, typer.Option(
        "--version", is_eager=True, callback=_version,
        help="mmbench's version and those of torch, gymnasium and mujoco")] = False,
) -> None:
    """Options every command takes (before or after its name)."""
    from mmbench import plugins
    from mmbench.progress import configure
    configure(quiet=quiet, verbose=verbose, console=console)
    with _Guard():
        for spec in plugin or []:
            plugins.load(spec)


JSON_HELP = "print JSON (one object) instead of text"


def _print_json(data: Any) -> None:
    import json
    sys.stdout.write(json.dumps(data, indent=2, default=str) + "\n")


@app.command("list")
def list_cmd(json_: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False) -> None:
    """Every registered task, corruption family and model, one line each (a plugin's
    marked with its package and version)."""
    from mmbench.inventory import listing

    data = listing()
    if json_:
        _print_json(data)
        return
    from rich.markup import escape

    out = Console(highlight=False, soft_wrap=True)  # what was asked for: never --quiet
    for title in ("tasks", "corruptions", "models"):
        out.print(f"[bold]{title}[/]")
        for e in data[title]:
            extra = ""
            if title == "corruptions":
                extra = f" [dim](applies to: {', '.join(e['kinds'])})[/]"
            if title == "models" and e["display"] != e["name"]:
                extra = f" [dim](report: {escape(e['display'])})[/]"
            if title == "models" and e["paper"]:
                extra += f" [dim]— follows {e['paper']}[/]"
            if e["plugin"]:
                extra += f" [dim]\\[plugin: {e['source']['package']} {e['source']['version']}][/]"
            out.print(f"  {e['name']:<28} {e['description']}{extra}", markup=True)


@app.command("config")
def config_cmd(
    task: Annotated[str | None, typer.Option(help="also list this task's parameters")] = None,
    model: Annotated[str | None, typer.Option(help="also list this model's own keys")] = None,
    json_: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False,
) -> None:
    """Every config key with its default and meaning (what --set and suite files accept),
    plugins' keys included."""
    from mmbench.inventory import config_listing

    with _Guard():
        data = config_listing(task, model)
    if json_:
        _print_json(data)
        return

    def show(key: str, default: object, doc: str = "") -> None:
        typer.echo(f"  {key:<32} {default!r:<14} {doc}".rstrip())

    typer.echo("run config (--set key=value, suite tables):")
    for k in data["run"]:
        show(k["key"], k["default"], k["doc"])
    typer.echo("model tables (model.<name>.<key>):")
    for rows in data["models"].values():
        for k in rows:
            show(k["key"], k["default"], k["doc"])
    typer.echo("task parameters (task.params.<key>, for the task named by task.name):")
    for name, rows in data["tasks"].items():
        for k in rows:
            show(f"{name}: {k['key']}", k["default"])
    typer.echo("corruption parameters (corruption.<family>.<key>; defaults of the mujoco "
               "table, mmbench/corruptions/params.py):")
    for rows in data["corruptions"].values():
        for k in rows:
            show(k["key"], k["default"])


@app.command()
def train(
    task: Annotated[str | None, typer.Option(
        help="registered task name (default: --config's, else pendulum-av)")] = None,
    model: Annotated[str | None, typer.Option(
        help="registered model name (default: --config's, else metricmm)")] = None,
    seed: Annotated[int | None, typer.Option(
        help="training seed (default: a run config.json's, else 0)")] = None,
    seeds: Annotated[str | None, typer.Option(
        help="several seeds in this process, e.g. 0,1,2: one run folder each, networks "
             "batched (vmap) where the model allows")] = None,
    stack: Annotated[bool | None, typer.Option(
        "--stack/--no-stack", help="--seeds as one vmapped stack, or one after another "
        "(default: stacked on CUDA, one after another on a CPU, where it is faster)")] = None,
    steps: Annotated[int | None, typer.Option(help="environment steps")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value override")] = None,
    config: Annotated[Path | None, typer.Option(
        help="train like these settings: a run's config.json (its whole config), a suite "
             "file (its task, train, sac, model and corruption tables; a variant's with "
             "--set variant=NAME) or a TOML file of overrides")] = None,
    out: Path = Path("runs"),
    progress: bool = True,
) -> None:
    """Train one (task, model, seed) run end to end with SAC (or one per ``--seeds``)."""
    from mmbench.io import check_output, remove_dead_temporaries
    from mmbench.train import preflight, run_id, run_status
    from mmbench.train import train as do_train

    with _Guard():
        cfg = _train_config(task, model, seed, steps, set_, config)
        seed_list = [cfg.seed] if seeds is None else _seeds(seeds)
        check_output(out, "--out")
        cfgs = [cfg.with_seed(s) for s in seed_list]
        for c in cfgs:  # a damaged or foreign run folder: refuse now
            run_status(out / run_id(c), c, verify=True)
        for c in cfgs:  # what killed attempts left (their processes are gone)
            remove_dead_temporaries(out / run_id(c))
        preflight(cfg)  # the task builds, the replay fits: before any folder or line
        created = _created_folders(out)
        try:
            if seeds is None:
                console.print(f"training [bold]{run_id(cfg)}[/] -> {out / run_id(cfg)}")
                run_dirs = [do_train(cfg, out, progress=progress, checked=True)]
            else:
                from mmbench.seedstack import train_seeds
                console.print(f"training [bold]{len(cfgs)}[/] seeds -> {out}")
                run_dirs = train_seeds(cfg, seed_list, out, progress=progress, stack=stack)
        except BaseException:
            _remove_if_empty(created)
            raise
    for run_dir in run_dirs:
        console.print(f"run folder: {run_dir}")


def _train_config(task: str | None, model: str | None, seed: int | None,
                  steps: int | None, sets: list[str] | None, config: Path | None) -> Config:
    """The run config of ``mmbench train``: defaults, the ``--config`` layers
    (``_config_layers``), ``--set`` values, then the options given, resolved and checked
    (the device included) before any folder exists. A task, model or seed not given is
    the config's, else pendulum-av, metricmm, 0."""
    from mmbench.agent import pick_device
    from mmbench.config import check_option, parse_sets
    from mmbench.resolve import resolve

    for name, value in (("--seed", seed), ("--steps", steps)):
        if value is not None:
            check_option(name, value)
    parsed = parse_sets(sets or [])
    layers, tasks = _config_layers(config, parsed.get("variant"))
    if task is None and len(tasks) > 1:
        raise ValueError(f"--config {config}: the suite trains {', '.join(tasks)}; name one "
                         "with --task")
    cli: dict[str, Any] = {}
    if task is not None or tasks:
        cli["task"] = {"name": task or tasks[0]}
    if model is not None:
        cli["model"] = {"name": model}
    if seed is not None:
        cli["seed"] = seed
    if steps is not None:
        cli["train"] = {"steps": steps}
    cfg = resolve({"task": {"name": "pendulum-av"}, "model": {"name": "metricmm"}},
                  *layers, parsed, cli)
    pick_device(cfg.train.device)
    return cfg


def _config_layers(config: Path | None, variant: Any = None
                   ) -> tuple[list[dict[str, Any]], list[str]]:
    """``train --config``'s layers of settings and the tasks it names: a run's
    ``config.json`` (its whole resolved config: the same run again, or another model
    ``--model`` trained like it), a suite file (``suite.loader.run_tables``) or a TOML file
    of overrides. Read as data and checked by ``resolve`` like any other layer."""
    import json
    import tomllib

    from mmbench.io import read_text
    from mmbench.suite.loader import is_suite_spec, run_tables

    if config is None:
        return [], []
    if not config.is_file():
        raise FileNotFoundError(f"config file '{config}' not found")
    text = read_text(config)
    if config.suffix == ".json":
        try:
            meta = json.loads(text)
        except ValueError as e:
            raise ValueError(f"{config}: not valid JSON ({e})") from None
        if not (isinstance(meta, dict) and isinstance(meta.get("config"), dict)):
            raise ValueError(f"{config}: not a run's config.json (no \"config\" table); "
                             "give a run folder's config.json, a suite or a TOML file")
        return [meta["config"]], []
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{config}: not valid TOML ({e})") from None
    if is_suite_spec(spec):
        return run_tables(config, None if variant is None else str(variant))
    return [spec], []


def _seeds(text: str) -> list[int]:
    """``--seeds``: distinct integers in the seed range, comma-separated, at least one."""
    from mmbench.config import SEED_MAX, ConfigError, check_seeds
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        seeds = []
    if not seeds:
        fail(f"--seeds '{text}' is not a comma-separated list of integers in [0, {SEED_MAX}]")
    try:
        return check_seeds("--seeds", seeds)
    except ConfigError as e:
        fail(str(e))
    return seeds


@app.command()
def evaluate(
    runs: Annotated[list[Path], typer.Argument(help="run folders")],
    corruption: Annotated[str, typer.Option(help="family name, or 'all'")] = "gaussian",
    mods: Annotated[int, typer.Option(help="modalities corrupted at once")] = 1,
    levels: Annotated[str, typer.Option(help="per-step corruption probabilities")] =
        ",".join(f"{x:g}" for x in PAPER_LEVELS),
    episodes: int = 50,
    persist: Annotated[int, typer.Option(help="an event holds K consecutive steps")] = 1,
    checkpoint: Annotated[str, typer.Option(help="best | final")] = "best",
    results: Annotated[Path, typer.Option(help="results folder (Parquet)")] = Path("results"),
    eval_seed: int = 0,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="corruption parameter, e.g. corruption.gaussian.sigma=10, or a run-time "
        "setting: train.threads, train.device")] = None,
    device: str | None = None,
    modality: Annotated[str, typer.Option(
        help="corrupt only this modality (e.g. depth); 'any': draw --mods of them")] = "any",
    record: Annotated[int, typer.Option(
        help="film the first N episodes of each corrupted level, beside the Parquet")] = 0,
    adversary: Annotated[str | None, typer.Option(
        help="a budgeted adversary instead of the random schedule: random | action | "
             "critic | pgd (gaussian only) (docs/adversary.md)")] = None,
    budget: Annotated[str | None, typer.Option(
        help="with --adversary: corrupted steps per episode, e.g. 5,20,50")] = None,
    overlap: Annotated[bool, typer.Option(help="levels (or batches) take turns: one's "
        "forward on a 2nd thread, another's env steps (docs/concepts.md)")] = False,
    ctx: typer.Context = None,  # type: ignore[assignment]
) -> None:
    """Evaluate trained runs under a corruption family at each level, or against a
    budgeted adversary at each budget."""
    from mmbench.io import check_output

    lv = _levels(levels)
    if record < 0:
        fail(f"--record {record}: must be >= 0 (0: no films)")
    budgets = _adversary_options(ctx, adversary, budget, record)
    with _Guard():  # every request checked against every run before the first episode
        set_, device = _runtime_options(set_, device)
        over = _evaluate_overrides(runs, corruption, set_, episodes=episodes,
                                   persist=persist, eval_seed=eval_seed, mods=mods)
        plan = _evaluation_plan(runs, corruption, mods, lv, episodes, persist, modality,
                                over, checkpoint, eval_seed, device, adversary, budgets)
        created = _created_folders(results)
        check_output(results, "--results")
        try:
            frames = _run_plan(plan, results, checkpoint, eval_seed, device, record,
                               episodes if budgets else len(lv) * episodes, overlap)
        except BaseException:
            _remove_if_empty(created)  # a folder this call made and could not fill
            raise
    _print_cells(frames, mods, modality, adversary if budgets else None)
    console.print(f"results in {results}/")


def _print_cells(frames: list[Any], mods: int, modality: str, adversary: str | None) -> None:
    """Each cell's line: the robustness curve, or an adversary's mean return at its
    budget; and the canary's warnings on stderr."""
    from mmbench.evaluate import canary_warnings, summary
    on = "" if modality == "any" else f", on {modality} only"
    for r, f, df in frames:
        if adversary is not None:  # one cell per budget
            b, mean = int(df["budget"].iloc[0]), float(df["return"].mean())
            console.print(f"{r.name} {f} (mods {mods}{on}), {adversary} adversary at budget "
                          f"{b}: {mean:.1f}", highlight=False)
        else:
            curve = "  ".join(f"{row.level:g}: {row.mean:.1f}"
                              for row in summary(df).itertuples())
            console.print(f"{r.name} {f} (mods {mods}{on}): {curve}", highlight=False)
        for line in canary_warnings(df):
            typer.echo(f"warning: {line}", err=True)


def _adversary_options(ctx: Any, adversary: str | None, budget: str | None,
                       record: int) -> list[int]:
    """``--adversary`` and ``--budget`` checked together, before any work: the budgets
    (none without an adversary)."""
    from mmbench.adversary import ADVERSARIES, parse_budgets

    if adversary is None:
        if budget is not None:
            fail(f"--budget {budget} needs --adversary; valid choices: "
                 f"{', '.join(ADVERSARIES.names())}")
        return []
    with _Guard():
        ADVERSARIES.entry(adversary)
        if budget is None:
            fail(f"--adversary {adversary} needs --budget (corrupted steps per episode, "
                 "e.g. --budget 5,20,50)")
        budgets = parse_budgets(budget)
    source = ctx.get_parameter_source("levels") if ctx is not None else None
    if source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP"):
        fail("--levels with --adversary: an adversary spends a budget, not a probability; "
             "give --budget only")
    if record:
        fail(f"--record {record} with --adversary: films are of the random schedule's "
             "episodes; valid choices with --adversary: 0")
    return budgets


def _run_plan(plan: list[tuple[Path, Any]], results: Path, checkpoint: str, eval_seed: int,
              device: str | None, record: int, per_cell: int,
              overlap: bool = False) -> list[tuple[Path, str, Any]]:
    """Every cell of the plan, one Evaluator per run; the task's envs stay open from cell
    to cell (a GL context each on MuJoCo and Fetch)."""
    from mmbench.evaluate import EnvPool, Evaluator

    with progress_bar(console=console) as bar, EnvPool() as pool:
        t = bar.add_task("episodes", total=len(plan) * per_cell)
        evs = {r: Evaluator(r, checkpoint, eval_seed, device, results=results, pool=pool,
                            on_episode=lambda: bar.advance(t), record=record,
                            overlap=overlap)
               for r in dict(plan)}
        for r, cell in plan:  # every cell refused before the first is played
            evs[r].check(cell)
        frames = []
        for r, cell in plan:
            bar.update(t, description=f"{r.name} {cell.corruption}")
            frames.append((r, cell.corruption, evs[r].evaluate(cell)))
    return frames


def _evaluate_overrides(runs: list[Path], corruption: str, sets: list[str] | None,
                        **options: int) -> dict[str, Any] | None:
    """The integer options in their ranges, the family known, and the ``--set``
    corruption parameters checked against each run's task suite."""
    from mmbench.config import check_option, parse_sets
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.evaluate import load_run
    from mmbench.resolve import check_corruption_table
    from mmbench.tasks import task_suite

    for name, value in options.items():
        check_option(f"--{name.replace('_', '-')}", value)
    if corruption != "all":
        CORRUPTIONS.entry(corruption)
    parsed = parse_sets(sets or [])
    from mmbench.config import _dotted
    for key, value in _dotted({k: v for k, v in parsed.items() if k != "corruption"}).items():
        raise _training_key(key, value)
    over = parsed.get("corruption")
    if over is not None:
        for r in runs:
            check_corruption_table(task_suite(typed(load_run(r)["config"]).task.name), over)
    return over


#: ``--set`` keys of the run config that ``evaluate`` / ``record`` take: where and how
#: fast it runs, never what is computed (a result row is the same under any of them)
RUNTIME_SETS = ("train.threads", "train.device")


def _training_key(key: str, value: Any) -> ValueError:
    """The refusal of a ``--set`` key that ``evaluate`` / ``record`` do not take."""
    return ValueError(f"--set {key}={value!r}: a training setting is the run's own (it "
                      "changes what was trained and so the results); evaluate takes "
                      f"corruption.<family>.<key> and the run-time {', '.join(RUNTIME_SETS)}")


def _runtime_options(sets: list[str] | None, device: str | None
                     ) -> tuple[list[str], str | None]:
    """The ``--set train.*`` values of ``evaluate`` / ``record`` taken out of ``sets``:
    ``train.threads`` applied to this process (torch's CPU threads; 0: its default),
    ``train.device`` returned as the device (``--device`` wins where both agree, a
    disagreement is refused). Any other training key is refused in one line saying why.
    The other ``--set`` values, and the device."""
    from mmbench.config import _dotted, check_section, parse_sets
    rest, train = [], []
    for item in sets or []:
        (train if item.strip().startswith("train.") else rest).append(item)
    if not train:
        return rest, device
    for key, value in _dotted(parse_sets(train)).items():
        if key not in RUNTIME_SETS:
            raise _training_key(key, value)
    runtime = parse_sets(train)["train"]
    check_section(Config, {"train": runtime})
    if "device" in runtime:
        if device is not None and device != runtime["device"]:
            raise ValueError(f"--device {device} and --set train.device="
                             f"{runtime['device']}: give one")
        device = str(runtime["device"])
    if runtime.get("threads"):
        import torch
        torch.set_num_threads(int(runtime["threads"]))
    return rest, device


def _evaluation_plan(runs: list[Path], corruption: str, mods: int, levels: list[float],
                     episodes: int, persist: int, modality: str,
                     over: dict[str, Any] | None, checkpoint: str, eval_seed: int,
                     device: str | None, adversary: str | None = None,
                     budgets: list[int] | None = None) -> list[tuple[Path, Any]]:
    """(run, cell) for every family asked of every run, each checked (``all``: the
    families that can corrupt ``mods`` of the run's modalities, or the named one); with
    an adversary, one cell per budget."""
    from mmbench.corruptions.registry import families_for
    from mmbench.evaluate import Cell, Evaluator

    plan = []
    for r in runs:
        ev = Evaluator(r, checkpoint, eval_seed, device)
        kinds = ev.meta["modalities"]
        fams = [corruption]
        if corruption == "all":
            fams = list(families_for(kinds, mods))
            if not fams:
                raise ValueError(f"--mods {mods}: no corruption family can corrupt {mods} "
                                 f"modalities of {r}")
            if modality in kinds:  # the families that apply to it (one it lacks: the
                fams = [f for f in fams if f in families_for(kinds, 1, modality)]  # check)
        for f in fams:
            for b in budgets or [None]:
                cell = Cell(f, mods, tuple(levels), episodes, persist, modality, over,
                            adversary if budgets else None, b)
                ev.check(cell)
                plan.append((r, cell))
    return plan


@app.command()
def probe(
    runs: Annotated[list[Path], typer.Argument(help="run folders")],
    corruption: Annotated[str, typer.Option(help="family name, or 'all'")] = "gaussian",
    mods: Annotated[int, typer.Option(help="modalities corrupted at once")] = 1,
    modality: Annotated[str, typer.Option(
        help="corrupt only this modality; 'any': draw --mods of them")] = "any",
    levels: Annotated[str, typer.Option(help="per-step corruption probabilities")] = "0,0.5",
    episodes: Annotated[int, typer.Option(help="episodes per level (and fitted on)")] = 10,
    horizon: Annotated[int, typer.Option(
        help="largest step distance of the pairs of the distance fidelity")] = 10,
    eval_seed: Annotated[int, typer.Option(help="evaluation seed probed")] = 0,
    fit_seed: Annotated[int, typer.Option(
        help="evaluation seed of the clean episodes the state ridge is fitted on")] = 1,
    results: Annotated[Path, typer.Option(
        help="results folder: cells go to its probe/ sub-folder")] = Path("results"),
    checkpoint: Annotated[str, typer.Option(help="best | final")] = "best",
    device: str | None = None,
) -> None:
    """Probe trained runs' latents on clean and corrupted episodes (those evaluate plays):
    distance fidelity, corruption detection, fusion weights, state decodability."""
    from mmbench.config import SEED_MAX, check_option, check_value
    from mmbench.io import check_output
    from mmbench.probe import summary

    lv = _levels(levels)
    with _Guard():  # every request checked against every run before the first episode
        for name, value in (("--episodes", episodes), ("--eval-seed", eval_seed),
                            ("--mods", mods)):
            check_option(name, value)
        check_value("--fit-seed", fit_seed, int, {"ge": 0, "le": SEED_MAX})
        plan = _probe_plan(runs, corruption, mods, modality, lv, episodes, horizon,
                           eval_seed, fit_seed, checkpoint, device, results)
        created = _created_folders(results / "probe")  # its cells' folder too, deepest first
        check_output(results, "--results")
        try:
            frames = _run_probes(plan, len(lv) + 1, episodes)
        except BaseException:
            _remove_if_empty(created)
            raise
    for r, f, df in frames:
        s = summary(df)
        console.print(f"{r.name} {f}:", highlight=False)
        console.print("  level  spearman  |dz|  auroc  w_corrupt  w_clean  r2  return",
                      highlight=False)
        for x in s.itertuples():
            console.print(f"  {x.level:<5g}  {x.spearman:8.3f}  {x.step_norm_mean:.3g}  "
                          f"{x.auroc:5.3f}  {x.weight_corrupted:9.3f}  {x.weight_clean:7.3f}  "
                          f"{x.r2:.3f}  {x.mean_return:.1f}", highlight=False)
    console.print(f"probe cells in {results}/probe/")


def _probe_plan(runs: list[Path], corruption: str, mods: int, modality: str,
                levels: list[float], episodes: int, horizon: int, eval_seed: int,
                fit_seed: int, checkpoint: str, device: str | None, results: Path
                ) -> list[tuple[Path, Any, Any]]:
    """(run, prober, probe cell) for every family asked of every run, each checked."""
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.corruptions.registry import families_for
    from mmbench.probe import ProbeCell, Prober

    if corruption != "all":
        CORRUPTIONS.entry(corruption)
    plan = []
    for r in runs:
        pr = Prober(r, checkpoint, eval_seed, fit_seed, device, results=results)
        kinds = pr.ev.meta["modalities"]
        fams = [corruption]
        if corruption == "all":
            fams = list(families_for(kinds, mods))
            if modality in kinds:
                fams = [f for f in fams if f in families_for(kinds, 1, modality)]
            if not fams:
                raise ValueError(f"--mods {mods}: no corruption family can corrupt {mods} "
                                 f"modalities of {r}")
        for f in fams:
            pc = ProbeCell(f, mods, tuple(levels), episodes, modality, horizon)
            pr.check(pc)
            plan.append((r, pr, pc))
    return plan


def _run_probes(plan: list[tuple[Path, Any, Any]], rollouts: int, episodes: int
                ) -> list[tuple[Path, str, Any]]:
    from mmbench.evaluate import EnvPool

    with progress_bar(console=console) as bar, EnvPool() as pool:
        t = bar.add_task("episodes", total=len(plan) * rollouts * episodes)
        frames = []
        for r, pr, pc in plan:
            pr.ev.pool = pool
            pr.on_episode = lambda: bar.advance(t)
            bar.update(t, description=f"{r.name} {pc.corruption}")
            frames.append((r, pc.corruption, pr.probe(pc)))
    return frames


@app.command()
def report(
    results: Annotated[list[Path] | None, typer.Option(
        help="results folder, Parquet file or bundle (.tar.gz); repeat to report several "
             "side by side")] = None,
    format: Annotated[str, typer.Option(help="markdown | latex | html")] = "markdown",
    out: Annotated[Path | None, typer.Option(help="write here instead of stdout")] = None,
    figures: Annotated[Path | None, typer.Option(
        help="folder for the figures (PNG and PDF)")] = None,
    compare: Annotated[str | None, typer.Option(
        help="'published': ours next to the paper's numbers, cell by cell")] = None,
    standalone: Annotated[bool, typer.Option(
        help="LaTeX: a whole document that compiles")] = False,
    runs: Annotated[Path | None, typer.Option(
        help="folder searched for run folders (log.csv): learning curves, the cost table "
             "and the return-against-cost figure (a bundle carries its runs' costs)")] = None,
    published_selection: Annotated[str, typer.Option(
        help="top3: ours and the paper's each as their best 3 seeds (as the authors' "
             "make_tables.py kept) | all: every seed of ours, the paper's as 5-seed means")]
        = "top3",
    with_: Annotated[list[Path] | None, typer.Option(
        "--with", help="a shipped reference bundle whose models are reported beside "
                       "--results, paired by seed on the same corruption streams, once "
                       "every setting but the model is checked equal; repeatable")] = None,
) -> None:
    """The paper's tables, statistics, claims and figures from the results store."""
    from mmbench.report import check_options
    from mmbench.report.probe import probe_figures

    sources = results or [Path("results")]
    with _Guard():  # everything is checked and made before anything is written
        check_options(format, compare, published_selection)
        if runs is not None and not runs.is_dir():
            raise FileNotFoundError(f"--runs '{runs}' is not a folder")
        _check_report_outputs(out, figures)
        df, probe, source = _report_sources(sources)
        if with_:
            from mmbench.reference import with_reference
            if df is None:
                raise ValueError("--with: --results holds no result rows to compare")
            df, notes = with_reference(df, sources, runs, with_)
            source += " with the reference " + ", ".join(map(str, with_))
            source += "".join(f" ({n})" for n in notes)
        # the folders this call makes, removed again (with what it put in them) on failure
        made = (_created_folders(out.parent) if out is not None else []) + (
            _created_folders(figures) if figures is not None else [])
        try:
            fig_dir = figures if format == "html" else None
            text = _report_text(df, probe, sources, source, format, compare, standalone,
                                published_selection, runs, fig_dir, with_ or [])
            paths = _write_report(text, df, out, figures, runs, format)
            if probe is not None and figures is not None and format != "html":
                paths += probe_figures(probe, figures)
        except BaseException:
            _remove_made(made)
            raise
    if out is None:
        sys.stdout.write(text)
    else:
        console.print(f"report: {out}")
    for p in paths:
        console.print(f"figure: {p}", highlight=False)


def _report_sources(sources: list[Path]) -> tuple[Any, Any, str]:
    """The result rows (None where there are probe cells only), the probe's cells beside
    them, and how the report's header names where they came from."""
    from mmbench.bundle import is_bundle, load_sources
    from mmbench.report.probe import load_probe
    probe = load_probe(sources)  # mmbench probe's cells, beside the results
    try:
        df = load_sources(sources)
    except FileNotFoundError:
        if probe is None:
            raise
        df = None  # probe cells only
    # films are looked for beside one results folder, never beside a bundle
    source = (str(sources[0]) if len(sources) == 1 and not is_bundle(sources[0])
              else ", ".join(map(str, sources)) + " (side by side)" * (len(sources) > 1))
    return df, probe, source


def _report_text(df: Any, probe: Any, sources: list[Path], source: str, format: str,
                 compare: str | None, standalone: bool, selection: str, runs: Path | None,
                 fig_dir: Path | None, references: list[Path] | None = None) -> str:
    """The whole report in ``format``: the results' (with the runs' costs, a bundle's
    included) and the probe's section, or the probe's alone."""
    from mmbench.bundle import cost_runs
    from mmbench.report import render
    from mmbench.report.probe import probe_only, with_probe
    if df is None:
        return probe_only(probe, format, source, standalone, fig_dir)
    import tempfile

    from mmbench.bundle import unpack_films
    from mmbench.report.load import is_bundle
    with tempfile.TemporaryDirectory() as tmp:
        # one bundle's HTML page shows the films it packed (verified, unpacked here)
        films = (unpack_films(sources[0], Path(tmp)) if format == "html"
                 and len(sources) == 1 and is_bundle(sources[0]) else None)
        return with_probe(render(df, format, compare_with=compare, standalone=standalone,
                                 selection=selection, runs=runs, source=source,
                                 figures_dir=fig_dir, films_dir=films,
                                 cost_runs=cost_runs(sources) + [
                                     r for ref in references or [] for r in cost_runs([ref])]),
                          probe, format, fig_dir)


def _check_report_outputs(out: Path | None, figures: Path | None) -> None:
    from mmbench.io import check_output
    if out is not None:
        check_output(out, "--out", "file")
    if figures is not None:
        check_output(figures, "--figures")
        if out is not None and out.absolute() == figures.absolute():
            raise ValueError(f"--out {out} and --figures {figures}: the same path")


def _write_report(text: str, df: Any, out: Path | None, figures: Path | None,
                  runs: Path | None, format: str) -> list[Path]:
    """The page and the figures, each to a temporary name then renamed, so a failed
    write leaves the previous report whole; what killed attempts left is removed. The
    figure paths."""
    from mmbench.io import atomic_write_text, remove_dead_temporaries
    from mmbench.report import figures as make_figures

    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_dead_temporaries(out.parent)
        atomic_write_text(out, text)
    if figures is None:
        return []
    if format != "html":  # the HTML page made its own, beside it
        remove_dead_temporaries(figures)
        return [] if df is None else make_figures(df, figures, runs)  # None: probe only
    return sorted(figures.glob("*.png")) + sorted(figures.glob("*.pdf"))


@app.command()
def run(
    suite: Annotated[Path, typer.Argument(
        help="suite TOML file, or the name of a shipped one (e.g. quickstart)")],
    jobs: Annotated[int | None, typer.Option(help="parallel worker processes (local)")] = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="print the grid, what is done and left, and its estimated cost; "
                          "run nothing")] = False,
    backend: Annotated[str, typer.Option(help="local | ray")] = "local",
    address: Annotated[str | None, typer.Option(
        help="Ray cluster address (--backend ray; default: RAY_ADDRESS or a local "
             "instance)")] = None,
    models: Annotated[str | None, typer.Option(
        help="comma-separated models in place of the suite's, every other setting the "
             "suite's (a new model run like a shipped reference's baselines)")] = None,
    seeds: Annotated[str | None, typer.Option(
        help="comma-separated seeds: only the suite's runs of these (a slice of a long "
             "study, finished and committed before the next)")] = None,
) -> None:
    """Run a whole suite: train, evaluate, report (skipping what is done, resuming what
    was interrupted; two runners of one suite share the work)."""
    from mmbench.config import check_option
    from mmbench.suite import SuiteFailed, dry_run_text, run_suite
    from mmbench.suite.loader import find_suite

    with _Guard():
        suite = find_suite(suite)
        if jobs is not None:
            check_option("--jobs", jobs)
        names = None if models is None else [m.strip() for m in models.split(",")]
        picked = None if seeds is None else _seeds(seeds)
        if dry_run:
            sys.stdout.write(dry_run_text(suite, names, picked))
            return
        try:
            report_path = run_suite(suite, jobs, console, backend, address, names, picked)
        except SuiteFailed as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(1) from None
    sys.stdout.write(report_path.read_text())  # unwrapped: tables stay tables
    console.print(f"[bold]report:[/] {report_path} (LaTeX: {report_path.with_suffix('.tex')}, "
                  f"figures: {report_path.with_suffix('')}/)")


@app.command()
def status(suite: Annotated[Path, typer.Argument(
               help="suite TOML file, or the name of a shipped one")],
           json_: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False) -> None:
    """What of a suite is done, running (who, since when), failed (the error's last
    lines) and left; starts nothing."""
    from mmbench.suite import status_text
    from mmbench.suite.loader import find_suite
    from mmbench.suite.runner import status_data

    with _Guard():
        suite = find_suite(suite)
        if json_:
            _print_json(status_data(suite))
        else:
            sys.stdout.write(status_text(suite))


@app.command("check-plugin")
def check_plugin(
    name: Annotated[str, typer.Argument(help="a registered task, model or corruption family")],
    task: Annotated[list[str] | None, typer.Option(
        help="a family: the tasks to run it on (default: pendulum-av and plugin tasks)")]
        = None,
    json_: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False,
) -> None:
    """The contract checks the built-ins pass (mmbench.contracts), run on NAME: exit 0 if
    all pass, 1 if one fails."""
    from mmbench import contracts, plugins
    from mmbench.tasks import TASKS

    with _Guard():
        for t in task or []:
            TASKS.entry(t)
        if not plugins.find(name):
            raise ValueError(plugins.not_found(name))
        outcomes = contracts.check(name, task)
    if json_:
        _print_json([o.__dict__ for o in outcomes])
    else:
        for o in outcomes:
            detail = f": {o.detail}" if o.detail else ""
            typer.echo(f"{o.status:<5} {o.kind} {o.subject}: {o.check}{detail}")
    if any(o.status == "fail" for o in outcomes):
        raise typer.Exit(1)


@corruptions_app.command("preview")
def preview(
    task: Annotated[str, typer.Option(help="registered task name")] = "pendulum-av",
    out: Path = Path("corruptions.png"),
    seed: int = 0,
    set_: Annotated[list[str] | None, typer.Option("--set", help="task.params.k=v")] = None,
) -> None:
    """One grid image: image modalities x (clean + each family that applies)."""
    from mmbench.config import check_option, parse_sets
    from mmbench.corruptions.preview import preview as do_preview
    from mmbench.io import check_output
    from mmbench.resolve import TASK_PARAMS, check_params
    from mmbench.tasks import TASKS, task_parameters

    with _Guard():
        TASKS.entry(task)
        check_option("--seed", seed)
        sets = parse_sets(set_ or [])
        task_sets = sets.get("task", {})  # no --set at all: the task's defaults
        params = task_sets.get("params", {}) if isinstance(task_sets, dict) else None
        if params is None or set(sets) - {"task"} or set(sets.get("task", {})) - {"params"}:
            raise ValueError("--set: corruptions preview takes task.params.<key>=<value> only")
        check_params("task.params", params, task_parameters(task), TASK_PARAMS)
        check_output(out, "--out", "file")
        path = do_preview(task, out, seed=seed, task_params=params)
    console.print(f"preview: {path}")


@app.command("record")
def record_cmd(
    run: Annotated[Path, typer.Argument(help="run folder")],
    corruption: Annotated[str, typer.Option(help="family name")] = "gaussian",
    level: Annotated[float, typer.Option(help="per-step corruption probability")] = 0.5,
    mods: Annotated[int, typer.Option(help="modalities corrupted at once")] = 1,
    modality: Annotated[str, typer.Option(
        help="corrupt only this modality (e.g. depth); 'any': draw --mods of them")] = "any",
    persist: Annotated[int, typer.Option(help="an event holds K consecutive steps")] = 1,
    checkpoint: Annotated[str, typer.Option(help="best | final")] = "best",
    eval_seed: int = 0,
    episode: Annotated[int, typer.Option(help="the evaluation episode to film")] = 0,
    episodes: Annotated[int, typer.Option(
        help="the cell's episodes, as evaluated (the batch the episode is played in)")] = 50,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="corruption parameter, e.g. corruption.gaussian.sigma=10")] = None,
    device: str | None = None,
    panel: Annotated[int, typer.Option(help="pixels per panel side (16 to 512)")] = 96,
    out: Annotated[Path, typer.Option(help="video file: .mp4, or .gif")] = Path("episode.mp4"),
) -> None:
    """Film one evaluation episode as the policy received it: each modality clean beside
    received, corrupted steps on a timeline, the step's reward and the return; the same
    paired episode `evaluate` scores (MP4, or GIF for a .gif name or without ffmpeg)."""
    from mmbench.evaluate import Cell, Evaluator
    from mmbench.io import check_output
    from mmbench.record import check_out

    if not 0.0 <= level <= 1.0:
        fail(f"--level {level:g} outside [0, 1]")
    if not 16 <= panel <= 512:
        fail(f"--panel {panel}: must be 16 to 512 pixels")
    with _Guard():
        if corruption == "all":
            raise ValueError("--corruption all: a film is of one family; name it")
        set_, device = _runtime_options(set_, device)
        over = _evaluate_overrides([run], corruption, set_, episodes=episodes,
                                   persist=persist, eval_seed=eval_seed, mods=mods)
        check_out(out)
        check_output(out, "--out", "file")
        ev = Evaluator(run, checkpoint, eval_seed, device)
        cell = Cell(corruption, mods, (level,), episodes, persist, modality, over)
        made = _created_folders(out.parent)
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            res = ev.record(cell, episode, out, panel)
        except BaseException:
            _remove_if_empty(made)
            raise
    console.print(f"episode {episode} at level {level:g}: return {res['return']:.1f} over "
                  f"{res['length']} steps; corrupted steps {res['corrupted']}, differing "
                  f"from the clean observation {res['differed']}", highlight=False)
    console.print(f"film: {res['path']}", highlight=False)


@app.command("bundle")
def bundle_cmd(
    source: Annotated[Path, typer.Argument(help="suite TOML file, results folder or "
                                                  "Parquet file")],
    out: Annotated[Path, typer.Option(help="the bundle to write (.tar.gz)")],
    runs: Annotated[Path | None, typer.Option(
        help="folder searched for the run folders (a suite's own out by default)")] = None,
) -> None:
    """Results, resolved run configs, versions, git commit, machine and checksums as one
    archive, for ``report --results`` elsewhere."""
    from mmbench.bundle import write_bundle
    from mmbench.io import check_output

    with _Guard():
        if runs is not None and not runs.is_dir():
            raise FileNotFoundError(f"--runs '{runs}' is not a folder")
        check_output(out, "--out", "file")
        manifest = write_bundle(source, out, runs)
    n_cfg = len(manifest["runs"]) - len(manifest["runs_without_config"])
    console.print(f"bundle: {out} ({len(manifest['files'])} files; {n_cfg} of "
                  f"{len(manifest['runs'])} run configs; commit {manifest['git_commit']})",
                  highlight=False)


@app.command("unbundle")
def unbundle_cmd(
    bundles: Annotated[list[Path], typer.Argument(help="verified bundles (.tar.gz)")],
    results: Annotated[Path, typer.Option(help="the results folder to write the cells into "
                                              "(a suite's suite.results)")],
) -> None:
    """A bundle's result and probe cells into a results folder, so that ``mmbench run``
    of the suite that made them trains none of their runs (a study resumed from what was
    committed); cells already there are kept."""
    from mmbench.io import check_output
    from mmbench.reference import extract

    with _Guard():
        check_output(results, "--results")
        for b in bundles:
            if not b.is_file():
                raise FileNotFoundError(f"bundle '{b}': no such file")
        for b in bundles:
            n = extract(b, results)
            console.print(f"{b}: {n['written']} cell(s) written, {n['kept']} already there "
                          f"(kept) -> {results}", highlight=False)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
