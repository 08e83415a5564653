#!/bin/sh
# Trains the planners shipped in checkpoints/planner/ (issue D), two at a time (one per core).
# Logs go to logs/planner_SPEC_ENV_PLANNER.log.
# Usage: [ENVS="dubins"] scripts/train_shipped_planners.sh [SPEC...]   (default: all specs and
# envs; re-running resumes unfinished ones, so delete a checkpoint directory to retrain it)
set -u
MASTL=${MASTL:-.venv/bin/mastl}
mkdir -p logs

# Every planner trains with the default recipe (recipes/planner/default.yaml, issue H), for
# every env, gnn-ode and ode alike. Earlier shipped planners' recipes stay as files:
# recipes/planner/dubins-2026-12-15/SPEC.yaml (DubinsCar, shipped until 2026-12-18) and
# recipes/planner/si-di-2026-12-12.yaml (si and di, seq and cover). Each checkpoint's
# metadata.json records its settings and is itself a recipe (mastl train SPEC --env ENV
# --recipe DIR/metadata.json trains it again). PLANNER_ROOT=DIR trains into
# DIR/SPEC/ENV/PLANNER instead, to compare before shipping.
PLANNER_ROOT=${PLANNER_ROOT:-checkpoints/planner}

train() {  # spec env planner [member]: a member is one named spec of a team file alone
    kind=$3${4:+-$4}
    dir=$PLANNER_ROOT/$1/$2/$kind
    log=logs/planner_$1_$2_$kind.log
    if [ -f "$dir/metadata.json" ]; then
        "$MASTL" train "specs/$1.stl" --env "$2" --resume "$dir" >"$log" 2>&1
    else
        mkdir -p "$(dirname "$dir")"
        "$MASTL" train "specs/$1.stl" --env "$2" --planner "$3" ${4:+--spec-name "$4"} \
            --out "$dir" >"$log" 2>&1
    fi
    tail -n 1 "$log"
}

queue() {
    while read -r spec env planner member; do
        train "$spec" "$env" "$planner" $member
    done
}

wanted() {  # spec: listed on the command line, or no list given
    [ -z "$SPECS" ] && return 0
    for s in $SPECS; do [ "$s" = "$1" ] && return 0; done
    return 1
}

SPECS="$*"
ENVS=${ENVS:-dubins si di}
planner_jobs() {  # planner -> the wanted "spec env planner" lines
    for env in $ENVS; do
        for spec in seq cover loop branch signal; do
            if wanted "$spec"; then echo "$spec $env $1"; fi
        done
    done
}

# specs/crews.stl (issue L), DubinsCar: the team's planners (gnn-ode, ode) and, for the
# --separate-planners baseline, a gnn-ode of each crew's spec alone
crews_jobs() {  # planner [member...]
    planner=$1; shift
    case " $ENVS " in *" dubins "*) ;; *) return ;; esac
    wanted crews || return 0
    echo "crews dubins $planner"
    for member in "$@"; do echo "crews dubins $planner $member"; done
}

# one queue per core: the gnn-ode planners on one, the ode planners on the other
{ planner_jobs gnn-ode; crews_jobs gnn-ode shuttle survey; } | queue &
{ planner_jobs ode; crews_jobs ode; } | queue &
wait
