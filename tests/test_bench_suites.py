"""``bench/suites.py`` (the suites' size and cost table, run by the GPU check) keeps up
with the suite and config objects it reads: it broke once, unnoticed, when the runs became
typed ``Config`` objects."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import suites
    finally:
        sys.path.pop(0)
    return suites


def test_the_suite_table_reads_every_kind_of_suite():
    b = _bench()
    quick = b.facts(ROOT / "suites" / "quickstart.toml")
    assert quick["runs"] == 4 and quick["cells"] == 8 and quick["episodes"] == 560
    assert quick["steps"] == "8,000" and quick["dims"] == "1 task(s) x 2 model(s) x 2 seed(s)"
    adv = b.facts(ROOT / "suites" / "pendulum-adversarial.toml")
    assert adv["cells"] > 0 and adv["episodes"] > 0  # one budget a cell: its episodes count
    assert "paper grid" in b.grid_total([ROOT / "suites" / "quickstart.toml"])
