"""One self-contained HTML page: a header saying what was run, every table with its
statistics, the published comparison, the claims and every figure (PNG embedded as data
URIs, inline CSS, no script, nothing fetched). Films that ``evaluate --record`` left beside
the results (``header["results"]``: where the report read them) are embedded the same way,
one per model and family: a GIF as an image, an MP4 as a video."""

from __future__ import annotations

import base64
import html
import json
import os
import stat
from pathlib import Path

import pandas as pd

from mmbench.io import safe_slug
from mmbench.report.claims import METHOD, Claim
from mmbench.report.load import is_bundle
from mmbench.report.names import OURS_ORDER, display
from mmbench.report.published import HEAD, _rows, note, per_table, summary_line
from mmbench.report.tables import (
    STATS_NOTE,
    ModelStats,
    Table,
    best_mask,
    canary_mark,
    cell_parts,
    stats_rows,
    stats_title,
)
from mmbench.store import FILMS_SUFFIX

CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;
max-width:1200px;padding:0 1.5em 3em;color:#222}
h1{margin-top:1em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0 .3em;font-variant-numeric:tabular-nums}
th,td{padding:.22em .6em;text-align:center;white-space:nowrap}
th:first-child,td:first-child{text-align:left}
thead th{border-top:2px solid #222;border-bottom:1px solid #222}
tbody tr:last-child td{border-bottom:2px solid #222}
tr.rule td{border-top:1px solid #222}
caption{caption-side:top;text-align:left;font-size:.95em;max-width:1100px;white-space:normal;
margin-bottom:.3em}
.note{font-size:.85em;color:#555;max-width:1100px}
.bad{background:#fde2e2;font-weight:bold}
dl.meta{display:grid;grid-template-columns:max-content 1fr;gap:.15em 1em}
dl.meta dt{font-weight:bold}dl.meta dd{margin:0}
figure{display:inline-block;margin:.5em 1% .5em 0;vertical-align:top;width:48%}
figure.wide{width:98%}
figure img{width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
nav a{margin-right:1em}
.canary{color:#b00;font-weight:bold}
figure.film{width:auto}figure.film img,figure.film video{width:auto;max-width:100%}
figure.natural{width:auto}figure.natural img{width:auto;max-width:100%}
"""


def _e(s: object) -> str:
    return html.escape(str(s))


def _table(t: Table) -> str:
    best = best_mask(t)
    out = [f'<table id="tab-{_e(t.label)}"><caption><b>Table {_e(t.label)}.</b> '
           f"{_e(t.caption)}</caption><thead><tr><th>Model</th>"]
    out += [f"<th>{_e(c)}</th>" for c in t.column_labels]
    out.append("</tr></thead><tbody>")
    ours_started = False
    for m in t.models:
        rule = m in OURS_ORDER and not ours_started and any(x not in OURS_ORDER
                                                            for x in t.models)
        ours_started = ours_started or m in OURS_ORDER
        out.append(f'<tr{" class=rule" if rule else ""}><td>{_e(display(m))}</td>')
        for c in t.columns:
            p = cell_parts(t, m, c)
            s = "" if p is None else (f"{p[0]} ± {p[1]}" if p[1] else p[0])
            mark = canary_mark(t, m, c) if p is not None else ""
            flag = (f'<sup class="canary" title="canary: the corruption did not reach the '
                    f'policy">{_e(mark)}</sup>' if mark else "")
            out.append(f"<td>{'<b>' + _e(s) + '</b>' if best.loc[m, c] else _e(s)}{flag}</td>")
        out.append("</tr>")
    out.append(f'</tbody></table><p class="note">{_e(t.footer)}</p>')
    if t.flagged:
        out.append(f'<p class="note canary">{_e(t.canary_note)}</p>')
    return "".join(out)


def _stats(t: Table, st: dict[str, ModelStats]) -> str:
    head, rows = stats_rows(t, st)
    if not rows:
        return ""
    out = [f"<table><caption><i>{_e(stats_title(t, st))}.</i></caption><thead><tr>"]
    out += [f"<th>{_e(h)}</th>" for h in head] + ["</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in r) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _comparison(c: pd.DataFrame | None) -> str:
    if c is None:
        return ""
    out = ['<h2 id="published">Compared with the published numbers</h2>',
           f"<p>{_e(summary_line(c))}</p>"]
    if not c.empty:
        out.append("<ul>" + "".join(f"<li>{_e(label)}: <b>{_e(v)}</b> — {_e(n)}.</li>"
                                    for label, n, v in per_table(c)) + "</ul>")
        out.append("<table><thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in HEAD)
                   + "</tr></thead><tbody>")
        for r in _rows(c):
            cls = ' class="bad"' if r[-1] == "DIFFERS" else ""
            out.append("<tr>" + "".join(f"<td>{_e(x)}</td>" for x in r[:-1])
                       + f"<td{cls}>{_e(r[-1])}</td></tr>")
        out.append(f'</tbody></table><p class="note">{_e(note(c["selection"].iloc[0]))}</p>')
    return "".join(out)


def _claims(claims: list[Claim]) -> str:
    items = ""
    for c in claims:
        first, *rest = c.lines()
        sub = "".join(f"<li>{_e(x)}</li>" for x in rest)
        items += ("<li>" + _e(first).replace(f": {_e(c.verdict)}", f": <b>{_e(c.verdict)}</b>",
                                             1) + (f"<ul>{sub}</ul>" if sub else "") + "</li>")
    return (f'<h2 id="claims">The paper\'s claims in these numbers</h2><ul>{items}</ul>'
            f'<p class="note">{_e(METHOD)}</p>')


def _figures(paths: list[Path], tables: list[Table]) -> str:
    pngs = [p for p in paths if p.suffix == ".png"]
    if not pngs:
        return ('<h2 id="figures">Figures</h2><p>No figure: the results hold no severity '
                "curve (fewer than two levels) and no run folder was given.</p>")
    out = ['<h2 id="figures">Figures</h2>']
    band = {safe_slug(t.label): f" — {t.band_text}." for t in tables if t.kind == "severity"}
    for p in pngs:
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        wide = p.stem == "mujoco_grid" or p.stem.startswith(("persistence_",
                                                             "pendulum_stochastic_"))
        out.append(f'<figure{" class=wide" if wide else ""}><img alt="{_e(p.stem)}" '
                   f'src="data:image/png;base64,{data}">'
                   f"<figcaption>{_e(p.stem)}{_e(band.get(p.stem, ''))}</figcaption></figure>")
    return "".join(out)


#: the largest film embedded (a data URI inflates it by a third); a larger one is named only
FILM_MAX_BYTES = 8 << 20


def _regular_inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is a regular file (not a link, device or FIFO) directly in
    ``folder``: a results folder from elsewhere may hold ``secret.gif -> /etc/shadow``."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and path.resolve().parent == folder.resolve()


def _read_regular(path: Path) -> bytes:
    """A film's bytes, refusing a link swapped in since ``_regular_inside`` (O_NOFOLLOW)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise OSError(f"{path}: not a regular file")
        return fh.read()


def _film_choices(folder: Path) -> list[tuple[dict, dict, Path]]:
    """(cell index, film, file) of every film whose file is a regular file beside the
    results (the index too): no link is followed out of the results folder."""
    out = []
    for idx in sorted(folder.glob(f"*{FILMS_SUFFIX}")):
        if not _regular_inside(idx, folder):
            continue
        try:
            meta = json.loads(idx.read_text(encoding="utf-8"))
            films = list(meta["films"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not an index of ours: no film rather than no report
        for f in films:
            path = folder / Path(str(f.get("file", ""))).name if isinstance(f, dict) else folder
            if path.suffix in (".gif", ".mp4") and _regular_inside(path, folder):
                out.append((meta, f, path))
    return out


def find_films(results: str | Path | None) -> list[tuple[dict, dict, Path]]:
    """One film per (task, variant, model, family) among those ``evaluate --record`` left
    beside the results: the lowest seed, the level nearest 0.5, the first episode."""
    if not results:
        return []
    folder = Path(results)
    folder = folder.parent if folder.is_file() else folder
    if not folder.is_dir():
        return []
    best: dict[tuple, tuple[tuple, tuple[dict, dict, Path]]] = {}
    for meta, f, path in _film_choices(folder):
        key = tuple(str(meta.get(k, "")) for k in ("task", "variant", "model", "corruption"))
        rank = (int(meta.get("seed", 0)), abs(float(f.get("level", 0)) - 0.5),
                int(f.get("episode", 0)), path.name)
        if key not in best or rank < best[key][0]:
            best[key] = (rank, (meta, f, path))
    return [best[k][1] for k in sorted(best)]


def _films(found: list[tuple[dict, dict, Path]]) -> str:
    if not found:
        return ""
    out = ['<h2 id="films">Episodes as the policy received them</h2>',
           '<p class="note">Recorded by <code>mmbench evaluate --record</code> as each episode '
           "was scored: each modality clean (left) beside what the policy received (right), "
           "corrupted steps in red on the timeline, the step's reward and the return.</p>"]
    for meta, f, path in found:
        what = (f"{display(str(meta.get('model', '')))} · {meta.get('task', '')}"
                f"{' ' + str(meta['variant']) if meta.get('variant') else ''} · "
                f"{meta.get('corruption', '')} at level {float(f.get('level', 0)):g}, "
                f"episode {f.get('episode', '?')} (seed {meta.get('seed', '?')}): return "
                f"{float(f.get('return', float('nan'))):.1f} over {f.get('length', '?')} steps")
        size = path.stat().st_size
        if size > FILM_MAX_BYTES:
            out.append(f"<p>{_e(what)}: {_e(path.name)} ({size >> 20} MB, not embedded)</p>")
            continue
        try:
            data = base64.b64encode(_read_regular(path)).decode("ascii")
        except OSError:
            continue  # replaced by a link or removed since it was found: not embedded
        media = (f'<img alt="{_e(path.stem)}" src="data:image/gif;base64,{data}">'
                 if path.suffix == ".gif" else
                 f'<video controls loop muted playsinline title="{_e(path.stem)}" '
                 f'src="data:video/mp4;base64,{data}"></video>')
        out.append(f'<figure class="film">{media}<figcaption>{_e(what)}</figcaption></figure>')
    return "".join(out)


def page(tables: list[Table], stats: dict[str, dict[str, ModelStats]],
         comparison: pd.DataFrame | None, claims: list[Claim], figure_paths: list[Path],
         header: dict[str, str], cost: str = "", adversaries: str = "",
         aggregates: str = "", films_dir: Path | None = None) -> str:
    """The page; ``cost``: the cost table's HTML (``report.cost``), empty without one;
    ``adversaries``: the budgeted adversaries' section (``report.adversary``), likewise."""
    meta = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in header.items())
    # a bundle's films come unpacked (``films_dir``), never from beside the bundle's file
    source = header.get("results")
    films = find_films(films_dir if films_dir is not None else
                       None if is_bundle(Path(str(source or ""))) else source)
    body = [f'<h1>mmbench report</h1><dl class="meta">{meta}</dl>',
            '<nav><a href="#tables">Tables</a>'
            + ('<a href="#aggregates">Aggregates</a>' if aggregates else "")
            + '<a href="#published">Published comparison</a>'
            + ('<a href="#cost">Cost</a>' if cost else "")
            + ('<a href="#adversaries">Adversaries</a>' if adversaries else "")
            + '<a href="#claims">Claims</a><a href="#figures">Figures</a>'
            + ('<a href="#films">Episodes</a>' if films else "") + "</nav>",
            '<h2 id="tables">Tables</h2>',
            f'<p class="note">{_e(STATS_NOTE)}</p>']
    for t in tables:
        body.append(_table(t))
        body.append(_stats(t, stats.get(t.label, {})))
    body.append(aggregates)
    body.append(_comparison(comparison))
    body.append(cost)
    body.append(adversaries)
    body.append(_claims(claims))
    body.append(_figures(figure_paths, tables))
    body.append(_films(films))
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>mmbench report</title><style>{CSS}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")

