"""Six Gymnasium MuJoCo v5 locomotion tasks seen through synchronized RGB and depth.

Dynamics, actions, rewards, terminations and start distribution are Gymnasium's own env
(default keyword arguments). The observation is ``{"rgb": (3, H, W), "depth": (1, H, W)}``,
both uint8, of the same camera and instant (preset ``fast``: one render pass gives both;
``paper``, 4x MSAA: RGB from the multisampled pass, depth from a second, single-sampled one,
since a multisampled depth buffer reads one sub-sample):

- camera: the model's ``track`` camera (it follows the body's centre of mass from the side)
  where the model has one. Gymnasium 1.4's own default is a free camera that does not
  follow, so the body would leave the frame. InvertedPendulum has no camera and does not
  travel: it keeps Gymnasium's default free camera (azimuth 90, elevation -45, distance
  2.04, looking at the median geom position at rest).
- depth: metric distance along the optical axis, clipped to the task's ``depth_range``
  (chosen so the body always falls inside, measured on random-action rollouts) and scaled
  to 0 (near) .. 255 (far); the sky and the distant floor are 255.
- ``info["state"]``: the Gymnasium env's own observation vector (x/y position excluded, as
  by default; Ant and Humanoid include their contact-force and inertia terms), i.e. what a
  state-based SAC sees; the asymmetric critic gets the same.
- ``info["background"]["rgb"]``: True where the camera sees a plane (the floor) or no geom,
  from a second, segmentation render. ``segmentation=False`` (or setting the attribute
  between steps) skips it when no corruption needs the mask (``texture`` does): with the
  fast preset it adds 40-110% to the render time, with paper 0-20% (bench/render.py).

Episodes end on Gymnasium's termination or after ``max_steps`` steps (truncation).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from mmbench.render import RGBDRenderer, apply_quality, depth_to_uint8
from mmbench.tasks.base import RenderedTask


@dataclass(frozen=True)
class TaskSpec:
    env_id: str
    camera: str | None  # model camera name; None = Gymnasium's default free camera
    depth_range: tuple[float, float]  # metres along the optical axis
    state_dim: int
    description: str


# Depth ranges: body depths seen on random-action rollouts (4 episodes each, the track
# camera 3 m or, Humanoid, 4 m to the side): planar bodies 2.94-3.04 m, Ant 1.85-4.00 (its
# legs point at the camera when it turns), Humanoid 3.57-4.34, InvertedPendulum 1.57-2.03.
# Each range adds a margin; the floor nearest the camera is at 2.2-2.9 m.
SPECS: dict[str, TaskSpec] = {s.env_id: s for s in (
    TaskSpec("Hopper-v5", "track", (2.0, 4.0), 11, "one-legged hopper, forward speed"),
    TaskSpec("HalfCheetah-v5", "track", (2.0, 4.0), 17, "planar cheetah, forward speed"),
    TaskSpec("Ant-v5", "track", (1.5, 4.5), 105, "four-legged ant, forward speed"),
    TaskSpec("Walker2d-v5", "track", (2.0, 4.0), 17, "planar biped walker, forward speed"),
    TaskSpec("Humanoid-v5", "track", (2.5, 5.5), 348, "3D humanoid, forward speed"),
    TaskSpec("InvertedPendulum-v5", None, (1.0, 3.0), 4, "cart-pole balance, upright time"),
)}


@contextlib.contextmanager
def no_log_file() -> Iterator[None]:
    """MuJoCo writes compiler warnings (HalfCheetah's deprecated ``settotalmass``) to
    MUJOCO_LOG.TXT in the working directory; keep them on the console only."""
    cfg = mujoco.MjLogConfig.get()
    old = cfg.logto_file
    cfg.logto_file = False
    cfg.set()
    try:
        yield
    finally:
        cfg = mujoco.MjLogConfig.get()
        cfg.logto_file = old
        cfg.set()


def gymnasium_free_camera(env: Any) -> mujoco.MjvCamera:
    """The free camera Gymnasium 1.4 renders with by default (its ``OffScreenViewer``)."""
    model = env.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # the rest pose: the same view whatever the seed
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.fixedcamid = -1
    cam.lookat[:] = np.median(data.geom_xpos, axis=0)
    cam.distance = model.stat.extent
    for key, value in (env.mujoco_renderer.default_cam_config or {}).items():
        if isinstance(value, np.ndarray):
            getattr(cam, key)[:] = value
        else:
            setattr(cam, key, value)
    return cam


class MujocoRGBD(RenderedTask):
    """A Gymnasium MuJoCo env observed as RGB + depth images of one camera."""

    spec_: TaskSpec  # set by each registered subclass
    modality_kinds = {"rgb": "rgb", "depth": "depth"}

    def __init__(self, image_size: int = 84, quality: str = "paper",
                 depth_range: tuple[float, float] | list[float] | None = None,
                 max_steps: int = 1000, segmentation: bool = True,
                 render_mode: str | None = None):
        spec = self.spec_
        self.image_size = int(image_size)
        self.quality = str(quality)
        dmin, dmax = (float(v) for v in (depth_range or spec.depth_range))
        if not 0.0 <= dmin < dmax:
            raise ValueError(f"depth_range must satisfy 0 <= min < max, got {[dmin, dmax]}")
        self.depth_range = (dmin, dmax)
        self.max_steps = int(max_steps)
        self.segmentation = bool(segmentation)
        self.render_mode = render_mode
        with no_log_file():
            self._env = gym.make(spec.env_id).unwrapped
        model = self._env.model
        apply_quality(model, self.quality)
        camera = spec.camera if spec.camera is not None else gymnasium_free_camera(self._env)
        self._renderer = RGBDRenderer(model, self.image_size, self.image_size, camera)
        self._view = mujoco.MjData(model)  # what the camera sees; the env's data untouched
        self.task_params = {
            "env_id": spec.env_id, "image_size": self.image_size, "quality": self.quality,
            "depth_range": [dmin, dmax], "max_steps": self.max_steps,
            "camera": spec.camera or "gymnasium-default-free",
        }  # not ``segmentation``: it changes the cost, never the observations
        s = self.image_size
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (3, s, s), np.uint8),
            "depth": spaces.Box(0, 255, (1, s, s), np.uint8),
        })
        self.action_space = self._env.action_space
        self.state_dim = int(self._env.observation_space.shape[0])
        self.metadata = {"render_modes": ["rgb_array"],
                         "render_fps": self._env.metadata["render_fps"]}
        self._t = 0
        self._last_obs = None

    # -- Gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state, inner = self._env.reset(seed=seed, options=options)
        self._t = 0
        obs, background = self._observe()
        return obs, self._info(state, inner, background)

    def step(self, action):
        state, reward, terminated, _, inner = self._env.step(np.asarray(action, np.float32))
        self._t += 1
        truncated = self._t >= self.max_steps
        obs, background = self._observe()
        return obs, float(reward), bool(terminated), truncated, self._info(state, inner,
                                                                            background)

    # -- observation -----------------------------------------------------------------
    def _observe(self) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        if self._renderer is None:
            raise RuntimeError("the task was closed")
        model, view = self._env.model, self._view
        # mj_step leaves poses one substep behind qpos; recompute them (and the tracking
        # camera) so the images show the state in info["state"]. On a copy: Ant's and
        # Humanoid's rewards read the env's body poses before their next mj_step, so
        # refreshing the env's own MjData would change the reward Gymnasium computes.
        mujoco.mj_copyData(view, model, self._env.data)
        mujoco.mj_kinematics(model, view)
        mujoco.mj_comPos(model, view)
        mujoco.mj_camlight(model, view)
        rgb, depth, background = self._renderer.render(view, self.segmentation)
        obs = {"rgb": np.ascontiguousarray(rgb.transpose(2, 0, 1)),
               "depth": depth_to_uint8(depth, *self.depth_range)[None]}
        self._last_obs = obs
        return obs, background

    def _info(self, state: np.ndarray, inner: dict[str, Any],
              background: np.ndarray | None) -> dict[str, Any]:
        info = dict(inner)
        info["state"] = np.asarray(state, np.float32)
        if background is not None:
            info["background"] = {"rgb": background}
        return info


def task_class(spec: TaskSpec) -> type[MujocoRGBD]:
    """One subclass per env so each registered name is a plain class (picklable, named)."""
    name = spec.env_id.split("-")[0] + "RGBD"
    cls = type(name, (MujocoRGBD,), {
        "spec_": spec, "state_dim": spec.state_dim, "__module__": __name__,
        "__doc__": f"{spec.env_id} ({spec.description}) seen through RGB and depth.",
    })
    return cls


TASK_CLASSES: dict[str, type[MujocoRGBD]] = {
    f"mujoco/{env_id}": task_class(spec) for env_id, spec in SPECS.items()}
globals().update({cls.__name__: cls for cls in TASK_CLASSES.values()})
