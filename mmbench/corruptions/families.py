"""A corruption family, and the seven of the paper's appendix ("Noises").

A family is a pure function of one modality's observation, its parameters and a numpy
Generator, valid for the modality kinds it names. It sees ONE modality of one step with
all its stacked frames and must return an array of the same shape and dtype;
``Family.__call__`` checks both, so a family bug fails loudly instead of silently
changing what the encoders see. The type, its ``Context`` and the clipping helpers live
here beside the families, so one corrupted step is read in this one file.

Every family gets one modality of one step with all its stacked frames (leading axis K;
images are (K, C, H, W) or (K, H, W), the spatial axes are always the last two) and
corrupts all of them: the paper's "corruption hits all stacked frames of the current
step". Spatial draws (patch rectangle, puzzle permutation, texture and offset) are made
once per step and shared by the stacked frames and channels: one occluder, one shuffled
camera, one replaced scene per faulty observation. Pixel-level draws (gaussian,
salt-and-pepper) are independent per element.

Random numbers: image-sized draws use 16-bit uniforms cut from the bit generator's raw
64-bit output, several times faster than numpy's float samplers on these machines (which
matters at 3 x 3 x 128 x 128 elements per step). Probabilities are therefore quantised to
1/65536, and gaussian noise is drawn by inverse-CDF lookup over 65536 equiprobable N(0, 1)
quantiles (rescaled to unit variance; tails truncated at 4.3 sigma, i.e. +-108 grey levels
at sigma 25; indistinguishable once rounded to 8-bit grey levels).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from statistics import NormalDist
from typing import Any

import numpy as np

from mmbench.corruptions.textures import TEXTURE_KINDS, texture_chw, texture_indices


# -- the family type and what it is given ----------------------------------------------
class UnsupportedKind(ValueError):
    """A family applied to a modality kind it does not name."""


@dataclass
class Context:
    """What a family may need beyond the array itself."""

    kind: str
    low: np.ndarray | float = 0
    high: np.ndarray | float = 255
    background: np.ndarray | None = None  # bool mask per stacked frame, True = background
    bank: Any = None  # hallucination bank: clean observations of other episodes
    key: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


FamilyFn = Callable[[np.ndarray, dict[str, Any], np.random.Generator, Context], np.ndarray]


@dataclass(frozen=True)
class Family:
    name: str
    kinds: frozenset[str]
    fn: FamilyFn
    #: needs the task's background mask (tasks skip the extra segmentation render otherwise)
    needs_background: bool = False
    #: needs a bank of clean observations of other episodes (``ctx.bank``), filled by a
    #: seeded warm-up before the first corrupted step
    needs_bank: bool = False

    def applies_to(self, kind: str) -> bool:
        return kind in self.kinds

    def candidates(self, kinds: dict[str, str]) -> list[str]:
        """The modality keys (of a task's ``{key: kind}``) this family can corrupt."""
        return [k for k, kind in kinds.items() if kind in self.kinds]

    def __call__(self, x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                 ctx: Context) -> np.ndarray:
        if ctx.kind not in self.kinds:
            raise UnsupportedKind(
                f"corruption '{self.name}' does not apply to {ctx.kind} modalities"
                f"{f' (key {ctx.key!r})' if ctx.key else ''}; "
                f"it applies to: {', '.join(sorted(self.kinds))}")
        out = self.fn(x, params, rng, ctx)
        if out.shape != x.shape or out.dtype != x.dtype:
            raise RuntimeError(f"corruption '{self.name}' returned {out.dtype}{out.shape} "
                               f"for an input of {x.dtype}{x.shape}")
        return out


def clip_to(x: np.ndarray, ctx: Context, dtype: np.dtype) -> np.ndarray:
    """Clip into the modality's valid range and cast back, never wrapping.

    Integer targets are rounded to nearest first: a plain cast truncates towards zero,
    which would bias additive noise by -0.5 grey levels.
    """
    y = np.clip(x, ctx.low, ctx.high)
    if np.issubdtype(dtype, np.integer):
        y = np.rint(y)
    return y.astype(dtype, copy=False)


def compact_bounds(b: np.ndarray | float) -> np.ndarray | float:
    """The smallest array that broadcasts to ``b``: constant axes collapse to length 1.

    Box bounds of a stacked image are full (K, C, H, W) arrays of one value; comparing and
    clipping against a scalar instead is several times faster and gives the same result.
    """
    a = np.asarray(b)
    if a.ndim == 0:
        return a.item()
    for axis in range(a.ndim):
        if a.shape[axis] == 1:  # one slice along this axis already: nothing to collapse
            continue
        first = a[(slice(None),) * axis + (slice(0, 1),)]
        if (a == first).all():  # array_equal against the broadcast, without building it
            a = first
    if a.size == 1:
        return a.reshape(()).item()
    return np.ascontiguousarray(a)


def modality_bounds(env: Any, key: str) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(low, high) that noise on modality ``key`` clips to and salt-and-pepper's extremes
    are: the task's ``valid_bounds(key)`` where it declares one (Fetch's points: the crop
    box, narrower than the observation space, which also admits the all-zero padding
    rows), else the observation space's bounds; compacted (``compact_bounds``)."""
    valid = getattr(env.unwrapped, "valid_bounds", None)
    declared = valid(key) if callable(valid) else None
    if declared is not None:
        lo, hi = declared
        return compact_bounds(np.asarray(lo)), compact_bounds(np.asarray(hi))
    space = env.observation_space[key]
    return compact_bounds(space.low), compact_bounds(space.high)


def scalar_bounds(ctx: Context) -> tuple[float, float] | None:
    """(low, high) as Python numbers when the bounds are uniform, else None."""
    lo, hi = compact_bounds(ctx.low), compact_bounds(ctx.high)
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)):
        return lo, hi
    return None


IMAGE_KINDS = frozenset({"rgb", "depth"})
RGB_ONLY = frozenset({"rgb"})
ALL_KINDS = frozenset({"rgb", "depth", "vector", "points"})

LEVELS = 1 << 16


# -- shared random helpers -------------------------------------------------------------
def uniform16(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform integers in [0, 65536) of ``shape``: four per raw 64-bit draw of ``rng``'s
    bit generator (advancing the same state ``rng``'s own methods use, so deterministic)."""
    n = int(np.prod(shape, dtype=np.int64))
    raw = rng.bit_generator.random_raw((n + 3) // 4)
    return raw.view(np.uint16)[:n].reshape(shape)


@lru_cache(maxsize=1)
def normal_levels() -> np.ndarray:
    """65536 equiprobable quantiles of N(0, 1), rescaled to exactly unit variance."""
    nd = NormalDist()
    p = (np.arange(LEVELS // 2) + 0.5) / LEVELS
    half = np.array([nd.inv_cdf(float(v)) for v in p])
    table = np.concatenate([half, -half[::-1]])
    table /= np.sqrt(np.mean(table**2))
    out = table.astype(np.float32)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _int_levels(sigma: float) -> np.ndarray:
    """``normal_levels() * sigma`` rounded to int16: for integer images, rounding the noise
    before adding equals rounding the sum, so the whole update stays in int16."""
    out = np.rint(normal_levels().astype(np.float64) * sigma).astype(np.int16)
    out.setflags(write=False)
    return out


def _lookup(table: np.ndarray, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    # take() on intp indices with mode="clip" (no bounds check: a 16-bit index always fits)
    # is faster than indexing with the uint16 array, conversion included
    return table.take(uniform16(rng, shape).astype(np.intp), mode="clip")


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """N(0, 1) samples (float32) by inverse-CDF lookup."""
    return _lookup(normal_levels(), rng, shape)


def _threshold(p: float, name: str) -> int:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {p}")
    return int(round(p * LEVELS))


def _below(u: np.ndarray, threshold: int) -> np.ndarray:
    if threshold >= LEVELS:
        return np.ones(u.shape, bool)
    return u < threshold


def _slice_cols(b: np.ndarray | float, cols: slice) -> np.ndarray | float:
    b = compact_bounds(b)
    if isinstance(b, np.ndarray) and b.shape[-1] > 1:
        return b[..., cols]
    return b


def _spatial(x: np.ndarray, name: str) -> tuple[int, int]:
    if x.ndim < 2:
        raise ValueError(f"corruption '{name}' needs an image, got shape {x.shape}")
    return int(x.shape[-2]), int(x.shape[-1])


# -- gaussian --------------------------------------------------------------------------
def gaussian_sigma(params: dict[str, Any], ctx: Context) -> float | np.ndarray:
    """Vectors: the task's ``sigma_vector`` (scalar or one per dimension); points:
    ``sigma_points`` in coordinate units; images: ``sigma`` on a 0-255 scale, converted to
    the modality's range (exactly ``sigma`` for uint8 images)."""
    if ctx.kind == "vector":
        s = np.asarray(params["sigma_vector"], np.float64)
        return float(s) if s.ndim == 0 else s
    if ctx.kind == "points":
        return float(params["sigma_points"])
    scale = (np.asarray(compact_bounds(ctx.high), np.float64)
             - np.asarray(compact_bounds(ctx.low), np.float64)) / 255.0
    s = float(params["sigma"]) * scale
    return float(s) if np.ndim(s) == 0 else s


def _add_normal(x: np.ndarray, sigma: float | np.ndarray, rng: np.random.Generator,
                ctx: Context) -> np.ndarray:
    bounds = scalar_bounds(ctx)
    small_int = x.dtype in (np.uint8, np.int8)
    if small_int and bounds is not None and np.ndim(sigma) == 0 and sigma < 4096:
        y = x.astype(np.int16)
        y += _lookup(_int_levels(float(sigma)), rng, x.shape)
        np.clip(y, int(np.ceil(bounds[0])), int(np.floor(bounds[1])), out=y)
        return y.astype(x.dtype)
    work = np.result_type(x.dtype, np.float32)
    noise = standard_normal(rng, x.shape).astype(work, copy=False)
    noise *= np.asarray(sigma, work)
    return clip_to(x.astype(work) + noise, ctx, x.dtype)


def gaussian(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
             ctx: Context) -> np.ndarray:
    """Additive N(0, sigma^2), clipped to the valid range (the authors' cast wrapped).

    Point clouds of width 6 are xyz + rgb: only the coordinates are perturbed, and padding
    rows (all zeros, ``mmbench/tasks/pointcloud.py``) stay padding: noise moves points, it
    does not create them."""
    sigma = gaussian_sigma(params, ctx)
    mean = params.get("mean_vector", 0.0)
    if ctx.kind == "vector" and (np.any(mean) or not params.get("clip", True)):
        return _shifted_normal(x, sigma, mean, rng, ctx, clip=bool(params.get("clip", True)))
    if ctx.kind == "points" and x.ndim >= 1 and x.shape[-1] == 6:
        xyz = slice(0, 3)
        sub = Context(kind="points", low=_slice_cols(ctx.low, xyz),
                      high=_slice_cols(ctx.high, xyz))
        out = x.copy()
        out[..., xyz] = _add_normal(np.ascontiguousarray(x[..., xyz]), sigma, rng, sub)
        return _keep_padding(out, x)
    out = _add_normal(x, sigma, rng, ctx)
    return _keep_padding(out, x) if ctx.kind == "points" else out


def _shifted_normal(x: np.ndarray, sigma: float | np.ndarray, mean: Any,
                    rng: np.random.Generator, ctx: Context, clip: bool) -> np.ndarray:
    """Vectors: N(mean, sigma^2), clipped or not (the authors' noise on the sound has a
    mean of [1, 1, 1, .11, .11, .11] and no clipping: the ``authors-sound`` preset)."""
    work = np.result_type(x.dtype, np.float32)
    noise = standard_normal(rng, x.shape).astype(work, copy=False)
    y = x.astype(work) + noise * np.asarray(sigma, work) + np.asarray(mean, work)
    return clip_to(y, ctx, x.dtype) if clip else y.astype(x.dtype, copy=False)


def _keep_padding(out: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Point clouds: rows that were all zeros (padding) set back to zeros."""
    if x.ndim >= 2:
        pad = ~np.any(x != 0, axis=-1)
        if pad.any():
            out[pad] = 0
    return out


# -- salt and pepper -------------------------------------------------------------------
def _decision_shape(x: np.ndarray, per: str, kind: str) -> tuple[int, ...]:
    if per == "element":
        return x.shape
    if per != "pixel":
        raise ValueError(f"salt_pepper 'per' must be 'element' or 'pixel', got {per!r}")
    if kind == "rgb" and x.ndim >= 3:  # one decision for all channels of a pixel
        return x.shape[:-3] + (1,) + x.shape[-2:]
    if kind == "points" and x.ndim >= 2:  # one decision for all coordinates of a point
        return x.shape[:-1] + (1,)
    return x.shape


def salt_pepper(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                ctx: Context) -> np.ndarray:
    """Each element, with probability ``ratio``, goes to the modality's min or max (50/50).

    ``per="element"`` (default) decides every dimension independently, the paper's "each
    dimension of the observation" (an RGB pixel may get a coloured speck); ``per="pixel"``
    decides once per pixel (all channels) or per point. Point-cloud padding rows (all
    zeros) stay padding."""
    t = _threshold(float(params["ratio"]), "salt_pepper ratio")
    u = uniform16(rng, _decision_shape(x, str(params.get("per", "element")), ctx.kind))
    hit = _below(u, t)
    salt = _below(u, t // 2)  # a subset of hit: half of the corrupted elements
    lo = np.asarray(compact_bounds(ctx.low)).astype(x.dtype)
    hi = np.asarray(compact_bounds(ctx.high)).astype(x.dtype)
    if np.issubdtype(x.dtype, np.integer):
        # arithmetic select: branch-free, faster than np.where on random masks;
        # exactly one term of the sum is non-zero, so it cannot overflow
        out = x * ~hit
        if np.any(lo):  # images have min 0: the pepper term is usually all zeros
            out += (hit & ~salt) * lo
        out += salt * hi
        return out.astype(x.dtype, copy=False)
    out = np.where(hit, np.where(salt, hi, lo), x).astype(x.dtype, copy=False)
    return _keep_padding(out, x) if ctx.kind == "points" else out


# -- patches ---------------------------------------------------------------------------
def patch_box(height: int, width: int, params: dict[str, Any],
              rng: np.random.Generator) -> tuple[int, int, int, int]:
    """(top, left, h, w) of the masked rectangle.

    ``rule="area"`` (the paper): h * w is ``area`` of the image to within half a column
    of the rectangle (so within one pixel row), aspect w/h log-uniform in ``aspect``
    (clamped so the rectangle fits). ``rule="side"`` (the authors' code): h and w are
    ``area`` times the image height and width, a square on square images."""
    frac = float(params["area"])
    if not 0.0 <= frac <= 1.0:
        raise ValueError(f"patches area must be in [0, 1], got {frac}")
    rule = str(params.get("rule", "area"))
    if rule == "side":
        h, w = int(round(frac * height)), int(round(frac * width))
    elif rule == "area":
        target = frac * height * width
        lo, hi = (float(a) for a in params.get("aspect", (0.5, 2.0)))
        if not 0 < lo <= hi:
            raise ValueError(f"patches aspect must be 0 < low <= high, got {[lo, hi]}")
        rho = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        if target <= 0:
            h = w = 0
        else:
            h_min = int(np.ceil(target / width - 1e-9))
            h = int(np.clip(round(np.sqrt(target / rho)), max(h_min, 1), height))
            w = int(np.clip(round(target / h), 1, width))
    else:
        raise ValueError(f"patches rule must be 'area' or 'side', got {rule!r}")
    top = int(rng.integers(0, height - h + 1))
    left = int(rng.integers(0, width - w + 1))
    return top, left, h, w


def patches(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
            ctx: Context) -> np.ndarray:
    """A random rectangle set to ``value`` (0, black / no return) on every stacked frame
    and channel of the step: one occluder per faulty observation."""
    height, width = _spatial(x, "patches")
    top, left, h, w = patch_box(height, width, params, rng)
    out = x.copy()
    out[..., top:top + h, left:left + w] = params.get("value", 0)
    return out


# -- puzzle ----------------------------------------------------------------------------
def non_identity_permutation(n: int, rng: np.random.Generator) -> np.ndarray:
    if n < 2:
        raise ValueError(f"a puzzle needs at least 2 tiles, got {n}")
    while True:  # P(identity) = 1/n!: one redraw in 362880 for a 3 x 3 grid
        perm = rng.permutation(n)
        if np.any(perm != np.arange(n)):
            return perm


def puzzle_core(height: int, width: int, grid: int) -> tuple[int, int, int, int]:
    """(top, left, tile_h, tile_w) of the centred grid * tile block that is shuffled."""
    th, tw = height // grid, width // grid
    if th == 0 or tw == 0:
        raise ValueError(f"puzzle grid {grid} does not fit a {height}x{width} image")
    return (height - grid * th) // 2, (width - grid * tw) // 2, th, tw


def puzzle(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
           ctx: Context) -> np.ndarray:
    """The image cut into a grid x grid puzzle of equal tiles, shuffled by a permutation
    that is never the identity (same permutation on all stacked frames and channels).

    Sizes not divisible by ``grid``: the centred block of grid * (H // grid) rows and
    columns is shuffled and the remainder (at most grid - 1 rows / columns, split between
    opposite borders) stays in place. No black borders, no resampling, and the pixels are
    the same multiset (128 px: tiles of 42, one untouched pixel row/column per border)."""
    grid = int(params.get("grid", 3))
    height, width = _spatial(x, "puzzle")
    top, left, th, tw = puzzle_core(height, width, grid)
    perm = non_identity_permutation(grid * grid, rng)
    lead = x.shape[:-2]
    core = x[..., top:top + grid * th, left:left + grid * tw]
    tiles = core.reshape(*lead, grid, th, grid, tw).swapaxes(-3, -2)
    tiles = tiles.reshape(*lead, grid * grid, th, tw)[..., perm, :, :]
    block = tiles.reshape(*lead, grid, grid, th, tw).swapaxes(-3, -2)
    out = x.copy()
    out[..., top:top + grid * th, left:left + grid * tw] = block.reshape(
        *lead, grid * th, grid * tw)
    return out


# -- texture ---------------------------------------------------------------------------
@lru_cache(maxsize=32)
def _pool(kinds: tuple[str, ...]) -> np.ndarray:
    return texture_indices(kinds)


def texture(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
            ctx: Context) -> np.ndarray:
    """Background pixels (the renderer's mask, True = background) replaced by a procedural
    texture; which texture and its window offset are drawn per step. Foreground untouched."""
    if ctx.background is None:
        raise ValueError(f"texture needs the background mask of {ctx.key or 'this modality'}"
                         " (info['background'][key] from the task); this task gives none")
    height, width = _spatial(x, "texture")
    if x.ndim < 3:
        raise ValueError(f"texture needs a (..., C, H, W) rgb image, got shape {x.shape}")
    mask = np.asarray(ctx.background, bool)
    if mask.shape[-2:] != (height, width):
        raise ValueError(f"background mask {mask.shape} does not match image {x.shape}")
    pool = _pool(tuple(params.get("kinds", TEXTURE_KINDS)))
    index = int(pool[rng.integers(pool.size)])
    dy, dx = int(rng.integers(0, height + 1)), int(rng.integers(0, width + 1))
    tex = texture_chw(index, height, width)[:, dy:dy + height, dx:dx + width]
    if x.shape[-3] != tex.shape[0]:
        raise ValueError(f"texture needs 3 colour channels on axis -3, got shape {x.shape}")
    if x.dtype != np.uint8:  # float images: map 0-255 onto the modality's range
        lo, hi = compact_bounds(ctx.low), compact_bounds(ctx.high)
        tex = (tex.astype(np.float64) / 255.0 * (np.asarray(hi) - lo) + lo).astype(x.dtype)
    m = mask[..., None, :, :]
    if x.dtype == np.uint8:  # arithmetic select: exactly one term non-zero per element
        return x * ~m + tex * m
    return np.where(m, tex, x).astype(x.dtype, copy=False)


# -- failure ---------------------------------------------------------------------------
def failure(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
            ctx: Context) -> np.ndarray:
    """The sensor returns zeros (even where 0 lies outside the modality's bounds)."""
    return np.zeros_like(x)


# -- hallucination ---------------------------------------------------------------------
def hallucination(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                  ctx: Context) -> np.ndarray:
    """A clean, in-distribution observation of the same modality from another episode,
    drawn from the hallucination bank (``ctx.bank``), never from the current episode."""
    if ctx.bank is None:
        raise ValueError("hallucination needs a HallucinationBank: pass "
                         "CorruptionWrapper(..., bank=HallucinationBank().warmup(env, n, seed))")
    obs = ctx.bank.sample(ctx.key, rng, exclude_episode=ctx.extra.get("episode"))
    if obs.shape != x.shape or obs.dtype != x.dtype:
        raise ValueError(f"hallucination bank holds {obs.dtype}{obs.shape} for {ctx.key!r}, "
                         f"the observation is {x.dtype}{x.shape}")
    return obs
