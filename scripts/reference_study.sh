#!/usr/bin/env bash
# The reference study (suites/reference.toml, then suites/reference-stochastic.toml), slice
# by slice: each slice (a set of models at one seed) is trained, evaluated and probed to the end, then the cumulative verified bundle
# results/reference/reference.tar.gz is rewritten and committed with a line in
# results/reference/SLICES.md (command, date, machine, wall time) and the verdict page so far
# (results/reference/report.md and .html, from the bundle alone), so nothing finished is
# lost when a session stops. It first unpacks the committed bundle into the suite's results
# folder, so `mmbench run` trains none of the runs already there (a resumed study).
#   scripts/reference_study.sh            # every slice not yet committed, in order
#   JOBS=1 scripts/reference_study.sh     # one worker (default 2)
set -euo pipefail
cd "$(dirname "$0")/.."
SUITE=suites/reference.toml
BUNDLE=results/reference/reference.tar.gz
CELLS=results/reference/cells
LOG=results/reference/SLICES.md
CONFIGS=results/reference/configs
MM=.venv/bin/mmbench
mkdir -p results/reference
[ -f "$BUNDLE" ] && $MM unbundle "$BUNDLE" --results "$CELLS"
[ -f "$LOG" ] || printf '%s\n\n%s\n%s\n' "# Slices of the reference study, as committed" \
  "| slice | command | finished (UTC) | machine | wall |" "|---|---|---|---|---|" > "$LOG"
machine=$(.venv/bin/python -c "from mmbench.train import cpu_kind; k = cpu_kind(); print(k['model'], k['isa'])")

commit() {  # only these paths, through a private index (others may be committing too)
  local msg=$1; shift
  for try in 1 2 3 4 5; do
    if GIT_INDEX_FILE=.git/study.index sh -c 'git read-tree HEAD && git add -f "$@" && git commit -q -m "$0"' "$msg" "$@"; then
      git reset -q HEAD -- "$@" 2>/dev/null || true
      return 0
    fi
    sleep 5
  done
  echo "reference_study: could not commit $*" >&2
}

# suite:models:seeds, in the order they are run; two runs a slice (one per worker), so a
# stop loses at most one slice: MetricMM and ConCat to the paper's 5 seeds first, then every
# baseline seed by seed (each reaches n = 3, the claims' least, before any reaches 4), then the
# adversaries (suites/reference-adversarial.toml), then MetricMM and ConCat to 10, then
# the stochastic variant
slices=()
for s in 0 1 2 3 4; do slices+=("reference:metricmm,concat:$s"); done
B=(metricmm-noinv,metricmm-nometric linearcomb,curl gmc,amdf)
for s in 0 1 2 3 4; do
  for pair in "${B[@]}"; do slices+=("reference:$pair:$s"); done
  case $s in 1) slices+=("reference:coral:0,1") ;; 2) slices+=("reference:coral:2,3") ;;
              4) slices+=("reference:coral:4") ;; esac
done
# the adversaries on MetricMM and ConCat (the best baseline joins once known); a run whose
# folder a resumed study lacks is retrained to the same checkpoint on the same CPU kind
for s in 0,1 2,3 4; do slices+=("reference-adversarial:metricmm,concat:$s"); done
for s in 5 6 7 8 9; do slices+=("reference:metricmm,concat:$s"); done
for s in 0 1 2 3 4; do slices+=("reference-stochastic:metricmm,concat:$s"); done
# UNTIL=HH:MM (UTC): start no slice that would not finish by then at SLICE_MIN minutes a
# slice (default 14), so a sitting of fixed length ends on a committed slice
deadline=""; [ -n "${UNTIL:-}" ] && deadline=$(date -u -d "$UNTIL" +%s)
for sl in "${slices[@]}"; do
  IFS=: read -r name models seed <<<"$sl"  # seed: one or a comma list
  suite=suites/$name.toml
  label="$models seed $seed"; [ "$name" = reference ] || label="$name $label"
  if grep -qF "| $label |" "$LOG"; then continue; fi
  if [ -n "$deadline" ] && [ $(( $(date +%s) + ${SLICE_MIN:-14} * 60 )) -gt "$deadline" ]; then
    echo "reference_study: stopping before slice $label (UNTIL=$UNTIL)"; exit 0; fi
  cmd="mmbench run $suite --models $models --seeds $seed --jobs ${JOBS:-2}"
  start=$(date +%s)
  $MM run "$suite" --models "$models" --seeds "$seed" --jobs "${JOBS:-2}" > "reports/reference-slice.log" 2>&1 || {
    echo "reference_study: slice $label failed (reports/reference-slice.log)" >&2; exit 1; }
  # every run's config.json kept beside the bundle (committed), so a later session's bundle
  # still packs the settings of runs trained in an earlier one (their folders are gone)
  find runs/reference -name config.json -not -path "*/.*" | while read -r cfg; do
    mkdir -p "$CONFIGS/$(basename "$(dirname "$cfg")")"
    cp "$cfg" "$CONFIGS/$(basename "$(dirname "$cfg")")/config.json"
  done
  $MM bundle "$SUITE" --out "$BUNDLE" --runs "$CONFIGS"
  # the verdict page so far, from the committed bundle alone (what a reader can remake)
  $MM report --results "$BUNDLE" --out results/reference/report.md > /dev/null
  $MM report --results "$BUNDLE" --format html --out results/reference/report.html > /dev/null
  wall=$(( $(date +%s) - start ))
  printf '| %s | `%s` | %s | %s | %d min |\n' "$label" "$cmd" \
    "$(date -u +%Y-%m-%dT%H:%MZ)" "$machine" $(( wall / 60 )) >> "$LOG"
  commit "Reference study: slice $label (cumulative verified bundle; $(( wall / 60 )) min on $machine)" "$BUNDLE" "$LOG" "$CONFIGS" \
    results/reference/report.md results/reference/report.html
done
echo "reference_study: every slice is committed"
