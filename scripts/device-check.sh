#!/usr/bin/env bash
# Everything mmbench needs measured on a GPU, in one call, for a session that is lent one
# (15 minutes of device time, its start included: about one try, so nothing may waste it):
#   here:   bash scripts/device-wheels.sh     (.whl and .gl; refuses a carry over 58 MiB)
#   device: run command="bash scripts/device-check.sh" carry=[".whl", ".gl"] timeout_s=450
# or, on any machine with mmbench installed, its dry run at small shapes:
#   bash scripts/device-check.sh cpu quick
# tests/test_device_check.py rehearses the device call on a CPU: the carry built as
# device-wheels.sh builds it, its wheels installed --no-deps into a target folder over an
# image-like environment, and no EGL vendor, so every rendering step takes its skip line.
#
# Step 0 (timed, limited) unpacks .gl (dpkg -x; on the device into / and ldconfig, as the
# device tool's notes say; elsewhere into a folder of its own on LD_LIBRARY_PATH), points
# __EGL_VENDOR_LIBRARY_FILENAMES at NVIDIA's vendor file where no vendor is installed, and
# installs .whl. Then the steps, each with its own time limit; on the device the limits
# and step 0's add up to 420 s (quick: x3, a loaded CI machine); every output lands in
# $OUT (or /tmp/device-check/), each line as it is measured:
#  1. versions: Python, numpy, torch, CUDA, cuDNN, the driver, TF32; the installed versions
#     against pyproject.toml's ranges and `import mmbench` (if either fails: one line, and
#     the whole check stops, well inside 30 s, so a second try still fits); one EGL probe
#     (GL_RENDERER, or why not). Without OpenGL each rendering step is one "skipped" line
#     and the rest runs;
#  2. the seed stack against lone runs (the test's own check), TF32 off;
#  3. the whole loop, TF32 off: train + evaluate on the device for the pendulum, Hopper and
#     Fetch Slide, the checkpoint evaluated again on the CPU; the deterministic actions of
#     both on one recorded batch of observations must agree within 1e-4 (returns printed
#     as information; it prints which determinism is and is not expected on CUDA);
#  4. (rendering) the update at the paper's shapes (Fetch 128x128 + 1024 points, Hopper
#     84x84, batch 256), bf16 off and on, peak memory, the attention kernel (fp32, bf16);
#  5. the update benches (bench/update.py, --levers, bench/seeds.py, bench/sb3.py);
#  6. the per-step costs of every paper suite (bench/cost.py: a failed configuration is
#     one line, the others still measured) into $OUT/costs.json with the date, device,
#     driver and torch version, and the GPU-hours of each paper suite and the whole grid
#     from them (bench/suites.py).
# MMBENCH_CHECK_STEPS="3 6": only those steps (after 0 and 1), e.g. a second try at what
# failed. The CUDA branches no CPU test reaches, and the step that runs each:
#   mmbench.agent.pick_device choosing CUDA ........................ 2, 3, 4, 5, 6
#   train.continue_global_stream's CUDA generator, write_cost on CUDA  2, 3 (train)
#   fused Adam (train.adam's default) on CUDA ...................... 2, 3, 4, 5
#   bf16 autocast on CUDA .......................................... 4 (bf16 on), 5 (--levers)
#   StackedTrainers (vmapped seeds) on CUDA ........................ 2, 5 (bench/seeds.py)
#   load_torch(map_location=CUDA): a checkpoint loaded onto the GPU  3 (evaluate --device cuda)
#   a CUDA checkpoint loaded onto the CPU (map_location="cpu") ..... 3 (evaluate --device cpu)
#   EGL on NVIDIA's vendor library ................................. 1 (probe), 3, 4, 6
#   SDPA kernels on CUDA, fp32 and bf16 ............................ 4
#   the GPU line of the cost estimate (costs.json "cuda") .......... 6 (bench/suites.py)
# Not reached by the check: train_seeds(stack=None) choosing the stack on CUDA (`mmbench
# train --seeds`), Ray placing runs on GPUs (`--backend ray`), and a CUDA snapshot resumed
# on a CPU node (tests/test_resume_device.py simulates it on the CPU).
set -uo pipefail
cd "$(dirname "$0")/.."
dev=${1:-cuda}
quick=${2:-}
out=${OUT:-/tmp/device-check}
carry=${MMBENCH_CARRY_DIR:-$PWD}      # where .whl and .gl are (the device: the tree)
site=${MMBENCH_SITE:-/tmp/device-check-site}
only=${MMBENCH_CHECK_STEPS:-}
mkdir -p "$out"
reps=5 shapes=32x64,32x256,84x256,128x256 size=84 batch=256 fsize=128 fpoints=1024
loop_tasks=pendulum-av,mujoco/Hopper-v5,fetch/Slide-v4 loop_steps=300
suites="suites/mujoco.toml suites/fetch.toml suites/pendulum-ablation-paper.toml
  suites/pendulum-stochastic-paper.toml"
updates=3
threads=2 seeds=1,2,5 seed_steps=30 scale=1
plans=(python3 bench/suites.py)  # the GPU-hours of the paper suites and the whole grid
if [ -n "$quick" ]; then  # every step at toy shapes, one torch thread (2 shared cores:
  # two processes of 2 threads each slow each other 10x), limits x3 (a loaded CI machine)
  reps=1 shapes=32x64 size=24 batch=16 fsize=24 fpoints=32
  loop_tasks=pendulum-av,mujoco/Hopper-v5 loop_steps=60 suites=suites/quickstart.toml
  updates=1 threads=1 seeds=1,2 seed_steps=5 scale=3
  plans=(python3 -m mmbench.cli run suites/quickstart.toml --dry-run)  # every suite's: a
  # minute on 2 shared cores
  export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
  # step 2 runs one of the nine stack-against-alone cases (concat, state critic): on a CPU
  # the suite runs all nine itself (tests/test_seedstack.py); here the step is what is tested
  t=tests/test_seedstack.py::test_seed_k_in_a_stack_updates_as_it_would_alone
  # (and without the hypothesis plugin: 1.3 s of imports the test does not use)
  export PYTEST_ADDOPTS="${PYTEST_ADDOPTS:+$PYTEST_ADDOPTS }--deselect $t[concat-latent \
--deselect $t[metricmm --deselect $t[amdf --deselect $t[coral --deselect $t[gmc \
--deselect $t[linearcomb -p no:hypothesispytest"
fi
log=$out/device-check.txt
: > "$log"
say() { echo "$*" | tee -a "$log"; }
limits=0
step() {  # step N SECONDS CMD...: run (unless MMBENCH_CHECK_STEPS leaves N out), log, go on
  local n=$1 limit=$(($2 * scale)) t0=$SECONDS rc
  shift 2
  limits=$((limits + limit))
  if [ -n "$only" ] && [ "$n" != 1 ] && [[ " $only " != *" $n "* ]]; then return 0; fi
  say "## $n. $* (limit ${limit} s)"
  timeout "$limit" "$@" 2>&1 | grep --line-buffered -v -i "warn" | tee -a "$log"
  rc=${PIPESTATUS[0]}
  say "## rc $rc ($((SECONDS - t0)) s)"
  return "$rc"
}
gl_step() {  # gl_step N SECONDS CMD...: a rendering step: one line instead without OpenGL
  if [[ "$gl" != ok* ]]; then
    limits=$((limits + $2 * scale))
    if [ -z "$only" ] || [[ " $only " == *" $1 "* ]]; then
      say "## $1. skipped (it renders, and OpenGL $gl): ${*:3}"
    fi
    return 0
  fi
  step "$@"
}

# 0. the carry: GL loaders, the vendor file, the wheels (timed, limited)
t0=$SECONDS
if [ -d "$carry/.gl" ] && compgen -G "$carry/.gl/*.deb" >/dev/null; then
  if [ "$dev" = cuda ] && [ "$(id -u)" = 0 ] && [ -z "${MMBENCH_GL_ROOT:-}" ]; then
    glroot=/  # the device tool's recipe (the loaders only: other packages go elsewhere)
  else
    glroot=${MMBENCH_GL_ROOT:-/tmp/device-check-gl}
  fi
  mkdir -p "$glroot"
  # shellcheck disable=SC2016  # expanded by the inner shell
  timeout $((10 * scale)) bash -c 'for f in "$1"/.gl/*.deb; do dpkg -x "$f" "$2" || exit; done
    [ "$2" != / ] || ldconfig' _ "$carry" "$glroot" || say "## 0. unpacking .gl failed (above)"
  if [ "$glroot" != / ]; then
    export LD_LIBRARY_PATH=$glroot/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
  fi
  say "## 0. .gl: $(ls "$carry"/.gl/*.deb | wc -l) loader .debs unpacked into $glroot"
else
  say "## 0. no .gl carried: the machine's own OpenGL loaders"
fi
nv=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
if [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ] && [ -f "$nv" ] \
   && ! compgen -G "/usr/share/glvnd/egl_vendor.d/*.json" >/dev/null; then
  export __EGL_VENDOR_LIBRARY_FILENAMES=$nv  # no vendor installed: NVIDIA's, by name
  vk=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  [ -f "$vk" ] && export VK_DRIVER_FILES=$vk
fi
[ -d /usr/local/nvidia/lib64 ] && export LD_LIBRARY_PATH=${LD_LIBRARY_PATH:+$LD_LIBRARY_PATH:}/usr/local/nvidia/lib64
say "## 0. EGL vendor files: ${__EGL_VENDOR_LIBRARY_FILENAMES:-as the GL loader finds them}"
limits=$((limits + (10 + 30) * scale))  # .gl and the wheels
if compgen -G "$carry/.whl/*.whl" >/dev/null; then
  rm -rf "$site"
  t1=$SECONDS
  # shellcheck disable=SC2046
  if timeout $((30 * scale)) python3 -m pip install -q --no-index --no-deps --no-compile \
      --no-cache-dir --upgrade --target "$site" "$carry"/.whl/*.whl 2>&1 | tee -a "$log"; then
    export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH}
    say "## 0. $(ls "$carry"/.whl/*.whl | wc -l) carried wheels installed into $site in" \
        "$((SECONDS - t1)) s (limit $((30 * scale)) s)"
  else
    say "## 0. installing the carried wheels failed or took over $((30 * scale)) s (above)"
  fi
else
  say "## 0. no .whl carried: the machine's own packages"
fi
say "## 0. done in $((SECONDS - t0)) s"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
export MUJOCO_GL=${MUJOCO_GL:-egl}
# a copy of the cost table: the check writes the device's costs there, never in the tree
export MMBENCH_COSTS=$out/costs.json
cp mmbench/suite/costs.json "$MMBENCH_COSTS"
glfile=$(mktemp)
# 1. (its failure stops the check: every later step would fail the same way)
if ! step 1 25 python3 bench/device_loop.py env --device "$dev" --gl-file "$glfile" \
    --gl-timeout $((12 * scale)); then
  say "device check stopped at step 1 (above): nothing later could run"
  rm -f "$glfile"
  exit 3
fi
gl=$(cat "$glfile" 2>/dev/null || echo "no: the probe wrote nothing")
rm -f "$glfile"
# 2.
export MMBENCH_TEST_DEVICE=$dev
step 2 40 env NVIDIA_TF32_OVERRIDE=0 python3 -m pytest -q -p no:cacheprovider \
  tests/test_seedstack.py -k "updates_as_it_would_alone"
# 3. (its rendered tasks skip themselves without OpenGL, one line each)
step 3 100 env NVIDIA_TF32_OVERRIDE=0 python3 bench/device_loop.py loop --device "$dev" \
  --tasks "$loop_tasks" --steps $loop_steps --out "$out/loop" --gl "$gl"
# 4.
gl_step 4 40 python3 bench/device_loop.py update --device "$dev" --task fetch/Slide-v4 \
  --size $fsize --points $fpoints --batch $batch --repeats $reps
gl_step 4 20 python3 bench/device_loop.py update --device "$dev" --task mujoco/Hopper-v5 \
  --size $size --batch $batch --repeats $reps
# 5.
step 5 15 python3 bench/update.py --device "$dev" --size $size --batch $batch --repeats $reps
step 5 15 python3 bench/update.py --levers --device "$dev" --size $size --batch $batch \
  --repeats $reps --levers-only "adam foreach,next_obs with autograd,bf16"
step 5 20 python3 bench/seeds.py --device "$dev" --seeds $seeds --steps $seed_steps \
  --repeats $reps
step 5 25 python3 bench/sb3.py --device "$dev" --threads $threads --repeats $reps \
  --shapes $shapes --also "train.adam=foreach train.next_no_grad=false"
# 6.
machine=$dev; [ "$dev" = cpu ] && machine=cpu-dry-run
# shellcheck disable=SC2086  # $suites is a list of paths
step 6 55 python3 bench/cost.py $suites --device "$dev" --machine "$machine" \
  --updates $updates
step 6 25 "${plans[@]}"
rm -rf "$out/loop"  # run folders: not worth carrying back
say "device check done: $log, cost table $MMBENCH_COSTS; step limits $limits s in all"
