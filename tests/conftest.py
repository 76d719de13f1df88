import os

os.environ.setdefault("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
# one thread per test process, and per command a test runs: the suite runs on pytest-xdist
# workers side by side (scripts/test.sh), and threads beyond a worker's core only contend
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)  # tiny test networks: threads only add contention


#: the slowest modules, slowest first (``--durations``, summed per module): run first, so
#: that pytest-xdist's workers (``--dist loadfile``, a module per unit) end together instead
#: of one finishing a long module alone at the end
SLOW_FIRST = ("test_device_check.py", "test_seedstack.py", "test_suites_resilience.py",
              "test_packaging.py", "test_plugins.py", "test_strict_suite.py",
              "test_baselines.py", "test_report.py", "test_suites.py", "test_train.py",
              "test_hardening.py", "test_suites_ray.py", "test_report_html.py",
              "test_pinned.py", "test_console.py", "test_memory.py", "test_probe.py",
              "test_strict_config.py")  # (the last: the quick tier's slowest, first there)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))  # stable: else as collected
