"""The test suite itself: it never skips the project's own code.

An ``importorskip`` of an mmbench module turns a broken import into a silent skip, and a
skip guarded by a condition that is always false hides nothing but still reads as
coverage. Skips are allowed only where listed here, with the reason they can fire.
"""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).parent

#: file -> why its skips can fire
ALLOWED_SKIPS: dict[str, str] = {
    "test_contracts.py": "a family that applies to none of a task's modalities fires for "
                         "test/match-target (vectors only); texture without masks is a guard "
                         "for plugin tasks",
    "test_device_check.py": "the rehearsal's carry is downloaded from PyPI and Debian "
                            "(unreachable offline); the rendering steps need a working EGL",
    "test_mujoco.py": "the rasterizer-thread check counts threads in Linux's /proc and needs "
                      "Mesa's llvmpipe (a GPU driver renders without its threads)",
    "test_pinned.py": "no pinned digests recorded for this machine's float numerics (a CPU "
                      "kind new to the project: another instruction set rounds otherwise)",
    "test_report.py": "no TeX engine, or one without a needed package, on the machine",
    "test_report_html.py": "no headless Chromium on the machine and none installable",
    "test_throughput.py": "stable-baselines3 (the `bench` extra) not installed",
    "test_untrusted.py": "no TeX engine to compile the hostile labels' LaTeX, or no tar "
                         "binary to write the sparse bomb",
}


def calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            yield name, node


def test_no_importorskip_of_the_projects_own_modules():
    found = []
    for path in sorted(TESTS.glob("*.py")):
        for name, node in calls(ast.parse(path.read_text())):
            if name == "importorskip" and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and str(arg.value).split(".")[0] == "mmbench":
                    found.append(f"{path.name}:{node.lineno}")
    assert not found, f"importorskip of mmbench modules: {found}"


def test_every_skip_is_one_that_can_fire():
    found = []
    for path in sorted(TESTS.glob("*.py")):
        tree = ast.parse(path.read_text())
        for name, _ in calls(tree):
            if name in ("skip", "skipif", "xfail", "importorskip"):
                found.append(path.name)
        for node in ast.walk(tree):  # decorators written without a call: @pytest.mark.skip
            if isinstance(node, ast.Attribute) and node.attr in ("skip", "skipif", "xfail"):
                found.append(path.name)
    assert set(found) <= set(ALLOWED_SKIPS), sorted(set(found) - set(ALLOWED_SKIPS))
