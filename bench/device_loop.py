"""The whole loop on a device, and the paper-scale updates, for the first GPU session.

``env`` (the device check's step 1): the versions (Python, numpy, torch, CUDA, cuDNN, the
driver), the TF32 state, the installed versions against pyproject.toml's ranges, ``import
mmbench`` and what the check imports (exit 3 naming a missing package or a version out of
range: the check stops there), and one EGL probe in a child process (``gl``), whose
``GL_RENDERER``, or the reason there is none, ``--gl-file`` receives for the later steps.

    python bench/device_loop.py env --device cuda [--gl-file PATH]

``loop``: for each task, ``mmbench train`` (a few hundred steps) and ``mmbench evaluate`` on
``--device``, then the same checkpoint evaluated on the CPU. What must agree is the
checkpoint's deterministic actions on one recorded batch of observations, device against
CPU, within ``ACTION_TOL`` with TF32 off; whole-episode returns are printed as information
(a 1e-6 difference in an action changes a contact and then the episode). A rendered task
(MuJoCo, Fetch) is skipped with one line when ``--gl`` says there is no working OpenGL.

    python bench/device_loop.py loop --device cuda [--tasks pendulum-av,mujoco/Hopper-v5,
        fetch/Slide-v4] [--steps 300] [--size 32] [--out DIR] [--gl "ok: ..."|"no: ..."]

``update``: one SAC update at the paper's shapes (Fetch: 128x128 RGB and depth, 1024
points, batch 256, 3 frames; MuJoCo Hopper: 84x84, batch 256), bf16 off and on: the
median milliseconds, the peak device memory, and which ``scaled_dot_product_attention``
kernel the SetTransformer ran, in fp32 and under bf16 autocast (read off the autograd graph).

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
#: the task suites whose observations MuJoCo renders (OpenGL needed)
RENDERED_SUITES = ("mujoco", "fetch")
#: the most a deterministic action (tanh units, in [-1, 1]) may differ between the device
#: and the CPU on the same observations, TF32 off: fp32 kernels round differently (other
#: summation orders, fused kernels), about 1e-6 relative per layer; 1e-4 leaves a hundred
#: times that through the encoders, far below any policy difference (TF32's 10-bit mantissa
#: alone moves actions by ~1e-3)
ACTION_TOL = 1e-4
#: what the check expects of CUDA, printed beside the comparison
DETERMINISM = ("expected on CUDA (TF32 off): the same checkpoint's deterministic actions on "
               f"the same observations within {ACTION_TOL:g} of the CPU's. Not expected: "
               "bit-equal actions across devices, equal whole-episode returns (rounding "
               "compounds over an episode), nor bit-equal CUDA training from run to run "
               "(cuDNN's and scatter's atomics add in any order)")
#: what the check imports besides mmbench (step 1 names whichever is missing)
CHECK_IMPORTS = ("mmbench.cli", "mmbench.train", "mmbench.evaluate", "mmbench.suite.cost",
                 "mujoco", "gymnasium_robotics", "stable_baselines3", "pytest")


def _mmbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mmbench.cli", *args], cwd=ROOT,
                          capture_output=True, text=True)


def tf32_off() -> None:
    """fp32 matmuls and convolutions in full precision on CUDA (``NVIDIA_TF32_OVERRIDE=0``
    does the same below torch): the equivalence checks compare against the CPU's fp32."""
    import warnings

    with warnings.catch_warnings():  # torch >= 2.9 prefers fp32_precision; both work
        warnings.simplefilter("ignore")
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
    torch.set_float32_matmul_precision("highest")


def tf32_state() -> str:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mm, conv = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    return (f"TF32: matmul {'on' if mm else 'off'}, cuDNN conv {'on' if conv else 'off'}, "
            f"float32 matmul precision {torch.get_float32_matmul_precision()}, "
            f"NVIDIA_TF32_OVERRIDE={os.environ.get('NVIDIA_TF32_OVERRIDE', 'unset')}")


def driver_version() -> str:
    """The NVIDIA driver's version (nvidia-smi, else NVML), or why there is none."""
    if not torch.cuda.is_available():
        return "none (no CUDA device)"
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip().splitlines()[0]
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        import pynvml
        pynvml.nvmlInit()
        v = pynvml.nvmlSystemGetDriverVersion()
        return v.decode() if isinstance(v, bytes) else str(v)
    except Exception as e:  # the version is information: say why it is missing
        return f"unknown ({type(e).__name__})"


def out_of_range() -> list[str]:
    """The installed versions outside pyproject.toml's ranges (mmbench runs from the tree,
    so nothing else checks them): one entry per requirement, or why none could be read."""
    import tomllib
    from importlib import metadata

    try:
        from packaging.requirements import Requirement
        from packaging.specifiers import SpecifierSet
    except ImportError:
        return []  # the check then runs unchecked (packaging is on the device's image)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    bad = []
    py = ".".join(map(str, sys.version_info[:3]))
    if py not in SpecifierSet(project["requires-python"]):
        bad.append(f"Python {py} (mmbench needs {project['requires-python']})")
    for line in project["dependencies"] + project["optional-dependencies"]["bench"]:
        req = Requirement(line)
        try:
            have = metadata.version(req.name)
        except metadata.PackageNotFoundError:
            continue  # a missing package is the import's to name
        if not req.specifier.contains(have, prereleases=True):
            bad.append(f"{req.name} {have} (mmbench needs {req.specifier})")
    return bad


def env_check(a: argparse.Namespace) -> int:
    """Step 1 of the device check: versions, then whatever would make every later step
    fail (exit 3, one line), then the one EGL probe."""
    import importlib
    import platform

    cuda = torch.cuda.is_available()
    cudnn = torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None
    print(f"Python {platform.python_version()}, numpy {np.__version__}, torch "
          f"{torch.__version__}, CUDA {torch.version.cuda or 'none (CPU build)'}, cuDNN "
          f"{cudnn or 'none'}, driver {driver_version()}, device "
          f"{torch.cuda.get_device_name(0) if cuda else 'cpu'}", flush=True)
    print(f"{tf32_state()} (the timing steps run at these defaults; steps 2 and 3 with "
          "NVIDIA_TF32_OVERRIDE=0)", flush=True)
    if a.device == "cuda" and not cuda:
        print("refused: --device cuda but torch sees no CUDA device (the check stops)")
        return 3
    bad = out_of_range()
    if bad:
        print(f"refused: outside pyproject.toml's ranges: {'; '.join(bad)} (the check stops)")
        return 3
    for mod in ("mmbench", *CHECK_IMPORTS):
        try:
            importlib.import_module(mod)
        except ImportError as e:
            missing = getattr(e, "name", None) or str(e)
            print(f"refused: import {mod} failed: no package '{missing}' ({e}); carry its "
                  "wheel (scripts/device-wheels.txt) (the check stops)")
            return 3
    # a command's options parsed (typer imports what that needs only then: pydantic,
    # which the image lacks; `--version` exits before it)
    from typer.testing import CliRunner

    from mmbench.cli import app
    from mmbench.inventory import versions
    res = CliRunner().invoke(app, ["train", "--help"])
    if res.exit_code or isinstance(res.exception, Exception):
        e = res.exception
        missing = getattr(e, "name", None) or f"{type(e).__name__}: {e}"
        print(f"refused: `mmbench train --help` failed: no package '{missing}' ({e}); carry "
              "its wheel (scripts/device-wheels.txt) (the check stops)")
        return 3
    where = {m: Path(importlib.import_module(m).__file__).parent.parent
             for m in ("mujoco", "gymnasium", "gymnasium_robotics", "stable_baselines3")}
    print(f"mmbench imports, with {', '.join(CHECK_IMPORTS)}, and parses a command; "
          + "  ".join(f"{k} {v}" for k, v in versions().items()) + "; from "
          + ", ".join(f"{m} {d}" for m, d in where.items()), flush=True)
    try:  # a child process: a GL library that hangs or crashes takes only the probe
        r = subprocess.run([sys.executable, __file__, "gl"], capture_output=True, text=True,
                           timeout=a.gl_timeout)
        lines = (r.stdout.strip() or r.stderr.strip() or f"rc {r.returncode}").splitlines()
        gl = lines[-1] if r.returncode == 0 else f"no: {lines[-1][:300]}"
    except subprocess.TimeoutExpired:
        gl = f"no: the EGL probe took over {a.gl_timeout:g} s"
    print(f"OpenGL: {gl}", flush=True)
    if a.gl_file:
        Path(a.gl_file).write_text(gl + "\n")
    return 0


def gl_renderer() -> str:
    """Which OpenGL draws MuJoCo's frames here: "ok: " and the backend and GL_RENDERER
    string, or "no: " and why no context could be made (every rendering step then skips)."""
    try:
        import mujoco

        from mmbench.render import gl_context, select_backend
        backend = select_backend()
        ctx = gl_context(16, 16)
    except Exception as e:  # BackendUnavailable, a missing libEGL...: the reason is the result
        why = (str(e).strip().splitlines() or [""])[0]
        return f"no: {type(e).__name__}: {why[:110]}{'...' if len(why) > 110 else ''}"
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
    return f"ok: {backend}: {name} ({'CPU rasteriser' if cpu else 'GPU'})"


def renders(task: str) -> bool:
    from mmbench.tasks import task_suite
    return task_suite(task) in RENDERED_SUITES


def recorded_observations(cfg, n: int) -> dict[str, np.ndarray]:
    """``n`` observations of the run's task, from seeded random actions (seed 0): the one
    batch both devices act on."""
    from mmbench.tasks import make_env
    env = make_env(cfg.task)
    rng = np.random.default_rng(0)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    seen = [obs]
    while len(seen) < n:
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
        seen.append(obs)
    env.close()
    return {k: np.stack([o[k] for o in seen]) for k in seen[0]}


def deterministic_actions(run: Path, device: str, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The final checkpoint's deterministic actions (tanh units) on ``obs``, on ``device``."""
    from mmbench.agent import build_agent, obs_to_torch
    from mmbench.config import typed
    from mmbench.evaluate import checkpoint_path, load_run
    from mmbench.io import load_torch
    from mmbench.tasks import make_env
    cfg = typed(load_run(run)["config"])
    dev = torch.device(device)
    env = make_env(cfg.task)
    agent = build_agent(cfg, env, dev, train=False)
    env.close()
    agent.load_state_dict(load_torch(checkpoint_path(run, "final"), map_location=dev)["agent"])
    with torch.inference_mode():
        feats, _ = agent.model.step(obs_to_torch(obs, dev), None, agent.model.initial_state(),
                                    evaluate=True)
        return agent.actor.deterministic(feats).cpu().numpy().astype(np.float64)


def compare_actions(run: Path, device: str, n: int) -> tuple[bool, str]:
    from mmbench.config import typed
    from mmbench.evaluate import load_run
    obs = recorded_observations(typed(load_run(run)["config"]), n)
    here, cpu = deterministic_actions(run, device, obs), deterministic_actions(run, "cpu", obs)
    gap = float(np.max(np.abs(here - cpu)))
    ok = gap <= ACTION_TOL
    return ok, (f"deterministic actions on {n} recorded observations: {device} vs cpu "
                f"{'agree' if ok else 'DIFFER'} (max |diff| {gap:.2e}, tolerance {ACTION_TOL:g})")


def loop(a: argparse.Namespace) -> int:
    import pandas as pd  # here: ``update`` does without it (0.7 s of imports)

    tf32_off()
    out = Path(a.out or tempfile.mkdtemp(prefix="device-loop-"))
    gl = a.gl or gl_renderer()
    print(f"torch {torch.__version__}, device {a.device}"
          + (f" ({torch.cuda.get_device_name()})" if a.device == "cuda" else "")
          + f"; OpenGL {gl}; {tf32_state()}", flush=True)
    if a.device != "cpu":
        print(DETERMINISM, flush=True)
    failed = 0
    for task in a.tasks.split(","):
        if renders(task) and not gl.startswith("ok"):
            print(f"{task}: skipped (it renders, and OpenGL {gl})", flush=True)
            continue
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
        print(f"{task}: trained in {t_train:.1f} s on {a.device}", flush=True)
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
            print(f"{task}: evaluated on {dev} in {time.perf_counter() - t0:.1f} s; returns "
                  f"{returns[dev].round(3)} (information)", flush=True)
        if len(returns) < len(dict.fromkeys((a.device, "cpu"))):
            continue
        ok, line = compare_actions(run, a.device, a.observations)
        failed += not ok
        print(f"{task}: {line}", flush=True)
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
            print(f"scaled_dot_product_attention kernel ({key}, {shape}), fp32: "
                  f"{sdpa_kernel(enc, x)}")
            with torch.autocast(dev.type, dtype=torch.bfloat16):
                print(f"scaled_dot_product_attention kernel ({key}, {shape}), bf16 "
                      f"autocast: {sdpa_kernel(enc, x)}")
    return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    ep = sub.add_parser("env")
    ep.add_argument("--device", default="cuda")
    ep.add_argument("--gl-file", default=None, help="where the EGL probe's line goes")
    ep.add_argument("--gl-timeout", type=float, default=15.0)
    sub.add_parser("gl")
    lp = sub.add_parser("loop")
    lp.add_argument("--device", default="cuda")
    lp.add_argument("--tasks", default="pendulum-av,mujoco/Hopper-v5,fetch/Slide-v4")
    lp.add_argument("--steps", type=int, default=300)
    lp.add_argument("--size", type=int, default=32)
    lp.add_argument("--points", type=int, default=64)
    lp.add_argument("--out", default=os.environ.get("DEVICE_LOOP_OUT"))
    lp.add_argument("--gl", default=None, help="step 1's EGL line (default: probe here)")
    lp.add_argument("--observations", type=int, default=32,
                    help="the recorded batch the devices' actions are compared on")
    up = sub.add_parser("update")
    up.add_argument("--device", default="cuda")
    up.add_argument("--task", default="fetch/Slide-v4")
    up.add_argument("--size", type=int, default=128)
    up.add_argument("--points", type=int, default=1024)
    up.add_argument("--batch", type=int, default=256)
    up.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    if a.what == "gl":
        print(gl_renderer())
        sys.exit(0)
    sys.exit({"env": env_check, "loop": loop, "update": update}[a.what](a))


if __name__ == "__main__":
    main()
