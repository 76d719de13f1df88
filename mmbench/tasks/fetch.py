"""Gymnasium-Robotics' Fetch PickAndPlace-v4 and Slide-v4 seen through RGB, depth and points.

Dynamics, actions (4-D end-effector displacement + gripper), start and goal distributions
are Gymnasium-Robotics' own envs (``gymnasium-robotics`` 1.4.2, made to construct on the
pinned mujoco by ``fetch_compat``). The observation is
``{"rgb": uint8 (3, H, W), "depth": uint8 (1, H, W), "points": float32 (N, 6)}``:

- camera: the free camera of the published runs (distance 1.5, azimuth 132, elevation -14,
  looking at (1.3, 0.75, 0.55)); the goal marker (site ``target0``) is moved to the
  episode's goal at reset, as Gymnasium-Robotics' own ``_render_callback`` does, so it is
  visible in every modality.
- RGB and depth from ONE render of that camera (``RGBDRenderer``; preset ``paper``, as
  shipped with 4x MSAA, or ``fast``); depth is metric along the optical axis, exact in both
  presets, clipped to ``depth_range`` and scaled to 0 (near) .. 255 (far).
- points: the same metric depth back-projected with the same camera (``camera_rays``) into
  the world frame, kept inside the workspace ``crop`` box, xyz + the pixel's RGB in [0, 1],
  ``points`` of them drawn without replacement by a generator derived from the episode
  seed; all-zero rows pad the cloud when fewer pixels are valid (``pointcloud.py``).
- ``info["state"]``: Gymnasium-Robotics' 25-D observation vector followed by the 3-D goal.
- reward (``reward``): ``"published"`` (the authors' code, the scale of the published
  returns): (d0 - |goal - object|) - 0.1 |object - gripper| per step, d0 the object-goal
  distance at reset; ``"paper_text"`` (the paper's wording): -|gripper - object|
  - 10 |object - goal| / d0.

Episodes are the env's 50 steps (truncation, never termination). The image, point count,
crop box, depth range, preset and reward are task parameters written with every result row.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from mmbench.render import RGBDRenderer, apply_quality, depth_to_uint8, free_camera
from mmbench.tasks import fetch_compat
from mmbench.tasks.base import RenderedTask
from mmbench.tasks.pointcloud import POINTS_TAG, sample_cloud, valid_box

#: the free camera of the published runs (the authors' code)
CAMERA = {"distance": 1.5, "azimuth": 132.0, "elevation": -14.0, "lookat": (1.3, 0.75, 0.55)}
REWARDS = ("published", "paper_text")
STATE_DIM = 25 + 3  # Gymnasium-Robotics' observation vector + the goal


@dataclass(frozen=True)
class FetchSpec:
    env_id: str
    module: str
    cls: str
    # workspace box [[xmin, ymin, zmin], [xmax, ymax, zmax]] (metres, world frame): the
    # table top (z 0.40) and the volume above it that the goal and the object can reach
    crop: tuple[tuple[float, float, float], tuple[float, float, float]]
    depth_range: tuple[float, float]
    description: str


# Depth ranges: from the camera, the table's near corner is at 0.8-1.1 m and the robot's
# base at ~2.6 m along the axis (random-action rollouts, both tasks); the floor and the sky
# beyond clip to 255.
SPECS: dict[str, FetchSpec] = {s.env_id: s for s in (
    FetchSpec("FetchPickAndPlace-v4", "gymnasium_robotics.envs.fetch.pick_and_place",
              "MujocoFetchPickAndPlaceEnv", ((1.05, 0.40, 0.40), (1.55, 1.10, 0.90)),
              (0.5, 3.0), "pick the block and place it at the goal (on the table or in the air)"),
    FetchSpec("FetchSlide-v4", "gymnasium_robotics.envs.fetch.slide", "MujocoFetchSlideEnv",
              ((0.70, 0.30, 0.40), (1.95, 1.20, 0.60)), (0.5, 3.0),
              "hit the puck so it slides to a goal beyond the arm's reach"),
)}


def _inner_class(spec: FetchSpec) -> type:
    import importlib

    fetch_compat.import_mujoco_utils()  # the package, without its stderr notice
    fetch_compat.patch()  # before the first Fetch env is built (mujoco >= 3.12)
    return getattr(importlib.import_module(spec.module), spec.cls)


class FetchRGBDP(RenderedTask):
    """A Gymnasium-Robotics Fetch env seen through RGB, depth and a point cloud."""

    spec_: FetchSpec  # set by each registered subclass
    modality_kinds = {"rgb": "rgb", "depth": "depth", "points": "points"}
    state_dim = STATE_DIM

    def __init__(self, image_size: int = 128, quality: str = "paper", points: int = 1024,
                 crop: list | None = None, depth_range: list[float] | None = None,
                 reward: str = "published", max_steps: int = 50, segmentation: bool = True,
                 render_mode: str | None = None):
        spec = self.spec_
        self.image_size = int(image_size)
        self.quality = str(quality)
        self.n_points = int(points)
        if self.n_points < 1:
            raise ValueError(f"points must be >= 1, got {points}")
        self.crop = valid_box(crop if crop is not None else spec.crop)
        dmin, dmax = (float(v) for v in (depth_range or spec.depth_range))
        if not 0.0 <= dmin < dmax:
            raise ValueError(f"depth_range must satisfy 0 <= min < max, got {[dmin, dmax]}")
        self.depth_range = (dmin, dmax)
        if reward not in REWARDS:
            raise ValueError(f"reward '{reward}'; valid choices: {', '.join(REWARDS)}")
        self.reward_kind = reward
        self.max_steps = int(max_steps)
        self.segmentation = bool(segmentation)
        self.render_mode = render_mode
        self._env = _inner_class(spec)(reward_type="dense")
        model = self._env.model
        apply_quality(model, self.quality)
        self._renderer = RGBDRenderer(model, self.image_size, self.image_size,
                                      free_camera(CAMERA["lookat"], CAMERA["distance"],
                                                  CAMERA["azimuth"], CAMERA["elevation"]))
        self._target = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "target0")
        self.task_params = {
            "env_id": spec.env_id, "image_size": self.image_size, "quality": self.quality,
            "points": self.n_points, "crop": self.crop.tolist(), "depth_range": [dmin, dmax],
            "reward": reward, "max_steps": self.max_steps, "camera": dict(CAMERA),
        }
        s, n = self.image_size, self.n_points
        lo = np.concatenate([np.minimum(self.crop[0], 0.0), np.zeros(3)]).astype(np.float32)
        hi = np.concatenate([np.maximum(self.crop[1], 0.0), np.ones(3)]).astype(np.float32)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (3, s, s), np.uint8),
            "depth": spaces.Box(0, 255, (1, s, s), np.uint8),
            # xyz bounds include 0: padding rows are all zeros (see pointcloud.py)
            "points": spaces.Box(np.broadcast_to(lo, (n, 6)), np.broadcast_to(hi, (n, 6)),
                                 dtype=np.float32),
        })
        self.action_space = self._env.action_space
        self.metadata = {"render_modes": ["rgb_array"],
                         "render_fps": int(round(1.0 / self._env.dt))}
        self._t = 0
        self._d0 = 1.0
        self._rng = np.random.default_rng(0)
        self._last_obs = None
        self._last_pixels: np.ndarray | None = None

    # -- Gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None:  # the env's own stream, itself seeded by the last seeded reset
            seed = int(self.np_random.integers(2**63))
        self._env.reset(seed=int(seed))
        self._rng = np.random.default_rng([POINTS_TAG, int(seed)])
        self._t = 0
        self._env._render_callback()  # goal marker to the goal (and mj_forward)
        obs_d = self._env._get_obs()
        grip, obj, goal = self._positions(obs_d)
        self._d0 = float(np.linalg.norm(goal - obj))
        obs, background = self._observe()
        return obs, self._info(obs_d, {}, background)

    def step(self, action):
        _, _, _, _, inner = self._env.step(np.asarray(action, np.float32))
        self._t += 1
        # mj_step leaves poses one substep behind qpos: recompute them so images, points,
        # state and reward all describe the same instant (mj_forward writes no state that
        # the next mj_step reads: the dynamics are unchanged)
        mujoco.mj_forward(self._env.model, self._env.data)
        obs_d = self._env._get_obs()
        reward = self.reward_of(*self._positions(obs_d))
        truncated = self._t >= self.max_steps
        obs, background = self._observe()
        info = self._info(obs_d, inner, background)
        return obs, reward, False, truncated, info

    def reward_of(self, grip: np.ndarray, obj: np.ndarray, goal: np.ndarray) -> float:
        """The per-step reward from the gripper, object and goal positions."""
        d_goal = float(np.linalg.norm(goal - obj))
        d_grip = float(np.linalg.norm(obj - grip))
        if self.reward_kind == "published":
            return (self._d0 - d_goal) - 0.1 * d_grip
        return -d_grip - 10.0 * d_goal / max(self._d0, 1e-6)

    # -- observation -----------------------------------------------------------------
    @staticmethod
    def _positions(obs_d: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = obs_d["observation"]
        return o[:3].copy(), o[3:6].copy(), obs_d["desired_goal"].copy()

    def _observe(self) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        if self._renderer is None:
            raise RuntimeError("the task was closed")
        rgb, depth, background = self._renderer.render(self._env.data, self.segmentation)
        origin, rays = self._renderer.camera_rays()
        cloud, self._last_pixels = sample_cloud(depth, rgb, origin, rays, self.crop,
                                                self.n_points, self._rng,
                                                far=0.99 * self._renderer.zfar)
        obs = {"rgb": np.ascontiguousarray(rgb.transpose(2, 0, 1)),
               "depth": depth_to_uint8(depth, *self.depth_range)[None],
               "points": cloud}
        self._last_obs = obs
        return obs, background

    def _info(self, obs_d: dict[str, np.ndarray], inner: dict[str, Any],
              background: np.ndarray | None) -> dict[str, Any]:
        info = {k: v for k, v in inner.items()}
        info["state"] = np.concatenate([obs_d["observation"],
                                        obs_d["desired_goal"]]).astype(np.float32)
        info["is_success"] = float(self._env._is_success(obs_d["achieved_goal"],
                                                         obs_d["desired_goal"]))
        if background is not None:
            info["background"] = {"rgb": background}
        return info


def task_class(spec: FetchSpec) -> type[FetchRGBDP]:
    name = spec.env_id.split("-")[0] + "RGBDP"
    return type(name, (FetchRGBDP,), {
        "spec_": spec, "__module__": __name__,
        "__doc__": f"{spec.env_id} ({spec.description}) seen through RGB, depth and points.",
    })


TASK_CLASSES: dict[str, type[FetchRGBDP]] = {
    "fetch/" + env_id.removeprefix("Fetch"): task_class(spec) for env_id, spec in SPECS.items()}
globals().update({cls.__name__: cls for cls in TASK_CLASSES.values()})
