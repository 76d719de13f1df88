"""The bad inputs of issue 22, as one table shared by ``tests/test_values.py`` (in process,
faults by patching) and ``bench/bad_inputs.py`` (each from the command line as a new user
types it, faults by a real tmpfs and a read-only bind mount), so the before/after table of
the closing note traces to a command.

A case is a command line run in a fresh workspace (``prepare``): ``{run}`` a finished tiny
pendulum run, ``{res}`` a results folder with one cell, ``{afile}`` a file, ``{ro}`` a folder
that cannot be written, ``{full}`` a folder on a full disk, ``{old}`` a folder holding a
previous report. Expected: exit 2, one line starting ``error:`` that contains ``names``,
nothing created and nothing modified (``work``: the fault is met while working, after
progress lines; then only no temporary file may be left and no earlier file changed).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

TINY = ("--set", "task.params.image_size=24", "--set", "train.learning_starts=20",
        "--set", "sac.batch_size=8", "--set", "train.eval_every=40",
        "--set", "train.eval_episodes=1", "--set", "task.params.max_steps=20",
        "--set", "train.device=cpu", "--no-progress")
TRAIN = ("train", "--steps", "40", "--out", "runs", *TINY)


def train_tiny(out: Path) -> Path:
    """``mmbench train --steps 40`` at ``TINY`` (MetricMM, the default model) into ``out``:
    test_values and test_hardening share it (``tests.helpers.shared_run``)."""
    from typer.testing import CliRunner

    from mmbench.cli import app
    res = CliRunner().invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    assert res.exit_code == 0, res.output
    return out / "pendulum-av__metricmm__seed0"
FETCH = ("train", "--task", "fetch/PickAndPlace-v4", "--steps", "40", "--out", "runs",
         "--set", "task.params.image_size=24", "--set", "task.params.points=64",
         "--set", "train.learning_starts=20", "--set", "sac.batch_size=8",
         "--set", "train.eval_every=40", "--set", "train.eval_episodes=1",
         "--set", "train.device=cpu", "--no-progress")
EVAL = ("evaluate", "{run}", "--levels", "0", "--episodes", "1", "--results", "res2")
BIG = str(10**30)

SUITE = """[suite]
tasks = ["pendulum-av"]
models = ["concat"]
seeds = [0]
out = "runs"
results = "results"
report = "reports/s.md"
{suite}
[task.params]
image_size = 24
max_steps = 20
[train]
steps = 40
learning_starts = 20
eval_every = 40
eval_episodes = 1
device = "cpu"
{train}
[sac]
batch_size = 8
[evaluate]
levels = [0.0]
episodes = 1
{evaluate}
"""


def suite(suite: str = "", train: str = "", evaluate: str = "") -> str:
    return SUITE.format(suite=suite, train=train, evaluate=evaluate)


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    names: str  # what the error line must name (a key, an option or a path)
    issue: str  # the issue's words for it
    setup: str = ""  # see ``apply_setup``
    fault: str = ""  # "ro:<folder>" or "full:<folder>", relative to the workspace
    exit: int = 2
    work: bool = False
    gone: tuple[str, ...] = ()  # paths the command must remove (dead temporaries)


CASES: list[Case] = [
    # -- accepted and run (exit 0) ---------------------------------------------------------
    Case("pendulum-sigma-neg", (*TRAIN, "--set", "task.params.sigma=-1"), "task.params.sigma",
         "accepted: pendulum task.params.sigma=-1"),
    Case("pendulum-sigma-nan", (*TRAIN, "--set", "task.params.sigma=nan"), "task.params.sigma",
         "accepted: pendulum task.params.sigma=nan"),
    Case("pendulum-sigma-inf", (*TRAIN, "--set", "task.params.sigma=inf"), "task.params.sigma",
         "accepted: pendulum task.params.sigma=inf"),
    Case("fetch-max-steps-0", (*FETCH, "--set", "task.params.max_steps=0"),
         "task.params.max_steps", "accepted: max_steps=0 on Fetch"),
    Case("pendulum-max-steps-0", (*TRAIN, "--set", "task.params.max_steps=0"),
         "task.params.max_steps", "accepted: max_steps=0 on the pendulum"),
    Case("eval-sigma-nan", (*EVAL, "--set", "corruption.gaussian.sigma=nan"),
         "corruption.gaussian.sigma", "accepted: evaluate corruption.gaussian.sigma=nan"),
    Case("eval-sigma-inf", (*EVAL, "--set", "corruption.gaussian.sigma=inf"),
         "corruption.gaussian.sigma", "accepted: evaluate corruption.gaussian.sigma=inf"),
    Case("seeds-2^32", ("train", "--seeds", "0,4294967296", *TRAIN[1:]), "--seeds",
         "accepted: --seeds 0,4294967296"),
    Case("suite-seeds-repeat", ("run", "s.toml"), "suite.seeds",
         "accepted: suite seeds = [0, 0]", setup="suite:seeds"),
    Case("suite-gpus-inf", ("run", "s.toml"), "suite.gpus_per_run",
         "accepted: suite gpus_per_run = inf", setup="suite:gpus"),
    Case("report-seed", ("report", "--results", "{res}", "--seed", "-1"), "--seed",
         "accepted: report --seed -1 (the option is gone)"),
    Case("steps-huge", ("train", "--steps", BIG, "--out", "runs", *TINY), "--steps",
         "accepted: --steps 10**30"),
    Case("train-steps-huge", (*TRAIN[:1], "--out", "runs", *TINY, "--set",
                              f"train.steps={BIG}"), "train.steps",
         "accepted: train.steps = 10**30"),
    Case("episodes-huge", ("evaluate", "{run}", "--levels", "0", "--episodes", BIG,
                           "--results", "res2"), "--episodes", "accepted: --episodes 10**30"),
    # -- tracebacks ------------------------------------------------------------------------
    Case("suite-levels-repeat", ("run", "s.toml"), "evaluate.levels",
         "traceback: suite levels = [0.0, 0.0]", setup="suite:levels"),
    Case("suite-family-list", ("run", "s.toml"), "train.corruption.family",
         "traceback: suite train.corruption.family = [\"gaussian\"]", setup="suite:family"),
    Case("set-family-list", (*TRAIN, "--set", 'train.corruption.family=["gaussian"]'),
         "train.corruption.family", "traceback: --set train.corruption.family=[\"gaussian\"]"),
    Case("buffer-huge", (*TRAIN, "--set", "train.buffer_size=10000000000000"),
         "train.buffer_size", "traceback: train.buffer_size = 10**13 (27.3 PiB)"),
    Case("eval-seed-huge", (*EVAL, "--eval-seed", BIG), "--eval-seed",
         "traceback: --eval-seed 10**30"),
    Case("persist-huge", (*EVAL, "--persist", BIG), "--persist", "traceback: --persist 10**30"),
    Case("report-ro-markdown", ("report", "--results", "{res}", "--out", "{ro}/r.md"), "{ro}",
         "traceback: report --out in a read-only folder (Markdown)", fault="ro:ro"),
    Case("report-ro-html", ("report", "--results", "{res}", "--format", "html", "--out",
                            "{ro}/r.html"), "{ro}",
         "traceback: report --out in a read-only folder (HTML)", fault="ro:ro"),
    Case("report-ro-latex", ("report", "--results", "{res}", "--format", "latex", "--out",
                             "{ro}/r.tex"), "{ro}",
         "traceback: report --out in a read-only folder (LaTeX)", fault="ro:ro"),
    Case("report-out-folder", ("report", "--results", "{res}", "--out", "{old}"), "{old}",
         "traceback: report --out a folder"),
    Case("report-out-through-file", ("report", "--results", "{res}", "--out", "{afile}/r.md"),
         "{afile}", "traceback: report --out afile/r.md"),
    Case("report-figures-file", ("report", "--results", "{res}", "--out", "r.md",
                                 "--figures", "{afile}"), "{afile}",
         "traceback: report --figures a file (leaves r.md)"),
    Case("report-figures-ro", ("report", "--results", "{res}", "--figures", "{ro}/figs"),
         "{ro}", "traceback: report --figures read-only", fault="ro:ro"),
    Case("train-full-disk", ("train", "--steps", "40", "--out", "{full}/runs", *TINY),
         "{full}/runs", "traceback: a full disk under train --out", fault="full:full",
         work=True),
    Case("report-full-disk-out", ("report", "--results", "{res}", "--out", "{full}/r.md"),
         "{full}/r.md", "traceback: a full disk under report --out", fault="full:full"),
    Case("report-full-disk-figures", ("report", "--results", "{res}", "--figures",
                                      "{full}/figs"), "{full}/figs",
         "traceback: a full disk under report --figures", fault="full:full"),
    # -- refused too late --------------------------------------------------------------------
    Case("eval-results-ro", (*EVAL[:-1], "{ro}/res"), "{ro}/res",
         "too late: evaluate --results read-only", fault="ro:ro"),
    Case("eval-results-file", (*EVAL[:-1], "{afile}"), "{afile}",
         "too late: evaluate --results a file"),
    Case("suite-report-ro", ("run", "s.toml"), "suite.report",
         "too late: a suite's report folder read-only", setup="suite:report-ro",
         fault="ro:ro"),
    Case("model-lr-inf", (*TRAIN, "--set", "model.lr=inf"), "model.lr",
         "too late: model.lr=inf (half a run folder)"),
    Case("sac-alpha-inf", (*TRAIN, "--set", "sac.alpha_init=inf"), "sac.alpha_init",
         "too late: sac.alpha_init=inf (half a run folder)"),
    # -- leftovers ---------------------------------------------------------------------------
    Case("fetch-points-neg", (*FETCH, "--set", "task.params.points=-5"), "task.params.points",
         "leftover runs/: Fetch points=-5"),
    Case("fetch-quality", (*FETCH, "--set", "task.params.quality=ultra"),
         "task.params.quality", "leftover runs/: Fetch quality=ultra"),
    Case("fetch-image-0", (*FETCH, "--set", "task.params.image_size=0"),
         "task.params.image_size", "leftover runs/: Fetch image_size=0"),
    Case("fetch-depth-range", (*FETCH, "--set", "task.params.depth_range=[1.0, 0.5]"),
         "task.params.depth_range", "leftover runs/: Fetch depth_range=[1.0, 0.5]"),
    Case("fetch-reward", (*FETCH, "--set", "task.params.reward=nope"), "task.params.reward",
         "leftover runs/: Fetch reward=nope"),
    Case("pendulum-image-0", (*TRAIN, "--set", "task.params.image_size=0"),
         "task.params.image_size", "leftover runs/: pendulum image_size=0"),
    Case("seeds-1e20", ("train", "--seeds", str(10**20), *TRAIN[1:]), "--seeds",
         "leftover runs/: --seeds 10**20 (Overflow)"),
    Case("rerun-after-kill", ("train", "--steps", "40", "--out", "{run_parent}", *TINY), "",
         "leftover: a killed attempt's .checkpoint_best.pt.<pid>.<uuid>.tmp, a rerun",
         setup="dead-temporaries", exit=0,
         gone=("{run}/.checkpoint_best.pt.999999999.0badf00d.tmp",
               "{run}/.checkpoint_final.pt.999999999.0badf00d.tmp")),
    Case("report-after-kill", ("report", "--results", "{res}", "--out", "reports/r.md"), "",
         "leftover: a killed report's temporaries, a rerun", setup="dead-report", exit=0,
         gone=("reports/.r.md.999999999.0badf00d.tmp",)),
    Case("suite-full-disk-locks", ("run", "s.toml"), "",
         "leftover: a full disk leaves .locks/<cell>.parquet.<pid>.tmp",
         setup="suite:plain", fault="full:results", exit=1, work=True),
    # -- damage not detected -----------------------------------------------------------------
    Case("truncated-finished-run", ("train", "--steps", "40", "--out", "{run_parent}", *TINY),
         "checkpoint_final.pt", "damage: train over a finished run with truncated checkpoints",
         setup="truncate"),
    # -- data lost ---------------------------------------------------------------------------
    Case("report-full-existing", ("report", "--results", "{res}", "--format", "html", "--out",
                                  "{old}/r.html"), "{old}/r.html",
         "data lost: report --out EXISTING on a full disk", fault="full:old"),
    # -- messages that name nothing --------------------------------------------------------
    Case("suite-not-utf8", ("run", "bad.toml"), "bad.toml",
         "names nothing: a non-UTF-8 suite", setup="bytes:bad.toml"),
    Case("config-not-utf8", (*TRAIN, "--config", "bad.toml"), "bad.toml",
         "names nothing: a non-UTF-8 config", setup="bytes:bad.toml"),
    Case("suite-garbage", ("run", "junk.toml"), "junk.toml",
         "names nothing: a 50 MB garbage suite (5 MB here)", setup="garbage:junk.toml"),
    Case("eval-sigma-abc", (*EVAL, "--set", "corruption.gaussian.sigma=abc"),
         "corruption.gaussian.sigma", "names nothing: corruption.gaussian.sigma=abc"),
    Case("eval-seed-neg", (*EVAL, "--eval-seed", "-1"), "--eval-seed",
         "names nothing: --eval-seed -1"),
    Case("preview-image-abc", ("corruptions", "preview", "--out", "p.png", "--set",
                               "task.params.image_size=abc"), "task.params.image_size",
         "names nothing: preview --set task.params.image_size=abc"),
    Case("eval-full-disk", (*EVAL[:-1], "{full}/res"), "{full}/res",
         "names nothing: a full disk under evaluate", fault="full:full", work=True),
]


def prepare(base: Path, run: Path, res: Path) -> dict[str, str]:
    """A workspace in ``base`` with a copy of a finished ``run`` and results ``res``; the
    values of the ``{...}`` fields."""
    shutil.copytree(run, base / "runs0" / run.name)
    shutil.copytree(res, base / "res")
    (base / "afile").write_text("x")
    for d in ("ro", "full", "old"):
        (base / d).mkdir()
    (base / "old" / "r.html").write_text("<html>previous report</html>")
    return {"run": str(base / "runs0" / run.name), "run_parent": str(base / "runs0"),
            "res": str(base / "res"), "afile": str(base / "afile"), "ro": str(base / "ro"),
            "full": str(base / "full"), "old": str(base / "old")}


SUITE_SETUPS = {
    "seeds": suite(suite="seeds = [0, 0]").replace("seeds = [0]\n", "", 1),
    "gpus": suite(suite="gpus_per_run = inf"),
    "levels": suite().replace("levels = [0.0]", "levels = [0.0, 0.0]"),
    "family": suite(train='corruption = { family = ["gaussian"], level = 0.5 }'),
    "report-ro": suite().replace('report = "reports/s.md"', 'report = "ro/s.md"'),
    "plain": suite(),
}


def apply_setup(case: Case, base: Path, fields: dict[str, str]) -> None:
    kind, _, arg = case.setup.partition(":")
    if kind == "suite":
        (base / "s.toml").write_text(SUITE_SETUPS[arg])
    elif kind == "bytes":
        (base / arg).write_bytes(b"[suite]\ntasks = [\"\xff\xfe\"]\n")
    elif kind == "garbage":
        (base / arg).write_bytes(os.urandom(5 << 20))
    elif kind == "truncate":
        ck = Path(fields["run"]) / "checkpoint_final.pt"
        ck.write_bytes(ck.read_bytes()[:100])
    elif kind in ("dead-temporaries", "dead-report"):
        for g in case.gone:
            p = base / g.format(**fields)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(b"")
    elif kind in GAP_SETUPS:
        GAP_SETUPS[kind](Path(fields["run"]))
    elif kind:
        raise ValueError(f"unknown setup {case.setup!r}")


def snapshot(base: Path) -> dict[str, tuple[bool, int, int]]:
    """Every path under ``base``: (is a folder, size, mtime in ns)."""
    out = {}
    for p in base.rglob("*"):
        st = p.lstat()
        out[str(p.relative_to(base))] = (p.is_dir(), st.st_size, st.st_mtime_ns)
    return out


def changes(before: dict, after: dict) -> tuple[list[str], list[str], list[str]]:
    """(created, modified, removed) paths between two snapshots."""
    created = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    modified = sorted(k for k in set(before) & set(after)
                      if not before[k][0] and before[k] != after[k])
    return created, modified, removed


def argv_of(case: Case, fields: dict[str, str]) -> list[str]:
    return [a.format(**fields) for a in case.argv]


#: 20 more bad inputs, found trying the commands as a new user would (issue 22's note)
MORE: list[Case] = [
    Case("image-size-huge", (*TRAIN, "--set", "task.params.image_size=100000"),
         "task.params.image_size", "image_size=100000 (frames of 30 GB)"),
    Case("envs-huge", (*TRAIN, "--set", "train.envs=100000"), "train.envs",
         "train.envs=100000 (100k simulators)"),
    Case("batch-huge", (*TRAIN, "--set", "sac.batch_size=10000000000"), "sac.batch_size",
         "sac.batch_size=10**10"),
    Case("latent-huge", (*TRAIN, "--set", "model.latent_dim=1000000000000"),
         "model.latent_dim", "model.latent_dim=10**12"),
    Case("ratio-2", (*TRAIN, "--set", "corruption.salt_pepper.ratio=2"),
         "corruption.salt_pepper.ratio", "train: corruption.salt_pepper.ratio=2"),
    Case("area-neg", (*TRAIN, "--set", "corruption.patches.area=-0.5"),
         "corruption.patches.area", "train: corruption.patches.area=-0.5"),
    Case("grid-0", (*TRAIN, "--set", "corruption.puzzle.grid=0"), "corruption.puzzle.grid",
         "train: corruption.puzzle.grid=0"),
    Case("bank-huge", (*TRAIN, "--set", "corruption.hallucination.capacity=1000000000000"),
         "corruption.hallucination.capacity", "corruption.hallucination.capacity=10**12"),
    Case("train-persist-huge", (*TRAIN, "--set", f"train.corruption.persist={BIG}"),
         "train.corruption.persist", "train.corruption.persist=10**30"),
    Case("model-table-nan", (*TRAIN, "--set", "model.metricmm.w_inv=nan"),
         "model.metricmm.w_inv", "model.metricmm.w_inv=nan"),
    Case("sigma-vector-nan", (*TRAIN, "--set", "corruption.gaussian.sigma_vector=[0.1, nan]"),
         "corruption.gaussian.sigma_vector", "corruption.gaussian.sigma_vector=[0.1, nan]"),
    Case("eval-mods-huge", (*EVAL, "--mods", BIG), "--mods", "evaluate --mods 10**30"),
    Case("eval-set-train-key", (*EVAL, "--set", "sac.batch_size=8"), "--set",
         "evaluate --set sac.batch_size=8 (ignored)"),
    Case("eval-ratio", (*EVAL, "--corruption", "salt_pepper", "--set",
                        "corruption.salt_pepper.ratio=1.5"), "corruption.salt_pepper.ratio",
         "evaluate corruption.salt_pepper.ratio=1.5"),
    Case("preview-seed-neg", ("corruptions", "preview", "--out", "p.png", "--seed", "-1",
                              "--set", "task.params.image_size=24"), "--seed",
         "corruptions preview --seed -1"),
    Case("preview-through-file", ("corruptions", "preview", "--out", "{afile}/p.png",
                                  "--set", "task.params.image_size=24"), "{afile}",
         "corruptions preview --out afile/p.png"),
    Case("preview-sigma-nan", ("corruptions", "preview", "--out", "p.png", "--set",
                               "task.params.sigma=nan"), "task.params.sigma",
         "corruptions preview --set task.params.sigma=nan"),
    Case("jobs-huge", ("run", "s.toml", "--jobs", BIG), "--jobs", "run --jobs 10**30",
         setup="suite:plain"),
    Case("suite-episodes-huge", ("run", "s.toml"), "evaluate.episodes",
         "suite evaluate.episodes = 10**12", setup="suite:episodes"),
    Case("suite-eval-seed-big", ("run", "s.toml"), "evaluate.eval_seed",
         "suite evaluate.eval_seed = 2**32", setup="suite:eval-seed"),
    Case("suite-results-file", ("run", "s.toml"), "suite.results",
         "suite results = a file", setup="suite:results-file"),
    Case("out-name-too-long", ("train", "--steps", "40", "--out", "x" * 300, *TINY),
         "File name too long", "train --out with a 300-byte name"),
    Case("status-not-utf8", ("status", "bad.toml"), "bad.toml", "status of a non-UTF-8 suite",
         setup="bytes:bad.toml"),
]
SUITE_SETUPS.update({
    "episodes": suite().replace("\nepisodes = 1\n", "\nepisodes = 1000000000000\n"),
    "eval-seed": suite(evaluate="eval_seed = 4294967296"),
    "results-file": suite().replace('results = "results"', 'results = "afile"'),
})


#: the reliability gaps of issue 39 (item 7): each refused in one line before any work,
#: nothing written, nothing rewritten (``config.json`` compared by its bytes)
ADV = ("evaluate", "{run}", "--adversary", "random", "--episodes", "1", "--results", "res2")
GAPS: list[Case] = [
    Case("eval-budget-huge", (*ADV, "--budget", BIG), "--budget",
         "evaluate --budget 10**30: every episode played, then a TypeError"),
    Case("eval-budget-above-h", (*ADV, "--budget", "5,20"), "--budget 20",
         "evaluate --budget 20 on 20-step episodes (above H - 1), after budget 5 was played"),
    Case("suite-budget-huge", ("run", "s.toml"), "evaluate.budgets",
         "a suite's budgets = [10**30]: a run trained first", setup="suite:budget-huge"),
    Case("suite-budget-above-h", ("run", "s.toml"), "evaluate.budgets",
         "a suite's budgets = [20] on 20-step episodes", setup="suite:budget-20"),
    Case("suite-budget-inf", ("run", "s.toml"), "not an integer",
         "a suite's budgets = [inf]: 'inf is not a int'", setup="suite:budget-inf"),
    Case("foreign-checkpoint", EVAL, "checkpoint_best.pt", setup="foreign",
         issue="another model's checkpoint (checksums to match): a state_dict traceback",
         work=True),
    Case("foreign-checkpoint-record", ("record", "{run}", "--episodes", "1", "--out", "f.gif"),
         "checkpoint_best.pt", setup="foreign", work=True,
         issue="record: another model's checkpoint, a state_dict traceback"),
    Case("resume-corrupt-keeps-config", ("train", "--steps", "40", "--out", "{run_parent}",
                                         *TINY), "resume.pt", setup="corrupt-resume", work=True,
         issue="train over a corrupt resume.pt rewrites config.json (cost, checksums lost)"),
]
GAPS += [
    Case("suite-damaged-finished-run", ("run", "s.toml"), "checkpoint_final.pt",
         "a suite's finished run with truncated checkpoints: work starts, status tracebacks",
         setup="suite-damaged"),
    Case("status-damaged-finished-run", ("status", "s.toml"), "checkpoint_final.pt",
         "status of that suite: the damage only as traceback lines", setup="suite-damaged"),
]
GAPS += [
    Case("plugin-folder", ("list", "--plugin", "{old}/"), "is a folder",
         "--plugin given a folder: 'no such file'"),
]
GAPS += [
    Case("record-full-disk", ("record", "{run}", "--episodes", "1", "--out", "{full}/f.gif"),
         "{full}/f.gif", "record --out on a full disk: 'No space left on device'",
         fault="full:full", work=True),
    Case("probe-full-disk", ("probe", "{run}", "--levels", "0", "--episodes", "1",
                             "--results", "{full}/res"), "{full}/res",
         "probe on a full disk leaves empty folders", fault="full:full", work=True),
]
GAPS += [
    Case("suite-report-full-disk", ("run", "s.toml"), "full/s.md",
         "a suite's report on a full disk: 'No space left on device'",
         setup="suite:report-full", fault="full:full", work=True),
]
SUITE_SETUPS["report-full"] = suite().replace('report = "reports/s.md"',
                                              'report = "full/s.md"')
_ADV_SUITE = suite().replace("levels = [0.0]", 'adversary = "random"\nbudgets = {b}')
SUITE_SETUPS.update({
    "budget-huge": _ADV_SUITE.format(b=f"[{BIG}]"),
    "budget-20": _ADV_SUITE.format(b="[20]"),
    "budget-inf": _ADV_SUITE.format(b="[inf]"),
})


def foreign_checkpoint(run: Path) -> None:
    """``run``'s best checkpoint replaced by weights of another shape, its recorded
    checksum made to match (a copy from another run: only the weights tell)."""
    import json

    import torch

    from mmbench.io import file_digest
    ck = run / "checkpoint_best.pt"
    torch.save({"agent": {"encoder.weight": torch.zeros(3)}, "step": 1}, ck)
    meta = json.loads((run / "config.json").read_text())
    meta["checksums"]["checkpoint_best.pt"] = {"size": ck.stat().st_size,
                                               "sha256": file_digest(ck)}
    (run / "config.json").write_text(json.dumps(meta, indent=2))


def corrupt_resume(run: Path) -> None:
    """``run`` made unfinished with a truncated ``resume.pt`` (its config.json kept)."""
    for name in ("checkpoint_final.pt", "checkpoint_best.pt"):
        (run / name).unlink()
    (run / "resume.pt").write_bytes(b"PK\x03\x04 half a snapshot")


def damaged_suite_run(run: Path) -> None:
    """A suite (``s.toml`` beside ``run``'s folder) whose one run is ``run``, finished,
    with its final checkpoint truncated."""
    ck = run / "checkpoint_final.pt"
    ck.write_bytes(ck.read_bytes()[:100])
    text = suite().replace('models = ["concat"]', 'models = ["metricmm"]').replace(
        'out = "runs"', f'out = "{run.parent.name}"')
    (run.parent.parent / "s.toml").write_text(text)


GAP_SETUPS = {"foreign": foreign_checkpoint, "corrupt-resume": corrupt_resume,
              "suite-damaged": damaged_suite_run}
