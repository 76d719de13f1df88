"""The report's plotting basics, shared by every figure module: one colour per model in
every figure, pyplot without a display, and atomic PNG (and PDF) writing."""

from __future__ import annotations

from pathlib import Path

from mmbench.report.names import BASELINE_ORDER, OURS_ORDER

_PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf", "#d62728"]


def colour(model: str) -> str:
    known = BASELINE_ORDER + OURS_ORDER
    if model == "metricmm":
        return "#d62728"  # ours: red in every figure
    i = known.index(model) if model in known else len(known) + sum(map(ord, model))
    return _PALETTE[i % (len(_PALETTE) - 1)]


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display), in the report's type sizes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 8, "axes.titlesize": 8, "legend.fontsize": 7,
                         "pdf.fonttype": 42, "svg.fonttype": "none"})
    return plt


def save(fig, out: Path, name: str, pdf: bool, rect: tuple | None = None, dpi: int = 130
          ) -> list[Path]:
    """PNG, and PDF unless ``pdf`` is off (the HTML page embeds only the PNGs). ``name``
    comes from the results (task, variant, model, table label), so it is reduced to a
    ``safe_slug`` and each file checked to land in ``out``: a bundle never names a path."""
    from mmbench.io import atomic_write, inside, safe_slug  # atomic: never half a figure
    fig.tight_layout(rect=rect) if rect else fig.tight_layout()
    stem = safe_slug(name)
    paths = [inside(out, f"{stem}.png")] + ([inside(out, f"{stem}.pdf")] if pdf else [])
    atomic_write(paths[0], lambda p: fig.savefig(p, dpi=dpi, format="png"))
    if pdf:
        atomic_write(paths[1], lambda p: fig.savefig(p, format="pdf"))
    return paths


__all__ = ["colour", "pyplot", "save"]
