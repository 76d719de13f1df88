#!/usr/bin/env bash
# Mutation testing of mmbench's core (mutmut 3), one module at a time, NOT part of CI.
#
#   scripts/mutate.sh                 # every module below
#   scripts/mutate.sh metricmm store  # some of them
#   JOBS=1 scripts/mutate.sh replay   # mutants tested in parallel (default 2)
#   scripts/mutate.sh planted [NAME]  # the named planted bugs of scripts/planted.py, each
#                                     # alone against the tests that must kill it
#
# Each module runs in its own scratch copy of the repository (.mutation/<module>/) with a
# setup.cfg naming the file to mutate and the tests that exercise it, so a run only ever
# executes that module's targeted tests (mutmut then runs, per mutant, only those of them
# that call the mutated function). The score printed at the end counts timeouts as
# killed and leaves out the surviving mutants listed as equivalent in docs/mutation.md.
# Survivors' diffs: .mutation/<module>/survivors.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PY:-$ROOT/.venv/bin/python}
JOBS=${JOBS:-2}

if ! "$PY" -c "import mutmut" 2>/dev/null; then
  echo "mutate: installing the 'mutation' extra (mutmut)"
  "$PY" -m pip install -q -e ".[dev,mutation]"
fi

if [ "${1:-}" = planted ]; then
  shift
  exec "$PY" scripts/planted.py "$@"
fi

# module -> file to mutate | mutant-name globs (functions in scope) | targeted tests
spec() {
  case "$1" in
    metricmm) echo "mmbench/models/metricmm.py|mmbench.models.metricmm.*|tests/test_metricmm.py tests/test_strict_metricmm.py" ;;
    schedule) echo "mmbench/wrappers.py|mmbench.wrappers.*|tests/test_schedule.py tests/test_strict_schedule.py" ;;
    replay)   echo "mmbench/replay.py|mmbench.replay.*|tests/test_replay.py tests/test_strict_replay.py" ;;
    store)    echo "mmbench/store.py|mmbench.store.*|tests/test_store.py tests/test_strict_store.py" ;;
    agent)    echo "mmbench/agent.py|mmbench.agent.x_run_episodes*|tests/test_strict_episodes.py" ;;
    # the trainer's resume and checkpoint logic: the loop (resume, validation schedule),
    # episode end (snapshot points), validation (best), finish (final), files, snapshot
    train)    echo "mmbench/train.py|mmbench.train.x_is_finished* mmbench.train.x_run_status* mmbench.train.x_train* mmbench.train.xǁEveryǁ* mmbench.train.xǁTrainerǁrun* mmbench.train.xǁTrainerǁend_of_episode* mmbench.train.xǁTrainerǁvalidate* mmbench.train.xǁTrainerǁfinish* mmbench.train.xǁTrainerǁsave_checkpoint* mmbench.train.xǁTrainerǁsnapshot* mmbench.train.xǁTrainerǁrestore*|tests/test_strict_train.py" ;;
    # issue 40's modules (not yet scored: each takes hours on two shared cores)
    stats)     echo "mmbench/stats.py|mmbench.stats.*|tests/test_stats.py" ;;
    published) echo "mmbench/report/published.py|mmbench.report.published.*|tests/test_report.py" ;;
    probe)     echo "mmbench/probe.py|mmbench.probe.*|tests/test_probe.py tests/test_planted_bugs.py" ;;
    evaluate)  echo "mmbench/evaluate.py|mmbench.evaluate.*|tests/test_evaluator.py tests/test_planted_bugs.py" ;;
    units)     echo "mmbench/suite/units.py|mmbench.suite.units.*|tests/test_suites.py tests/test_strict_suite.py tests/test_planted_bugs.py" ;;
    bundle)    echo "mmbench/bundle.py|mmbench.bundle.*|tests/test_bundle.py tests/test_untrusted.py" ;;
    *) echo "mutate: unknown module '$1'; valid: metricmm schedule replay store agent train stats published probe evaluate units bundle" >&2; exit 2 ;;
  esac
}

summarise() {  # module file globs workdir: the score, survivors' diffs in survivors.txt
  local mod=$1 file=$2 globs=$3 work=$4
  (cd "$work" && "$PY" - "$mod" "$file" "$globs" "$ROOT/docs/mutation.md" <<'EOF'
import fnmatch, json, re, subprocess, sys
from pathlib import Path

mod, file, globs, doc = sys.argv[1:]
codes = json.loads(Path("mutants", file + ".meta").read_text())["exit_code_by_key"]
codes = {k: v for k, v in codes.items()
         if any(fnmatch.fnmatch(k, g) for g in globs.split())}
equivalent = set(re.findall(r"`(mmbench\.[\w.]+__mutmut_\d+)`", Path(doc).read_text())
                 if Path(doc).exists() else [])
killed = [k for k, v in codes.items() if v in (1, 3, 36, 24, -24, 152, 255)]
survived = [k for k, v in codes.items() if k not in killed]
equiv = [k for k in survived if k in equivalent]
stale = [k for k in killed if k in equivalent]
live = [k for k in survived if k not in equivalent]
total = len(codes)
score = len(killed) / max(1, total - len(equiv))
print(f"   {mod}: killed {len(killed)} / total {total}, equivalent {len(equiv)}, "
      f"score {100 * score:.1f}% of non-equivalent; not killed and not equivalent: {len(live)}")
for k in stale:
    print(f"   note: {k} is listed as equivalent but was killed")
with open("survivors.txt", "w") as out:
    for k in sorted(live):
        show = subprocess.run([sys.executable, "-m", "mutmut", "show", k], capture_output=True,
                              text=True).stdout
        out.write(show + "\n")
        print(f"     survived: {k} (exit {codes[k]})")
with open("score.json", "w") as out:
    json.dump({"module": mod, "file": file, "killed": len(killed), "total": total,
               "equivalent": len(equiv), "live": sorted(live)}, out)
EOF
  )
}

MODULES=("$@")
[ ${#MODULES[@]} -gt 0 ] || MODULES=(metricmm schedule replay store agent train)

for mod in "${MODULES[@]}"; do  # every name checked before any work
  spec "$mod" >/dev/null
done

for mod in "${MODULES[@]}"; do
  IFS='|' read -r file globs tests <<<"$(spec "$mod")"
  work=.mutation/$mod
  if [ "${SURVIVORS:-0}" = 1 ] && [ -f "$work/score.json" ]; then
    # after adding tests: the same mutants, only the previous survivors tested again
    # with the current tests (tests only get stronger, so kills stand)
    cp -r tests "$work"/
    globs=$("$PY" -c "import json,sys; print(' '.join(json.load(open(sys.argv[1]))['live']))" \
      "$work/score.json")
    [ -n "$globs" ] || { echo "== $mod: no survivors to test again"; continue; }
    echo "== $mod: testing the previous survivors again"
    start=$(date +%s)
    # shellcheck disable=SC2086
    (cd "$work" && "$PY" -m mutmut run --max-children "$JOBS" $globs >>mutmut.log 2>&1) || {
      echo "mutate: mutmut failed for $mod, see $work/mutmut.log"; exit 1; }
    echo "   $(( $(date +%s) - start )) s"
    IFS='|' read -r file globs tests <<<"$(spec "$mod")"
    summarise "$mod" "$file" "$globs" "$work"
    continue
  fi
  rm -rf "$work"
  mkdir -p "$work"
  cp -r mmbench tests suites pyproject.toml "$work"/  # mmbench/suites links to ../suites
  rm -rf "$work"/mmbench/__pycache__ "$work"/tests/__pycache__
  {
    echo "[mutmut]"
    echo "source_paths = mmbench"
    echo "only_mutate = $file"
    echo "pytest_add_cli_args_test_selection ="
    for t in $tests; do echo "    $t"; done
    echo "pytest_add_cli_args = -p no:cacheprovider"
    echo "use_git_change_detection = false"
  } >"$work/setup.cfg"
  echo "== $mod: $file (tests: $tests)"
  start=$(date +%s)
  # shellcheck disable=SC2086  # one argument per glob
  (cd "$work" && "$PY" -m mutmut run --max-children "$JOBS" $globs >mutmut.log 2>&1) || {
    echo "mutate: mutmut failed for $mod, see $work/mutmut.log"; tail -20 "$work/mutmut.log"; exit 1; }
  echo "   $(( $(date +%s) - start )) s"
  summarise "$mod" "$file" "$globs" "$work"
done
