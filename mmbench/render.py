"""Headless MuJoCo rendering: GL backend selection and a one-pass RGB + depth renderer.

Backend: ``MUJOCO_GL`` when set; otherwise EGL, then OSMesa, each tried by creating a tiny
context in a child process. PyOpenGL fixes its platform at its first import, so a failed
in-process attempt would poison the fallback; the child keeps this process clean. The
choice is exported (``MUJOCO_GL``, ``PYOPENGL_PLATFORM``) so later children skip the probe.

``RGBDRenderer`` owns an ``MjrContext`` in its thread's shared GL context
(``shared_context``) and reads colour and depth with one ``mjr_render`` + one
``mjr_readPixels``: two renders (``mujoco.Renderer`` with depth enabled, Gymnasium's
``rgb_array`` then ``depth_array``) cost 1.6-1.9x (bench/render.py).
The background segmentation is a second render and therefore optional.

Depth is exact in both presets. With multisampling (the ``paper`` preset's 4x MSAA)
``mjr_readPixels`` resolves the multisample depth buffer by a blit that keeps ONE
sub-sample per pixel: floor depth then comes from a point shifted from the pixel centre
(off by a median 3.3 cm on the MuJoCo tasks at 84x84) and silhouette pixels take the depth
of whatever that sub-sample hit (up to 137 m off before clipping). So when the model
multisamples, the renderer keeps a second ``MjrContext`` without MSAA (and without a
shadow map) in the same GL context: RGB comes from the multisampled pass as shipped, depth
from a plain pass of the same scene with shadows and reflections off (they change colour
only); the segmentation colours are read from that context too (MSAA would blend the id
colours at silhouettes). The extra pass costs about one ``fast`` render. Without MSAA
(``fast``) RGB and depth come from one pass as before. ``camera_rays`` gives every
pixel's ray in the world frame for the camera of the last render, so depth can be
back-projected with the camera that made it.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import mujoco
import numpy as np

#: headless backends tried in order when ``MUJOCO_GL`` is unset
HEADLESS = ("egl", "osmesa")
#: Debian packages that provide each backend (Mesa's software llvmpipe is enough)
DEBIAN_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}
QUALITIES = ("paper", "fast")

_PROBE = ("import mujoco.{b} as m; c = m.GLContext(8, 8); c.make_current(); "
          "from OpenGL import GL; assert GL.glGetString(GL.GL_VERSION); c.free()")
_lock = threading.Lock()
_backend: str | None = None
_live: weakref.WeakSet[RGBDRenderer] = weakref.WeakSet()
#: each thread's GL context, shared by the renderers made on that thread (``shared_context``)
_per_thread = threading.local()
_shared: list[Any] = []


class BackendUnavailable(RuntimeError):
    """No headless OpenGL backend works; the message names the packages to install."""


def _install_hint() -> str:
    return ("install the Debian packages for EGL (apt-get install "
            f"{DEBIAN_PACKAGES['egl']}) or OSMesa (apt-get install {DEBIAN_PACKAGES['osmesa']}), "
            "or set MUJOCO_GL to a backend that works here")


def _probe(backend: str) -> str | None:
    """None when a context of ``backend`` can be created in a child process, else why not."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE.format(b=backend)], env=env,
                              capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        return str(err)
    if proc.returncode == 0:
        return None
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {proc.returncode}"


def select_backend() -> str:
    """The GL backend for this process (cached); sets the environment before GL is loaded."""
    global _backend
    with _lock:
        if _backend is not None:
            return _backend
        chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
        if not chosen:
            platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
            candidates = [platform] if platform in HEADLESS else list(HEADLESS)
            errors = {}
            for name in candidates:
                why = _probe(name)
                if why is None:
                    chosen = name
                    break
                errors[name] = why
            if not chosen:
                tried = "; ".join(f"{k}: {v}" for k, v in errors.items())
                raise BackendUnavailable(f"no headless OpenGL backend works ({tried}); "
                                         + _install_hint())
            os.environ["MUJOCO_GL"] = chosen
        if chosen in HEADLESS:
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
        _backend = chosen
        return chosen


def gl_context(width: int, height: int, light: bool = False) -> Any:
    """A new offscreen GL context of the selected backend (a ``mujoco.*.GLContext``).

    The backend module is imported directly: ``mujoco.GLContext`` was bound when mujoco was
    first imported, possibly before ``MUJOCO_GL`` was set. ``light``: see ``_rasterizer``.
    """
    backend = select_backend()
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        with _rasterizer(light):
            return GLContext(width, height)
    except Exception as err:  # ImportError, GLError, AttributeError from a missing library
        raise BackendUnavailable(f"cannot create an OpenGL context with MUJOCO_GL={backend} "
                                 f"({type(err).__name__}: {err}); " + _install_hint()) from err


def shared_context(width: int, height: int, light: bool = False) -> Any:
    """The calling thread's GL context, made by its first renderer and shared by every
    renderer made on this thread after it.

    Why: on Mesa's llvmpipe the first ``MjrContext`` of a GL context costs ~200 ms (the
    context compiles its shaders), a later one in the same context ~6 ms, so a context per
    renderer made building an env 0.2 s, most of an evaluation cell's set-up. Each renderer
    keeps its own ``MjrContext`` (offscreen buffers, textures) and binds it at every render:
    the pixels are those of a context each, bit for bit (tests/test_mujoco.py). A renderer
    renders on the thread that made it, as before (a context is current on one thread at a
    time). ``light`` (see ``_rasterizer``) counts where this makes the process's first
    context."""
    pid, ctx = getattr(_per_thread, "context", (None, None))
    if ctx is None or pid != os.getpid():  # a forked child makes its own
        ctx = gl_context(width, height, light=light)
        _per_thread.context = (os.getpid(), ctx)
        with _lock:
            _shared.append(ctx)
    return ctx


@contextmanager
def _rasterizer(light: bool) -> Iterator[None]:
    """Mesa's software renderer (llvmpipe) on the calling thread for a light frame.

    llvmpipe hands each frame to rasterizer threads, one per core by default. A frame
    without MSAA or a shadow map (the ``fast`` preset) costs about a millisecond, less than
    the hand-offs: on the calling thread (``LP_NUM_THREADS=0``) raw stepping is 1.22x
    faster for Hopper at 32x32, 1.15x at 84x84 and 1.08x for Fetch Slide at 32x32, the
    pixels the same bit for bit (``bench/render.py --threads``, 2 vCPUs). A ``paper`` frame
    (4x MSAA, a 4096^2 shadow map) runs 0.73x on the calling thread, so it keeps the
    threads. The variable is read when llvmpipe's screen is made (EGL: the process's first
    context); it is set only around the context's creation and only where the user has not
    set it, so child processes inherit nothing. A GPU driver ignores it."""
    if not light or "LP_NUM_THREADS" in os.environ:
        yield
        return
    os.environ["LP_NUM_THREADS"] = "0"
    try:
        yield
    finally:
        os.environ.pop("LP_NUM_THREADS", None)


def apply_quality(model: mujoco.MjModel, quality: str) -> None:
    """Render preset, applied before the first render (MSAA is fixed at context creation).

    ``paper``: the model as shipped (4096^2 shadow map, reflective floor, 4x MSAA), as the
    paper's images were. ``fast``: no shadows, reflections or multisampling, much faster
    on llvmpipe (bench/render.py); the shadow map is also dropped since nothing casts into
    it, and floor planes are drawn with a render grid of at least 1 m instead of e.g.
    Hopper's 0.125 m (160^2 quads lit per vertex: 3x the frame time, images within 1 grey
    level; a plane's third size only sets this grid, collisions ignore it).
    """
    if quality not in QUALITIES:
        raise ValueError(f"unknown quality '{quality}'; valid choices: {', '.join(QUALITIES)}")
    if quality == "fast":
        model.light_castshadow[:] = 0
        model.mat_reflectance[:] = 0
        model.vis.quality.offsamples = 0
        model.vis.quality.shadowsize = 0
        plane = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
        grid = model.geom_size[plane, 2]
        model.geom_size[plane, 2] = np.where((grid > 0) & (grid < 1.0), 1.0, grid)


def depth_to_uint8(depth: np.ndarray, dmin: float, dmax: float) -> np.ndarray:
    """Metric depth clipped to [dmin, dmax], mapped linearly to 0 (near) .. 255 (far)."""
    scaled = (np.clip(depth, dmin, dmax) - dmin) * (255.0 / (dmax - dmin))
    return np.rint(scaled).astype(np.uint8)


def free_camera(lookat: tuple[float, float, float] | np.ndarray, distance: float,
                azimuth: float, elevation: float) -> mujoco.MjvCamera:
    """A free camera (``mjCAMERA_FREE``) looking at ``lookat`` from ``distance`` metres at
    ``azimuth`` / ``elevation`` degrees, as Gymnasium's ``default_camera_config`` sets it."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.fixedcamid = -1
    cam.lookat[:] = np.asarray(lookat, np.float64)
    cam.distance = float(distance)
    cam.azimuth = float(azimuth)
    cam.elevation = float(elevation)
    return cam


class RGBDRenderer:
    """Offscreen renderer of one model: RGB and metric depth from a single render pass.

    ``camera``: a model camera name or id (rendered as a fixed camera, which also covers the
    tracking modes), or a ready ``mujoco.MjvCamera`` (e.g. a free camera).
    ``exact_depth=False`` keeps the single multisampled pass, depth read from one MSAA
    sub-sample (the behaviour before the fix; for benchmarks and tests only).
    Images come back top row first (OpenGL's origin is bottom-left).
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int,
                 camera: str | int | mujoco.MjvCamera = -1, max_geom: int = 1000,
                 exact_depth: bool = True):
        self.model = model
        self.width, self.height = int(width), int(height)
        vis = model.vis.global_
        vis.offwidth = max(vis.offwidth, self.width)  # the offscreen buffer must hold the image
        vis.offheight = max(vis.offheight, self.height)
        light = model.vis.quality.offsamples == 0 and model.vis.quality.shadowsize == 0
        self._gl = shared_context(self.width, self.height, light=light)
        self._gl.make_current()
        self._con: mujoco.MjrContext | None = self._context()
        #: a context without MSAA for exact depth (and segmentation ids) when the model
        #: multisamples; None when the main context is already single-sampled
        self._exact: mujoco.MjrContext | None = None
        if model.vis.quality.offsamples > 0 and exact_depth:
            q = model.vis.quality
            saved = (q.offsamples, q.shadowsize)
            q.offsamples, q.shadowsize = 0, 0  # read when the context is made
            try:
                self._exact = self._context()
            finally:
                q.offsamples, q.shadowsize = saved
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self.cam = self._camera(camera)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        extent = model.stat.extent
        self.znear = float(model.vis.map.znear * extent)
        self.zfar = float(model.vis.map.zfar * extent)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._zbuf = np.empty((self.height, self.width), np.float32)
        self._seg = np.empty((self.height, self.width, 3), np.uint8)
        self._plane = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
        self._rays: tuple[tuple[float, ...], np.ndarray, np.ndarray] | None = None
        _live.add(self)

    def _context(self) -> mujoco.MjrContext:
        con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        if con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
            raise BackendUnavailable("the OpenGL context has no offscreen framebuffer")
        return con

    @property
    def exact_depth_pass(self) -> bool:
        """Whether depth comes from a second, single-sampled pass (the model multisamples)."""
        return self._exact is not None

    def _camera(self, camera: str | int | mujoco.MjvCamera) -> mujoco.MjvCamera:
        if isinstance(camera, mujoco.MjvCamera):
            return camera
        cam = mujoco.MjvCamera()
        cid = camera
        if isinstance(camera, str):
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cid < 0:
                raise ValueError(f"the model has no camera '{camera}'")
        if cid >= 0:
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = int(cid)
        else:
            mujoco.mjv_defaultFreeCamera(self.model, cam)
        return cam

    def render(self, data: mujoco.MjData, segmentation: bool = False
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(rgb (H, W, 3) uint8, depth (H, W) float32 metres, background (H, W) bool | None)``.

        Depth is the distance along the optical axis, exact in both presets (from a
        single-sampled pass, see the module docstring); background (only with
        ``segmentation``, one more render) is True where no geom or a plane is seen.
        """
        if self._con is None:
            raise RuntimeError("render called after close")
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self.opt, self._pert, self.cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        self._draw(self._con)
        if self._exact is None:  # single-sampled: RGB and depth from the same pass
            mujoco.mjr_readPixels(self._rgb, self._zbuf, self._rect, self._con)
            background = self._background(self._con) if segmentation else None
        else:  # RGB as shipped (MSAA); depth and ids from the single-sampled context
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
            self._depth_pass()
            background = self._background(self._exact) if segmentation else None
        rgb = self._rgb[::-1].copy()
        z = self._zbuf[::-1].astype(np.float64)
        n, f = self.znear, self.zfar
        depth = (n / (1.0 - z * (1.0 - n / f))).astype(np.float32)
        return rgb, depth, background

    def _draw(self, con: mujoco.MjrContext) -> None:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        mujoco.mjr_render(self._rect, self.scene, con)

    def _depth_pass(self) -> None:
        """The scene again on the single-sampled context, shadows and reflections off
        (colour-only effects), reading depth only."""
        flags = self.scene.flags
        keys = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
        saved = [flags[k] for k in keys]
        for k in keys:
            flags[k] = 0
        try:
            self._draw(self._exact)
            mujoco.mjr_readPixels(None, self._zbuf, self._rect, self._exact)
        finally:
            for k, v in zip(keys, saved, strict=True):
                flags[k] = v

    def camera_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(origin (3,), rays (H, W, 3))`` of the camera of the last render, world frame,
        top row first: the point seen at pixel (i, j) with metric depth d (along the
        optical axis, as ``render`` returns it) is ``origin + d * rays[i, j]``; each ray
        has a component of exactly 1 along the optical axis. Pixel centres, the frustum
        MuJoCo rendered with (``mjvGLCamera``; both eyes averaged as mjr_render does)."""
        cams = [self.scene.camera[0], self.scene.camera[1]]
        pos = np.mean([c.pos for c in cams], axis=0)
        fwd = np.mean([c.forward for c in cams], axis=0)
        up = np.mean([c.up for c in cams], axis=0)
        c0 = cams[0]
        key = (*pos, *fwd, *up, c0.frustum_center, c0.frustum_bottom, c0.frustum_top,
               c0.frustum_near)
        if self._rays is None or self._rays[0] != key:
            fwd = fwd / np.linalg.norm(fwd)
            up = up / np.linalg.norm(up)
            right = np.cross(fwd, up)
            near = float(c0.frustum_near)
            bottom, top = float(c0.frustum_bottom), float(c0.frustum_top)
            half = 0.5 * (top - bottom) * self.width / self.height
            left = float(c0.frustum_center) - half
            u = (left + (np.arange(self.width) + 0.5) / self.width * 2 * half) / near
            v = (top - (np.arange(self.height) + 0.5) / self.height * (top - bottom)) / near
            rays = (fwd[None, None] + u[None, :, None] * right[None, None]
                    + v[:, None, None] * up[None, None])
            self._rays = (key, pos.copy(), rays.astype(np.float64))
        return self._rays[1].copy(), self._rays[2]

    def _background(self, con: mujoco.MjrContext) -> np.ndarray:
        """A pass with each geom drawn in its id colour; planes and nothing = background.
        (Its depth is not used: the segmentation pass draws no skybox, so the sky would be
        at the far plane instead of the skybox's depth of the normal pass.)"""
        flags = self.scene.flags
        seg, idc = mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR
        flags[seg], flags[idc] = 1, 1
        try:
            self._draw(con)
            mujoco.mjr_readPixels(self._seg, None, self._rect, con)
        finally:
            flags[seg], flags[idc] = 0, 0
        ngeom = self.scene.ngeom
        # lut[segid + 1]; the last slot catches colours that name no scene geom
        lut = np.zeros(ngeom + 2, bool)
        lut[0] = True
        for i in range(ngeom):
            g = self.scene.geoms[i]
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM and self._plane[g.objid]:
                lut[g.segid + 1] = True
        px = self._seg[::-1].astype(np.int32)
        ids = px[..., 0] | (px[..., 1] << 8) | (px[..., 2] << 16)
        return lut[np.minimum(ids, ngeom + 1)]

    def close(self) -> None:
        """Free this renderer's GL resources now (GC order is not to be relied on); the
        thread's shared GL context stays for the next renderer (freed at exit)."""
        if self._con is not None:
            try:
                self._gl.make_current()
                self._con.free()
                if self._exact is not None:
                    self._exact.free()
            finally:
                self._con = None
                self._exact = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: the GL library may be gone already
            pass


@atexit.register
def _close_all() -> None:
    """Free contexts still open at exit while PyOpenGL can still import its handlers (the
    OSMesa context's own ``__del__`` fails during interpreter shutdown)."""
    for r in list(_live):
        try:
            r.close()
        except Exception:
            pass
    for ctx in _shared:
        try:
            ctx.free()
        except Exception:
            pass
