"""One observation's walk from env to action (issue 21): the mmbench files the calls of one
evaluation step pass through (sys.settrace), on the pendulum under gaussian noise at level 1.
    python scripts/observation_walk.py

The step is the body of ``agent._run_batch``'s loop, played here: step the env, move the
observation to torch (``obs_to_torch``), ``model.step`` under no_grad, ``actor.deterministic``.
``agent.py`` is that loop's file (the driver), so it is not counted as a file of the walk.

Two counts:
- the call tree (the reader's walk): a *move* is a call whose nearest mmbench caller (the
  driver included) is in another file; a move *re-enters* when its file was entered before.
  Returning to a caller is not a move: the reader is already reading that function.
- the flat sequence (the count of earlier notes): the file of every call event in order;
  consecutive repeats merged; any file seen before counts as a move back, returns included.
"""
import sys, pathlib, numpy as np, torch
from mmbench.resolve import resolve
from mmbench.tasks import make_env
from mmbench.corruptions import params_for
from mmbench.agent import build_agent, obs_to_torch
try:
    from mmbench.wrappers import CorruptionWrapper
except ImportError:  # the layout before the wrappers were joined
    from mmbench.corruptions.schedule import CorruptionWrapper

cfg = resolve({"task": {"params": {"image_size": 24}}, "train": {"device": "cpu"}})
env = CorruptionWrapper(make_env(cfg.task, False), "gaussian", 1.0, 1, 1,
                        params_for("pendulum", "gaussian", {}), seed=0)
agent = build_agent(cfg, env, torch.device("cpu"), train=False)
obs, _ = env.reset(seed=0, options={"episode": 0})
state = agent.model.initial_state()
root = str(pathlib.Path("mmbench").resolve())
here = str(pathlib.Path(__file__).resolve())
DRIVER = "mmbench/agent.py"
flat, tree, entered, calls = [], [], [], 0


def rel(path):
    if path == here:
        return DRIVER
    return path[len(root) - len("mmbench"):] if path.startswith(root) else None


def tracer(frame, event, arg):
    global calls
    if event != "call":
        return None
    callee = rel(frame.f_code.co_filename)
    if callee is None:
        return None
    calls += callee != DRIVER
    if not flat or flat[-1] != callee:
        flat.append(callee)
    up = frame.f_back
    while up is not None and rel(up.f_code.co_filename) is None:
        up = up.f_back  # through torch's Module.__call__, gymnasium's Wrapper, ...
    caller = rel(up.f_code.co_filename) if up is not None else DRIVER
    if caller != callee:
        tree.append((caller, callee, callee in entered))
        entered.append(callee)
    return None


prev = None


def one_step():
    global obs, state, prev
    o, r, term, trunc, info = env.step(np.zeros(1, np.float32))
    b = {k: v[None] for k, v in o.items()}
    with torch.no_grad():
        feats, state = agent.model.step(obs_to_torch(b, agent.device), prev, state,
                                        evaluate=True)
        a = agent.actor.deterministic(feats)
    prev = a
    return a


one_step()
sys.setprofile(None); sys.settrace(tracer); one_step(); sys.settrace(None)
files = [f for f in dict.fromkeys(c for _, c, _ in tree) if f != DRIVER]
print(f"call tree: files {len(files)} (driver {DRIVER} not counted), moves {len(tree)}, "
      f"re-entered {sum(r for *_, r in tree)}, calls {calls}")
for caller, callee, again in tree:
    print(f"  {caller} -> {callee}{'  (re-entered)' if again else ''}")
seq = [f for f in flat if f != DRIVER]
back = sum(1 for i, f in enumerate(seq) if f in seq[:i])
print(f"flat sequence: files {len(dict.fromkeys(seq))}, moves {len(seq) - 1}, "
      f"moves back to a file already left {back}")
print("  " + " -> ".join(seq))
