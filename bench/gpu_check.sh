#!/usr/bin/env bash
# The prepared GPU check (bench/README.md, "GPU check"). Two halves:
#
#   bash bench/gpu_check.sh prep            # here: a CPU machine with PyPI, Open3D and the project's venv
#   bash bench/gpu_check.sh run [1|2|all]   # there: the GPU box, from the repository root, .gpu_check/ carried
#   bash bench/gpu_check.sh run --dry-run   # prints what `run` would install and run, runs nothing
#   bash bench/gpu_check.sh run --cpu       # the same Python entries on the CPU, small (a smoke test, not the check)
#
# prep fills the git-ignored .gpu_check/ (at most 60 MiB: what a device call can carry):
#   wheels/  the pure-Python wheels a GPU box with torch and Lightning typically lacks (Hydra, OmegaConf,
#            ANTLR, pytest and its helpers, tqdm). Open3D is not carried: its smallest py3.12 wheel
#            (open3d-cpu 0.20.0, manylinux_2_35) is 100 MB. Without an Open3D on the box the check leaves out
#            what needs it: the pipeline runs with MLF off (surface=null: labels are the filtered depths).
#   data/    the built-in synthetic data, small (GEN below), generated here (the generator ray-casts with Open3D)
#   tiny/    the tests' tiny dataset (tests/support.py::tiny_generator), for the tests' fixture without Open3D
# run installs the missing wheels into /tmp/site (pip install --no-index --no-deps --target), puts
# src:/tmp/site on PYTHONPATH and runs at most two commands of at most 7 minutes each:
#   1  GPU tests (pytest -m gpu); train-step timings fp32 / bf16 at batch 16; 1600x1200 inference (5 levels,
#      4 sources) fp32 / bf16 with peak CUDA memory; the feature cache's size on this GPU
#   2  a short pipeline, trainer=gpu pseudo=gpu, on data/ (a few steps per stage)
# and prints one summary table. Log and summary go to $OUT if set, else .gpu_check/out/.
set -uo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT" || exit 1
DIR=.gpu_check
BUDGET_MIB=60
LIMIT_S=420 # 7 minutes a command
SITE=/tmp/site
# The synthetic data of the check: 2 training scans, 1 held-out, 1 test, 10 views, 2 lights, 128x96 (HR 256x192).
GEN=(
  "data.generator.train_scans=[1,2]" "data.generator.val_scans=[3]" "data.generator.test_scans=[4]"
  data.generator.n_views=10 data.generator.n_pair_sources=6 data.generator.n_lights=2 data.generator.test_light=1
)
# module to import : wheel to install when it is missing (all pure Python: any Python 3, any platform)
WHEELS=(
  "hydra:hydra_core-1.3.8-py3-none-any.whl"
  "omegaconf:omegaconf-2.3.1-py3-none-any.whl"
  "antlr4:antlr4_python3_runtime-4.9.3-py3-none-any.whl"
  "pytest:pytest-9.2.0-py3-none-any.whl"
  "pluggy:pluggy-1.7.0-py3-none-any.whl"
  "iniconfig:iniconfig-2.3.1-py3-none-any.whl"
  "pygments:pygments-*-py3-none-any.whl"
  "tqdm:tqdm-4.70.2-py3-none-any.whl"
)
# what the project imports and the check cannot carry (the box must have them)
NEEDED=(torch lightning torchmetrics numpy scipy cv2 matplotlib yaml packaging)

die() {
  echo "gpu_check: $*" >&2
  exit 1
}

prep() {
  local py=${PYTHON:-python3}
  local platforms=(--python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64)
  mkdir -p "$DIR/wheels" || die "cannot create $DIR"
  echo "== wheels into $DIR/wheels"
  "$py" -m pip download -q --no-deps --only-binary=:all: "${platforms[@]}" -d "$DIR/wheels" \
    hydra-core==1.3.8 omegaconf==2.3.1 pytest==9.2.0 pluggy==1.7.0 iniconfig==2.3.1 'pygments>=2.7,<3' \
    tqdm==4.70.2 || die "pip download failed"
  # PyPI has antlr4-python3-runtime 4.9.3 (the version omegaconf 2.3 needs) only as a source archive: build
  # its wheel here (pure Python: py3-none-any, the same on the box)
  "$py" -m pip wheel -q --no-deps -w "$DIR/wheels" antlr4-python3-runtime==4.9.3 || die "building the antlr4 wheel failed"
  local entry
  for entry in "${WHEELS[@]}"; do
    compgen -G "$DIR/wheels/${entry#*:}" >/dev/null || die "missing wheel ${entry#*:}"
  done
  echo "== synthetic data into $DIR/data"
  local tmp
  tmp=$(mktemp -d)
  PYTHONPATH=src${PYTHONPATH:+:$PYTHONPATH} "$py" run.py task=generate "data.root=$ROOT/$DIR/data" "${GEN[@]}" \
    "hydra.run.dir=$tmp" || die "generating the data failed"
  echo "== the tests' tiny dataset into $DIR/tiny"
  PYTHONPATH=src:tests${PYTHONPATH:+:$PYTHONPATH} "$py" -c "
from support import tiny_generator
from mvsself.data.synthetic import generate_dataset
generate_dataset('$DIR/tiny', tiny_generator(), progress=False)" || die "generating the tiny dataset failed"
  rm -rf "$tmp" "$DIR/data/.synthetic.lock" "$DIR/tiny/.synthetic.lock"
  local mib
  mib=$(du -sm "$DIR" | cut -f1)
  du -sh "$DIR"/* | sed 's/^/   /'
  ((mib < BUDGET_MIB)) || die "$DIR is $mib MiB, more than the $BUDGET_MIB MiB a device call carries"
  echo "prep done: $DIR is $mib MiB (Open3D not carried: see the header of bench/gpu_check.sh)"
}

# ------------------------------------------------------------------------------------------- run
DRY=0
CPU=0
PHASE=all
OUTDIR=
LOG=
PY=${PYTHON:-python}

say() { echo "$*" | tee -a "$LOG"; }

# run_step NAME COMMAND...: runs it under the time limit (or prints it), logs its output, records a summary row
ROWS=()
run_step() {
  local name=$1
  shift
  if ((DRY)); then
    echo "  [$name] $*"
    return 0
  fi
  say "== $name: $*"
  local start=$SECONDS status
  timeout --kill-after=10 "$LIMIT_S" "$@" 2>&1 | tee -a "$LOG" >"$OUTDIR/$name.out"
  status=${PIPESTATUS[0]}
  local word=ok
  ((status == 0)) || word="FAILED ($status)"
  ((status == 124 || status == 137)) && word="TIMED OUT (${LIMIT_S} s)"
  ROWS+=("$name|$word|$((SECONDS - start))")
  return "$status"
}

install_wheels() {
  local entry module wheel found missing=()
  for entry in "${WHEELS[@]}"; do
    module=${entry%%:*}
    wheel=${entry#*:}
    PYTHONPATH=src "$PY" -c "import $module" 2>/dev/null && continue
    found=$(compgen -G "$DIR/wheels/$wheel" | head -1)
    [[ -n $found ]] || ((DRY)) || die "this box lacks $module and $DIR/wheels has no $wheel: run prep (and carry $DIR)"
    missing+=("${found:-$DIR/wheels/$wheel}")
  done
  if ((${#missing[@]} == 0)); then
    say "wheels: every carried module is on this box already"
    return 0
  fi
  if ((DRY)); then
    echo "  [install] $PY -m pip install --no-index --no-deps --target $SITE ${missing[*]}"
    return 0
  fi
  say "wheels: installing ${missing[*]##*/} into $SITE"
  if "$PY" -m pip --version >/dev/null 2>&1; then
    "$PY" -m pip install -q --no-index --no-deps --target "$SITE" "${missing[@]}" >>"$LOG" 2>&1 || die "pip install failed"
  else # no pip: a pure-Python wheel is a zip of the installed files
    for wheel in "${missing[@]}"; do "$PY" -m zipfile -e "$wheel" "$SITE" || die "unpacking $wheel failed"; done
  fi
}

summary() {
  local file=$OUTDIR/summary.md
  {
    echo "| check | status | seconds | result |"
    echo "|---|---|---|---|"
    local row name status seconds result
    for row in "${ROWS[@]}"; do
      IFS='|' read -r name status seconds <<<"$row"
      case $name in
      gpu_tests) result=$(grep -E "passed|failed|error|skipped" "$OUTDIR/$name.out" | tail -1) ;;
      train_b16 | infer_1600x1200) # bench_backbone's rows: workload, variant, wall med, wall min, cpu min, peak MiB
        result=$(grep -E "^(train|infer) [0-9]" "$OUTDIR/$name.out" | grep -v "diff" |
          awk '{printf "%s %s s (median), peak %s MiB; ", $(NF-4), $(NF-3), $NF}')
        ;;
      feature_cache) result=$(tail -1 "$OUTDIR/$name.out") ;;
      pipeline) result=$(grep -E "^(iter1|init)/(pcd/overall|depth/abs_err)" "$OUTDIR/metrics.txt" 2>/dev/null | tr '\n' ' ') ;;
      *) result= ;;
      esac
      echo "| $name | $status | $seconds | ${result:-see $name.out} |"
    done
  } >"$file"
  say ""
  tee -a "$LOG" <"$file"
  say "log: $LOG, summary: $file"
}

run() {
  local arg
  for arg in "$@"; do
    case $arg in
    --dry-run) DRY=1 ;;
    --cpu) CPU=1 ;;
    1 | 2 | all) PHASE=$arg ;;
    *) die "unknown argument $arg (run [1|2|all] [--dry-run] [--cpu])" ;;
    esac
  done
  OUTDIR=${OUT:-$ROOT/$DIR/out}
  mkdir -p "$OUTDIR" || die "cannot write $OUTDIR"
  LOG=$OUTDIR/gpu_check.log
  ((DRY)) && LOG=/dev/null
  local data=$ROOT/$DIR/data
  [[ -d $data && -d $DIR/tiny ]] || ((DRY)) || die "no $DIR/data or $DIR/tiny: run 'bash bench/gpu_check.sh prep' first (and carry $DIR)"
  install_wheels
  export PYTHONPATH=$ROOT/src:$SITE${PYTHONPATH:+:$PYTHONPATH}
  export MVSSELF_TINY_SYNTHETIC=$ROOT/$DIR/tiny
  local missing=() module
  for module in "${NEEDED[@]}" hydra omegaconf; do
    "$PY" -c "import $module" 2>/dev/null || missing+=("$module")
  done
  ((${#missing[@]} == 0)) || ((DRY)) || die "this box lacks ${missing[*]}: the check needs them (bench/README.md)"
  local open3d=1
  "$PY" -c "import open3d" 2>/dev/null || open3d=0
  local device=cuda trainer=gpu batch=16 sizes=1600x1200/5 repeats=5 steps=(trainer.max_epochs=4) bf16=--bf16
  if ((CPU)); then # the same entries, small, on the CPU: proves they run, measures nothing
    # (bf16 training without the CPU's bf16 units takes minutes a step: fp32 only)
    device=cpu trainer=cpu batch=2 sizes=160x128/2 repeats=1 bf16=
    steps=(trainer.max_steps=4 trainer.val_check_interval=2 pseudo.callback.labeler.surface.depth=8)
    export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
  fi
  ((DRY)) || {
    say "gpu_check run: phase $PHASE, device $device, python $("$PY" -c 'import sys; print(sys.version.split()[0])'), open3d $open3d"
    "$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.get_device_name() if torch.cuda.is_available() else 'no GPU')" 2>&1 | tee -a "$LOG"
  }
  ((DRY)) && echo "commands (each under timeout $LIMIT_S s, PYTHONPATH=$PYTHONPATH):"
  if [[ $PHASE == 1 || $PHASE == all ]]; then
    run_step gpu_tests "$PY" -m pytest -q -m gpu -p no:cacheprovider tests
    run_step train_b16 "$PY" bench/bench_backbone.py --device "$device" --only train --batch "$batch" \
      --variants default $bf16 --repeats "$repeats" --data "$data/test/scan4"
    run_step infer_1600x1200 "$PY" bench/bench_backbone.py --device "$device" --sizes "$sizes" --sources 4 \
      --variants default $bf16 --repeats 1 --data "$data/test/scan4"
    run_step feature_cache "$PY" -c "from mvsself.models.batch import feature_cache_bytes as f; print(f'feature cache on $device: {f(\"$device\") / 2**30:.1f} GiB')"
  fi
  if [[ $PHASE == 2 || $PHASE == all ]]; then
    local mlf=()
    ((open3d)) || mlf=(pseudo.callback.labeler.surface=null) # no Open3D here: no Poisson, no ray casting
    run_step pipeline "$PY" run.py task=pipeline "trainer=$trainer" pseudo=gpu "data.root=$data" "${GEN[@]}" \
      data.batch_size="$batch" "${steps[@]}" pseudo.rounds=1 pseudo.epochs_per_round=1 pseudo.batches_per_epoch=5 \
      "${mlf[@]}" "hydra.run.dir=$OUTDIR/pipeline"
    ((DRY)) || "$PY" -c "
import json, sys
metrics = json.load(open('$OUTDIR/pipeline/metrics.json'))
print('\n'.join(f'{k} {v:.4g}' for k, v in sorted(metrics.items()) if isinstance(v, (int, float))))" >"$OUTDIR/metrics.txt" 2>/dev/null
  fi
  ((DRY)) || summary
}

case ${1:-} in
prep) prep ;;
run)
  shift
  run "$@"
  ;;
*) die "usage: bash bench/gpu_check.sh prep | run [1|2|all] [--dry-run] [--cpu]" ;;
esac
