"""Plugins: the example package installed (pip) and its suite run to the report; entry
points, ``--plugin`` files and a suite's ``plugins`` key; a broken plugin as one line that
leaves the built-ins whole; ``check-plugin``; the machine-readable listings."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mmbench import plugins
from mmbench.cli import app
from mmbench.corruptions import CORRUPTIONS
from mmbench.corruptions.params import PARAMS
from mmbench.models import MODELS
from mmbench.resolve import CORRUPTION_PARAMS
from mmbench.tasks import TASKS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my-fusion"
runner = CliRunner()

FILE_PLUGIN = '''
from mmbench.models.concat import ConCat
from mmbench.plugins import register


class FileFusion(ConCat):
    """ConCat under another name, from a plugin file."""


register("model", "file-fusion", FileFusion)
'''


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example package installed by pip (a real wheel build and install) into a folder
    of its own, so the shared environment is left as it was."""
    import shutil
    target, src = tmp_path_factory.mktemp("site"), tmp_path_factory.mktemp("src") / "pkg"
    # built from a copy: setuptools writes its build folders beside the sources
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--no-compile", "--target", str(target),
                    str(src)], check=True, capture_output=True, cwd=src)
    assert (target / "my_fusion-0.1.0.dist-info" / "entry_points.txt").is_file()
    return target


@pytest.fixture
def fresh_registries(monkeypatch):
    """The three registries as if nothing had asked them yet (their plugins unloaded),
    restored afterwards with the tables plugin families write into."""
    regs = (TASKS, MODELS, CORRUPTIONS)
    saved = [(r, dict(r._entries), r._plugins_loaded) for r in regs]
    params, ranges = copy.deepcopy(PARAMS), copy.deepcopy(CORRUPTION_PARAMS)
    monkeypatch.setattr(plugins, "_failures", {})
    monkeypatch.setattr(plugins, "_loaded", [])
    monkeypatch.setenv(plugins.ENV_VAR, "")  # restored (unset) afterwards
    for r in regs:
        r._plugins_loaded = False
    yield
    for r, entries, loaded in saved:
        r._entries.clear()
        r._entries.update(entries)
        r._plugins_loaded = loaded
    for table in (PARAMS, CORRUPTION_PARAMS):
        table.clear()
    PARAMS.update(params)
    CORRUPTION_PARAMS.update(ranges)


@pytest.fixture
def with_example(installed, fresh_registries, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    return installed


def _env(site: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(ROOT), env.get("PYTHONPATH", "")])
    env.pop(plugins.ENV_VAR, None)
    return env


def test_example_suite_runs_to_the_report(installed, tmp_path):
    """`pip install examples/my-fusion`, then its suite (at a tiny size) to the report,
    as a user would: the command line in a fresh process."""
    tiny = tmp_path / "tiny.toml"
    tiny.write_text(f"""
include = "{EXAMPLE / 'suites' / 'pendulum.toml'}"
[suite]
seeds = [0]
jobs = 1
out = "{tmp_path}/runs"
results = "{tmp_path}/results"
report = "{tmp_path}/report.md"
[task.params]
image_size = 24
max_steps = 30
[train]
steps = 60
learning_starts = 40
eval_every = 60
eval_episodes = 1
threads = 1
[sac]
batch_size = 8
[evaluate]
levels = [0.0, 1.0]
episodes = 1
""")
    res = subprocess.run([sys.executable, "-m", "mmbench.cli", "run", str(tiny)],
                         env=_env(installed), capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    report = (tmp_path / "report.md").read_text()
    assert "gated-attention" in report and "motion_blur" in report.lower()
    import pandas as pd
    df = pd.read_parquet(tmp_path / "results")
    assert set(df["model"]) == {"gated-attention", "metricmm", "concat"}
    assert set(df["corruption"]) == {"gaussian", "failure", "motion_blur"}
    mine = "my-fusion 0.1.0"  # each row names the plugins it came from
    row = df[(df["model"] == "gated-attention") & (df["corruption"] == "motion_blur")].iloc[0]
    assert json.loads(row["plugins"]) == {"model": mine, "corruption": mine}
    row = df[(df["model"] == "concat") & (df["corruption"] == "gaussian")].iloc[0]
    assert json.loads(row["plugins"]) == {}


def test_entry_points_are_listed_with_their_package(with_example):
    res = runner.invoke(app, ["list", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    model = next(m for m in data["models"] if m["name"] == "gated-attention")
    assert model["plugin"] and model["source"] == {"package": "my-fusion", "version": "0.1.0"}
    fam = next(f for f in data["corruptions"] if f["name"] == "motion_blur")
    assert fam["kinds"] == ["depth", "rgb"]
    builtin = next(m for m in data["models"] if m["name"] == "concat")
    assert not builtin["plugin"] and builtin["source"]["package"] == "mmbench"
    text = runner.invoke(app, ["list"]).stdout
    assert "[plugin: my-fusion 0.1.0]" in text


def test_plugin_config_keys_and_parameters(with_example):
    res = runner.invoke(app, ["config", "--model", "gated-attention", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    keys = {k["key"]: k for k in data["models"]["gated-attention"]}
    assert keys["model.gated-attention.gate_hidden"]["default"] == 64
    assert {k["key"] for k in data["corruptions"]["motion_blur"]} == {
        "corruption.motion_blur.length"}
    from mmbench.corruptions import params_for
    from mmbench.resolve import resolve
    assert params_for("pendulum", "motion_blur") == {"length": 5}  # its pendulum value
    with pytest.raises(ValueError, match="length"):  # its declared range
        resolve({"corruption": {"motion_blur": {"length": 0}}})
    with pytest.raises(ValueError, match="gate_hidden"):
        resolve({"model": {"name": "gated-attention", "gated-attention": {"gate_hidden": 0}}})


def test_check_plugin_runs_the_contract_checks(with_example):
    res = runner.invoke(app, ["check-plugin", "gated-attention"])
    assert res.exit_code == 0, res.output
    assert res.stdout.count("pass  model gated-attention") == 3
    res = runner.invoke(app, ["check-plugin", "motion_blur", "--json"])
    assert res.exit_code == 0, res.output
    # on every task it applies to; other tests of this process may have loaded more tasks
    got = {(o["subject"], o["status"]) for o in json.loads(res.stdout)}
    assert {("motion_blur on pendulum-av", "pass"), ("motion_blur on cartpole-seen", "pass")} <= got
    assert {status for _, status in got} == {"pass"}
    res = runner.invoke(app, ["check-plugin", "cartpole-seen", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert {o["status"] for o in out} == {"pass", "skip"}  # texture: the task has no masks
    assert len(out) == 3 + len(CORRUPTIONS.names())
    import gymnasium as gym
    env = gym.make("mmbench/cartpole-seen", image_size=20)  # registered as it loaded
    assert env.observation_space["image"].shape == (3, 20, 20)
    res = runner.invoke(app, ["check-plugin", "no-such-thing"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    assert "valid choices" in res.stderr and "gated-attention" in res.stderr


def _broken_dist(site: Path) -> None:
    """A distribution whose model's module does not import."""
    info = site / "broken_fusion-2.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-fusion\n"
                                   "Version: 2.0\n")
    (info / "entry_points.txt").write_text("[mmbench.models]\n"
                                           "broken = no_such_module_here:Model\n")


def test_a_broken_plugin_is_one_line_and_the_builtins_stay(fresh_registries, tmp_path,
                                                           monkeypatch):
    _broken_dist(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    res = runner.invoke(app, ["list"])
    assert res.exit_code == 0 and "metricmm" in res.stdout
    lines = [x for x in res.stderr.splitlines() if x]
    assert len(lines) == 1 and lines[0].startswith("warning: plugin model 'broken' "
                                                   "(broken-fusion 2.0")
    assert "ModuleNotFoundError" in lines[0]
    res = runner.invoke(app, ["train", "--model", "broken", "--steps", "10"])
    assert res.exit_code == 2
    err = [x for x in res.stderr.splitlines() if x.startswith("error")]
    assert len(err) == 1 and "'broken'" in err[0] and "ModuleNotFoundError" in err[0]


def test_plugin_files_by_option_anywhere_and_by_suite(fresh_registries, tmp_path):
    f = tmp_path / "fusion.py"
    f.write_text(FILE_PLUGIN)
    for args in (["--plugin", str(f), "list", "--json"], ["list", "--plugin", str(f), "--json"],
                 ["list", f"--plugin={f}", "--json"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        entry = next(m for m in json.loads(res.stdout)["models"] if m["name"] == "file-fusion")
        assert entry["source"]["package"] == str(f) and entry["source"]["version"].startswith(
            "sha256:")
    assert os.environ[plugins.ENV_VAR] == str(f)  # what the suite's spawned workers load
    bad = tmp_path / "bad.py"
    bad.write_text("raise RuntimeError('no GPU here')\n")
    res = runner.invoke(app, ["--plugin", str(bad), "list"])
    assert res.exit_code == 2
    assert res.stderr == f"error: plugin '{bad}' failed to load: RuntimeError: no GPU here\n"
    res = runner.invoke(app, ["list", "--plugin", "no_such_plugin_module"])
    assert res.exit_code == 2 and "no module named 'no_such_plugin_module'" in res.stderr


def test_suite_plugins_key(fresh_registries, tmp_path):
    from mmbench.suite import SuiteError, load_suite
    (tmp_path / "plug").mkdir()
    (tmp_path / "plug" / "fusion.py").write_text(FILE_PLUGIN)
    base = tmp_path / "plug" / "base.toml"  # a relative path is the naming file's
    base.write_text('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                    'plugins = ["fusion.py"]\n')
    top = tmp_path / "top.toml"
    top.write_text('include = "plug/base.toml"\n[suite]\nmodels = ["file-fusion", "concat"]\n')
    suite = load_suite(top)
    assert {r.model.name for r in suite.runs} == {"file-fusion", "concat"}
    bad = tmp_path / "bad.toml"
    bad.write_text('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                   'plugins = ["missing.py"]\n')
    with pytest.raises(SuiteError, match=r"suite.plugins: plugin '\S*/missing.py' failed to "
                                         r"load: FileNotFoundError"):
        load_suite(bad)


def test_spawned_processes_load_the_same_plugin_files(tmp_path):
    f = tmp_path / "fusion.py"
    f.write_text(FILE_PLUGIN)
    env = {**_env(tmp_path), plugins.ENV_VAR: str(f)}
    res = subprocess.run([sys.executable, "-c", "from mmbench.models import MODELS; "
                          "print(MODELS.entry('file-fusion').source['package'])"],
                         env=env, capture_output=True, text=True, check=True)
    assert res.stdout.strip() == str(f)


def test_registering_clashes_and_kinds(fresh_registries):
    from mmbench.models.concat import ConCat
    with pytest.raises(ValueError, match="'concat' is already registered"):
        plugins.register("model", "concat", type("Other", (ConCat,), {}))
    with pytest.raises(TypeError, match="not a FusionModel"):
        plugins.register("model", "not-a-model", object())
    with pytest.raises(ValueError, match="valid choices: model, task, corruption"):
        plugins.register("widget", "x", object())
    fam = plugins.Corruption(fn=lambda x, p, r, c: x, kinds={"smell"}, description="?")
    with pytest.raises(ValueError, match="valid kinds"):
        plugins.register("corruption", "sniff", fam)


def test_the_example_packages_own_tests(installed):
    """What a plugin author runs: the package's tests, mmbench's contract checks in them."""
    # (without the hypothesis plugin of mmbench's dev tools: 1.3 s of imports they never use)
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "-p", "no:hypothesispytest", str(EXAMPLE / "tests")],
                         env=_env(installed), capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-2000:]
