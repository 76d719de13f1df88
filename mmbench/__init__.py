"""mmbench: a benchmark suite for robust multimodal state estimation in RL."""

__version__ = "0.1.0"
