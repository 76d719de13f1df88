"""Fetch fidelity numbers (issue 20), against whichever mmbench is first on sys.path, so the
same script measured the code before the fix (a git worktree on PYTHONPATH) and after it.

Class labels come from an independent ``mujoco.Renderer`` segmentation pass of the same
camera. Prints one JSON document: table pixels kept by the crop, the cloud's make-up per
``points_select`` option, the largest state gap to the plain Gymnasium-Robotics env over 50
random steps, point noise leaving the crop box, ``paper_text`` at the smallest d0 of 1000
resets, mocap pixels in RGB, and ``gym.make`` after ``import mmbench``.

    .venv/bin/python bench/fetch_fidelity.py [objects workspace]
"""
from __future__ import annotations

import json
import sys
import time

import mujoco
import numpy as np

import mmbench  # noqa: F401
from mmbench.tasks import TASKS, make_task
from mmbench.tasks import fetch as F
from mmbench.tasks.pointcloud import back_project, valid_rows

NAMES = ["fetch/PickAndPlace-v4", "fetch/Slide-v4"]
CLASSES = ["none", "table", "object", "goal", "robot", "mocap", "floor", "other"]
out: dict = {"mmbench": mmbench.__file__}


def labels_lut(model):
    def cls(objtype, objid):
        if objtype == int(mujoco.mjtObj.mjOBJ_SITE):
            n = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, objid)
            return {"target0": 3, "object0": 2}.get(n, 7)
        if objtype != int(mujoco.mjtObj.mjOBJ_GEOM):
            return 7
        b = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[objid])) or ""
        g = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, objid) or ""
        if b == "table0":
            return 1
        if b == "object0":
            return 2
        if b == "robot0:mocap":
            return 5
        if b.startswith("robot0"):
            return 4
        if g == "floor0":
            return 6
        return 7
    return cls


def seg_labels(env, size):
    model = env._env.model
    data = getattr(env, "_view", env._env.data)  # after: the forwarded copy is what is seen
    r = mujoco.Renderer(model, size, size)
    r.update_scene(data, camera=env._renderer.cam)
    r.enable_segmentation_rendering()
    seg = r.render()
    r.close()
    cls = labels_lut(model)
    lab = np.zeros(seg.shape[:2], np.int64)
    for (oid, ot) in {tuple(x) for x in seg.reshape(-1, 2).tolist()}:
        if oid >= 0:
            lab[(seg[..., 0] == oid) & (seg[..., 1] == ot)] = cls(ot, oid)
    return lab


def table_and_makeup(name, size=128, seed=0, **kw):
    env = TASKS.get(name)(image_size=size, points=1024, **kw)
    obs, _ = env.reset(seed=seed)
    rgb, depth, _ = env._renderer.render(getattr(env, "_view", env._env.data), False)
    origin, rays = env._renderer.camera_rays()
    xyz = back_project(depth, origin, rays)
    lab = seg_labels(env, size)
    box = np.asarray(env.crop)
    table = lab == 1
    inxy = np.all((xyz[..., :2] >= box[0, :2]) & (xyz[..., :2] <= box[1, :2]), -1)
    top = table & inxy & (np.abs(xyz[..., 2] - 0.4) < 1e-4)
    kept = top & np.all((xyz >= box[0]) & (xyz <= box[1]), -1)
    pix = env._last_pixels
    ok = pix >= 0
    flat = lab.reshape(-1)
    counts = {c: int((flat[pix[ok]] == i).sum()) for i, c in enumerate(CLASSES)}
    counts["padding"] = int((~ok).sum())
    mocap_px = int((lab == 5).sum())
    res = {"table_top_visible": int(top.sum()), "table_top_kept": int(kept.sum()),
           "z_spread": float(np.abs(xyz[top][:, 2] - 0.4).max()), "makeup": counts,
           "mocap_pixels_in_seg": mocap_px, "crop": box.tolist(),
           "params": {k: v for k, v in env.task_params.items() if k != "camera"}}
    env.close()
    return res


def dynamics(name, steps=50, seeds=(0, 1, 2)):
    import gymnasium as gym
    F.fetch_compat.patch()
    worst = {"qpos": 0.0, "qvel": 0.0, "mocap": 0.0, "grip_mm": 0.0, "goal": 0.0}
    for seed in seeds:
        env = TASKS.get(name)(image_size=24, quality="fast", points=16)
        plain = gym.make(F.TASK_CLASSES[name].spec_.env_id).unwrapped
        env.reset(seed=seed)
        plain.reset(seed=seed)
        rng = np.random.default_rng(100 + seed)
        for _ in range(steps):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            env.step(a)
            plain.step(a)
            d, p = env._env.data, plain.data
            worst["qpos"] = max(worst["qpos"], float(np.abs(d.qpos - p.qpos).max()))
            worst["qvel"] = max(worst["qvel"], float(np.abs(d.qvel - p.qvel).max()))
            worst["mocap"] = max(worst["mocap"], float(np.abs(d.mocap_pos - p.mocap_pos).max()))
            g = plain._utils.get_site_xpos(plain.model, p, "robot0:grip")
            mujoco.mj_forward(plain.model, p) if False else None
            gi = env._env._utils.get_site_xpos(env._env.model, d, "robot0:grip")
            worst["grip_mm"] = max(worst["grip_mm"], 1000 * float(np.linalg.norm(g - gi)))
            worst["goal"] = max(worst["goal"], float(np.abs(env._env.goal - plain.goal).max()))
        env.close()
        plain.close()
    return worst


def noise(name, family, steps=40):
    from mmbench.wrappers import CorruptionWrapper
    env = make_task(name, {"image_size": 64, "quality": "fast", "points": 256})
    box = np.asarray(env.unwrapped.crop)
    w = CorruptionWrapper(env, family, 1.0, mods=1, seed=0, modality="points")
    obs, _ = w.reset(seed=0)
    rng = np.random.default_rng(0)
    n = hi = lo = below = outside = 0
    zs = {"z_at_top": 0, "z_at_bottom": 0, "z_below_bottom": 0, "z_n": 0}
    pad_ok = True
    for _ in range(steps):
        obs, *_ = w.step(rng.uniform(-1, 1, 4).astype(np.float32))
        c = obs["points"][-1]
        ok = valid_rows(c)
        x = c[ok, :3].astype(np.float64)
        n += x.size
        hi += int(np.isclose(x, box[1], atol=1e-6).sum())
        lo += int(np.isclose(x, box[0], atol=1e-6).sum())
        below += int((x < box[0] - 1e-6).sum())
        outside += int(((x < box[0] - 1e-6) | (x > box[1] + 1e-6)).any(-1).sum())
        pad_ok &= not c[~ok].any()
        z = x[:, 2]
        zs["z_n"] += z.size
        zs["z_at_top"] += int(np.isclose(z, box[1, 2], atol=1e-6).sum())
        zs["z_at_bottom"] += int(np.isclose(z, box[0, 2], atol=1e-6).sum())
        zs["z_below_bottom"] += int((z < box[0, 2] - 1e-6).sum())
    w.close()
    return {"coords": n, "at_top": hi / n, "at_bottom": lo / n, "below_bottom": below / n,
            "points_outside_box": outside / (n / 3), "padding_zero": bool(pad_ok),
            **{k: v / zs["z_n"] for k, v in zs.items() if k != "z_n"}}


def d0_stats(n=1000):
    env = TASKS.get("fetch/PickAndPlace-v4")(image_size=24, quality="fast", points=16,
                                              reward="paper_text")
    d0s = []
    for s in range(n):
        env.reset(seed=s)
        d0s.append(env._d0)
    s = int(np.argmin(d0s))
    env.reset(seed=s)
    rng = np.random.default_rng(0)
    rs = [env.step(rng.uniform(-1, 1, 4).astype(np.float32))[1] for _ in range(50)]
    env.close()
    return {"min_d0": float(min(d0s)), "seed": s, "p1": float(np.percentile(d0s, 1)),
            "frac_below_5cm": float(np.mean(np.array(d0s) < 0.05)),
            "worst_step_reward_random_episode_at_min": float(min(rs)),
            "return_random_episode_at_min": float(sum(rs))}


def mocap_rgb(name):
    env = TASKS.get(name)(image_size=128, quality="fast")
    env.reset(seed=0)
    m = env._env.model
    rgb0, depth0, _ = env._renderer.render(env._env.data, False)
    ids = [i for i in range(m.ngeom) if mujoco.mj_id2name(
        m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[i])) == "robot0:mocap"]
    saved = m.geom_rgba[ids, 3].copy()
    m.geom_rgba[ids, 3] = 0
    rgb1, depth1, _ = env._renderer.render(env._env.data, False)
    m.geom_rgba[ids, 3] = saved
    env.close()
    return {"rgb_pixels_changed_by_hiding": int(np.any(rgb0 != rgb1, -1).sum()),
            "depth_pixels_changed": int((depth0 != depth1).sum()), "alpha_now": saved.tolist()}


def gym_make_after_import():
    import subprocess
    code = ("import mmbench, gymnasium as gym\n"
            "try:\n gym.make('FetchSlide-v4').reset(seed=0); print('ok')\n"
            "except Exception as e: print('fails:', type(e).__name__, str(e)[:80])")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return (p.stdout.strip() or p.stderr.strip()[-200:])


if __name__ == "__main__":
    t0 = time.time()
    for name in NAMES:
        opts = sys.argv[1:] or [None]
        clouds = {o or "default": table_and_makeup(name, **({"points_select": o} if o else {}))
                  for o in opts}
        out[name] = {"cloud": clouds, "dynamics": dynamics(name),
                     "gaussian": noise(name, "gaussian"), "salt_pepper": noise(name, "salt_pepper"),
                     "mocap": mocap_rgb(name)}
    out["d0"] = d0_stats()
    out["gym_make_FetchSlide_after_import_mmbench"] = gym_make_after_import()
    out["seconds"] = time.time() - t0
    print(json.dumps(out, indent=1))
