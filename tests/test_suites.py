"""Suite files: every shipped suite loads and plans; includes override; bad input is one
line naming the file, the key and the valid choices (exit 2, nothing written); a tiny
suite runs, skips what is done, and redoes a cell whose key changed."""

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from mmbench.cli import app
from mmbench.config import config_hash
from mmbench.suite import SuiteError, load_suite, plan_suite, run_suite
from mmbench.suite.units import TrainUnit
from tests.helpers import tiny_suite

ROOT = Path(__file__).parent.parent
SUITES = sorted(ROOT.glob("suites/*.toml"))


@pytest.mark.parametrize("path", SUITES, ids=lambda p: p.stem)
def test_shipped_suite_loads_and_plans(path):
    s = load_suite(path)
    plan = plan_suite(s)
    assert s.runs and plan.cells and all(g.episodes >= 1 for g in s.grids)
    assert len({u.name for u in plan.cells}) == len(plan.cells)


def test_variants_become_part_of_the_run_id():
    s = load_suite(ROOT / "suites/pendulum-stochastic.toml")
    sigmas = {r.variant: r.task.params["sigma"] for r in s.runs}
    assert sigmas == {"sigma0": 0.0, "sigma5": 5.0, "sigma10": 10.0}


def test_cpu_sibling_is_its_paper_suite_plus_overrides():
    paper, cpu = (load_suite(ROOT / f"suites/{n}.toml") for n in ("mujoco", "mujoco-smoke"))
    assert cpu.name == "mujoco-smoke" and cpu.out == Path("runs/mujoco-smoke")
    assert cpu.files[1].name == "mujoco.toml"
    c = cpu.runs[0]
    assert c.task.params == {"image_size": 32, "quality": "fast", "max_steps": 200}
    assert c.sac.batch_size == 64 and paper.runs[0].sac.batch_size == 256
    assert cpu.grids[0].mods == paper.grids[0].mods == [1]  # inherited
    assert cpu.grids[0].corruptions == ["gaussian", "failure"]  # replaced
    two = load_suite(ROOT / "suites/mujoco-2mods.toml")
    assert two.out == paper.out and "texture" not in two.grids[0].corruptions
    assert {config_hash(r) for r in two.runs} == {config_hash(r) for r in paper.runs}


def test_include_merges_tables_and_never_inherits_the_name(tmp_path):
    (tmp_path / "base.toml").write_text(
        '[suite]\nname = "base"\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
        'seeds = [0, 1]\n[task.params]\nimage_size = 40\nsigma = 2.0\n'
        '[evaluate]\ncorruptions = ["gaussian"]\nepisodes = 7\n')
    (tmp_path / "child.toml").write_text(
        'include = "base.toml"\n[suite]\nseeds = [3]\n[task.params]\nimage_size = 24\n'
        '[evaluate]\npersist = [3, 10]\n')
    s = load_suite(tmp_path / "child.toml")
    assert s.name == "child" and [r.seed for r in s.runs] == [3]
    assert s.runs[0].task.params == {"image_size": 24, "sigma": 2.0}
    g = s.grids[0]
    assert (g.corruptions, g.persist, g.episodes) == (["gaussian"], [3, 10], 7)


BAD = {
    "syntax": ('[suite\ntasks = ["pendulum-av"]\n', "TOML syntax error"),
    "unknown_section": ("[suite]\ntasks = [\"pendulum-av\"]\nmodels = [\"concat\"]\n"
                        "[trian]\nsteps = 5\n", "trian: unknown section; valid choices"),
    "unknown_suite_key": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\nseed = [0]\n',
                          "suite.seed: unknown key; valid choices: name"),
    "unknown_config_key": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                           '[train]\nstepz = 5\n', "unknown config key 'train.stepz'"),
    "unknown_eval_key": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                         '[evaluate]\nlevel = [0.5]\n', "evaluate.level: unknown key"),
    "unknown_task": ('[suite]\ntasks = ["pendulum"]\nmodels = ["concat"]\n',
                     "suite.tasks: unknown task 'pendulum'; valid choices: fetch/PickAndPlace-v4"),
    "unknown_model": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["nope"]\n',
                      "suite.models: unknown model 'nope'; valid choices: amdf"),
    "unknown_family": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                       '[evaluate]\ncorruptions = ["blur"]\n',
                       "evaluate.corruptions: unknown corruption 'blur'; valid choices"),
    "texture_mods2": ('[suite]\ntasks = ["mujoco/Hopper-v5"]\nmodels = ["concat"]\n'
                      '[evaluate]\ncorruptions = ["texture"]\nmods = [2]\n',
                      "'texture' at mods 2: it can corrupt only 1 modality of "
                      "mujoco/Hopper-v5 (rgb); valid choices at mods 2: failure"),
    "mods_too_many": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                      '[evaluate]\nmods = [3]\n', "evaluate.mods: 3 is more than the 2 "
                      "modalities of pendulum-av (image, sound); valid choices: 1, 2"),
    "empty_models": ('[suite]\ntasks = ["pendulum-av"]\nmodels = []\n',
                     "suite.models: empty list"),
    "empty_levels": ('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                     '[evaluate]\nlevels = []\n', "evaluate.levels: empty list"),
    "missing_include": ('include = "nothere.toml"\n[suite]\ntasks = ["pendulum-av"]\n'
                        'models = ["concat"]\n', "include: no such file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", [["run"], ["run", "--dry-run"], ["status"]],
                         ids=["run", "dry-run", "status"])
def test_bad_suite_is_one_line_exit_2_nothing_written(tmp_path, monkeypatch, case, command):
    text, expected = BAD[case]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text(text)
    res = CliRunner().invoke(app, [*command, "bad.toml"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: bad.toml: "), res.output
    assert expected in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_include_cycle_is_refused(tmp_path):
    (tmp_path / "a.toml").write_text('include = "b.toml"\n')
    (tmp_path / "b.toml").write_text('include = "a.toml"\n')
    with pytest.raises(SuiteError, match="a cycle"):
        load_suite(tmp_path / "a.toml")


def test_ray_backend_without_ray_says_how_to_install(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["run", str(ROOT / "suites/quickstart.toml"),
                                   "--backend", "ray"])
    assert res.exit_code == 2
    assert "pip install 'mmbench[ray]'" in res.output and not list(tmp_path.iterdir())




def test_tiny_suite_runs_skips_what_is_done_and_redoes_a_changed_cell(tmp_path):
    p = tiny_suite(tmp_path)
    res = CliRunner().invoke(app, ["run", str(p), "--dry-run"])
    assert res.exit_code == 0
    assert "training runs: 2 to do, 0 done" in res.output
    assert "evaluation cells: 14 to do, 0 done" in res.output
    report = run_suite(p)
    text = report.read_text()
    assert "ConCat" in text and "MetricMM" in text and "hallucination" in text
    assert report.with_suffix(".tex").exists() and list(report.with_suffix("").glob("*.png"))
    # what each model cost, from the suite's own run folders: a table and a figure
    assert "## Cost" in text and "Training hours" in text
    assert "Cost." in report.with_suffix(".tex").read_text()
    assert (report.with_suffix("") / "cost_pendulum-av.png").exists()
    cells = sorted((tmp_path / "results").glob("*.parquet"))
    assert len(cells) == 2 * 7  # two runs x every family that applies to pendulum-av
    status = CliRunner().invoke(app, ["status", str(p)]).output
    assert "training runs: 2 — done 2, running 0, failed 0, left 0" in status
    assert "evaluation cells: 14 — done 14" in status
    stamps = [c.stat().st_mtime_ns for c in cells]
    run_suite(p)
    assert [c.stat().st_mtime_ns for c in cells] == stamps
    # a cell's key includes its levels: a changed grid redoes exactly the changed cells
    p2 = tiny_suite(tmp_path, '["gaussian"]', "[0.0, 0.5]")
    plan = plan_suite(load_suite(p2))
    assert [u.state() for u in plan.cells] == ["stale", "stale"]
    run_suite(p2)
    assert all(u.done() for u in plan.cells)


def test_a_run_folder_of_another_config_is_refused_before_work(tmp_path):
    p = tiny_suite(tmp_path, '["gaussian"]')
    plan = plan_suite(load_suite(p))
    u: TrainUnit = plan.train[0]
    u.run_dir.mkdir(parents=True)
    (u.run_dir / "config.json").write_text(json.dumps({"config_hash": "other"}))
    res = CliRunner().invoke(app, ["run", str(p)])
    assert res.exit_code == 2 and "holds a run with another config" in res.output
    assert not (tmp_path / "results").exists()


def test_status_shows_running_and_failed_units_with_their_last_lines(tmp_path):
    from mmbench.suite.units import Claim
    p = tiny_suite(tmp_path, '["gaussian"]')
    p.write_text(p.read_text().replace('device = "cpu"', 'device = "cuda"'))
    plan = plan_suite(load_suite(p))
    with Claim(plan.train[1].lock):  # another runner's claim on the second run
        status = CliRunner().invoke(app, ["status", str(p)]).output
        assert "running  pendulum-av__concat__seed0 (pid " in status
        res = CliRunner().invoke(app, ["run", str(p), "--dry-run"])
        assert "training runs: 1 to do, 0 done, 1 running" in res.output
    res = CliRunner().invoke(app, ["run", str(p)])  # no GPU here: both runs fail
    assert res.exit_code == 1 and "2 unit(s) failed" in res.output
    status = CliRunner().invoke(app, ["status", str(p)]).output
    assert "failed 2" in status
    assert "failed   pendulum-av__metricmm__seed0: ValueError: train.device 'cuda'" in status
    assert "| " in status  # the traceback's last lines


def test_ray_asks_gpus_for_cuda_units_fractions_allowed(tmp_path):
    from mmbench.suite.backends import RayBackend
    p = tiny_suite(tmp_path, '["gaussian"]')
    plan = plan_suite(load_suite(p))
    be = RayBackend(gpus_per_run=0.5, gpus_per_cell=0.25)
    train, cell = plan.train[0].spec(), plan.cells[0].spec()
    assert be.resources(train, 4) == {"num_cpus": 1, "num_gpus": 0.0}  # device = "cpu"
    for dev, gpus, want in (("cuda", 0, 0.5), ("auto", 4, 0.5), ("auto", 0, 0.0)):
        train["cfg"]["train"]["device"] = dev
        assert be.resources(train, gpus)["num_gpus"] == want
    cell["run"]["cfg"]["train"]["device"] = "cuda"
    assert be.resources(cell, 1)["num_gpus"] == 0.25


def test_a_run_finished_by_another_code_version_is_stale(tmp_path):
    p = tiny_suite(tmp_path, '["gaussian"]')
    u: TrainUnit = plan_suite(load_suite(p)).train[0]
    u.run_dir.mkdir(parents=True)
    (u.run_dir / "config.json").write_text(json.dumps(
        {"config_hash": config_hash(u.cfg), "version": "0.0.0-old"}))
    for name in ("checkpoint_final.pt", "checkpoint_best.pt"):  # whole torch archives
        torch.save({}, u.run_dir / name)
    assert u.state() == "stale"
    status = CliRunner().invoke(app, ["status", str(p)]).output
    assert "another code version: redone" in status
    assert "training runs: 2 to do, 0 done" in CliRunner().invoke(
        app, ["run", str(p), "--dry-run"]).output


def test_noisy_training_suite_trains_baselines_noisy_and_metricmm_clean():
    s = load_suite(ROOT / "suites/noisy-training.toml")
    by = {}
    for r in s.runs:
        by.setdefault(r.variant, set()).add(r.model.name)
    assert by[""] == {"linearcomb", "concat", "curl", "gmc", "metricmm"}
    assert by["trainnoise0.5"] == {"linearcomb", "concat", "curl", "gmc"}
    noisy = [r for r in s.runs if r.variant == "trainnoise0.9"][0].raw["train"]["corruption"]
    assert noisy == {"family": "gaussian", "level": 0.9, "mods": 1}
    clean = {config_hash(r) for r in s.runs if r.variant == ""}
    assert clean <= {config_hash(r) for r in load_suite(ROOT / "suites/mujoco.toml").runs}


def test_variant_models_must_meet_the_suite_models(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n'
                 '[[variants]]\nname = "a"\nmodels = ["gmc"]\n')
    with pytest.raises(SuiteError, match=r"variants\[0\].models: none of gmc is in "
                                         "suite.models; valid choices: concat"):
        load_suite(p)
