"""The HTML report opened in a real headless Chromium (Debian's), driven over the DevTools
protocol on a pipe (``--remote-debugging-pipe``: no port, no extra package): the page must
load without console errors, exceptions or failed loads, and every image must decode to a
non-zero size and be laid out with a non-zero size."""

from __future__ import annotations

import fcntl
import json
import os
import select
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench.cli import app
from tests.test_report import golden_df, rows, write

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe", "--window-size=1280,900"]


@pytest.fixture(scope="session")
def chromium() -> str:
    """Debian's Chromium, installed by scripts/ensure_chromium.sh when missing."""
    p = subprocess.run([str(ROOT / "scripts" / "ensure_chromium.sh")], capture_output=True,
                       text=True, timeout=900)
    if p.returncode != 0:
        pytest.skip(f"headless Chromium unavailable and not installable here: "
                    f"{p.stderr.strip().splitlines()[-1] if p.stderr.strip() else 'unknown'}")
    return p.stdout.strip().splitlines()[-1]


class DevTools:
    """A minimal Chrome DevTools Protocol client on the pipe (fd 3 in, fd 4 out)."""

    def __init__(self, chromium: str, profile: Path):
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def remap() -> None:  # in the child: our pipe ends become its fds 3 and 4
            a = fcntl.fcntl(to_chrome_r, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(from_chrome_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen([chromium, *FLAGS, f"--user-data-dir={profile}"],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, preexec_fn=remap,
                                     close_fds=False)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def _read(self, timeout: float) -> dict:
        end = time.monotonic() + timeout
        while b"\0" not in self._buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError("Chromium did not answer in time")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise EOFError("Chromium closed the DevTools pipe")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 60) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            m = self._read(timeout)
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def wait_event(self, method: str, session: str, timeout: float = 60) -> dict:
        for m in self.events:
            if m.get("method") == method and m.get("sessionId") == session:
                return m
        while True:
            m = self._read(timeout)
            self.events.append(m)
            if m.get("method") == method and m.get("sessionId") == session:
                return m

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (TimeoutError, EOFError, RuntimeError, OSError):
            pass
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)


PROBE = """
Promise.all(Array.from(document.images).map(i => i.decode().then(() => null,
                                                                  e => i.alt + ': ' + e)))
  .then(errs => JSON.stringify({
    decode_errors: errs.filter(e => e),
    images: Array.from(document.images).map(i => {
      const r = i.getBoundingClientRect();
      return {alt: i.alt, w: i.naturalWidth, h: i.naturalHeight, rw: r.width, rh: r.height};
    }),
    tables: document.querySelectorAll('table').length,
    external: Array.from(document.querySelectorAll('[src],[href]'))
      .map(e => e.getAttribute('src') || e.getAttribute('href'))
      .filter(u => !u.startsWith('data:') && !u.startsWith('#')),
    title: document.title,
  }))
"""


def open_page(chromium: str, page: Path, profile: Path) -> tuple[dict, list[str]]:
    dt = DevTools(chromium, profile)
    try:
        target = dt.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        sess = dt.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            dt.call(f"{domain}.enable", session=sess)
        nav = dt.call("Page.navigate", {"url": page.resolve().as_uri()}, session=sess)
        assert "errorText" not in nav, nav
        dt.wait_event("Page.loadEventFired", sess)
        res = dt.call("Runtime.evaluate", {"expression": PROBE, "returnByValue": True,
                                           "awaitPromise": True}, session=sess)
        assert "exceptionDetails" not in res, res
        info = json.loads(res["result"]["value"])
        errors = []
        for m in dt.events:
            p = m.get("params", {})
            if m.get("method") == "Runtime.exceptionThrown":
                errors.append(f"exception: {p['exceptionDetails'].get('text')}")
            elif m.get("method") == "Runtime.consoleAPICalled" and p.get("type") in (
                    "error", "assert"):
                errors.append(f"console.{p['type']}: {p.get('args')}")
            elif m.get("method") == "Log.entryAdded" and p["entry"]["level"] == "error":
                errors.append(f"log: {p['entry'].get('text')} {p['entry'].get('url', '')}")
        return info, errors
    finally:
        dt.close()


def rich_results(folder: Path, runs: Path) -> None:
    """The Fetch table at two persistences, a pendulum loss ablation, and run folders."""
    df = golden_df()
    frames = [df, df.assign(persist=3), df.assign(persist=10)]
    for m, slope in (("metricmm", 10.0), ("metricmm-noinv", 400.0),
                     ("metricmm-nometric", 250.0)):
        for s in (0, 1):
            frames.append(rows("pendulum-av", m, s, "gaussian", [0.0, 0.5, 0.99],
                               lambda lv, e, s=s, slope=slope: -140 - slope * lv - 5 * s - e))
    all_rows = pd.concat(frames, ignore_index=True)
    write(folder, all_rows)
    for rid in all_rows["run_id"].unique():
        task, model, seed = rid.split("__")
        run = runs / rid
        run.mkdir(parents=True)
        (run / "config.json").write_text(json.dumps({
            "run_id": rid, "device": "cpu", "torch": "2.13.0",
            "config": {"task": {"name": task.replace("fetch-", "fetch/")},
                       "model": {"name": model}, "seed": int(seed[4:])}}))
        steps = np.arange(0, 3000, 250)
        pd.DataFrame({"step": steps, "episode": steps // 50, "episode_return": 0.0,
                      "episode_length": 50,
                      "eval_return": np.where(steps % 1000 == 0, steps / 1000, np.nan),
                      "losses": "{}"}).to_csv(run / "log.csv", index=False)


def test_html_page_in_headless_chromium(chromium, tmp_path):
    rich_results(tmp_path / "results", tmp_path / "runs")
    out = tmp_path / "report.html"
    r = CliRunner().invoke(app, ["report", "--results", str(tmp_path / "results"),
                                 "--format", "html", "--out", str(out),
                                 "--runs", str(tmp_path / "runs")])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert "Compared with the published numbers" in text
    assert "claims in these numbers" in text
    info, errors = open_page(chromium, out, tmp_path / "profile")
    assert errors == []
    assert info["title"] == "mmbench report"
    assert info["external"] == []  # self-contained: nothing to fetch
    assert info["decode_errors"] == []
    names = {i["alt"] for i in info["images"]}
    assert {"fetch_slide_failure_2mods", "persistence_fetch_slide-v4_failure_2mods",
            "pendulum_ablation_gaussian_1mods", "learning_fetch_slide-v4"} <= names
    for i in info["images"]:
        assert i["w"] > 0 and i["h"] > 0 and i["rw"] > 0 and i["rh"] > 0, i
    assert info["tables"] >= 8  # 4 result tables + their statistics + the comparison


def test_a_broken_image_is_caught(chromium, tmp_path):
    """The check can fail: a page with an undecodable image and a script error."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><head><title>x</title></head><body>'
                    '<img alt="broken" src="data:image/png;base64,AAAA">'
                    "<script>undefined_function()</script></body></html>")
    info, errors = open_page(chromium, page, tmp_path / "profile")
    assert any("exception" in e for e in errors)
    assert info["decode_errors"] and info["images"][0]["w"] == 0
