"""Fetch as Gymnasium-Robotics runs it (issue 20): the same trajectories as the plain env,
a crop that keeps or removes the table as a whole, the cloud's selection by segmentation
id, noise inside the crop box, a bounded ``paper_text`` reward, the mocap target hidden,
and Gymnasium-Robotics usable right after ``import mmbench``.

Small images and few points except where a measurement needs pixels (64x64)."""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from mmbench.cli import app
from mmbench.corruptions import CORRUPTIONS, Context, modality_bounds, params_for
from mmbench.tasks import TASKS, fetch_compat, make_task
from mmbench.tasks.fetch import (
    GOAL,
    OBJECT,
    POINTS_SELECT,
    ROBOT,
    SPECS,
    TABLE,
    TABLE_FACE_MARGIN,
    TABLE_MARGIN,
    TABLE_TOP,
    mocap_geoms,
)
from mmbench.tasks.pointcloud import back_project, valid_rows
from mmbench.wrappers import CorruptionWrapper

NAMES = ["fetch/PickAndPlace-v4", "fetch/Slide-v4"]
TINY = {"image_size": 24, "quality": "fast", "points": 16}


def _task(name: str, **params):
    return TASKS.get(name)(**{**TINY, **params})


# -- dynamics: exactly Gymnasium-Robotics' ---------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_trajectories_equal_the_plain_env(name):
    """Same seed, same random actions, 50 steps: qpos, qvel, mocap and goal equal the plain
    env's with 0 difference (the forward that makes images and state agree runs on a copy;
    on the env's own data it moved PickAndPlace's gripper by up to 6 mm)."""
    env = _task(name)
    plain = gym.make(SPECS[env.spec_.env_id].env_id).unwrapped
    env.reset(seed=7)
    plain.reset(seed=7)
    rng = np.random.default_rng(11)
    for _ in range(50):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        env.step(a)
        plain.step(a)
        d, p = env._env.data, plain.data
        np.testing.assert_array_equal(d.qpos, p.qpos)
        np.testing.assert_array_equal(d.qvel, p.qvel)
        np.testing.assert_array_equal(d.mocap_pos, p.mocap_pos)
        np.testing.assert_array_equal(d.mocap_quat, p.mocap_quat)
        np.testing.assert_array_equal(env._env.goal, plain.goal)
    env.close()
    plain.close()


def test_state_describes_the_rendered_instant():
    """info["state"] is read from the forwarded copy: the gripper site there is where the
    kinematics of the current qpos put it (not one substep behind)."""
    env = _task("fetch/PickAndPlace-v4")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0, 0.0], np.float32))
    check = mujoco.MjData(env._env.model)
    mujoco.mj_copyData(check, env._env.model, env._env.data)
    mujoco.mj_forward(env._env.model, check)
    grip = mujoco.mj_name2id(env._env.model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
    np.testing.assert_array_equal(info["state"][:3], check.site_xpos[grip].astype(np.float32))
    env.close()


# -- the crop: the table as a whole ---------------------------------------------------------
def _table_top(env) -> tuple[np.ndarray, np.ndarray]:
    """(visible table-top pixels inside the crop's xy, their back-projected xyz)."""
    origin, rays = env._renderer.camera_rays()
    _, depth, _ = env._renderer.render(env._view, False)
    labels, _ = env._renderer.labels()
    xyz = back_project(depth, origin, rays)
    box = env.crop
    inxy = np.all((xyz[..., :2] >= box[0, :2]) & (xyz[..., :2] <= box[1, :2]), axis=-1)
    top = (labels == TABLE) & inxy & (np.abs(xyz[..., 2] - TABLE_TOP) < 1e-4)
    return top, xyz


@pytest.mark.parametrize("name", NAMES)
def test_the_table_is_kept_or_removed_as_a_whole(name):
    """``workspace`` keeps every visible table-top pixel (the floor is TABLE_MARGIN below
    the top, not on it: there 60% survived, in stripes); ``objects`` keeps none."""
    assert SPECS[TASKS.get(name).spec_.env_id].crop[0][2] == TABLE_TOP - TABLE_MARGIN
    for select, want in (("workspace", 1.0), ("objects", 0.0)):
        env = _task(name, image_size=64, points=64 * 64, points_select=select)
        for seed in (0, 1):
            env.reset(seed=seed)
            top, xyz = _table_top(env)
            assert top.sum() > 200, (name, top.sum())
            assert np.abs(xyz[top][:, 2] - TABLE_TOP).max() < 1e-5  # the rounding scatter
            kept = np.zeros(top.size, bool)
            pix = env._last_pixels
            kept[pix[pix >= 0]] = True  # every valid pixel is in the cloud (points = H * W)
            assert kept[top.reshape(-1)].mean() == want, (name, select, seed)
        env.close()


def _table_box(env) -> tuple[np.ndarray, np.ndarray]:
    """The table0 box's (centre, half sizes) in the world, from the model."""
    model = env._env.model
    g = next(i for i in range(model.ngeom)
             if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY,
                                  int(model.geom_bodyid[i])) == "table0")
    return env._env.data.geom_xpos[g].copy(), model.geom_size[g].copy()


@pytest.mark.parametrize("name", NAMES)
def test_every_crop_face_is_a_margin_inside_the_table_top(name):
    """No side face of the crop box lies on (or within TABLE_FACE_MARGIN of) a table face:
    on PickAndPlace the box's x and y faces were the table's own, Slide's cleared them by
    0.18 and 0.58 mm."""
    env = _task(name)
    env.reset(seed=0)
    centre, half = _table_box(env)
    lo, hi = centre[:2] - half[:2], centre[:2] + half[:2]
    box = env.crop
    assert np.all(box[0, :2] - lo >= TABLE_FACE_MARGIN - 1e-12), (box, lo)
    assert np.all(hi - box[1, :2] >= TABLE_FACE_MARGIN - 1e-12), (box, hi)
    env.close()


def side_face_pixels(env) -> dict[str, tuple[int, int]]:
    """Per table side face (``x-``, ``x+``, ``y-``, ``y+``) of the env's current frame: its
    visible pixels within the crop box's height, and how many of them the cloud kept (the
    env built with ``points`` = H x W, so every valid pixel is in it). ``bench/worlds.py``
    prints these too."""
    centre, half = _table_box(env)
    origin, rays = env._renderer.camera_rays()
    _, depth, _ = env._renderer.render(env._view, False)
    labels, _ = env._renderer.labels()
    xyz = back_project(depth, origin, rays).reshape(-1, 3)
    kept = np.zeros(len(xyz), bool)
    pix = env._last_pixels
    kept[pix[pix >= 0]] = True
    side = (labels.reshape(-1) == TABLE) & (xyz[:, 2] >= env.crop[0, 2]) \
        & (xyz[:, 2] < TABLE_TOP - 1e-4)
    out = {}
    for axis, name in ((0, "x"), (1, "y")):
        for sign, face in (("-", centre[axis] - half[axis]), ("+", centre[axis] + half[axis])):
            on = side & (np.abs(xyz[:, axis] - face) < 1e-4)
            out[name + sign] = (int(on.sum()), int(kept[on].sum()))
    return out


@pytest.mark.parametrize("name", NAMES)
def test_the_table_s_side_faces_are_kept_at_0_or_100_percent(name):
    """Every visible pixel of each table side face (within the box's height) is in the cloud
    in none of the frames or in all of them, under both selections: a face on a crop plane
    kept a random 43-52% of them (issue 38). The faces are outside the box, so 0%."""
    seen = 0
    for select in POINTS_SELECT:
        env = _task(name, image_size=64, points=64 * 64, points_select=select)
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            for face, (visible, kept) in side_face_pixels(env).items():
                seen += visible
                assert kept == 0, (name, select, seed, face, kept, visible)
        env.close()
    assert seen > 20, (name, seen)  # the faces are in view: the test is not vacuous


# -- the cloud's selection ------------------------------------------------------------------
def test_labels_agree_with_mujocos_own_segmentation():
    """The class map comes from MuJoCo's segmentation ids: pixel for pixel what a separate
    ``mujoco.Renderer`` segmentation pass of the same camera gives."""
    env = _task("fetch/PickAndPlace-v4", image_size=48)
    env.reset(seed=3)
    env.step(np.zeros(4, np.float32))
    labels = env._last_labels
    model = env._env.model
    r = mujoco.Renderer(model, 48, 48)
    r.update_scene(env._view, camera=env._renderer.cam)
    r.enable_segmentation_rendering()
    seg = r.render()
    r.close()
    geom_cls, site_cls = env._renderer._geom_class, env._renderer._site_class
    want = np.zeros(labels.shape, np.int8)
    g = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
    s = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_SITE)
    want[g] = geom_cls[seg[..., 0][g]]
    want[s] = site_cls[seg[..., 0][s]]
    np.testing.assert_array_equal(labels, want)
    assert {TABLE, OBJECT, ROBOT} <= set(np.unique(labels).tolist())
    env.close()


def test_paper_preset_reads_ids_with_the_depth():
    """Preset ``paper``: the single-sampled depth pass drawn in segmentation mode gives the
    same RGB, ids and depth as a depth pass plus an id pass, except on the sky (the far
    plane instead of the skybox: beyond every depth range and crop)."""
    env = _task("fetch/PickAndPlace-v4", image_size=48, quality="paper")
    env.reset(seed=2)
    r = env._renderer
    assert r.exact_depth_pass
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        r.want_ids = True
        rgb1, d1, _ = r.render(env._view, False)
        lab1, bg1 = r.labels()
        r.want_ids = False
        rgb2, d2, _ = r.render(env._view, False)
        lab2, bg2 = r.labels()
        np.testing.assert_array_equal(rgb1, rgb2)
        np.testing.assert_array_equal(lab1, lab2)
        np.testing.assert_array_equal(bg1, bg2)
        sky = lab1 == 0
        np.testing.assert_array_equal(d1[~sky], d2[~sky])
        assert d1[sky].min() > env.depth_range[1] and d2[sky].min() > env.depth_range[1]
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_objects_cloud_is_object_goal_and_robot(name):
    """The default (the authors' selection): every real point is on the object, the goal
    marker or the robot, the object is seen, the rest is padding."""
    env = _task(name, image_size=64, points=512)
    assert env.points_select == "objects" == POINTS_SELECT[0]
    assert env.task_params["points_select"] == "objects"
    seen_goal = False
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        pix = env._last_pixels
        ok = pix >= 0
        classes = env._last_labels.reshape(-1)[pix[ok]]
        assert set(np.unique(classes).tolist()) <= {OBJECT, GOAL, ROBOT}
        assert (classes == OBJECT).any(), seed  # the puck: 1-5 pixels at 64x64
        seen_goal |= bool((classes == GOAL).any())
        pts = obs["points"]
        assert np.array_equal(valid_rows(pts), ok) and not pts[~ok].any()
    assert seen_goal
    env.close()


def test_points_select_is_a_declared_parameter():
    with pytest.raises(ValueError, match="points_select 'table'; valid choices: objects, "
                                         "workspace"):
        _task("fetch/Slide-v4", points_select="table")
    res = CliRunner().invoke(app, ["train", "--task", "fetch/Slide-v4", "--model", "concat",
                                   "--set", 'task.params.points_select="table"',
                                   "--steps", "10", "--out", "/nonexistent-dir-mmbench"])
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.output.splitlines() if "error" in ln]
    assert len(err) == 1 and "'table'" in err[0] and "objects, workspace" in err[0], res.output


# -- noise inside the crop box --------------------------------------------------------------
def _phi(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.vectorize(math.erf)(x / math.sqrt(2.0)))


def test_gaussian_clips_to_the_crop_box_per_side():
    """sigma 0.03 on Slide's workspace cloud (the table top 1 cm above the floor): each
    axis and side clips the fraction the normal distribution says, no coordinate leaves
    the box, padding stays zero and masked."""
    env = make_task("fetch/Slide-v4", {"image_size": 48, "quality": "fast", "points": 2000,
                                       "points_select": "workspace"})
    obs, _ = env.reset(seed=0)
    lo, hi = modality_bounds(env, "points")
    box = env.unwrapped.crop
    np.testing.assert_array_equal(lo[:3], box[0].astype(np.float32))
    np.testing.assert_array_equal(hi[:3], box[1].astype(np.float32))
    x = obs["points"]
    ok = valid_rows(x[-1])
    assert 100 < ok.sum() < 2000  # real points and padding
    params = params_for("fetch", "gaussian")
    sigma = params["sigma_points"]
    ctx = Context(kind="points", low=lo, high=hi)
    y = CORRUPTIONS.get("gaussian")(x, params, np.random.default_rng(0), ctx)
    assert not y[:, ~ok].any()  # padding rows stay all zero
    c, n = x[:, ok, :3].reshape(-1, 3).astype(np.float64), y[:, ok, :3].reshape(-1, 3)
    assert np.all((n >= lo[:3]) & (n <= hi[:3]))
    for axis in range(3):
        for side, bound in (("low", lo[axis]), ("high", hi[axis])):
            at = np.mean(n[:, axis] == bound)
            z = (bound - c[:, axis]) / sigma
            p = _phi(z) if side == "low" else 1.0 - _phi(z)
            se = math.sqrt(max(p.mean() * (1 - p.mean()), 1e-4) / len(p))
            assert abs(at - p.mean()) < 5 * se + 1e-3, (axis, side, at, p.mean())
    assert np.mean(n[:, 2] == lo[2]) > 0.3  # table points: ~37% clip at the floor
    env.close()


def test_salt_pepper_extremes_are_the_crop_box_faces():
    env = make_task("fetch/PickAndPlace-v4", {"image_size": 48, "quality": "fast",
                                              "points": 600})
    w = CorruptionWrapper(env, "salt_pepper", 1.0, 1, params=params_for("fetch", "salt_pepper"),
                          seed=0, modality="points")
    w.reset(seed=1)
    box = env.unwrapped.crop
    for _ in range(3):
        obs, *_ = w.step(np.zeros(4, np.float32))
        assert obs is not None
    clean = env.unwrapped._last_obs["points"]  # the newest clean frame
    y = obs["points"][-1]
    ok = valid_rows(clean)
    assert ok.sum() > 30 and not ok.all()
    assert not y[~ok].any()  # padding stays padding
    changed = y[ok] != clean[ok]
    assert 0.5 < changed.mean() < 0.95  # ratio 0.8, some hits land on the same value
    xyz = y[ok, :3]
    hit = changed[:, :3]
    faces = np.isclose(xyz, box[0], atol=1e-6) | np.isclose(xyz, box[1], atol=1e-6)
    assert faces[hit].all()  # the extremes are the crop box, never the world origin
    assert np.all((xyz >= box[0] - 1e-6) & (xyz <= box[1] + 1e-6))
    w.close()


# -- the paper_text reward at small d0 ------------------------------------------------------
def test_paper_text_reward_at_d0_0_007():
    """PickAndPlace seed 84 draws d0 = 0.0071 m (the smallest of 1000 resets): the object-
    goal term divides by d0_floor (5 cm) instead, so a random episode stays bounded (it
    reached -10.4 per step and -515 per episode dividing by d0)."""
    env = _task("fetch/PickAndPlace-v4", reward="paper_text")
    assert env.d0_floor == 0.05 and env.task_params["d0_floor"] == 0.05
    _, info = env.reset(seed=84)
    assert env._d0 == pytest.approx(0.0071, abs=2e-4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        _, r, *_, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        s = info["state"].astype(np.float64)
        grip, obj, goal = s[:3], s[3:6], s[25:28]
        want = -np.linalg.norm(obj - grip) - 10 * np.linalg.norm(goal - obj) / 0.05
        assert r == pytest.approx(want, abs=1e-5)
        assert r > -4.0
    env.close()
    with pytest.raises(ValueError, match="d0_floor 0.0: must be > 0"):
        _task("fetch/PickAndPlace-v4", reward="paper_text", d0_floor=0.0)


# -- one scene for all modalities; Gymnasium-Robotics after import mmbench -----------------
@pytest.mark.parametrize("name", NAMES)
def test_mocap_target_is_hidden(name):
    """Alpha 0: MuJoCo leaves the mocap boxes out of the scene, so RGB shows what depth and
    points see (transparent geoms write no depth)."""
    env = _task(name)
    env.reset(seed=0)
    env.step(np.ones(4, np.float32))
    model = env._env.model
    ids = set(mocap_geoms(model).tolist())
    assert len(ids) == 4 and np.all(model.geom_rgba[list(ids), 3] == 0)
    scene = env._renderer.scene
    drawn = {int(scene.geoms[i].objid) for i in range(scene.ngeom)
             if scene.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM}
    assert not ids & drawn
    env.close()


def test_import_mmbench_makes_gymnasium_robotics_usable():
    """A fresh interpreter: after ``import mmbench`` alone, ``gym.make("FetchSlide-v4")``
    constructs and steps (registered and patched), and the helpers are mmbench's."""
    code = ("import mmbench, gymnasium as gym\n"
            "from gymnasium_robotics.utils import mujoco_utils\n"
            "from mmbench.tasks import fetch_compat\n"
            "env = gym.make('FetchSlide-v4'); env.reset(seed=0)\n"
            "env.step(env.action_space.sample())\n"
            "assert mujoco_utils.set_joint_qpos is fetch_compat.set_joint_qpos\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.stdout.strip() == "ok", res.stderr[-2000:]
    assert fetch_compat.needs_patch()  # the trap is real on this mujoco
