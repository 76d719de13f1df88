"""The trainer's resume and checkpoint logic with scripted validation returns.

Validation (``run_episodes``) is replaced by a script of returns, so which checkpoint is
the best, when snapshots are written and what the final checkpoint holds can be stated
exactly. The task is the 10-step bandit of ``tests/helpers.py`` with tiny networks: each
run takes well under a second.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

import mmbench.train as T
import tests.helpers  # noqa: F401  (registers test/match-target)
from mmbench.protocol import VALIDATION_SEED_OFFSET
from mmbench.resolve import resolve
from mmbench.sac import SAC


def cfg(seed: int = 3, max_steps: int = 10, **train) -> dict:
    return resolve({"seed": seed,
                    "task": {"name": "test/match-target", "frame_stack": 1,
                             "params": {"max_steps": max_steps}},
                    "model": {"name": "concat", "latent_dim": 8},
                    "sac": {"batch_size": 8, "hidden": 16, "layers": 1},
                    "train": {"steps": 60, "learning_starts": 20, "eval_every": 10,
                              "eval_episodes": 2, "device": "cpu", "buffer_size": 200,
                              "threads": 1, **train}})


class Script:
    """Stands in for ``run_episodes`` in validation: returns r - 1 and r + 1 (mean r)."""

    def __init__(self, returns):
        self.returns = list(returns)
        self.calls = []

    def __call__(self, agent, envs, episodes, eval_seed, *args, **kw):
        r = self.returns[len(self.calls)]
        self.calls.append({"envs": len(envs), "episodes": episodes, "eval_seed": eval_seed,
                           "agent": agent})
        return [{"episode": i, "return": r + (1 if i else -1), "length": 10, "corrupted": {}}
                for i in range(episodes)]


def scripted_run(monkeypatch, tmp_path, returns, **train):
    script = Script(returns)
    monkeypatch.setattr(T, "run_episodes", script)
    run = T.train(cfg(**train), tmp_path, progress=False)
    return run, script


def load(run, name):
    return torch.load(run / f"checkpoint_{name}.pt", weights_only=False)


def test_the_best_checkpoint_is_the_first_best_validation(tmp_path, monkeypatch):
    # validations at steps 10 .. 60; the best (-3) first at step 20, tied at step 40
    run, script = scripted_run(monkeypatch, tmp_path, [-5, -3, -4, -3, -6, -7])
    best, final = load(run, "best"), load(run, "final")
    assert (best["step"], best["clean_return"]) == (20, -3.0)
    assert (final["step"], final["clean_return"]) == (60, -7.0)
    log = pd.read_csv(run / "log.csv")
    assert log["eval_return"].tolist() == [-5.0, -3.0, -4.0, -3.0, -6.0, -7.0]
    assert log["step"].tolist() == [10, 20, 30, 40, 50, 60]
    # validation episodes: the run's own seeds, as many as configured, at most 10 envs
    assert {(c["envs"], c["episodes"], c["eval_seed"]) for c in script.calls} == {
        (2, 2, VALIDATION_SEED_OFFSET + 3)}
    assert all(isinstance(c["agent"], SAC) for c in script.calls)
    # the log: one row per episode, these columns, episodes counted from 0
    assert list(log.columns[:5]) == ["step", "episode", "episode_return", "episode_length",
                                     "eval_return"]
    assert set(log.columns[5:]) == {"critic_loss", "actor_loss", "alpha", "rep_loss"}
    assert log["episode"].tolist() == list(range(6))
    assert log["episode_length"].tolist() == [10] * 6


def test_a_later_better_validation_replaces_the_best(tmp_path, monkeypatch):
    run, _ = scripted_run(monkeypatch, tmp_path, [-5, -3, -1, -2, -6, -0.5])
    assert (load(run, "best")["step"], load(run, "best")["clean_return"]) == (60, -0.5)


def test_without_a_finite_validation_the_best_checkpoint_is_the_final_one(tmp_path,
                                                                          monkeypatch):
    run, _ = scripted_run(monkeypatch, tmp_path, [math.nan] * 6)
    best, final = load(run, "best"), load(run, "final")
    assert best["step"] == final["step"] == 60
    assert "clean_return" not in best and "clean_return" not in final  # unmeasured: absent
    assert all(torch.equal(best["agent"][k], final["agent"][k]) for k in final["agent"])


def test_the_final_return_is_absent_when_no_validation_falls_on_the_last_step(tmp_path,
                                                                               monkeypatch):
    """A 65-step run of 10-step episodes ends mid-episode, after its last validation at
    step 60: the final weights were never validated, so the final checkpoint records no
    return (it once held NaN); the best keeps its own."""
    run, script = scripted_run(monkeypatch, tmp_path, [-1, -2, -3, -4], eval_every=25,
                               steps=65)
    final, best = load(run, "final"), load(run, "best")
    assert final["step"] == 65 and "clean_return" not in final
    assert best["clean_return"] == -1.0 and best["step"] < 65


def test_the_same_run_twice_gives_byte_identical_checkpoints(tmp_path, monkeypatch):
    """Same seed, two folders: every checkpoint file has the same bytes and the sha256 that
    ``config.json`` records is the same (torch named the archive's root after the
    temporary file, so the digests differed though the tensors were equal)."""
    a, _ = scripted_run(monkeypatch, tmp_path / "a", [-5, -3, -4, -3, -6, -7])
    b, _ = scripted_run(monkeypatch, tmp_path / "b", [-5, -3, -4, -3, -6, -7])
    for name in ("checkpoint_best.pt", "checkpoint_final.pt"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    sums = [json.loads((r / "config.json").read_text())["checksums"] for r in (a, b)]
    assert sums[0] == sums[1] and len(sums[0]) == 2


def test_validation_every_n_steps_at_the_first_episode_boundary_after(tmp_path, monkeypatch):
    # episodes of 10 steps, validation every 25: at 30, 50 and the last step (60)
    run, script = scripted_run(monkeypatch, tmp_path, [-1, -2, -3], eval_every=25)
    log = pd.read_csv(run / "log.csv")
    assert log.dropna(subset=["eval_return"])["step"].tolist() == [30, 50, 60]
    assert len(script.calls) == 3


def test_snapshots_are_written_after_validations_only_and_never_at_the_end(tmp_path,
                                                                           monkeypatch):
    steps = []
    real = T.Trainer.snapshot

    def snapshot(self):
        steps.append(self.step)
        return real(self)

    monkeypatch.setattr(T.Trainer, "snapshot", snapshot)
    run, _ = scripted_run(monkeypatch, tmp_path, [-1, -2, -3], eval_every=20)
    assert steps == [20, 40]
    assert not (run / "resume.pt").exists()


def test_the_final_checkpoint_holds_the_last_weights(tmp_path, monkeypatch):
    seen = {}
    real = T.Trainer.finish

    def finish(self):
        seen["agent"] = {k: v.clone() for k, v in self.agent.state_dict().items()}
        seen["closed"] = []
        for e in (*self.envs, *self.val_envs):
            e.close = lambda e=e: seen["closed"].append(e)
        real(self)

    monkeypatch.setattr(T.Trainer, "finish", finish)
    run, _ = scripted_run(monkeypatch, tmp_path, [-1] * 6)
    final = load(run, "final")
    assert set(final) == {"agent", "step", "clean_return"}
    assert all(torch.equal(final["agent"][k], seen["agent"][k]) for k in seen["agent"])
    assert len(seen["closed"]) == 1 + 2  # the training env and both validation envs


def test_losses_in_the_log_are_the_means_since_the_last_episode(tmp_path, monkeypatch):
    logs, marks = [], []
    real_update, real_end = SAC.update, T.Trainer.end_of_episodes

    def update(self, batch):
        out = real_update(self, batch)
        logs.append({k: float(v) for k, v in out.items()})
        return out

    def end_of_episodes(self, validate):
        marks.append(len(logs))
        return real_end(self, validate)

    monkeypatch.setattr(SAC, "update", update)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", end_of_episodes)
    run, _ = scripted_run(monkeypatch, tmp_path, [-1] * 6, learning_starts=15)
    log = pd.read_csv(run / "log.csv")
    assert math.isnan(log["critic_loss"][0])  # no update during the first episode
    lo = 0
    for i, hi in enumerate(marks):
        if hi > lo:
            for key in ("critic_loss", "actor_loss", "alpha", "rep_loss"):
                want = np.mean([d[key] for d in logs[lo:hi]])
                assert log[key][i] == pytest.approx(want, rel=1e-5), (i, key)
        lo = hi
    assert marks[1] == 6  # updates at steps 15 .. 20


def test_restore_names_what_a_snapshot_lacks(tmp_path):
    trainer = T.Trainer(cfg(), tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"resume\.pt: snapshot lacks act_rng, agent, best, "
                                         r"env_rng, episode, optim, replay, replay_rng, rows, "
                                         r"step, torch_rng$"):
        trainer.restore({})
    snap = trainer.snapshot()
    del snap["best"], snap["rows"]
    with pytest.raises(ValueError, match="snapshot lacks best, rows$"):
        trainer.restore(snap)
    for e in (*trainer.envs, *trainer.val_envs):
        e.close()


def test_a_snapshot_restores_every_declared_piece(tmp_path):
    a = T.Trainer(cfg(), tmp_path / "a", progress=False)
    for _ in range(3):
        a.env_rng.random(), a.act_rng.random(), a.replays[0].rng.random()
    torch.rand(3, generator=a.agent.rng)
    a.step, a.episode, a.best, a.rows = 30, 3, -2.5, [{"step": 10}]
    a.begin_episodes()
    for _ in range(12):
        a.collect_step()
    snap = a.snapshot()
    b = T.Trainer(cfg(), tmp_path / "b", progress=False)
    torch.rand(5, generator=b.agent.rng)
    b.restore(snap)
    assert (b.step, b.episode, b.best, b.rows) == (a.step, a.episode, a.best, a.rows)
    assert b.env_rng.bit_generator.state == a.env_rng.bit_generator.state
    assert b.act_rng.bit_generator.state == a.act_rng.bit_generator.state
    assert b.replays[0].rng.bit_generator.state == a.replays[0].rng.bit_generator.state
    assert torch.equal(b.agent.rng.get_state(), snap["torch_rng"])
    assert b.replays[0].t == a.replays[0].t and len(b.replays[0]) == len(a.replays[0])
    sa, sb = a.agent.state_dict(), b.agent.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    for name, opt in b.agent.optimizers().items():
        assert opt.state_dict()["param_groups"] == \
            a.agent.optimizers()[name].state_dict()["param_groups"]
    for t in (a, b):
        for e in (*t.envs, *t.val_envs):
            e.close()


def test_run_status_and_finished_need_both_files(tmp_path):
    c = cfg()
    run = tmp_path / T.run_id(c)
    assert T.run_status(run, c) == "new"
    run.mkdir()
    for name in T.CHECKPOINT_FILES:  # whole (if empty) torch archives: a finished run is verified
        torch.save({}, run / name)
    assert not T.is_finished(run) and T.run_status(run, c) == "new"
    (run / "config.json").write_text(json.dumps({"config_hash": T.config_hash(c)}))
    assert T.is_finished(run) and T.run_status(run, c) == "finished"
    (run / "checkpoint_final.pt").unlink()
    assert not T.is_finished(run) and T.run_status(run, c) == "resume"
    other = cfg(seed=4)
    with pytest.raises(ValueError, match=rf"^run folder {run} holds a run with another config "
                                         rf"\(hash {T.config_hash(c)} != "
                                         rf"{T.config_hash(other)}\); use another --out$"):
        T.run_status(run, other)
    (run / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="another config"):
        T.run_status(run, c)


def test_every_fires_at_the_first_check_at_or_after_each_multiple():
    e = T.Every(50)
    assert [s for s in (10, 49, 50, 51, 99, 100, 180, 260, 299, 300) if e(s)] == [50, 100, 180,
                                                                                 260, 300]
    # resumed at step 100 (its validation done) or 120: the next one is at 150
    assert T.Every(50, 100).next == 150 and T.Every(50, 120).next == 150
    r = T.Every(50, 120)
    assert not r(149) and r(150) and not r(150) and r(200)


def test_an_interrupted_run_resumes_its_validation_schedule(tmp_path, monkeypatch):
    """Crash after the second snapshot (step 40), then resume: validations continue at the
    same steps, the log is the uninterrupted one and the best checkpoint is the same."""
    returns = [-5, -3, -4, -2, -6, -7]
    whole, _ = scripted_run(monkeypatch, tmp_path / "whole", returns, eval_every=20)
    real_end = T.Trainer.end_of_episodes
    state = {"snapshots": 0}

    def end_of_episodes(self, validate):
        row = real_end(self, validate)
        if validate and self.step < self.cfg.train.steps:
            state["snapshots"] += 1
            if state["snapshots"] == 2:
                raise KeyboardInterrupt
        return row

    script = Script(returns)
    monkeypatch.setattr(T, "run_episodes", script)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", end_of_episodes)
    with pytest.raises(KeyboardInterrupt):
        T.train(cfg(eval_every=20), tmp_path / "cut", progress=False)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", real_end)
    script.returns = returns[2:]  # the validations still to come
    script.calls = []
    cut = T.train(cfg(eval_every=20), tmp_path / "cut", progress=False)
    assert len(script.calls) == 1  # only the final validation at step 60
    pd.testing.assert_frame_equal(pd.read_csv(whole / "log.csv"), pd.read_csv(cut / "log.csv"))
    for name in ("best", "final"):
        a, b = load(whole, name), load(cut, name)
        assert (a["step"], a["clean_return"]) == (b["step"], b["clean_return"]), name
        assert all(torch.equal(a["agent"][k], b["agent"][k]) for k in a["agent"]), name


def tensorboard(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = EventAccumulator(str(run / "tb"))
    tb.Reload()
    return tb


# (episode length, run, crash at): one episode after the snapshot at 40, before any snapshot,
# and with one-step episodes right after the snapshot at step 4
TB_CASES = {"after-snapshot": (10, {"eval_every": 20}, 50),
            "before-snapshot": (10, {"eval_every": 20}, 10),
            "one-step-episodes": (1, {"eval_every": 2, "steps": 6, "learning_starts": 2}, 5)}


@pytest.mark.parametrize("case", list(TB_CASES))
def test_tensorboard_after_a_resume_is_the_uninterrupted_log(tmp_path, monkeypatch, case):
    """Crash and rerun: TensorBoard drops what the lost attempt logged after the point the
    rerun continues from, and keeps what the snapshot already held."""
    length, train, crash_at = TB_CASES[case]
    c = cfg(max_steps=length, **train)
    script = Script([-5, -3, -4, -2, -6, -7])
    monkeypatch.setattr(T, "run_episodes", script)
    real_end = T.Trainer.end_of_episodes

    def end_of_episodes(self, validate):
        row = real_end(self, validate)
        if self.step == crash_at:
            raise KeyboardInterrupt
        return row

    monkeypatch.setattr(T.Trainer, "end_of_episodes", end_of_episodes)
    with pytest.raises(KeyboardInterrupt):
        T.train(c, tmp_path, progress=False)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", real_end)
    script.returns = [-5, -3, -6]  # by validation: a rerun continues the script
    run = T.train(c, tmp_path, progress=False)
    log = pd.read_csv(run / "log.csv")
    steps = c.train.steps
    assert log["step"].tolist() == list(range(length, steps + 1, length))
    tb = tensorboard(run)
    assert [e.step for e in tb.Scalars("episode_return")] == log["step"].tolist()
    assert [e.value for e in tb.Scalars("episode_return")] == pytest.approx(
        log["episode_return"].tolist())
    every = c.train.eval_every
    assert [e.step for e in tb.Scalars("eval_return")] == list(range(every, steps + 1, every))
    assert [e.value for e in tb.Scalars("eval_return")] == [-5.0, -3.0, -6.0]
    # a resumed run does not write the hyperparameter text again (a rerun from scratch
    # does: TensorBoard's reader purges scalars on a restart, not text tensors)
    texts = tb.Tensors("hyperparameters/text_summary")
    assert len(texts) == (2 if case == "before-snapshot" else 1)


def test_update_rounds_every_update_every_steps_from_learning_starts(tmp_path, monkeypatch):
    steps = []
    real = SAC.update
    trainer = {}
    real_round = T.Trainer.update_round

    def update_round(self):
        trainer["t"] = self
        real_round(self)

    def update(self, batch):
        steps.append(trainer["t"].step)
        assert batch.action.shape == (8, 1)  # sac.batch_size
        return real(self, batch)

    monkeypatch.setattr(T.Trainer, "update_round", update_round)
    monkeypatch.setattr(SAC, "update", update)
    scripted_run(monkeypatch, tmp_path, [-1] * 6, update_every=3, updates_per_round=2)
    assert steps == [s for s in range(20, 61) if s % 3 == 0 for _ in range(2)]


class Bar:
    """Records what the trainer shows on its progress bar."""

    def __init__(self, log):
        self.log = log

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, description, **kw):
        self.log.append(("add", description, kw))
        return 7

    def update(self, task, **kw):
        assert task == 7
        self.log.append(("update", kw))


class Clock:
    """``time.perf_counter`` advancing a quarter second per reading."""

    def __init__(self):
        self.now = 100.0

    def perf_counter(self):
        self.now += 0.25
        return self.now


def test_the_progress_bar_shows_steps_speed_and_the_last_return(tmp_path, monkeypatch):
    log, made = [], []
    monkeypatch.setattr(T, "time", Clock())

    def progress_bar(*fields, enabled=True, **kw):
        made.append((fields, enabled))
        return Bar(log)

    monkeypatch.setattr(T, "progress_bar", progress_bar)
    real_end = T.Trainer.end_of_episodes

    def end_of_episodes(self, validate):
        row = real_end(self, validate)
        if self.step == 50:
            raise KeyboardInterrupt
        return row

    monkeypatch.setattr(T.Trainer, "end_of_episodes", end_of_episodes)
    with pytest.raises(KeyboardInterrupt):
        scripted_run(monkeypatch, tmp_path, [-1] * 9, eval_every=20)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", real_end)
    run = T.train(cfg(eval_every=20), tmp_path, progress=False)
    rows = pd.read_csv(run / "log.csv")
    assert made == [(("speed", "ret"), False)] * 2
    adds = [e for e in log if e[0] == "add"]
    assert adds[0] == ("add", T.run_id(cfg()), {"total": 60, "completed": 0, "speed": 0.0,
                                                "ret": "nan"})
    # the rerun starts at the snapshot (step 40) and shows the return of its last episode
    assert adds[1] == ("add", T.run_id(cfg()), {"total": 60, "completed": 40, "speed": 0.0,
                                                "ret": f"{rows['episode_return'][3]:.1f}"})
    updates = [e[1] for e in log if e[0] == "update"]
    assert [u["completed"] for u in updates] == [10, 20, 30, 40, 50, 60]
    assert [u["ret"] for u in updates[4:]] == [f"{r:.1f}" for r in rows["episode_return"][4:]]
    # steps since this attempt started over the time since then: a reading at the start
    # and one per episode, 10 steps per episode, a quarter second per reading
    assert [u["speed"] for u in updates] == pytest.approx([40.0] * 6)


def test_a_run_shorter_than_an_episode_still_finishes(tmp_path, monkeypatch):
    """No episode ends and nothing is validated: both checkpoints hold the last weights
    with a NaN return, and no snapshot was ever written."""
    run, script = scripted_run(monkeypatch, tmp_path, [], steps=5)
    assert script.calls == [] and not (run / "resume.pt").exists()
    for name in ("best", "final"):
        ckpt = load(run, name)
        assert ckpt["step"] == 5 and "clean_return" not in ckpt
    assert T.run_status(run, cfg(steps=5)) == "finished"


def test_a_finished_run_is_returned_without_building_a_trainer(tmp_path, monkeypatch):
    run, _ = scripted_run(monkeypatch, tmp_path, [-1] * 6)

    def refuse(*args, **kw):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(T, "Trainer", refuse)
    assert T.train(cfg(), tmp_path) == run


def test_train_shows_its_progress_unless_told_not_to(tmp_path, monkeypatch):
    made = []

    def progress_bar(*fields, enabled=True, **kw):
        made.append(enabled)
        return Bar([])

    monkeypatch.setattr(T, "progress_bar", progress_bar)
    monkeypatch.setattr(T, "run_episodes", Script([-1]))
    T.train(cfg(steps=10), tmp_path)
    assert made == [True]


def test_every_step_by_default_starts_at_zero():
    assert T.Every(1).next == 1 and T.Every(1, 0).next == 1 and T.Every(7).next == 7


def test_a_rerun_event_file_sorts_after_the_crashed_attempts(tmp_path):
    """TensorBoard reads event files in name order; within one second a writer counter of
    10 sorts before 9, so a rerun waits for the next second."""
    import time

    from torch.utils.tensorboard import SummaryWriter

    tb = tmp_path / "tb"
    tb.mkdir()
    old = tb / f"events.out.tfevents.{int(time.time()):010d}.host.1.9"
    old.write_bytes(b"")
    T._after_earlier_event_files(tb)
    w = SummaryWriter(str(tb))
    w.close()
    names = sorted(p.name for p in tb.iterdir())
    assert names[0] == old.name and len(names) == 2
