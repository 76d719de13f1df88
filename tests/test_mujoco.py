"""The MuJoCo RGB + depth tasks: Gymnasium API, one-pass rendering, metric depth, masks.

Fast preset and small images throughout so the file runs in well under a minute on 2 CPUs.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import threading
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mmbench import render
from mmbench.render import RGBDRenderer, apply_quality, depth_to_uint8
from mmbench.tasks import TASKS, make_task, task_suite
from mmbench.tasks.mujoco import SPECS, TASK_CLASSES

NAMES = [f"mujoco/{env_id}" for env_id in SPECS]
FAST = {"image_size": 32, "quality": "fast", "max_steps": 40}


def _task(name: str, **params):
    return TASKS.get(name)(**{**FAST, **params})


@pytest.fixture(scope="module")
def hopper():
    env = _task("mujoco/Hopper-v5", image_size=48)
    yield env
    env.close()


def _rollout(env, seed: int, steps: int, actions_seed: int = 0):
    rng = np.random.default_rng(actions_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info, 0.0)]
    for _ in range(steps):
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, info, reward))
        if terminated or truncated:
            break
    return out


# -- registration and the Gymnasium API --------------------------------------------------
def test_registered_with_suite():
    assert set(NAMES) <= set(TASKS.names())
    for name in NAMES:
        assert task_suite(name) == "mujoco"


@pytest.mark.parametrize("name", NAMES)
def test_check_env(name):
    env = _task(name)
    check_env(env)
    assert env.state_dim == type(env).state_dim == env._env.observation_space.shape[0]
    _, info = env.reset(seed=0)
    assert info["state"].dtype == np.float32 and info["state"].shape == (env.state_dim,)
    assert info["background"]["rgb"].shape == (32, 32)
    for key in ("image_size", "quality", "depth_range", "max_steps"):
        assert key in env.task_params
    env.close()
    stacked = make_task(name, FAST)
    check_env(stacked)
    stacked.close()


def test_spaces_and_params():
    env = _task("mujoco/InvertedPendulum-v5", depth_range=[0.5, 2.5], segmentation=False)
    assert env.observation_space["rgb"].shape == (3, 32, 32)
    assert env.observation_space["depth"].shape == (1, 32, 32)
    assert env.modality_kinds == {"rgb": "rgb", "depth": "depth"}
    assert env.task_params["depth_range"] == [0.5, 2.5]
    obs, info = env.reset(seed=0)
    assert "background" not in info  # segmentation off: no second render
    assert obs["rgb"].dtype == np.uint8 and obs["depth"].dtype == np.uint8
    env.close()
    with pytest.raises(ValueError, match="quality"):
        _task("mujoco/InvertedPendulum-v5", quality="ultra")
    with pytest.raises(ValueError, match="depth_range"):
        _task("mujoco/InvertedPendulum-v5", depth_range=[2.0, 1.0])


def test_max_steps_truncates():
    env = _task("mujoco/InvertedPendulum-v5", max_steps=5)
    env.reset(seed=0)
    for t in range(5):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        assert not terminated
        assert truncated == (t == 4)
    env.close()


# -- determinism and dynamics ----------------------------------------------------------
@pytest.mark.parametrize("name", ["mujoco/Hopper-v5", "mujoco/InvertedPendulum-v5"])
def test_same_seed_same_observations(name):
    a, b = _task(name), _task(name)
    ra, rb = _rollout(a, 7, 10), _rollout(b, 7, 10)
    assert len(ra) == len(rb)
    for (oa, ia, wa), (ob, ib, wb) in zip(ra, rb, strict=True):
        for key in ("rgb", "depth"):
            np.testing.assert_array_equal(oa[key], ob[key])
        np.testing.assert_array_equal(ia["state"], ib["state"])
        np.testing.assert_array_equal(ia["background"]["rgb"], ib["background"]["rgb"])
        assert wa == wb
    other = _rollout(a, 8, 0)[0][1]["state"]
    assert not np.array_equal(other, ra[0][1]["state"])
    a.close()
    b.close()


ALL_TASKS = ["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5",
             "InvertedPendulum-v5"]


@pytest.mark.parametrize("env_id", ALL_TASKS)
def test_dynamics_rewards_and_info_are_gymnasium_s(env_id):
    """100 random float32 steps from each of 3 seeds beside the plain env (a termination
    resets both with the same new seed): state, reward, termination and every ``info``
    number with 0 difference. Ant's and Humanoid's rewards read body poses that a render
    on the env's own MjData would refresh (issue 38)."""
    ours = _task(f"mujoco/{env_id}", image_size=16)
    plain = gym.make(env_id).unwrapped
    for seed in (0, 1, 2):
        rng = np.random.default_rng(seed)
        _, info = ours.reset(seed=seed)
        state, _ = plain.reset(seed=seed)
        np.testing.assert_array_equal(info["state"], state.astype(np.float32))
        resets = 0
        for _ in range(100):
            a = rng.uniform(plain.action_space.low, plain.action_space.high).astype(np.float32)
            _, r1, t1, _, info = ours.step(a)
            state, r2, t2, _, plain_info = plain.step(a)
            np.testing.assert_array_equal(info["state"], state.astype(np.float32))
            assert r1 == r2 and t1 == t2
            for key, value in plain_info.items():
                np.testing.assert_array_equal(np.asarray(info[key]), np.asarray(value),
                                              err_msg=f"{env_id} info[{key!r}]")
            if t1:
                resets += 1
                _, info = ours.reset(seed=1000 * seed + resets)
                plain.reset(seed=1000 * seed + resets)
    ours.close()
    plain.close()


# -- what the images show ----------------------------------------------------------------
def _hide_robot(env) -> None:
    """Move every non-plane geom to group 5, which the renderer's options do not draw."""
    model = env._env.model
    robot = model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
    model.geom_group[robot] = 5
    env._renderer.opt.geomgroup[5] = 0


def test_rgb_depth_and_mask_agree_on_the_body():
    env = _task("mujoco/Hopper-v5", image_size=48)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    data = env._env.data
    rgb, depth, background = env._renderer.render(data, segmentation=True)
    _hide_robot(env)
    rgb0, depth0, _ = env._renderer.render(data, segmentation=False)
    body_depth = np.abs(depth - depth0) > 1e-4  # nearer than what is behind the body
    body_rgb = np.any(rgb != rgb0, axis=-1)
    body_seg = ~background
    assert 20 < body_seg.sum() < 0.5 * body_seg.size
    assert np.array_equal(body_depth, body_seg)
    assert np.mean(body_rgb == body_seg) > 0.995
    assert np.all(depth[body_seg] < depth0[body_seg])
    env.close()


def test_background_mask_is_floor_and_sky(hopper):
    obs, info = hopper.reset(seed=1)
    bg = info["background"]["rgb"]
    h, w = bg.shape
    assert bg[0].all() and bg[-1].all()  # sky above, floor below the tracked body
    assert not bg[h // 2 - 4:h // 2 + 4, w // 2 - 4:w // 2 + 4].all()  # the torso is centred
    assert 0.8 < bg.mean() < 0.995
    # InvertedPendulum has no floor: background is exactly where nothing is hit (far plane)
    env = _task("mujoco/InvertedPendulum-v5")
    env.reset(seed=0)
    _, depth, background = env._renderer.render(env._env.data, segmentation=True)
    assert np.array_equal(background, depth > 0.99 * env._renderer.zfar)
    assert 0 < (~background).sum()
    env.close()


def test_body_inside_depth_range(hopper):
    obs, info = hopper.reset(seed=2)
    body = ~info["background"]["rgb"]
    d = obs["depth"][0][body]
    assert d.min() > 0 and d.max() < 255  # not clipped: the range keeps the body in view
    assert (obs["depth"][0][0] == 255).all()  # sky clipped to the far end


@pytest.mark.parametrize("name", ["mujoco/Hopper-v5", "mujoco/InvertedPendulum-v5"])
def test_camera_is_gymnasium_s(name):
    """Same pixels as Gymnasium's renderer with the task's camera (``track`` / its default)."""
    env = _task(name, image_size=40)
    env.reset(seed=0)
    spec = type(env).spec_
    kwargs = {"camera_name": spec.camera} if spec.camera else {}
    ref = gym.make(spec.env_id, render_mode="rgb_array", width=40, height=40, **kwargs).unwrapped
    apply_quality(ref.model, "fast")
    ref.reset(seed=0)
    ref.set_state(ref.init_qpos, ref.init_qvel)  # Gymnasium aims its free camera at rest
    ref.render()
    for _ in range(6):
        obs, *_ = env.step(env.action_space.sample())
    ref.set_state(env._env.data.qpos.copy(), env._env.data.qvel.copy())
    # Gymnasium's viewer makes its GL context current once, when it is made; the task's
    # steps made the thread's own context current since
    ref.mujoco_renderer._get_viewer("rgb_array").make_context_current()
    img = ref.render()
    assert np.abs(img.astype(int) - obs["rgb"].transpose(1, 2, 0)).max() <= 2
    env.close()
    ref.close()


def test_quality_presets():
    fast = _task("mujoco/Hopper-v5", image_size=24)
    paper = _task("mujoco/Hopper-v5", image_size=24, quality="paper")
    m = fast._env.model
    assert not m.light_castshadow.any() and not m.mat_reflectance.any()
    assert m.vis.quality.offsamples == 0
    assert m.geom_size[0, 2] == 1.0 and paper._env.model.geom_size[0, 2] == 0.125  # floor grid
    assert paper._env.model.light_castshadow.any() and paper._env.model.vis.quality.offsamples
    of, inf = fast.reset(seed=0)
    op, inp = paper.reset(seed=0)
    assert not np.array_equal(of["rgb"], op["rgb"])  # shadows, reflections, MSAA
    # same geometry; MSAA reads depth at one sub-sample, shifted from the pixel centre
    assert np.mean(inf["background"]["rgb"] == inp["background"]["rgb"]) > 0.97
    np.testing.assert_array_equal(of["depth"][0, 0], op["depth"][0, 0])  # the sky
    assert paper.task_params["quality"] == "paper"
    fast.close()
    paper.close()


# -- the renderer on a scene of known geometry ---------------------------------------------
SCENE = """
<mujoco>
  <worldbody>
    <light pos="0 0 10" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="20 20 0.1" rgba=".7 .7 .7 1"/>
    <body name="box" pos="-1 0 0">
      <joint name="lift" type="slide" axis="0 0 1"/>
      <geom type="box" size="0.4 0.4 0.5" rgba="1 0 0 1"/>
    </body>
    <geom name="pillar" type="box" pos="1 0 1.5" size="0.4 0.4 1.5" rgba="0 1 0 1"/>
    <camera name="down" pos="0 0 5" fovy="60"/>
  </worldbody>
</mujoco>
"""


def _column(x: float, depth: float, size: int = 64, fovy: float = 60.0) -> int:
    """The image column that sees world x at ``depth`` from the downward camera at x = 0."""
    half = depth * np.tan(np.radians(fovy / 2))
    return int(round((size - 1) / 2 + x / half * size / 2))


def test_depth_is_metric_along_the_optical_axis():
    model = mujoco.MjModel.from_xml_string(SCENE)
    apply_quality(model, "fast")
    data = mujoco.MjData(model)
    r = RGBDRenderer(model, 64, 64, "down")
    found = []
    for z in (0.5, 1.0, 1.5, 2.0, 2.5):
        data.qpos[0] = z
        mujoco.mj_forward(model, data)
        rgb, depth, background = r.render(data, segmentation=True)
        # the floor is perpendicular to the axis: one depth everywhere, also in the corners
        floor = background
        assert floor[0, 0] and floor[-1, -1]
        np.testing.assert_allclose(depth[floor], 5.0, rtol=2e-3)
        cp, cb = _column(1.0, 2.0), _column(-1.0, 5.0 - (z + 0.5))
        np.testing.assert_allclose(depth[32, cp], 5.0 - 3.0, rtol=2e-3)  # pillar top, z = 3
        np.testing.assert_allclose(depth[32, cb], 5.0 - (z + 0.5), rtol=2e-3)  # the box top
        assert not background[32, cb] and not background[32, cp]
        assert rgb[32, cb].argmax() == 0 and rgb[32, cp].argmax() == 1  # same pixels in rgb
        found.append(depth_to_uint8(depth, 1.0, 6.0)[32, cb])
    assert np.all(np.diff(np.array(found, int)) < 0)  # nearer box: smaller grey level
    r.close()
    with pytest.raises(RuntimeError, match="after close"):
        r.render(data)


def test_depth_to_uint8_clips():
    d = np.array([0.5, 1.0, 2.0, 3.0, 100.0], np.float32)
    np.testing.assert_array_equal(depth_to_uint8(d, 1.0, 3.0), [0, 0, 128, 255, 255])


# -- frame stack and corruption hooks ------------------------------------------------------
def test_frame_stack():
    env = make_task("mujoco/InvertedPendulum-v5", FAST)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (3, 3, 32, 32) and obs["depth"].shape == (3, 1, 32, 32)
    assert info["background"]["rgb"].shape == (3, 32, 32)
    assert all(np.array_equal(obs["rgb"][0], obs["rgb"][k]) for k in (1, 2))
    prev = obs
    for _ in range(3):
        obs, _, _, _, info = env.step(np.full(1, 2.0, np.float32))
        for key in ("rgb", "depth"):
            np.testing.assert_array_equal(obs[key][:-1], prev[key][1:])
            np.testing.assert_array_equal(obs[key][-1], env.unwrapped._last_obs[key])
        prev = obs
    assert not np.array_equal(obs["rgb"][0], obs["rgb"][-1])  # the cart moved
    env.close()


def test_texture_changes_only_background():
    from mmbench.corruptions import CORRUPTIONS, Context, params_for

    env = make_task("mujoco/Hopper-v5", FAST)
    obs, info = env.reset(seed=0)
    x, bg = obs["rgb"], info["background"]["rgb"]
    ctx = Context(kind="rgb", background=bg, key="rgb")
    out = CORRUPTIONS.get("texture")(x, params_for("mujoco", "texture"), np.random.default_rng(0),
                                     ctx)
    fg = np.broadcast_to(~bg[:, None], x.shape)
    np.testing.assert_array_equal(out[fg], x[fg])
    assert np.any(out[~fg] != x[~fg])
    env.close()


# -- backend selection ---------------------------------------------------------------------
def test_backend_selected():
    assert render.select_backend() in ("egl", "osmesa", "glfw", "glx")


def test_missing_backend_names_the_packages(monkeypatch):
    monkeypatch.setattr(render, "_backend", None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(render, "_probe", lambda backend: "libEGL.so.1: not found")
    with pytest.raises(render.BackendUnavailable) as err:
        render.select_backend()
    msg = str(err.value)
    assert "libegl1" in msg and "libgl1-mesa-dri" in msg and "libosmesa6" in msg


_STEPS = """
import hashlib, os, sys
import numpy as np
from mmbench.tasks import make_task
env = make_task("mujoco/Hopper-v5", {"image_size": 32, "quality": sys.argv[1], "max_steps": 40})
rng, h = np.random.default_rng(0), hashlib.sha256()
env.reset(seed=0)
for _ in range(8):
    obs = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))[0]
    for k in sorted(obs):
        h.update(obs[k].tobytes())
print(len(os.listdir("/proc/self/task")), "LP_NUM_THREADS" in os.environ, h.hexdigest())
"""


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_a_light_frame_is_rasterized_on_the_calling_thread_with_the_same_pixels():
    """``fast`` frames: no llvmpipe rasterizer threads unless asked, the variable not left
    for children, the pixels those of Mesa's threads; ``paper`` frames keep the threads."""
    if render.select_backend() not in ("egl", "osmesa"):
        pytest.skip("llvmpipe only: a GPU driver renders these")

    def run(quality: str, **env: str) -> tuple[int, str, str]:
        base = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        out = subprocess.run([sys.executable, "-c", _STEPS, quality], env={**base, **env},
                             capture_output=True, text=True, check=True).stdout.split()
        return int(out[0]), out[1], out[2]

    light, leaked, pixels = run("fast")
    threaded, _, threaded_pixels = run("fast", LP_NUM_THREADS="2")
    paper, _, _ = run("paper")
    assert leaked == "False"
    assert light < threaded and light < paper
    assert pixels == threaded_pixels


def _rollout_digests(cells: list[tuple[str, str]], steps: int = 6) -> tuple[list[str], list]:
    """Each env's digest of ``steps`` seeded steps (observations and masks), the envs
    stepped in turn; and their renderers."""
    envs = [_task(name, quality=quality) for name, quality in cells]
    digests = [hashlib.sha256() for _ in envs]
    rngs = [np.random.default_rng(0) for _ in envs]  # each env's own rollout, wherever it is
    for env in envs:
        env.unwrapped.set_background(True)
        env.reset(seed=0)
    for _ in range(steps):
        for env, h, rng in zip(envs, digests, rngs, strict=True):
            obs, _, _, _, info = env.step(
                rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32))
            for k in sorted(obs):
                h.update(obs[k].tobytes())
            for k in sorted(info["background"]):
                h.update(info["background"][k].tobytes())
    renderers = [env.unwrapped._renderer for env in envs]
    for env in envs:
        env.close()
    return [h.hexdigest() for h in digests], renderers


def test_renderers_of_a_thread_share_one_gl_context_and_keep_their_pixels():
    """The thread's GL context is shared (``render.shared_context``): what one renderer
    draws must not depend on what the others in it draw (another model, MSAA and shadows,
    one closed and made again), nor may another thread's renderer share it."""
    (alone,), _ = _rollout_digests([("mujoco/Hopper-v5", "fast")])
    mixed, renderers = _rollout_digests([("mujoco/Walker2d-v5", "paper"),
                                         ("mujoco/Hopper-v5", "fast"),
                                         ("mujoco/Ant-v5", "fast")])
    assert mixed[1] == alone
    assert len({id(r._gl) for r in renderers}) == 1
    again, _ = _rollout_digests([("mujoco/Walker2d-v5", "paper")])
    assert again[0] == mixed[0]
    other: list = []
    worker = threading.Thread(target=lambda: other.extend(
        _rollout_digests([("mujoco/Hopper-v5", "fast")])))
    worker.start()
    worker.join()
    assert other[0] == [alone] and other[1][0]._gl is not renderers[0]._gl


def test_task_classes_named():
    assert {cls.spec_.env_id for cls in TASK_CLASSES.values()} == set(SPECS)
