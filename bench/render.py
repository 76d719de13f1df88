"""Frames per second of the MuJoCo observation paths, measured in one run.

(a) Gymnasium's renderer: ``rgb_array`` then ``depth_array`` (two renders, two contexts);
(b) mmbench's single pass (``RGBDRenderer``: RGB + depth from one render and one read, plus
the uint8 conversion a task step does); (c) the same plus the background segmentation
(a second render). Each with the ``paper`` (as shipped) and ``fast`` presets, on the same
sequence of random-action states, with the task's camera. Ratios are vs (a) of the same
preset; timings on shared machines vary, so compare within one run.

    python bench/render.py                     # all six tasks at 84, two at 128 (~2-3 min)
    python bench/render.py --tasks Hopper-v5 --sizes 64 --frames-fast 200
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from mmbench.render import RGBDRenderer, apply_quality, depth_to_uint8, select_backend
from mmbench.tasks.mujoco import SPECS, TaskSpec, gymnasium_free_camera, no_log_file


def _states(env_id: str, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (qpos, qvel) pairs from random-action rollouts (resetting on termination)."""
    with no_log_file():
        env = gym.make(env_id).unwrapped
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    out = []
    while len(out) < n:
        for _ in range(3):
            a = rng.uniform(env.action_space.low, env.action_space.high)
            _, _, terminated, _, _ = env.step(a)
            if terminated:
                env.reset()
        out.append((env.data.qpos.copy(), env.data.qvel.copy()))
    env.close()
    return out


def _fps(env, states, frame: Callable[[], object]) -> float:
    frame()  # first frame outside the clock: context and shader set-up
    elapsed = 0.0
    for qpos, qvel in states:
        env.set_state(qpos, qvel)
        t0 = time.perf_counter()
        frame()
        elapsed += time.perf_counter() - t0
    return len(states) / elapsed


def gymnasium_two_pass(spec: TaskSpec, size: int, quality: str, states) -> float:
    kwargs = {"camera_name": spec.camera} if spec.camera else {}
    with no_log_file():
        env = gym.make(spec.env_id, render_mode="rgb_array", width=size, height=size,
                       **kwargs).unwrapped
    apply_quality(env.model, quality)
    env.reset(seed=0)
    r = env.mujoco_renderer

    def frame() -> None:
        r.render("rgb_array")
        r.render("depth_array")

    fps = _fps(env, states, frame)
    env.close()
    return fps


def single_pass(spec: TaskSpec, size: int, quality: str, states, segmentation: bool) -> float:
    with no_log_file():
        env = gym.make(spec.env_id).unwrapped
    apply_quality(env.model, quality)
    env.reset(seed=0)
    camera = spec.camera if spec.camera else gymnasium_free_camera(env)
    renderer = RGBDRenderer(env.model, size, size, camera)
    dmin, dmax = spec.depth_range

    def frame() -> None:
        rgb, depth, _ = renderer.render(env.data, segmentation)
        np.ascontiguousarray(rgb.transpose(2, 0, 1))
        depth_to_uint8(depth, dmin, dmax)

    fps = _fps(env, states, frame)
    renderer.close()
    env.close()
    return fps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(SPECS))
    ap.add_argument("--sizes", nargs="+", type=int, default=[84])
    ap.add_argument("--large", type=int, default=128, help="extra size for --large-tasks")
    ap.add_argument("--large-tasks", nargs="*", default=["Hopper-v5", "Humanoid-v5"])
    ap.add_argument("--frames-fast", type=int, default=60)
    ap.add_argument("--frames-paper", type=int, default=6)
    args = ap.parse_args()

    backend = select_backend()
    print(f"backend {backend}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}, "
          f"frames per cell: fast {args.frames_fast}, paper {args.frames_paper}")
    cells = [(t, s) for t in args.tasks for s in args.sizes]
    cells += [(t, args.large) for t in args.large_tasks if t in args.tasks
              and args.large not in args.sizes]
    head = (f"{'task':<20} {'size':>4} {'preset':<6} {'(a) gym 2-pass':>14} "
            f"{'(b) 1-pass':>10} {'b/a':>5} {'(c) 1-pass+seg':>14} {'c/a':>5}")
    print(head)
    print("-" * len(head))
    start = time.perf_counter()
    for task, size in cells:
        spec = SPECS[task]
        for quality in ("paper", "fast"):
            n = args.frames_paper if quality == "paper" else args.frames_fast
            states = _states(spec.env_id, n)
            a = gymnasium_two_pass(spec, size, quality, states)
            b = single_pass(spec, size, quality, states, segmentation=False)
            c = single_pass(spec, size, quality, states, segmentation=True)
            print(f"{task:<20} {size:>4} {quality:<6} {a:>14.1f} {b:>10.1f} {b / a:>5.2f} "
                  f"{c:>14.1f} {c / a:>5.2f}", flush=True)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
