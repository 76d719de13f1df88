"""One observation's walk from env to action (issue 21): the mmbench files the calls of one
evaluation step pass through (sys.settrace), on the pendulum under gaussian noise.
    python scripts/observation_walk.py
"""
import sys, pathlib, numpy as np, torch
from mmbench.resolve import resolve
from mmbench.tasks import make_env
from mmbench.corruptions.schedule import CorruptionWrapper
from mmbench.corruptions import params_for
from mmbench.agent import build_agent, obs_to_torch
cfg = resolve({"task": {"params": {"image_size": 24}}, "train": {"device": "cpu"}})
env = CorruptionWrapper(make_env(cfg.task, False), "gaussian", 1.0, 1, 1, params_for("pendulum", "gaussian", {}), seed=0)
agent = build_agent(cfg, env, torch.device("cpu"), train=False)
obs, _ = env.reset(seed=0, options={"episode": 0})
state = agent.model.initial_state()
root = str(pathlib.Path("mmbench").resolve())
seq, calls = [], 0
def tracer(frame, event, arg):
    global calls
    if event == "call":
        f = frame.f_code.co_filename
        if f.startswith(root):
            calls += 1
            rel = f[len(root) - len("mmbench"):]
            if not seq or seq[-1] != rel:
                seq.append(rel)
    return None
prev = None
def one_step():
    global obs, state, prev
    o, r, term, trunc, info = env.step(np.zeros(1, np.float32))
    b = {k: v[None] for k, v in o.items()}
    with torch.no_grad():
        feats, state = agent.model.act(obs_to_torch(b, agent.device), prev, state, evaluate=True)
        a = agent.actor.deterministic(feats)
    prev = a
    return a
one_step()
sys.setprofile(None); sys.settrace(tracer); one_step(); sys.settrace(None)
files = list(dict.fromkeys(seq))
re_entered = sum(1 for i, f in enumerate(seq) if f in seq[:i])
print(f"files {len(files)}, moves {len(seq) - 1}, moves back to a file already left {re_entered}, calls {calls}")
print(" -> ".join(seq))
