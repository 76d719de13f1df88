"""Procedural background textures for the ``texture`` corruption.

The paper replaces the segmented background with "another image"; the authors never
shipped theirs. These are generated from a fixed seed at first use (a few ms) and cached
in memory, so every install sees the same pixels without shipping image files. Five kinds,
``PER_KIND`` images each: smooth value noise, stripes, rotated checkers, colour gradients
and soft blobs.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

TEXTURE_KINDS = ("noise", "stripes", "checkers", "gradients", "blobs")
PER_KIND = 4
SIZE = 256  # generation size; resized with cv2 to twice the target, then cropped
TEXTURE_SEED = 0x7E47


def _colours(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, size=(n, 3)).astype(np.float32)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    return yy, xx


def _noise(rng: np.random.Generator, s: int) -> np.ndarray:
    img = np.zeros((s, s, 3), np.float32)
    for octave, cells in enumerate((4, 8, 16, 32)):
        coarse = rng.random((cells, cells, 3), dtype=np.float32)
        img += cv2.resize(coarse, (s, s), interpolation=cv2.INTER_CUBIC) * 0.5**octave
    img -= img.min()
    return img / max(float(img.max()), 1e-6) * 255.0


def _stripes(rng: np.random.Generator, s: int) -> np.ndarray:
    yy, xx = _grid(s)
    theta = rng.uniform(0, np.pi)
    period = rng.uniform(10, 48)
    phase = (xx * np.cos(theta) + yy * np.sin(theta)) * (2 * np.pi / period)
    t = (0.5 + 0.5 * np.sin(phase)) ** rng.uniform(0.3, 3.0)
    c = _colours(rng, 2)
    return c[0] * (1 - t[..., None]) + c[1] * t[..., None]


def _checkers(rng: np.random.Generator, s: int) -> np.ndarray:
    yy, xx = _grid(s)
    theta = rng.uniform(0, np.pi / 2)
    cell = rng.uniform(10, 40)
    u = (xx * np.cos(theta) + yy * np.sin(theta)) / cell
    v = (-xx * np.sin(theta) + yy * np.cos(theta)) / cell
    t = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    c = _colours(rng, 2)
    return c[0] * (1 - t[..., None]) + c[1] * t[..., None]


def _gradients(rng: np.random.Generator, s: int) -> np.ndarray:
    yy, xx = _grid(s)
    c = _colours(rng, 3)
    if rng.random() < 0.5:  # linear ramp through three colours
        theta = rng.uniform(0, 2 * np.pi)
        t = xx * np.cos(theta) + yy * np.sin(theta)
    else:  # radial from a random centre
        cy, cx = rng.uniform(0, s, size=2)
        t = np.hypot(yy - cy, xx - cx)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    t = t[..., None]
    first = c[0] * (1 - 2 * t) + c[1] * (2 * t)
    second = c[1] * (2 - 2 * t) + c[2] * (2 * t - 1)
    return np.where(t < 0.5, first, second)


def _blobs(rng: np.random.Generator, s: int) -> np.ndarray:
    img = np.empty((s, s, 3), np.uint8)
    img[:] = _colours(rng, 1)[0].astype(np.uint8)
    for _ in range(int(rng.integers(12, 30))):
        centre = tuple(int(v) for v in rng.integers(0, s, size=2))
        radius = int(rng.integers(s // 24, s // 5))
        colour = tuple(int(v) for v in rng.integers(0, 256, size=3))
        cv2.circle(img, centre, radius, colour, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (0, 0), sigmaX=s / 64).astype(np.float32)


_MAKERS = {"noise": _noise, "stripes": _stripes, "checkers": _checkers,
           "gradients": _gradients, "blobs": _blobs}


@lru_cache(maxsize=1)
def texture_bank() -> tuple[np.ndarray, tuple[str, ...]]:
    """All textures, (N, SIZE, SIZE, 3) uint8 HWC, and the kind of each. Deterministic."""
    images, kinds = [], []
    for k, kind in enumerate(TEXTURE_KINDS):
        for i in range(PER_KIND):
            rng = np.random.default_rng([TEXTURE_SEED, k, i])
            img = _MAKERS[kind](rng, SIZE)
            images.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
            kinds.append(kind)
    bank = np.stack(images)
    bank.setflags(write=False)
    return bank, tuple(kinds)


def texture_indices(kinds: tuple[str, ...] | list[str]) -> np.ndarray:
    """Indices into ``texture_bank()`` of the textures of the named kinds."""
    unknown = sorted(set(kinds) - set(TEXTURE_KINDS))
    if unknown or not kinds:
        raise ValueError(f"texture kinds {unknown or '[]'} unknown or empty; valid kinds: "
                         f"{', '.join(TEXTURE_KINDS)}")
    _, all_kinds = texture_bank()
    return np.array([i for i, k in enumerate(all_kinds) if k in set(kinds)], np.intp)


@lru_cache(maxsize=256)
def texture_chw(index: int, height: int, width: int) -> np.ndarray:
    """Texture ``index`` resized to (3, 2H, 2W), so an (H, W) window can start anywhere in
    [0, H] x [0, W] without wrapping (no seams, every offset shows a different image)."""
    bank, _ = texture_bank()
    img = cv2.resize(bank[index], (2 * width, 2 * height), interpolation=cv2.INTER_LINEAR)
    out = np.ascontiguousarray(img.transpose(2, 0, 1))
    out.setflags(write=False)
    return out
