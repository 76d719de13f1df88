"""mmbench's SAC update against a plain Stable-Baselines3 SAC update on the same networks,
as ratios measured side by side in one process (shared machines vary by 2x across runs).

    pip install -e ".[bench]"      # stable-baselines3, bench only (never a dependency)
    python bench/sb3.py [--shapes 32x64,32x256,84x256] [--threads 2] [--device cpu|cuda]
        [--repeats 15] [--sb3-share] [--sb3-channels-last] [--set train.bf16=true ...]
        [--also "train.adam=foreach train.next_no_grad=false" ...]

Both sides: the pendulum seen and heard (``pendulum-av``), the paper's CNN on the image
stack and the 3x256 MLP on the sound stack, concatenated and projected to 64 features
(mmbench's ``concat``), 3x256 actor and twin critics, the critic trained through the
encoder (mmbench: ``sac.critic_input = "latent"``; SB3: its default
``share_features_extractor=False``, where the critic's own extractor learns from the TD
loss and the actor's from the policy loss). One "update" is what each library does per
gradient step, replay sampling and host-to-device copy included: SB3's ``SAC.train(1)``
and mmbench's ``sample`` -> ``batch_to_torch`` -> ``SAC.update``. Rows alternate (SB3,
mmbench, SB3, ...) so drifting machine load hits both sides alike; each ``--also`` adds
an mmbench column with those overrides, timed in the same rotation.

The process keeps freed memory as mmbench's trainer does (``train.keep_memory``, glibc's
malloc thresholds raised; ``--no-keep-memory`` leaves glibc as it is). That is a setting
of the whole process, so SB3's side gets it too: the ratios are then a lower bound of what
mmbench's trainer gains over an SB3 process run as it comes.
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from typing import Any

import numpy as np
import torch
from torch import nn

from mmbench.agent import batch_to_torch, build_agent
from mmbench.config import ConfigError, parse_sets
from mmbench.memory import keep_freed_memory
from mmbench.models.encoders import make_encoder
from mmbench.replay import FrameReplay
from mmbench.resolve import resolve
from mmbench.tasks import contract, make_env

try:
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError as e:  # pragma: no cover - the bench extra is optional
    raise SystemExit("bench/sb3.py needs the bench extra: pip install -e '.[bench]'") from e


class PaperExtractor(BaseFeaturesExtractor):
    """The same modules as mmbench's ConCat: one encoder per modality, concatenated and
    projected to the latent, written as an SB3 user would plug them in."""

    def __init__(self, observation_space, kinds: dict[str, str], latent_dim: int = 64,
                 channels_last: bool = False):
        super().__init__(observation_space, latent_dim)
        self.keys = list(kinds)
        self.encoders = nn.ModuleDict({
            k: make_encoder(kinds[k], observation_space[k].shape, latent_dim,
                            channels_last=channels_last) for k in self.keys})
        self.proj = nn.Linear(len(self.keys) * latent_dim, latent_dim)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.proj(torch.cat([self.encoders[k](obs[k]) for k in self.keys], -1))


def mmbench_config(size: int, batch: int, device: str, sets: list[str]) -> dict[str, Any]:
    base = {"task": {"name": "pendulum-av", "params": {"image_size": size}},
            "model": {"name": "concat"},
            "sac": {"batch_size": batch, "critic_input": "latent"},
            "train": {"device": device}}
    return resolve(base, parse_sets(sets))


def build_pair(size: int, batch: int, device: str, variants: list[list[str]], share: bool,
               sb3_channels_last: bool, n: int = 600):
    """SB3's agent, one mmbench agent per variant (``--set`` lists) and both replays,
    filled with the same ``n`` random transitions."""
    cfg = mmbench_config(size, batch, device, variants[0])
    env = make_env(cfg.task)
    spec = contract(env)
    rb = FrameReplay(n + 10, env.observation_space, env.action_space.shape[0],
                     spec.state_dim, np.random.default_rng(0))
    c = cfg.sac
    sb3 = SB3SAC(
        "MultiInputPolicy", env, buffer_size=n + 10, batch_size=batch, learning_starts=0,
        learning_rate=c.lr_critic, tau=c.tau, gamma=c.gamma,
        ent_coef=f"auto_{c.alpha_init}", device=device, seed=0,
        policy_kwargs={"features_extractor_class": PaperExtractor,
                       "features_extractor_kwargs": {
                           "kinds": spec.modalities, "latent_dim": cfg.model.latent_dim,
                           "channels_last": sb3_channels_last},
                       "net_arch": [c.hidden] * c.layers,
                       "share_features_extractor": share})
    sb3.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    rb.start_episode(obs, info["state"])
    for _ in range(n):
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        nxt, r, term, trunc, info = env.step(a)
        rb.add(a, r, term, nxt, info["state"])
        sb3.replay_buffer.add({k: v[None] for k, v in obs.items()},
                              {k: v[None] for k, v in nxt.items()}, a[None],
                              np.array([r]), np.array([term]), [{}])
        obs = nxt
        if term or trunc:
            obs, info = env.reset()
            rb.start_episode(obs, info["state"])
    agents = []
    for sets in variants:
        torch.manual_seed(0)
        agents.append(build_agent(mmbench_config(size, batch, device, sets), env,
                                  torch.device(device)))
    env.close()
    return sb3, agents, rb


def time_pair(sb3, agents, rb, batch: int, repeats: int) -> list[float]:
    """Median seconds per update of SB3 and of each mmbench agent, in rotation, after two
    warm-up rounds."""
    cuda = agents[0].device.type == "cuda"

    def sb3_step() -> None:
        sb3.train(gradient_steps=1, batch_size=batch)

    def mm_step(agent) -> None:
        logs = agent.update(batch_to_torch(rb.sample(batch), agent.device))
        float(logs["critic_loss"])  # SB3 reads its losses back every update too

    steps = [sb3_step] + [partial(mm_step, a) for a in agents]
    times: list[list[float]] = [[] for _ in steps]
    for i in range(repeats + 2):
        for j, step in enumerate(steps):
            if cuda:
                torch.cuda.synchronize()
            t = time.perf_counter()
            step()
            if cuda:
                torch.cuda.synchronize()
            if i >= 2:  # two warm-up rounds (allocator, lazy init, autotuning)
                times[j].append(time.perf_counter() - t)
    return [float(np.median(t)) for t in times]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shapes", default="32x64,32x256,84x256",
                   help="comma-separated IMAGExBATCH, e.g. 32x64,84x256,128x256")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--sb3-share", action="store_true",
                   help="SB3's shared extractor (it then learns from the actor loss only)")
    p.add_argument("--sb3-channels-last", action="store_true",
                   help="give SB3's CNN mmbench's NHWC layout too")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of mmbench's config (e.g. train.bf16=true)")
    p.add_argument("--also", action="append", default=[], metavar="'K=V K=V'",
                   help="another mmbench column: these overrides on top of --set")
    p.add_argument("--no-keep-memory", action="store_true",
                   help="leave glibc's malloc as it is (mmbench's trainer raises its "
                        "thresholds: train.keep_memory)")
    args = p.parse_args()
    kept = not args.no_keep_memory and keep_freed_memory()
    variants = [args.set] + [args.set + a.split() for a in args.also]
    try:  # a bad override: one line, before any agent is built
        for sets in variants:
            mmbench_config(32, 64, args.device, sets)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    torch.set_num_threads(args.threads)
    shapes = [tuple(int(x) for x in s.split("x")) for s in args.shapes.split(",")]
    print(f"SAC update, SB3 {__import__('stable_baselines3').__version__} MultiInputPolicy "
          f"(share_features_extractor={args.sb3_share}, channels_last="
          f"{args.sb3_channels_last}) vs mmbench concat (critic_input=latent"
          f"{', ' + ', '.join(args.set) if args.set else ''}); {args.device}, "
          f"keep_memory={kept} (both sides), "
          f"torch {torch.__version__}, {args.threads} threads, median of {args.repeats}")
    for j, a in enumerate(args.also, 1):
        print(f"  mmbench[{j}]: {a}")
    head = "".join(f"{'mmbench' + (f'[{j}]' if j else '') + ' ms':>16}{'ratio':>8}"
                   for j in range(len(variants)))
    print(f"{'image':>6}{'batch':>7}{'SB3 ms':>10}{head}")
    for size, batch in shapes:
        torch.manual_seed(0)
        sb3, agents, rb = build_pair(size, batch, args.device, variants, args.sb3_share,
                                     args.sb3_channels_last)
        t_sb3, *t_mm = time_pair(sb3, agents, rb, batch, args.repeats)
        cols = "".join(f"{1e3 * t:>16.1f}{t_sb3 / t:>7.2f}x" for t in t_mm)
        print(f"{size:>6}{batch:>7}{1e3 * t_sb3:>10.1f}{cols}", flush=True)
        del sb3, agents, rb


if __name__ == "__main__":
    main()
