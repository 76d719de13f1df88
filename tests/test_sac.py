import pandas as pd

import tests.helpers  # noqa: F401  (registers test/match-target)
from mmbench.resolve import resolve
from mmbench.train import train


def _cfg(critic_input, steps=500):
    # 500 steps (300 updates): on an AVX2 CPU both critics score -0.04 to 0 an episode from
    # step 400 on (seeds 0-4; as at 800 and 1500 steps, the earlier lengths), well inside
    # -1.0; at step 300 the latent critic is still near -1, at init -2.1
    return resolve({
        "task": {"name": "test/match-target", "frame_stack": 1},
        "model": {"name": "concat", "latent_dim": 16},
        "sac": {"batch_size": 64, "critic_input": critic_input, "hidden": 64, "layers": 2},
        "train": {"steps": steps, "learning_starts": 200, "eval_every": 250,
                  "eval_episodes": 5, "device": "cpu"},
    })


def test_sac_learns_easy_task_with_latent_critic(tmp_path):
    run = train(_cfg("latent"), tmp_path, progress=False)
    log = pd.read_csv(run / "log.csv")
    # random actions score about -0.55 per step (-5.5 per episode); solved is ~0
    assert log["eval_return"].dropna().iloc[-1] > -1.0
    assert (run / "checkpoint_best.pt").exists() and (run / "checkpoint_final.pt").exists()


def test_sac_learns_easy_task_with_state_critic(tmp_path):
    run = train(_cfg("state"), tmp_path, progress=False)
    log = pd.read_csv(run / "log.csv")
    assert log["eval_return"].dropna().iloc[-1] > -1.0
