"""Units of work (a training run, an evaluation cell), their keys, claims and records.

Each unit is keyed by what it computes: a training run by its resolved config hash and the
code version; a cell by its run's key plus (corruption, mods, persist, modality, checkpoint,
evaluation seed, levels, episodes, corruption parameters). A unit is *done* when its
artefact exists and carries that key (a run folder's ``config.json`` and final checkpoint;
a cell's Parquet rows), so nothing else must be kept in step with the results.

A unit is *claimed* by an exclusive ``flock`` on ``.locks/<name>.lock`` beside its artefact,
held by the process doing the work: a second runner (another ``mmbench run``, another Ray
worker) sees it held and leaves it alone, and a process that dies (SIGKILL, a lost node)
releases it with no clean-up. A unit that raised leaves ``.locks/<name>.failed`` with the
error's last lines until it succeeds.
"""

from __future__ import annotations

import fcntl
import hashlib
import inspect
import json
import os
import socket
import time
import traceback
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmbench.config import Config, config_hash, refusal_of_another_config, typed
from mmbench.io import atomic_write_text, remove_dead_temporaries
from mmbench.version import __version__

LOCKS = ".locks"
FAILED_TAIL = 12  # lines of a failure kept for ``mmbench status``


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def run_dir_for(out: Path, cfg: Config) -> Path:
    """The one place that places a suite's run folder: ``out/<variant>/<run id>``."""
    from mmbench.train import run_id
    return Path(out) / cfg.variant / run_id(cfg)


@dataclass
class TrainUnit:
    cfg: Config
    run_dir: Path
    kind: str = "train"

    @property
    def name(self) -> str:
        return self.run_dir.name

    @property
    def key(self) -> str:
        return _digest({"config": config_hash(self.cfg), "version": __version__})

    @property
    def lock(self) -> Path:
        return self.run_dir.parent / LOCKS / f"{self.run_dir.name}.lock"

    def recorded(self) -> dict[str, Any] | None:
        path = self.run_dir / "config.json"
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:  # written non-atomically by train(): being written
            return {}

    def state(self) -> str:
        """``new``, ``partial`` (resumable), ``stale`` (finished by another code version),
        ``done``; a folder that holds another config raises (a suite edited under the same
        ``out``: use another ``out``)."""
        meta = self.recorded()
        if meta is None:
            return "new"
        if meta and meta.get("config_hash") != config_hash(self.cfg):
            raise ValueError(f"{refusal_of_another_config(self.run_dir, meta, self.cfg)}; "
                             f"set another suite.out")
        from mmbench.train import FINAL, damage, is_finished
        if (self.run_dir / FINAL).exists():  # finished once: damage is named, not retrained
            bad = damage(self.run_dir)
            if bad is not None:
                raise ValueError(f"finished run {self.run_dir} is damaged: {bad}; delete the "
                                 "folder to train it again")
        finished = is_finished(self.run_dir)
        if finished and meta.get("version") != __version__:
            return "stale"
        return "done" if finished else "partial"

    def done(self) -> bool:
        return self.state() == "done"

    def progress(self) -> str:
        """``step N/M`` from the run's log, for ``mmbench status``."""
        log = self.run_dir / "log.csv"
        if not log.exists():
            return ""
        try:
            last = log.read_text().strip().splitlines()[-1].split(",")[0]
            return f"step {int(last)}/{self.cfg.train.steps}"
        except (IndexError, ValueError):
            return ""

    def prepare(self) -> None:
        """Clear what would stop ``train`` from continuing or starting this run."""
        if self.recorded() == {}:  # killed while train() wrote it: it rewrites it
            (self.run_dir / "config.json").unlink()
        if self.state() == "stale":  # keep the old run beside, train this version afresh
            meta = self.recorded() or {}
            aside = self.run_dir.with_name(f"{self.run_dir.name}.v{meta.get('version')}")
            os.replace(self.run_dir, aside)

    def run(self) -> None:
        from mmbench.train import train
        self.prepare()
        train(self.cfg, self.run_dir.parent, progress=False)

    def spec(self) -> dict[str, Any]:
        return {"kind": "train", "cfg": self.cfg.raw, "run_dir": str(self.run_dir)}


@dataclass
class SeedGroup:
    """The training runs of one (task, variant, model) at several seeds, trained in one
    process as one vmapped stack (``suite.stack_seeds``); claimed, done and failed as
    its runs are."""

    members: list[TrainUnit]
    kind: str = "train_seeds"

    @property
    def name(self) -> str:
        first = self.members[0].name.rsplit("__seed", 1)[0]
        return f"{first}__seeds{'-'.join(str(m.cfg.seed) for m in self.members)}"

    def done(self) -> bool:
        return all(m.done() for m in self.members)

    def run(self) -> None:
        from mmbench.seedstack import train_seeds
        todo = [m for m in self.members if not m.done()]
        for m in todo:
            m.prepare()
        train_seeds(todo[0].cfg, [m.cfg.seed for m in todo], todo[0].run_dir.parent,
                    progress=False, stack=True)

    def spec(self) -> dict[str, Any]:
        return {"kind": "train_seeds", "members": [m.spec() for m in self.members]}


def group_seeds(units: list[TrainUnit]) -> list[TrainUnit | SeedGroup]:
    """Training units that differ only in their seed, as one ``SeedGroup`` each."""
    groups: dict[str, list[TrainUnit]] = {}
    for u in units:
        groups.setdefault(config_hash(u.cfg.with_seed(0)) + str(u.run_dir.parent),
                          []).append(u)
    return [g[0] if len(g) == 1 else SeedGroup(g) for g in groups.values()]


def _made_by(d: dict[str, list], cfg: Config, params: dict[str, Any]) -> bool:
    """Were a cell's rows (columns as lists) made by this run's config, this package
    version and these corruption parameters?"""
    return (set(d["config_hash"]) == {config_hash(cfg)} and set(d["version"]) == {__version__}
            and {json.loads(p) == params for p in set(d["corruption_params"])} == {True})


def cell_file_name(run_id: str, corruption: str, mods: int, persist: int, modality: str,
                   checkpoint: str, eval_seed: int, adversary: str = "none",
                   budget: int = -1) -> str:
    """The store's cell name; the modality joins it where the store knows modalities, an
    adversary and its budget where there is one."""
    from mmbench.store import cell_name
    if adversary != "none":
        return cell_name(run_id, corruption, mods, persist, checkpoint, eval_seed,
                         modality=modality, adversary=adversary, budget=budget)
    if "modality" in inspect.signature(cell_name).parameters:
        return cell_name(run_id, corruption, mods, persist, checkpoint, eval_seed,
                         modality=modality)
    if modality != "any":
        raise ValueError(f"evaluate.modality '{modality}': this mmbench's results store has "
                         f"no modality key; valid choices: any")
    return cell_name(run_id, corruption, mods, persist, checkpoint, eval_seed)


@dataclass
class EvalUnit:
    run: TrainUnit
    corruption: str
    mods: int
    persist: int
    modality: str
    levels: list[float]
    episodes: int
    checkpoint: str
    eval_seed: int
    results: Path
    kind: str = "eval"
    _params: dict[str, Any] | None = field(default=None, repr=False)
    #: a budgeted adversary's cell at one budget (``none``, -1: the random schedule's)
    adversary: str = "none"
    budget: int = -1

    @property
    def name(self) -> str:
        from mmbench.train import run_id
        return cell_file_name(run_id(self.run.cfg), self.corruption, self.mods, self.persist,
                              self.modality, self.checkpoint, self.eval_seed,
                              self.adversary, self.budget)

    @property
    def path(self) -> Path:
        return self.results / self.name

    @property
    def lock(self) -> Path:
        return self.results / LOCKS / f"{self.name}.lock"

    @property
    def params(self) -> dict[str, Any]:
        """The family's parameters as evaluation will resolve them (part of the key)."""
        if self._params is None:
            from mmbench.corruptions import params_for
            from mmbench.tasks import task_suite
            cfg = self.run.cfg
            self._params = params_for(task_suite(cfg.task.name), self.corruption,
                                      dict(cfg.corruption))
        return self._params

    @property
    def key(self) -> str:
        return _digest({"run": self.run.key, "cell": self.name, "levels": self.levels,
                        "episodes": self.episodes, "params": self.params})

    def state(self) -> str:
        """``new``, ``stale`` (the cell holds rows of another config, version, level list,
        episode count or corruption parameters: redone and replaced atomically) or
        ``done``."""
        if not self.path.exists():
            return "new"
        import pyarrow.parquet as pq
        try:
            t = pq.read_table(self.path, columns=["config_hash", "version", "level",
                                                  "episode", "corruption_params"])
        except Exception:  # noqa: BLE001 - unreadable: redo it
            return "stale"
        d = t.to_pydict()
        want = {(lv, e) for lv in self.levels for e in range(self.episodes)}
        got = list(zip(d["level"], d["episode"], strict=True))
        if self.adversary != "none":  # no level: one budget, every episode
            want = set(range(self.episodes))
            got = list(d["episode"])
        same = (_made_by(d, self.run.cfg, self.params)
                and len(got) == len(want) and set(got) == want)
        return "done" if same else "stale"

    def done(self) -> bool:
        return self.state() == "done"

    def progress(self) -> str:
        return ""

    def run_eval(self) -> None:
        from mmbench.evaluate import Cell, Evaluator
        Evaluator(self.run.run_dir, self.checkpoint, self.eval_seed,
                  results=self.results).evaluate(Cell(
                      self.corruption, self.mods, tuple(self.levels), self.episodes,
                      self.persist, self.modality,
                      adversary=None if self.adversary == "none" else self.adversary,
                      budget=None if self.adversary == "none" else self.budget))

    def spec(self) -> dict[str, Any]:
        return {"kind": "eval", "run": self.run.spec(), "corruption": self.corruption,
                "mods": self.mods, "persist": self.persist, "modality": self.modality,
                "levels": self.levels, "episodes": self.episodes,
                "checkpoint": self.checkpoint, "eval_seed": self.eval_seed,
                "results": str(self.results),
                **({} if self.adversary == "none" else {"adversary": self.adversary,
                                                        "budget": self.budget})}


@dataclass
class ProbeUnit:
    """A probe cell (``mmbench probe``): done when its Parquet under ``<results>/probe/``
    holds rows of this run's config and code version, these levels and this episode count
    and the corruption parameters evaluation would resolve."""

    run: TrainUnit
    corruption: str
    mods: int
    modality: str
    levels: list[float]
    episodes: int
    horizon: int
    checkpoint: str
    eval_seed: int
    fit_seed: int
    results: Path
    kind: str = "probe"
    _params: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        from mmbench.probe import probe_cell_name
        from mmbench.train import run_id
        return probe_cell_name(run_id(self.run.cfg), self.corruption, self.mods,
                               self.modality, self.checkpoint, self.eval_seed, self.fit_seed,
                               self.horizon)

    @property
    def path(self) -> Path:
        from mmbench.probe import probe_folder
        return probe_folder(self.results) / self.name

    @property
    def lock(self) -> Path:
        return self.path.parent / LOCKS / f"{self.name}.lock"

    params = EvalUnit.params

    @property
    def key(self) -> str:
        return _digest({"run": self.run.key, "probe": self.name, "levels": self.levels,
                        "episodes": self.episodes, "params": self.params})

    def state(self) -> str:
        """``new``, ``stale`` (rows of another config, version, level list, episode count or
        corruption parameters: redone) or ``done``."""
        if not self.path.exists():
            return "new"
        import pyarrow.parquet as pq
        try:
            d = pq.read_table(self.path, columns=["config_hash", "version", "level",
                                                  "episodes", "corruption_params"]).to_pydict()
        except Exception:  # noqa: BLE001 - unreadable: redo it
            return "stale"
        same = (_made_by(d, self.run.cfg, self.params)
                and sorted(set(d["level"])) == sorted(float(x) for x in self.levels)
                and set(d["episodes"]) == {self.episodes})
        return "done" if same else "stale"

    def done(self) -> bool:
        return self.state() == "done"

    def progress(self) -> str:
        return ""

    def run_eval(self) -> None:
        from mmbench.probe import ProbeCell, Prober
        Prober(self.run.run_dir, self.checkpoint, self.eval_seed, self.fit_seed,
               results=self.results).probe(ProbeCell(
                   self.corruption, self.mods, tuple(self.levels), self.episodes,
                   self.modality, self.horizon))

    def spec(self) -> dict[str, Any]:
        return {"kind": "probe", "run": self.run.spec(), "corruption": self.corruption,
                "mods": self.mods, "modality": self.modality, "levels": self.levels,
                "episodes": self.episodes, "horizon": self.horizon,
                "checkpoint": self.checkpoint, "eval_seed": self.eval_seed,
                "fit_seed": self.fit_seed, "results": str(self.results)}


def unit_from_spec(spec: dict[str, Any]) -> TrainUnit | EvalUnit | SeedGroup | ProbeUnit:
    """Units travel to workers as plain dicts (picklable, readable in Ray's dashboard)."""
    if spec["kind"] == "probe":
        s = {k: v for k, v in spec.items() if k not in ("kind", "run")}
        return ProbeUnit(run=unit_from_spec(spec["run"]),
                         **{**s, "results": Path(s["results"])})
    if spec["kind"] == "train":
        return TrainUnit(typed(spec["cfg"]), Path(spec["run_dir"]))
    if spec["kind"] == "train_seeds":
        return SeedGroup([TrainUnit(typed(m["cfg"]), Path(m["run_dir"]))
                          for m in spec["members"]])
    s = dict(spec)
    run = unit_from_spec(s.pop("run"))
    s.pop("kind")
    return EvalUnit(run=run, **{**s, "results": Path(s["results"])})


# -- claims and records --------------------------------------------------------------------

def holder_info() -> dict[str, Any]:
    return {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}


class Claim:
    """An exclusive, non-blocking ``flock`` on a unit's lock file, released at exit or
    when the holding process dies."""

    def __init__(self, lock: Path):
        self.lock = Path(lock)
        self.fd: int | None = None
        self.holder: dict[str, Any] = {}

    def __enter__(self) -> Claim:
        self.lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.holder = read_holder(self.lock)
            os.close(fd)
            return self
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(holder_info()).encode(), 0)
        except OSError as e:  # a full disk: name the claim file (os.pwrite names none)
            os.close(fd)
            raise OSError(e.errno, e.strerror, str(self.lock)) from None
        self.fd = fd
        return self

    @property
    def acquired(self) -> bool:
        return self.fd is not None

    def __exit__(self, *exc: Any) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing releases the flock
            self.fd = None


def read_holder(lock: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(lock).read_text() or "{}")
    except (OSError, json.JSONDecodeError):
        return {}


def is_held(lock: Path) -> dict[str, Any] | None:
    """The holder's record when another process holds ``lock``, else None."""
    lock = Path(lock)
    if not lock.exists():
        return None
    fd = os.open(lock, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return read_holder(lock) or {"pid": "?"}
    finally:
        os.close(fd)  # also drops the shared lock taken above
    return None


def failed_path(unit: TrainUnit | EvalUnit) -> Path:
    return unit.lock.with_suffix(".failed")


#: what a claim file says of a unit that failed where its record could not be written
UNRECORDED = b'{"failed":1}'


def mark_unrecorded(claim: Claim) -> None:
    """Overwrite the claim file's holder record, in place, with ``UNRECORDED``: shorter
    than what it replaces, so it needs no new block of a full disk, and ``status`` counts
    the unit as ``unknown`` (failed, error lost), not as left to do."""
    if claim.fd is None:
        return
    try:
        os.pwrite(claim.fd, UNRECORDED, 0)
        os.ftruncate(claim.fd, len(UNRECORDED))
    except OSError:
        pass  # nothing more can be said on this disk


def unrecorded_failure(unit: TrainUnit | EvalUnit) -> bool:
    return read_holder(unit.lock).get("failed") == 1


def read_failure(unit: TrainUnit | EvalUnit) -> dict[str, Any] | None:
    p = failed_path(unit)
    if not p.exists():
        return None
    try:
        rec = json.loads(p.read_text())
    except json.JSONDecodeError:
        return None
    return rec if rec.get("key") == unit.key else None


def held(unit: TrainUnit | EvalUnit | SeedGroup) -> dict[str, Any] | None:
    """The record of another process holding the unit (any run of a seed group)."""
    for part in (unit.members if isinstance(unit, SeedGroup) else [unit]):
        if (h := is_held(part.lock)) is not None:
            return h
    return None


def describe_holder(h: dict[str, Any]) -> str:
    since = time.strftime("%H:%M:%S", time.localtime(h["since"])) if "since" in h else "?"
    return f"pid {h.get('pid', '?')} on {h.get('host', '?')}, since {since}"


def execute(spec: dict[str, Any], threads: int = 0) -> dict[str, Any]:
    """Run one unit where this process is: claim it, skip it if done meanwhile, run it,
    record a failure. Returns ``{"name", "outcome": ran|done|busy|failed, ...}``; never
    raises for the unit's own errors, so one bad unit does not stop a pool."""
    if threads:
        import torch
        torch.set_num_threads(threads)
    unit = unit_from_spec(spec)
    out: dict[str, Any] = {"name": unit.name, "kind": unit.kind}
    # a seed group is claimed, failed and cleared as each of its runs
    parts = unit.members if isinstance(unit, SeedGroup) else [unit]
    for folder in {p.lock.parent for p in parts}:  # records killed writers left
        remove_dead_temporaries(folder)
    with ExitStack() as stack:
        claims = []
        for part in parts:
            claim = stack.enter_context(Claim(part.lock))
            if not claim.acquired:
                return {**out, "outcome": "busy", "holder": claim.holder}
            claims.append(claim)
        if unit.done():
            return {**out, "outcome": "done"}
        try:
            unit.run_eval() if isinstance(unit, EvalUnit | ProbeUnit) else unit.run()
        except Exception as e:  # noqa: BLE001 - recorded for `mmbench status`
            tail = traceback.format_exc().strip().splitlines()[-FAILED_TAIL:]
            for part in parts:
                rec = {"key": part.key, "error": f"{type(e).__name__}: {e}", "tail": tail,
                       **holder_info()}
                try:  # a full disk may refuse the record too: then the claim says so
                    atomic_write_text(failed_path(part), json.dumps(rec))
                except OSError:
                    mark_unrecorded(claims[parts.index(part)])
            return {**out, "outcome": "failed", "error": rec["error"]}
        for part in parts:
            failed_path(part).unlink(missing_ok=True)
        return {**out, "outcome": "ran"}
