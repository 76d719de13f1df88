"""mmbench: a benchmark suite for robust multimodal state estimation in RL.

Importing the package registers every task with Gymnasium (``gym.make("mmbench/pendulum-av")``)
and makes Gymnasium-Robotics usable on the pinned mujoco: its envs are registered and its
joint-type helpers patched (``tasks/fetch_compat.py``), so ``gym.make("FetchSlide-v4")``,
HandManipulateBlock and FrankaKitchen work after ``import mmbench``, not only once an
mmbench Fetch task has been built.
"""

__version__ = "0.1.0"

from mmbench import tasks as _tasks  # noqa: E402,F401  (registers the Gymnasium ids)
from mmbench.tasks import fetch_compat as _fetch_compat  # noqa: E402

_fetch_compat.install()
