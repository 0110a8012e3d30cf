#!/usr/bin/env bash
# One zoo network's share of its training budget (benchmarks/zoo/budget.toml): starts the run,
# or resumes it where the last share stopped, and stops with a resumable checkpoint after
# MINUTES of training steps. One CPU-heavy job at a time: timings and runs are both wrong
# otherwise.
#
#   benchmarks/zoo/train.sh psmnet 120      # 120 minutes of psmnet's 3000 steps
#   benchmarks/zoo/train.sh                 # each network's progress
set -euo pipefail
cd "$(dirname "$0")/../.."
DICC=${DICC:-dicc}
NETWORKS="dicc baseline3d regression stereonet dispnetc gwcnet psmnet raft-stereo"

if [ $# -eq 0 ]; then
    for name in $NETWORKS; do
        last=runs/zoo-$name/last.json
        if [ -f "$last" ]; then
            python3 -c "import json, sys; c = json.load(open(sys.argv[1])); print(sys.argv[2] + ':', \
c['step'], 'of', c['total_steps'], 'steps,', round(c.get('train_minutes') or 0), 'min')" "$last" "$name"
        else
            echo "$name: not started"
        fi
    done
    exit 0
fi
name=$1
minutes=${2:?give the minutes of this share, e.g. 120}
case " $NETWORKS " in
    *" $name "*) ;;
    *) echo "zoo/train.sh: unknown network $name: one of $NETWORKS" >&2; exit 2 ;;
esac
out=runs/zoo-$name
if [ -f "$out/config.toml" ]; then
    exec $DICC train --resume "$out" --time-limit "$minutes"
fi
exec $DICC train --config benchmarks/zoo/budget.toml --model "$name" --out "$out" \
    --time-limit "$minutes"
