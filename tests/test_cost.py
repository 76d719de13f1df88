"""What a result cost: a run folder records its parameters, time, throughput and memory
(``config.json``'s ``"cost"``, outside the hash), each cell its wall time and speed, and
the report turns the run folders into a cost table in each format."""

from __future__ import annotations

import json

import pytest

from mmbench.evaluate import Cell, Evaluator
from mmbench.report import render
from mmbench.resolve import resolve
from mmbench.train import run_status

TINY = {"task": {"params": {"image_size": 24, "max_steps": 30}}, "sac": {"batch_size": 16},
        "train": {"steps": 90, "learning_starts": 40, "eval_every": 60, "eval_episodes": 1,
                  "device": "cpu", "threads": 1, "buffer_size": 500}}
MODELS = ("concat", "metricmm")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from mmbench.train import train
    root = tmp_path_factory.mktemp("runs")
    out = {m: train(resolve(TINY, {"model": {"name": m}}), root, progress=False) for m in MODELS}
    return root, out


@pytest.fixture(scope="module")
def results(runs, tmp_path_factory):
    folder = tmp_path_factory.mktemp("results")
    frames = {m: Evaluator(d, batch=2, results=folder).evaluate(Cell("gaussian", 1, (0.5,), 2))
              for m, d in runs[1].items()}
    return folder, frames


def test_a_run_records_what_it_cost_outside_its_hash(runs):
    root, dirs = runs
    meta = json.loads((dirs["concat"] / "config.json").read_text())
    cost = meta["cost"]
    assert set(cost["parameters"]) == {"encoders", "fusion", "actor", "critic"}
    assert all(isinstance(n, int) and n > 0 for n in cost["parameters"].values())
    assert cost["env_steps"] == 90 and cost["from_step"] == 0
    assert cost["train_seconds"] > 0 and cost["env_steps_per_second"] > 0
    assert cost["updates"] > 0 and cost["updates_per_second"] > 0
    assert cost["peak_rss_mb"] > 10 and cost["peak_gpu_mb"] is None  # trained on the CPU
    assert cost["torch_threads"] == 1 and cost["cpu"]["isa"]
    # the record is no part of the config: the run still reads as finished under it
    cfg = resolve(TINY, {"model": {"name": "concat"}})
    assert run_status(dirs["concat"], cfg) == "finished"


def test_each_cell_records_its_wall_time_and_speed(results):
    _, frames = results
    for df in frames.values():
        assert df["cell_seconds"].nunique() == 1 and (df["cell_seconds"] > 0).all()
        want = df["length"].sum() / df["cell_seconds"].iloc[0]
        assert df["steps_per_second"].iloc[0] == pytest.approx(want)


@pytest.mark.parametrize("fmt", ["markdown", "latex", "html"])
def test_the_report_has_a_cost_table_per_model_and_task(runs, results, fmt):
    from mmbench.report import load_results
    df = load_results(results[0])
    text = render(df, fmt, runs=runs[0], made_on=False)
    assert "Cost" in text and "Training hours" in text
    for name in ("ConCat", "MetricMM"):
        assert name in text
    assert "Cost" not in render(df, fmt, made_on=False).replace("#cost", "")  # no runs: none


def test_the_cost_table_lists_one_row_per_model(runs, results):
    from mmbench.report import load_results
    from mmbench.report.cost import cost_frame
    from mmbench.report.load import find_runs
    cost = cost_frame(find_runs(runs[0]), load_results(results[0]))
    assert sorted(cost["model"]) == sorted(MODELS)
    assert (cost["seeds"] == 1).all() and (cost["parameters"] > 0).all()
    assert (cost["eval_sps"] > 0).all() and cost["gpu_mb"].isna().all()


def test_the_return_against_cost_figure_has_one_panel_per_task(runs, results, tmp_path):
    from mmbench.report import figures, load_results
    df = load_results(results[0])
    paths = figures(df, tmp_path / "fig", runs=runs[0], pdf=False)
    assert tmp_path / "fig" / "cost_pendulum-av.png" in paths
    page = render(df, "html", runs=runs[0], made_on=False)
    assert 'alt="cost_pendulum-av"' in page
    assert "cost_pendulum-av" not in render(df, "html", made_on=False)  # no runs: none


def test_a_bundle_carries_its_runs_cost_into_the_report(runs, results, tmp_path):
    from mmbench.bundle import cost_runs, load_sources, write_bundle
    for name in ("lab-x", "lab-y"):
        write_bundle(results[0], tmp_path / f"{name}.tar.gz", runs[0])
    one = [tmp_path / "lab-x.tar.gz"]
    text = render(load_sources(one), "markdown", cost_runs=cost_runs(one), made_on=False)
    assert "## Cost" in text and "| pendulum-av | ConCat | 1 |" in text
    both = [tmp_path / "lab-x.tar.gz", tmp_path / "lab-y.tar.gz"]
    found = cost_runs(both)
    assert sorted(r.model for r in found) == ["concat @ lab-x", "concat @ lab-y",
                                             "metricmm @ lab-x", "metricmm @ lab-y"]
    text = render(load_sources(both), "markdown", cost_runs=found, made_on=False)
    assert text.count("| pendulum-av |") >= 4 and "@ lab-y" in text.split("## Cost")[1]


def test_the_recorded_parameter_counts_are_the_networks_widths(runs):
    """The actor and the twin critics counted from their widths (``layers`` hidden layers of
    ``hidden`` units: weights and biases per Linear), not by the code that recorded them:
    a count of the wrong module, or of one Q network of two, differs."""
    import torch

    from mmbench.agent import build_agent
    from mmbench.tasks import make_env

    _, dirs = runs
    for m, d in dirs.items():
        cost = json.loads((d / "config.json").read_text())["cost"]["parameters"]
        cfg = resolve(TINY, {"model": {"name": m}})
        env = make_env(cfg.task)
        agent = build_agent(cfg, env, torch.device("cpu"), train=False)
        env.close()
        h, n, a = cfg.sac.hidden, cfg.sac.layers, int(env.action_space.shape[0])

        def mlp(inp: int, out: int, h=h, n=n) -> int:
            return (inp + 1) * h + (n - 1) * (h + 1) * h + (h + 1) * out

        critic_in = (agent.model.feature_dim if cfg.sac.critic_input == "latent"
                     else agent.model.state_dim)
        assert cost["actor"] == mlp(agent.model.feature_dim, 2 * a), m
        assert cost["critic"] == 2 * mlp(critic_in + a, 1), m
        buffers = {k for k, _ in agent.model.encoders.named_buffers()}
        enc = sum(t.numel() for k, t in agent.model.encoders.state_dict().items()
                  if k not in buffers)
        assert cost["encoders"] == enc, m
