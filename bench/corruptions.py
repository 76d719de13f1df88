"""How much a corruption costs next to rendering the frame it corrupts.

For every family and for 84x84 (MuJoCo suite parameters) and 128x128 (Fetch suite
parameters) RGB frame stacks of 3, the median time of one call on one step's stacked
observation (3 frames), the same per frame, and the pendulum-av draw of ONE frame at that
size. The honest comparison is per env step: one step renders one new frame and corrupts
the whole stack, so ``step/draw`` divides the stack's corruption time by one draw.

The pendulum draw (two cv2 lines and circles) is the cheapest renderer in mmbench; a
MuJoCo frame with shadows, reflections and MSAA off costs ~1-3 ms at 84x84 and a Fetch
frame ~3.5 ms at 128x128 on these machines (shared/MEASURED.md), so ``step/mujoco``
uses 1 ms, the cheapest MuJoCo frame measured.

    python bench/corruptions.py [--repeats 300]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mmbench.corruptions import CORRUPTIONS, Context, compact_bounds, params_for
from mmbench.corruptions.bank import HallucinationBank
from mmbench.tasks import make_task
from mmbench.wrappers import stream_rng

MUJOCO_FRAME_MS = 1.0  # cheapest fast-render MuJoCo frame at 84x84 (shared/MEASURED.md)
SIZES = ((84, "mujoco"), (128, "fetch"))


def median_ms(fn: Callable[[int], object], repeats: int) -> float:
    fn(0)  # warm caches (textures, lookup tables) outside the timing
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def bench_size(size: int, suite: str, repeats: int) -> list[tuple[str, float, float]]:
    env = make_task("pendulum-av", {"image_size": size})
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, _, _, _, info = env.step(rng.uniform(-2, 2, size=1).astype(np.float32))
    draw_ms = median_ms(lambda i: env.unwrapped._draw(), repeats)
    x = obs["image"]
    space = env.observation_space["image"]
    bank = HallucinationBank(capacity=200).warmup(
        make_task("pendulum-av", {"image_size": size}), episodes=2, seed=1, max_steps=50)
    bank.begin_episode(0)
    rngs = [stream_rng(0, 0, i) for i in range(repeats)]
    rows = []
    for entry in CORRUPTIONS:
        fam = entry.obj
        if not fam.applies_to("rgb"):
            continue
        params = params_for(suite, entry.name)
        ctx = Context(kind="rgb", low=compact_bounds(space.low), high=compact_bounds(space.high),
                      background=info["background"]["image"], bank=bank, key="image",
                      extra={"episode": 0})
        ms = median_ms(lambda i, f=fam, p=params, c=ctx: f(x, p, rngs[i], c), repeats)
        rows.append((entry.name, ms, draw_ms))
    rows.append(("(stream_rng per step)", median_ms(lambda i: stream_rng(0, 0, i), repeats),
                 draw_ms))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args()
    head = (f"{'family':<22} {'size':>7} {'suite':<6} {'ms/step':>8} {'ms/frame':>8} "
            f"{'draw ms':>8} {'frame/draw':>10} {'step/draw':>9} {'step/mujoco':>11}")
    print("one step = one stacked RGB observation of 3 frames; draw = one pendulum-av frame")
    print(head)
    print("-" * len(head))
    slower = []
    for size, suite in SIZES:
        for name, ms, draw in bench_size(size, suite, args.repeats):
            print(f"{name:<22} {f'{size}x{size}':>7} {suite:<6} {ms:8.3f} {ms / 3:8.3f} "
                  f"{draw:8.3f} {ms / 3 / draw:10.2f} {ms / draw:9.2f} "
                  f"{ms / MUJOCO_FRAME_MS:11.2f}")
            if ms > draw and not name.startswith("("):
                slower.append(f"{name}@{size}")
    print(f"\nstep/mujoco: against {MUJOCO_FRAME_MS:g} ms, the cheapest MuJoCo fast-render frame "
          "at 84x84 (1-3 ms; Fetch 128x128 ~3.5 ms)")
    if slower:
        print("slower per step than drawing one pendulum frame: " + ", ".join(slower))
    else:
        print("every family is faster per step than drawing one pendulum frame")


if __name__ == "__main__":
    main()
