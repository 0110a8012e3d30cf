#!/usr/bin/env bash
# The zoo verdict (docs/results.md, "The zoo verdict"): once every zoo-* network has trained
# (benchmarks/zoo/train.sh), its robustness sweep and its report, each resumable; run it
# again after an interruption and it goes on. One CPU-heavy job at a time.
#
#   benchmarks/zoo/verdict.sh            # every step not yet done
#   benchmarks/zoo/verdict.sh robustness # one step: heldout, robustness or report
set -euo pipefail
cd "$(dirname "$0")/../.."
DICC=${DICC:-dicc}
RDSGEN=${RDSGEN:-rdsgen}
ZOO="zoo-dicc zoo-baseline3d zoo-regression zoo-stereonet zoo-dispnetc zoo-gwcnet zoo-psmnet
zoo-raft-stereo"
OUT=runs/zoo-verdict
step=${1:-all}
mkdir -p "$OUT"

models() {  # --model NAME for each zoo network and SGBM, the classical reference
    for name in $ZOO sgbm; do printf -- '--model %s ' "$name"; done
}

# Held-out random dots of other statistics than the zoo's training data (data/mix.h5): 8
# grey levels (trained on 2, 4 or 16), up to 10 surfaces (8) sloping up to 1.0 (0.8), one
# dot size and density; 50 test frames.
if [ "$step" = all ] || [ "$step" = heldout ]; then
    [ -f "$OUT/heldout.h5" ] || $RDSGEN --n 100 --test-fraction 0.5 --seed 2027 --height 128 \
        --width 256 --max-disp 48 --dot-size 2 --dot-density 0.5 --dot-levels 8 --noise 4 \
        --contrast 0.8 --max-objects 10 --max-slope 1.0 --out "$OUT/heldout.h5"
fi

# The robustness protocol of docs/results.md's "full protocol" on the same rds.h5, with
# three attacks (PGD, APGD, stereo-consistent: BIM and CosPGD gave PGD's EPE within its
# interval for every shipped model, and FGSM less).
if [ "$step" = all ] || [ "$step" = robustness ]; then
    [ -f runs/robustness-v3/rds.h5 ] || $RDSGEN --n 40 --seed 77 --height 128 --width 256 \
        --max-disp 32 --out runs/robustness-v3/rds.h5
    # shellcheck disable=SC2046
    $DICC robustness $(models) --data runs/robustness-v3/rds.h5 --frames 4 \
        --attacks pgd,apgd,stereo --eps 8 --corruptions common --consistent --cue-frames 8 \
        --threads 2 --out "$OUT/robustness" --resume
fi

if [ "$step" = all ] || [ "$step" = report ]; then
    # shellcheck disable=SC2046
    $DICC report --models $ZOO sgbm --rds "$OUT/heldout.h5" \
        --robustness-json "$OUT/robustness/robustness.json" --threads 2 --out "$OUT/report" \
        --resume
fi
