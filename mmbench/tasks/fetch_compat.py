"""Gymnasium-Robotics' Fetch envs on the MuJoCo the project pins (4.0.1), without a downgrade.

``gymnasium_robotics.utils.mujoco_utils`` (1.4.2) reads a joint's type as
``model.jnt_type[i]`` (a numpy int) and checks ``joint_type in (mjJNT_HINGE, mjJNT_SLIDE)``.
From mujoco 3.12 on, ``mjtJoint`` members are no longer equal to numpy integers when the
enum is on the left (``value == member`` still holds, ``member == value`` does not, and
``in`` tests the latter), so the assertion fails while the env is constructed
(mujoco 3.11.0 works, >= 3.12 fails). The other tasks need the pinned
MuJoCo, so instead of pinning 3.11 for the whole project, :func:`patch` replaces the four
affected helpers (``set/get_joint_qpos``, ``set/get_joint_qvel``) with versions that cast
the joint type to ``int`` first. Fetch envs call them through the module
(``self._utils = mujoco_utils``), so the module attributes are all that needs replacing.

The patch is idempotent, applied once per process by ``import mmbench`` (``install``: the
package imported quietly, which registers its Gymnasium ids, then patched), so any
Gymnasium-Robotics env works after it, and again by ``mmbench.tasks.fetch`` before a
Fetch env is built; it checks itself: :func:`needs_patch` says whether the installed
mujoco has the problem at all (on mujoco < 3.12 the originals are left alone).
"""

from __future__ import annotations

import contextlib
import io
import sys
import threading

import mujoco
import numpy as np

_lock = threading.Lock()
_patched = False

# qpos / qvel widths per joint type (MuJoCo's mjtJoint order: FREE, BALL, SLIDE, HINGE)
_QPOS_DIM = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4,
             int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
_QVEL_DIM = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3,
             int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}


def needs_patch() -> bool:
    """True when a numpy joint type is not found ``in`` a tuple of ``mjtJoint`` members
    (the membership test compares ``member == value``, which the enum answers False)."""
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    return np.int32(int(hinge)) not in (hinge,)


def _joint(model, name: str) -> tuple[int, int]:
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    assert joint_id != -1, f"Joint with name '{name}' is not part of the model!"
    return int(joint_id), int(model.jnt_type[joint_id])


def _set(target: np.ndarray, adr: np.ndarray, dims: dict, model, name, value) -> None:
    joint_id, jtype = _joint(model, name)
    start, ndim = int(adr[joint_id]), dims[jtype]
    value = np.array(value)
    if ndim > 1:
        assert value.shape == (ndim,), f"Value has incorrect shape {name}: {value}"
    target[start:start + ndim] = value


def set_joint_qpos(model, data, name, value):
    """Set the joint positions (qpos) of the model (joint type cast to int)."""
    _set(data.qpos, model.jnt_qposadr, _QPOS_DIM, model, name, value)


def set_joint_qvel(model, data, name, value):
    """Set the joint velocities (qvel) of the model (joint type cast to int)."""
    _set(data.qvel, model.jnt_dofadr, _QVEL_DIM, model, name, value)


def get_joint_qpos(model, data, name):
    """The joint's positions (qpos), a copy."""
    joint_id, jtype = _joint(model, name)
    start = int(model.jnt_qposadr[joint_id])
    return data.qpos[start:start + _QPOS_DIM[jtype]].copy()


def get_joint_qvel(model, data, name):
    """The joint's velocities (qvel), a copy. (The original returns 4 values for a ball
    joint, which has 3 dofs; Fetch has no ball joint, here it is 3.)"""
    joint_id, jtype = _joint(model, name)
    start = int(model.jnt_dofadr[joint_id])
    return data.qvel[start:start + _QVEL_DIM[jtype]].copy()


def import_mujoco_utils():
    """``gymnasium_robotics.utils.mujoco_utils``, importing the package quietly: its
    ``__init__`` prints a version notice about the Adroit envs to stderr (through
    ``farama_notifications``), which would break mmbench's one-line error messages."""
    if "gymnasium_robotics" not in sys.modules:
        with contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics  # noqa: F401
    from gymnasium_robotics.utils import mujoco_utils

    return mujoco_utils


def patch() -> bool:
    """Install the fixed helpers into ``gymnasium_robotics.utils.mujoco_utils`` (once).
    Returns whether the installed mujoco needed it."""
    global _patched
    with _lock:
        if not needs_patch():
            return False
        if _patched:
            return True
        mujoco_utils = import_mujoco_utils()
        for fn in (set_joint_qpos, set_joint_qvel, get_joint_qpos, get_joint_qvel):
            setattr(mujoco_utils, fn.__name__, fn)
        _patched = True
        return True


def install() -> bool:
    """``import mmbench``'s hook: import Gymnasium-Robotics quietly (registering its envs
    with Gymnasium) and patch it. False when the package is not installed."""
    try:
        import_mujoco_utils()
    except ImportError:
        return False
    patch()
    return True
