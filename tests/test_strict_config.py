"""The defaults are the paper's SAC table (appendix, Table "SAC hyperparameters").

The table is transcribed below as data, row by row, in the paper's words; each row names
where mmbench keeps that setting. Rows about the network structure are checked on a built
agent rather than on the config.
"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mmbench.agent import build_agent
from mmbench.config import DEFAULTS
from mmbench.resolve import resolve
from mmbench.tasks import make_env

# (the paper's row, its value, where mmbench keeps it: a config path or a check on the agent)
PAPER_SAC_TABLE = [
    ("gamma", 0.99, "sac.gamma"),
    ("tau", 0.005, "sac.tau"),
    ("Learning rate actor", 0.0003, "sac.lr_actor"),
    ("Learning rate critic", 0.001, "sac.lr_critic"),
    ("Replay buffer size", 100000, "train.buffer_size"),
    ("Batch size", 256, "sac.batch_size"),
    ("Initial alpha", 0.1, "sac.alpha_init"),
    ("Number of critics", 2, "agent:critics"),
    ("Number of simulations between updates", 1, "train.update_every"),
    ("Number of workers", 2, None),  # the authors' parallel envs: not a setting here (one env)
    ("Target entropy", "- dim of actions", "agent:target_entropy"),
    ("Number of hidden layers critic", 3, "sac.layers"),
    ("Number of neurons per layer critic", 256, "sac.hidden"),
    ("Non-linear activation critic", "ReLU", "agent:critic_activation"),
    ("Number of hidden layers actor", 3, "sac.layers"),
    ("Number of neurons per layer actor", 256, "sac.hidden"),
    ("Non-linear activation actor", "ReLU", "agent:actor_activation"),
]

#: the paper's MetricMM settings (appendix, "Below is the list of hyperparameters"):
#: latent size d_z = 64, all loss weights 1
PAPER_METRICMM = {"model.latent_dim": 64}


def get(path: str):
    node = DEFAULTS
    for part in path.split("."):
        node = node[part]
    return node


def hidden_layers(net: nn.Sequential) -> tuple[int, set[int], set[type]]:
    linears = [m for m in net if isinstance(m, nn.Linear)]
    acts = {type(m) for m in net if not isinstance(m, nn.Linear)}
    return len(linears) - 1, {m.out_features for m in linears[:-1]}, acts


def test_defaults_are_the_papers_sac_table():
    cfg = resolve()
    env = make_env(resolve({"task": {"params": {"image_size": 24}}}).task)
    agent = build_agent(resolve({"task": {"params": {"image_size": 24}},
                                 "train": {"device": "cpu"}}), env, torch.device("cpu"))
    a_dim = env.action_space.shape[0]
    checked = 0
    for row, value, where in PAPER_SAC_TABLE:
        if where is None:
            continue
        checked += 1
        if not where.startswith("agent:"):
            assert get(where) == value, f"{row}: paper {value}, DEFAULTS[{where}] {get(where)}"
            assert type(get(where)) is type(value), row
            continue
        what = where.split(":")[1]
        if what == "critics":
            qs = [m for m in agent.critic.children() if isinstance(m, nn.Sequential)]
            assert len(qs) == value, row
        elif what == "target_entropy":
            assert agent.target_entropy == -float(a_dim), row
        elif what == "critic_activation":
            for q in (agent.critic.q1, agent.critic.q2):
                n, widths, acts = hidden_layers(q)
                assert (n, widths, acts) == (DEFAULTS["sac"]["layers"],
                                             {DEFAULTS["sac"]["hidden"]}, {nn.ReLU}), row
        elif what == "actor_activation":
            n, widths, acts = hidden_layers(agent.actor.net)
            assert (n, widths, acts) == (DEFAULTS["sac"]["layers"], {DEFAULTS["sac"]["hidden"]},
                                         {nn.ReLU}), row
    assert checked == len(PAPER_SAC_TABLE) - 1
    # the agent was built with those values
    assert DEFAULTS["sac"]["alpha_init"] == 0.1
    assert float(agent.alpha.detach()) == pytest.approx(0.1, rel=1e-6)
    assert agent.opt_actor.param_groups[0]["lr"] == 0.0003
    assert agent.opt_critic.param_groups[0]["lr"] == 0.001
    # one update round per environment step, one update per round
    assert cfg.train.updates_per_round == 1
    for path, value in PAPER_METRICMM.items():
        assert get(path) == value
    env.close()



def test_each_key_is_declared_once_and_the_schema_imports_no_registry():
    """The Adam kernels are the schema's choices; hash rules live on the fields; the
    schema module is the floor (no mmbench import but the protocol's constants)."""
    import ast
    import dataclasses
    from pathlib import Path

    import mmbench.config as C
    from mmbench.sac import ADAM_IMPLS

    adam = {f.name: f for f in dataclasses.fields(C.TrainConfig)}["adam"]
    assert set(adam.metadata["choices"]) == set(ADAM_IMPLS)
    assert set(C.HASH_RULES) == {"train.envs", "train.adam", "train.next_no_grad",
                                 "train.compile", "train.threads", "train.keep_memory",
                                 "train.corruption"}
    tree = ast.parse(Path(C.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert {m for m in imported if m and m.startswith("mmbench")} == {"mmbench.protocol"}


def test_a_config_is_frozen_all_the_way_down_and_pickles_as_its_dict():
    import pickle

    from mmbench.config import config_hash

    cfg = resolve({"task": {"params": {"image_size": 24}}, "model": {"metricmm": {"w_T": 2.0}}})
    with pytest.raises(TypeError):
        cfg.task.params["image_size"] = 32  # a read-only mapping
    raw = cfg.raw
    raw["seed"] = 7  # a copy: the config is unchanged
    assert cfg.seed == 0 and cfg.raw["seed"] == 0
    back = pickle.loads(pickle.dumps(cfg))  # Ray and process pools carry it so
    assert back == cfg and back.raw == cfg.raw and config_hash(back) == config_hash(cfg)
    assert cfg.model_options == {"w_T": 2.0}
    assert cfg.with_seed(3).seed == 3 and config_hash(cfg.with_seed(0)) == config_hash(cfg)
