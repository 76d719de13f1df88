"""Budgeted adversaries (``mmbench.adversary``): the budget, the matched random baseline,
a policy that reads one modality, scoring that leaks nowhere, determinism, the CLI and the
suite."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from mmbench import results as schema
from mmbench.adversary import (
    ADVERSARIES,
    Adversary,
    Plan,
    check_budgets,
    parse_budgets,
    run_adversary,
)
from mmbench.agent import build_agent, run_episodes
from mmbench.cli import app
from mmbench.registry import UnknownName
from mmbench.resolve import resolve
from mmbench.tasks import make_env, make_task
from mmbench.wrappers import CorruptionSchedule, CorruptionWrapper, stream_rng
from tests.helpers import MatchTarget, shared_tiny_run  # noqa: F401 - registers the task

# -- the budget ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["random", "action", "critic"])
@pytest.mark.parametrize("budget", [0, 1, 5, 9, 30])
def test_the_budget_is_never_exceeded_and_always_spent_on_a_full_episode(name, budget):
    h = 10  # chances 1..9
    rng = np.random.default_rng(0)
    for episode in range(20):
        plan = ADVERSARIES.get(name).plan(budget, h, 2, 0, episode)
        spent = [t for t in range(1, h) if plan.choose(t, rng.random(2)) is not None]
        assert len(spent) == min(budget, h - 1) == plan.spent
        assert len(set(spent)) == len(spent) and all(1 <= t < h for t in spent)


def test_an_episode_that_ends_early_spends_no_more_than_the_budget():
    plan = ADVERSARIES.get("action").plan(5, 200, 2, 0, 0)
    spent = [t for t in range(1, 50) if plan.choose(t, np.array([t % 7, 0.0])) is not None]
    assert len(spent) <= 5


def test_random_matches_the_random_schedules_expected_corrupted_steps():
    """Budget B over an H-step episode is the schedule at p = B / H in expectation: the
    schedule's mean over many episodes sits within 5 standard errors of B, and the random
    adversary spends exactly B on every full episode, its modalities drawn uniformly."""
    h, budget, n = 50, 10, 2000
    sched = CorruptionSchedule(["a", "b"], budget / h, 1)
    counts = []
    for ep in range(n):
        sched.reset()
        counts.append(sum(bool(sched.step(stream_rng(0, ep, t), t)) for t in range(1, h + 1)))
    se = np.std(counts) / np.sqrt(n)
    assert abs(np.mean(counts) - budget) < 5 * se
    which = []
    for ep in range(n):
        plan = ADVERSARIES.get("random").plan(budget, h, 2, 0, ep)
        got = [plan.choose(t, None) for t in range(1, h)]
        assert sum(c is not None for c in got) == budget
        which += [c for c in got if c is not None]
    share = np.mean(np.asarray(which) == 0)
    assert abs(share - 0.5) < 5 * np.sqrt(0.25 / len(which))


def test_random_is_model_independent_and_seeded_by_evaluation_seed_and_episode():
    a = ADVERSARIES.get("random").plan(5, 200, 2, 3, 7).at
    assert a == ADVERSARIES.get("random").plan(5, 200, 2, 3, 7).at
    assert a != ADVERSARIES.get("random").plan(5, 200, 2, 3, 8).at
    assert a != ADVERSARIES.get("random").plan(5, 200, 2, 4, 7).at


def test_bad_budgets_and_names_are_refused_naming_the_value():
    with pytest.raises(ValueError, match="-3"):
        check_budgets([5, -3])
    with pytest.raises(ValueError, match="'x'"):
        parse_budgets("5,x")
    with pytest.raises(ValueError, match="twice"):
        parse_budgets("5,5")
    with pytest.raises(UnknownName, match="valid choices: action, critic, pgd, random"):
        ADVERSARIES.get("worst")


# -- a hand-made policy that reads one modality ----------------------------------------------

class _ReadsA(torch.nn.Module):
    """The action is what sensor ``a`` reads (MatchTarget's best action): ``b`` is
    ignored. The critic knows the reward: Q(x, a) = -(a - x)^2."""

    encoders_in_critic = False

    def __init__(self):
        super().__init__()
        self.device = torch.device("cpu")

        class Model:
            def initial_state(self):
                return None

            def act(self, obs, prev_action, state, *, evaluate):
                a = obs["a"].float()
                return a.reshape(a.shape[0], -1)[:, -1:], state  # the newest frame

        class Actor:
            def deterministic(self, f):
                return f

        self.model, self.actor = Model(), Actor()

    def critic(self, x, a):
        q = -((a - x) ** 2).sum(-1)
        return q, q


def _match_envs(n: int, family: str = "failure") -> list[CorruptionWrapper]:
    return [CorruptionWrapper(make_task("test/match-target"), family, 0.0, 1) for _ in range(n)]


@pytest.mark.parametrize("name", ["action", "critic"])
def test_a_policy_that_reads_one_modality_gets_the_whole_budget_there(name):
    agent = _ReadsA()
    envs = _match_envs(4)
    budget, episodes = 4, 12
    got = run_adversary(agent, envs, episodes, 0, name, budget)
    base = run_adversary(agent, envs, episodes, 0, "random", budget)
    for r in got:
        assert r["corrupted"] == {"a": budget, "b": 0}
        assert r["differed"]["a"] <= budget and r["differed"]["b"] == 0
        assert len(r["adversary_steps"]["a"]) == budget
    assert all(sum(r["corrupted"].values()) == budget for r in base)
    assert sum(r["corrupted"]["b"] for r in base) > 0  # random spends on both
    assert sum(r["return"] for r in got) < sum(r["return"] for r in base)


def test_scoring_leaks_neither_into_the_env_nor_into_the_models_state():
    """A real MetricMM (IDW keeps the fused latent as its state): the action adversary's
    recorded choices, replayed by an adversary that scores nothing, give the same returns
    bit for bit; at budget 0 every adversary is the clean evaluation."""
    cfg = resolve({"task": {"name": "pendulum-av", "params": {"image_size": 24,
                                                              "max_steps": 12}},
                   "model": {"name": "metricmm"}, "train": {"device": "cpu"}})
    torch.manual_seed(0)
    envs = [CorruptionWrapper(make_env(cfg.task, False), "gaussian", 0.0, 1) for _ in range(3)]
    agent = build_agent(cfg, envs[0], torch.device("cpu"), train=False)
    got = run_adversary(agent, envs, 3, 0, "action", 4)
    sets = ["image", "sound"]
    steps = {r["episode"]: {t: sets.index(k) for k, ts in r["adversary_steps"].items()
                            for t in ts} for r in got}

    class _Replay(Plan):
        def __init__(self, episode):
            super().__init__(4, 12, 2)
            self.at = steps[episode]

        def choose(self, t, scores):
            return self.at.get(t)

    class Replay(Adversary):
        def plan(self, budget, horizon, n_sets, seed, episode):
            return _Replay(episode)

    if "test-replay" not in ADVERSARIES:
        ADVERSARIES.register("test-replay", Replay(), "test only")
    again = run_adversary(agent, envs, 3, 0, "test-replay", 4)
    assert [r["return"] for r in again] == [r["return"] for r in got]
    clean = [r["return"] for r in run_episodes(agent, envs, 3, 0)]
    for name in ("random", "action", "critic"):
        assert [r["return"] for r in run_adversary(agent, envs, 3, 0, name, 0)] == clean


# -- the evaluator, the CLI and the suite ----------------------------------------------------

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return shared_tiny_run(tmp_path_factory)


def _evaluate(run: Path, results: Path, *args: str):
    return CliRunner().invoke(app, ["evaluate", str(run), "--corruption", "failure",
                                    "--episodes", "2", "--results", str(results), *args])


def test_evaluate_writes_one_cell_per_budget_deterministically(tiny_run, tmp_path):
    res = _evaluate(tiny_run, tmp_path / "a", "--adversary", "critic", "--budget", "0,3")
    assert res.exit_code == 0, res.output
    files = sorted(p.name for p in (tmp_path / "a").glob("*.parquet"))
    assert files == [f"{tiny_run.name}__failure__m1__k1__advcritic__b0__best__e0.parquet",
                     f"{tiny_run.name}__failure__m1__k1__advcritic__b3__best__e0.parquet"]
    df = pd.concat([pd.read_parquet(tmp_path / "a" / f) for f in files], ignore_index=True)
    assert list(df.columns) == list(schema.NAMES)
    assert set(df["adversary"]) == {"critic"} and sorted(set(df["budget"])) == [0, 3]
    assert df["level"].isna().all()
    b3 = df[df["budget"] == 3]
    assert all(sum(json.loads(c).values()) == 3 for c in b3["corrupted_steps"])
    steps = [json.loads(s) for s in b3["adversary_steps"]]
    assert all(sum(len(v) for v in s.values()) == 3 for s in steps)
    assert _evaluate(tiny_run, tmp_path / "b", "--adversary", "critic",
                     "--budget", "0,3").exit_code == 0
    again = pd.concat([pd.read_parquet(tmp_path / "b" / f) for f in files], ignore_index=True)
    pd.testing.assert_frame_equal(schema.without_timing(df), schema.without_timing(again))


def test_the_random_schedules_cells_keep_their_names_and_read_as_no_adversary(tiny_run,
                                                                             tmp_path):
    res = _evaluate(tiny_run, tmp_path, "--levels", "0,0.5")
    assert res.exit_code == 0, res.output
    (f,) = tmp_path.glob("*.parquet")
    assert f.name == f"{tiny_run.name}__failure__m1__k1__best__e0.parquet"
    df = pd.read_parquet(f)
    assert set(df["adversary"]) == {"none"} and set(df["budget"]) == {-1}
    assert set(df["adversary_steps"]) == {"null"}
    old = schema.with_legacy(df.drop(columns=["adversary", "budget", "adversary_steps"]))
    assert set(old["adversary"]) == {"none"} and set(old["budget"]) == {-1}


@pytest.mark.parametrize("args, says", [
    (["--budget", "5"], "--budget 5 needs --adversary"),
    (["--adversary", "worst", "--budget", "5"], "unknown adversary 'worst'"),
    (["--adversary", "action"], "needs --budget"),
    (["--adversary", "action", "--budget", "5,-2"], "--budget -2"),
    (["--adversary", "action", "--budget", "5", "--levels", "0.1"], "--levels with"),
    (["--adversary", "action", "--budget", "5", "--persist", "3"], "--persist 3"),
    (["--adversary", "action", "--budget", "5", "--record", "1"], "--record 1"),
])
def test_bad_adversary_options_are_one_line_exit_2_nothing_written(tiny_run, tmp_path, args,
                                                                  says):
    res = _evaluate(tiny_run, tmp_path / "r", *args)
    assert res.exit_code == 2, res.output
    assert says in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def _suite(tmp_path: Path, block: str) -> Path:
    p = tmp_path / "adv.toml"
    p.write_text(f"""
[suite]
name = "adv"
tasks = ["pendulum-av"]
models = ["concat"]
seeds = [0]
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
device = "cpu"
threads = 1
[sac]
batch_size = 8
{block}""")
    return p


ADV_BLOCK = """
[[evaluate]]
corruptions = ["failure"]
levels = [0.0, 0.5]
episodes = 1
[[evaluate]]
corruptions = ["failure"]
adversary = ["random", "action"]
budgets = [2, 5]
episodes = 1
"""


def test_a_suite_runs_adversary_cells_and_resumes_them(tmp_path):
    from mmbench.suite import load_suite, plan_suite, run_suite
    p = _suite(tmp_path, ADV_BLOCK)
    plan = plan_suite(load_suite(p))
    names = sorted(u.name for u in plan.cells)
    assert len(names) == 5 and sum("__adv" in n for n in names) == 4
    run_suite(p)
    assert all(u.done() for u in plan.cells)
    report = (tmp_path / "report.md").read_text()
    assert "Worst case" in report and "Reliance fingerprint" in report
    victim = next(u for u in plan.cells if "__advaction__b5" in u.name)
    kept = {u.name: u.path.stat().st_mtime_ns for u in plan.cells if u is not victim}
    victim.path.unlink()
    run_suite(p)
    assert victim.done()
    assert {u.name: u.path.stat().st_mtime_ns for u in plan.cells if u is not victim} == kept


@pytest.mark.parametrize("block, says", [
    ('[evaluate]\nadversary = "worst"\nbudgets = [5]', "unknown adversary 'worst'"),
    ('[evaluate]\nadversary = "action"', "budgets: empty list"),
    ('[evaluate]\nbudgets = [5]', "budgets without an adversary"),
    ('[evaluate]\nadversary = "action"\nbudgets = [-1]', "budgets: -1"),
    ('[evaluate]\nadversary = "action"\nbudgets = [5]\nlevels = [0.1]', "not levels"),
    ('[evaluate]\nadversary = "action"\nbudgets = [5]\npersist = [2]', "persist"),
    ('[evaluate]\nadversary = "pgd"\nbudgets = [5]\ncorruptions = ["failure"]',
     "attacks gaussian only"),
    ('[evaluate]\nadversary = ["critic", "pgd"]\nbudgets = [5]\ncorruptions = "all"',
     "attacks gaussian only"),
])
def test_bad_adversary_blocks_are_one_line_suite_errors(tmp_path, block, says):
    from mmbench.suite import SuiteError, load_suite
    with pytest.raises(SuiteError, match=says.replace("[", r"\[")):
        load_suite(_suite(tmp_path, block))


# -- the report --------------------------------------------------------------------------

def _adv_rows() -> pd.DataFrame:
    from tests.helpers import result_row
    rows = []
    for model in ("metricmm", "concat"):
        for seed in range(3):
            for adv, split in (("random", (1, 1)), ("action", (2, 0)), ("critic", (1, 1))):
                for e in range(2):
                    ret = -100.0 - 10 * (model == "concat") - 5 * (adv != "random") - seed
                    img = split[0] if model == "concat" else split[1]
                    rows.append(result_row(model=model, seed=seed, run_id=f"{model}{seed}",
                                           corruption="failure", level=float("nan"),
                                           episode=e, adversary=adv, budget=2, modality="any",
                                           corrupted_steps=json.dumps(
                                               {"image": img, "sound": 2 - img}),
                                           **{"return": ret}))
    return pd.DataFrame(rows)


def test_the_report_has_the_worst_case_and_the_fingerprint_in_every_format(tmp_path):
    from mmbench.report import render
    from mmbench.report.adversary import fingerprint, worst_case
    from tests.helpers import result_row
    df = _adv_rows()
    wc = worst_case(df)
    cell = wc[(wc["model"] == "concat") & (wc["adversary"] == "action")].iloc[0]
    assert cell["n"] == 3 and cell["lo"] < cell["point"] == -116.0 < cell["hi"]
    fp = fingerprint(df).set_index(["model", "adversary", "key"])["share"]
    assert fp[("concat", "action", "image")] == 1.0 and fp[("metricmm", "action", "image")] == 0
    md = render(df, "markdown")
    assert "### Worst case: pendulum-av, failure, mods 1" in md
    assert "| ConCat | 2 | 3 | -111.0 [" in md
    assert "| ConCat | action | 100% | 0% | 12 |" in md
    assert "Reliance fingerprint" in render(df, "latex")
    page = render(df, "html")
    assert 'id="adversaries"' in page and "data:image/png;base64" in page
    schedule = pd.DataFrame([result_row(modality="any")])
    assert "Budgeted adversaries" not in render(schedule, "markdown")


def test_the_python_api_evaluates_against_an_adversary(tiny_run, tmp_path):
    from mmbench import api
    df = api.evaluate(tiny_run, "failure", episodes=1, adversary="random", budgets=[2, 4],
                      results=tmp_path)
    assert sorted(df["budget"]) == [2, 4] and set(df["adversary"]) == {"random"}
    with pytest.raises(ValueError, match="without an adversary"):
        api.evaluate(tiny_run, "failure", budgets=[2], results=tmp_path)


# -- the gradient attack (white box, gaussian) ---------------------------------------------

def _pgd_setup(critic_input: str = "state"):
    """A tiny untrained MetricMM on a short pendulum, 3 envs one step into their episodes,
    with every candidate set's random gaussian draw (where the descent starts)."""
    from mmbench.adversary import candidate_rng, candidate_sets
    cfg = resolve({"task": {"name": "pendulum-av", "params": {"image_size": 24,
                                                              "max_steps": 12}},
                   "model": {"name": "metricmm"}, "sac": {"critic_input": critic_input},
                   "train": {"device": "cpu"}})
    torch.manual_seed(0)
    envs = [CorruptionWrapper(make_env(cfg.task, False), "gaussian", 0.0, 1) for _ in range(3)]
    agent = build_agent(cfg, envs[0], torch.device("cpu"), train=False)
    clean, infos = [], []
    for i, e in enumerate(envs):
        e.reset(seed=i, options={"episode": i})
        o, *_, info = e.step(np.zeros(1, np.float32))
        clean.append(o)
        infos.append(info)
    sets = candidate_sets(envs[0].schedule.candidates, 1)
    start = [[envs[j].apply(clean[j], infos[j], list(s), candidate_rng(0, j, 1, c))
              for c, s in enumerate(sets)] for j in range(3)]
    return agent, envs, clean, infos, sets, start


def _q(agent, infos, cands):
    from mmbench.agent import obs_to_torch
    obs = {k: np.stack([o[k] for o in cands]) for k in cands[0]}
    with torch.no_grad():
        f, _ = agent.model.act(obs_to_torch(obs, agent.device), None, None, evaluate=True)
        x = torch.as_tensor(np.stack([i["state"] for i in infos]))
        return torch.min(*agent.critic(x, agent.actor.deterministic(f))).numpy()


def test_the_gradient_attack_stays_within_the_familys_scale_and_its_modality():
    from mmbench.adversary import pgd
    from mmbench.corruptions.families import gaussian_sigma
    agent, envs, clean, infos, sets, start = _pgd_setup()
    out = pgd(agent, envs, [0, 1, 2], clean, infos, sets, start, None, None, 3)
    for j in range(3):
        for c, keys in enumerate(sets):
            for k, x in out[j][c].items():
                assert x.dtype == clean[j][k].dtype and x.shape == clean[j][k].shape
                if k not in keys:  # the other modality: as the family's draw left it (clean)
                    np.testing.assert_array_equal(x, clean[j][k])
                    continue
                ctx = envs[j].context(k, infos[j])
                sigma = np.asarray(gaussian_sigma(envs[j].params, ctx), np.float64)
                d = x.astype(np.float64) - clean[j][k].astype(np.float64)
                assert (np.abs(d) <= sigma + 1e-5).all()  # every element within +-sigma
                assert (x >= np.asarray(ctx.low) - 1e-6).all()
                assert (x <= np.asarray(ctx.high) + 1e-6).all()
                assert np.abs(d).max() > 0  # it did move the observation


def test_the_gradient_attack_lowers_the_critic_below_the_random_draw_it_starts_from():
    from mmbench.adversary import pgd
    agent, envs, clean, infos, sets, start = _pgd_setup()
    out = pgd(agent, envs, [0, 1, 2], clean, infos, sets, start, None, None, 3)
    for c in range(len(sets)):
        q_start = _q(agent, infos, [start[j][c] for j in range(3)])
        q_pgd = _q(agent, infos, [out[j][c] for j in range(3)])
        assert q_pgd.mean() < q_start.mean(), (sets[c], q_start, q_pgd)


def test_the_gradient_adversary_spends_its_budget_and_is_deterministic():
    agent, envs, *_ = _pgd_setup()
    a = run_adversary(agent, envs, 3, 0, "pgd", 4)
    assert all(sum(r["corrupted"].values()) == 4 for r in a)  # 11 chances per episode
    b = run_adversary(agent, envs, 3, 0, "pgd", 4)
    assert [r["return"] for r in a] == [r["return"] for r in b]
    assert [r["adversary_steps"] for r in a] == [r["adversary_steps"] for r in b]


def test_the_gradient_adversary_attacks_gaussian_only(tiny_run, tmp_path):
    from mmbench.adversary import check_family
    check_family("pgd", "gaussian")
    check_family("critic", "failure")  # the others attack any family
    with pytest.raises(ValueError, match="attacks gaussian only.*not 'failure'"):
        check_family("pgd", "failure")
    res = CliRunner().invoke(app, ["evaluate", str(tiny_run), "--corruption", "patches",
                                   "--adversary", "pgd", "--budget", "5",
                                   "--results", str(tmp_path / "res")])
    assert res.exit_code == 2 and "attacks gaussian only" in res.output
    assert not (tmp_path / "res").exists()
