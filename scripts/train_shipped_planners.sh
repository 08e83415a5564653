#!/bin/sh
# Trains the planners shipped in checkpoints/planner/ (issue D), two at a time (one per core).
# Each spec's recipe is a file (recipe() below). Logs go to logs/planner_SPEC_ENV_PLANNER.log.
# Usage: scripts/train_shipped_planners.sh [SPEC...]   (default: all; re-running resumes
# unfinished ones, so delete a checkpoint directory to retrain it from scratch)
set -u
MASTL=${MASTL:-.venv/bin/mastl}
mkdir -p logs

# Each spec's recipe is a file: recipes/planner/dubins-2026-12-15/SPEC.yaml (chosen on
# held-out seeds, see bench/notes/2026-12-15-planner-recipes.md); gnn-ode and ode get the same
# one. The shipped si and di planners (seq, cover) predate them: recipes/planner/
# si-di-2026-12-12.yaml. Each checkpoint's metadata.json records its settings and is itself a
# recipe (mastl train SPEC --env ENV --recipe DIR/metadata.json trains it again).
RECIPES=${RECIPES:-recipes/planner/dubins-2026-12-15}
recipe() {  # spec env -> the recipe options
    if [ "$2" = dubins ]; then echo "--recipe $RECIPES/$1.yaml"
    else echo "--recipe recipes/planner/si-di-2026-12-12.yaml"; fi
}

train() {  # spec env planner
    dir=checkpoints/planner/$1/$2/$3
    log=logs/planner_$1_$2_$3.log
    if [ -f "$dir/metadata.json" ]; then
        "$MASTL" train "specs/$1.stl" --env "$2" --resume "$dir" >"$log" 2>&1
    else
        # shellcheck disable=SC2046
        "$MASTL" train "specs/$1.stl" --env "$2" --planner "$3" $(recipe "$1" "$2") >"$log" 2>&1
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
