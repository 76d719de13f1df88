"""Where units run: ``local`` (a process pool on this machine, the default) or ``ray`` (tasks
on an existing Ray cluster). Both run the same ``units.execute`` and return its outcomes in
the order of the specs given; the claim inside ``execute`` is what keeps two runners (or a
retried Ray task) from doing one unit twice.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

from mmbench.config import typed
from mmbench.suite.units import execute

RAY_HINT = "pip install 'mmbench[ray]' (or: pip install -e '.[ray]' in a checkout)"
Outcome = dict[str, Any]
Progress = Callable[[Outcome], None]


def _die_with_parent() -> None:
    """Pool workers die with the runner (SIGKILL included), so no orphan keeps training a
    unit whose claim a rerun would then wait for."""
    import ctypes
    import os
    import signal
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


class LocalBackend:
    """A process pool: ``jobs`` spawned workers, one torch thread each (workers with more
    threads than their share of the cores oversubscribe and slow down); ``jobs = 1`` runs
    in this process."""

    name = "local"

    def __init__(self, jobs: int = 1):
        self.jobs = max(1, int(jobs))

    def describe(self) -> str:
        return f"local backend, {self.jobs} worker(s)"

    def run(self, specs: list[dict[str, Any]], on_done: Progress) -> list[Outcome]:
        out: list[Outcome | None] = [None] * len(specs)
        if self.jobs <= 1:
            for i, spec in enumerate(specs):
                out[i] = execute(spec)
                on_done(out[i])
            return out  # type: ignore[return-value]
        with ProcessPoolExecutor(self.jobs, mp_context=get_context("spawn"),
                                 initializer=_die_with_parent) as pool:
            futs = {pool.submit(execute, spec, 1): i for i, spec in enumerate(specs)}
            for f in as_completed(futs):
                out[futs[f]] = f.result()
                on_done(out[futs[f]])
        return out  # type: ignore[return-value]


def _wants_gpu(spec: dict[str, Any], cluster_gpus: float) -> bool:
    if spec["kind"] == "train_seeds":
        spec = spec["members"][0]
    cfg = spec["cfg"] if spec["kind"] == "train" else spec["run"]["cfg"]
    device = typed(cfg).train.device
    return device == "cuda" or (device == "auto" and cluster_gpus > 0)


class RayBackend:
    """Units as Ray tasks: one CPU each; units whose config asks for CUDA (or ``auto`` on a
    cluster with GPUs) also ask ``gpus_per_run`` / ``gpus_per_cell`` GPUs (fractions let
    several small runs share a device). A task whose worker dies is retried
    (``max_retries``); the retry claims the unit again and training resumes from the run's
    last resume point. Every path is absolute: the cluster must see ``out`` and
    ``results`` at the same paths (a shared filesystem with POSIX locks)."""

    name = "ray"

    def __init__(self, address: str | None = None, gpus_per_run: float = 1.0,
                 gpus_per_cell: float = 0.25, max_retries: int = 3):
        try:
            import ray
        except ImportError:
            raise ValueError(f"--backend ray needs Ray, which is not installed: "
                             f"{RAY_HINT}") from None
        self.ray = ray
        self.address = address
        self.gpus_per_run, self.gpus_per_cell = float(gpus_per_run), float(gpus_per_cell)
        self.max_retries = int(max_retries)

    def _connect(self) -> None:
        if not self.ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address:
                kw["address"] = self.address
            self.ray.init(**kw)

    def describe(self) -> str:
        self._connect()
        res = self.ray.cluster_resources()
        return (f"ray backend ({self.address or 'local instance'}: "
                f"{res.get('CPU', 0):g} CPUs, {res.get('GPU', 0):g} GPUs)")

    def resources(self, spec: dict[str, Any], cluster_gpus: float) -> dict[str, float]:
        """What a unit's task asks of the cluster: one CPU, and GPUs when it trains or
        evaluates on CUDA."""
        g = 0.0
        if _wants_gpu(spec, cluster_gpus):
            # a seed group is one process, its stack on one share of a device
            # a probe cell plays a cell's episodes: a cell's share
            g = self.gpus_per_cell if spec["kind"] in ("eval", "probe") else self.gpus_per_run
        return {"num_cpus": 1, "num_gpus": g}

    def run(self, specs: list[dict[str, Any]], on_done: Progress) -> list[Outcome]:
        self._connect()
        ray = self.ray
        gpus = ray.cluster_resources().get("GPU", 0)
        task = ray.remote(execute)
        refs = [task.options(**self.resources(spec, gpus), max_retries=self.max_retries,
                             retry_exceptions=False).remote(spec, 1) for spec in specs]
        index = {r.hex(): i for i, r in enumerate(refs)}
        out: list[Outcome | None] = [None] * len(specs)
        left = list(refs)
        while left:
            ready, left = ray.wait(left, num_returns=1)
            for r in ready:
                i = index[r.hex()]
                try:
                    out[i] = ray.get(r)
                except Exception as e:  # noqa: BLE001 - retries exhausted: the worker died
                    out[i] = {"name": specs[i].get("run_dir", ""), "outcome": "failed",
                              "error": f"Ray task failed after {self.max_retries} retries: "
                                       f"{type(e).__name__}", "spec": specs[i]}
                on_done(out[i])  # type: ignore[arg-type]
        return out  # type: ignore[return-value]


BACKENDS = ("local", "ray")


def make_backend(name: str, jobs: int = 1, address: str | None = None,
                 gpus_per_run: float = 1.0, gpus_per_cell: float = 0.25):
    if name == "local":
        if address:
            raise ValueError("--address is for --backend ray")
        return LocalBackend(jobs)
    if name == "ray":
        return RayBackend(address, gpus_per_run, gpus_per_cell)
    raise ValueError(f"--backend '{name}'; valid choices: {', '.join(BACKENDS)}")
