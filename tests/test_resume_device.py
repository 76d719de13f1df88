"""A snapshot written on a GPU continues on a CPU node (issue 43, item 6).

No CUDA device here: the snapshot is written as ``torch.save`` writes one on a GPU (every
storage tagged ``cuda:0``, which ``torch.load`` without ``map_location`` refuses on a
machine without CUDA), and its torch generator state is CUDA's Philox state (seed and
offset, 16 bytes) rather than the CPU's Mersenne Twister (5056 bytes).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import mmbench.train as T
from tests.test_strict_train import cfg


def cuda_generator_state(seed: int, offset: int) -> torch.Tensor:
    """What ``torch.cuda.get_rng_state()`` returns: the Philox seed and offset, uint64 each."""
    return torch.from_numpy(np.array([seed, offset], dtype=np.uint64).view(np.uint8).copy())


def save_as_on_cuda(obj, path, monkeypatch) -> None:
    with monkeypatch.context() as m:
        m.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
        torch.save(obj, path)


def close(*trainers) -> None:
    for t in trainers:
        for e in (*t.envs, *t.val_envs):
            e.close()
        if getattr(t, "writer", None) is not None:
            t.writer.close()


def test_a_cuda_snapshot_resumes_on_a_cpu_node(tmp_path, monkeypatch):
    a = T.Trainer(cfg(), tmp_path, progress=False)
    for _ in range(2):  # two 10-step episodes, then one update round
        a.begin_episodes()
        for _ in range(10):
            a.collect_step()
    a.update_round()
    snap = a.snapshot()
    snap["torch_rng"] = cuda_generator_state(3, 4096)
    a.resume_path.parent.mkdir(parents=True, exist_ok=True)
    save_as_on_cuda(snap, a.resume_path, monkeypatch)
    if not torch.cuda.is_available():  # the file is what a GPU writes: CPU-only torch refuses it
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(a.resume_path, weights_only=False)
    b = T.Trainer(cfg(), tmp_path, progress=False)
    b.start()
    assert (b.step, b.episode) == (a.step, a.episode) and b.step == 20
    sa, sb = a.agent.state_dict(), b.agent.state_dict()
    assert all(sb[k].device.type == "cpu" and torch.equal(sa[k], sb[k]) for k in sa)
    exp = b.agent.optimizers()["critic"].state_dict()["state"]
    assert exp and all(v.device.type == "cpu" for s in exp.values() for v in s.values()
                       if isinstance(v, torch.Tensor))
    torch.rand(3, generator=b.agent.rng)  # the CPU generator draws
    close(a, b)


def test_a_cuda_generator_state_seeds_a_cpu_generator_reproducibly():
    g = torch.Generator()
    with pytest.raises(RuntimeError):  # what restore met before: the sizes differ
        g.set_state(cuda_generator_state(3, 4096))
    state = cuda_generator_state(3, 4096)
    g.set_state(T.generator_state_for(g, state))
    first = torch.rand(4, generator=g)
    h = torch.Generator()
    h.set_state(T.generator_state_for(h, cuda_generator_state(3, 4096)))
    assert torch.equal(torch.rand(4, generator=h), first)  # the same snapshot, the same draws
    h.set_state(T.generator_state_for(h, cuda_generator_state(3, 4097)))
    assert not torch.equal(torch.rand(4, generator=h), first)  # another offset, others


def test_a_generator_state_of_the_same_kind_loads_unchanged():
    g = torch.Generator().manual_seed(11)
    torch.rand(7, generator=g)
    state = g.get_state()
    h = torch.Generator()
    assert torch.equal(T.generator_state_for(h, state), state)
    h.set_state(T.generator_state_for(h, state))
    assert torch.equal(torch.rand(5, generator=h), torch.rand(5, generator=g))
