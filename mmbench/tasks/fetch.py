"""Gymnasium-Robotics' Fetch PickAndPlace-v4 and Slide-v4 seen through RGB, depth and points.

Dynamics, actions (4-D end-effector displacement + gripper), start and goal distributions
are Gymnasium-Robotics' own envs (``gymnasium-robotics`` 1.4.2, made to construct on the
pinned mujoco by ``fetch_compat``). The observation is
``{"rgb": uint8 (3, H, W), "depth": uint8 (1, H, W), "points": float32 (N, 6)}``:

- camera: the free camera of the published runs (distance 1.5, azimuth 132, elevation -14,
  looking at (1.3, 0.75, 0.55)); the goal marker (site ``target0``) is moved to the
  episode's goal at reset, as Gymnasium-Robotics' own ``_render_callback`` does, so it is
  visible in every modality.
- RGB and depth of ONE camera and one scene (``RGBDRenderer``): preset ``fast`` reads both
  from one pass; preset ``paper`` (as shipped, 4x MSAA) takes RGB from the multisampled
  pass and depth from a second, single-sampled pass (one MSAA sub-sample is not a depth:
  ``render.py``). A segmentation-id pass is added when the cloud's selection needs the
  ids (``points_select`` other than ``workspace``) or ``texture`` needs the background.
  Depth is metric along the optical axis, exact in both presets, clipped to
  ``depth_range`` and scaled to 0 (near) .. 255 (far).
- the mocap target's translucent boxes (body ``robot0:mocap``) are hidden (alpha 0, so
  MuJoCo leaves them out of the scene): transparent geoms write no depth, so as shipped
  they were a cue to the commanded target in RGB only; now all three modalities see the
  same scene.
- points: the same metric depth back-projected with the same camera (``camera_rays``) into
  the world frame, xyz + the pixel's RGB in [0, 1], kept inside the workspace ``crop`` box
  and chosen by ``points_select`` (``POINTS_SELECT``; the object, goal and robot pixels by
  default, the authors' selection); ``points`` of them drawn without replacement by a
  generator derived from the episode seed; all-zero rows pad the cloud when fewer pixels
  are valid (``pointcloud.py``). The crop's floor is ``TABLE_MARGIN`` below the table top
  (z = 0.40), so the table is kept (``workspace``) or removed (the others) as a whole,
  never by the rounding of back-projected depth (table pixels land at 0.4 +- 1e-6).
- the valid box of the points (``valid_bounds``) is the crop box per axis and [0, 1] for
  the colour: gaussian noise clips to it and salt-and-pepper's extremes are its faces
  (the observation space also admits the all-zero padding rows).
- dynamics: exactly Gymnasium-Robotics' (``tests/test_fetch_fidelity.py`` steps the plain
  env beside the task: qpos, qvel, mocap and goal equal). Images, points, state and reward
  are computed on a copy of the simulator state brought up to date by ``mj_forward``
  (``mj_step`` leaves poses one substep behind qpos), never on the env's own ``MjData``:
  the next step's ``mocap_set_action`` reads ``data.xpos``, so a forward there moved the
  gripper by up to 6 mm over 50 steps on PickAndPlace.
- ``info["state"]``: Gymnasium-Robotics' 25-D observation vector followed by the 3-D goal.
- reward (``reward``): ``"published"`` (the authors' code, the scale of the published
  returns): (d0 - |goal - object|) - 0.1 |object - gripper| per step, d0 the object-goal
  distance at reset; ``"paper_text"`` (the paper's wording): -|gripper - object|
  - 10 |object - goal| / max(d0, ``d0_floor``). PickAndPlace draws d0 as small as 0.007 m
  (1000 resets), where 10 / d0 turns a 1 cm slip into -14 per step: the floor (5 cm by
  default, two block widths) bounds that term; ``published`` does not divide by d0.

Episodes are the env's 50 steps (truncation, never termination). The image, point count,
point selection, crop box, depth range, preset, reward and d0 floor are task parameters
written with every result row.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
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
#: the table top's height in both models (body table0 at z 0.2, half-height 0.2)
TABLE_TOP = 0.40
#: the crop's floor lies this far below the table top: back-projected table pixels scatter
#: by ~1e-6 m around 0.40, so a floor at exactly 0.40 kept a random ~60% of them, in stripes
TABLE_MARGIN = 0.01
#: every side face of a crop box lies at least this far inside the table top's edges, so
#: the table's side faces (which the lowered floor would otherwise bring into the box) are
#: outside it whole: a crop face on a table face kept a random ~half of its pixels, by the
#: ~1e-6 m rounding of back-projection (issue 38). The top is cut by a straight line there.
TABLE_FACE_MARGIN = 0.01
#: ``points_select``: which pixels of the crop box make up the cloud
#:   objects   - the object, the goal marker and the robot (the authors' selection, from
#:               MuJoCo's segmentation ids, so lighting and colours cannot change it)
#:   workspace - every surface in the crop box, table top included
#: (A third, "the box without the table", would be ``objects`` pixel for pixel: inside the
#: crop box the robot, the object and the goal are the only other surfaces.)
POINTS_SELECT = ("objects", "workspace")
#: pixel classes of the segmentation pass (``FetchRenderer.labels``)
NONE, TABLE, OBJECT, GOAL, ROBOT, OTHER = range(6)
CLASS_NAMES = ("none", "table", "object", "goal", "robot", "other")
#: classes each selection keeps (None: no class test)
SELECT_CLASSES: dict[str, tuple[int, ...] | None] = {"objects": (OBJECT, GOAL, ROBOT),
                                                     "workspace": None}


@dataclass(frozen=True)
class FetchSpec:
    env_id: str
    module: str
    cls: str
    # workspace box [[xmin, ymin, zmin], [xmax, ymax, zmax]] (metres, world frame): the
    # table top (z 0.40, the floor TABLE_MARGIN below it) less a TABLE_FACE_MARGIN rim, and
    # the volume above it that the goal and the object can reach
    crop: tuple[tuple[float, float, float], tuple[float, float, float]]
    depth_range: tuple[float, float]
    description: str


# Depth ranges: from the camera, the table's near corner is at 0.8-1.1 m and the robot's
# base at ~2.6 m along the axis (random-action rollouts, both tasks); the floor and the sky
# beyond clip to 255.
SPECS: dict[str, FetchSpec] = {s.env_id: s for s in (
    FetchSpec("FetchPickAndPlace-v4", "gymnasium_robotics.envs.fetch.pick_and_place",
              "MujocoFetchPickAndPlaceEnv",
              ((1.06, 0.41, TABLE_TOP - TABLE_MARGIN), (1.54, 1.09, 0.90)),
              (0.5, 3.0), "pick the block and place it at the goal (on the table or in the air)"),
    FetchSpec("FetchSlide-v4", "gymnasium_robotics.envs.fetch.slide", "MujocoFetchSlideEnv",
              ((0.71, 0.32, TABLE_TOP - TABLE_MARGIN), (1.93, 1.19, 0.60)), (0.5, 3.0),
              "hit the puck so it slides to a goal beyond the arm's reach"),
)}


def _inner_class(spec: FetchSpec) -> type:
    import importlib

    fetch_compat.import_mujoco_utils()  # the package, without its stderr notice
    fetch_compat.patch()  # normally already applied by ``import mmbench``; idempotent
    return getattr(importlib.import_module(spec.module), spec.cls)


def _body_name(model: mujoco.MjModel, body: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(body)) or ""


def mocap_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms of the mocap target (body ``robot0:mocap``)."""
    return np.flatnonzero([_body_name(model, b) == "robot0:mocap" for b in model.geom_bodyid])


def geom_classes(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """``(per geom, per site)`` pixel class (``TABLE``, ``OBJECT``, ``GOAL``, ``ROBOT``,
    ``OTHER``), by body and site name: what the ``objects`` selection keeps."""
    geoms = np.full(model.ngeom, OTHER, np.int8)
    for g, b in enumerate(model.geom_bodyid):
        name = _body_name(model, b)
        if name == "table0":
            geoms[g] = TABLE
        elif name == "object0":
            geoms[g] = OBJECT
        elif name.startswith("robot0:") and name != "robot0:mocap":
            geoms[g] = ROBOT
    sites = np.full(model.nsite, OTHER, np.int8)
    for i in range(model.nsite):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, i)
        sites[i] = {"target0": GOAL, "object0": OBJECT}.get(name, OTHER)
    return geoms, sites


class FetchRenderer(RGBDRenderer):
    """``RGBDRenderer`` plus a per-pixel class map from MuJoCo's segmentation ids.

    One id pass gives both the class map (what the cloud keeps) and the background mask
    (``texture``), drawn on the single-sampled context when there is one (MSAA would blend
    id colours at silhouettes). When the model multisamples (preset ``paper``) and
    ``want_ids`` is set, that id pass *is* the depth pass: depth and ids are read from one
    single-sampled segmentation render (the same geometry; only the sky differs, at the
    far plane instead of the skybox, beyond every depth range and crop), so the ids cost
    no pass of their own. Without MSAA the ids are one pass after the RGB + depth pass."""

    def __init__(self, model: mujoco.MjModel, *args: Any, **kwargs: Any):
        super().__init__(model, *args, **kwargs)
        self._geom_class, self._site_class = geom_classes(model)
        #: read the ids with the depth when the depth has a pass of its own
        self.want_ids = False
        self._ids_fresh = False

    def render(self, data: mujoco.MjData, segmentation: bool = False
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        self._ids_fresh = False
        return super().render(data, segmentation)

    def _depth_pass(self) -> None:
        if not self.want_ids:
            super()._depth_pass()
            return
        with self._segment_flags():
            self._draw(self._exact)
            mujoco.mjr_readPixels(self._seg, self._zbuf, self._rect, self._exact)
        self._ids_fresh = True

    @contextlib.contextmanager
    def _segment_flags(self) -> Iterator[None]:
        flags = self.scene.flags
        seg, idc = mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR
        flags[seg], flags[idc] = 1, 1
        try:
            yield
        finally:
            flags[seg], flags[idc] = 0, 0

    def labels(self) -> tuple[np.ndarray, np.ndarray]:
        """``(class (H, W) int8, background (H, W) bool)`` of the scene of the last render."""
        if not self._ids_fresh:
            con = self._exact if self._exact is not None else self._con
            with self._segment_flags():
                self._draw(con)
                mujoco.mjr_readPixels(self._seg, None, self._rect, con)
            self._ids_fresh = True
        ngeom = self.scene.ngeom
        # lut[segid + 1]; slot 0 is nothing (the sky), the last catches unknown colours
        cls = np.full(ngeom + 2, NONE, np.int8)
        bg = np.zeros(ngeom + 2, bool)
        bg[0] = True  # nothing drawn: the sky
        for i in range(ngeom):
            g = self.scene.geoms[i]
            if g.segid < 0:
                continue
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                cls[g.segid + 1] = self._geom_class[g.objid]
                bg[g.segid + 1] = bool(self._plane[g.objid])
            elif g.objtype == mujoco.mjtObj.mjOBJ_SITE:
                cls[g.segid + 1] = self._site_class[g.objid]
            else:
                cls[g.segid + 1] = OTHER
        px = self._seg[::-1].astype(np.int32)
        ids = np.minimum(px[..., 0] | (px[..., 1] << 8) | (px[..., 2] << 16), ngeom + 1)
        return cls[ids], bg[ids]


class FetchRGBDP(RenderedTask):
    """A Gymnasium-Robotics Fetch env seen through RGB, depth and a point cloud."""

    spec_: FetchSpec  # set by each registered subclass
    modality_kinds = {"rgb": "rgb", "depth": "depth", "points": "points"}
    state_dim = STATE_DIM

    def __init__(self, image_size: int = 128, quality: str = "paper", points: int = 1024,
                 points_select: str = "objects", crop: list | None = None,
                 depth_range: list[float] | None = None, reward: str = "published",
                 d0_floor: float = 0.05, max_steps: int = 50, segmentation: bool = True,
                 render_mode: str | None = None):
        spec = self.spec_
        self._set_params(image_size, quality, points, points_select, crop, depth_range,
                         reward, d0_floor, max_steps)
        self.segmentation = bool(segmentation)
        self.render_mode = render_mode
        self._env = _inner_class(spec)(reward_type="dense")
        model = self._env.model
        apply_quality(model, self.quality)
        model.geom_rgba[mocap_geoms(model), 3] = 0.0  # out of the scene: RGB as depth sees it
        self._renderer = FetchRenderer(model, self.image_size, self.image_size,
                                       free_camera(CAMERA["lookat"], CAMERA["distance"],
                                                   CAMERA["azimuth"], CAMERA["elevation"]))
        #: the state that images, points, obs and reward are computed on: a copy of the
        #: env's, forwarded (a forward on the env's own data would change the dynamics)
        self._view = mujoco.MjData(model)
        self._target = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "target0")
        self.task_params = {
            "env_id": spec.env_id, "image_size": self.image_size, "quality": self.quality,
            "points": self.n_points, "points_select": self.points_select,
            "crop": self.crop.tolist(), "depth_range": list(self.depth_range),
            "reward": self.reward_kind, "d0_floor": self.d0_floor,
            "max_steps": self.max_steps, "camera": dict(CAMERA),
        }
        self.observation_space = self._observation_space()
        self.action_space = self._env.action_space
        self.metadata = {"render_modes": ["rgb_array"],
                         "render_fps": int(round(1.0 / self._env.dt))}
        self._t = 0
        self._d0 = 1.0
        self._rng = np.random.default_rng(0)
        self._last_obs = None
        self._last_pixels: np.ndarray | None = None
        self._last_labels: np.ndarray | None = None

    def _set_params(self, image_size: int, quality: str, points: int, points_select: str,
                    crop: list | None, depth_range: list[float] | None, reward: str,
                    d0_floor: float, max_steps: int) -> None:
        """The task's parameters, each checked (one line naming it) before any render."""
        self.image_size = int(image_size)
        self.quality = str(quality)
        self.n_points = int(points)
        if self.n_points < 1:
            raise ValueError(f"points must be >= 1, got {points}")
        if points_select not in POINTS_SELECT:
            raise ValueError(f"points_select '{points_select}'; valid choices: "
                             f"{', '.join(POINTS_SELECT)}")
        self.points_select = points_select
        self.crop = valid_box(crop if crop is not None else self.spec_.crop)
        dmin, dmax = (float(v) for v in (depth_range or self.spec_.depth_range))
        if not 0.0 <= dmin < dmax:
            raise ValueError(f"depth_range must satisfy 0 <= min < max, got {[dmin, dmax]}")
        self.depth_range = (dmin, dmax)
        if reward not in REWARDS:
            raise ValueError(f"reward '{reward}'; valid choices: {', '.join(REWARDS)}")
        self.reward_kind = reward
        if not float(d0_floor) > 0.0:
            raise ValueError(f"d0_floor {d0_floor}: must be > 0 (metres; paper_text divides "
                             "by max(d0, d0_floor))")
        self.d0_floor = float(d0_floor)
        self.max_steps = int(max_steps)

    def _observation_space(self) -> spaces.Dict:
        s, n = self.image_size, self.n_points
        lo = np.concatenate([np.minimum(self.crop[0], 0.0), np.zeros(3)]).astype(np.float32)
        hi = np.concatenate([np.maximum(self.crop[1], 0.0), np.ones(3)]).astype(np.float32)
        return spaces.Dict({
            "rgb": spaces.Box(0, 255, (3, s, s), np.uint8),
            "depth": spaces.Box(0, 255, (1, s, s), np.uint8),
            # xyz bounds include 0: padding rows are all zeros (see pointcloud.py); the
            # points' own valid box is ``valid_bounds("points")``, the crop box
            "points": spaces.Box(np.broadcast_to(lo, (n, 6)), np.broadcast_to(hi, (n, 6)),
                                 dtype=np.float32),
        })

    def valid_bounds(self, key: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The range a modality's real values lie in, where it is narrower than the
        observation space: for points, the crop box (xyz) and [0, 1] (colour), per column.
        The space's xyz bounds also admit 0 for the padding rows, so clipping noise to them
        would let z fall below the table and salt-and-pepper send points to the origin."""
        if key != "points":
            return None
        lo = np.concatenate([self.crop[0], np.zeros(3)]).astype(np.float32)
        hi = np.concatenate([self.crop[1], np.ones(3)]).astype(np.float32)
        return lo, hi

    # -- Gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None:  # the env's own stream, itself seeded by the last seeded reset
            seed = int(self.np_random.integers(2**63))
        self._env.reset(seed=int(seed))
        self._rng = np.random.default_rng([POINTS_TAG, int(seed)])
        self._t = 0
        self._place_goal_marker()
        obs_d = self._sync()
        grip, obj, goal = self._positions(obs_d)
        self._d0 = float(np.linalg.norm(goal - obj))
        obs, background = self._observe()
        return obs, self._info(obs_d, {}, background)

    def step(self, action):
        _, _, _, _, inner = self._env.step(np.asarray(action, np.float32))
        self._t += 1
        obs_d = self._sync()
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
        return -d_grip - 10.0 * d_goal / max(self._d0, self.d0_floor)

    # -- observation -----------------------------------------------------------------
    def _place_goal_marker(self) -> None:
        """Site ``target0`` to the goal, as the env's ``_render_callback`` does, but without
        its ``mj_forward`` on the env's data (a model change only; ``_sync`` forwards)."""
        env = self._env
        offset = env.data.site_xpos[0] - env.model.site_pos[0]
        env.model.site_pos[self._target] = env.goal - offset

    def _sync(self) -> dict[str, np.ndarray]:
        """Copy the env's state into the view, forward it, and read the env's observation
        dict from it. ``mj_step`` leaves poses one substep behind qpos; the forward makes
        images, points, state and reward describe the same instant, on a copy, because
        the env's next ``mocap_set_action`` reads its ``data.xpos``."""
        env = self._env
        mujoco.mj_copyData(self._view, env.model, env.data)
        mujoco.mj_forward(env.model, self._view)
        real = env.data
        env.data = self._view  # _get_obs reads self.data; the env's own data is untouched
        try:
            return env._get_obs()
        finally:
            env.data = real

    @staticmethod
    def _positions(obs_d: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = obs_d["observation"]
        return o[:3].copy(), o[3:6].copy(), obs_d["desired_goal"].copy()

    def _observe(self) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        if self._renderer is None:
            raise RuntimeError("the task was closed")
        keep = SELECT_CLASSES[self.points_select]
        ids = keep is not None or self.segmentation
        self._renderer.want_ids = ids  # paper preset: read with the depth, no extra pass
        rgb, depth, _ = self._renderer.render(self._view, False)
        background = None
        labels = None
        if ids:
            labels, bg = self._renderer.labels()
            background = bg if self.segmentation else None
        self._last_labels = labels
        allowed = None if keep is None else np.isin(labels, keep).reshape(-1)
        origin, rays = self._renderer.camera_rays()
        cloud, self._last_pixels = sample_cloud(depth, rgb, origin, rays, self.crop,
                                                self.n_points, self._rng,
                                                far=0.99 * self._renderer.zfar,
                                                allowed=allowed)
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
