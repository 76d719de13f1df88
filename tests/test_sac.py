import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch

import tests.helpers  # noqa: F401  (registers test/match-target)
from mmbench.resolve import resolve
from mmbench.sac import ADAM_IMPLS, Adam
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


def _adam_trajectory(cls, impl: str) -> list:
    """Twenty steps of a small net, a state-dict round trip halfway: its parameters after."""
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))
    opt = cls(net.parameters(), lr=1e-2, **ADAM_IMPLS[impl])
    for i in range(20):
        opt.zero_grad()
        net(torch.randn(4, 8)).pow(2).sum().backward()
        opt.step()
        if i == 10:
            state = opt.state_dict()
            opt = cls(net.parameters(), lr=1e-2, **ADAM_IMPLS[impl])
            opt.load_state_dict(state)
    return [p.detach().clone() for p in net.parameters()]


@pytest.mark.parametrize("impl", sorted(ADAM_IMPLS))
def test_unguarded_adam_is_torch_adam_bit_for_bit(impl):
    for ours, theirs in zip(_adam_trajectory(Adam, impl),
                            _adam_trajectory(torch.optim.Adam, impl), strict=True):
        assert torch.equal(ours, theirs)


def test_training_never_imports_torch_dynamo(tmp_path):
    # the point of ``mmbench.sac.Adam``: a training process skips torch._dynamo's 2 s import
    code = (
        "import sys, tests.helpers\n"
        "from mmbench.resolve import resolve\n"
        "from mmbench.train import train\n"
        "cfg = resolve({'task': {'name': 'test/match-target', 'frame_stack': 1},\n"
        "              'model': {'name': 'concat', 'latent_dim': 8},\n"
        "              'sac': {'batch_size': 16, 'hidden': 16, 'layers': 1},\n"
        "              'train': {'steps': 60, 'learning_starts': 20, 'eval_every': 60,\n"
        "                        'eval_episodes': 1, 'device': 'cpu'}})\n"
        f"train(cfg, {str(tmp_path)!r}, progress=False)\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip().splitlines()[-1] == "False"
