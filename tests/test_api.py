"""The Python API: ``mmbench.train / evaluate / report / load_results`` do what the
command line does, ``import mmbench`` stays light, and ``mmbench.CorruptionWrapper`` runs
the evaluation's schedule on an env mmbench does not ship, passing ``check_env``."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import mmbench

TINY = {"task": {"params": {"image_size": 24, "max_steps": 30}},
        "train": {"learning_starts": 40, "eval_every": 60, "eval_episodes": 1,
                  "device": "cpu", "threads": 1},
        "sac": {"batch_size": 8}}


def test_import_is_light_and_the_api_lazy():
    code = ("import sys, mmbench; heavy = [m for m in ('torch', 'pandas', 'mmbench.api', "
            "'mmbench.train', 'mmbench.report', 'mmbench.plugins') if m in sys.modules]; "
            "print(heavy)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.strip() == "[]"


def test_the_api_names_are_also_the_submodules():
    import mmbench.train as trainer_module
    from mmbench.evaluate import Evaluator
    assert callable(mmbench.train) and mmbench.train is trainer_module
    assert mmbench.train.Trainer is trainer_module.Trainer  # the module's contents stay
    assert mmbench.evaluate.Evaluator is Evaluator and callable(mmbench.report)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mmbench.nope  # noqa: B018


def test_train_evaluate_load_and_report(tmp_path):
    run = mmbench.train("pendulum-av", "concat", steps=90, overrides=TINY,
                        out=tmp_path / "runs")
    assert (run / "config.json").is_file()
    again = mmbench.train("pendulum-av", "concat", steps=90, overrides=TINY,
                          out=tmp_path / "runs")
    assert again == run  # finished: not trained twice
    df = mmbench.evaluate(run, "failure", levels=[0.0, 1.0], episodes=2,
                          results=tmp_path / "results")
    assert len(df) == 4 and set(df["level"]) == {0.0, 1.0}
    assert len(list((tmp_path / "results").glob("*.parquet"))) == 1
    # overlapped: each level its own forward batch, so the returns round otherwise; the
    # episodes, their lengths and corruption events are the same
    over = mmbench.evaluate(run, "failure", levels=[0.0, 1.0], episodes=2,
                            results=tmp_path / "overlapped", overlap=True)
    for col in ("level", "episode", "length", "corrupted_steps"):
        assert over[col].tolist() == df[col].tolist(), col
    assert np.allclose(over["return"], df["return"], rtol=1e-3)
    loaded = mmbench.load_results(tmp_path / "results")
    assert len(loaded) == 4 and loaded.groupby("level")["return"].mean().size == 2
    text = mmbench.report(tmp_path / "results", out=tmp_path / "report.md")
    assert text.startswith("# mmbench report") and "Failure" in text
    assert (tmp_path / "report.md").read_text() == text
    assert mmbench.report(loaded, "latex").startswith("\\section*{mmbench report}")
    with pytest.raises(ValueError, match="format 'pdf'; valid choices"):
        mmbench.report(loaded, "pdf")


def test_overrides_as_set_items_and_bad_values():
    cfg = mmbench.run_config("pendulum-av", "concat", overrides=["task.params.image_size=32"])
    assert cfg.task.params["image_size"] == 32
    with pytest.raises(ValueError, match="unknown config key 'train.stepz'"):
        mmbench.run_config(overrides={"train": {"stepz": 3}})


class CartPoleSeen(gym.ObservationWrapper):
    """CartPole (Gymnasium's, not mmbench's) seen by a tiny camera and its state sensor:
    the cart a bright column of a 3x16x16 image at its position."""

    def __init__(self):
        super().__init__(gym.make("CartPole-v1"))
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (3, 16, 16), np.uint8),
            "state": self.env.observation_space})

    def observation(self, obs):
        img = np.zeros((3, 16, 16), np.uint8)
        col = int(np.clip((obs[0] + 2.4) / 4.8 * 15, 0, 15))
        img[:, :, col] = 255
        return {"image": img, "state": obs.astype(np.float32)}


def _frames(env, seed, steps=12):
    obs, _ = env.reset(seed=seed)
    out, hits = [obs], []
    env.action_space.seed(seed)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        out.append(obs)
        hits.append(tuple(info["corrupted"]))
        if term or trunc:
            break
    return out, hits


@pytest.mark.parametrize("family", ["gaussian", "failure", "patches", "salt_pepper"])
def test_corruption_wrapper_on_an_env_mmbench_does_not_ship(family):
    env = mmbench.CorruptionWrapper(CartPoleSeen(), family=family, level=0.7, seed=3)
    assert env.kinds == {"image": "rgb", "state": "vector"}  # read from the spaces
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    a, hits = _frames(env, 1)
    b, _ = _frames(mmbench.CorruptionWrapper(CartPoleSeen(), family=family, level=0.7,
                                             seed=3), 1)
    assert any(hits) and len(a) == len(b)
    for x, y in zip(a, b, strict=True):  # paired: the same stream for another env
        assert all(np.array_equal(x[k], y[k]) for k in x)
    c, other = _frames(mmbench.CorruptionWrapper(CartPoleSeen(), family=family, level=0.7,
                                                 seed=4), 1)
    assert other != hits or any(not np.array_equal(x[k], y[k])
                                for x, y in zip(a, c, strict=False) for k in x)


def test_corruption_wrapper_targets_declares_and_refuses():
    env = mmbench.CorruptionWrapper(CartPoleSeen(), family="failure", level=1.0,
                                    modality="image", seed=0)
    _, hits = _frames(env, 0, 4)
    assert set(hits) == {("image",)}
    env = mmbench.CorruptionWrapper(CartPoleSeen(), family="gaussian", level=1.0,
                                    kinds={"image": "depth", "state": "vector"},
                                    params={"sigma": 0.0, "sigma_vector": 0.0}, seed=0)
    assert env.kinds["image"] == "depth" and env.params["sigma"] == 0.0
    with pytest.raises(ValueError, match="unknown parameter"):
        mmbench.CorruptionWrapper(CartPoleSeen(), family="gaussian", params={"sigmaa": 1})
    odd = gym.make("CartPole-v1")
    odd.observation_space = spaces.Dict({"x": spaces.Discrete(3)})
    with pytest.raises(ValueError, match="modality kind of x unknown"):
        mmbench.CorruptionWrapper(odd)
    with pytest.raises(ValueError, match="needs a Dict observation space"):
        mmbench.CorruptionWrapper(gym.make("CartPole-v1"))


def test_an_mmbench_task_through_the_public_wrapper():
    env = mmbench.CorruptionWrapper(gym.make("mmbench/pendulum-av", image_size=24),
                                    family="failure", level=1.0, seed=0)
    assert env.kinds == {"image": "rgb", "sound": "vector"}
    _, hits = _frames(env, 0, 3)
    assert all(len(h) == 1 for h in hits)


def _small_results(folder):
    """Two models x two seeds x two families x two levels x two episodes, returns known:
    concat's mean at level 0.5 under gaussian is -124.0."""
    import pandas as pd

    from mmbench import store
    from tests.helpers import result_row
    for model, offset in (("metricmm", 0.0), ("concat", -20.0)):
        for seed in (0, 1):
            for fam in ("gaussian", "failure"):
                rows = [result_row(model=model, seed=seed, corruption=fam, level=level,
                                   episode=ep, run_id=f"pendulum-av__{model}__seed{seed}",
                                   **{"return": -100.0 + offset - 7.0 * level - ep})
                        for level in (0.0, 0.5) for ep in (0, 1)]
                name = store.cell_name(rows[0]["run_id"], fam, 1, 1, "best", 0)
                store.write_cell(folder, name, pd.DataFrame(rows))  # older columns filled


def _query_examples() -> list[str]:
    from pathlib import Path
    page = Path(__file__).resolve().parents[1] / "docs" / "reference" / "results.md"
    section = page.read_text().split("## Querying", 1)[1]
    import re
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_the_results_page_query_examples_run(tmp_path, monkeypatch, capsys):
    """Each query of docs/reference/results.md, as written, on a small results folder:
    pandas always; polars and DuckDB where installed (they are not mmbench's
    dependencies), else the block must at least compile."""
    import importlib.util
    _small_results(tmp_path / "results" / "quickstart")
    monkeypatch.chdir(tmp_path)
    blocks = _query_examples()
    libs = [next(line.split()[1] for line in b.splitlines() if line.startswith("import "))
            for b in blocks]
    assert libs == ["mmbench", "polars", "duckdb"]
    ran = []
    for lib, block in zip(libs, blocks, strict=True):
        code = compile(block, f"results.md ({lib})", "exec")
        if importlib.util.find_spec(lib) is None:
            continue
        exec(code, {})
        out = capsys.readouterr().out
        assert "concat" in out and "metricmm" in out and "-124.0" in out, (lib, out)
        ran.append(lib)
    assert "mmbench" in ran
