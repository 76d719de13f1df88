import os

os.environ.setdefault("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))

import torch  # noqa: E402

torch.set_num_threads(1)  # tiny test networks: threads only add contention
