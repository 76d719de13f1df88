"""The reference study (issue 41): its suite file states the study the issue asks for, and
``suite.seeds_by_model`` gives the compared models more seeds than the rest."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from mmbench.corruptions import CORRUPTIONS
from mmbench.suite import load_suite
from mmbench.suite.loader import SuiteError

ROOT = Path(__file__).resolve().parents[1]
NINE = {"metricmm", "concat", "metricmm-noinv", "metricmm-nometric", "linearcomb", "curl",
        "gmc", "amdf", "coral"}

SMALL = """
[suite]
tasks = ["pendulum-av"]
models = ["metricmm", "concat", "gmc"]
seeds = [0, 1]
{extra}
[evaluate]
corruptions = ["failure"]
"""


def _load(tmp_path, extra: str):
    path = tmp_path / "s.toml"
    path.write_text(SMALL.format(extra=extra))
    return load_suite(path)


def test_seeds_by_model_replaces_the_seeds_of_the_models_it_names(tmp_path):
    suite = _load(tmp_path, "[suite.seeds_by_model]\nmetricmm = [0, 1, 2, 3]\nconcat = [5]")
    seeds: dict[str, list[int]] = {}
    for cfg in suite.runs:
        seeds.setdefault(cfg.model.name, []).append(cfg.seed)
    assert seeds == {"metricmm": [0, 1, 2, 3], "concat": [5], "gmc": [0, 1]}


@pytest.mark.parametrize("extra, key", [
    ("[suite.seeds_by_model]\ncurl = [0, 1]", "suite.seeds_by_model.curl"),
    ("[suite.seeds_by_model]\nmetricmm = [0, 0]", "suite.seeds_by_model.metricmm"),
    ("[suite.seeds_by_model]\nmetricmm = \"all\"", "suite.seeds_by_model.metricmm"),
])
def test_a_bad_seeds_by_model_is_one_line_naming_the_key(tmp_path, extra, key):
    with pytest.raises(SuiteError) as e:
        _load(tmp_path, extra)
    assert key in str(e.value) and "\n" not in str(e.value)


def test_the_reference_suite_is_the_study_the_issue_asks_for():
    """Nine models, 10 seeds for MetricMM and ConCat and 5 for the rest; every family at
    mods 1 and 2; failure persisting 3 and 10 frames; failure of each modality alone; a
    probe on every run; all at the paper's seven levels."""
    suite = load_suite(ROOT / "suites" / "reference.toml")
    per_model = Counter(cfg.model.name for cfg in suite.runs)
    assert set(per_model) == NINE
    assert per_model["metricmm"] == per_model["concat"] == 10
    assert all(per_model[m] >= 5 for m in NINE)
    assert {cfg.train.steps for cfg in suite.runs} == {8000}
    kinds = {"image": "rgb", "sound": "vector"}
    everything, persist, ablation = suite.grids
    assert everything.corruptions == "all" and everything.mods == [1, 2]
    assert set(everything.families(kinds, 1)) == set(CORRUPTIONS.names())
    assert (persist.corruptions, persist.persist) == (["failure"], [3, 10])
    assert (ablation.corruptions, ablation.modality) == (["failure"], ["image", "sound"])
    assert all(len(g.levels) == 7 for g in suite.grids)
    assert suite.probes and suite.probes[0].grid.levels == [0.0, 0.5]
