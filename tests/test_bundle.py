"""Result bundles: results, run configs, versions and checksums packed into one archive
that ``report --results`` reads back, verified; a tampered bundle is refused in one line."""

from __future__ import annotations

import io
import json
import tarfile

import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench.bundle import MANIFEST, read_bundle, write_bundle
from mmbench.cli import app
from mmbench.store import write_cell
from tests.helpers import result_row

runner = CliRunner()


@pytest.fixture
def lab(tmp_path):
    """A results folder of two models and the run folders they name."""
    results, runs = tmp_path / "results", tmp_path / "runs"
    for model in ("concat", "metricmm"):
        rows = [result_row(model=model, run_id=f"r-{model}", level=lv, episode=e,
                           **{"return": -100.0 - 10 * lv - e})
                for lv in (0.0, 0.5) for e in range(2)]
        write_cell(results, f"{model}.parquet", pd.DataFrame(rows))
        run = runs / f"r-{model}"
        run.mkdir(parents=True)
        (run / "config.json").write_text(json.dumps({"run_id": f"r-{model}", "config": {},
                                                     "cost": {"train_seconds": 1.0}}))
    return results, runs


def test_a_bundle_round_trips_results_configs_and_provenance(lab, tmp_path):
    results, runs = lab
    out = tmp_path / "lab-x.tar.gz"
    res = runner.invoke(app, ["bundle", str(results), "--out", str(out), "--runs", str(runs)])
    assert res.exit_code == 0, res.output
    assert "2 of 2 run configs" in res.output
    with tarfile.open(out) as tar:
        names = set(tar.getnames())
    assert {"results/concat.parquet", "configs/r-concat.json", MANIFEST} <= names
    df, manifest = read_bundle(out)
    assert sorted(df["model"].unique()) == ["concat", "metricmm"] and len(df) == 8
    assert manifest["versions"]["mmbench"] and manifest["git_commit"]
    assert manifest["machine"]["cpu"]["isa"] and manifest["runs_without_config"] == []
    assert not list(tmp_path.glob("*.tmp*"))


def test_two_bundles_are_reported_side_by_side(lab, tmp_path):
    results, runs = lab
    for name in ("lab-x", "lab-y"):
        write_bundle(results, tmp_path / f"{name}.tar.gz", runs)
    res = runner.invoke(app, ["report", "--results", str(tmp_path / "lab-x.tar.gz"),
                              "--results", str(tmp_path / "lab-y.tar.gz")])
    assert res.exit_code == 0, res.output
    for name in ("ConCat @ lab-x", "concat @ lab-y", "metricmm @ lab-x"):
        assert name.lower() in res.output.lower()


def _rewrite(src, dst, change):
    with tarfile.open(src) as tar:
        files = {m.name: tar.extractfile(m).read() for m in tar.getmembers()}
    change(files)
    with tarfile.open(dst, "w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


@pytest.mark.parametrize("change", [
    lambda f: f.update({"results/concat.parquet": f["results/concat.parquet"][:-9] + b"x" * 9}),
    lambda f: f.pop("configs/r-concat.json"),
    lambda f: f.update({"results/extra.parquet": f["results/concat.parquet"]}),
    lambda f: f.update({MANIFEST: f[MANIFEST].replace(b'"format": 1', b'"format": 1 ')}),
], ids=["edited", "missing", "extra", "manifest"])
def test_a_tampered_bundle_is_refused_in_one_line(lab, tmp_path, change):
    results, runs = lab
    good = write_bundle(results, tmp_path / "good.tar.gz", runs) and tmp_path / "good.tar.gz"
    bad = tmp_path / "bad.tar.gz"
    _rewrite(good, bad, change)
    res = runner.invoke(app, ["report", "--results", str(bad)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "bad.tar.gz" in lines[0], res.output


def test_a_bundle_out_must_be_a_tar_gz_and_nothing_is_written(lab, tmp_path):
    results, _ = lab
    res = runner.invoke(app, ["bundle", str(results), "--out", str(tmp_path / "x.zip")])
    assert res.exit_code == 2 and ".tar.gz" in res.output
    assert not (tmp_path / "x.zip").exists()


def test_two_sources_of_one_name_are_refused(lab, tmp_path):
    results, runs = lab
    for d in ("a", "b"):
        write_bundle(results, tmp_path / d / "lab.tar.gz", runs)
    res = runner.invoke(app, ["report", "--results", str(tmp_path / "a" / "lab.tar.gz"),
                              "--results", str(tmp_path / "b" / "lab.tar.gz")])
    assert res.exit_code == 2 and "both named 'lab'" in res.output


def _valid_parquet_with(data: bytes, change) -> bytes:
    """The Parquet ``data`` read, ``change``d and written again: a valid file, so only the
    checksum can tell it from the packed one."""
    df = pd.read_parquet(io.BytesIO(data))
    buf = io.BytesIO()
    change(df).to_parquet(buf, index=False)
    return buf.getvalue()


def test_a_valid_but_altered_parquet_is_refused_by_its_checksum(lab, tmp_path):
    """Returns +500 in a Parquet that reads fine: the "edited" case above garbles the footer,
    so a bundle that checked the configs' sums only would still refuse it there; this one
    passes every read and is refused by the results file's sha256 alone (issue 40)."""
    results, runs = lab
    good = tmp_path / "good.tar.gz"
    write_bundle(results, good, runs)
    bad = tmp_path / "bad.tar.gz"
    name = "results/concat.parquet"
    _rewrite(good, bad, lambda f: f.update({name: _valid_parquet_with(
        f[name], lambda df: df.assign(**{"return": df["return"] + 500}))}))
    with tarfile.open(bad) as tar:  # it is a valid Parquet with the altered returns
        altered = pd.read_parquet(io.BytesIO(tar.extractfile(name).read()))
    assert altered["return"].min() >= 390
    res = runner.invoke(app, ["report", "--results", str(bad)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "concat.parquet" in lines[0], res.output


def test_the_round_trip_gives_back_the_values_and_provenance_packed(lab, tmp_path):
    """What a bundle reads back is what was packed: every row's value, each run's config
    bytes, the versions and the machine of the packing process (not only truthy fields)."""
    from mmbench.bundle import _versions, verified_members
    from mmbench.report.load import load_results
    from mmbench.train import cpu_kind
    results, runs = lab
    out = tmp_path / "lab.tar.gz"
    manifest = write_bundle(results, out, runs)
    df, read = read_bundle(out)
    assert read == manifest
    keys = ["model", "run_id", "level", "episode"]
    pd.testing.assert_frame_equal(
        df.sort_values(keys).reset_index(drop=True)[list(load_results(results).columns)],
        load_results(results).sort_values(keys).reset_index(drop=True), check_dtype=False)
    files = verified_members(out)
    for model in ("concat", "metricmm"):
        assert files[f"configs/r-{model}.json"] == (runs / f"r-{model}" / "config.json"
                                                    ).read_bytes()
    assert read["versions"] == _versions() and read["machine"]["cpu"] == cpu_kind()
    assert read["runs"] == ["r-concat", "r-metricmm"] and read["runs_without_config"] == []
    assert read["seeds"] == {"concat": [0], "metricmm": [0]}
