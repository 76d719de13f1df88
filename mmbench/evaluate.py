"""``mmbench evaluate``: returns of a trained run under a corruption family at each level.

Every episode index ``i`` has the same start state and the same corruption stream for
every model and seed (paired comparisons): both are functions of (evaluation seed, i).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from mmbench.agent import build_agent, pick_device, run_episodes
from mmbench.corruptions import CORRUPTIONS, params_for
from mmbench.corruptions.schedule import ANY, CorruptionWrapper, target_candidates
from mmbench.io import check_torch_file, load_json, load_torch
from mmbench.protocol import CHECKPOINTS, PAPER_LEVELS
from mmbench.store import cell_name, write_cell
from mmbench.tasks import make_env, task_suite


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
    path = Path(run_dir) / f"checkpoint_{checkpoint}.pt"
    if not path.exists():
        raise FileNotFoundError(f"run '{run_dir}' has no {checkpoint} checkpoint (unfinished?)")
    return check_torch_file(path)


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


def families_for(meta: dict[str, Any], mods: int = 1) -> list[str]:
    """Every registered family that can corrupt ``mods`` modalities of the run's task at
    once (``--corruption all``: with ``--mods 2``, image-only families drop out on a task
    with one image modality)."""
    return [e.name for e in CORRUPTIONS if len(e.obj.candidates(meta["modalities"])) >= mods]


def _bank_for(corruption: str, make: Callable, eval_seed: int, params: dict[str, Any]):
    """The hallucination bank, filled from a seeded warm-up rollout (model-independent)."""
    if corruption != "hallucination":
        return None
    from mmbench.corruptions import make_bank  # provided with the hallucination family
    return make_bank(make, eval_seed, params)


class EnvPool:
    """Clean task envs kept open across the evaluation cells of one process.

    ``evaluate_run`` builds ``batch`` envs per cell and closes them at its end; on MuJoCo
    and Fetch each holds a GL context that costs far more to build than an env costs to
    reset (10 Hopper envs at 32x32: ~1.3-1.8 s on the 2-vCPU box, ~half of a 10-episode,
    2-level cell of the 300-step test run; see ``bench/evaluate.py --breakdown``, results/
    throughput-eval-bf16.md). Given ``pool=``, ``evaluate_run`` takes its envs from here
    and leaves them open for the next cell of the same task, as it already reuses them
    across levels and episode batches: every episode starts from ``reset(seed=...)``, so
    its returns do not depend on what the env ran before.

    Holds the envs of one (task config, background mask) at a time: asking for another
    closes the held ones. ``close()``, or the end of a ``with`` block, closes them all::

        with EnvPool() as pool:
            for run in runs:
                evaluate_run(run, "gaussian", pool=pool)
    """

    def __init__(self) -> None:
        self._key: str | None = None
        self._envs: list[Any] = []

    def take(self, task: dict[str, Any], background: bool, n: int) -> list[Any]:
        """``n`` envs of the task (built as ``make_env(task, background)``), reused."""
        key = json.dumps([task, bool(background)], sort_keys=True, default=str)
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


def evaluate_run(run_dir: Path, corruption: str = "gaussian", mods: int = 1,
                 levels: list[float] | tuple[float, ...] = PAPER_LEVELS, episodes: int = 50,
                 persist: int = 1, checkpoint: str = "best", results: Path = Path("results"),
                 eval_seed: int = 0, corruption_overrides: dict[str, Any] | None = None,
                 device: str | None = None, batch: int = 10,
                 on_episode: Callable[[], None] | None = None,
                 modality: str | None = None, pool: EnvPool | None = None) -> pd.DataFrame:
    """Evaluate one cell and write it to the results store. ``modality``: corrupt only
    that modality (the modality ablation); None or ``any``: ``mods`` drawn uniformly.
    ``pool``: take the envs from it and leave them open (see ``EnvPool``); without one
    they are built here and closed at the end."""
    run_dir = Path(run_dir)
    meta = load_run(run_dir)
    levels = [float(x) for x in levels]
    modality = None if modality in (None, ANY) else str(modality)
    check_request(meta, corruption, mods, levels, persist, checkpoint, modality)
    ckpt_path = checkpoint_path(run_dir, checkpoint)
    cfg = meta["config"]
    dev = pick_device(device or cfg["train"]["device"])
    suite = task_suite(cfg["task"]["name"])
    params = params_for(suite, corruption,
                        corruption_overrides or cfg.get("corruption", {}))
    masks = CORRUPTIONS.get(corruption).needs_background
    bank = _bank_for(corruption, lambda: make_env(cfg["task"], masks), eval_seed, params)

    rows: list[dict[str, Any]] = []
    n_envs = min(batch, episodes)
    bare = (pool.take(cfg["task"], masks, n_envs) if pool is not None
            else [make_env(cfg["task"], masks) for _ in range(n_envs)])
    envs = [CorruptionWrapper(e, corruption, levels[0], mods, persist, params, seed=eval_seed,
                              bank=bank, modality=modality) for e in bare]
    agent = build_agent(cfg, envs[0], dev, train=False)  # the spaces: no extra env to build
    # every parameter that defines the task (its defaults included, e.g. Fetch's point
    # count and crop box), with the run's own settings on top
    task_params = {**envs[0].unwrapped.task_params, **cfg["task"]["params"]}
    ckpt = load_torch(ckpt_path, map_location=dev)
    agent.load_state_dict(ckpt["agent"])
    failed = True
    try:
        rolled = []
        for level in levels:
            for e in envs:
                e.set_level(level)
            rolled += [(level, r) for r in run_episodes(agent, envs, episodes, eval_seed,
                                                         on_episode=on_episode)]
        failed = False
    finally:
        if pool is None:
            for e in envs:
                e.close()
        elif failed:  # envs left mid-episode by an error: not handed to the next cell
            pool.close()
    for level, r in rolled:
        n_corrupt = sum(r["corrupted"].values())
        rows.append({
            "level": level, "episode": r["episode"], "return": r["return"],
            "length": r["length"], "corrupted_steps": json.dumps(r["corrupted"]),
            # every step but the first observation can be corrupted: length chances
            "corrupted_rate": n_corrupt / max(1, mods * r["length"]),
        })
    df = pd.DataFrame(rows)
    df["task"] = cfg["task"]["name"]
    df["variant"] = cfg.get("variant", "")
    df["model"] = cfg["model"]["name"]
    df["seed"] = int(cfg["seed"])
    df["checkpoint"] = checkpoint
    df["checkpoint_step"] = int(ckpt.get("step", -1))
    df["corruption"] = corruption
    df["mods"] = mods
    df["persist"] = persist
    df["modality"] = modality or ANY
    df["eval_seed"] = eval_seed
    df["run_id"] = meta["run_id"]
    df["config_hash"] = meta["config_hash"]
    df["task_params"] = json.dumps(task_params, sort_keys=True, default=str)
    df["corruption_params"] = json.dumps(params, sort_keys=True)
    df["version"] = meta["version"]
    name = cell_name(meta["run_id"], corruption, mods, persist, checkpoint, eval_seed,
                     modality)
    write_cell(Path(results), name, df)
    return df


def summary(df: pd.DataFrame) -> pd.DataFrame:
    """Mean return per level (one run): the robustness curve printed after evaluating."""
    return df.groupby("level")["return"].agg(["mean", "std", "count"]).reset_index()


__all__ = ["CHECKPOINTS", "PAPER_LEVELS", "EnvPool", "checkpoint_path", "evaluate_run",
           "families_for", "summary"]
