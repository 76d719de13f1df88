"""The ``mmbench`` command line. Bad input gets one line naming the bad value and the
valid choices, exit code 2, and nothing written."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from mmbench.progress import progress_bar
from mmbench.protocol import PAPER_LEVELS
from mmbench.registry import UnknownName

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="mmbench: robust multimodal state estimation benchmarks for RL.")
corruptions_app = typer.Typer(no_args_is_help=True, help="Inspect corruption families.")
app.add_typer(corruptions_app, name="corruptions")
console = Console()


def fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)  # plain: never wrapped, one line
    raise typer.Exit(2)


class _Guard:
    """Turn the project's input errors into ``fail``."""

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is not None and issubclass(et, (UnknownName, ValueError, FileNotFoundError)):
            fail(str(ev))
        return False


def _levels(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        fail(f"--levels '{text}' is not a comma-separated list of numbers in [0, 1]")
        raise


@app.command("list")
def list_cmd() -> None:
    """Every registered task, corruption family and model, one line each."""
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS

    for title, reg in (("tasks", TASKS), ("corruptions", CORRUPTIONS), ("models", MODELS)):
        console.print(f"[bold]{title}[/]")
        for e in reg:
            extra = ""
            if title == "corruptions":
                extra = f" [dim](applies to: {', '.join(sorted(e.obj.kinds))})[/]"
            if title == "models" and getattr(e.obj, "paper", ""):
                extra = f" [dim]— follows {e.obj.paper}[/]"
            console.print(f"  {e.name:<28} {e.description}{extra}", highlight=False,
                          soft_wrap=True)


@app.command("config")
def config_cmd(
    task: Annotated[str | None, typer.Option(help="also list this task's parameters")] = None,
    model: Annotated[str | None, typer.Option(help="also list this model's own keys")] = None,
) -> None:
    """Every config key with its default and meaning (what --set and suite files accept)."""
    from mmbench.config import describe
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS, task_parameters

    def show(key: str, default: object, doc: str = "") -> None:
        typer.echo(f"  {key:<32} {default!r:<14} {doc}".rstrip())

    with _Guard():
        tasks = [TASKS.entry(task).name] if task else TASKS.names()
        models = [MODELS.entry(model).name] if model else MODELS.names()
    typer.echo("run config (--set key=value, suite tables):")
    for key, default, doc in describe():
        show(key, default, doc)
    typer.echo("model tables (model.<name>.<key>):")
    for name in models:
        entry = MODELS.entry(name)
        for key, default in {**entry.obj.defaults, **entry.meta.get("defaults", {})}.items():
            show(f"model.{name}.{key}", default)
    typer.echo("task parameters (task.params.<key>, for the task named by task.name):")
    for name in tasks:
        for key, default in task_parameters(name).items():
            show(f"{name}: {key}", default)


@app.command()
def train(
    task: Annotated[str, typer.Option(help="registered task name")] = "pendulum-av",
    model: Annotated[str, typer.Option(help="registered model name")] = "metricmm",
    seed: int = 0,
    steps: Annotated[int | None, typer.Option(help="environment steps")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value override")] = None,
    config: Annotated[Path | None, typer.Option(help="TOML file of overrides")] = None,
    out: Path = Path("runs"),
    progress: bool = True,
) -> None:
    """Train one (task, model, seed) run end to end with SAC."""
    import tomllib

    from mmbench.config import parse_sets, resolve
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS
    from mmbench.train import run_id
    from mmbench.train import train as do_train

    with _Guard():
        TASKS.entry(task)
        MODELS.entry(model)
        if steps is not None and steps <= 0:
            raise ValueError(f"--steps {steps}: must be positive")
        file_over = {}
        if config is not None:
            if not config.exists():
                raise FileNotFoundError(f"config file '{config}' not found")
            file_over = tomllib.loads(config.read_text())
        cli = {"task": {"name": task}, "model": {"name": model}, "seed": seed}
        if steps is not None:
            cli["train"] = {"steps": steps}
        cfg = resolve(file_over, parse_sets(set_ or []), cli)
        from mmbench.agent import pick_device
        pick_device(cfg["train"]["device"])
        console.print(f"training [bold]{run_id(cfg)}[/] -> {out / run_id(cfg)}")
        run_dir = do_train(cfg, out, progress=progress)
    console.print(f"run folder: {run_dir}")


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
        "--set", help="corruption parameter, e.g. corruption.gaussian.sigma=10")] = None,
    device: str | None = None,
) -> None:
    """Evaluate trained runs under a corruption family at each level."""
    from mmbench.config import parse_sets
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.evaluate import (
        check_request,
        checkpoint_path,
        evaluate_run,
        families_for,
        load_run,
        summary,
    )

    lv = _levels(levels)
    with _Guard():
        if episodes < 1:
            raise ValueError(f"--episodes {episodes}: must be >= 1")
        if corruption != "all":
            CORRUPTIONS.entry(corruption)
        over = parse_sets(set_ or []).get("corruption")
        metas = [load_run(r) for r in runs]
        plan = []
        for r, meta in zip(runs, metas, strict=True):
            fams = families_for(meta, mods) if corruption == "all" else [corruption]
            if not fams:
                raise ValueError(f"--mods {mods}: no corruption family can corrupt {mods} "
                                 f"modalities of {r}")
            for f in fams:
                check_request(meta, f, mods, lv, persist, checkpoint)
                checkpoint_path(r, checkpoint)
                plan.append((r, f))
        total = len(plan) * len(lv) * episodes
        with progress_bar(console=console) as bar:
            t = bar.add_task("episodes", total=total)
            frames = []
            for r, f in plan:
                bar.update(t, description=f"{r.name} {f}")
                df = evaluate_run(r, f, mods, lv, episodes, persist, checkpoint, results,
                                  eval_seed, over, device, on_episode=lambda: bar.advance(t))
                frames.append((r, f, df))
    for r, f, df in frames:
        s = summary(df)
        curve = "  ".join(f"{row.level:g}: {row.mean:.1f}" for row in s.itertuples())
        console.print(f"{r.name} {f} (mods {mods}): {curve}", highlight=False)
    console.print(f"results in {results}/")


@app.command()
def report(
    results: Annotated[Path, typer.Option(help="results folder or Parquet file")] =
        Path("results"),
    format: Annotated[str, typer.Option(help="markdown | latex")] = "markdown",
    out: Annotated[Path | None, typer.Option(help="write here instead of stdout")] = None,
    figures: Annotated[Path | None, typer.Option(help="folder for severity plots")] = None,
) -> None:
    """The paper's tables (mean ± std over seeds) from the results store."""
    from mmbench.report import FORMATS, render
    from mmbench.report import figures as make_figures
    from mmbench.store import read_results

    with _Guard():
        if format not in FORMATS:
            raise ValueError(f"format '{format}'; valid choices: {', '.join(FORMATS)}")
        df = read_results(results)
        text = render(df, format)
    if out is None:
        sys.stdout.write(text)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        console.print(f"report: {out}")
    if figures is not None:
        for p in make_figures(df, figures):
            console.print(f"figure: {p}")


@app.command()
def run(
    suite: Annotated[Path, typer.Argument(help="suite TOML file")],
    jobs: Annotated[int | None, typer.Option(help="parallel worker processes")] = None,
) -> None:
    """Run a whole suite: train, evaluate, report (skipping what exists)."""
    from mmbench.suite import run_suite

    with _Guard():
        report_path = run_suite(suite, jobs, console)
    sys.stdout.write(report_path.read_text())  # unwrapped: tables stay tables
    console.print(f"[bold]report:[/] {report_path} (LaTeX: {report_path.with_suffix('.tex')}, "
                  f"figures: {report_path.with_suffix('')}/)")


@corruptions_app.command("preview")
def preview(
    task: Annotated[str, typer.Option(help="registered task name")] = "pendulum-av",
    out: Path = Path("corruptions.png"),
    seed: int = 0,
    set_: Annotated[list[str] | None, typer.Option("--set", help="task.params.k=v")] = None,
) -> None:
    """One grid image: image modalities x (clean + each family that applies)."""
    from mmbench.config import parse_sets
    from mmbench.corruptions.preview import preview as do_preview
    from mmbench.tasks import TASKS

    with _Guard():
        TASKS.entry(task)
        params = parse_sets(set_ or []).get("task", {}).get("params", {})
        path = do_preview(task, out, seed=seed, task_params=params)
    console.print(f"preview: {path}")


def main() -> None:  # pragma: no cover
    app()
