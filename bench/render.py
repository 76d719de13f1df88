"""Frames per second of the MuJoCo and Fetch observation paths, measured in one run.

MuJoCo tasks: (a) Gymnasium's renderer: ``rgb_array`` then ``depth_array`` (two renders,
two contexts); (b) mmbench's ``RGBDRenderer`` (RGB + exact depth, plus the uint8
conversion a task step does: one pass under ``fast``, the MSAA pass + a single-sampled
depth pass under ``paper``); (b0) the pre-fix single ``paper`` pass whose depth came from
one MSAA sub-sample (b/b0 is the cost of exact depth); (c) (b) plus the background
segmentation (one more render). Each with the ``paper`` (as shipped) and ``fast`` presets,
on the same random-action states, with the task's camera. Ratios are vs (a) of the same
preset; timings on shared machines vary, so compare within one run.

Fetch tasks (``--fetch-size``, 128 by default): (a) Gymnasium-Robotics' own ``rgb_array``
render with the published camera (RGB only); (b) mmbench's RGB + depth; (p) RGB + depth +
the point cloud (``--points``), i.e. a whole observation; and the point-cloud step alone
(back-projection, crop, sampling) in ms, beside the render it comes from.

Depth accuracy (``--depth-error``): the floor's rendered depth against its analytic depth
(ray-plane intersection through each pixel centre), before (one MSAA sub-sample) and after
the fix, plus the largest difference between the two anywhere (silhouettes).

    python bench/render.py                     # all six tasks at 84, two at 128, Fetch
    python bench/render.py --tasks Hopper-v5 --sizes 64 --frames-fast 200 --no-fetch

llvmpipe's rasterizer threads (``--threads``): a task's raw random-action stepping (the
whole step: physics, render, depth, frame stack) in fresh processes that take turns, one
with ``LP_NUM_THREADS=0`` (the calling thread: what mmbench picks for a ``fast`` frame)
and one with Mesa's default (a thread per core), ``--rounds`` times, medians and the
median of the per-round ratios; the observations' hash of both, which must agree:

    python bench/render.py --threads mujoco/Hopper-v5:32:fast fetch/Slide-v4:32:fast \
        mujoco/Hopper-v5:84:paper [--rounds 6] [--steps 400]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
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


def single_pass(spec: TaskSpec, size: int, quality: str, states, segmentation: bool,
                exact_depth: bool = True) -> float:
    with no_log_file():
        env = gym.make(spec.env_id).unwrapped
    apply_quality(env.model, quality)
    env.reset(seed=0)
    camera = spec.camera if spec.camera else gymnasium_free_camera(env)
    renderer = RGBDRenderer(env.model, size, size, camera, exact_depth=exact_depth)
    dmin, dmax = spec.depth_range

    def frame() -> None:
        rgb, depth, _ = renderer.render(env.data, segmentation)
        np.ascontiguousarray(rgb.transpose(2, 0, 1))
        depth_to_uint8(depth, dmin, dmax)

    fps = _fps(env, states, frame)
    renderer.close()
    env.close()
    return fps


# -- Fetch ---------------------------------------------------------------------------------
def _fetch_states(name: str, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    from mmbench.tasks import TASKS

    env = TASKS.get(name)(image_size=16, quality="fast", points=8)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    out = []
    while len(out) < n:
        _, _, _, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if trunc:
            env.reset()
        out.append((env._env.data.qpos.copy(), env._env.data.qvel.copy()))
    env.close()
    return out


def _fetch_set(env, qpos, qvel) -> None:
    import mujoco

    env.data.qpos[:] = qpos
    env.data.qvel[:] = qvel
    mujoco.mj_forward(env.model, env.data)


def _timed(env, states, frame: Callable[[], object]) -> float:
    frame()
    elapsed = 0.0
    for qpos, qvel in states:
        _fetch_set(env, qpos, qvel)
        t0 = time.perf_counter()
        frame()
        elapsed += time.perf_counter() - t0
    return elapsed / len(states)


def fetch_rows(names: list[str], size: int, points: int, frames: int) -> None:
    from mmbench.tasks import TASKS
    from mmbench.tasks.fetch import CAMERA
    from mmbench.tasks.pointcloud import sample_cloud

    print(f"\nFetch at {size}x{size}, {points} points, published free camera "
          f"(frames per second; 'cloud ms' = back-projection + crop + sampling alone)")
    head = (f"{'task':<24} {'preset':<6} {'(a) gym rgb':>11} {'(b) rgb+d':>10} {'b/a':>5} "
            f"{'(p) rgb+d+pts':>13} {'p/a':>5} {'render ms':>9} {'cloud ms':>8}")
    print(head)
    print("-" * len(head))
    for name in names:
        states = _fetch_states(name, frames)
        for quality in ("paper", "fast"):
            task = TASKS.get(name)(image_size=size, quality=quality, points=points,
                                   segmentation=False)
            task.reset(seed=0)
            spec = task.spec_
            cam = {**CAMERA, "lookat": np.array(CAMERA["lookat"])}
            ref = type(task._env)(reward_type="dense", render_mode="rgb_array", width=size,
                                  height=size, default_camera_config=cam)
            apply_quality(ref.model, quality)
            ref.reset(seed=0)
            a = 1.0 / _timed(ref, states, ref.render)
            r, inner = task._renderer, task._env

            def rgbd(r=r, inner=inner, task=task) -> tuple:
                rgb, depth, _ = r.render(inner.data, False)
                np.ascontiguousarray(rgb.transpose(2, 0, 1))
                depth_to_uint8(depth, *task.depth_range)
                return rgb, depth

            t_render = _timed(inner, states, rgbd)
            t_obs = _timed(inner, states, task._observe)
            rgb, depth = rgbd()
            origin, rays = r.camera_rays()
            rng = np.random.default_rng(0)
            t0 = time.perf_counter()
            reps = 50
            for _ in range(reps):
                sample_cloud(depth, rgb, origin, rays, task.crop, points, rng,
                             0.99 * r.zfar)
            t_cloud = (time.perf_counter() - t0) / reps
            print(f"{spec.env_id:<24} {quality:<6} {a:>11.1f} {1 / t_render:>10.1f} "
                  f"{1 / t_render / a:>5.2f} {1 / t_obs:>13.1f} {1 / t_obs / a:>5.2f} "
                  f"{1e3 * t_render:>9.2f} {1e3 * t_cloud:>8.2f}", flush=True)
            ref.close()
            task.close()


# -- depth accuracy ---------------------------------------------------------------------------
def depth_error(tasks: list[str], size: int, frames: int) -> None:
    print(f"\nDepth under the paper preset (MSAA) at {size}x{size}, floor pixels vs the "
          "analytic floor depth (m): before = one MSAA sub-sample, after = exact pass")
    head = (f"{'task':<20} {'floor px':>8} {'before med':>10} {'p99':>7} {'after med':>10} "
            f"{'p99':>8} {'max |before-after|':>18}")
    print(head)
    print("-" * len(head))
    from mmbench.tasks import TASKS

    for task in tasks:
        name = task if "/" in task else f"mujoco/{task}"
        env = TASKS.get(name)(image_size=size, quality="paper", max_steps=10_000)
        env.reset(seed=0)
        before_r = RGBDRenderer(env._env.model, size, size, env._renderer.cam,
                                exact_depth=False)
        eb, ea, worst, n = [], [], 0.0, 0
        rng = np.random.default_rng(0)
        for _ in range(frames):
            for _ in range(5):
                env.step(rng.uniform(env.action_space.low, env.action_space.high)
                         .astype(np.float32))
            data = env._env.data
            _, after, bg = env._renderer.render(data, segmentation=True)
            _, before, _ = before_r.render(data, segmentation=False)
            origin, rays = env._renderer.camera_rays()
            analytic = -origin[2] / rays[..., 2]  # the floor plane z = 0
            floor = bg & (analytic > 0) & (after < 0.5 * env._renderer.zfar)
            eb.append(np.abs(before - analytic)[floor])
            ea.append(np.abs(after - analytic)[floor])
            worst = max(worst, float(np.abs(before - after).max()))
            n += int(floor.sum())
        eb, ea = np.concatenate(eb), np.concatenate(ea)
        if not n:
            print(f"{name.split('/')[-1]:<20} no floor in view (max |before-after| "
                  f"{worst:.1f} m)")
            before_r.close()
            env.close()
            continue
        print(f"{name.split('/')[-1]:<20} {n:>8} {np.median(eb):>10.4f} "
              f"{np.percentile(eb, 99):>7.3f} {np.median(ea):>10.5f} "
              f"{np.percentile(ea, 99):>8.5f} {worst:>18.1f}", flush=True)
        before_r.close()
        env.close()


def stepping(task: str, size: int, quality: str, steps: int) -> tuple[float, str]:
    """Steps per second of ``steps`` seeded random-action steps of ``task`` as mmbench builds
    it (first step off the clock), and a hash of every observation."""
    from mmbench.resolve import resolve
    from mmbench.tasks import make_env
    params = {"image_size": size, "quality": quality}
    if task.startswith("fetch/"):
        params["points"] = 256
    env = make_env(resolve({"task": {"name": task, "params": params}}).task)
    rng, h = np.random.default_rng(0), hashlib.sha256()
    env.reset(seed=0)
    low, high = env.action_space.low, env.action_space.high
    env.step(rng.uniform(low, high).astype(np.float32))
    t = time.perf_counter()
    for i in range(steps):
        obs, _, term, trunc, _ = env.step(rng.uniform(low, high).astype(np.float32))
        for k in sorted(obs):
            h.update(np.ascontiguousarray(obs[k]).tobytes())
        if term or trunc:
            env.reset(seed=i + 1)
    return steps / (time.perf_counter() - t), h.hexdigest()[:16]


def threads_rows(cells: list[str], rounds: int, steps: int) -> None:
    """``--threads``: each ``task:size:quality`` stepped on the calling thread and on
    Mesa's default threads, in fresh processes taking turns."""
    from mmbench.render import QUALITIES
    from mmbench.tasks import TASKS
    for cell in cells:  # every cell checked before any is timed
        parts = cell.split(":")
        if (len(parts) != 3 or not parts[1].isdigit() or parts[2] not in QUALITIES
                or parts[0] not in TASKS or not parts[0].startswith(("mujoco/", "fetch/"))):
            print(f"error: --threads cell {cell!r}: expected TASK:SIZE:QUALITY, TASK a "
                  f"mujoco/ or fetch/ task, SIZE an integer, QUALITY one of "
                  f"{', '.join(QUALITIES)}", file=sys.stderr)
            raise SystemExit(2)
    default = str(os.cpu_count() or 1)  # llvmpipe's default: one rasterizer per core
    print(f"raw stepping, steps/s, LP_NUM_THREADS=0 vs {default} (Mesa's default), "
          f"{rounds} rounds of {steps} steps, fresh processes taking turns")
    print(f"{'task':<24} {'size':>4} {'preset':<6} {'threads 0':>9} {'default':>8} "
          f"{'0/default':>9}  same pixels")
    for cell in cells:
        task, size, quality = cell.split(":")
        runs: dict[str, list[tuple[float, str]]] = {"0": [], default: []}
        for _ in range(rounds):
            for lp in runs:
                out = subprocess.run(
                    [sys.executable, __file__, "--threads-child", cell, "--steps", str(steps)],
                    env=dict(os.environ, LP_NUM_THREADS=lp), capture_output=True, text=True,
                    check=True).stdout.split()
                runs[lp].append((float(out[-2]), out[-1]))
        zero, dflt = ([r[0] for r in runs[k]] for k in ("0", default))
        ratio = float(np.median([a / b for a, b in zip(zero, dflt, strict=True)]))
        same = len({r[1] for v in runs.values() for r in v}) == 1
        print(f"{task:<24} {size:>4} {quality:<6} {np.median(zero):>9.1f} "
              f"{np.median(dflt):>8.1f} {ratio:>8.2f}x  {'yes' if same else 'NO'}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", nargs="+", metavar="TASK:SIZE:QUALITY",
                    help="llvmpipe threads on and off for these cells (see above)")
    ap.add_argument("--threads-child", help=argparse.SUPPRESS)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--tasks", nargs="+", default=list(SPECS))
    ap.add_argument("--sizes", nargs="+", type=int, default=[84])
    ap.add_argument("--large", type=int, default=128, help="extra size for --large-tasks")
    ap.add_argument("--large-tasks", nargs="*", default=["Hopper-v5", "Humanoid-v5"])
    ap.add_argument("--frames-fast", type=int, default=60)
    ap.add_argument("--frames-paper", type=int, default=6)
    ap.add_argument("--fetch", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--fetch-tasks", nargs="+",
                    default=["fetch/PickAndPlace-v4", "fetch/Slide-v4"])
    ap.add_argument("--fetch-size", type=int, default=128)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--frames-fetch", type=int, default=40)
    ap.add_argument("--depth-error", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--depth-error-tasks", nargs="+",
                    default=["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5",
                             "fetch/PickAndPlace-v4"])
    args = ap.parse_args()
    if args.threads_child:
        task, size, quality = args.threads_child.split(":")
        fps, digest = stepping(task, int(size), quality, args.steps)
        print(f"{fps:.2f} {digest}")
        return
    if args.threads:
        threads_rows(args.threads, args.rounds, args.steps)
        return

    backend = select_backend()
    print(f"backend {backend}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}, "
          f"frames per cell: fast {args.frames_fast}, paper {args.frames_paper}")
    cells = [(t, s) for t in args.tasks for s in args.sizes]
    cells += [(t, args.large) for t in args.large_tasks if t in args.tasks
              and args.large not in args.sizes]
    head = (f"{'task':<20} {'size':>4} {'preset':<6} {'(a) gym 2-pass':>14} "
            f"{'(b) mmbench':>11} {'b/a':>5} {'(b0) pre-fix':>12} {'b/b0':>5} "
            f"{'(c) b+seg':>10} {'c/a':>5}")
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
            b0 = (single_pass(spec, size, quality, states, segmentation=False,
                              exact_depth=False) if quality == "paper" else b)
            c = single_pass(spec, size, quality, states, segmentation=True)
            print(f"{task:<20} {size:>4} {quality:<6} {a:>14.1f} {b:>11.1f} {b / a:>5.2f} "
                  f"{b0:>12.1f} {b / b0:>5.2f} {c:>10.1f} {c / a:>5.2f}", flush=True)
    if args.fetch:
        fetch_rows(args.fetch_tasks, args.fetch_size, args.points, args.frames_fetch)
    if args.depth_error:
        depth_error(args.depth_error_tasks, 84, 4)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
