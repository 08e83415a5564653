#!/bin/sh
# Trains the planners shipped in checkpoints/planner/ (issue D), two at a time (one per core),
# each with `mastl train` defaults and a fixed number of steps. Logs go to logs/planner_*.log.
# Usage: scripts/train_shipped_planners.sh [STEPS]   (re-running resumes unfinished ones)
set -u
STEPS=${1:-1500}
MASTL=${MASTL:-.venv/bin/mastl}
mkdir -p logs

train() {  # spec env planner
    dir=checkpoints/planner/$1/$2/$3
    log=logs/planner_$1_$2_$3.log
    if [ -f "$dir/metadata.json" ]; then
        "$MASTL" train "specs/$1.stl" --env "$2" --resume "$dir" >"$log" 2>&1
    else
        "$MASTL" train "specs/$1.stl" --env "$2" --planner "$3" --steps "$STEPS" >"$log" 2>&1
    fi
    tail -n 1 "$log"
}

queue() {
    while read -r spec env planner; do
        train "$spec" "$env" "$planner"
    done
}

printf '%s\n' "seq dubins gnn-ode" "cover dubins gnn-ode" "loop dubins gnn-ode" \
    "branch dubins gnn-ode" "signal dubins gnn-ode" "seq si gnn-ode" "seq di gnn-ode" | queue &
printf '%s\n' "seq dubins ode" "cover dubins ode" "loop dubins ode" "branch dubins ode" \
    "signal dubins ode" "cover si gnn-ode" "cover di gnn-ode" | queue &
wait
