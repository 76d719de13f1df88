"""The docs a new user reads first (issue 42): the everyday commands include record,
bundle, probe and the adversaries; installing as a package has its page with the lock as
constraints and the CPU torch; code blocks wrap rather than run past the page."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _everyday() -> str:
    text = (ROOT / "docs" / "getting-started.md").read_text()
    section = text[text.index("## Everyday commands"):text.index("## From Python")]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


def test_the_everyday_commands_name_every_command_a_user_needs():
    block = _everyday()
    for needed in ("mmbench record ", "mmbench bundle ", "mmbench probe ", "--adversary ",
                   "--record ", "train --config ", "mmbench run quickstart"):
        assert needed in block, needed


def test_installing_as_a_package_has_its_page_with_the_tested_versions():
    page = (ROOT / "docs" / "install.md").read_text()
    assert "-c constraints.txt" in page and "download.pytorch.org/whl/cpu" in page
    assert "torch==2.13.0+cpu" in page and "torch==2.13.0+cpu" in (
        ROOT / "constraints.txt").read_text()  # the page's torch is the lock's
    assert "install.md" in (ROOT / "mkdocs.yml").read_text()


def test_code_blocks_wrap():
    mk = (ROOT / "mkdocs.yml").read_text()
    css = re.search(r"extra_css:\n\s+- (\S+)", mk).group(1)
    assert "white-space: pre-wrap" in (ROOT / "docs" / css).read_text()
