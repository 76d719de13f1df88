"""A trivially easy task for testing SAC: match the action to the observed target."""

from pathlib import Path

import numpy as np
from gymnasium import spaces

from mmbench.tasks import TASKS
from mmbench.tasks.base import MultiModalEnv


class MatchTarget(MultiModalEnv):
    """Reward -(a - x)^2 for a target x seen by two vector sensors; 10-step episodes."""

    modality_kinds = {"a": "vector", "b": "vector"}
    state_dim = 1

    def __init__(self, max_steps: int = 10):
        self.max_steps = max_steps
        self.task_params = {"max_steps": max_steps}
        box = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Dict({"a": box, "b": box})
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _draw(self):
        self.x = np.float32(self.np_random.uniform(-0.8, 0.8))
        x = np.array([self.x], np.float32)
        return {"a": x, "b": x.copy()}, {"state": x.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw()

    def step(self, action):
        r = -float((float(np.asarray(action).reshape(-1)[0]) - self.x) ** 2)
        self.t += 1
        obs, info = self._draw()
        return obs, r, False, self.t >= self.max_steps, info


if "test/match-target" not in TASKS:
    TASKS.register("test/match-target", MatchTarget, "test-only bandit", suite="test")

def tiny_suite(tmp_path: Path, corruptions: str = '"all"', levels: str = "[0.0, 1.0]",
               extra: str = "", episodes: int = 1, steps: int = 90) -> Path:
    """A two-run pendulum suite small enough for a test (values are TOML literals)."""
    p = tmp_path / "tiny.toml"
    p.write_text(f"""
[suite]
name = "tiny"
tasks = ["pendulum-av"]
models = ["metricmm", "concat"]
seeds = [0]
out = "{tmp_path}/runs"
results = "{tmp_path}/results"
report = "{tmp_path}/report.md"
[task.params]
image_size = 24
max_steps = 30
[train]
steps = {steps}
learning_starts = 40
eval_every = 60
eval_episodes = 1
device = "cpu"
threads = 1
[sac]
batch_size = 8
[evaluate]
corruptions = {corruptions}
mods = [1]
levels = {levels}
episodes = {episodes}
{extra}""")
    return p


def result_row(**kw) -> dict:
    """One well-formed results row (the store's columns), overridden by ``kw``."""
    base = {"task": "pendulum-av", "variant": "", "model": "metricmm", "seed": 0,
            "checkpoint": "best", "checkpoint_step": 10, "corruption": "gaussian", "mods": 1,
            "persist": 1, "level": 0.5, "episode": 0, "return": -100.0, "length": 200,
            "corrupted_steps": "{}", "corrupted_rate": 0.5, "differed_steps": "{}",
            "canary_flag": False, "eval_seed": 0, "run_id": "r",
            "config_hash": "abc", "task_params": "{}", "corruption_params": "{}",
            "version": "0.1.0", "plugins": "{}", "cell_seconds": 1.0, "steps_per_second": 200.0,
            "adversary": "none", "budget": -1, "adversary_steps": "null"}
    return {**base, **kw}


#: the options of a tiny pendulum run trained through the command line (seconds, not minutes)
TINY_TRAIN = ["--set", "task.params.image_size=24", "--set", "train.learning_starts=40",
              "--set", "sac.batch_size=8", "--set", "train.eval_every=200",
              "--set", "train.eval_episodes=1", "--set", "task.params.max_steps=30",
              "--set", "train.device=cpu", "--no-progress"]


def train_tiny_run(out: Path, model: str = "concat", steps: int = 60) -> Path:
    """A tiny pendulum run trained by ``mmbench train`` into ``out``; its run folder."""
    from typer.testing import CliRunner

    from mmbench.cli import app
    res = CliRunner().invoke(app, ["train", "--task", "pendulum-av", "--model", model,
                                   "--steps", str(steps), "--out", str(out), *TINY_TRAIN])
    assert res.exit_code == 0, res.output
    return out / f"pendulum-av__{model}__seed0"



def shared_run(tmp_path_factory, key: str, make) -> Path:
    """The run folder ``make(out)`` trains into ``out`` (and returns), made once per test
    session for ``key`` and copied into a folder of the calling module's own (a test that
    writes beside it touches no other module's). Under pytest-xdist the workers share it:
    the first to ask makes it under a file lock, the others wait and copy it. Only for
    modules that build the *same* run: ``key`` names what ``make`` does."""
    import fcntl
    import os
    import shutil

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the session's folder, shared by its workers (never another's)
    root = base / "shared-runs" / key
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "done").exists():
            shutil.rmtree(root / "out", ignore_errors=True)  # an attempt that failed
            run = Path(make(root / "out"))
            (root / "done").write_text(str(run.relative_to(root / "out")))
        run = root / "out" / (root / "done").read_text()
    dest = tmp_path_factory.mktemp("runs") / run.name
    shutil.copytree(run, dest)
    return dest


def shared_tiny_run(tmp_path_factory, model: str = "concat", steps: int = 60) -> Path:
    """``train_tiny_run``'s run, trained once per test session (``shared_run``)."""
    return shared_run(tmp_path_factory, f"tiny-{model}-{steps}",
                      lambda out: train_tiny_run(out, model, steps))
