"""The worlds' fidelity figures of issue 38, against whichever mmbench is first on sys.path
(so one script measures the code before a fix, from a git worktree on PYTHONPATH, and
after it):

- per MuJoCo task, the largest |reward| and |info number| difference to the plain Gymnasium
  env over 100 random float32 steps from each of 3 seeds (a termination resets both with
  the same new seed);
- per Fetch task and ``points_select``, each table face's visible pixels within the crop
  box's height and how many of them the cloud keeps (seeds 0-2, 64x64, points = H x W);
- the pendulum at sigma = 0 beside Pendulum-v1 over 20 random episodes, float32 and
  float64 actions: the largest angle and reward differences.

    .venv/bin/python bench/worlds.py [mujoco] [fetch] [pendulum]

Self-contained on purpose: it must run against checkouts older than the tests' helpers
(``tests/test_fetch_fidelity.py::side_face_pixels``, ``tests/test_pendulum.py::_max_drift``)
that count the same things.
"""
from __future__ import annotations

import sys

import gymnasium as gym
import mujoco
import numpy as np

import mmbench  # noqa: F401
from mmbench.tasks import TASKS, make_task
from mmbench.tasks.fetch import TABLE, TABLE_TOP
from mmbench.tasks.pointcloud import back_project

MUJOCO = ["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5",
          "InvertedPendulum-v5"]
FETCH = ["fetch/PickAndPlace-v4", "fetch/Slide-v4"]


def mujoco_rewards() -> None:
    for name in MUJOCO:
        ours = make_task(f"mujoco/{name}", {"image_size": 16, "quality": "fast"})
        plain = gym.make(name).unwrapped
        dr = di = 0.0
        for seed in (0, 1, 2):
            rng = np.random.default_rng(seed)
            ours.reset(seed=seed)
            plain.reset(seed=seed)
            resets = 0
            for _ in range(100):
                a = rng.uniform(plain.action_space.low, plain.action_space.high)
                a = a.astype(np.float32)
                _, r1, t1, _, i1 = ours.step(a)
                _, r2, _, _, i2 = plain.step(a)
                dr = max(dr, abs(r1 - r2))
                for key, v in i2.items():
                    di = max(di, float(np.max(np.abs(np.asarray(i1[key], float)
                                                     - np.asarray(v, float)))))
                if t1:
                    resets += 1
                    ours.reset(seed=1000 * seed + resets)
                    plain.reset(seed=1000 * seed + resets)
        print(f"{name:20s} max |reward diff| {dr:.3e}  max |info diff| {di:.3e}", flush=True)


def _faces(env) -> dict[str, tuple[int, float]]:
    m = env._env.model
    g = next(i for i in range(m.ngeom) if mujoco.mj_id2name(
        m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[i])) == "table0")
    c, h = env._env.data.geom_xpos[g], m.geom_size[g]
    return {"x-": (0, c[0] - h[0]), "x+": (0, c[0] + h[0]), "y-": (1, c[1] - h[1]),
            "y+": (1, c[1] + h[1])}


def fetch_faces() -> None:
    for name in FETCH:
        for select in ("workspace", "objects"):
            env = TASKS.get(name)(image_size=64, quality="fast", points=64 * 64,
                                  points_select=select)
            seen: dict[str, int] = {}
            kept: dict[str, int] = {}
            for seed in (0, 1, 2):
                env.reset(seed=seed)
                origin, rays = env._renderer.camera_rays()
                _, depth, _ = env._renderer.render(env._view, False)
                labels, _ = env._renderer.labels()
                xyz = back_project(depth, origin, rays).reshape(-1, 3)
                k = np.zeros(len(xyz), bool)
                pix = env._last_pixels
                k[pix[pix >= 0]] = True
                side = ((labels.reshape(-1) == TABLE) & (xyz[:, 2] >= env.crop[0, 2])
                        & (xyz[:, 2] < TABLE_TOP - 1e-4))
                for f, (ax, v) in _faces(env).items():
                    on = side & (np.abs(xyz[:, ax] - v) < 1e-4)
                    seen[f] = seen.get(f, 0) + int(on.sum())
                    kept[f] = kept.get(f, 0) + int((on & k).sum())
            faces = "  ".join(f"{f} {kept[f]}/{seen[f]}" for f in seen)
            print(f"{name} {select:9s} side-face pixels kept: {faces}  crop "
                  f"{env.crop.tolist()}", flush=True)
            env.close()


def pendulum_drift() -> None:
    ours = make_task("pendulum-av", {"image_size": 16}).unwrapped
    plain = gym.make("Pendulum-v1").unwrapped
    for dtype in (np.float32, np.float64):
        dth = dr = 0.0
        for ep in range(20):
            ours.reset(seed=ep)
            plain.reset(seed=ep)
            rng = np.random.default_rng(ep)
            for _ in range(200):
                a = rng.uniform(-2, 2, 1).astype(dtype)
                _, r1, *_ = ours.step(a)
                _, r2, *_ = plain.step(a)
                dth = max(dth, abs(ours._th - plain.state[0]))
                dr = max(dr, abs(r1 - r2))
        print(f"pendulum {dtype.__name__} actions: max |angle diff| {dth:.3e} rad, "
              f"max |reward diff| {dr:.3e}", flush=True)


PARTS = {"mujoco": mujoco_rewards, "fetch": fetch_faces, "pendulum": pendulum_drift}

if __name__ == "__main__":
    parts = sys.argv[1:] or list(PARTS)
    bad = [p for p in parts if p not in PARTS]
    if bad:
        sys.exit(f"error: '{bad[0]}': valid choices: {', '.join(PARTS)}")
    for part in parts:
        PARTS[part]()
