"""Measure the per-step costs that ``mmbench run SUITE --dry-run`` multiplies out.

    python bench/cost.py suites/mujoco.toml suites/quickstart.toml ... \
        [--device cpu|cuda] [--machine cpu|cuda] [--label "..."] [--threads 1]

For each distinct (task, image size, quality), (model, task family, image size, batch,
critic input) and (model, task family, image size) of the suites' runs, times one env
step, one SAC update and one batched acting pass (``mmbench.suite.cost.measure_env`` and
``measure_agent``) and
merges them into ``mmbench/suite/costs.json`` under ``--machine``. Workers run one torch
thread each, so the CPU figures are measured on one thread (``--threads``).

A configuration that fails (no OpenGL for a rendered task, a CUDA error) is one line naming
it, and the others are still measured: one task's failure must not lose the device's
other costs. Exit 1 if any failed. The machine's entry records the date, the device, the
driver and the torch version the costs were measured with.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

import torch

from mmbench.resolve import override
from mmbench.suite import load_suite
from mmbench.suite.cost import (
    COSTS,
    act_key,
    env_key,
    load_costs,
    measure_agent,
    measure_env,
    update_key,
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("suites", nargs="+", type=Path)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--machine", default=None, help="key in costs.json (default: device)")
    ap.add_argument("--label", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--updates", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    machine = a.machine or a.device
    label = a.label or (torch.cuda.get_device_name() if a.device == "cuda" else
                        f"{platform.processor() or platform.machine()} CPU, "
                        f"{a.threads} torch thread(s)")
    costs = load_costs()
    m = costs["machines"].setdefault(machine, {"label": label})
    m["label"] = label
    m["torch"] = torch.__version__
    m["date"] = datetime.date.today().isoformat()
    m["device"] = (torch.cuda.get_device_name() if a.device == "cuda" else
                   f"{platform.processor() or platform.machine()} CPU")
    m["driver"] = _driver(a.device)
    for table in ("env", "update", "act"):
        m.setdefault(table, {})
    load0 = os.getloadavg()[0]
    seen: set[str] = set()
    failed: list[str] = []
    for path in a.suites:
        for cfg in load_suite(path).runs:
            cfg = override(cfg, {"train": {"device": a.device}})
            ek, uk, ak = env_key(cfg), update_key(cfg), act_key(cfg)
            try:
                if ek not in seen:
                    seen.add(ek)
                    m["env"][ek] = round(measure_env(cfg), 6)
                    print(f"env    {ek:<44} {m['env'][ek] * 1e3:9.2f} ms", flush=True)
                if uk not in seen or ak not in seen:
                    seen |= {uk, ak}
                    r = measure_agent(cfg, a.device, updates=a.updates)
                    m["update"][uk], m["act"][ak] = round(r["update"], 6), round(r["act"], 6)
                    print(f"update {uk:<44} {r['update'] * 1e3:9.1f} ms   act(x10) "
                          f"{r['act'] * 1e3:7.2f} ms", flush=True)
            except Exception as e:  # one configuration's failure is its line, not the run's
                why = (str(e).strip().splitlines() or [""])[0][:200]
                failed.append(f"{ek} / {uk}")
                print(f"FAILED {ek} / {uk}: {type(e).__name__}: {why}", flush=True)
                continue
            COSTS.write_text(json.dumps(costs, indent=1, sort_keys=True) + "\n")
    m["load_average"] = round((load0 + os.getloadavg()[0]) / 2, 1)  # other jobs slow it
    m["cores"] = os.cpu_count()
    COSTS.write_text(json.dumps(costs, indent=1, sort_keys=True) + "\n")
    print(f"wrote {COSTS} [{machine}: {label}; load average {m['load_average']}]")
    if failed:
        print(f"{len(failed)} configuration(s) failed: {'; '.join(failed)}")
        sys.exit(1)


def _driver(device: str) -> str | None:
    """The NVIDIA driver's version (nvidia-smi), None on a CPU or where it cannot be read."""
    if device != "cuda":
        return None
    import subprocess
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=driver_version",
                            "--format=csv,noheader"], capture_output=True, text=True,
                           timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip().splitlines()[0] if r.returncode == 0 and r.stdout.strip() else None


if __name__ == "__main__":
    main()
