"""Keep freed memory in the process instead of handing it back to the OS after every update.

glibc's malloc returns large freed blocks to the kernel (``munmap``, or trimming the heap
top), so the next update's activations and gradients fault their pages in again: on the
project's 2-vCPU VM, ~3,100 page faults and 8-12 ms of system time per SAC update at
32x32, batch 64 (``python bench/update.py --memory``). glibc raises its thresholds by
itself as a process ages, so the cost falls over a long run: a whole quickstart spent 23 s
of system time in 16 CPU-minutes with glibc as it comes, 5.6 s with this. Raising the mmap
and trim thresholds makes malloc reuse the blocks from the first update on. Results are
unchanged (torch's tensors are 64-byte aligned either way); the resident memory stays at
the run's peak, which a training process reaches in its first updates anyway.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

#: ``mallopt`` parameters (glibc's malloc.h)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: blocks below this come from (and go back to) the heap; larger ones are still mapped
MMAP_THRESHOLD = 1 << 30
#: the heap top is given back to the OS only once this much of it is free
TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; False where the C library
    is not glibc (macOS, musl), which is then left as it is."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and \
        bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
