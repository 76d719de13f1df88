"""The Fetch tasks: construction on the pinned versions, the Gymnasium API, points that land
on the object and agree with the depth image, the published reward, exact depth.

Tiny images and few points throughout (Fetch steps cost ~7-10 ms of physics + render)."""

from __future__ import annotations

from importlib.metadata import version

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mmbench.render import depth_to_uint8
from mmbench.tasks import TASKS, fetch_compat, make_task, task_suite
from mmbench.tasks.fetch import CAMERA, SPECS, STATE_DIM
from mmbench.tasks.pointcloud import back_project, project, valid_rows

NAMES = ["fetch/PickAndPlace-v4", "fetch/Slide-v4"]
TINY = {"image_size": 24, "quality": "fast", "points": 16}


def _task(name: str, **params):
    return TASKS.get(name)(**{**TINY, **params})


# -- versions: Gymnasium-Robotics' Fetch on the project's MuJoCo ---------------------------
def test_both_tasks_construct_on_the_pinned_versions():
    """mujoco 4.0.1 (pinned for the MuJoCo tasks) with gymnasium-robotics 1.4.2, no downgrade:
    the joint-type check fails as shipped and passes once mmbench has patched it."""
    assert mujoco.__version__ == "4.0.1"
    assert version("gymnasium-robotics") == "1.4.2"
    assert fetch_compat.needs_patch()  # the trap is real on this mujoco
    for name in NAMES:
        env = _task(name)
        obs, info = env.reset(seed=0)
        assert info["state"].shape == (STATE_DIM,)
        env.close()
    from gymnasium_robotics.utils import mujoco_utils

    assert mujoco_utils.set_joint_qpos is fetch_compat.set_joint_qpos


def test_registered_with_suite_and_gymnasium():
    for name in NAMES:
        assert task_suite(name) == "fetch"
    env = gym.make("mmbench/fetch-PickAndPlace-v4", **TINY)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"rgb", "depth", "points"}
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_check_env(name):
    env = _task(name)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs["rgb"].shape == (3, 24, 24) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (1, 24, 24) and obs["depth"].dtype == np.uint8
    assert obs["points"].shape == (16, 6) and obs["points"].dtype == np.float32
    assert env.task_params["points"] == 16 and env.task_params["crop"] == [
        list(SPECS[env.spec_.env_id].crop[0]), list(SPECS[env.spec_.env_id].crop[1])]
    assert env.task_params["camera"] == CAMERA
    env.close()


def test_frame_stack_and_episode_length():
    env = make_task("fetch/Slide-v4", {**TINY, "max_steps": 50})
    obs, _ = env.reset(seed=0)
    assert obs["points"].shape == (3, 16, 6) and obs["rgb"].shape == (3, 3, 24, 24)
    n, done = 0, False
    while not done:
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        n += 1
        assert not term
        done = trunc
    assert n == 50  # the env's 50-step episodes
    env.close()


def test_point_sampling_follows_the_episode_seed():
    a, b = _task("fetch/Slide-v4", points=32), _task("fetch/Slide-v4", points=32)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa["points"], ob["points"])
    oc, _ = b.reset(seed=6)
    assert not np.array_equal(oa["points"], oc["points"])
    a.close()
    b.close()


# -- point clouds -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_points_land_on_the_object(name):
    """Fresh resets: the cloud's nearest point to the object's true centre is within 3 cm
    (the block's half-size is 2.5 cm, the puck's radius 2.5 cm)."""
    env = _task(name, image_size=64, points=1024)  # more than the valid pixels: all kept
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        pts = obs["points"][valid_rows(obs["points"])]
        obj = info["state"][3:6]
        assert np.linalg.norm(pts[:, :3] - obj, axis=1).min() < 0.03, seed
        box = env.crop
        assert np.all((pts[:, :3] >= box[0] - 1e-5) & (pts[:, :3] <= box[1] + 1e-5))
    env.close()


def test_depth_and_points_agree():
    """Re-projecting every point with the camera gives back its pixel and, quantised, the
    depth image's value there; the colour is that pixel's RGB."""
    env = _task("fetch/PickAndPlace-v4", image_size=48, points=200, points_select="workspace")
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    origin, rays = env._renderer.camera_rays()
    pts = obs["points"]
    ok = valid_rows(pts)
    assert ok.sum() > 100
    row, col, d = project(pts[ok, :3].astype(np.float64), origin, rays)
    pix = env._last_pixels[ok]
    np.testing.assert_array_equal(row * 48 + col, pix)
    q = depth_to_uint8(d.astype(np.float32), *env.depth_range)
    assert np.abs(q.astype(int) - obs["depth"][0][row, col].astype(int)).max() <= 1
    np.testing.assert_allclose(pts[ok, 3:] * 255, obs["rgb"][:, row, col].T, atol=1e-3)
    env.close()


def test_padding_when_the_crop_holds_few_pixels():
    env = _task("fetch/Slide-v4", points=400)  # 24x24: ~100 pixels inside the workspace
    obs, _ = env.reset(seed=0)
    ok = valid_rows(obs["points"])
    assert 0 < ok.sum() < 400 and not ok[ok.sum():].any()  # real points first, then zeros
    assert not obs["points"][~ok].any()
    env.close()


# -- reward -------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["published", "paper_text"])
def test_reward_is_the_formula_on_a_scripted_episode(kind):
    """Gripper driven towards the object, then pushing it: every step's reward equals the
    formula evaluated on the state the step returns."""
    env = _task("fetch/PickAndPlace-v4", reward=kind, max_steps=50)
    _, info = env.reset(seed=2)
    s = info["state"].astype(np.float64)
    d0 = np.linalg.norm(s[25:28] - s[3:6])
    rewards = []
    for t in range(50):
        grip, obj = s[:3], s[3:6]
        action = np.zeros(4, np.float32)
        action[:3] = np.clip(10 * (obj - grip + [0, 0, 0.02 if t < 20 else -0.01]), -1, 1)
        _, r, term, trunc, info = env.step(action)
        s = info["state"].astype(np.float64)
        grip, obj, goal = s[:3], s[3:6], s[25:28]
        if kind == "published":
            want = (d0 - np.linalg.norm(goal - obj)) - 0.1 * np.linalg.norm(obj - grip)
        else:
            want = -np.linalg.norm(grip - obj) - 10 * np.linalg.norm(obj - goal) / d0
        assert r == pytest.approx(want, abs=1e-5)
        rewards.append(r)
    assert trunc and not term
    assert np.std(rewards) > 1e-3  # the script moved something
    env.close()


def test_unknown_reward_refused():
    with pytest.raises(ValueError, match="published, paper_text"):
        _task("fetch/Slide-v4", reward="sparse")


# -- exact depth, both presets ---------------------------------------------------------------
def _floor_depth_error(env, renderer, data, plane_z: float) -> np.ndarray:
    """Grey-level error of the rendered depth against the analytic depth of the floor
    plane at ``plane_z``, on the pixels the segmentation calls a plane."""
    rgb, depth, background = renderer.render(data, segmentation=True)
    origin, rays = renderer.camera_rays()
    analytic = (plane_z - origin[2]) / rays[..., 2]
    floor = background & (analytic > 0) & (depth < 0.5 * renderer.zfar)
    assert floor.sum() > 20
    pts = back_project(depth, origin, rays)
    assert np.abs(pts[floor][:, 2] - plane_z).max() < 0.02
    q = depth_to_uint8(depth, *env.depth_range).astype(int)
    qa = depth_to_uint8(analytic.astype(np.float32), *env.depth_range).astype(int)
    return np.abs(q - qa)[floor]


@pytest.mark.parametrize("quality", ["paper", "fast"])
def test_depth_is_exact_in_both_presets(quality):
    """Depth within one quantisation step of the analytic floor depth on every floor pixel,
    also under the paper preset's MSAA (it read one sub-sample before: off by cm)."""
    hopper = TASKS.get("mujoco/Hopper-v5")(image_size=48, quality=quality, max_steps=20)
    hopper.reset(seed=0)
    for _ in range(5):
        hopper.step(hopper.action_space.sample())
    assert hopper._renderer.exact_depth_pass == (quality == "paper")
    err = _floor_depth_error(hopper, hopper._renderer, hopper._env.data, 0.0)
    assert err.max() <= 1
    hopper.close()
    fetch = _task("fetch/PickAndPlace-v4", image_size=48, quality=quality)
    fetch.reset(seed=0)
    err = _floor_depth_error(fetch, fetch._renderer, fetch._env.data, 0.0)
    assert err.max() <= 1
    fetch.close()


def test_paper_preset_keeps_its_rgb():
    """The exact-depth pass changes depth only: the paper RGB is still the MSAA image."""
    paper = _task("fetch/Slide-v4", image_size=32, quality="paper")
    fast = _task("fetch/Slide-v4", image_size=32, quality="fast")
    op, _ = paper.reset(seed=0)
    of, _ = fast.reset(seed=0)
    assert not np.array_equal(op["rgb"], of["rgb"])  # anti-aliased edges
    assert np.abs(op["depth"].astype(int) - of["depth"].astype(int)).max() <= 1
    np.testing.assert_allclose(op["points"][:, :3], of["points"][:, :3], atol=2e-3)
    paper.close()
    fast.close()
