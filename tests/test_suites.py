"""Every shipped suite loads with valid names; a tiny suite runs end to end and resumes."""

from pathlib import Path

import pytest

from mmbench.suite import load_suite, run_suite

SUITES = sorted(Path(__file__).parent.parent.glob("suites/*.toml"))


@pytest.mark.parametrize("path", SUITES, ids=lambda p: p.stem)
def test_shipped_suite_loads(path):
    s = load_suite(path)
    assert s.runs and s.evaluate["episodes"] >= 1


def test_variants_become_part_of_the_run_id():
    s = load_suite(Path("suites/pendulum-stochastic.toml"))
    sigmas = {r["variant"]: r["task"]["params"]["sigma"] for r in s.runs}
    assert sigmas == {"sigma0": 0.0, "sigma5": 5.0, "sigma10": 10.0}


def test_unknown_model_in_suite_is_refused(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[suite]\ntasks = ["pendulum-av"]\nmodels = ["nope"]\n')
    with pytest.raises(KeyError, match="unknown model 'nope'"):
        load_suite(p)


def test_tiny_suite_runs_then_skips_what_exists(tmp_path):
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
steps = 90
learning_starts = 40
eval_every = 60
eval_episodes = 1
device = "cpu"
[sac]
batch_size = 8
[evaluate]
corruptions = "all"
mods = [1]
levels = [0.0, 1.0]
episodes = 1
""")
    report = run_suite(p)
    text = report.read_text()
    assert "ConCat" in text and "MetricMM" in text and "hallucination" in text
    assert report.with_suffix(".tex").exists() and list(report.with_suffix("").glob("*.png"))
    cells = sorted((tmp_path / "results").glob("*.parquet"))
    assert len(cells) == 2 * 7  # two runs x every family that applies to pendulum-av
    stamps = [c.stat().st_mtime_ns for c in cells]
    run_suite(p)
    assert [c.stat().st_mtime_ns for c in cells] == stamps
