#!/usr/bin/env bash
# One zoo network's share of its training budget (benchmarks/zoo/budget.toml): starts the run,
# or resumes it where the last share stopped, and stops with a resumable checkpoint after
# MINUTES of training steps. One CPU-heavy job at a time: timings and runs are both wrong
# otherwise.
#
#   benchmarks/zoo/train.sh psmnet 120      # 120 minutes of psmnet's 3000 steps
#   benchmarks/zoo/train.sh psmnet 120 1    # the same with seed 1 (runs/zoo-psmnet-seed1),
#                                           # for the seed spread; seed 0 is the shipped one
#   benchmarks/zoo/train.sh                 # each network's progress
set -euo pipefail
cd "$(dirname "$0")/../.."
DICC=${DICC:-dicc}
NETWORKS="dicc baseline3d regression stereonet dispnetc gwcnet psmnet raft-stereo"

if [ $# -eq 0 ]; then
    for name in $NETWORKS; do
        started=no
        for last in runs/zoo-$name/last.json runs/zoo-$name-seed*/last.json; do
            [ -f "$last" ] || continue
            started=yes
            python3 -c "import json, sys; c = json.load(open(sys.argv[1])); print(sys.argv[2] + ':', \
c['step'], 'of', c['total_steps'], 'steps,', round(c.get('train_minutes') or 0), 'min')" "$last" \
                "$(basename "$(dirname "$last")")"
        done
        [ $started = yes ] || echo "zoo-$name: not started"
    done
    exit 0
fi
name=$1
minutes=${2:?give the minutes of this share, e.g. 120}
seed=${3:-0}
case " $NETWORKS " in
    *" $name "*) ;;
    *) echo "zoo/train.sh: unknown network $name: one of $NETWORKS" >&2; exit 2 ;;
esac
case $seed in
    0) out=runs/zoo-$name ;;
    *[!0-9]*) echo "zoo/train.sh: seed $seed is no whole number" >&2; exit 2 ;;
    *) out=runs/zoo-$name-seed$seed ;;
esac
if [ -f "$out/config.toml" ]; then
    exec $DICC train --resume "$out" --time-limit "$minutes"
fi
exec $DICC train --config benchmarks/zoo/budget.toml --model "$name" --out "$out" \
    --seed "$seed" --time-limit "$minutes"
