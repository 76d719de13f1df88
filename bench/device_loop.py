"""The whole loop on a device, and the paper-scale updates, for the first GPU session.

``loop``: for each task, ``mmbench train`` (a few hundred steps) and ``mmbench evaluate`` on
``--device``, then the same checkpoint evaluated on the CPU; the two runs' returns must
agree within float tolerance (the policy's actions differ only by kernel rounding). It
says which OpenGL renderer drew the frames (EGL on the device's GPU, or a CPU rasteriser).

    python bench/device_loop.py loop --device cuda [--tasks pendulum-av,mujoco/Hopper-v5,
        fetch/Slide-v4] [--steps 300] [--size 32] [--out DIR]

``update``: one SAC update at the paper's shapes (Fetch: 128x128 RGB and depth, 1024
points, batch 256, 3 frames; MuJoCo Hopper: 84x84, batch 256), bf16 off and on: the
median milliseconds, the peak device memory, and which ``scaled_dot_product_attention``
kernel the SetTransformer ran (read from the profiler's op names).

    python bench/device_loop.py update --device cuda [--task fetch/Slide-v4] [--size 128]
        [--points 1024] [--batch 256] [--repeats 5]

Both run on a CPU at small shapes (``scripts/device-check.sh cpu quick``), so the script is
tested while no device is lent.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
SDPA_OPS = {"flash": "flash", "efficient": "memory-efficient", "cudnn": "cuDNN",
            "math": "math"}


def _mmbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mmbench.cli", *args], cwd=ROOT,
                          capture_output=True, text=True)


def gl_renderer() -> str:
    """Which OpenGL draws MuJoCo's frames here: the backend and the GL_RENDERER string."""
    import mujoco

    from mmbench.render import gl_context, select_backend
    backend = select_backend()
    ctx = gl_context(16, 16)
    try:
        ctx.make_current()
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        from OpenGL import GL
        name = GL.glGetString(GL.GL_RENDERER)
        name = name.decode() if isinstance(name, bytes) else str(name)
    except Exception as e:  # the renderer string is a nicety: say why it is missing
        name = f"unknown ({type(e).__name__})"
    finally:
        ctx.free()
    cpu = any(s in name.lower() for s in ("llvmpipe", "softpipe", "swrast", "osmesa"))
    return f"{backend}: {name} ({'CPU rasteriser' if cpu else 'GPU'})"


def loop(a: argparse.Namespace) -> int:
    import pandas as pd  # here: ``update`` does without it (0.7 s of imports)

    out = Path(a.out or tempfile.mkdtemp(prefix="device-loop-"))
    print(f"torch {torch.__version__}, device {a.device}"
          + (f" ({torch.cuda.get_device_name()})" if a.device == "cuda" else "")
          + f"; OpenGL {gl_renderer()}", flush=True)
    failed = 0
    for task in a.tasks.split(","):
        params = [f"task.params.image_size={a.size}"]
        if task.startswith(("mujoco/", "fetch/")):
            params.append('task.params.quality="fast"')
        if task.startswith("fetch/"):
            params.append(f"task.params.points={a.points}")
        sets = [s for p in params + [f"train.device={a.device!r}".replace("'", '"'),
                                     "train.learning_starts=50", "sac.batch_size=32",
                                     f"train.eval_every={a.steps}", "train.eval_episodes=1",
                                     "task.params.max_steps=50"] for s in ("--set", p)]
        runs = out / task.replace("/", "-") / "runs"
        t0 = time.perf_counter()
        r = _mmbench("train", "--task", task, "--model", "metricmm", "--seed", "0",
                     "--steps", str(a.steps), "--out", str(runs), "--no-progress", *sets)
        if r.returncode:
            print(f"{task}: train failed (rc {r.returncode}): {r.stdout[-400:]}"
                  f"{r.stderr[-400:]}")
            failed += 1
            continue
        t_train = time.perf_counter() - t0
        run = next(p.parent for p in runs.rglob("config.json"))
        returns = {}
        for dev in dict.fromkeys((a.device, "cpu")):  # once when the device is the CPU
            res = out / task.replace("/", "-") / f"results-{dev}"
            t0 = time.perf_counter()
            r = _mmbench("evaluate", str(run), "--corruption", "gaussian", "--levels",
                         "0,0.5", "--episodes", "2", "--checkpoint", "final", "--results",
                         str(res), "--device", dev)
            if r.returncode:
                print(f"{task}: evaluate on {dev} failed (rc {r.returncode}): "
                      f"{r.stdout[-400:]}{r.stderr[-400:]}")
                failed += 1
                break
            df = pd.concat(pd.read_parquet(f) for f in sorted(res.glob("*.parquet")))
            returns[dev] = df.sort_values(["level", "episode"])["return"].to_numpy(float)
            print(f"{task}: evaluated on {dev} in {time.perf_counter() - t0:.1f} s", flush=True)
        if a.device == "cpu" and "cpu" in returns:
            print(f"{task}: trained in {t_train:.1f} s; returns {returns['cpu'].round(3)}")
            continue
        if len(returns) < 2:
            continue
        gap = float(np.max(np.abs(returns[a.device] - returns["cpu"])))
        scale = float(np.max(np.abs(returns["cpu"]))) or 1.0
        ok = gap <= 1e-3 * scale + 1e-3
        failed += not ok
        print(f"{task}: trained in {t_train:.1f} s on {a.device}; checkpoint on cpu: returns "
              f"{'agree' if ok else 'DIFFER'} (max |diff| {gap:.2e}, scale {scale:.3g})")
    print(json.dumps({"loop_failed": failed}))
    return 1 if failed else 0


def sdpa_kernel(enc: torch.nn.Module, x: torch.Tensor) -> str:
    """The scaled_dot_product_attention kernel one forward of ``enc`` ran, read off the
    autograd graph of its output: a fused kernel leaves a backward node of its own
    (``ScaledDotProductFlashAttentionForCpuBackward0``...), the math path only matmuls.
    (``torch.profiler`` or a dispatch mode would say the same, but either imports
    ``torch._dynamo``: 1.3-2.4 s of the CPU dry run.)"""
    with torch.enable_grad():
        out = enc(x)
    names, todo, seen = set(), [out.grad_fn], set()
    while todo:
        fn = todo.pop()
        if fn is None or fn in seen:
            continue
        seen.add(fn)
        names.add(fn.name())
        todo.extend(f for f, _ in fn.next_functions)
    attn = sorted(n for n in names if "ScaledDotProduct" in n or "Attention" in n)
    for key, label in SDPA_OPS.items():
        if any(key in n.lower() for n in attn):
            return f"{label} ({', '.join(attn)})"
    return "math (no fused attention kernel in the graph)" if not attn else ", ".join(attn)


def update(a: argparse.Namespace) -> int:
    sys.path.insert(0, str(ROOT / "bench"))
    from update import fill

    from mmbench.agent import batch_to_torch, build_agent
    from mmbench.resolve import resolve
    # the fast preset changes only filling the buffer (the update sees the same shapes):
    # the paper's 4096^2 shadow map costs 30 ms a frame on a CPU rasteriser at any size
    params: dict = {"image_size": a.size}
    if a.task.startswith(("mujoco/", "fetch/")):
        params["quality"] = "fast"
    if a.task.startswith("fetch/"):
        params["points"] = a.points
    dev = torch.device(a.device)
    print(f"SAC update, metricmm on {a.task} {a.size}x{a.size}"
          + (f", {a.points} points" if a.task.startswith("fetch/") else "")
          + f", batch {a.batch}, 3 frames, {a.device}"
          + (f" ({torch.cuda.get_device_name()})" if dev.type == "cuda" else "")
          + f", torch {torch.__version__}, median of {a.repeats}", flush=True)
    print(f"{'bf16':<6}{'ms/update':>11}{'peak memory':>14}")
    env = rb = None
    for bf16 in (False, True):
        cfg = resolve({"task": {"name": a.task, "params": params},
                       "model": {"name": "metricmm"}, "sac": {"batch_size": a.batch},
                       "train": {"device": a.device, "bf16": bf16}})
        if rb is None:
            env, rb = fill(cfg, a.batch + 64)
        agent = build_agent(cfg, env, dev)
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        agent.update(batch_to_torch(rb.sample(a.batch), dev))  # warm-up
        times = []
        for _ in range(a.repeats):
            b = batch_to_torch(rb.sample(a.batch), dev)
            if dev.type == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            agent.update(b)
            if dev.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
        peak = (f"{torch.cuda.max_memory_allocated() / 2**30:.2f} GiB" if dev.type == "cuda"
                else "n/a (CPU)")
        print(f"{'on' if bf16 else 'off':<6}{1e3 * float(np.median(times)):>11.1f}"
              f"{peak:>14}", flush=True)
    kinds = env.get_wrapper_attr("modality_kinds")
    for key, kind in kinds.items():
        if kind == "points":
            from mmbench.models.encoders import SetTransformerEncoder
            shape = tuple(env.observation_space[key].shape)
            enc = SetTransformerEncoder(shape, 64).to(dev)
            x = torch.rand((a.batch, *shape), device=dev)
            print(f"scaled_dot_product_attention kernel ({key}, {shape}): "
                  f"{sdpa_kernel(enc, x)}")
    return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    lp = sub.add_parser("loop")
    lp.add_argument("--device", default="cuda")
    lp.add_argument("--tasks", default="pendulum-av,mujoco/Hopper-v5,fetch/Slide-v4")
    lp.add_argument("--steps", type=int, default=300)
    lp.add_argument("--size", type=int, default=32)
    lp.add_argument("--points", type=int, default=64)
    lp.add_argument("--out", default=os.environ.get("DEVICE_LOOP_OUT"))
    up = sub.add_parser("update")
    up.add_argument("--device", default="cuda")
    up.add_argument("--task", default="fetch/Slide-v4")
    up.add_argument("--size", type=int, default=128)
    up.add_argument("--points", type=int, default=1024)
    up.add_argument("--batch", type=int, default=256)
    up.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    sys.exit(loop(a) if a.what == "loop" else update(a))


if __name__ == "__main__":
    main()
