"""One picture of what every corruption does to a task, to check families by eye.

``preview(task, out)`` writes a PNG grid: one row per image modality (rgb, depth; the
newest stacked frame), one column for the clean observation and one per family that
applies to any of the task's modalities (a blank cell where a family does not apply to
that row). Non-image modalities (vectors, points) get a text summary instead: the mean
absolute change per family, also relative to the modality's range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mmbench.corruptions import CORRUPTIONS, Context, compact_bounds, modality_bounds, params_for
from mmbench.corruptions.bank import EmptyBank, HallucinationBank
from mmbench.wrappers import stream_rng

IMAGE_KINDS = ("rgb", "depth")


def _display(frame: np.ndarray, kind: str, low: Any, high: Any) -> np.ndarray:
    """An (H, W, 3) float image in [0, 1] of one (newest) frame."""
    lo = np.asarray(low, np.float64)
    hi = np.asarray(high, np.float64)
    span = np.where(hi > lo, hi - lo, 1.0)
    img = (frame.astype(np.float64) - lo) / span
    if kind == "rgb" and img.ndim == 3 and img.shape[0] in (1, 3):
        img = img.transpose(1, 2, 0)
    img = np.squeeze(img)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    return np.clip(img, 0.0, 1.0)


@dataclass
class _Scene:
    """One observation of the task, a few random steps in, that every family corrupts."""

    env: Any
    obs: dict[str, np.ndarray]
    info: dict[str, Any]
    kinds: dict[str, str]
    stacked: dict[str, bool]

    def newest(self, key: str, x: np.ndarray) -> np.ndarray:
        return x[-1] if self.stacked[key] else x

    def clean_image(self, key: str) -> np.ndarray:
        space = self.env.observation_space[key]
        return _display(self.newest(key, self.obs[key]), self.kinds[key],
                        compact_bounds(space.low), compact_bounds(space.high))


def _scene(task_name: str, task_params: dict[str, Any] | None, seed: int,
           steps: int) -> _Scene:
    from mmbench.tasks import contract, make_task

    env = make_task(task_name, task_params)
    kinds = contract(env).modalities
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    stacked = {k: obs[k].ndim > len(env.unwrapped.observation_space[k].shape) for k in kinds}
    return _Scene(env, obs, info, kinds, stacked)


def _change_line(scene: _Scene, key: str, name: str, y: np.ndarray) -> str:
    """How much a family moved a non-image modality, also relative to its range."""
    space = scene.env.observation_space[key]
    change = np.abs(y.astype(np.float64) - scene.obs[key].astype(np.float64))
    span = np.asarray(space.high, np.float64) - np.asarray(space.low, np.float64)
    rel = change / np.where(span > 0, span, 1.0)
    return (f"  {key:<10} {name:<14} mean |change| {change.mean():.4g}"
            f"  ({rel.mean():.1%} of range), changed {np.mean(change > 0):.0%}")


def _corrupt_all(scene: _Scene, families: list[Any], suite: str, seed: int, bank: Any,
                 rows: list[str], lines: list[str]) -> dict[tuple[str, str], np.ndarray | str]:
    """Each family on each modality it applies to: an image cell for the image rows, a
    text line (appended to ``lines``) for the others. Family ``j`` draws from stream
    ``j + 1`` of episode 0, as a corruption wrapper would."""
    cells: dict[tuple[str, str], np.ndarray | str] = {}
    for j, entry in enumerate(families):
        params = params_for(suite, entry.name)
        for key, kind in scene.kinds.items():
            if not entry.obj.applies_to(kind):
                continue
            low, high = modality_bounds(scene.env, key)
            ctx = Context(kind=kind, low=low, high=high,
                          background=scene.info.get("background", {}).get(key), bank=bank,
                          key=key, extra={"episode": 0})
            try:
                y = entry.obj(scene.obs[key], params, stream_rng(seed, 0, j + 1), ctx)
            except (ValueError, EmptyBank) as err:
                cells[(key, entry.name)] = f"n/a: {err}"
                lines.append(f"  {key:<10} {entry.name:<14} not applicable here: {err}")
                continue
            if key in rows:
                cells[(key, entry.name)] = _display(scene.newest(key, y), kind, ctx.low,
                                                    ctx.high)
            else:
                lines.append(_change_line(scene, key, entry.name, y))
    return cells


def _figure(scene: _Scene, rows: list[str], names: list[str],
            cells: dict[tuple[str, str], np.ndarray | str]) -> Figure:
    """The grid: a clean column, then one per family (``names``); a blank "n/a" cell of
    the same size where a family does not apply to a row."""
    columns = ["clean", *names]
    fig = Figure(figsize=(1.6 * len(columns), 1.8 * max(len(rows), 1)), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(max(len(rows), 1), len(columns), squeeze=False)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    for c, name in enumerate(columns):
        axes[0, c].set_title(name, fontsize=8)
    if not rows:
        axes[0, 0].text(0.5, 0.5, "no image\nmodalities", ha="center", va="center", fontsize=7)
    for r, key in enumerate(rows):
        clean = scene.clean_image(key)
        axes[r, 0].set_ylabel(f"{key} ({scene.kinds[key]})", fontsize=8)
        axes[r, 0].imshow(clean, interpolation="nearest")
        for c, name in enumerate(names, start=1):
            cell = cells.get((key, name))
            if isinstance(cell, np.ndarray):
                axes[r, c].imshow(cell, interpolation="nearest")
            else:
                axes[r, c].imshow(np.full_like(clean, 0.93), vmin=0, vmax=1)
                axes[r, c].text(0.5, 0.5, "n/a", ha="center", va="center", fontsize=7,
                                transform=axes[r, c].transAxes)
    fig.tight_layout()
    return fig


def preview(task_name: str, out: Path, seed: int = 0, task_params: dict[str, Any] | None = None,
            steps: int = 5, echo: Callable[[str], None] | None = print) -> Path:
    """Write the grid PNG to ``out`` and return its path; ``echo`` gets the text summary."""
    from mmbench.io import atomic_write
    from mmbench.tasks import make_task, task_suite

    out = Path(out)
    scene = _scene(task_name, task_params, seed, steps)
    suite = task_suite(task_name)
    bank = HallucinationBank(capacity=256).warmup(make_task(task_name, task_params),
                                                  episodes=2, seed=seed + 1, max_steps=30)
    bank.begin_episode(0)
    kinds = scene.kinds
    families = [e for e in CORRUPTIONS if any(e.obj.applies_to(k) for k in kinds.values())]
    rows = [k for k, kind in kinds.items() if kind in IMAGE_KINDS]
    lines = [f"corruption preview of {task_name} (suite {suite}, seed {seed})"]
    cells = _corrupt_all(scene, families, suite, seed, bank, rows, lines)
    if len(rows) == len(kinds):
        lines.append("  (no vector or point modalities)")
    fig = _figure(scene, rows, [e.name for e in families], cells)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda p: fig.savefig(p, format="png"))
    scene.env.close()
    if echo is not None:
        echo("\n".join(lines + [f"wrote {out}"]))
    return out
