#!/bin/sh
# Trains the planners shipped in checkpoints/planner/ (issue D), two at a time (one per core).
# Each spec's recipe (chosen on held-out seeds, see bench/RESULTS.md) is in recipe() below;
# gnn-ode and ode get the same one. Logs go to logs/planner_SPEC_ENV_PLANNER.log.
# Usage: scripts/train_shipped_planners.sh [SPEC...]   (default: all; re-running resumes
# unfinished ones, so delete a checkpoint directory to retrain it from scratch)
set -u
MASTL=${MASTL:-.venv/bin/mastl}
mkdir -p logs

# The recipes are DubinsCar's. The shipped si and di planners (seq, cover) predate them and
# were trained with --steps 1500 alone; each checkpoint's metadata.json records its command.
REACH="--robustness-trace reach --robustness-target 0.15 --stl-weight 2"
recipe() {  # spec -> the flags beyond mastl train's defaults
    case $1 in
        # score the spec also where the followers reach the waypoints (the reach trace)
        # seq: model the reach at 0.4 m, a margin for the car's turns
        seq) echo "--steps 1500 --step-scale 2.5 $REACH --reach-radius 0.4" ;;
        cover) echo "--steps 1500 --step-scale 2.5 $REACH" ;;
        branch) echo "--steps 1500 --step-scale 1.0 $REACH" ;;
        # separation fights the spec while the plans still learn to loop: ramp it in late
        # (seed-sensitive: with --seed 1 or 2 it trained far worse, see bench/RESULTS.md)
        loop) echo "--steps 3000 --separation-ramp 0.5 0.8 --separation-distance 0.3" ;;
        # and every agent ends in D: keep where each parks off the others' way
        signal) echo "--steps 3000 --separation-ramp 0.5 0.8 --separation-distance 0.3 --step-scale 1.0 --parking-distance 0.4" ;;
    esac
}

train() {  # spec env planner
    dir=checkpoints/planner/$1/$2/$3
    log=logs/planner_$1_$2_$3.log
    if [ -f "$dir/metadata.json" ]; then
        "$MASTL" train "specs/$1.stl" --env "$2" --resume "$dir" >"$log" 2>&1
    else
        # shellcheck disable=SC2046
        "$MASTL" train "specs/$1.stl" --env "$2" --planner "$3" $(recipe "$1") >"$log" 2>&1
    fi
    tail -n 1 "$log"
}

queue() {
    while read -r spec env planner; do
        train "$spec" "$env" "$planner"
    done
}

wanted() {  # spec: listed on the command line, or no list given
    [ -z "$SPECS" ] && return 0
    for s in $SPECS; do [ "$s" = "$1" ] && return 0; done
    return 1
}

SPECS="$*"
jobs_for() {
    for line in "$@"; do
        set -- $line
        if wanted "$1"; then echo "$line"; fi
    done
}

jobs_for "seq dubins gnn-ode" "cover dubins gnn-ode" "loop dubins gnn-ode" \
    "branch dubins gnn-ode" "signal dubins gnn-ode" "seq si gnn-ode" "seq di gnn-ode" | queue &
jobs_for "seq dubins ode" "cover dubins ode" "loop dubins ode" "branch dubins ode" \
    "signal dubins ode" "cover si gnn-ode" "cover di gnn-ode" | queue &
wait
