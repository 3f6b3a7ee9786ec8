#!/usr/bin/env bash
# The GPU proof of issue 23 (Deliver 6), one command: install, generate the lite data, time the
# whole pipeline at 480x640 (ycbv R50 presets and lite, fp16, 6 instances per frame; goal >= 60
# FPS), train step 2 with the paper's direct (RT) head for a wall-clock budget with fp16 autocast
# (probe-sized iterations), print its learning curve (median rotation error per object on
# held-out frames with GT masks, per kept checkpoint) and the final rotation errors, evaluate it
# (uni6d evaluate --oracle masks) and bring back the fp16 inference copy and the log under $OUT.
#
# The device tool's command (the tool sets $OUT; timeout_s 600; carry [".whl"]: the packages that
# machine lacks, trimesh, pycocotools and pybullet, made here by benchmarks/gpu/prepare_wheels.sh):
#
#   bash benchmarks/gpu/gpu_check.sh
#
# A device command ends at 600 s, so the stages share BUDGET_S and training gets what the others
# leave (about 5 minutes; the install stage builds pybullet from source there first). For the
# full 8 minutes of training, split it over two calls on the machine while it is still warm
# (WORK is git-ignored and stays): STAGES="install synth train curve export" TRAIN_S=480, then
# STAGES="install synth fps eval" (synth finds its data complete).
#
# On the CPU, the same stages on the tiny presets and data in about a minute (what
# tests/test_gpu_check.py runs):
#
#   OUT=/tmp/gpu_out bash benchmarks/gpu/gpu_check.sh --tiny --skip-install
#
# Options: --tiny (or TINY=1): the CPU mode; --skip-install: use ./.venv as it is.
# Environment (defaults: full mode / tiny mode):
#   OUT       where the results go (required): gpu_check.log, report.md, curve.json, fps.md,
#             eval_tables.md and pose_direct_fp16.pth (in 15 MiB parts .part00, .part01, ... when
#             larger, as the device tool brings back files of at most 16 MiB:
#             cat pose_direct_fp16.pth.part* > pose_direct_fp16.pth)
#   BUDGET_S  wall-clock seconds for the whole script (560 / 480): a device command is killed at
#             600 s, so the script ends on its own before and brings back what it has
#   TRAIN_S   cap on the training stage, probe included (480 / 12); it gets less when the earlier
#             stages leave less (the stages after it keep AFTER_TRAIN_S, 110 / 60)
#   TRAIN_SLACK_S  how far the run may overrun TRAIN_S before it is killed (30 / 120: on a CPU the
#             run's MIN_ITERS steps and start-up may take far longer than its probe said when
#             other work shares the cores; the tiny mode checks the wiring, not the speed)
#   BATCH     frames per training step (64 / 2); WORKERS: loader workers (nproc - 2 / 0)
#   WORK      scratch folder, relative to the repository root (outputs/gpu_check, git-ignored)
#   WHEELS    folder of wheels (or sdists) installed with --no-index when the machine's own
#             python3 already has a CUDA torch (.whl)
#   STAGES    the stages to run, in order (install synth fps train curve eval export)
#   PY        a python that has the package and its dependencies (skips the detection below)
# Every stage prints its wall time; a failed or timed-out stage stops the script (set -euo
# pipefail) and the exit trap still writes what exists under $OUT.
set -euo pipefail

TINY=${TINY:-0}
SKIP_INSTALL=0
for arg in "$@"; do
    case "$arg" in
    --tiny) TINY=1 ;;
    --skip-install) SKIP_INSTALL=1 ;;
    -h | --help)
        sed -n '2,/^set -euo/p' "$0" | sed '$d'
        exit 0
        ;;
    *)
        echo "gpu_check.sh: unknown argument $arg (--tiny, --skip-install)" >&2
        exit 2
        ;;
    esac
done

if [ -z "${_GPU_CHECK_INNER:-}" ]; then # run once more under tee, so that $OUT/gpu_check.log is the whole output
    : "${OUT:?set OUT to the folder the results go to}"
    mkdir -p "$OUT"
    OUT=$(cd "$OUT" && pwd) # the inner run works from the repository root
    export OUT
    _GPU_CHECK_INNER=1 PYTHONUNBUFFERED=1 bash "$0" "$@" 2>&1 | tee "$OUT/gpu_check.log"
    exit "${PIPESTATUS[0]}"
fi

cd "$(dirname "$0")/../.."
T0=$(date +%s)
WORK=${WORK:-outputs/gpu_check}
WHEELS=${WHEELS:-.whl}
CORES=$(nproc)
if [ "$TINY" = 1 ]; then
    BUDGET_S=${BUDGET_S:-480} TRAIN_S=${TRAIN_S:-12} AFTER_TRAIN_S=${AFTER_TRAIN_S:-60} TRAIN_SLACK_S=${TRAIN_SLACK_S:-120}
    BATCH=${BATCH:-2} WORKERS=${WORKERS:-0} DEVICE=cpu PRECISION=fp32
    SYNTH=tiny PRESET=tiny PAIRS="tiny:tiny" FPS_FRAMES=2 FPS_WARMUP=1 PROBE_ITERS=2 MIN_ITERS=8 CURVE_POINTS=2
    EVAL_FRAMES=3 CURVE_FRAMES=3 SYNTH_WORKERS=1
else
    BUDGET_S=${BUDGET_S:-560} TRAIN_S=${TRAIN_S:-480} AFTER_TRAIN_S=${AFTER_TRAIN_S:-110} TRAIN_SLACK_S=${TRAIN_SLACK_S:-30}
    BATCH=${BATCH:-64} WORKERS=${WORKERS:-$((CORES > 2 ? CORES - 2 : 0))} DEVICE=cuda PRECISION=fp16
    SYNTH=lite PRESET=lite PAIRS="ycbv:ycbv lite:lite" FPS_FRAMES=50 FPS_WARMUP=10 PROBE_ITERS=16 MIN_ITERS=50 CURVE_POINTS=8
    EVAL_FRAMES=100 CURVE_FRAMES=24 SYNTH_WORKERS=$CORES
fi
STAGES=${STAGES:-install synth fps train curve eval export}
DEADLINE=$((T0 + BUDGET_S))
DATA=$WORK/data_$SYNTH
RUN=$WORK/train
EXPORTED=$WORK/pose_direct_fp16.pth
PY=${PY:-}
RUNPY=()
case "$WORK" in
/*) SITE=$WORK/site ;;
*) SITE=$PWD/$WORK/site ;;
esac
mkdir -p "$WORK"
: >"$WORK/stages.tsv"

left() { echo $((DEADLINE - $(date +%s))); }

# stage NAME SECONDS CMD...: CMD under a time limit, its wall time printed and recorded
stage() {
    local name=$1 limit=$2 start rc=0
    shift 2
    if [ "$limit" -le 0 ]; then
        echo "== $name: no time left (budget ${BUDGET_S} s)"
        printf '%s\t%s\t%s\n' "$name" "-" "no time left" >>"$WORK/stages.tsv"
        exit 124
    fi
    start=$(date +%s)
    echo "== $name: start at t+$((start - T0)) s (limit ${limit} s)"
    timeout --signal=TERM --kill-after=15 "$limit" "$@" || rc=$?
    local took=$(($(date +%s) - start))
    if [ "$rc" = 0 ]; then
        echo "== $name: done in ${took} s"
        printf '%s\t%s\t%s\n' "$name" "$took" "ok" >>"$WORK/stages.tsv"
        return 0
    fi
    local why="failed (exit $rc)"
    [ "$rc" = 124 ] || [ "$rc" = 137 ] && why="ran out of time (limit ${limit} s)"
    echo "== $name: $why after ${took} s"
    printf '%s\t%s\t%s\n' "$name" "$took" "$why" >>"$WORK/stages.tsv"
    exit "$rc"
}

# the python that has torch and the package: $PY; else ./.venv; else a CUDA torch already in python3 (the
# device image, no package registry: the rest from $WHEELS); else `make install`
install() {
    if [ -n "$PY" ]; then
        : # given (the test gives its own interpreter)
    elif [ -x .venv/bin/python ] && { [ "$SKIP_INSTALL" = 1 ] || .venv/bin/python -c "import uni6d" 2>/dev/null; }; then
        PY=.venv/bin/python
    elif command -v python3 >/dev/null && python3 -c "import torch, sys; sys.exit(not torch.cuda.is_available())" 2>/dev/null; then
        PY=python3
        runpy
        # installed once into WORK, which a second call on the machine still warm finds again
        if ! "${RUNPY[@]}" -c "import trimesh, pycocotools, pybullet" 2>/dev/null && compgen -G "$WHEELS/*" >/dev/null; then
            python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-cache-dir --target "$SITE" \
                "$WHEELS"/*
        fi
    else
        make install
        PY=.venv/bin/python
    fi
    runpy
    echo "python: ${RUNPY[*]}"
    "${RUNPY[@]}" -c "
import importlib, sys
import torch
need = ['numpy', 'scipy', 'torchvision', 'cv2', 'trimesh', 'yaml', 'tqdm', 'matplotlib', 'pybullet', 'pycocotools',
        'tensorboard', 'uni6d']
missing = []
for name in need:
    try:
        importlib.import_module(name)
    except ImportError as exc:
        missing.append(f'{name} ({exc})')
print(f'torch {torch.__version__}, CUDA available: {torch.cuda.is_available()}',
      f'({torch.cuda.get_device_name(0)})' if torch.cuda.is_available() else '')
if missing:
    sys.exit('missing packages: ' + '; '.join(missing) + ' -- carry them as wheels in $WHEELS (carry [\"$WHEELS\"])')
if '$DEVICE' == 'cuda' and not torch.cuda.is_available():
    sys.exit('the full mode trains and times on CUDA, and this python sees no GPU: run --tiny on a CPU')
"
}

# the python command line: python3 without the package installed also gets the carried wheels
# and src/ on its path (an array, so that `timeout` runs it)
runpy() {
    if [ "$PY" = python3 ]; then
        RUNPY=(env "PYTHONPATH=$SITE:$PWD/src${PYTHONPATH:+:$PYTHONPATH}" python3)
    else
        RUNPY=("$PY")
    fi
}

# what exists goes under $OUT, whatever stopped the script
collect() {
    local rc=$?
    set +e
    trap - EXIT
    echo "== collect (exit $rc at t+$(($(date +%s) - T0)) s)"
    if [ ! -f "$EXPORTED" ] && [ "${#RUNPY[@]}" -gt 0 ] && { [ -f "$RUN/run/final.pth" ] || [ -f "$RUN/run/last.pth" ]; }; then
        timeout 60 "${RUNPY[@]}" benchmarks/gpu/train_direct_head.py export \
            --out "$RUN" --dst "$EXPORTED"
    fi
    [ -f "$RUN/curve.json" ] && cp "$RUN/curve.json" "$OUT/"
    [ -f "$WORK/fps.md" ] && cp "$WORK/fps.md" "$OUT/"
    [ -f "$WORK/eval/tables.md" ] && cp "$WORK/eval/tables.md" "$OUT/eval_tables.md"
    if [ -f "$EXPORTED" ]; then
        if [ "$(stat -c %s "$EXPORTED")" -gt $((15 * 1024 * 1024)) ]; then
            split -b 15M -d "$EXPORTED" "$OUT/$(basename "$EXPORTED").part"
        else
            cp "$EXPORTED" "$OUT/"
        fi
    fi
    {
        echo "# GPU check ($(date -u +%F), $([ "$TINY" = 1 ] && echo tiny CPU mode || echo full mode), exit $rc)"
        echo
        echo "| stage | wall s | result |"
        echo "|---|---:|---|"
        awk -F'\t' '{printf "| %s | %s | %s |\n", $1, $2, $3}' "$WORK/stages.tsv"
        echo "| total | $(($(date +%s) - T0)) | |"
        for f in "$RUN/curve.md" "$WORK/eval/tables.md" "$WORK/fps.md"; do
            [ -f "$f" ] && {
                echo
                cat "$f"
            }
        done
    } >"$OUT/report.md"
    cat "$OUT/report.md"
    echo "== results in $OUT: $(ls "$OUT" | tr '\n' ' ')"
    exit "$rc"
}
trap collect EXIT

echo "gpu_check: $([ "$TINY" = 1 ] && echo tiny || echo full) mode, budget ${BUDGET_S} s, $CORES cores, stages: $STAGES"
for s in $STAGES; do
    case "$s" in
    install)
        # a shell function, so not under `timeout`: it installs from local files only and is short
        start=$(date +%s)
        echo "== install: start at t+$((start - T0)) s"
        install
        echo "== install: done in $(($(date +%s) - start)) s"
        printf '%s\t%s\t%s\n' install "$(($(date +%s) - start))" ok >>"$WORK/stages.tsv"
        ;;
    synth)
        # an existing complete dataset is kept (uni6d synth resumes or finds it done), so a second call
        # on a machine still warm skips the generation
        stage synth "$(left)" "${RUNPY[@]}" -m uni6d synth --preset "$SYNTH" --out "$DATA" --workers "$SYNTH_WORKERS"
        ;;
    fps)
        # shellcheck disable=SC2086  # PAIRS is a list
        stage fps "$(left)" "${RUNPY[@]}" benchmarks/gpu/pipeline_fps.py --data "$DATA" --pairs $PAIRS \
            --frames "$FPS_FRAMES" --warmup "$FPS_WARMUP" --device "$DEVICE" --precision "$PRECISION" --instances 6 \
            --write "$WORK/fps.md"
        ;;
    train)
        budget=$(($(left) - AFTER_TRAIN_S))
        budget=$((budget < TRAIN_S ? budget : TRAIN_S))
        rm -rf "$RUN" "$EXPORTED"
        # the run may overrun its budget by a step or a checkpoint; the limit is the hard stop
        stage train "$((budget + TRAIN_SLACK_S < $(left) ? budget + TRAIN_SLACK_S : $(left)))" "${RUNPY[@]}" \
            benchmarks/gpu/train_direct_head.py train --data "$DATA" --out "$RUN" --preset "$PRESET" \
            --budget-s "$budget" --probe-iters "$PROBE_ITERS" --min-iters "$MIN_ITERS" --batch-size "$BATCH" --workers "$WORKERS" \
            --device "$DEVICE" --curve-points "$CURVE_POINTS"
        ;;
    curve)
        stage curve "$(left)" "${RUNPY[@]}" benchmarks/gpu/train_direct_head.py curve --data "$DATA" --out "$RUN" \
            --eval-frames "$CURVE_FRAMES" --device "$DEVICE"
        ;;
    eval)
        ckpt=$RUN/run/final.pth
        [ -f "$ckpt" ] || ckpt=$RUN/run/last.pth
        stage eval "$(left)" "${RUNPY[@]}" -m uni6d evaluate --step pose --checkpoint "$ckpt" --oracle masks \
            --data "$DATA" --split test --max-frames "$EVAL_FRAMES" --device "$DEVICE" --out "$WORK/eval"
        ;;
    export)
        stage export "$(left)" "${RUNPY[@]}" benchmarks/gpu/train_direct_head.py export --out "$RUN" --dst "$EXPORTED"
        ;;
    *)
        echo "gpu_check.sh: unknown stage $s in STAGES (install synth fps train curve eval export)" >&2
        exit 2
        ;;
    esac
done
echo "gpu_check: all stages done in $(($(date +%s) - T0)) s"
