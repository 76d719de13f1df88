"""mmbench: a benchmark suite for robust multimodal state estimation in RL.

Importing the package registers every task with Gymnasium (``gym.make("mmbench/pendulum-av")``).
"""

__version__ = "0.1.0"

from mmbench import tasks as _tasks  # noqa: E402,F401  (registers the Gymnasium ids)
