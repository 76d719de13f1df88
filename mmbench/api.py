"""What the command line does, as functions a notebook or a script calls: ``train``,
``evaluate``, ``report``, ``load_results``, and the corruption schedule as a Gymnasium
wrapper for any ``Dict``-observation env (``CorruptionWrapper``).

They are reached as ``mmbench.train(...)`` and so on (``mmbench/__init__.py`` makes them
so without importing this module until one is called). Each checks what it is given as
the command line does, before any work, and raises ``ValueError`` (a bad value, with the
valid choices), ``mmbench.registry.UnknownName`` or ``FileNotFoundError``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import pandas as pd

from mmbench.config import Config, parse_sets
from mmbench.protocol import PAPER_LEVELS
from mmbench.tasks.base import MultiModalEnv
from mmbench.wrappers import CorruptionWrapper as _ScheduleWrapper

Overrides = dict[str, Any] | Sequence[str] | None


def _tables(overrides: Overrides) -> dict[str, Any]:
    """A nested table as is, or ``--set`` items (``"task.params.image_size=32"``) parsed."""
    if overrides is None:
        return {}
    if isinstance(overrides, dict):
        return overrides
    return parse_sets(list(overrides))


def run_config(task: str = "pendulum-av", model: str = "metricmm", seed: int = 0, *,
           steps: int | None = None, overrides: Overrides = None) -> Config:
    """The checked run config ``train`` would use (defaults, ``overrides``, the options)."""
    from mmbench.resolve import resolve
    cli: dict[str, Any] = {"task": {"name": task}, "model": {"name": model}, "seed": seed}
    if steps is not None:
        cli["train"] = {"steps": steps}
    return resolve(_tables(overrides), cli)


def train(task: str = "pendulum-av", model: str = "metricmm", seed: int = 0, *,
          steps: int | None = None, overrides: Overrides = None, out: str | Path = "runs",
          progress: bool = False) -> Path:
    """Train one run (``mmbench train``); its run folder. A finished run of the same
    config is not trained again, an interrupted one resumes.

    >>> run = mmbench.train("pendulum-av", "concat", steps=2000,
    ...                     overrides={"task": {"params": {"image_size": 32}}})
    """
    from mmbench.train import train as do_train
    return do_train(run_config(task, model, seed, steps=steps, overrides=overrides), Path(out),
                    progress=progress)


def evaluate(run: str | Path, corruption: str = "gaussian", *,
             levels: Sequence[float] = PAPER_LEVELS, episodes: int = 50, mods: int = 1,
             persist: int = 1, modality: str = "any", checkpoint: str = "best",
             eval_seed: int = 0, params: dict[str, Any] | None = None,
             results: str | Path = "results", device: str | None = None,
             adversary: str | None = None, budgets: Sequence[int] = (),
             overlap: bool = False) -> pd.DataFrame:
    """Evaluate a trained run under a corruption family (``"all"``: every family that can
    corrupt ``mods`` of its modalities) at each level, as ``mmbench evaluate`` does; the
    rows written to ``results`` (one Parquet file per cell), returned as one frame.
    ``adversary`` (``random``, ``action``, ``critic``; docs/adversary.md): a budgeted
    adversary at each of ``budgets`` instead of the levels, one cell per budget.
    ``overlap``: ``mmbench evaluate --overlap`` (``Evaluator``'s ``overlap``).

    >>> df = mmbench.evaluate(run, "failure", levels=[0, 0.5, 0.99], episodes=10)
    >>> worst = mmbench.evaluate(run, "failure", adversary="critic", budgets=[5, 20])
    """
    from mmbench.corruptions.registry import families_for
    from mmbench.evaluate import Cell, Evaluator
    ev = Evaluator(Path(run), checkpoint, eval_seed, device, results=Path(results),
                   overlap=overlap)
    fams = [corruption]
    if corruption == "all":
        fams = list(families_for(ev.meta["modalities"], mods,
                                 None if modality == "any" else modality))
    over = {f: params for f in fams} if params else None
    if adversary is None and budgets:
        raise ValueError(f"budgets {list(budgets)} without an adversary")
    if adversary is not None and not budgets:
        raise ValueError(f"adversary '{adversary}' needs budgets (corrupted steps per episode)")
    cells = [Cell(f, mods, tuple(float(x) for x in levels), episodes, persist, modality, over,
                  adversary, b) for f in fams for b in (list(budgets) or [None])]
    for cell in cells:  # every cell checked before the first episode
        ev.check(cell)
    return pd.concat([ev.evaluate(cell) for cell in cells], ignore_index=True)


def report(results: str | Path | pd.DataFrame = "results", format: str = "markdown", *,
           out: str | Path | None = None, compare: str | None = None,
           standalone: bool = False, selection: str = "top3",
           runs: str | Path | None = None) -> str:
    """The report (``mmbench report``) of a results folder, a Parquet file or a frame
    ``load_results`` gave, as text; also written to ``out`` (atomically) when given.

    >>> print(mmbench.report("results"))
    """
    from mmbench.io import atomic_write_text
    from mmbench.report import check_options, render
    check_options(format, compare, selection)
    df = results if isinstance(results, pd.DataFrame) else load_results(results)
    text = render(df, format, compare_with=compare, standalone=standalone,
                  selection=selection, runs=Path(runs) if runs is not None else None,
                  source=None if isinstance(results, pd.DataFrame) else str(results))
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out), text)
    return text


def load_results(path: str | Path = "results") -> pd.DataFrame:
    """Every result row of a results folder (or one Parquet file) as one frame, the
    columns of ``docs/reference/results.md``; what a file written before a column existed
    lacks is filled, per file, as the store reads it (``mmbench.results.LEGACY``).

    >>> df = mmbench.load_results("results")
    >>> df.groupby(["model", "level"])["return"].mean()
    """
    from mmbench.report.load import normalise
    from mmbench.store import read_results
    return normalise(read_results(Path(path)))


#: a modality's kind from its space, for envs that do not declare theirs
def _kind_of(space: gym.Space) -> str | None:
    import numpy as np
    shape, dtype = getattr(space, "shape", None), getattr(space, "dtype", None)
    if shape is None or dtype is None:
        return None
    if np.issubdtype(dtype, np.integer) and len(shape) >= 2:
        return "rgb" if len(shape) >= 3 and shape[-3] == 3 else "depth"
    if len(shape) >= 2 and shape[-1] == 6:
        return "points"
    if len(shape) == 1:
        return "vector"
    return None


def modality_kinds(env: gym.Env) -> dict[str, str]:
    """``{key: kind}`` of a ``Dict``-observation env: declared by an mmbench task, else
    read from each space (uint8 ``(3, H, W)``: rgb; other integer images: depth;
    ``(N, 6)``: points; ``(D,)``: vector); a space that says nothing is refused."""
    from mmbench.tasks.base import contract
    if isinstance(env.unwrapped, MultiModalEnv):
        return contract(env).modalities
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict):
        raise ValueError(f"CorruptionWrapper needs a Dict observation space, got "
                         f"{type(space).__name__}")
    kinds = {k: _kind_of(sp) for k, sp in space.spaces.items()}
    unknown = [k for k, v in kinds.items() if v is None]
    if unknown:
        raise ValueError(f"modality kind of {', '.join(unknown)} unknown from its space; pass "
                         "kinds={key: 'rgb' | 'depth' | 'vector' | 'points'}")
    return {k: str(v) for k, v in kinds.items()}


class _Declared(MultiModalEnv):
    """A user's env seen as an mmbench task: its spaces and steps, the modality kinds
    given or read from its spaces (what the schedule and the families read)."""

    def __init__(self, env: gym.Env, kinds: dict[str, str]):
        self.env = env
        self.modality_kinds = dict(kinds)
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.metadata = getattr(env, "metadata", {})
        self.render_mode = getattr(env, "render_mode", None)
        self.task_params = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = {k: v for k, v in (options or {}).items() if k != "episode"}
        return self.env.reset(seed=seed, options=options or None)

    def step(self, action: Any):
        return self.env.step(action)

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


class CorruptionWrapper(_ScheduleWrapper):
    """The evaluation's corruption schedule on any ``Dict``-observation env: with
    probability ``level`` per step an event starts on ``mods`` modalities (``modality``:
    that one only) and holds ``persist`` steps, running ``family`` on them.

    Paired streams: every draw comes from (``seed``, episode, step) alone, so two envs
    (two models) reset with the same episodes meet the same corruptions. The episode is
    ``options={"episode": i}`` at reset, else the reset's ``seed``, else the count of
    resets. ``params`` override the family's defaults (the MuJoCo table's, or those of
    ``suite``'s table); ``kinds`` names the modality kinds an env does not declare.
    ``info["corrupted"]`` lists the keys corrupted at the step.

    >>> env = mmbench.CorruptionWrapper(my_env, family="gaussian", level=0.5, seed=0)
    """

    def __init__(self, env: gym.Env, family: str = "gaussian", level: float = 0.5,
                 mods: int = 1, persist: int = 1, seed: int = 0, *,
                 params: dict[str, Any] | None = None, kinds: dict[str, str] | None = None,
                 modality: str | None = None, suite: str = "mujoco", bank: Any = None):
        from mmbench.corruptions.params import params_for
        if not isinstance(env.unwrapped, MultiModalEnv):
            env = _Declared(env, kinds or modality_kinds(env))
        super().__init__(env, family, level, mods, persist,
                         params_for(suite, family, {family: params or {}}), seed, bank,
                         modality)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None and "episode" not in (options or {}):
            options = {**(options or {}), "episode": int(seed)}
        return super().reset(seed=seed, options=options)


__all__ = ["CorruptionWrapper", "evaluate", "load_results", "modality_kinds",
           "report", "run_config", "train"]
