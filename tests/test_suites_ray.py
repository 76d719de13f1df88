"""The Ray backend gives the local backend's rows, and a Ray worker SIGKILLed while it
trains a run (as a machine dying) costs nothing but a retry: the suite ends with exactly
the rows of an uninterrupted local run."""

import json
import os
import signal
import threading
import time
from unittest import mock

import pandas as pd

from mmbench.suite import load_suite, plan_suite, run_suite, runner
from mmbench.suite.units import read_holder
from mmbench.train import HOLD_ENV
from tests.helpers import tiny_suite
from tests.test_suites_resilience import rows, uninterrupted


def test_ray_backend_gives_the_local_rows_and_survives_a_dead_worker(tmp_path, monkeypatch,
                                                                     tmp_path_factory):
    import ray  # the [ray] extra: scripts/setup.sh installs it, so CI runs this test
    # the local backend's rows: the session's uninterrupted run of the resilience suite
    # (4 families; a cell's rows depend on its run and its own corruption only), the two
    # families run here
    fams = ["gaussian", "failure"]
    local = uninterrupted(tmp_path_factory)
    baseline = local[local["corruption"].isin(fams)].reset_index(drop=True)
    assert len(baseline) == len(local) // 2
    suite = tiny_suite(tmp_path, json.dumps(fams), episodes=2)
    plan = plan_suite(load_suite(suite))
    # the Ray workers (which inherit this environment) wait after their snapshot (step 60
    # of 90) until ``release`` appears: the killer below finds a worker between its
    # snapshot and its end however loaded the machine is, without a wall-clock window
    hold = tmp_path / "hold"
    hold.mkdir()
    monkeypatch.setenv(HOLD_ENV, str(hold))
    killed: list[int] = []
    over = threading.Event()

    def kill_a_worker() -> None:  # SIGKILL the Ray worker training a run, once
        # no deadline but the suite's end: Ray's niced workers start late on a loaded machine
        try:
            while not over.is_set() and not killed:
                held = {int(f.name.split("-")[1]) for f in hold.glob("held-*")}
                for u in plan.train:
                    pid = read_holder(u.lock).get("pid") if held else None
                    if pid in held and pid != os.getpid() and (u.run_dir / "resume.pt").exists():
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        return
                time.sleep(0.01)
        finally:
            (hold / "release").touch()  # the other worker, and the killed run's retry, go on

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        t = threading.Thread(target=kill_a_worker, daemon=True)
        t.start()
        # the report (written here, not by Ray: 5 s of figures) is not what is tested
        with mock.patch.object(runner, "write_report", lambda *_: tmp_path / "report.md"):
            run_suite(suite, backend="ray")
        over.set()
        t.join(1)
    finally:
        ray.shutdown()
    assert killed, "no worker was killed mid-training"
    pd.testing.assert_frame_equal(rows(tmp_path), baseline)
