"""``mmbench evaluate``: returns of a trained run under a corruption family at each level,
or against a budgeted adversary at one budget (``Cell.adversary``, ``mmbench.adversary``).

Every episode index ``i`` has the same start state and the same corruption stream for
every model and seed (paired comparisons): both are functions of (evaluation seed, i).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mmbench import results as schema
from mmbench import store
from mmbench.adversary import ADVERSARIES, NONE, check_budgets, check_family, run_adversary
from mmbench.agent import build_agent, pick_device, run_episodes, run_groups, run_overlapped
from mmbench.config import Config, TaskConfig, typed
from mmbench.corruptions import CORRUPTIONS, params_for
from mmbench.corruptions.bank import make_bank
from mmbench.corruptions.canary import canary_flag
from mmbench.corruptions.registry import ANY, target_candidates
from mmbench.io import atomic_write_text, check_torch_file, load_json, load_torch
from mmbench.plugins import provenance
from mmbench.protocol import CHECKPOINTS, PAPER_LEVELS, checkpoint_file
from mmbench.record import PANEL, Recorder, film_title
from mmbench.store import FILMS_SUFFIX, cell_name
from mmbench.tasks import make_env, task_suite
from mmbench.wrappers import CorruptionWrapper


def load_run(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"run folder '{run_dir}' not found (no config.json)")
    meta = load_json(path)
    if not isinstance(meta, dict) or not {"config", "run_id", "modalities"} <= set(meta):
        raise ValueError(f"{path}: not an mmbench run config")
    return meta


def checkpoint_path(run_dir: Path, checkpoint: str) -> Path:
    """The run's ``best`` or ``final`` checkpoint; an unfinished run has neither."""
    path = Path(run_dir) / checkpoint_file(checkpoint)
    if not path.exists():
        raise FileNotFoundError(f"run '{run_dir}' has no {checkpoint} checkpoint (unfinished?)")
    check_torch_file(path, scan=False)  # a truncated file named as such, then its record
    return check_torch_file(verify_checkpoint(path))


def verify_checkpoint(path: Path) -> Path:
    """Refuse a checkpoint that is not the one its run finished with: its size and sha256
    against those ``config.json`` recorded (``train.write_checksums``), as ``train``
    checks a finished run, before ``evaluate``, ``probe`` or ``record`` reads it. A run
    finished before checksums were recorded is read as it is (``load_torch`` still never
    executes it). Catches corruption and careless edits; a forger rewrites both."""
    from mmbench.io import file_digest
    path = Path(path)
    try:
        rec = load_json(path.parent / "config.json").get("checksums", {}).get(path.name)
    except (OSError, AttributeError):
        rec = None
    if not isinstance(rec, dict):
        return path
    if path.stat().st_size != rec.get("size") or file_digest(path) != rec.get("sha256"):
        raise ValueError(f"{path}: differs from the sha256 {path.parent / 'config.json'} "
                         "recorded when the run finished (refused: damaged or replaced)")
    return path


def check_request(meta: dict[str, Any], corruption: str, mods: int, levels: list[float],
                  persist: int, checkpoint: str, modality: str | None = None) -> None:
    """Refuse a bad request before any work or file: one line naming the valid choices."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint '{checkpoint}'; valid choices: {', '.join(CHECKPOINTS)}")
    bad = [x for x in levels if not 0.0 <= x <= 1.0]
    if bad:
        raise ValueError(f"level {bad[0]} outside [0, 1]")
    if persist < 1:
        raise ValueError(f"--persist {persist}: must be >= 1")
    kinds: dict[str, str] = meta["modalities"]
    family = CORRUPTIONS.get(corruption)
    cands = family.candidates(kinds)
    if not cands:
        raise ValueError(f"corruption '{corruption}' applies to none of the modalities "
                         f"{', '.join(kinds)}")
    if mods > len(cands) >= 1:  # e.g. texture with --mods 2: it is RGB-only
        use = "1" if len(cands) == 1 else f"1 to {len(cands)}"
        if len(cands) == len(kinds):
            raise ValueError(f"--mods {mods}: this task has only {len(cands)} modalities "
                             f"({', '.join(cands)}); use --mods {use}")
        raise ValueError(f"--mods {mods}: '{corruption}' applies only to "
                         f"{'/'.join(sorted(family.kinds))} modalities, and this task has "
                         f"{len(cands)} of them ({', '.join(cands)}); use --mods {use}")
    if mods < 1:
        raise ValueError(f"--mods {mods}: must be >= 1")
    target_candidates(kinds, corruption, modality, mods)


def _bank_for(corruption: str, make: Callable, eval_seed: int, params: dict[str, Any]):
    """The bank of a family that replays clean observations, filled from a seeded warm-up
    rollout (model-independent); None for the others."""
    if not CORRUPTIONS.get(corruption).needs_bank:
        return None
    return make_bank(make, eval_seed, params)


def _task_key(task: TaskConfig, background: bool) -> str:
    """What tells one task's envs from another's (the parameters are read-only mappings)."""
    parts = [task.name, dict(task.params), task.frame_stack, bool(background)]
    return json.dumps(parts, sort_keys=True,
                      default=lambda v: dict(v) if isinstance(v, Mapping) else str(v))


class EnvPool:
    """Clean task envs kept open across the evaluation cells of one process.

    An ``Evaluator`` builds ``batch`` envs per cell and closes them at its end; on MuJoCo
    and Fetch each holds a GL context that costs far more to build than an env costs to
    reset (see ``bench/evaluate.py --breakdown``). Given ``pool=``, the Evaluator takes its
    envs from here and leaves them open for the next cell of the same task, as it already
    reuses them across levels and episode batches: every episode starts from
    ``reset(seed=...)``, so its returns do not depend on what the env ran before.

    Holds the envs of one (task config, background mask) at a time: asking for another
    closes the held ones. ``close()``, or the end of a ``with`` block, closes them all::

        with EnvPool() as pool:
            for run in runs:
                Evaluator(run, pool=pool).evaluate(Cell("gaussian"))
    """

    def __init__(self) -> None:
        self._key: str | None = None
        self._envs: list[Any] = []

    def take(self, task: TaskConfig, background: bool, n: int) -> list[Any]:
        """``n`` envs of the task (built as ``make_env(task, background)``), reused."""
        key = _task_key(task, background)
        if key != self._key:
            self.close()
            self._key = key
        while len(self._envs) < n:
            self._envs.append(make_env(task, background))
        return self._envs[:n]

    def close(self) -> None:
        envs, self._envs, self._key = self._envs, [], None
        for e in envs:
            e.close()

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Cell:
    """What one cell asks of a run: the options that change from cell to cell (those that
    stay the same for every cell of a run are the ``Evaluator``'s)."""

    corruption: str = "gaussian"
    mods: int = 1
    levels: tuple[float, ...] = PAPER_LEVELS
    episodes: int = 50
    persist: int = 1
    #: the one modality to corrupt (the modality ablation); ``any``: ``mods`` drawn uniformly
    modality: str = ANY
    #: ``corruption.<family>.<key>`` values; None: the run's own
    overrides: dict[str, Any] | None = field(default=None, hash=False)
    #: a budgeted adversary (``mmbench.adversary.ADVERSARIES``) instead of the random
    #: schedule: it corrupts ``budget`` steps per episode (``levels`` and ``persist`` unused)
    adversary: str | None = None
    budget: int | None = None

    @property
    def target(self) -> str | None:
        return None if self.modality in (None, ANY) else str(self.modality)

    @property
    def adversarial(self) -> bool:
        return self.adversary not in (None, NONE)


#: envs a cell steps side by side when the Evaluator is given no ``batch``, per task suite:
#: every episode of a cell, and as many of its levels as fit, in lockstep (one batched
#: forward pass per step) where an env is cheap, at most 10 where each env holds a GL
#: context (50 Hopper envs took 5.9 GB and 40 s to build on the project's 2-vCPU machine);
#: a plugin's task gets ``EVAL_BATCH_DEFAULT``
EVAL_BATCH: dict[str, int] = {"pendulum": 100}
EVAL_BATCH_DEFAULT = 10


class Evaluator:
    """The evaluation of one trained run, a cell at a time, in the steps the Trainer has
    for training: ``load`` reads the run once; each cell is ``check``-ed before any work,
    then gets its ``schedule`` (corruption parameters, bank), ``build_envs``,
    ``load_agent``, ``rollout`` and ``write_cell``. Every episode index has the same start
    state and corruption stream for every model and seed, so cells pair across runs.

    ``pool``: take the envs from it and leave them open (see ``EnvPool``); without one
    they are built per cell and closed at its end. ``on_episode`` is called after each
    episode (a progress bar). ``record``: film the first ``record`` episodes of each
    corrupted level of every cell as they are scored, next to the cell's Parquet file
    (``films``), with an index of them (``<cell>.films.json``) the HTML report reads.
    ``batch``: envs side by side (None: ``EVAL_BATCH`` of the task), filled with as many
    whole levels of a cell as it holds (``levels_together``); the batched forward pass
    rounds with its size, so returns are bit-identical for one batch size.
    ``overlap``: the levels side by side each in a lockstep of its own, in two halves
    that take turns between a forward on a second thread and env steps
    (``agent.run_overlapped``): faster where env steps and the forward cost alike (MuJoCo,
    Fetch) on two free cores, and bit-identical to a level at a time
    (``batch=episodes``), not to the one lockstep of all levels; where a level's episodes
    fill more than one batch, two of its batches take turns the same way
    (``batches_in_pairs``: the default's rows bit for bit, from twice the envs)."""

    def __init__(self, run_dir: Path, checkpoint: str = "best", eval_seed: int = 0,
                 device: str | None = None, batch: int | None = None,
                 results: Path = Path("results"),
                 pool: EnvPool | None = None, on_episode: Callable[[], None] | None = None,
                 record: int = 0, overlap: bool = False):
        if record < 0:
            raise ValueError(f"--record {record}: must be >= 0")
        if batch is not None and batch < 1:
            raise ValueError(f"batch {batch}: must be >= 1")
        self.record_first = int(record)
        self.films: list[dict[str, Any]] = []  # what the last cell filmed
        self.run_dir = Path(run_dir)
        self.checkpoint = checkpoint
        self.eval_seed = eval_seed
        self.batch = batch
        self.overlap = bool(overlap)
        self.results = Path(results)
        self.pool = pool
        self.on_episode = on_episode
        self.load(device)

    def load(self, device: str | None = None) -> None:
        """The run's meta data and typed config; the checkpoint is read at the first cell,
        once its request has been checked."""
        self.meta = load_run(self.run_dir)
        self.cfg = typed(self.meta["config"])
        self.device = pick_device(device or self.cfg.train.device)
        self._state: dict[str, Any] | None = None
        self._agent: Any = None
        self._verified: Path | None = None

    def evaluate(self, cell: Cell) -> pd.DataFrame:
        """Evaluate one cell, write it to the results store and return its rows."""
        self.check(cell)
        t0 = time.perf_counter()
        params, bank = self.schedule(cell)
        envs = self.build_envs(cell, params, bank, self.levels_together(cell))
        agent = self.load_agent(envs[0])
        # every parameter that defines the task (its defaults included, e.g. Fetch's point
        # count and crop box), with the run's own settings on top
        task_params = {**envs[0].unwrapped.task_params, **self.cfg.task.params}
        rolled = self.rollout(cell, envs, agent)
        seconds = time.perf_counter() - t0
        df = self.write_cell(cell, self.rows(cell, rolled, params, task_params, seconds))
        self.write_films(cell, rolled)
        return df

    def check(self, cell: Cell) -> None:
        """Refuse a bad request, or a run without the checkpoint, before any work."""
        check_request(self.meta, cell.corruption, cell.mods, [float(x) for x in cell.levels],
                      cell.persist, self.checkpoint, cell.target)
        if cell.adversarial:
            check_adversary(cell.adversary, cell.budget, cell.persist, cell.corruption,
                            episode_length(self.cfg))
        elif cell.budget is not None:
            raise ValueError(f"budget {cell.budget} without an adversary; valid adversaries: "
                             f"{', '.join(ADVERSARIES.names())}")
        self.verified_checkpoint()

    def schedule(self, cell: Cell) -> tuple[dict[str, Any], Any]:
        """The cell's corruption parameters (the suite's table under the cell's overrides,
        else the run's) and, for a family that replays observations, its bank."""
        suite = task_suite(self.cfg.task.name)
        params = params_for(suite, cell.corruption, cell.overrides or self.cfg.corruption)
        masks = CORRUPTIONS.get(cell.corruption).needs_background
        bank = _bank_for(cell.corruption, lambda: make_env(self.cfg.task, masks),
                         self.eval_seed, params)
        return params, bank

    def batch_size(self) -> int:
        """Envs side by side: the Evaluator's ``batch``, else the task's ``EVAL_BATCH``."""
        return self.batch or EVAL_BATCH.get(task_suite(self.cfg.task.name), EVAL_BATCH_DEFAULT)

    def levels_together(self, cell: Cell) -> int:
        """Levels whose episodes ``rollout`` plays side by side: as many as the batch holds
        whole (the pendulum's 7 levels x 10 episodes in one lockstep of 70 envs), else one
        (level after level, as when filming: a film follows one level's batch)."""
        if cell.adversarial or self.record_first:
            return 1
        return max(1, min(len(cell.levels), self.batch_size() // cell.episodes))

    def batches_in_pairs(self, cell: Cell) -> bool:
        """With ``overlap``, a level whose episodes fill more than one batch plays two
        batches at a time, each its own lockstep, taking turns (``agent.run_overlapped``):
        the rows of one batch after another bit for bit, from twice the envs."""
        return (self.overlap and not cell.adversarial and not self.record_first
                and cell.episodes > self.batch_size())

    def build_envs(self, cell: Cell, params: dict[str, Any], bank: Any,
                   levels: int = 1) -> list[Any]:
        """``batch`` envs (fewer for fewer episodes) under the cell's corruption schedule;
        ``levels`` > 1: ``episodes`` envs for each of that many levels side by side."""
        masks = CORRUPTIONS.get(cell.corruption).needs_background
        pairs = 2 if self.batches_in_pairs(cell) else 1
        n = cell.episodes * levels if levels > 1 else min(self.batch_size() * pairs,
                                                          cell.episodes)
        bare = (self.pool.take(self.cfg.task, masks, n) if self.pool is not None
                else [make_env(self.cfg.task, masks) for _ in range(n)])
        level = 0.0 if cell.adversarial else float(cell.levels[0])  # an adversary's own
        return [CorruptionWrapper(e, cell.corruption, level, cell.mods,
                                  cell.persist, params, seed=self.eval_seed, bank=bank,
                                  modality=cell.target) for e in bare]

    def load_agent(self, env: Any) -> Any:
        """The run's agent with the checkpoint's weights, shaped by ``env``'s spaces (no
        extra env to build); built at the first cell and kept for the others (a tenth of
        a small MuJoCo cell): a run's cells share its spaces, and nothing in an
        evaluation writes the weights. Weights of another model or shape (a checkpoint
        copied from another run) are one line naming the file."""
        if self._agent is None:
            agent = build_agent(self.cfg, env, self.device, train=False)
            state = self.checkpoint_state()
            path = self.verified_checkpoint()
            try:
                agent.load_state_dict(state["agent"])
            except (KeyError, TypeError, RuntimeError, ValueError) as e:
                lines = [x.strip() for x in str(e).splitlines() if x.strip()]
                why = (lines[1] if len(lines) > 1 else lines[0] if lines
                       else type(e).__name__)[:160]  # torch's first line names only the class
                raise ValueError(f"{path}: not a checkpoint of this run's model "
                                 f"'{self.cfg.model.name}' ({why})") from None
            self._agent = agent
        return self._agent

    def checkpoint_state(self) -> dict[str, Any]:
        """The checkpoint, read once for all the cells of this evaluator, after its sha256
        is checked against the run's record (``verify_checkpoint``)."""
        if self._state is None:
            path = self.verified_checkpoint()
            state = load_torch(path, map_location=self.device)
            if not isinstance(state, dict) or not isinstance(state.get("agent"), dict):
                raise ValueError(f"{path}: not an mmbench checkpoint (no agent weights)")
            self._state = state
        return self._state

    def verified_checkpoint(self) -> Path:
        """The checkpoint's path once ``checkpoint_path`` passed: its recorded sha256 and
        a pickle of weights only (hashed once per evaluator; every cell asks before any
        work)."""
        if self._verified is None:
            self._verified = checkpoint_path(self.run_dir, self.checkpoint)
        return self._verified

    def rollout(self, cell: Cell, envs: list[Any], agent: Any) -> list[tuple[float, dict]]:
        """(level, episode result) of every level: ``levels_together`` levels side by side
        at a time (a group of envs each), else level after level on the same envs."""
        failed = True
        self.films = []
        try:
            if cell.adversarial:  # one budget, no level: the wrappers stay at level 0
                rolled = [(float("nan"), r) for r in run_adversary(
                    agent, envs, cell.episodes, self.eval_seed, str(cell.adversary),
                    int(cell.budget), cell.mods, on_episode=self.on_episode)]
            else:
                levels = [float(x) for x in cell.levels]
                k = self.levels_together(cell)
                rolled = []
                for at in range(0, len(levels), k):
                    rolled += (self._play_together(cell, levels[at:at + k], envs, agent)
                               if k > 1 else self._play_level(cell, levels[at], envs, agent))
            failed = False
        finally:
            if self.pool is None:
                for e in envs:
                    e.close()
            elif failed:  # envs left mid-episode by an error: not handed to the next cell
                self.pool.close()
        return rolled

    def _play_together(self, cell: Cell, levels: list[float], envs: list[Any],
                       agent: Any) -> list[tuple[float, dict]]:
        """The levels' episodes in one lockstep, ``cell.episodes`` envs per level."""
        groups = [envs[j * cell.episodes:(j + 1) * cell.episodes] for j in range(len(levels))]
        for level, group in zip(levels, groups, strict=True):
            for e in group:
                e.set_level(level)
        run = run_overlapped if self.overlap else run_groups
        played = run(agent, groups, self.eval_seed, on_episode=self.on_episode)
        return [(level, r) for level, results in zip(levels, played, strict=True)
                for r in results]

    def _play_level(self, cell: Cell, level: float, envs: list[Any],
                    agent: Any) -> list[tuple[float, dict]]:
        """The level's episodes, ``len(envs)`` side by side (two batches at a time, see
        ``batches_in_pairs``), filmed where asked."""
        for e in envs:
            e.set_level(level)
        if self.batches_in_pairs(cell):
            return [(level, r) for r in self._play_pairs(cell, envs, agent)]
        rec = self._recorder(cell, level, envs[0])
        try:
            played = run_episodes(agent, envs, cell.episodes, self.eval_seed,
                                  on_episode=self.on_episode,
                                  on_step=None if rec is None else rec.on_step)
        except BaseException:
            if rec is not None:
                rec.abort()
            raise
        if rec is not None:
            self.films += [{"level": level, "episode": i, "file": path.name}
                           for i, path in rec.finish().items()]
        return [(level, r) for r in played]

    def _play_pairs(self, cell: Cell, envs: list[Any], agent: Any) -> list[dict[str, Any]]:
        """Batch after batch of ``batch_size`` episodes, as ``run_episodes`` plays them on
        one batch of envs, two batches at a time on the two halves of ``envs``."""
        b, out = self.batch_size(), []
        for start in range(0, cell.episodes, 2 * b):
            ids = [list(range(s, min(s + b, cell.episodes)))
                   for s in (start, start + b) if s < cell.episodes]
            groups = [envs[k * b:k * b + len(i)] for k, i in enumerate(ids)]
            for results in run_overlapped(agent, groups, self.eval_seed, ids,
                                          self.on_episode):
                out += results
        return out

    def _recorder(self, cell: Cell, level: float, env: Any) -> Recorder | None:
        """The films of this level's first episodes (none at level 0: nothing corrupted)."""
        if not self.record_first or level == 0.0:
            return None
        stem = self.cell_file(cell).removesuffix(".parquet")
        n = min(self.record_first, cell.episodes)
        outs = {i: self.results / f"{stem}__l{level:g}__ep{i}.mp4" for i in range(n)}
        self.results.mkdir(parents=True, exist_ok=True)
        return Recorder(env, outs, title=self.film_title(cell, level))

    def film_title(self, cell: Cell, level: float) -> tuple[str, ...]:
        """A film's title: this run, its model and seed, the cell's family at ``level``."""
        return film_title(self.meta["run_id"], self.cfg.model.name, self.cfg.seed,
                          cell.corruption, level, cell.mods)

    def write_films(self, cell: Cell, rolled: list[tuple[float, dict]]) -> Path | None:
        """The index of the cell's films: what each shows, for the report to find them."""
        if not self.films:
            return None
        scored = {(lv, r["episode"]): r for lv, r in rolled}
        cfg = self.cfg
        films = [{**f, "return": scored[(f["level"], f["episode"])]["return"],
                  "length": scored[(f["level"], f["episode"])]["length"]} for f in self.films]
        index = {"run_id": self.meta["run_id"], "task": cfg.task.name, "variant": cfg.variant,
                 "model": cfg.model.name, "seed": int(cfg.seed), "corruption": cell.corruption,
                 "mods": cell.mods, "persist": cell.persist, "modality": cell.target or ANY,
                 "checkpoint": self.checkpoint, "eval_seed": self.eval_seed, "films": films}
        name = self.cell_file(cell).removesuffix(".parquet") + FILMS_SUFFIX
        return atomic_write_text(self.results / name, json.dumps(index, indent=1) + "\n")

    def record(self, cell: Cell, episode: int, out: Path, panel: int = PANEL) -> dict[str, Any]:
        """Film episode ``episode`` of the cell's one level as ``evaluate`` scores it: the
        same envs, schedule and agent, and the same batch of episodes played side by side
        (a batched forward pass rounds otherwise than a lone one), so the film shows the
        start state, corruption events and actions the cell's row was measured on. (A cell
        of several levels that ``evaluate`` played side by side rounds its forward as the
        wider batch does: the same events and steps, actions equal to that rounding.)"""
        self.check(cell)
        if cell.adversarial:
            raise ValueError("a film is of the random schedule's episodes; an adversary's "
                             "cells have none")
        if len(cell.levels) != 1:
            raise ValueError(f"a film is of one level, got {len(cell.levels)}")
        if not 0 <= episode < cell.episodes:
            raise ValueError(f"--episode {episode}: the cell's episodes are 0 to "
                             f"{cell.episodes - 1} (--episodes {cell.episodes})")
        params, bank = self.schedule(cell)
        envs = self.build_envs(cell, params, bank)
        rec: Recorder | None = None
        try:
            agent = self.load_agent(envs[0])
            rec = Recorder(envs[0], {episode: Path(out)}, panel,
                           title=self.film_title(cell, float(cell.levels[0])))
            start = episode // len(envs) * len(envs)  # the batch rollout plays it in
            res = run_episodes(agent, envs, min(len(envs), cell.episodes - start),
                               self.eval_seed, first_episode=start, on_step=rec.on_step)
            path = rec.finish()[episode]
        except BaseException:
            if rec is not None:
                rec.abort()
            raise
        finally:
            if self.pool is None:
                for e in envs:
                    e.close()
        return {**next(r for r in res if r["episode"] == episode), "path": path,
                "marked": rec.marked[episode]}

    def cell_file(self, cell: Cell) -> str:
        return cell_name(self.meta["run_id"], cell.corruption, cell.mods, cell.persist,
                         self.checkpoint, self.eval_seed, cell.target,
                         cell.adversary if cell.adversarial else None, cell.budget)

    def rows(self, cell: Cell, rolled: list[tuple[float, dict]], params: dict[str, Any],
             task_params: dict[str, Any], seconds: float = float("nan")) -> list[dict[str, Any]]:
        """One result row per (level, episode), built through the schema; ``seconds``: the
        cell's wall time, which each row carries with the cell's steps per second."""
        cfg, meta = self.cfg, self.meta
        fixed = {"task": cfg.task.name, "variant": cfg.variant, "model": cfg.model.name,
                 "seed": int(cfg.seed), "checkpoint": self.checkpoint,
                 "checkpoint_step": int(self.checkpoint_state().get("step", -1)),
                 "corruption": cell.corruption, "mods": cell.mods, "persist": cell.persist,
                 "modality": cell.target or ANY, "eval_seed": self.eval_seed,
                 "run_id": meta["run_id"], "config_hash": meta["config_hash"],
                 "task_params": json.dumps(task_params, sort_keys=True, default=str),
                 "corruption_params": json.dumps(params, sort_keys=True),
                 "version": meta["version"],
                 "plugins": json.dumps(provenance(task=cfg.task.name, model=cfg.model.name,
                                                  corruption=cell.corruption), sort_keys=True)}
        steps = sum(r["length"] for _, r in rolled)
        fixed |= {"cell_seconds": float(seconds),
                  "steps_per_second": steps / seconds if seconds > 0 else float("nan")}
        flags = _canary_flags(cell.corruption, rolled)
        adv = {"adversary": str(cell.adversary) if cell.adversarial else NONE,
               "budget": int(cell.budget) if cell.adversarial else -1}
        if cell.adversarial:  # one verdict over the cell's episodes (no level to split by)
            flag = _canary_flags(cell.corruption, [(0.0, r) for _, r in rolled]).get(0.0, False)
        out = []
        for level, r in rolled:
            n_corrupt = sum(r["corrupted"].values())
            episode = {"level": level, "episode": r["episode"], "return": r["return"],
                       "length": r["length"], "corrupted_steps": json.dumps(r["corrupted"]),
                       # every step but the first observation can be corrupted: length chances
                       "corrupted_rate": n_corrupt / max(1, cell.mods * r["length"]),
                       "differed_steps": json.dumps(r["differed"]),
                       "canary_flag": flag if cell.adversarial else flags[level],
                       "adversary_steps": json.dumps(r.get("adversary_steps"))}
            out.append(schema.row(**fixed, **adv, **episode))
        return out

    def write_cell(self, cell: Cell, rows: list[dict[str, Any]]) -> pd.DataFrame:
        """The cell's rows as one schema-conformed frame, written under its cell name."""
        df = schema.frame(rows)
        store.write_cell(self.results, self.cell_file(cell), df)
        return df


def episode_length(cfg: Config) -> int | None:
    """The run's episode length ``H`` from its config (the task's ``max_steps``, its
    default where the run did not set it), without building the task; None where the task
    declares none."""
    from mmbench.tasks import task_parameters
    try:
        params = {**task_parameters(cfg.task.name), **dict(cfg.task.params)}
    except (KeyError, ValueError):
        return None
    h = params.get("max_steps")
    return int(h) if isinstance(h, int) and not isinstance(h, bool) and h > 0 else None


def check_budget_fits(budget: int, horizon: int | None, what: str = "--budget") -> None:
    """A budget spends at most one corrupted step per step after the reset observation:
    above ``H - 1`` it cannot be spent (and ``10**30`` is no number a result column holds),
    so it is refused before any work, naming the largest that fits."""
    if horizon is not None and budget > horizon - 1:
        raise ValueError(f"{what} {budget}: more than the {horizon - 1} steps an episode of "
                         f"{horizon} can corrupt (the reset observation never is); valid "
                         f"budgets: 0 to {horizon - 1}")


def check_adversary(adversary: str | None, budget: int | None, persist: int = 1,
                    family: str | None = None, horizon: int | None = None) -> None:
    """Refuse a bad adversary request before any work: one line naming the valid choices
    (``horizon``: the episode length the budget must fit in)."""
    ADVERSARIES.entry(str(adversary))  # unknown: UnknownName, listing the known ones
    if family is not None:
        check_family(str(adversary), family)
    if budget is None:
        raise ValueError(f"adversary '{adversary}' needs a budget (corrupted steps per "
                         "episode, e.g. --budget 5,20,50)")
    check_budgets([budget])
    check_budget_fits(int(budget), horizon)
    if persist != 1:
        raise ValueError(f"--persist {persist}: an adversary chooses every corrupted step "
                         "itself; valid choices with --adversary: 1")


def _canary_flags(family: str, rolled: list[tuple[float, dict]]) -> dict[float, bool]:
    """Per level, the canary's verdict on the cell's episodes at that level together: the
    scheduled and the differing steps of every modality summed over them."""
    sums: dict[float, tuple[Counter, Counter]] = {}
    for level, r in rolled:
        scheduled, differed = sums.setdefault(level, (Counter(), Counter()))
        scheduled.update(r["corrupted"])
        differed.update(r["differed"])
    return {lv: canary_flag(family, dict(s), dict(d)) for lv, (s, d) in sums.items()}


def canary_warnings(df: pd.DataFrame) -> list[str]:
    """One line per flagged (cell, level) of ``df``: corruption scheduled that did not reach
    the observations the policy received, with the counts per modality."""
    if "canary_flag" not in df.columns:
        return []
    out = []
    keys = ["run_id", "corruption", "mods", "persist", "modality", "level"]
    adversarial = "budget" in df.columns and bool((df["budget"] >= 0).any())
    if adversarial:  # an adversary's rows have no level: one verdict per budget
        keys = [*keys[:-1], "adversary", "budget"]
    flagged = df[df["canary_flag"].fillna(False).astype(bool)]
    for key, g in flagged.groupby(keys, sort=True, dropna=False):
        scheduled: Counter = Counter()
        differed: Counter = Counter()
        for c, d in zip(g["corrupted_steps"], g["differed_steps"], strict=True):
            scheduled.update(json.loads(c))
            differed.update(json.loads(d) or {})
        counts = ", ".join(f"{k} {scheduled[k]} scheduled / {differed[k]} differed"
                           for k in sorted(set(scheduled) | set(differed)))
        run, fam, mods, persist, modality, *at = key
        where = (f"the {at[0]} adversary at budget {at[1]}" if adversarial
                 else f"level {at[0]:g}")
        out.append(f"canary: {run} {fam} (mods {mods}, persist {persist}, modality "
                   f"{modality}) at {where}: the corruption did not reach the "
                   f"observations the policy received as scheduled ({counts})")
    return out


def summary(df: pd.DataFrame) -> pd.DataFrame:
    """Mean return per level (one run): the robustness curve printed after evaluating."""
    return df.groupby("level")["return"].agg(["mean", "std", "count"]).reset_index()


__all__ = ["CHECKPOINTS", "EVAL_BATCH", "FILMS_SUFFIX", "PAPER_LEVELS", "Cell", "EnvPool",
           "Evaluator", "canary_warnings", "checkpoint_path", "summary"]
