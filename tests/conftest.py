import os

os.environ.setdefault("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
# one thread per test process, and per command a test runs: the suite runs on pytest-xdist
# workers side by side (scripts/test.sh), and threads beyond a worker's core only contend
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)  # tiny test networks: threads only add contention
