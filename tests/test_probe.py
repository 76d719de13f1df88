"""``mmbench probe``: the metrics on synthetic latents where each answer is known, the model
method every model answers, and the probe of a tiny trained pendulum run end to end (its
episodes are ``evaluate``'s), its command line and its suite unit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from mmbench import probe as P
from mmbench.agent import obs_to_torch
from mmbench.cli import app
from mmbench.evaluate import Cell, Evaluator
from mmbench.models import MODELS, build_model
from mmbench.resolve import resolve
from mmbench.tasks import make_task
from tests.helpers import shared_tiny_run, tiny_suite

# -- synthetic latents ---------------------------------------------------------------------


def line(length: int, dim: int = 8, seed: int = 0) -> np.ndarray:
    """A perfect metric latent: unit steps along one direction, z_t = t u."""
    u = np.random.default_rng(seed).normal(size=dim)
    return np.arange(length)[:, None] * (u / np.linalg.norm(u))[None, :]


def episode(latents, features, prediction=None, weights=None, corrupted=None, state=None,
            i: int = 0) -> P.Episode:
    t, n = latents.shape[:2]
    return P.Episode(i, latents, features, prediction, weights,
                     np.zeros((t, n), bool) if corrupted is None else corrupted,
                     np.zeros((t, 3)) if state is None else state, 0.0, t)


FIXED = {"task": "pendulum-av", "variant": "", "model": "metricmm", "seed": 0,
         "checkpoint": "best", "checkpoint_step": 1, "corruption": "gaussian", "mods": 1,
         "modality": "any", "eval_seed": 0, "fit_seed": 1, "unit_target": True,
         "run_id": "r", "config_hash": "h", "version": "v", "corruption_params": "{}",
         "cell_seconds": 0.0}


def test_a_perfect_metric_latent_has_spearman_1_and_unit_steps():
    trajs = [line(40, seed=s) for s in range(3)]
    fid = P.temporal_fidelity(trajs, horizon=10)
    assert fid["spearman"] == pytest.approx(1.0)
    assert fid["dist_gap"] == pytest.approx(list(range(1, 11)))
    assert fid["pairs"] == 3 * sum(40 - d for d in range(1, 11))
    assert P.step_norms(trajs) == pytest.approx(np.ones(3 * 39))


def test_a_random_latent_has_spearman_near_0():
    rng = np.random.default_rng(1)
    fid = P.temporal_fidelity([rng.normal(size=(200, 8)) for _ in range(5)], horizon=10)
    # ~9,700 pairs, their distances independent of the gap: rho's null sd ~ 1/sqrt(n) ~ 0.01
    # (less independent within an episode: pairs share points), 0.05 is >= 3 such sds
    assert abs(fid["spearman"]) < 0.05


def test_auroc_is_the_pairwise_rank_statistic_with_ties():
    rng = np.random.default_rng(2)
    s = rng.integers(0, 5, 300).astype(float)  # many ties
    y = rng.random(300) < 0.3
    pos, neg = s[y], s[~y]
    brute = ((pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
             ) / (len(pos) * len(neg))
    assert P.auroc(s, y) == pytest.approx(brute)
    assert np.isnan(P.auroc(s, np.zeros(300, bool)))


def test_a_separating_score_has_auroc_1_and_a_random_one_about_half():
    rng = np.random.default_rng(3)
    y = rng.random(4000) < 0.3
    assert P.auroc(np.where(y, 10.0, 0.0) + rng.random(4000), y) == 1.0
    tpr = P.roc_tpr(np.where(y, 10.0, 0.0) + rng.random(4000), y)
    assert tpr[0] == 1.0 and tpr[-1] == 1.0
    # null sd of the AUROC: sqrt((n1 + n0 + 1) / (12 n1 n0)) ~ 0.01 at n1 ~ 1200, n0 ~ 2800;
    # 0.05 is 5 of them
    assert abs(P.auroc(rng.random(4000), y) - 0.5) < 0.05
    curve = P.roc_tpr(rng.random(4000), y)
    assert curve[0] <= 0.05 and curve[-1] == 1.0 and np.all(np.diff(curve) >= 0)


def test_ridge_decodes_a_linear_latent_with_r2_1():
    rng = np.random.default_rng(4)
    w, b = rng.normal(size=(8, 3)), rng.normal(size=3)
    x_fit, x_test = rng.normal(size=(500, 8)), rng.normal(size=(300, 8))
    ridge = P.ridge_fit(x_fit, x_fit @ w + b)
    assert P.r2_score(x_test @ w + b, ridge.predict(x_test)) > 0.999
    # a latent that carries nothing of the state: R^2 at or below 0
    y = rng.normal(size=(300, 3))
    assert P.r2_score(y, P.ridge_fit(x_fit, rng.normal(size=(500, 3))).predict(x_test)) < 0.05


def test_pca_recovers_the_plane_of_a_planar_trajectory():
    rng = np.random.default_rng(5)
    basis = np.linalg.qr(rng.normal(size=(16, 2)))[0].T  # 2 orthonormal axes in 16-d
    xy = rng.normal(size=(100, 2)) * [3.0, 1.0]
    mean, axes = P.pca_basis(xy @ basis + 7.0)
    proj = (xy @ basis + 7.0 - mean) @ axes.T
    # the points span a plane: its projection on the first two axes is an isometry
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    assert np.abs(np.linalg.norm(proj[:, None] - proj[None], axis=-1) - d).max() < 1e-8
    assert proj[:, 0].var() > proj[:, 1].var()  # the first axis the wider


def test_anomaly_score_to_the_prediction_or_the_other_modalities():
    z = np.array([[[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]]])  # one step, three modalities
    assert P.anomaly_scores(z, np.zeros((1, 2)))[0] == pytest.approx([0.0, 5.0, 10.0])
    # mean of the others: (4.5, 6), (3, 4), (1.5, 2)
    assert P.anomaly_scores(z, None)[0] == pytest.approx([7.5, 0.0, 7.5])


def test_cell_rows_of_a_perfect_model():
    """Metric latents, a prediction on the clean latent and the corrupted modality far
    from it: spearman 1, |dz| = 1, AUROC 1, IDW-like weights low on the corrupted one."""
    rng = np.random.default_rng(6)

    def eps(corrupt: bool, n: int = 4) -> list[P.Episode]:
        out = []
        for i in range(n):
            z = line(50, seed=i)
            bad = (rng.random((50, 2)) < 0.3) & corrupt
            bad[:, 1] &= ~bad[:, 0]  # one modality at a time (mods 1)
            bad[0] = False
            lat = np.stack([z, z], 1) + 1e-3 * rng.normal(size=(50, 2, 8))
            lat = lat + 20.0 * bad[..., None]
            w = np.where(bad, 0.05, 1.0)
            w = w / w.sum(1, keepdims=True)
            state = 2.0 * z[:, :3] + 1.0  # linear in the latent: decodable
            out.append(episode(lat, z, z + 1e-3 * rng.normal(size=z.shape), w, bad, state, i))
        return out

    rows = P.cell_rows(FIXED, ["image", "sound"], eps(False), {0.0: eps(False),
                                                                0.5: eps(True)}, horizon=5)
    df = P.frame(rows)
    assert list(df.columns) == list(P.NAMES)
    assert len(df) == 2 * 3
    clean = df[(df.level == 0.0) & (df.latent == P.FUSED)].iloc[0]
    assert clean.spearman == pytest.approx(1.0)
    assert clean.step_norm_mean == pytest.approx(1.0)
    assert np.isnan(clean.auroc) and clean.corrupted_obs == 0
    assert clean.weight_clean == pytest.approx(0.5)
    assert clean.r2 > 0.99
    noisy = df[df.level == 0.5].set_index("latent")
    assert (noisy.auroc == 1.0).all()
    assert (noisy.weight_corrupted < 0.1).all() and (noisy.weight_clean > 0.45).all()
    assert noisy.loc["fused", "corrupted_obs"] == (noisy.loc["image", "corrupted_obs"]
                                                   + noisy.loc["sound", "corrupted_obs"])
    traj = json.loads(noisy.loc["fused", "trajectory"])
    assert traj["colour"] == "angle" and len(traj["xy"]) == 50 == len(traj["c"])
    assert noisy.loc["image", "trajectory"] == "null"


def test_without_a_prediction_the_score_is_against_the_other_modality():
    """Two modalities and no prediction: corruption is detected, but the score cannot
    tell which of the two it hit (both get the same distance)."""
    rng = np.random.default_rng(7)
    z = line(200)
    bad = rng.random((200, 2)) < 0.2
    bad[:, 1] &= ~bad[:, 0]  # one modality at a time
    bad[0] = False
    lat = np.stack([z, z], 1) + 1e-3 * rng.normal(size=(200, 2, 8)) + 20.0 * bad[..., None]
    rows = P.cell_rows(FIXED, ["a", "b"], [episode(np.stack([z, z], 1), z)],
                       {0.5: [episode(lat, z, corrupted=bad)]}, horizon=3)
    df = P.frame(rows).set_index("latent")
    # a clean observation at a step whose other modality is corrupted scores as high as a
    # corrupted one (a coin flip against each), every other clean one low: the AUROC is
    # 1 - 0.5 x (those clean observations) / (all clean observations)
    for lat, partners in (("a", bad[1:, 1]), ("b", bad[1:, 0]), ("fused", bad[1:])):
        want = 1 - 0.5 * partners.sum() / df.loc[lat, "clean_obs"]
        assert df.loc[lat, "auroc"] == pytest.approx(want, abs=0.03), lat
        assert df.loc[lat, "auroc"] < 0.95
    assert not df.has_prediction.any() and not df.has_weights.any()
    assert df.weight_clean.isna().all()


# -- the model method ----------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(MODELS.names()))
def test_probe_step_acts_as_act(name):
    """``probe_step`` returns ``act(..., evaluate=True)``'s features and state, step after
    step: the probe never changes what the policy does."""
    env = make_task("pendulum-av", {"image_size": 24})
    try:
        cfg = resolve({"model": {"name": name}})
        torch.manual_seed(0)
        model = build_model(cfg, env.observation_space, env.get_wrapper_attr("modality_kinds"),
                            int(env.action_space.shape[0]), int(env.unwrapped.state_dim))
        model.eval()
        obs = [env.reset(seed=s)[0] for s in range(2)]
        batch = obs_to_torch({k: np.stack([o[k] for o in obs]) for k in obs[0]}, "cpu")
        s_act = s_probe = model.initial_state()
        prev = None
        for _ in range(3):
            feats, s_act = model.act(batch, prev, s_act, evaluate=True)
            step = model.probe_step(batch, prev, s_probe)
            s_probe = step.state
            assert torch.equal(feats, step.features)
            assert (s_act is None) == (s_probe is None)
            if s_act is not None:
                assert torch.equal(s_act, s_probe)
            assert step.latents.shape == (2, len(model.keys), model.latent_dim)
            if step.weights is not None:
                assert step.weights.shape == (2, len(model.keys))
            if step.prediction is not None:
                assert step.prediction.shape == (2, model.latent_dim)
            prev = torch.full((2, model.action_dim), 0.3)
    finally:
        env.close()


def test_which_models_expose_a_prediction_and_weights():
    env = make_task("pendulum-av", {"image_size": 24})
    try:
        o = env.reset(seed=0)[0]
        batch = obs_to_torch({k: v[None] for k, v in o.items()}, "cpu")
        got = {}
        for name in ("metricmm", "amdf", "linearcomb", "concat", "coral", "gmc", "curl"):
            m = build_model(resolve({"model": {"name": name}}), env.observation_space,
                            env.get_wrapper_attr("modality_kinds"), 1, 3)
            st = m.probe_step(batch, None, m.initial_state())
            got[name] = (st.prediction is not None, st.weights is not None)
        assert got == {"metricmm": (True, True), "amdf": (True, True),
                       "linearcomb": (False, True), "concat": (False, False),
                       "coral": (False, False), "gmc": (False, False), "curl": (False, False)}
    finally:
        env.close()


# -- a tiny trained run, end to end --------------------------------------------------------

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny MetricMM and ConCat runs, trained once a session (other modules read the
    same runs)."""
    return {m: shared_tiny_run(tmp_path_factory, m) for m in ("metricmm", "concat")}


def test_the_probe_of_a_tiny_run_plays_evaluates_episodes(runs, tmp_path):
    cell = P.ProbeCell("gaussian", 1, (0.0, 0.5), 3, horizon=5)
    pr = P.Prober(runs["metricmm"], results=tmp_path, batch=2)
    df = pr.probe(cell)
    assert list(df.columns) == list(P.NAMES)
    assert {str(k): str(v) for k, v in df.dtypes.items()} == P.DTYPES
    assert len(df) == 2 * 3 and set(df.latent) == {"image", "sound", P.FUSED}
    ev = Evaluator(runs["metricmm"], results=tmp_path / "eval", batch=2).evaluate(
        Cell("gaussian", 1, (0.0, 0.5), 3))
    for level, eps in pr.episodes.items():
        want = ev[ev.level == level].sort_values("episode")
        assert [e.ret for e in eps] == want["return"].tolist()
        assert [e.length for e in eps] == want["length"].tolist()
        assert [int(e.corrupted.sum()) for e in eps] == [
            sum(json.loads(c).values()) for c in want["corrupted_steps"]]
    fused = df[df.latent == P.FUSED].set_index("level")
    assert fused.loc[0.0, "weight_clean"] == pytest.approx(0.5)  # IDW weights sum to 1
    assert fused.has_prediction.all() and fused.unit_target.all()
    assert fused.loc[0.5, "corrupted_obs"] > 0 and 0 <= fused.loc[0.5, "auroc"] <= 1
    assert fused.loc[0.0, "fit_episodes"] == 3
    # its own cell file, which the evaluation store and the report never read
    files = list((tmp_path / "probe").glob("*.parquet"))
    assert [f.name for f in files] == [pr.cell_file(cell)]
    assert not list(tmp_path.glob("*.parquet"))
    pd.testing.assert_frame_equal(P.read_probe(tmp_path), df)


def test_cli_probe_writes_cells_and_prints_a_summary(runs, tmp_path):
    res = CliRunner().invoke(app, ["probe", str(runs["metricmm"]), str(runs["concat"]),
                                   "--corruption", "failure", "--levels", "0,0.5",
                                   "--episodes", "2", "--horizon", "4",
                                   "--results", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "spearman" in res.output and "pendulum-av__concat__seed0 failure" in res.output
    df = P.read_probe(tmp_path)
    assert set(df.model) == {"metricmm", "concat"} and set(df.corruption) == {"failure"}
    assert not df[df.model == "concat"].has_weights.any()


@pytest.mark.parametrize("args, msg", [
    (["--corruption", "nope"], "unknown corruption 'nope'; valid choices"),
    (["--levels", "0,2"], "level 2 outside [0, 1]"),
    (["--horizon", "0"], "--horizon 0"),
    (["--fit-seed", "0"], "--fit-seed 0"),
    (["--checkpoint", "mid"], "valid choices: best, final"),
    (["--modality", "lidar"], "valid choices: any, image, sound"),
    (["--mods", "3"], "--mods 3"),
    (["--episodes", "0"], "--episodes"),
])
def test_cli_probe_refuses_bad_values_before_any_work(runs, tmp_path, args, msg):
    out = tmp_path / "results"
    res = CliRunner().invoke(app, ["probe", str(runs["concat"]), *args, "--results", str(out)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and msg in lines[0], res.output
    assert not out.exists()


def test_cli_probe_of_a_missing_run_folder(tmp_path):
    res = CliRunner().invoke(app, ["probe", str(tmp_path / "nope"), "--results",
                                   str(tmp_path / "r")])
    assert res.exit_code == 2 and "not found" in res.output
    assert not (tmp_path / "r").exists()


# -- the suite unit ------------------------------------------------------------------------

PROBE_BLOCK = """
[[probe]]
corruptions = ["gaussian"]
levels = [0.0, 1.0]
episodes = 1
horizon = 3
"""


def test_a_suite_probe_unit_runs_reports_and_resumes(tmp_path, monkeypatch):
    from mmbench.suite import load_suite, plan_suite, run_suite
    p = tiny_suite(tmp_path, '["gaussian"]', "[0.0, 1.0]", extra=PROBE_BLOCK)
    res = CliRunner().invoke(app, ["run", str(p), "--dry-run"])
    assert res.exit_code == 0 and "probe cells: 2 to do, 0 done" in res.output
    report = run_suite(p)
    plan = plan_suite(load_suite(p))
    assert len(plan.probes) == 2 and all(u.done() for u in plan.probes)
    files = sorted((tmp_path / "results" / "probe").glob("*.parquet"))
    assert [f.name for f in files] == sorted(u.name for u in plan.probes)
    assert len(list((tmp_path / "results").glob("*.parquet"))) == 2  # the eval cells alone
    text = report.read_text()
    assert "## Probe" in text and "Spearman" in text
    assert "Probe" in report.with_suffix(".tex").read_text()
    assert list(report.with_suffix("").glob("probe_distance_*.png"))
    status = CliRunner().invoke(app, ["status", str(p)]).output
    assert "probe cells: 2 — done 2, running 0, failed 0, left 0" in status
    # done probe cells are skipped on a re-run
    stamps = [f.stat().st_mtime_ns for f in files]

    def no(*a, **kw):
        raise AssertionError("a done probe cell was probed again")
    monkeypatch.setattr(P.Prober, "probe", no)
    run_suite(p)
    assert [f.stat().st_mtime_ns for f in files] == stamps
    # a changed block (more episodes) makes them stale: redone
    monkeypatch.undo()
    p2 = tiny_suite(tmp_path, '["gaussian"]', "[0.0, 1.0]",
                    extra=PROBE_BLOCK.replace("episodes = 1", "episodes = 2"))
    assert [u.state() for u in plan_suite(load_suite(p2)).probes] == ["stale", "stale"]


@pytest.mark.parametrize("block, key", [
    ("horizon = 0", "probe[0].horizon"),
    ("horizonn = 3", "probe[0].horizonn: unknown key; valid choices"),
    ("fit_seed = 0", "probe[0].fit_seed"),
    ('corruptions = ["nope"]', "probe[0].corruptions"),
    ("levels = [0.0, 2.0]", "probe[0].levels"),
    ("mods = [3]", "probe[0].mods"),
    ('modality = ["lidar"]', "probe[0].modality"),
])
def test_a_bad_probe_block_is_one_suite_error(tmp_path, block, key):
    from mmbench.suite import SuiteError, load_suite
    p = tiny_suite(tmp_path, '["gaussian"]', extra=f"\n[[probe]]\n{block}\n")
    with pytest.raises(SuiteError) as e:
        load_suite(p)
    assert key in str(e.value) and "\n" not in str(e.value)


# -- the report ----------------------------------------------------------------------------

def test_report_adds_the_probe_section_and_figures(runs, tmp_path):
    from mmbench.report import render
    from mmbench.report.load import load_results
    res = tmp_path / "results"
    for m in ("metricmm", "concat"):
        P.Prober(runs[m], results=res, batch=2).probe(P.ProbeCell("gaussian", 1, (0.0, 0.5),
                                                                  2, horizon=3))
    cli = CliRunner()
    # probe cells only: the probe's section alone, in every format
    md = cli.invoke(app, ["report", "--results", str(res), "--figures", str(tmp_path / "f")])
    assert md.exit_code == 0, md.output
    assert "## Probe" in md.output and "| MetricMM | 0.5 | 1 |" in md.output
    assert "too few" not in md.output  # n stated in its column, no interval at n = 1
    figs = {p.name for p in (tmp_path / "f").iterdir()}
    assert {"probe_distance_pendulum-av_gaussian_m1.png", "probe_roc_pendulum-av_gaussian_m1.png",
            "probe_trajectory_pendulum-av_gaussian_m1.png"} <= figs
    tex = cli.invoke(app, ["report", "--results", str(res), "--format", "latex",
                           "--standalone"]).output
    assert "\\subsection*{Probe}" in tex and tex.rstrip().endswith("\\end{document}")
    page = cli.invoke(app, ["report", "--results", str(res), "--format", "html"]).output
    assert '<h2 id="probe">' in page and "data:image/png;base64" in page
    # beside evaluation cells: the report of before, then the probe's section
    Evaluator(runs["concat"], results=res, batch=2).evaluate(Cell("gaussian", 1, (0.0, 0.5), 2))
    out = cli.invoke(app, ["report", "--results", str(res)]).output
    before = render(load_results(res), "markdown", source=str(res))
    assert out.startswith(before) and "## Probe" in out[len(before):]
    assert "## Probe" not in before


def test_the_probe_page_holds_the_generated_columns():
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    assert "<!-- mmbench:probe-schema -->" in (root / "docs" / "probe.md").read_text()
    spec = importlib.util.spec_from_file_location("hooks", root / "docs" / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    page = hooks.on_page_markdown("<!-- mmbench:probe-schema -->", None, None, None)
    assert all(f"`{c.name}`" in page for c in P.COLUMNS)


def test_a_probe_unit_travels_as_a_spec_and_asks_a_cells_gpu_share(tmp_path):
    from mmbench.suite import load_suite, plan_suite
    from mmbench.suite.backends import RayBackend
    from mmbench.suite.units import ProbeUnit, unit_from_spec
    p = tiny_suite(tmp_path, '["gaussian"]', extra=PROBE_BLOCK)
    u = plan_suite(load_suite(p)).probes[0]
    back = unit_from_spec(u.spec())
    assert isinstance(back, ProbeUnit) and (back.name, back.key) == (u.name, u.key)
    assert back.path == tmp_path / "results" / "probe" / u.name and back.state() == "new"
    spec = u.spec()
    spec["run"]["cfg"]["train"]["device"] = "cuda"
    assert RayBackend(gpus_per_run=0.5, gpus_per_cell=0.25).resources(spec, 1)["num_gpus"] == 0.25
