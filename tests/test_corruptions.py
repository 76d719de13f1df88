"""Each corruption family changes what it should and nothing else."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from gymnasium import spaces

from mmbench.corruptions import (
    CORRUPTIONS,
    PARAMS,
    Context,
    Family,
    UnsupportedKind,
    clip_to,
    compact_bounds,
    params_for,
)
from mmbench.corruptions import families as F
from mmbench.corruptions import textures as T
from mmbench.corruptions.bank import EmptyBank, HallucinationBank
from mmbench.corruptions.preview import preview
from mmbench.registry import Entry, UnknownName
from mmbench.tasks import TASKS, make_task
from mmbench.tasks.base import MultiModalEnv

ALL = ["failure", "gaussian", "hallucination", "patches", "puzzle", "salt_pepper", "texture"]


def rgb_ctx(**kw) -> Context:
    return Context(kind="rgb", low=0, high=255, key="image", **kw)


def grey(shape=(3, 3, 64, 64), value=128) -> np.ndarray:
    return np.full(shape, value, np.uint8)


def noisy_image(shape=(3, 3, 84, 84), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(1, 256, size=shape).astype(np.uint8)


def run(name: str, x: np.ndarray, ctx: Context, seed: int = 0, suite: str = "mujoco",
        **over) -> np.ndarray:
    params = params_for(suite, name, {name: over})
    return CORRUPTIONS.get(name)(x, params, np.random.default_rng(seed), ctx)


# -- registry, kinds, purity, determinism ------------------------------------------------
def test_all_seven_families_registered_with_their_kinds():
    assert CORRUPTIONS.names() == ALL
    kinds = {e.name: e.obj.kinds for e in CORRUPTIONS}
    everything = {"rgb", "depth", "vector", "points"}
    assert kinds["patches"] == kinds["puzzle"] == {"rgb", "depth"}
    assert kinds["texture"] == {"rgb"}
    for name in ("gaussian", "salt_pepper", "failure", "hallucination"):
        assert kinds[name] == everything
    for suite in PARAMS:
        assert sorted(PARAMS[suite]) == ALL


@pytest.mark.parametrize("name,kind", [("patches", "vector"), ("puzzle", "points"),
                                       ("texture", "depth"), ("texture", "vector")])
def test_unsupported_kinds_are_refused(name, kind):
    with pytest.raises(UnsupportedKind, match=f"'{name}' does not apply to {kind}"):
        run(name, np.zeros((3, 6), np.float32), Context(kind=kind, low=-1, high=1, key="s"))


def _ctx_for(name: str, x: np.ndarray) -> Context:
    bg = np.zeros(x.shape[:1] + x.shape[2:], bool)
    bg[:, :10] = True
    bank = None
    if name == "hallucination":
        bank = HallucinationBank(capacity=8, source="earlier")
        bank.observe(1, {"image": noisy_image(x.shape, seed=9)})
        bank.begin_episode(0)
    return rgb_ctx(background=bg, bank=bank)


@pytest.mark.parametrize("name", ALL)
def test_pure_deterministic_and_shape_dtype_preserved(name):
    x = noisy_image((3, 3, 30, 30))
    before = x.copy()
    ctx = _ctx_for(name, x)
    a = run(name, x, ctx, seed=5)
    b = run(name, x, ctx, seed=5)
    assert np.array_equal(x, before), "the input must not be modified"
    assert a.shape == x.shape and a.dtype == x.dtype
    assert np.array_equal(a, b), "same generator state, same corruption"
    assert not np.array_equal(a, x)


@pytest.mark.parametrize("name", ["gaussian", "salt_pepper", "patches", "puzzle", "texture"])
def test_different_generator_states_differ(name):
    x = noisy_image((3, 3, 30, 30))
    ctx = _ctx_for(name, x)
    outs = {run(name, x, ctx, seed=s).tobytes() for s in range(6)}
    assert len(outs) > 1


def test_family_output_is_checked():
    bad = Family("bad", frozenset({"rgb"}), lambda x, p, r, c: x.astype(np.float32))
    with pytest.raises(RuntimeError, match="returned float32"):
        bad(grey(), {}, np.random.default_rng(0), rgb_ctx())


def test_clip_to_rounds_to_nearest_and_never_wraps():
    x = np.array([0.6, 1.4, 2.5, -3.0, 300.0, 254.7])
    assert clip_to(x, rgb_ctx(), np.uint8).tolist() == [1, 1, 2, 0, 255, 255]
    assert clip_to(x, Context(kind="depth", low=0, high=2.0), np.float32).tolist() == [
        0.6000000238418579, 1.399999976158142, 2.0, 0.0, 2.0, 2.0]


def test_compact_bounds():
    assert compact_bounds(np.zeros((3, 3, 8, 8), np.uint8)) == 0
    per_col = np.tile(np.arange(6, dtype=np.float32), (3, 10, 1))
    c = compact_bounds(per_col)
    assert c.shape == (1, 1, 6) and np.array_equal(np.broadcast_to(c, per_col.shape), per_col)


# -- parameters ------------------------------------------------------------------------
def test_suite_tables_follow_the_paper():
    assert params_for("mujoco", "salt_pepper")["ratio"] == 0.3
    assert params_for("pendulum", "salt_pepper")["ratio"] == 0.3
    assert params_for("fetch", "salt_pepper")["ratio"] == 0.8
    assert params_for("mujoco", "patches")["area"] == 0.3
    assert params_for("fetch", "patches")["area"] == 0.5
    for suite in PARAMS:
        g = params_for(suite, "gaussian")
        assert g["sigma"] == 25.0 and g["sigma_points"] == 0.03
    assert len(params_for("pendulum", "gaussian")["sigma_vector"]) == 6
    assert params_for("fetch", "patches", {"patches": {"rule": "side"}})["rule"] == "side"


def test_params_refuse_typos_and_unknown_families():
    with pytest.raises(ValueError, match="aera"):
        params_for("mujoco", "patches", {"patches": {"aera": 0.2}})
    with pytest.raises(UnknownName):
        params_for("mujoco", "blur")
    # overriding one family leaves the others alone
    assert params_for("mujoco", "puzzle", {"patches": {"area": 0.9}}) == {"grid": 3}


# -- gaussian --------------------------------------------------------------------------
def test_gaussian_std_matches_sigma_on_mid_grey():
    x = grey((3, 3, 128, 128))
    y = run("gaussian", x, rgb_ctx())
    d = y.astype(np.float64) - x
    n = d.size
    assert abs(d.std() - 25.0) < 4 * 25.0 / np.sqrt(2 * n)
    assert abs(d.mean()) < 4 * 25.0 / np.sqrt(n)  # rounded to nearest: no -0.5 bias
    assert np.array_equal(d, np.rint(d))


def test_gaussian_clips_never_wraps():
    for value in (255, 0):
        y = run("gaussian", grey(value=value), rgb_ctx())
        assert y.dtype == np.uint8
        # a wrap-around would put values near the other end of the range
        assert np.abs(y.astype(int) - value).max() < 128
        assert np.mean(y == value) > 0.45  # half the noise clipped back to the bound


def test_gaussian_respects_bounds_and_float_scale():
    x = np.full((2, 64, 64), 0.5, np.float32)  # depth in [0, 1]: sigma 25/255 of the range
    y = run("gaussian", x, Context(kind="depth", low=0.0, high=1.0))
    assert y.dtype == np.float32 and y.min() >= 0 and y.max() <= 1
    assert abs((y - x).std() - 25 / 255) < 0.003


def test_gaussian_vector_uses_per_dimension_sigma():
    sig = params_for("pendulum", "gaussian")["sigma_vector"]
    x = np.zeros((4000, 6), np.float32)
    y = run("gaussian", x, Context(kind="vector", low=-10.0, high=10.0), suite="pendulum")
    assert np.allclose(y.std(axis=0), sig, rtol=0.06)


def test_authors_sound_preset_is_shifted_and_unclipped():
    """The authors' code's noise on the sound, a named set beside the paper's zero mean."""
    paper = params_for("pendulum", "gaussian")
    authors = params_for("pendulum", "gaussian", {"gaussian": {"preset": "authors-sound"}})
    assert paper["mean_vector"] == 0.0 and paper["clip"] is True
    assert authors["mean_vector"] == [1.0, 1.0, 1.0, 0.11, 0.11, 0.11] and not authors["clip"]
    x = np.full((4000, 6), 0.5, np.float32)
    ctx = Context(kind="vector", low=0.0, high=1.0)
    fam = CORRUPTIONS.get("gaussian")
    y = fam(x, authors, np.random.default_rng(0), ctx)
    assert np.allclose(y.mean(axis=0), 0.5 + np.array(authors["mean_vector"]), atol=0.02)
    assert np.allclose(y.std(axis=0), authors["sigma_vector"], rtol=0.06)
    assert y.max() > 1.0  # unclipped: past the clean range
    z = fam(x, paper, np.random.default_rng(0), ctx)
    assert z.min() >= 0.0 and z.max() <= 1.0 and abs(float(z.mean()) - 0.5) < 0.02
    with pytest.raises(ValueError, match="preset: 'nope' is not one of paper, authors-sound"):
        params_for("pendulum", "gaussian", {"gaussian": {"preset": "nope"}})


def test_gaussian_points_perturbs_xyz_only():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-1, 1, (3, 500, 3)), rng.uniform(0, 1, (3, 500, 3))],
                       axis=-1).astype(np.float32)
    low = np.array([-5, -5, -5, 0, 0, 0], np.float32)
    high = np.array([5, 5, 5, 1, 1, 1], np.float32)
    y = run("gaussian", x, Context(kind="points", low=low, high=high))
    assert np.array_equal(y[..., 3:], x[..., 3:])
    assert abs((y[..., :3] - x[..., :3]).std() - 0.03) < 0.002


# -- salt and pepper -------------------------------------------------------------------
@pytest.mark.parametrize("suite,ratio", [("mujoco", 0.3), ("fetch", 0.8)])
def test_salt_pepper_realised_ratio(suite, ratio):
    x = grey((3, 3, 64, 64))
    y = run("salt_pepper", x, rgb_ctx(), suite=suite)
    assert set(np.unique(y)) <= {0, 128, 255}
    n = x.size
    hit = np.mean(y != 128)
    assert abs(hit - ratio) < 3 * np.sqrt(ratio * (1 - ratio) / n)
    salt = np.mean(y == 255) / hit
    assert abs(salt - 0.5) < 3 * np.sqrt(0.25 / (hit * n))


def test_salt_pepper_per_pixel_decides_all_channels_together():
    x = grey((3, 3, 64, 64))
    y = run("salt_pepper", x, rgb_ctx(), per="pixel")
    assert np.all(y == y[:, :1])  # every channel of a pixel agrees
    e = run("salt_pepper", x, rgb_ctx())
    assert not np.all(e == e[:, :1])  # per element: coloured specks exist


def test_salt_pepper_uses_the_modality_bounds():
    low = np.array([0.6, 0.6, 0.6, 0.05, 0.05, 0.09], np.float32)
    high = np.array([1.6, 1.6, 1.6, 0.23, 0.23, 0.7], np.float32)
    x = np.broadcast_to((low + high) / 2, (3000, 6)).copy()
    y = run("salt_pepper", x, Context(kind="vector", low=low, high=high))
    changed = y != x
    assert np.all((y == low) | (y == high) | ~changed)
    assert abs(changed.mean() - 0.3) < 0.02


# -- patches ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(3, 3, 84, 84), (3, 3, 128, 128), (3, 3, 61, 97), (3, 50, 70)])
@pytest.mark.parametrize("area", [0.3, 0.5])
def test_patches_masks_the_area_fraction_as_one_rectangle(shape, area):
    x = noisy_image(shape)  # no zero pixels
    kind = "rgb" if len(shape) == 4 else "depth"
    height, width = shape[-2:]
    for seed in range(15):
        y = run("patches", x, Context(kind=kind, low=0, high=255), seed=seed, area=area)
        zero = y == 0
        assert np.all(zero == zero.reshape(-1, height, width)[:1].reshape(zero.shape[-2:]))
        m = zero.reshape(-1, height, width)[0]
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        assert m[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1].all(), "a filled rectangle"
        assert abs(m.sum() - area * height * width) <= width, "within one pixel row"
        assert np.array_equal(y[..., ~m], x[..., ~m]), "nothing outside the rectangle"


def test_patches_aspect_ratio_varies_within_bounds():
    shapes = set()
    for seed in range(30):
        top, left, h, w = F.patch_box(84, 84, params_for("mujoco", "patches"),
                                      np.random.default_rng(seed))
        assert 0.5 / 1.1 <= w / h <= 2.0 * 1.1
        assert 0 <= top <= 84 - h and 0 <= left <= 84 - w
        shapes.add((h, w))
    assert len(shapes) > 5


def test_patches_side_rule_is_the_authors_square():
    y = run("patches", noisy_image(), rgb_ctx(), rule="side")
    assert (y[0, 0] == 0).sum() == 25 * 25  # side round(0.3 * 84)


# -- puzzle ----------------------------------------------------------------------------
def _tiles(img: np.ndarray, grid: int = 3) -> list[bytes]:
    top, left, th, tw = F.puzzle_core(img.shape[-2], img.shape[-1], grid)
    return [np.ascontiguousarray(img[..., top + i * th:top + (i + 1) * th,
                                     left + j * tw:left + (j + 1) * tw]).tobytes()
            for i in range(grid) for j in range(grid)]


@pytest.mark.parametrize("shape", [(3, 3, 84, 84), (3, 3, 128, 128), (3, 3, 85, 61), (3, 40, 40)])
def test_puzzle_shuffles_tiles_never_identity_and_keeps_pixels(shape):
    x = noisy_image(shape)
    kind = "rgb" if len(shape) == 4 else "depth"
    top, left, th, tw = F.puzzle_core(shape[-2], shape[-1], 3)
    for seed in range(20):
        y = run("puzzle", x, Context(kind=kind, low=0, high=255), seed=seed)
        assert np.array_equal(np.sort(y, axis=None), np.sort(x, axis=None)), "same pixels"
        src, dst = _tiles(x), _tiles(y)
        assert sorted(src) == sorted(dst), "the tiles are a permutation of the input tiles"
        assert src != dst, "never the identity"
        outside = np.ones(shape[-2:], bool)
        outside[top:top + 3 * th, left:left + 3 * tw] = False
        assert np.array_equal(y[..., outside], x[..., outside]), "remainder strips in place"
        assert y.shape[-1] - 3 * tw <= 2 and y.shape[-2] - 3 * th <= 2


def test_puzzle_same_permutation_on_every_frame_and_channel():
    x = noisy_image((3, 3, 84, 84))
    y = run("puzzle", x, rgb_ctx(), seed=3)
    perms = set()
    for k in range(3):
        for c in range(3):
            src, dst = _tiles(x[k, c]), _tiles(y[k, c])
            perms.add(tuple(src.index(t) for t in dst))
    assert len(perms) == 1


def test_non_identity_permutation_redraws_the_identity():
    class Rigged:
        calls = 0

        def permutation(self, n):
            self.calls += 1
            return np.arange(n) if self.calls == 1 else np.roll(np.arange(n), 1)

    rigged = Rigged()
    perm = F.non_identity_permutation(9, rigged)  # type: ignore[arg-type]
    assert rigged.calls == 2 and not np.array_equal(perm, np.arange(9))


# -- texture ---------------------------------------------------------------------------
def _pendulum_obs(size: int = 48):
    env = make_task("pendulum-av", {"image_size": size})
    obs, info = env.reset(seed=0)
    obs, *_, info = env.step(np.array([1.0], np.float32))
    return obs, info


def test_texture_changes_only_background_pixels():
    obs, info = _pendulum_obs()
    x, bg = obs["image"], info["background"]["image"]
    assert bg.shape == (3, 48, 48) and bg.any() and (~bg).any()
    for seed in range(5):
        y = run("texture", x, rgb_ctx(background=bg), seed=seed)
        fg = np.broadcast_to(~bg[:, None], x.shape)
        assert np.array_equal(y[fg], x[fg])
        assert np.mean(y[~fg] != x[~fg]) > 0.5


def test_texture_needs_a_mask_and_draws_varied_textures():
    with pytest.raises(ValueError, match="background mask"):
        run("texture", grey(), rgb_ctx())
    bg = np.ones((3, 64, 64), bool)
    outs = [run("texture", grey(), rgb_ctx(background=bg), seed=s) for s in range(8)]
    assert len({o.tobytes() for o in outs}) == 8
    for o in outs:  # one texture per step, shared by the stacked frames
        assert np.array_equal(o[0], o[1]) and np.array_equal(o[1], o[2])
    only = run("texture", grey(), rgb_ctx(background=bg), kinds=["checkers"])
    assert len(np.unique(only[0].reshape(3, -1), axis=1)) < 200  # few colours


def test_textures_are_deterministic_and_of_every_kind():
    bank, kinds = T.texture_bank()
    assert bank.shape == (len(T.TEXTURE_KINDS) * T.PER_KIND, T.SIZE, T.SIZE, 3)
    assert set(kinds) == set(T.TEXTURE_KINDS)
    first = bank.copy()
    T.texture_bank.cache_clear()
    T.texture_chw.cache_clear()
    assert np.array_equal(T.texture_bank()[0], first)
    assert all(bank[i].std() > 5 for i in range(len(bank))), "no flat textures"
    with pytest.raises(ValueError, match="unknown"):
        T.texture_indices(["plaid"])


# -- failure ---------------------------------------------------------------------------
@pytest.mark.parametrize("kind,x", [("rgb", noisy_image()),
                                    ("vector", np.ones((3, 6), np.float32)),
                                    ("points", np.ones((3, 50, 6), np.float32))])
def test_failure_is_all_zeros(kind, x):
    y = run("failure", x, Context(kind=kind, low=-1, high=255))
    assert y.dtype == x.dtype and not y.any()


# -- hallucination ---------------------------------------------------------------------
def _episode_image(ep: int) -> dict[str, np.ndarray]:
    return {"image": grey((3, 3, 8, 8), value=ep + 1)}


def test_hallucination_never_returns_the_current_episode():
    bank = HallucinationBank(capacity=50, source="earlier")
    for ep in range(4):
        bank.begin_episode(ep)
        for _ in range(5):
            bank.observe(ep, _episode_image(ep))
    ctx = rgb_ctx(bank=bank)
    x = grey((3, 3, 8, 8), value=200)
    seen = set()
    for seed in range(200):
        y = run("hallucination", x, ctx, seed=seed)
        seen.add(int(y[0, 0, 0, 0]))
    assert seen == {1, 2, 3}, "episodes 0-2, never the current episode 3"
    ctx.extra["episode"] = 1  # the wrapper's episode, when given, is what is excluded
    assert {int(run("hallucination", x, ctx, seed=s)[0, 0, 0, 0]) for s in range(60)} == {1, 3, 4}


def test_hallucination_errors_are_clear():
    x = grey((3, 3, 8, 8))
    with pytest.raises(ValueError, match="needs a HallucinationBank"):
        run("hallucination", x, rgb_ctx())
    bank = HallucinationBank(source="earlier")
    bank.begin_episode(0)
    with pytest.raises(EmptyBank, match="warm"):
        run("hallucination", x, rgb_ctx(bank=bank))
    bank.observe(0, _episode_image(0))
    with pytest.raises(EmptyBank, match="other than 0"):
        run("hallucination", x, rgb_ctx(bank=bank))
    with pytest.raises(ValueError, match="shape"):
        bank.observe(0, {"image": grey((3, 3, 9, 9))})


def test_warmup_bank_ignores_evaluation_episodes():
    bank = HallucinationBank(capacity=10)
    bank.begin_episode(0)
    bank.observe(0, _episode_image(0))
    assert bank.size("image") == 0  # source=warmup: only the warm-up set is drawn from


def test_reservoir_is_bounded_and_uniform():
    bank = HallucinationBank(capacity=20, source="earlier", seed=3)
    for ep in range(200):
        bank.observe(ep, _episode_image(ep))
    assert bank.size("image") == 20
    eps = bank.episodes("image")
    assert eps.max() > 100, "late observations replace early ones"
    assert len(set(eps.tolist())) == 20


def test_warmup_is_seeded_and_tagged_negative():
    env = make_task("pendulum-av", {"image_size": 16})
    a = HallucinationBank(capacity=30).warmup(env, episodes=3, seed=4, max_steps=15)
    b = HallucinationBank(capacity=30).warmup(env, episodes=3, seed=4, max_steps=15)
    c = HallucinationBank(capacity=30).warmup(env, episodes=3, seed=5, max_steps=15)
    assert a.size("image") == 30 and a.size("sound") == 30
    assert set(a.episodes("image").tolist()) == {-1, -2, -3}
    ia = [a.sample("image", np.random.default_rng(s)) for s in range(5)]
    ib = [b.sample("image", np.random.default_rng(s)) for s in range(5)]
    ic = [c.sample("image", np.random.default_rng(s)) for s in range(5)]
    assert all(np.array_equal(p, q) for p, q in zip(ia, ib, strict=True))
    assert not all(np.array_equal(p, q) for p, q in zip(ia, ic, strict=True))
    assert ia[0].shape == (3, 3, 16, 16)
    with pytest.raises(ValueError, match="source"):
        HallucinationBank(source="later")


# -- preview ---------------------------------------------------------------------------
class FakeRGBDP(MultiModalEnv):
    """rgb + depth + points + vector, to exercise every preview path."""

    modality_kinds = {"cam": "rgb", "depth": "depth", "cloud": "points", "joints": "vector"}

    def __init__(self):
        self.observation_space = spaces.Dict({
            "cam": spaces.Box(0, 255, (3, 24, 30), np.uint8),
            "depth": spaces.Box(0.0, 5.0, (24, 30), np.float32),
            "cloud": spaces.Box(-2.0, 2.0, (40, 6), np.float32),
            "joints": spaces.Box(-1.0, 1.0, (4,), np.float32),
        })
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def _obs(self):
        obs = {k: self.np_random.uniform(sp.low, sp.high).astype(sp.dtype)
               for k, sp in self.observation_space.spaces.items()}
        bg = np.zeros((24, 30), bool)
        bg[:, :12] = True
        return obs, {"background": {"cam": bg}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs()

    def step(self, action):
        obs, info = self._obs()
        return obs, 0.0, False, False, info


def test_preview_writes_one_grid_for_any_task(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(TASKS._entries, "fake-rgbdp",
                        Entry("fake-rgbdp", FakeRGBDP, "test task", {"suite": "fetch"}))
    out = preview("fake-rgbdp", tmp_path / "sub" / "grid.png", seed=1)
    text = capsys.readouterr().out
    img = cv2.imread(str(out))
    assert out.exists() and img is not None
    assert img.shape[1] > img.shape[0] > 100  # 2 image rows, 8 columns
    for key in ("cloud", "joints"):
        for name in ("gaussian", "salt_pepper", "failure", "hallucination"):
            assert any(line.split()[:2] == [key, name] for line in text.splitlines()), text
    assert "texture" not in [line.split()[1] for line in text.splitlines()[1:-1]]


def test_preview_of_pendulum(tmp_path):
    lines: list[str] = []
    out = preview("pendulum-av", tmp_path / "p.png", echo=lines.append)
    assert cv2.imread(str(out)).shape[2] == 3
    assert "sound" in lines[0] and "mean |change|" in lines[0]
