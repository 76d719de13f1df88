"""A plugin model names itself in the report (issue 42): its ``display_name`` is what the
report's tables print and what ``mmbench list`` shows, with nothing edited in
``mmbench/report/names.py``."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench import plugins
from mmbench.cli import app
from mmbench.models import MODELS
from mmbench.models.concat import ConCat
from mmbench.report import render
from mmbench.report.names import display
from tests.helpers import result_row


@pytest.fixture
def gated():
    saved = dict(MODELS._entries)
    cls = type("GatedNet", (ConCat,), {"display_name": "Gated Attention",
                                        "__doc__": "GatedNet: a test plugin."})
    plugins.register("model", "gated-net", cls, {"package": "gated", "version": "0.3"})
    yield
    MODELS._entries.clear()
    MODELS._entries.update(saved)


def test_the_report_prints_a_plugins_own_display_name(gated):
    assert display("gated-net") == "Gated Attention"
    assert display("concat") == "ConCat" and display("unknown-net") == "unknown-net"
    rows = [result_row(model=m, run_id=f"r-{m}", level=lv, episode=e,
                       plugins=json.dumps({"model": "gated 0.3"} if m == "gated-net" else {}))
            for m in ("gated-net", "metricmm") for lv in (0.0, 0.5) for e in range(2)]
    text = render(pd.DataFrame(rows), "markdown")
    assert "| Gated Attention |" in text and "| gated-net |" not in text


def test_list_shows_the_display_name(gated):
    res = CliRunner().invoke(app, ["list"])
    line = next(x for x in res.output.splitlines() if x.strip().startswith("gated-net"))
    assert "(report: Gated Attention)" in line and "[plugin: gated 0.3]" in line
    data = json.loads(CliRunner().invoke(app, ["list", "--json"]).output)
    assert {m["name"]: m["display"] for m in data["models"]}["gated-net"] == "Gated Attention"
