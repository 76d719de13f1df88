"""Episodes filmed as the policy received them: ``mmbench record`` and ``evaluate --record``.

A ``Recorder`` is the ``on_step`` hook of ``run_episodes``: it sees, at every step of the
episodes it was asked for, the observation the policy received and the clean one
(``info["clean"]``), so a film is made from the very episode an evaluation scores, never
from a second rollout that could drift from it. Each frame shows one row per modality,
clean on the left and received on the right (RGB as is, depth through a colour map, a
vector as a scrolling waveform of its dimensions, a point cloud as a top-view scatter), the
step's reward and the return so far above, and below a timeline with one lane per modality
on which every corrupted step is marked.

MP4 (H.264) through ``imageio-ffmpeg``, which ships its own ffmpeg; GIF (Pillow) when the
name ends in ``.gif`` or no ffmpeg can be found. Frames are streamed to the encoder (an MP4
holds no more than one frame in memory) and written under a temporary name, renamed into
place when whole.
"""

from __future__ import annotations

import os
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mmbench.corruptions import modality_bounds
from mmbench.io import temp_path
from mmbench.tasks import contract

#: pixels per panel side (a panel is one modality, clean or received)
PANEL = 96
FORMATS = (".mp4", ".gif")
HEADER = 28  # two text lines: the step, then reward and return
HEAD = 12  # the column titles
LABEL = 12  # above each modality's panels: its name and kind (never over the picture)
LANE = 5  # one timeline lane per modality
TITLE = 12  # a line of the film's title: what the film shows (``film_title``)
LANE_LABELLED = 11  # a titled film's lanes: tall enough for the modality's name beside it
LANE_KEY = 40  # pixels left of a labelled lane, for the modality's name
BLOCK = 16  # frame sides are multiples of this: H.264's macroblocks (and no resampling)
BG = (255, 255, 255)
INK = (20, 20, 20)
MARK = (214, 39, 40)  # a corrupted step: its timeline mark and the received panel's frame
LANE_BG = (225, 225, 225)
EDGE = (200, 200, 200)
TAB10 = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
         (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def check_out(path: Path) -> Path:
    """A video name ends in .mp4 or .gif: one line naming the valid choices otherwise."""
    if Path(path).suffix.lower() not in FORMATS:
        raise ValueError(f"--out {path}: a video name ends in {' or '.join(FORMATS)}")
    return Path(path)


def ffmpeg_available() -> bool:
    try:
        import imageio_ffmpeg
        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return False


@cache
def _font() -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=10)


@cache
def _viridis() -> np.ndarray:
    """256 x 3 uint8: depth's colour map (near: dark, far: yellow)."""
    import matplotlib
    lut = matplotlib.colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.round(lut * 255).astype(np.uint8)


def _ceil(n: int) -> int:
    return -(-n // BLOCK) * BLOCK


# -- panels ---------------------------------------------------------------------------------

def _last(x: np.ndarray, dims: int) -> np.ndarray:
    """The current frame of a stacked observation: leading (stack) axes dropped."""
    while x.ndim > dims:
        x = x[-1]
    return x


def _unit(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    span = np.where(high > low, high - low, 1.0)
    return np.clip((np.asarray(x, np.float64) - low) / span, 0.0, 1.0)


def _fit(img: np.ndarray, size: int) -> np.ndarray:
    """An H x W x 3 image scaled (nearest neighbour) into a size x size panel, centred."""
    h, w = img.shape[:2]
    s = size / max(h, w)
    nh, nw = max(1, round(h * s)), max(1, round(w * s))
    scaled = np.asarray(Image.fromarray(img).resize((nw, nh), Image.Resampling.NEAREST))
    out = np.full((size, size, 3), BG, np.uint8)
    top, left = (size - nh) // 2, (size - nw) // 2
    out[top:top + nh, left:left + nw] = scaled
    return out


@dataclass
class Modality:
    """How one modality is drawn: its kind and the bounds its values are scaled by (the
    same for the clean and the received panel, so a corruption shows as what it did)."""

    key: str
    kind: str
    low: np.ndarray
    high: np.ndarray

    def image(self, x: np.ndarray, size: int, history: deque) -> np.ndarray:
        if self.kind == "rgb":
            f = _last(x, 3)
            if f.dtype != np.uint8:
                f = np.round(_unit(f, self.low, self.high) * 255).astype(np.uint8)
            return _fit(np.ascontiguousarray(f.transpose(1, 2, 0)), size)
        if self.kind == "depth":
            f = _last(x, 2)
            idx = np.round(_unit(f, float(self.low.min()), float(self.high.max())) * 255)
            return _fit(_viridis()[idx.astype(np.intp)], size)
        if self.kind == "points":
            return self._scatter(_last(x, 2), size)
        return self._waveform(_last(x, 1).reshape(-1), size, history)

    def _scatter(self, pts: np.ndarray, size: int) -> np.ndarray:
        """Top view (x right, y up) of the points that are not padding (all-zero rows),
        coloured by their RGB columns where the cloud has them, else by height."""
        out = np.full((size, size, 3), BG, np.uint8)
        keep = np.any(pts != 0, axis=-1)
        p = pts[keep]
        if not len(p):
            return out
        xy = _unit(p[:, :2], self.low[:2], self.high[:2])
        col = (np.round(np.clip(p[:, 3:6], 0, 1) * 255).astype(np.uint8) if p.shape[1] >= 6
               else _viridis()[np.round(_unit(p[:, 2], self.low[2], self.high[2]) * 255)
                               .astype(np.intp)])
        u = np.round(xy[:, 0] * (size - 2)).astype(int)
        v = np.round((1 - xy[:, 1]) * (size - 2)).astype(int)
        for dy in (0, 1):
            for dx in (0, 1):
                out[v + dy, u + dx] = col
        return out

    def _waveform(self, v: np.ndarray, size: int, history: deque) -> np.ndarray:
        """The last ``size`` steps of every dimension, one colour each, newest on the right."""
        history.append(_unit(v, self.low, self.high))
        im = Image.new("RGB", (size, size), BG)
        draw = ImageDraw.Draw(im)
        h = np.stack(history)  # (steps, dims)
        xs = np.arange(size - len(h), size)
        for d in range(h.shape[1]):
            ys = np.round((1 - h[:, d]) * (size - 3)).astype(int) + 1
            draw.line(list(zip(xs.tolist(), ys.tolist(), strict=True)) if len(h) > 1
                      else [(size - 1, int(ys[0]))] * 2, fill=TAB10[d % 10], width=1)
        return np.asarray(im)


def modalities_of(env: Any) -> list[Modality]:
    """The task's modalities with the bounds a corruption clips to (``modality_bounds``),
    taken at one frame's shape; unbounded values are drawn on [-1, 1]."""
    out = []
    for key, kind in contract(env).modalities.items():
        shape = env.observation_space[key].shape
        lo, hi = (np.broadcast_to(np.asarray(b, np.float64), shape) for b in
                  modality_bounds(env, key))
        dims = {"rgb": 3, "depth": 2, "points": 2}.get(kind, 1)
        lo, hi = _last(lo, dims), _last(hi, dims)
        if kind in ("points", "vector"):
            lo, hi = lo.reshape(-1, lo.shape[-1])[0], hi.reshape(-1, hi.shape[-1])[0]
        lo = np.where(np.isfinite(lo), lo, -1.0)
        hi = np.where(np.isfinite(hi), hi, 1.0)
        out.append(Modality(key, kind, lo, hi))
    return out


# -- frames ---------------------------------------------------------------------------------

@dataclass
class Layout:
    """Where everything sits in a frame of one task's film."""

    mods: list[Modality]
    panel: int = PANEL
    horizon: int = 1000  # the steps the timeline spans (grown if an episode is longer)
    #: lines above everything saying what the film shows (run, model, seed, family,
    #: level); a titled film labels its timeline's lanes with their modalities too
    title: tuple[str, ...] = ()

    @property
    def width(self) -> int:
        return _ceil(2 * self.panel + 3)

    @property
    def top(self) -> int:
        return TITLE * len(self.title)

    @property
    def lane(self) -> int:
        return LANE_LABELLED if self.title else LANE

    @property
    def lane_x(self) -> int:
        """The first pixel column of the timeline's lanes (after the names' column)."""
        return 1 + (LANE_KEY if self.title else 0)

    @property
    def height(self) -> int:
        return _ceil(self.panel_top(len(self.mods)) - LABEL + 4
                     + len(self.mods) * (self.lane + 1) + 2)

    def panel_top(self, i: int) -> int:
        """The first pixel row of modality ``i``'s panels."""
        return self.top + HEADER + HEAD + i * (LABEL + self.panel + 1) + LABEL

    @classmethod
    def of(cls, env: Any, panel: int = PANEL, title: tuple[str, ...] = ()) -> Layout:
        inner = env.unwrapped
        steps = getattr(inner, "task_params", {}).get("max_steps") or getattr(
            getattr(env, "spec", None), "max_episode_steps", None) or 1000
        return cls(modalities_of(env), int(panel), int(steps), tuple(title))


def film_title(run_id: str, model: str, seed: int, family: str, level: float,
               mods: int = 1) -> tuple[str, ...]:
    """A film's title lines: which run, which model and seed, which family at which level
    (short lines: a frame is two panels wide)."""
    return (str(run_id), f"model {model}, seed {seed}",
            f"{family} at level {level:g}" + (f", mods {mods}" if mods != 1 else ""))


@dataclass
class Film:
    """One episode being filmed: each side's waveform history and the timeline so far."""

    layout: Layout
    episode: int
    writer: Any
    marked: dict[str, list[int]] = field(default_factory=dict)  # corrupted steps per key
    history: dict[tuple[str, str], deque] = field(default_factory=dict)

    def add(self, t: int, obs: dict[str, np.ndarray], info: dict[str, Any], reward: float,
            ret: float) -> None:
        hit = list(info.get("corrupted", []))
        for key in hit:
            self.marked.setdefault(key, []).append(t)
        clean = info.get("clean", obs)
        self.writer.append(self.frame(t, obs, clean, hit, reward, ret))

    def frame(self, t: int, obs: dict[str, np.ndarray], clean: dict[str, np.ndarray],
              hit: list[str], reward: float, ret: float) -> np.ndarray:
        lay = self.layout
        p = lay.panel
        img = np.full((lay.height, lay.width, 3), BG, np.uint8)
        for i, m in enumerate(lay.mods):
            y = lay.panel_top(i)
            for side, x0, src in (("clean", 1, clean), ("received", p + 2, obs)):
                h = self.history.setdefault((m.key, side), deque(maxlen=p))
                img[y:y + p, x0:x0 + p] = m.image(src[m.key], p, h)
                img[y, x0:x0 + p] = img[y + p - 1, x0:x0 + p] = EDGE  # the panel's extent
                img[y:y + p, x0] = img[y:y + p, x0 + p - 1] = EDGE
            if m.key in hit:  # the received panel framed in red
                img[y:y + p, p + 2:p + 4] = img[y:y + p, 2 * p:2 * p + 2] = MARK
                img[y:y + 2, p + 2:2 * p + 2] = img[y + p - 2:y + p, p + 2:2 * p + 2] = MARK
        self._timeline(img, t, lay.panel_top(len(lay.mods)) - LABEL + 4)
        return self._text(img, t, hit, reward, ret)

    def _timeline(self, img: np.ndarray, t: int, y0: int) -> None:
        lay = self.layout
        lay.horizon = max(lay.horizon, t)
        x0, h = lay.lane_x, lay.lane
        span = 2 * lay.panel + 2 - x0
        for i, m in enumerate(lay.mods):
            y = y0 + i * (h + 1)
            img[y:y + h, x0:x0 + span] = LANE_BG
            steps = np.asarray(self.marked.get(m.key, []), np.int64)
            if steps.size:
                img[y:y + h, x0 + steps * (span - 1) // lay.horizon] = MARK
            img[y:y + h, x0 + t * (span - 1) // lay.horizon] = INK  # now

    def _text(self, img: np.ndarray, t: int, hit: list[str], reward: float,
              ret: float) -> np.ndarray:
        lay = self.layout
        im = Image.fromarray(img)
        d = ImageDraw.Draw(im)
        f = _font()
        for j, line in enumerate(lay.title):  # what the film shows
            d.text((3, 1 + j * TITLE), line, fill=INK, font=f)
        top = lay.top
        d.text((3, top + 1), f"episode {self.episode}  step {t}/{lay.horizon}", fill=INK,
               font=f)
        d.text((3, top + 14), f"reward {reward:.2f}  return {ret:.1f}", fill=INK, font=f)
        d.text((3, top + HEADER), "clean", fill=INK, font=f)
        d.text((lay.panel + 4, top + HEADER), "received", fill=MARK if hit else INK, font=f)
        for i, m in enumerate(lay.mods):  # a corrupted modality's name in red
            d.text((3, lay.panel_top(i) - LABEL), f"{m.key} ({m.kind})",
                   fill=MARK if m.key in hit else INK, font=f)
        if lay.title:  # each timeline lane named by its modality
            y0 = lay.panel_top(len(lay.mods)) - LABEL + 4
            for i, m in enumerate(lay.mods):
                d.text((2, y0 + i * (lay.lane + 1) - 1), m.key[:6],
                       fill=MARK if m.key in self.marked else INK, font=f)
        return np.asarray(im)


# -- writers --------------------------------------------------------------------------------

class _Writer:
    """Frames into a temporary file beside ``path``, renamed onto it by ``close``."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        self.path, self.size, self.fps = Path(path), size, float(fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temp_path(self.path)
        self.frames = 0

    def append(self, frame: np.ndarray) -> None:
        with self._named():
            self._write(np.ascontiguousarray(frame, np.uint8))
        self.frames += 1

    def close(self) -> Path:
        with self._named():
            self._finish()
            os.replace(self.tmp, self.path)
        return self.path

    @contextmanager
    def _named(self):
        """An OS error of the encoder (a full disk) as one naming the film, not its
        temporary name or nothing at all."""
        from mmbench.io import _as_os_error
        try:
            yield
        except OSError as e:
            err = _as_os_error(e, self.path)
            raise (err or e) from None

    def abort(self) -> None:
        try:
            self._finish()
        except Exception:  # the encoder may already be gone: the file is removed anyway
            pass
        self.tmp.unlink(missing_ok=True)

    def _write(self, frame: np.ndarray) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError


class Mp4Writer(_Writer):
    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        import imageio_ffmpeg
        super().__init__(path, size, fps)
        self._gen = imageio_ffmpeg.write_frames(
            str(self.tmp), size, fps=self.fps, codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", quality=6, macro_block_size=BLOCK,
            output_params=["-f", "mp4"], ffmpeg_log_level="error")
        self._gen.send(None)

    def _write(self, frame: np.ndarray) -> None:
        self._gen.send(frame)

    def _finish(self) -> None:
        if self._gen is not None:
            gen, self._gen = self._gen, None
            gen.close()


class GifWriter(_Writer):
    """Each frame kept as a palette image (a byte a pixel) until ``close`` writes them all:
    an exact palette of each frame's own colours, no dithering, so equal pixels stay equal."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        super().__init__(path, size, fps)
        self._frames: list[Image.Image] = []

    def _write(self, frame: np.ndarray) -> None:
        self._frames.append(Image.fromarray(frame).quantize(
            256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE))

    def _finish(self) -> None:
        frames, self._frames = self._frames, []
        if frames:
            frames[0].save(self.tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=max(20, round(1000 / self.fps)), loop=0)


def open_writer(path: Path, size: tuple[int, int], fps: float) -> _Writer:
    """An MP4 writer, or a GIF one for a .gif name or where no ffmpeg can be found (the
    name then ends in .gif: what the file is)."""
    path = Path(path)
    if path.suffix.lower() == ".mp4" and ffmpeg_available():
        return Mp4Writer(path, size, fps)
    return GifWriter(path.with_suffix(".gif"), size, fps)


def fps_of(env: Any) -> float:
    """The task's own frame rate where it declares one, else 20."""
    fps = (getattr(env.unwrapped, "metadata", None) or {}).get("render_fps")
    return float(fps) if fps else 20.0


# -- the hook -------------------------------------------------------------------------------

class Recorder:
    """``on_step`` of ``run_episodes`` filming the episodes named in ``outs`` (index ->
    video path); the others cost one dictionary look-up a step. ``finish`` closes the films
    (index -> path written) and keeps, in ``marked``, each film's corrupted steps per
    modality; ``abort`` removes what an interrupted rollout left."""

    def __init__(self, env: Any, outs: dict[int, Path], panel: int = PANEL,
                 title: tuple[str, ...] = ()):
        self.layout = Layout.of(env, panel, title)
        self.fps = fps_of(env)
        self.outs = {int(i): Path(p) for i, p in outs.items()}
        self.films: dict[int, Film] = {}
        self.marked: dict[int, dict[str, list[int]]] = {}

    def on_step(self, episode: int, t: int, obs: dict[str, np.ndarray], info: dict[str, Any],
                reward: float, ret: float) -> None:
        out = self.outs.get(episode)
        if out is None:
            return
        if t == 0:
            lay = Layout(self.layout.mods, self.layout.panel, self.layout.horizon,
                         self.layout.title)
            writer = open_writer(out, (lay.width, lay.height), self.fps)
            self.films[episode] = Film(lay, episode, writer)
        self.films[episode].add(t, obs, info, reward, ret)

    def finish(self) -> dict[int, Path]:
        done = {}
        for i, film in sorted(self.films.items()):
            done[i] = film.writer.close()
            self.marked[i] = film.marked
        self.films = {}
        return done

    def abort(self) -> None:
        for film in self.films.values():
            film.writer.abort()
        self.films = {}


__all__ = ["FORMATS", "PANEL", "Film", "GifWriter", "Layout", "Modality", "Mp4Writer",
           "Recorder", "check_out", "ffmpeg_available", "film_title", "modalities_of",
           "open_writer"]
