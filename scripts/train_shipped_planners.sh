#!/bin/sh
# Trains the planners shipped in checkpoints/planner/ (issue D), two at a time (one per core).
# Each spec's recipe is a file (recipe() below). Logs go to logs/planner_SPEC_ENV_PLANNER.log.
# Usage: [ENVS="dubins"] scripts/train_shipped_planners.sh [SPEC...]   (default: all specs and
# envs; re-running resumes unfinished ones, so delete a checkpoint directory to retrain it)
set -u
MASTL=${MASTL:-.venv/bin/mastl}
mkdir -p logs

# The DubinsCar planners train with the default recipe (recipes/planner/default.yaml, issue
# H), gnn-ode and ode alike. The shipped si and di planners (seq, cover) predate it:
# recipes/planner/si-di-2026-12-12.yaml. Each checkpoint's metadata.json records its settings
# and is itself a recipe (mastl train SPEC --env ENV --recipe DIR/metadata.json trains it
# again). PLANNER_ROOT=DIR trains into DIR/SPEC/ENV/PLANNER instead, to compare before shipping.
PLANNER_ROOT=${PLANNER_ROOT:-checkpoints/planner}
recipe() {  # spec env -> the recipe options
    if [ "$2" != dubins ]; then echo "--recipe recipes/planner/si-di-2026-12-12.yaml"; fi
}

train() {  # spec env planner
    dir=$PLANNER_ROOT/$1/$2/$3
    log=logs/planner_$1_$2_$3.log
    if [ -f "$dir/metadata.json" ]; then
        "$MASTL" train "specs/$1.stl" --env "$2" --resume "$dir" >"$log" 2>&1
    else
        mkdir -p "$(dirname "$dir")"
        # shellcheck disable=SC2046
        "$MASTL" train "specs/$1.stl" --env "$2" --planner "$3" --out "$dir" \
            $(recipe "$1" "$2") >"$log" 2>&1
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
ENVS=${ENVS:-dubins si di}
jobs_for() {
    for line in "$@"; do
        set -- $line
        case " $ENVS " in *" $2 "*) ;; *) continue ;; esac
        if wanted "$1"; then echo "$line"; fi
    done
}

jobs_for "seq dubins gnn-ode" "cover dubins gnn-ode" "loop dubins gnn-ode" \
    "branch dubins gnn-ode" "signal dubins gnn-ode" "seq si gnn-ode" "seq di gnn-ode" | queue &
jobs_for "seq dubins ode" "cover dubins ode" "loop dubins ode" "branch dubins ode" \
    "signal dubins ode" "cover si gnn-ode" "cover di gnn-ode" | queue &
wait
