"""Motion blur: the image averaged along a line of ``length`` pixels in a random direction,
as a camera moving during its exposure sees it.

The direction is drawn once per step and shared by every stacked frame and channel (a
spatial choice, as the built-in families draw theirs); the edges are extended, not wrapped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmbench.corruptions import Context, clip_to
from mmbench.plugins import Corruption


def motion_blur(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                ctx: Context) -> np.ndarray:
    length = int(params["length"])
    if length <= 1:
        return x.copy()
    angle = rng.uniform(0.0, np.pi)
    h, w = x.shape[-2:]
    pad = length
    widths = [(0, 0)] * (x.ndim - 2) + [(pad, pad), (pad, pad)]
    xp = np.pad(x.astype(np.float32), widths, mode="edge")
    acc = np.zeros(x.shape, np.float32)
    for i in range(length):
        t = i - (length - 1) / 2
        dy, dx = round(t * np.sin(angle)), round(t * np.cos(angle))
        acc += xp[..., pad + dy:pad + dy + h, pad + dx:pad + dx + w]
    return clip_to(acc / length, ctx, x.dtype)


MOTION_BLUR = Corruption(
    fn=motion_blur, kinds={"rgb", "depth"},
    description="the image averaged along a random direction (length pixels): motion blur",
    params={"length": 7}, suite_params={"pendulum": {"length": 5}},
    ranges={"length": {"ge": 1, "le": 64}})
