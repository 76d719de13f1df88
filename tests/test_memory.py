"""``train.keep_memory``: freed blocks stay in the process (no page faults on reuse), and the
setting changes neither results nor the config hash."""

from __future__ import annotations

import subprocess
import sys

from mmbench.config import config_hash
from mmbench.resolve import resolve

#: the page faults of 10 forward + backward passes of the paper's CNN (batch 64, 32x32),
#: after 3 that warm up (a training update's pattern of allocations)
PROBE = """
import resource, sys, torch
if sys.argv[1] == "keep":
    from mmbench.memory import keep_freed_memory
    assert keep_freed_memory()
torch.set_num_threads(1)
from mmbench.models.encoders import CNNEncoder
enc = CNNEncoder((3, 3, 32, 32), channels_last=True)
x = torch.randint(0, 255, (64, 3, 3, 32, 32), dtype=torch.uint8)
for i in range(13):
    if i == 3:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    enc(x).square().mean().backward()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], check=True,
                         capture_output=True, text=True)
    return int(out.stdout.split()[-1])


def test_freed_memory_is_reused_without_page_faults():
    # without it glibc hands the large blocks back and faults them in again (observed
    # 14,500-16,100 faults on the project's VM); with it 0 or 1, once 451
    default, keep = _faults("default"), _faults("keep")
    assert default > 2000
    assert keep < default / 10, (keep, default)


def test_keep_memory_is_not_part_of_the_config_hash():
    assert config_hash(resolve({"train": {"keep_memory": False}})) == config_hash(resolve({}))
