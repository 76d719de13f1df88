"""``mmbench probe``: what a trained run's latents do on clean and corrupted episodes.

The probe plays the evaluation episodes of a cell exactly as ``mmbench evaluate`` does (the
same envs, the same paired start states via ``episode_seed``, the same corruption schedule
and the same batch of episodes side by side; the policy's actions are unchanged), and
records at every step, through the model's one probe method ``FusionModel.probe_step``, the
modality latents, the fused policy features, the transition prediction and the fusion
weights where the model has them, the modalities corrupted (``info["corrupted"]``) and the
true state (``info["state"]``). From these, per level and per latent (each modality's and
the fused one):

* **temporal-distance fidelity** — Spearman's rho between the latent distance
  ``||z_i - z_j||`` and the step distance ``|i - j|`` over the pairs of an episode at most
  ``horizon`` steps apart, and the distribution of ``||z_{t+1} - z_t||`` (MetricMM's L+
  pulls it to 1; for the other models it is reported, not asserted);
* **corruption detection** — a per-modality anomaly score, the distance of the modality's
  latent to the transition prediction ``T(z_{t-1}, a_{t-1})`` for models that expose one
  (MetricMM, alpha-MDF) and to the mean of the other modalities' latents for the others,
  and its AUROC for telling corrupted from clean modality observations;
* **weight on the corrupted modality** — the mean fusion weight on corrupted against clean
  modality observations, for models that expose weights (MetricMM, alpha-MDF, LinearComb);
* **state decodability** — R^2 of a ridge regression from the latent to the true state,
  fitted on clean episodes of ``fit_seed`` and tested on each level's episodes of
  ``eval_seed``.

Rows (``COLUMNS``, declared once as ``mmbench.results`` declares the evaluation rows) go to
their own cell files under ``<results>/probe/``, beside (never among) the evaluation cells:
``mmbench report`` and ``store.read_results`` read ``<results>/*.parquet`` only. Metrics
are numpy and scipy only: AUROC by the rank (Mann-Whitney) formula, ridge in closed form,
PCA by SVD.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from mmbench.agent import episode_seed, obs_to_torch
from mmbench.corruptions.registry import ANY
from mmbench.evaluate import Cell, EnvPool, Evaluator
from mmbench.io import atomic_write, read_parquet, remove_dead_temporaries
from mmbench.protocol import CHECKPOINTS
from mmbench.results import Column, _cast

#: the ``latent`` of the fused policy features (the other rows name a modality)
FUSED = "fused"
#: the results store's sub-folder of probe cells
PROBE_DIR = "probe"
HORIZON_MAX = 1000
#: the false-positive rates at which a ROC curve's true-positive rate is kept (``roc_tpr``)
FPR_GRID = np.linspace(0.0, 1.0, 21)
#: ridge penalty per sample on standardised latents (``ridge_fit``)
RIDGE_ALPHA = 1e-3

#: in Parquet column order
COLUMNS: tuple[Column, ...] = (
    Column("task", "string", "registered task the run was trained on"),
    Column("variant", "string", "a suite's name for a task variant; empty for the plain task"),
    Column("model", "string", "registered fusion model of the run"),
    Column("seed", "int64", "training seed of the run"),
    Column("checkpoint", "string", "checkpoint probed: `best` or `final`"),
    Column("checkpoint_step", "int64", "environment step the checkpoint was saved at (-1: "
           "not said)"),
    Column("corruption", "string", "corruption family of the cell"),
    Column("mods", "int64", "modalities corrupted at once at each corrupted step"),
    Column("modality", "string", "the one modality corrupted, or `any`: `mods` of them "
           "drawn uniformly"),
    Column("level", "float64", "probability that a corruption event starts at a step (0: "
           "the clean episodes)"),
    Column("latent", "string", "what the row measures: a modality's latent (its key) or "
           "`fused`, the policy features; detection and weight columns of `fused` pool "
           "every modality"),
    Column("eval_seed", "int64", "evaluation seed of the probed episodes (paired with "
           "`evaluate`'s)"),
    Column("fit_seed", "int64", "evaluation seed of the clean episodes the ridge "
                                "regression and the PCA were fitted on"),
    Column("horizon", "int64", "largest step distance |i - j| of the pairs of `spearman`"),
    Column("episodes", "int64", "episodes probed at this level"),
    Column("fit_episodes", "int64", "clean episodes of `fit_seed` the ridge was fitted on"),
    Column("steps", "int64", "steps (latents) probed at this level, all episodes"),
    Column("pairs", "int64", "(i, j) pairs behind `spearman` and `dist_gap`"),
    Column("corrupted_obs", "int64", "modality observations corrupted at steps t >= 1 "
           "(this modality's, or every modality's for `fused`)"),
    Column("clean_obs", "int64", "modality observations clean at steps t >= 1"),
    Column("has_prediction", "boolean", "the model exposes a transition prediction: the "
           "anomaly score is the distance to it, else to the mean of the other modalities"),
    Column("has_weights", "boolean", "the model exposes fusion weights (`weight_*` defined)"),
    Column("unit_target", "boolean", "the model trains ||z_{t+1} - z_t|| towards 1 (L+ with "
           "a non-zero weight); otherwise the step norms are what it learned unasked"),
    Column("spearman", "float64", "Spearman rho of latent distance against step distance "
           "over the pairs within an episode at most `horizon` apart (1: a perfect metric "
           "latent)"),
    Column("dist_gap", "string", "JSON list: mean latent distance at step distance 1 .. "
           "`horizon`"),
    Column("step_norm_mean", "float64", "mean of ||z_{t+1} - z_t|| (L+'s target: 1)"),
    Column("step_norm_std", "float64", "standard deviation of ||z_{t+1} - z_t||"),
    Column("step_norm_q10", "float64", "10% quantile of ||z_{t+1} - z_t||"),
    Column("step_norm_median", "float64", "median of ||z_{t+1} - z_t||"),
    Column("step_norm_q90", "float64", "90% quantile of ||z_{t+1} - z_t||"),
    Column("auroc", "float64", "AUROC of the anomaly score for corrupted against clean "
           "modality observations (t >= 1); NaN without both (the clean level)"),
    Column("roc_tpr", "string", "JSON list: the ROC curve's true-positive rate at "
           "false-positive rates 0, 0.05, .., 1; `null` where `auroc` is NaN"),
    Column("weight_corrupted", "float64", "mean fusion weight on corrupted modality "
           "observations; NaN without weights or corrupted observations"),
    Column("weight_clean", "float64", "mean fusion weight on clean modality observations"),
    Column("r2", "float64", "R^2 (averaged over the state's dimensions) of the ridge "
           "regression latent -> true state fitted on the clean `fit_seed` episodes, on "
           "this level's episodes"),
    Column("mean_return", "float64", "mean return of this level's episodes (those of "
           "`evaluate` on the same cell)"),
    Column("trajectory", "string", "JSON, `fused` rows: episode 0 projected on the first "
           "two principal axes of the clean `fit_seed` features (`xy`) with a state value "
           "per step (`c`, named by `colour`: the pendulum's angle); `null` otherwise"),
    Column("run_id", "string", "run folder name"),
    Column("config_hash", "string", "hash of the run's resolved config"),
    Column("version", "string", "mmbench version that trained the run"),
    Column("corruption_params", "string", "JSON object: the family's parameters"),
    Column("cell_seconds", "float64", "wall time of the whole probe cell"),
)
NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
DTYPES: dict[str, str] = {c.name: c.dtype for c in COLUMNS}
#: the columns that measure the machine, left out when two probes are compared
TIMING: tuple[str, ...] = ("cell_seconds",)


def markdown_table() -> str:
    """The probe's columns as the documentation shows them."""
    lines = ["| name | type | meaning |", "| --- | --- | --- |"]
    lines += [f"| `{c.name}` | {c.dtype} | {c.doc.replace('|', chr(92) + '|')} |"
              for c in COLUMNS]
    return "\n".join(lines) + "\n"


def row(**values: Any) -> dict[str, Any]:
    """One probe row in column order; a missing or unknown column is an error here."""
    missing, extra = sorted(set(NAMES) - set(values)), sorted(set(values) - set(NAMES))
    if missing or extra:
        raise ValueError(f"a probe row would lack {missing} / carry {extra} "
                         "(schema: mmbench/probe.py)")
    return {n: values[n] for n in NAMES}


def frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Probe rows as one frame in the schema's order and dtypes."""
    df = pd.DataFrame(rows, columns=list(NAMES))
    return pd.DataFrame({n: _cast(df[n], DTYPES[n]) for n in NAMES}).reset_index(drop=True)


# -- metrics (numpy / scipy) ----------------------------------------------------------------

def _nan() -> float:
    return float("nan")


def pair_index(length: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (i, j) of every pair 0 <= i < j < length with j - i <= horizon."""
    gaps = [np.arange(length - d) for d in range(1, min(horizon, length - 1) + 1)]
    if not gaps:
        return np.zeros(0, int), np.zeros(0, int)
    i = np.concatenate(gaps)
    j = np.concatenate([g + d for d, g in enumerate(gaps, start=1)])
    return i, j


def temporal_fidelity(trajs: list[np.ndarray], horizon: int) -> dict[str, Any]:
    """Spearman rho of ||z_i - z_j|| against |i - j| over the pairs of each trajectory
    (T, D) at most ``horizon`` apart, pooled; the mean distance at each step distance."""
    gaps, dists = [], []
    for z in trajs:
        i, j = pair_index(len(z), horizon)
        gaps.append(j - i)
        dists.append(np.linalg.norm(z[j] - z[i], axis=-1))
    g = np.concatenate(gaps) if gaps else np.zeros(0, int)
    d = np.concatenate(dists) if dists else np.zeros(0)
    by_gap = [float(d[g == k].mean()) if (g == k).any() else None
              for k in range(1, horizon + 1)]
    rho = _nan()
    if len(d) > 2 and np.ptp(g) > 0 and np.ptp(d) > 0:
        # distances equal to 1e-9 of the largest are ties: rounding error in the norms
        # would otherwise order equal distances at random and pull rho below 1
        from scipy import stats  # here: its import costs every report process ~1.2 s
        rho = float(stats.spearmanr(g, np.round(d / d.max(), 9)).statistic)
    return {"spearman": rho, "pairs": int(len(d)), "dist_gap": by_gap}


def step_norms(trajs: list[np.ndarray]) -> np.ndarray:
    """||z_{t+1} - z_t|| of every step of every trajectory (T, D)."""
    parts = [np.linalg.norm(np.diff(z, axis=0), axis=-1) for z in trajs if len(z) > 1]
    return np.concatenate(parts) if parts else np.zeros(0)


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """The area under the ROC curve of ``scores`` for ``labels`` (True: positive), by the
    rank (Mann-Whitney U) formula with ties at their mean rank; NaN without both."""
    s = np.asarray(scores, float).ravel()
    y = np.asarray(labels, bool).ravel()
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return _nan()
    from scipy.stats import rankdata
    ranks = rankdata(s)
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def roc_tpr(scores: np.ndarray, labels: np.ndarray, grid: np.ndarray = FPR_GRID
            ) -> list[float] | None:
    """The ROC curve's true-positive rate at each false-positive rate of ``grid``: the
    highest reached by a threshold whose false-positive rate is at most that one (the
    step curve through every distinct score); None without both classes."""
    s = np.asarray(scores, float).ravel()
    y = np.asarray(labels, bool).ravel()
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return None
    order = np.argsort(-s, kind="mergesort")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]  # one point per distinct score
    tpr = np.r_[0.0, np.cumsum(y)[last] / n1]
    fpr = np.r_[0.0, np.cumsum(~y)[last] / n0]
    return [float(tpr[fpr <= g + 1e-12].max()) for g in grid]


def anomaly_scores(latents: np.ndarray, prediction: np.ndarray | None) -> np.ndarray:
    """Per step and modality (T, N): the distance of each modality latent (T, N, D) to the
    transition prediction (T, D), or without one to the mean of the other modalities'
    latents (NaN for a single modality)."""
    if prediction is not None:
        return np.linalg.norm(latents - prediction[:, None, :], axis=-1)
    n = latents.shape[1]
    if n < 2:
        return np.full(latents.shape[:2], np.nan)
    others = (latents.sum(1, keepdims=True) - latents) / (n - 1)
    return np.linalg.norm(latents - others, axis=-1)


@dataclass(frozen=True)
class Ridge:
    """A ridge regression fitted in closed form on standardised inputs."""

    x_mean: np.ndarray
    x_scale: np.ndarray
    y_mean: np.ndarray
    coef: np.ndarray

    def predict(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.x_mean) / self.x_scale) @ self.coef + self.y_mean


def ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float = RIDGE_ALPHA) -> Ridge:
    """W = (X'X + alpha n I)^-1 X'Y on centred, unit-variance X and centred Y."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    mx, my = x.mean(0), y.mean(0)
    sx = x.std(0)
    sx = np.where(sx > 1e-12, sx, 1.0)
    xs = (x - mx) / sx
    gram = xs.T @ xs + alpha * len(x) * np.eye(x.shape[1])
    return Ridge(mx, sx, my, np.linalg.solve(gram, xs.T @ (y - my)))


def r2_score(y: np.ndarray, pred: np.ndarray) -> float:
    """1 - SS_res / SS_tot per output dimension, averaged over the dimensions that vary."""
    y = np.asarray(y, np.float64)
    pred = np.asarray(pred, np.float64)
    tot = ((y - y.mean(0)) ** 2).sum(0)
    res = ((y - pred) ** 2).sum(0)
    keep = tot > 1e-12
    return float(np.mean(1.0 - res[keep] / tot[keep])) if keep.any() else _nan()


def pca_basis(x: np.ndarray, k: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The mean and the first ``k`` principal axes (k, D) of ``x`` (SVD of the centred)."""
    x = np.asarray(x, np.float64)
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    axes = vt[:k]
    if len(axes) < k:
        axes = np.vstack([axes, np.zeros((k - len(axes), x.shape[1]))])
    return mean, axes


def state_colour(task: str, states: np.ndarray) -> tuple[str, np.ndarray]:
    """What colours a latent trajectory: the pendulum's angle (from its state cos, sin,
    velocity), else the state's first dimension."""
    if task.startswith("pendulum") and states.shape[1] >= 2:
        return "angle", np.arctan2(states[:, 1], states[:, 0])
    return "state[0]", states[:, 0]


# -- the rollout ----------------------------------------------------------------------------

@dataclass
class Episode:
    """One probed episode, a row per step the policy acted on."""

    episode: int
    latents: np.ndarray  # (T, N, D)
    features: np.ndarray  # (T, F)
    prediction: np.ndarray | None  # (T, D)
    weights: np.ndarray | None  # (T, N)
    corrupted: np.ndarray  # (T, N) bool, in the model's key order
    state: np.ndarray  # (T, S) info["state"] of each step's observation
    ret: float
    length: int


def _np(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else t.detach().float().cpu().numpy()


def rollout(agent: Any, envs: list[Any], episodes: int, seed: int,
            on_episode: Callable[[], None] | None = None) -> list[Episode]:
    """Episodes 0 .. ``episodes`` - 1 as ``agent.run_episodes`` plays them (the same
    batches of ``len(envs)`` episodes side by side, the same start seeds and actions), the
    model's ``probe_step`` in place of its ``act``: it returns the same features."""
    out: list[Episode] = []
    agent.eval()
    try:
        for start in range(0, episodes, len(envs)):
            ids = list(range(start, min(start + len(envs), episodes)))
            for ep in _probe_batch(agent, envs[: len(ids)], ids, seed):
                out.append(ep)
                if on_episode is not None:
                    on_episode()
    finally:
        agent.train()
    return out


def _probe_batch(agent: Any, active: list[Any], ids: list[int], seed: int) -> list[Episode]:
    """``agent._run_batch`` with every step's latents, prediction, weights and info kept."""
    device, model = agent.device, agent.model
    keys = list(model.keys)
    obs_list, info_list = [], []
    for e, i in zip(active, ids, strict=True):
        o, info = e.reset(seed=episode_seed(seed, i), options={"episode": i})
        obs_list.append(o)
        info_list.append(info)
    steps: list[list[tuple]] = [[] for _ in ids]
    ret = np.zeros(len(ids))
    length = np.zeros(len(ids), np.int64)
    done = np.zeros(len(ids), bool)
    state = model.initial_state()
    prev_a: torch.Tensor | None = None
    while not done.all():
        obs = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
        with torch.no_grad():
            step = model.probe_step(obs_to_torch(obs, device), prev_a, state)
            act_t = agent.actor.deterministic(step.features)
        state = step.state
        actions = act_t.cpu().numpy()
        prev_a = act_t
        lat, feat = _np(step.latents), _np(step.features)
        pred, w = _np(step.prediction), _np(step.weights)
        for j, e in enumerate(active):
            if done[j]:
                continue
            info = info_list[j]
            bad = set(info.get("corrupted", ()))
            steps[j].append((lat[j], feat[j], None if pred is None else pred[j],
                             None if w is None else w[j], [k in bad for k in keys],
                             np.asarray(info["state"], np.float64)))
            o, r, term, trunc, info = e.step(actions[j])
            obs_list[j], info_list[j] = o, info
            ret[j] += r
            length[j] += 1
            done[j] = term or trunc
    out = []
    for j, i in enumerate(ids):
        cols = list(zip(*steps[j], strict=True))
        out.append(Episode(i, np.stack(cols[0]), np.stack(cols[1]),
                           None if cols[2][0] is None else np.stack(cols[2]),
                           None if cols[3][0] is None else np.stack(cols[3]),
                           np.array(cols[4], bool), np.stack(cols[5]), float(ret[j]),
                           int(length[j])))
    return out


# -- rows ----------------------------------------------------------------------------------

def _trajs(eps: list[Episode], latent: str, keys: list[str]) -> list[np.ndarray]:
    if latent == FUSED:
        return [np.asarray(e.features, np.float64) for e in eps]
    i = keys.index(latent)
    return [np.asarray(e.latents[:, i], np.float64) for e in eps]


def _detection(eps: list[Episode], idx: list[int]) -> dict[str, Any]:
    """AUROC, ROC and weights over modalities ``idx`` at steps t >= 1, pooled."""
    scores, labels, weights = [], [], []
    for e in eps:
        s = anomaly_scores(e.latents, e.prediction)[1:, idx]
        scores.append(s.ravel())
        labels.append(e.corrupted[1:, idx].ravel())
        if e.weights is not None:
            weights.append(e.weights[1:, idx].ravel())
    s = np.concatenate(scores) if scores else np.zeros(0)
    y = np.concatenate(labels) if labels else np.zeros(0, bool)
    ok = ~np.isnan(s)
    out: dict[str, Any] = {"corrupted_obs": int(y.sum()), "clean_obs": int((~y).sum())}
    out["auroc"] = auroc(s[ok], y[ok]) if ok.any() else _nan()
    tpr = roc_tpr(s[ok], y[ok]) if ok.any() else None
    out["roc_tpr"] = json.dumps(tpr)
    if weights:
        w = np.concatenate(weights)
        out["weight_corrupted"] = float(w[y].mean()) if y.any() else _nan()
        out["weight_clean"] = float(w[~y].mean()) if (~y).any() else _nan()
    else:
        out["weight_corrupted"] = out["weight_clean"] = _nan()
    return out


def _quantiles(x: np.ndarray) -> dict[str, float]:
    if not len(x):
        return {k: _nan() for k in ("step_norm_mean", "step_norm_std", "step_norm_q10",
                                    "step_norm_median", "step_norm_q90")}
    q10, q50, q90 = np.quantile(x, [0.1, 0.5, 0.9])
    return {"step_norm_mean": float(x.mean()),
            "step_norm_std": float(x.std(ddof=1)) if len(x) > 1 else _nan(),
            "step_norm_q10": float(q10), "step_norm_median": float(q50),
            "step_norm_q90": float(q90)}


def _trajectory(task: str, fit: list[Episode], eps: list[Episode]) -> str:
    if not eps or not fit:
        return "null"
    mean, axes = pca_basis(np.concatenate([e.features for e in fit]))
    first = min(eps, key=lambda e: e.episode)
    xy = (np.asarray(first.features, np.float64) - mean) @ axes.T
    name, c = state_colour(task, first.state)
    return json.dumps({"episode": first.episode, "colour": name,
                       "xy": np.round(xy, 5).tolist(), "c": np.round(c, 5).tolist()})


def cell_rows(fixed: dict[str, Any], keys: list[str], fit: list[Episode],
              levels: dict[float, list[Episode]], horizon: int) -> list[dict[str, Any]]:
    """Every row of a probe cell from its episodes: a row per (level, latent), the
    latents being each modality's (``keys``) and the fused features (``FUSED``)."""
    latents = [*keys, FUSED]
    ridges = {}
    for lat in latents:
        x = np.concatenate(_trajs(fit, lat, keys)) if fit else np.zeros((0, 1))
        y = np.concatenate([e.state for e in fit]) if fit else np.zeros((0, 1))
        ridges[lat] = ridge_fit(x, y) if len(x) > 1 else None
    has_pred = bool(fit) and fit[0].prediction is not None
    has_w = bool(fit) and fit[0].weights is not None
    out = []
    for level, eps in levels.items():
        for lat in latents:
            trajs = _trajs(eps, lat, keys)
            fid = temporal_fidelity(trajs, horizon)
            idx = list(range(len(keys))) if lat == FUSED else [keys.index(lat)]
            r2 = _nan()
            if ridges[lat] is not None and eps:
                y = np.concatenate([e.state for e in eps])
                r2 = r2_score(y, ridges[lat].predict(np.concatenate(trajs)))
            out.append(row(**fixed, level=float(level), latent=lat, horizon=int(horizon),
                           episodes=len(eps), fit_episodes=len(fit),
                           steps=int(sum(e.length for e in eps)), pairs=fid["pairs"],
                           has_prediction=has_pred, has_weights=has_w,
                           spearman=fid["spearman"], dist_gap=json.dumps(fid["dist_gap"]),
                           **_quantiles(step_norms(trajs)), **_detection(eps, idx), r2=r2,
                           mean_return=float(np.mean([e.ret for e in eps])) if eps else _nan(),
                           trajectory=(_trajectory(fixed["task"], fit, eps) if lat == FUSED
                                       else "null")))
    return out


# -- the cell ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ProbeCell:
    """What one probe cell asks of a run (the options of ``mmbench probe``)."""

    corruption: str = "gaussian"
    mods: int = 1
    levels: tuple[float, ...] = (0.0, 0.5)
    episodes: int = 10
    modality: str = ANY
    horizon: int = 10

    @property
    def cell(self) -> Cell:
        """The evaluation cell whose episodes the probe plays."""
        return Cell(corruption=self.corruption, mods=self.mods, levels=tuple(self.levels),
                    episodes=self.episodes, persist=1, modality=self.modality)


def probe_cell_name(run_id: str, corruption: str, mods: int, modality: str, checkpoint: str,
                    eval_seed: int, fit_seed: int, horizon: int) -> str:
    """A probe cell's file name under ``<results>/probe/``."""
    target = "" if modality in (None, ANY) else f"__on{modality}"
    return (f"{run_id}__{corruption}__m{mods}{target}__{checkpoint}__e{eval_seed}"
            f"__f{fit_seed}__h{horizon}.parquet")


class Prober:
    """The probe of one trained run, a cell at a time, on the Evaluator's steps (``check``,
    ``schedule``, ``build_envs``, ``load_agent``): the episodes are those ``evaluate``
    plays for the same cell, checkpoint, evaluation seed and ``batch``."""

    def __init__(self, run_dir: Path, checkpoint: str = "best", eval_seed: int = 0,
                 fit_seed: int = 1, device: str | None = None, batch: int | None = None,
                 results: Path = Path("results"), pool: EnvPool | None = None,
                 on_episode: Callable[[], None] | None = None):
        # ``batch`` None: the Evaluator's own default, so the batches are evaluate's
        self.ev = Evaluator(run_dir, checkpoint=checkpoint, eval_seed=eval_seed, device=device,
                            results=results, pool=pool,
                            **({} if batch is None else {"batch": batch}))
        self.fit_seed = int(fit_seed)
        self.on_episode = on_episode
        #: the episodes of the last cell: ``fit`` and level -> episodes
        self.fit: list[Episode] = []
        self.episodes: dict[float, list[Episode]] = {}

    @property
    def results(self) -> Path:
        return self.ev.results

    def check(self, pc: ProbeCell) -> None:
        """Refuse a bad request before any work: one line naming the valid choices."""
        if self.ev.checkpoint not in CHECKPOINTS:
            raise ValueError(f"checkpoint '{self.ev.checkpoint}'; valid choices: "
                             f"{', '.join(CHECKPOINTS)}")
        if not 1 <= pc.horizon <= HORIZON_MAX:
            raise ValueError(f"--horizon {pc.horizon}: must be an integer in [1, "
                             f"{HORIZON_MAX}]")
        if self.fit_seed == self.ev.eval_seed:
            raise ValueError(f"--fit-seed {self.fit_seed}: the ridge is fitted on another "
                             f"evaluation seed than the one probed (--eval-seed "
                             f"{self.ev.eval_seed}); give a different one")
        if self.fit_seed < 0:
            raise ValueError(f"--fit-seed {self.fit_seed}: must be >= 0")
        self.ev.check(pc.cell)

    def cell_file(self, pc: ProbeCell) -> str:
        return probe_cell_name(self.ev.meta["run_id"], pc.corruption, pc.mods,
                               pc.modality, self.ev.checkpoint, self.ev.eval_seed,
                               self.fit_seed, pc.horizon)

    def probe(self, pc: ProbeCell) -> pd.DataFrame:
        """Probe one cell, write it under ``<results>/probe/`` and return its rows."""
        self.check(pc)
        t0 = time.perf_counter()
        ev, cell = self.ev, pc.cell
        params, bank = ev.schedule(cell)
        envs = ev.build_envs(cell, params, bank)
        failed = True
        try:
            agent = ev.load_agent(envs[0])
            for e in envs:
                e.set_level(0.0)
            self.fit = rollout(agent, envs, pc.episodes, self.fit_seed, self.on_episode)
            self.episodes = {}
            for level in (float(x) for x in pc.levels):
                for e in envs:
                    e.set_level(level)
                self.episodes[level] = rollout(agent, envs, pc.episodes, ev.eval_seed,
                                               self.on_episode)
            failed = False
        finally:
            if ev.pool is None:
                for e in envs:
                    e.close()
            elif failed:
                ev.pool.close()
        rows = cell_rows(self.fixed(pc, params, agent, time.perf_counter() - t0),
                         list(agent.model.keys), self.fit, self.episodes, pc.horizon)
        df = frame(rows)
        write_probe_cell(self.results, self.cell_file(pc), df)
        return df

    def fixed(self, pc: ProbeCell, params: dict[str, Any], agent: Any, seconds: float
              ) -> dict[str, Any]:
        cfg, meta = self.ev.cfg, self.ev.meta
        model = agent.model
        p = getattr(model, "p", {}) or {}
        from mmbench.models.metricmm import MetricMM
        unit = isinstance(model, MetricMM) and float(p.get("w_plus", 0.0)) > 0
        return {"task": cfg.task.name, "variant": cfg.variant, "model": cfg.model.name,
                "seed": int(cfg.seed), "checkpoint": self.ev.checkpoint,
                "checkpoint_step": int(self.ev.checkpoint_state().get("step", -1)),
                "corruption": pc.corruption, "mods": int(pc.mods),
                "modality": pc.modality or ANY, "eval_seed": int(self.ev.eval_seed),
                "fit_seed": self.fit_seed, "unit_target": bool(unit),
                "run_id": meta["run_id"], "config_hash": meta["config_hash"],
                "version": meta["version"],
                "corruption_params": json.dumps(params, sort_keys=True),
                "cell_seconds": float(seconds)}


# -- the store -----------------------------------------------------------------------------

def probe_folder(results: Path) -> Path:
    return Path(results) / PROBE_DIR


def write_probe_cell(results: Path, name: str, df: pd.DataFrame) -> Path:
    """One probe cell, conformed to ``COLUMNS``, written atomically under ``probe/``."""
    df = frame(df.to_dict("records"))
    folder = probe_folder(results)
    folder.mkdir(parents=True, exist_ok=True)
    remove_dead_temporaries(folder)
    return atomic_write(folder / name, lambda p: df.to_parquet(p, index=False))


def read_probe(results: Path) -> pd.DataFrame | None:
    """Every probe cell under ``<results>/probe/`` as one frame; None where there is none
    (a Parquet file given as ``results`` has none beside it)."""
    folder = probe_folder(results)
    files = sorted(folder.glob("*.parquet")) if folder.is_dir() else []
    if not files:
        return None
    return pd.concat([read_parquet(f, "probe") for f in files], ignore_index=True)


def summary(df: pd.DataFrame) -> pd.DataFrame:
    """The fused rows of one cell, per level: what ``mmbench probe`` prints."""
    cols = ["level", "spearman", "step_norm_mean", "auroc", "weight_corrupted",
            "weight_clean", "r2", "mean_return"]
    return df[df["latent"] == FUSED][cols].reset_index(drop=True)


__all__ = ["COLUMNS", "FUSED", "PROBE_DIR", "Episode", "ProbeCell", "Prober", "anomaly_scores",
           "auroc", "cell_rows", "markdown_table", "pca_basis", "r2_score", "read_probe",
           "ridge_fit", "roc_tpr", "rollout", "step_norms", "summary", "temporal_fidelity"]
