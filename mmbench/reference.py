"""``mmbench report --with BUNDLE``: a new model beside shipped reference results, without
retraining the reference's models.

The paired design makes this sound: every model evaluated at the same evaluation seed meets
the same episode starts and the same corruption events, so a new model's cells pair with a
shipped baseline's by (cell, level, episode) and by seed index, exactly as if both had been
run together. That holds only where everything but the model was the same. So before any
row is combined, every run of the new results is compared with the reference's run of the
same task and variant, key by key over the resolved config: a difference in any task,
training, SAC, model-independent or corruption setting is one line naming the keys, never a
silent pairing. What may differ: the model's own section, the seed, the device, and the
run-time keys that the config hash ignores too.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pandas as pd

from mmbench.config import _dotted, _hashed_view

#: config keys a comparison ignores beyond those the config hash ignores (``train.threads``
#: and the like: ``config.HASH_RULES``): the model under test, the seed, the variant's name
#: (its settings are compared) and the device (it changes float rounding, not a setting)
IGNORED_SECTIONS = ("model",)
IGNORED_KEYS = ("seed", "variant", "train.device")
#: how many differing keys the refusal names
SHOWN = 6


def compared(cfg: dict[str, Any]) -> dict[str, Any]:
    """The settings of a run that must equal the reference's for its rows to pair: what
    its config hash covers (``config._hashed_view``), less ``IGNORED_*``."""
    flat = _dotted(_hashed_view(cfg))
    return {k: v for k, v in flat.items()
            if k not in IGNORED_KEYS and k.split(".", 1)[0] not in IGNORED_SECTIONS}


def differences(ours: dict[str, Any], ref: dict[str, Any]) -> list[str]:
    """The keys whose values differ (or that one side lacks), sorted."""
    a, b = compared(ours), compared(ref)
    return sorted(k for k in a.keys() | b.keys() if a.get(k, "<unset>") != b.get(k, "<unset>"))


def _where(cfg: dict[str, Any]) -> tuple[str, str]:
    return str(cfg.get("task", {}).get("name", "")), str(cfg.get("variant", "") or "")


def _metas_of_bundle(path: Path) -> dict[str, dict[str, Any]]:
    """Each packed run's ``config.json`` (its config, and where and how it was trained)."""
    from mmbench.bundle import verified_members
    out = {}
    for name, data in verified_members(path).items():
        if name.startswith("configs/") and name.endswith(".json"):
            meta = json.loads(data)
            out[str(meta.get("run_id", name))] = meta
    return out


def _configs_of_bundle(path: Path) -> dict[str, dict[str, Any]]:
    return {rid: meta["config"] for rid, meta in _metas_of_bundle(path).items()}


def _metas_of_runs(runs: Path, run_ids: set[str]) -> dict[str, dict[str, Any]]:
    from mmbench.report.load import config_files
    out = {}
    for path in config_files(runs):
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        rid = str(meta.get("run_id", path.parent.name))
        if rid in run_ids and isinstance(meta.get("config"), dict):
            out.setdefault(rid, meta)
    return out


def _numerics(meta: dict[str, Any]) -> str:
    """What a run's float rounding depends on beyond its settings: the CPU kind (or GPU)
    and the torch thread count (a suite's worker has one thread, ``jobs = 1`` all cores)."""
    cost = meta.get("cost") if isinstance(meta.get("cost"), dict) else {}
    cpu = cost.get("cpu") if isinstance(cost.get("cpu"), dict) else {}
    where = cost.get("gpu") or f"{cpu.get('model', '?')} {cpu.get('isa', '?')}"
    return f"{where}, {cost.get('torch_threads', '?')} torch thread(s)"


def numerics_note(ours: dict[str, dict], reference: dict[str, dict], ref_path: Path) -> str:
    """A line for the report when our runs were trained where or how the reference's were
    not: still paired on the same streams and comparable, but not its numbers bit for bit
    (rounding differs as another seed's would); empty where every run matches."""
    a = sorted({_numerics(m) for m in ours.values()})
    b = sorted({_numerics(m) for m in reference.values()})
    if set(a) <= set(b):
        return ""
    return (f"trained on {'; '.join(a)}, the reference {ref_path.name} on {'; '.join(b)}: "
            "paired and comparable, not bit-identical to runs of the same settings there")


def source_metas(path: Path, df: pd.DataFrame, runs: Path | None) -> dict[str, dict]:
    """The ``config.json`` of every run whose rows ``path`` holds: a bundle's own, else the
    run folders under ``runs``; a run without one is refused (it cannot be compared)."""
    from mmbench.report.load import is_bundle
    ids = set(df["run_id"].astype(str))
    found = _metas_of_bundle(path) if is_bundle(path) else (
        _metas_of_runs(runs, ids) if runs is not None else {})
    missing = sorted(ids - set(found))
    if missing:
        hint = ("" if is_bundle(path) else
                " (give --runs, the folder of its run folders, or report from its bundle)")
        raise ValueError(f"--with: the settings of run '{missing[0]}' of {path} are unknown"
                         f"{hint}; rows are paired with a reference only when they are "
                         f"known equal")
    return {rid: found[rid] for rid in ids}


def check_comparable(ours: dict[str, dict], reference: dict[str, dict], ref_path: Path
                     ) -> None:
    """Every run of ours against the reference's run of its task and variant: one line
    naming the keys that differ, or the (task, variant) the reference lacks."""
    by_where: dict[tuple[str, str], tuple[str, dict]] = {}
    for rid, cfg in sorted(reference.items()):
        by_where.setdefault(_where(cfg), (rid, cfg))
    for rid, cfg in sorted(ours.items()):
        where = _where(cfg)
        if where not in by_where:
            have = ", ".join(sorted({f"{t}{'/' + v if v else ''}" for t, v in by_where}))
            raise ValueError(f"--with {ref_path}: run '{rid}' is of task "
                             f"{where[0]}{'/' + where[1] if where[1] else ''}, which the "
                             f"reference does not hold; it holds: {have}")
        ref_id, ref = by_where[where]
        diff = differences(cfg, ref)
        if diff:
            a, b = compared(cfg), compared(ref)
            shown = "; ".join(f"{k} = {a.get(k, '<unset>')!r} vs {b.get(k, '<unset>')!r}"
                              for k in diff[:SHOWN])
            more = f" (and {len(diff) - SHOWN} more)" if len(diff) > SHOWN else ""
            raise ValueError(f"--with {ref_path}: not comparable: run '{rid}' differs from "
                             f"the reference's '{ref_id}' in {len(diff)} setting(s): "
                             f"{shown}{more}")


#: per-row settings of the evaluation that must agree wherever a family is in both
ROW_KEYS = ("eval_seed", "corruption_params")


def check_rows(ours: pd.DataFrame, ref: pd.DataFrame, ref_path: Path) -> None:
    """The evaluation's own settings, family by family where both sides evaluated it: the
    evaluation seed (the episodes and corruption streams) and the corruption parameters."""
    for family in sorted(set(ours["corruption"].astype(str)) & set(ref["corruption"].astype(str))):
        a = ours[ours["corruption"].astype(str) == family]
        b = ref[ref["corruption"].astype(str) == family]
        for col in ROW_KEYS:
            va, vb = set(a[col].astype(str)), set(b[col].astype(str))
            if va != vb:
                raise ValueError(f"--with {ref_path}: not comparable: {family} was evaluated "
                                 f"with {col} {sorted(va)} here and {sorted(vb)} in the "
                                 "reference")


def with_reference(df: pd.DataFrame, sources: list[Path], runs: Path | None,
                   references: list[Path]) -> tuple[pd.DataFrame, list[str]]:
    """The rows of ``df`` (from ``sources``) and of each reference bundle together, after
    ``check_comparable``; a model in both is refused (``--with`` adds the models you did
    not train), as are two references holding one model. Beside them, the report's lines
    where our runs' numerics differ from a reference's (``numerics_note``)."""
    from mmbench.bundle import read_bundle
    from mmbench.report.load import is_bundle, normalise
    if len(sources) != 1:
        raise ValueError("--with: give one --results (the new model's) beside the reference")
    metas = source_metas(sources[0], df, runs)
    ours = {rid: meta["config"] for rid, meta in metas.items()}
    frames, have, notes = [df], set(df["model"].astype(str)), []
    for ref in references:
        if not is_bundle(ref):
            raise ValueError(f"--with '{ref}': a reference is a verified bundle (.tar.gz)")
        rows, _ = read_bundle(ref)
        ref_metas = _metas_of_bundle(ref)
        check_comparable(ours, {r: m["config"] for r, m in ref_metas.items()}, ref)
        check_rows(df, rows, ref)
        both = sorted(have & set(rows["model"].astype(str)))
        if both:
            raise ValueError(f"--with {ref}: model '{both[0]}' is in the results and in the "
                             "reference; --with adds the models you did not train")
        have |= set(rows["model"].astype(str))
        frames.append(rows)
        notes += [n for n in [numerics_note(metas, ref_metas, ref)] if n]
    return normalise(pd.concat(frames, ignore_index=True)), notes


# -- resuming a study from its committed bundles -----------------------------------------
#: a cell's file name inside a bundle: one plain name, never a path
_CELL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=+-]{0,200}\.parquet")


def extract(bundle: Path, results: Path) -> dict[str, int]:
    """The verified result and probe cells of ``bundle`` written into the results folder
    ``results`` (probe cells under its ``probe/``), so that ``mmbench run`` of the suite
    that made them finds them done and trains none of the runs they came from
    (``runner.settled``): a study resumes from what was committed. A cell already there is
    kept (identical or not: a local cell may be newer); a member name that is not one
    plain ``*.parquet`` name is refused before anything is written."""
    from mmbench.bundle import verified_members
    from mmbench.io import atomic_write
    from mmbench.probe import probe_folder
    files = verified_members(Path(bundle))
    where = {"results/": Path(results), "probe/": probe_folder(Path(results))}
    todo = []
    for name, data in sorted(files.items()):
        prefix = next((p for p in where if name.startswith(p)), None)
        if prefix is None:
            continue  # configs, films and the manifest stay in the bundle
        base = name[len(prefix):]
        if not _CELL_NAME.fullmatch(base):
            raise ValueError(f"bundle '{bundle}': member '{name}' is not a plain cell name; "
                             "nothing extracted")
        todo.append((where[prefix] / base, data))
    counts = {"written": 0, "kept": 0}
    for path, data in todo:
        if path.exists():
            counts["kept"] += 1
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda p, data=data: p.write_bytes(data))
        counts["written"] += 1
    return counts
