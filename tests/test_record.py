"""Films of evaluation episodes (``mmbench record``, ``evaluate --record``): the same paired
episode the cell's row measured, decoded back frame by frame (count, size, the received
panel differing from the clean one exactly on the corrupted steps), MP4 with a GIF
fallback, nothing left behind by bad input or an interrupted film, and the HTML report
embedding one film per model and family."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from typer.testing import CliRunner

from mmbench import record as R
from mmbench.cli import app
from mmbench.evaluate import Cell, Evaluator
from mmbench.report import render
from mmbench.store import FILMS_SUFFIX, read_results
from tests.helpers import shared_tiny_run

runner = CliRunner()
CELL = ["--corruption", "patches", "--modality", "image"]
PANEL = 48
#: a film's title lines (``record.film_title``: run, model and seed, family and level)
TITLED = ("run", "model", "family")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return shared_tiny_run(tmp_path_factory)  # train_tiny_run's, trained once a session


def decode(path: Path) -> np.ndarray:
    """Every frame of a film, (frames, height, width, 3) uint8."""
    if path.suffix == ".gif":
        im = Image.open(path)
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB")))
        return np.stack(frames)
    import imageio_ffmpeg
    gen = imageio_ffmpeg.read_frames(str(path))
    w, h = next(gen)["size"]
    return np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen])


def panels(frame: np.ndarray, row: int, panel: int = PANEL) -> tuple[np.ndarray, np.ndarray]:
    """The inside of the clean and the received panel of modality ``row`` (the red frame
    and the border left out)."""
    y = R.Layout([None, None], panel, title=TITLED).panel_top(row)
    inner = slice(y + 3, y + panel - 3)
    return (frame[inner, 4:panel - 3].astype(int),
            frame[inner, panel + 5:2 * panel - 2].astype(int))


def check_film(frames: np.ndarray, length: int, marked: list[int], exact: bool) -> None:
    lay = R.Layout([None, None], PANEL, title=TITLED)  # two modalities: image, sound
    assert frames.shape == (length + 1, lay.height, lay.width, 3)  # the reset, then each step
    hit = set(marked)
    assert 0 < len(hit) < length
    for t, f in enumerate(frames):
        clean, received = panels(f, 0)
        diff = np.abs(clean - received).mean()
        if t in hit:
            assert diff > 20, (t, diff)  # a black patch on a white scene
        else:
            assert diff < (0.01 if exact else 8), (t, diff)  # H.264 is lossy


def test_record_films_the_episode_evaluate_scored(run_dir, tmp_path):
    res = runner.invoke(app, ["evaluate", str(run_dir), *CELL, "--levels", "0.5",
                              "--episodes", "12", "--results", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    row = read_results(tmp_path / "res").set_index("episode").loc[11]  # in a batch of 2
    out = tmp_path / "film" / "ep11.mp4"
    ev = Evaluator(run_dir)
    got = ev.record(Cell("patches", 1, (0.5,), 12, 1, "image"), 11, out, PANEL)
    assert got["path"] == out and got["return"] == row["return"]
    assert got["corrupted"] == json.loads(row["corrupted_steps"])
    assert len(got["marked"]["image"]) == got["corrupted"]["image"]
    check_film(decode(out), int(row["length"]), got["marked"]["image"], exact=False)
    assert sorted(p.name for p in out.parent.iterdir()) == ["ep11.mp4"]  # no temporary


def test_the_command_writes_a_gif_and_falls_back_to_one_without_ffmpeg(run_dir, tmp_path,
                                                                       monkeypatch):
    args = ["record", str(run_dir), *CELL, "--level", "0.5", "--episodes", "3",
            "--episode", "2", "--panel", str(PANEL)]
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "a.gif")])
    assert res.exit_code == 0, res.output
    gif = decode(tmp_path / "a.gif")
    ev = Evaluator(run_dir)
    got = ev.record(Cell("patches", 1, (0.5,), 3, 1, "image"), 2, tmp_path / "b.gif", PANEL)
    check_film(gif, got["length"], got["marked"]["image"], exact=True)
    assert np.array_equal(gif, decode(got["path"]))  # the same episode, the same film
    monkeypatch.setattr(R, "ffmpeg_available", lambda: False)
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "c.mp4")])
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "c.mp4").exists() and "film:" in res.output
    assert np.array_equal(decode(tmp_path / "c.gif"), gif)


@pytest.mark.parametrize(("extra", "message"), [
    (["--out", "x.avi"], "ends in .mp4 or .gif"),
    (["--episode", "5", "--episodes", "2"], "--episode 5: the cell's episodes are 0 to 1"),
    (["--level", "1.5"], "--level 1.5 outside [0, 1]"),
    (["--corruption", "all"], "a film is of one family"),
    (["--corruption", "texture", "--modality", "sound"], "does not apply to vector"),
    (["--panel", "8"], "--panel 8"),
])
def test_bad_input_is_one_line_and_writes_nothing(run_dir, tmp_path, extra, message):
    out = tmp_path / "new" / "film.mp4"
    res = runner.invoke(app, ["record", str(run_dir), "--out", str(out), *extra])
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists() and not (tmp_path / "x.avi").exists()


def test_an_interrupted_film_leaves_nothing(run_dir, tmp_path, monkeypatch):
    real = R.Film.add

    def add(self, t, *a):
        if t == 5:
            raise KeyboardInterrupt
        real(self, t, *a)

    monkeypatch.setattr(R.Film, "add", add)
    with pytest.raises(KeyboardInterrupt):
        Evaluator(run_dir).record(Cell("gaussian", 1, (0.5,), 2), 1, tmp_path / "f.mp4", 32)
    assert list(tmp_path.iterdir()) == []


def test_evaluate_record_films_each_cell_and_the_html_report_embeds_them(run_dir, tmp_path):
    res_dir = tmp_path / "res"
    for fam in ("patches", "failure"):
        res = runner.invoke(app, ["evaluate", str(run_dir), "--corruption", fam,
                                  "--levels", "0,0.5", "--episodes", "3", "--record", "2",
                                  "--results", str(res_dir)])
        assert res.exit_code == 0, res.output
    index = json.loads(next(res_dir.glob(f"*patches*{FILMS_SUFFIX}")).read_text())
    assert index["model"] == "concat" and index["corruption"] == "patches"
    assert [(f["level"], f["episode"]) for f in index["films"]] == [(0.5, 0), (0.5, 1)]
    df = read_results(res_dir)
    for f in index["films"]:  # each film is of a scored episode, and says its return
        assert (res_dir / f["file"]).is_file()
        row = df[(df.corruption == "patches") & (df.level == f["level"])
                 & (df.episode == f["episode"])]
        assert row["return"].item() == f["return"]
    assert len(list(res_dir.glob("*.mp4"))) == 4  # none at level 0
    page = render(pd.concat([df]), "html", source=str(res_dir), made_on=False)
    assert page.count("data:video/mp4;base64,") == 2 and 'id="films"' in page
    assert "ConCat · pendulum-av · patches at level 0.5, episode 0" in page
    assert all(u.startswith(("data:", "#")) for u in re.findall(r'(?:src|href)="([^"]*)"', page))
    # without films beside the results the page is as before: no section
    assert 'id="films"' not in render(df, "html", made_on=False)
    bad = runner.invoke(app, ["evaluate", str(run_dir), "--record", "-1", "--results",
                              str(tmp_path / "none")])
    assert bad.exit_code == 2 and "--record -1" in bad.output
