#!/usr/bin/env bash
# DICC on one CUDA GPU: the `dicc bench` table in fp32 (cuDNN's default TF32 convs) and bf16,
# eager (DICC with its default lite Matching Net, dicc-unet with dicc 0.1's, the user-facing call
# of dicc.load_pretrained and the peers), then the fastest path under torch.compile with CUDA
# graphs, at 384x1280 and 540x960 with D = 192. A few minutes on an H100. Results (JSON,
# Markdown, logs) go to $OUT.
#
#   bash benchmarks/gpu.sh                                     # on the GPU machine
#   DEVICE=cpu SIZES=48x96:12 PRECISIONS=fp32 REPEATS=1 COMPILE=none bash benchmarks/gpu.sh
#                                                              # dry run of the script on a CPU
#
# Knobs (environment): DEVICE (cuda), SIZES, PRECISIONS (fp32 bf16; fp16 works too), REPEATS
# (20), WARMUP (3), COMPILE (reduce-overhead = CUDA graphs; default; none), COMPILE_PRECISIONS
# (bf16), PYTHON (python3), OUT (out/gpu).
set -euo pipefail
cd "$(dirname "$0")/.."
DEVICE=${DEVICE:-cuda}
SIZES=${SIZES:-384x1280:192 540x960:192}
PRECISIONS=${PRECISIONS:-fp32 bf16}
REPEATS=${REPEATS:-20}
WARMUP=${WARMUP:-3}
COMPILE=${COMPILE:-reduce-overhead}
COMPILE_PRECISIONS=${COMPILE_PRECISIONS:-bf16}
PYTHON=${PYTHON:-python3}
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1

if ! "$PYTHON" -c "import dicc.evaluation, rdsgen" 2>/dev/null; then
  # A bare GPU machine has torch, OpenCV, h5py, scikit-image... but not this package: lay
  # it out as the installed package does (dicc.datasets and dicc.evaluation live in their
  # own folders here), no pip needed.
  site=$(mktemp -d)
  cp -r dicc rdsgen "$site"/
  cp -r datasets "$site"/dicc/datasets
  cp -r evaluation "$site"/dicc/evaluation
  export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
fi
"$PYTHON" - <<'PY'
import torch
gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "no CUDA device"
print(f"torch {torch.__version__}, {gpu}")
PY

# shellcheck disable=SC2086  # SIZES and PRECISIONS are word lists
"$PYTHON" -m dicc bench --device "$DEVICE" --sizes $SIZES --precision $PRECISIONS \
  --repeats "$REPEATS" --warmup "$WARMUP" \
  --models dicc-parallel dicc dicc-plain-parallel dicc-split "dicc-unet?matching_mode=parallel" \
  dicc-unet dicc-user baseline3d regression sgbm \
  --json "$OUT/bench-eager.json" --markdown "$OUT/bench-eager.md" 2>&1 | tee "$OUT/bench-eager.log"

if [ "$COMPILE" != none ]; then
  # The compile rows carry compile_s (the first call) apart from the latency; the eager
  # dicc-parallel and dicc-plain-parallel rows again as references on the same warm GPU.
  # shellcheck disable=SC2086
  "$PYTHON" -m dicc bench --device "$DEVICE" --sizes $SIZES --precision $COMPILE_PRECISIONS \
    --repeats "$REPEATS" --warmup "$WARMUP" --no-peak \
    --models dicc-plain-parallel dicc-parallel "dicc-parallel?compile=$COMPILE" \
    "dicc-unet?matching_mode=parallel" "dicc-unet?matching_mode=parallel&compile=$COMPILE" \
    --json "$OUT/bench-compiled.json" --markdown "$OUT/bench-compiled.md" 2>&1 \
    | tee "$OUT/bench-compiled.log"
fi
