"""The prepared GPU check cannot rot while no device is lent: the carry it needs fits a
call, and the device call is rehearsed on a CPU under the device's constraints (the carried
wheels installed --no-deps over an image-like environment, no EGL vendor); its rendering
steps dry-run where this machine's OpenGL works."""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
CHECK = ROOT / "scripts" / "device-check.sh"
#: requirements the carry leaves behind, each never imported by the check (the rehearsal
#: runs without them): name -> why
NOT_CARRIED = {
    "imageio-ffmpeg": "`mmbench record` only (imported when a film is written); its wheel "
                      "alone is 64.85 MiB, over the 64 MiB a call carries",
    "mujoco-studio": "MuJoCo's interactive viewer (mujoco.studio), 8.7 MB",
    "mujoco-studio-wasm": "mujoco-studio's browser build",
    "websockets": "mujoco-studio's server",
    "tzdata": "python-dateutil's fallback zone database; the check reads no time zone",
}
#: what a call may carry in all, and the margin device-wheels.sh keeps under it
CALL_MIB, CARRY_MIB = 64, 58
#: the device's step limits (step 0 included) in all: start + transfer + this leaves a try
LIMITS_S = 420
#: a network failure, not a missing wheel: the rehearsal skips (the carry is built online)
OFFLINE = re.compile(r"Network is unreachable|Temporary failure in name resolution|"
                     r"Max retries exceeded|apt-get update failed|No route to host")


def _names(path: Path) -> set[str]:
    text = "\n".join(x for x in path.read_text().splitlines() if not x.startswith("#"))
    return {_norm(re.split(r"[=<>!~ ]", w)[0]) for w in text.split() if w}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requires(dist: str) -> list[str]:
    """The requirements of an installed distribution that apply here (no extras; markers
    evaluated), names only."""
    try:
        reqs = metadata.requires(dist) or []
    except metadata.PackageNotFoundError:
        return []
    out = []
    for r in map(Requirement, reqs):
        if r.marker is None or r.marker.evaluate({"extra": ""}):
            out.append(_norm(r.name))
    return out


def test_carried_wheels_cover_what_the_device_image_lacks():
    """Every requirement of mmbench and the benches' SB3, and theirs in turn (the image's
    packages' too, at this machine's versions), is on the image, carried, or named in
    NOT_CARRIED with its reason."""
    image = _names(ROOT / "scripts" / "device-image.txt")
    wheels = _names(ROOT / "scripts" / "device-wheels.txt")
    assert {"torch", "pandas", "pyarrow", "scipy", "typer"} <= image
    missing, seen, left = set(), set(), set()
    todo = ["mmbench", "stable-baselines3"]
    while todo:
        d = todo.pop()
        for r in _requires(d):
            if r in seen:
                continue
            seen.add(r)
            todo.append(r)
            if r in NOT_CARRIED:
                left.add(r)
            elif r not in image and r not in wheels:
                missing.add(r)
    assert not missing, f"not on the device image and not carried: {sorted(missing)}"
    assert {"gymnasium", "mujoco", "gymnasium-robotics", "stable-baselines3",
            "pydantic"} <= wheels
    assert not set(NOT_CARRIED) & wheels
    assert left == set(NOT_CARRIED), f"named but no longer required: {set(NOT_CARRIED) - left}"


def _static_limits() -> int:
    """The device's step limits as device-check.sh states them (scale 1)."""
    text = CHECK.read_text()
    steps = [int(x) for x in re.findall(r"^\s*(?:if ! )?(?:gl_)?step \d+ (\d+) ", text, re.M)]
    zero = [int(x) for x in re.findall(r"limits \+ \((\d+) \+ (\d+)\) \* scale", text)[0]]
    return sum(steps) + sum(zero)


def test_the_step_limits_leave_the_device_call_a_margin():
    total = _static_limits()
    assert total <= LIMITS_S, f"step limits {total} s > {LIMITS_S} s"
    for doc in (CHECK, ROOT / "README.md"):
        outs = [int(x) for x in re.findall(r"timeout_s[=: ]+(\d+)", doc.read_text())]
        assert outs and all(total < t <= total + 60 for t in outs), (doc, outs, total)


def _carry(dest: Path, python: str | None = None, limit: int | None = None
           ) -> subprocess.CompletedProcess:
    env = dict(os.environ, MMBENCH_CARRY_DIR=str(dest))
    if python:
        env["MMBENCH_CARRY_PYTHON"] = python
    if limit:
        env["MMBENCH_CARRY_LIMIT_MIB"] = str(limit)
    p = subprocess.run(["bash", "scripts/device-wheels.sh"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    if p.returncode and OFFLINE.search(p.stdout + p.stderr):
        pytest.skip(f"the carry is downloaded from PyPI and Debian, unreachable here: "
                    f"{p.stderr.strip()[-300:]}")
    return p


@pytest.fixture(scope="module")
def image_python(tmp_path_factory) -> Path:
    """A venv holding only the device image's packages (scripts/device_image_env.py)."""
    view = tmp_path_factory.mktemp("device-image") / "venv"
    p = subprocess.run([sys.executable, "scripts/device_image_env.py", str(view)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300, check=True)
    return Path(p.stdout.strip())


def _check(tmp_path: Path, python: Path, **env: str) -> tuple[subprocess.CompletedProcess, str]:
    full = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MMBENCH_COSTS")}
    full.update(OUT=str(tmp_path / "out"), MMBENCH_SITE=str(tmp_path / "site"),
                MMBENCH_GL_ROOT=str(tmp_path / "gl"),
                PATH=f"{python.parent}{os.pathsep}{os.environ['PATH']}", **env)
    full.setdefault("MMBENCH_CARRY_DIR", str(tmp_path / "no-carry"))
    p = subprocess.run(["bash", str(CHECK), "cpu", "quick"], cwd=ROOT, env=full,
                       capture_output=True, text=True, timeout=1500)
    return p, (tmp_path / "out" / "device-check.txt").read_text()


def _steps(log: str) -> list[tuple[str, str]]:
    """(the step's line, its rc) of each step that ran."""
    heads = re.findall(r"^## ([1-9]\. (?!skipped).*) \(limit \d+ s\)$", log, flags=re.M)
    rcs = re.findall(r"^## rc (\d+) \(\d+ s\)$", log, flags=re.M)
    assert len(heads) == len(rcs), log[-3000:]
    return list(zip(heads, rcs, strict=True))


def test_the_device_call_rehearsed_on_a_cpu(tmp_path, image_python):
    """The carry built as device-wheels.sh builds it fits; device-check.sh then runs over
    the image's packages alone with the carried wheels on PYTHONPATH (--no-deps), and with
    no EGL vendor (the device without working EGL): one line per skipped rendering step,
    every other step rc 0, exit 0."""
    p = _carry(tmp_path / "device")  # the device's carry: its Python's wheels
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    sizes = dict(re.findall(r"(\w+)=(\d+)", re.search(r"^carry_bytes .*$", p.stdout,
                                                      re.M).group(0)))
    total = int(sizes["total"])
    assert total == sum(int(sizes[k]) for k in ("wheels", "gl", "tree"))
    assert total <= CARRY_MIB * 2**20 < CALL_MIB * 2**20, sizes
    listed = _names(ROOT / "scripts" / "device-wheels.txt")
    assert len(list((tmp_path / "device" / ".whl").glob("*.whl"))) == len(listed)
    assert len(list((tmp_path / "device" / ".gl").glob("*.deb"))) == 7
    carry = tmp_path / "device"
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    if here != "3.12":  # the same list for this Python (mujoco-core is compiled)
        p = _carry(tmp_path / "here", python=here)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
        carry = tmp_path / "here"
    costs = ROOT / "mmbench" / "suite" / "costs.json"
    before = hashlib.sha256(costs.read_bytes()).hexdigest()
    p, log = _check(tmp_path, image_python, MMBENCH_CARRY_DIR=str(carry),
                    __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert re.search(r"^## 0\. \.gl: 7 loader \.debs unpacked", log, re.M), log[:2000]
    assert re.search(rf"^## 0\. {len(listed)} carried wheels installed", log, re.M), log[:2000]
    site = str(tmp_path / "site")
    assert re.search(rf"from mujoco {re.escape(site)}, gymnasium {re.escape(site)}", log)
    assert re.search(r"^OpenGL: no: ", log, re.M)
    skipped = re.findall(r"^## 4\. skipped \(it renders, and OpenGL no: .*\): python3 .*$",
                         log, re.M)
    assert len(skipped) == 2, log  # one line each, the rest still runs
    assert re.search(r"^mujoco/Hopper-v5: skipped \(it renders", log, re.M)
    steps = _steps(log)
    assert [s.split(".")[0] for s, _ in steps] == list("123555566"), steps
    failed = [s for s, rc in steps if rc != "0"]
    assert not failed, f"steps failed: {failed}\n{log[-3000:]}"
    assert '"loop_failed": 0' in log and "pendulum-av: trained in" in log
    assert "pendulum-av: deterministic actions on 32 recorded observations: cpu vs cpu agree" \
        in log
    assert "estimated CPU-hours" in log
    turn = log.index("1     alone")  # bench/seeds.py: each row as it is measured
    assert turn < log.index("vs N alone, one after another")
    assert f"step limits {3 * _static_limits()} s in all" in log  # quick: x3
    m = json.loads((tmp_path / "out" / "costs.json").read_text())["machines"]["cpu-dry-run"]
    assert m["date"] == datetime.date.today().isoformat() and m["torch"] and m["device"]
    assert "driver" in m
    assert hashlib.sha256(costs.read_bytes()).hexdigest() == before  # a copy, never the tree's


def test_a_carry_over_its_limit_is_refused_and_removed(tmp_path):
    p = _carry(tmp_path, limit=30)
    assert p.returncode == 1
    assert "refused: the carry is over 30 MiB" in p.stderr
    assert not (tmp_path / ".whl").exists() and not (tmp_path / ".gl").exists()


def test_step_1_stops_the_check_naming_the_missing_package(tmp_path, image_python):
    """Nothing carried over the image: `import mmbench` fails, and the whole check ends at
    step 1 in one line naming the package (a second device try still fits)."""
    p, log = _check(tmp_path, image_python)
    assert p.returncode == 3, log
    assert re.search(r"^refused: import mmbench failed: no package 'gymnasium'", log, re.M)
    assert log.rstrip().endswith("device check stopped at step 1 (above): nothing later "
                                 "could run")
    secs = int(re.search(r"^## rc 3 \((\d+) s\)$", log, re.M).group(1))
    assert secs <= 30 * 3, secs  # quick: limits x3 (the device: 25 s)
    assert "## 2." not in log


def test_the_rendering_steps_dry_run_where_egl_works(tmp_path):
    """Step 4 (the rehearsal skips it): the updates of rendered tasks at toy shapes, here
    with this machine's own packages and OpenGL (Mesa)."""
    p, log = _check(tmp_path, Path(sys.executable), MMBENCH_CHECK_STEPS="4")
    gl = re.search(r"^OpenGL: (.*)$", log, re.M).group(1)
    if gl.startswith("no: ") and "probe took over" not in gl:
        pytest.skip(f"no working EGL on this machine (Mesa's libegl-mesa0: scripts/setup.sh): "
                    f"{gl}")
    assert p.returncode == 0, log[-3000:]
    steps = _steps(log)
    assert [s.split(".")[0] for s, _ in steps] == list("144"), steps
    assert all(rc == "0" for _, rc in steps), log[-3000:]
    assert "peak memory" in log
    assert re.search(r"scaled_dot_product_attention kernel .*, fp32: ", log)
    assert re.search(r"scaled_dot_product_attention kernel .*, bf16 autocast: ", log)


def test_the_gl_probe_reports_a_missing_egl_instead_of_raising():
    """No EGL vendor: the probe prints why (its context made inside its try), exit 0, so
    the loop and the check go on without rendering."""
    env = dict(os.environ, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent",
               PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "bench/device_loop.py", "gl"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert re.fullmatch(r"no: BackendUnavailable: .+", p.stdout.strip()), p.stdout


def test_cost_measures_the_other_configurations_after_one_fails(tmp_path):
    """A rendered task without EGL fails its configuration in one line; the pendulum's
    after it is still measured and written, with the date, device and torch version."""
    suite = (ROOT / "suites" / "quickstart.toml").read_text()
    suite = re.sub(r"^tasks = .*$", 'tasks = ["mujoco/Hopper-v5", "pendulum-av"]', suite,
                   count=1, flags=re.M)
    suite = re.sub(r"^models = .*$", 'models = ["concat"]', suite, count=1, flags=re.M)
    suite = re.sub(r"^seeds = .*$", "seeds = [0]", suite, count=1, flags=re.M)
    (tmp_path / "two.toml").write_text(suite)
    costs = tmp_path / "costs.json"
    costs.write_text((ROOT / "mmbench" / "suite" / "costs.json").read_text())
    env = dict(os.environ, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent",
               MMBENCH_COSTS=str(costs), PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "bench/cost.py", str(tmp_path / "two.toml"),
                        "--machine", "test", "--updates", "1"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-2000:]
    assert re.search(r"^FAILED \S*Hopper\S* / \S+: BackendUnavailable: ", p.stdout, re.M), \
        p.stdout
    assert re.search(r"^update concat\|pendulum\|", p.stdout, re.M), p.stdout
    m = json.loads(costs.read_text())["machines"]["test"]
    assert any(k.startswith("concat|pendulum|") for k in m["update"])
    assert not any("Hopper" in k for k in m["env"])
    assert m["date"] == datetime.date.today().isoformat() and m["torch"] and m["device"]
