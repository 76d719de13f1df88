"""The documentation: the site builds with ``mkdocs build --strict`` (a broken link, a missing
anchor or a page left out of the navigation fails), its generated pages hold what the code
declares, the README fits on a screen and the CHANGELOG has one Unreleased section."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 150
#: the section kinds of Keep a Changelog (https://keepachangelog.com/en/1.1.0/)
KINDS = {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (
        "mkdocs build --strict failed (pip install -e '.[docs]' if mkdocs is missing):\n"
        + proc.stdout[-4000:] + proc.stderr[-4000:])
    return out


def test_the_site_builds_strict_with_every_page(site: Path) -> None:
    for page in ("index", "getting-started", "concepts", "suites", "report", "architecture",
                 "adding/model", "adding/task", "adding/corruption", "fidelity", "benchmarks",
                 "reference/cli", "reference/results"):
        assert (site / f"{page}.html").is_file(), page
    assert not (site / "hooks.py").exists()  # the hook builds pages; it is not one
    assert (site / "fetch_points_select.png").is_file()  # the picture fidelity.md shows


def test_the_cli_reference_is_generated_from_the_typer_app(site: Path) -> None:
    import typer

    from mmbench.cli import app

    html = (site / "reference" / "cli.html").read_text(encoding="utf-8")
    assert "mmbench:cli" not in html  # the marker was replaced
    root = typer.main.get_command(app)
    for name, cmd in root.commands.items():
        assert f"mmbench {name}" in html, name
        for p in cmd.params:
            for opt in getattr(p, "opts", []):
                if opt.startswith("--"):
                    assert opt in html, f"mmbench {name} {opt}"
        for sub in getattr(cmd, "commands", {}):
            assert f"mmbench {name} {sub}" in html


def test_the_results_schema_page_is_the_declared_schema(site: Path) -> None:
    from mmbench.results import COLUMNS

    html = (site / "reference" / "results.html").read_text(encoding="utf-8")
    assert "mmbench:results-schema" not in html
    for col in COLUMNS:
        assert f"<code>{col.name}</code>" in html, col.name


def test_the_readme_fits_on_a_screen_and_its_links_resolve() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), f"README links to missing {target}"
    for command in ("mmbench train", "mmbench evaluate", "mmbench report --format latex"):
        assert command in text, command


def test_the_changelog_has_one_unreleased_section_in_keep_a_changelog_form() -> None:
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    sections = re.findall(r"^## (.+)$", text, flags=re.M)
    unreleased = [s for s in sections if "unreleased" in s.lower()]
    assert unreleased == ["Unreleased"], sections
    assert sections[0] == "Unreleased"
    body = text.split("## Unreleased", 1)[1].split("\n## ", 1)[0]
    kinds = re.findall(r"^### (.+)$", body, flags=re.M)
    assert kinds and set(kinds) <= KINDS, kinds
    assert len(kinds) == len(set(kinds)), f"a kind repeated: {kinds}"
