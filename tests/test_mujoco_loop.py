"""The MuJoCo loop end to end: training skips the segmentation render, texture gets it."""

from mmbench.evaluate import Cell, Evaluator
from mmbench.resolve import resolve
from mmbench.tasks import make_env
from mmbench.train import train


def test_train_then_texture_evaluation_on_mujoco(tmp_path):
    cfg = resolve({"task": {"name": "mujoco/InvertedPendulum-v5",
                            "params": {"image_size": 24, "quality": "fast", "max_steps": 20}},
                   "model": {"name": "concat"}, "sac": {"batch_size": 8},
                   "train": {"steps": 60, "learning_starts": 30, "eval_every": 60,
                             "eval_episodes": 1, "device": "cpu"}})
    env = make_env(cfg.task, background=False)
    _, info = env.reset(seed=0)
    assert "background" not in info and env.unwrapped.segmentation is False
    _, info = make_env(cfg.task).reset(seed=0)
    assert info["background"]["rgb"].shape == (3, 24, 24)
    run = train(cfg, tmp_path / "runs", progress=False)
    df = Evaluator(run, "final", results=tmp_path / "res").evaluate(
        Cell("texture", 1, (0.0, 1.0), episodes=2))
    assert len(df) == 4
    assert (df.loc[df.level == 1.0, "corrupted_rate"] == 1).all()
    assert "quality" in df["task_params"].iloc[0]
