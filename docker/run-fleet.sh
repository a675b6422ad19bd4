#!/bin/sh
# Start a Phalanx fleet by hand, one OS process per role, without Docker or `phalanx up`: the
# processes of the same fleet plan (`phalanx validate --plan`), on loopback.
#
#   docker/run-fleet.sh [SCENARIO] [RUN_DIR]      start everything; Ctrl-C stops it all
#   docker/run-fleet.sh --setup [SCENARIO]        only make docker/run and docker/out for compose
#                                                 (as root, or as uid 1000: the image's user)
#
# Environment: PHALANX (default: phalanx; e.g. "python3 -m phalanx"), PORT (default 7447),
# DURATION (seconds; default: until Ctrl-C).
set -eu

PX=${PHALANX:-phalanx}
PORT=${PORT:-7447}
HERE=$(cd "$(dirname "$0")" && pwd)

if [ "${1:-}" = "--setup" ]; then
    $PX compose ${2:+"$2"} --setup "$HERE"
    exit 0
fi

RUN=${2:-$(mktemp -d /tmp/phalanx-fleet-XXXXXX)}
mkdir -p "$RUN/logs"
# the run directory $RUN/run (credentials, one agent config per robot) and the plan's lines:
# `start NAME phalanx ROLE ...` per process, `ready NAME grep ...` (its health probe) where others wait
$PX compose ${1:+"$1"} --shell --port "$PORT" --setup "$RUN" > "$RUN/plan.sh"
PIDS=""

start() {  # start NAME phalanx ARGS...: one process, its log in $RUN/logs/NAME.log
    name=$1; shift 2
    $PX "$@" > "$RUN/logs/$name.log" 2>&1 &
    PIDS="$PIDS $!"
    echo "run-fleet started name=$name pid=$!"
}

ready() {  # ready NAME PROBE...: wait (bounded) until NAME's health probe passes
    name=$1; shift
    i=0
    until "$@" 2> /dev/null; do
        i=$((i + 1)); [ $i -gt 50 ] && { echo "run-fleet: $name did not become ready"; stop_all; exit 1; }
        sleep 0.2
    done
}

stop_all() {
    echo "run-fleet stopping"
    for p in $PIDS; do kill -INT "$p" 2> /dev/null || true; done
    sleep 3
    for p in $PIDS; do kill -TERM "$p" 2> /dev/null || true; done
    wait 2> /dev/null || true
    echo "run-fleet stopped; logs in $RUN/logs"
}
trap stop_all INT TERM

. "$RUN/plan.sh"

if [ -n "${DURATION:-}" ]; then
    sleep "$DURATION"
    stop_all
else
    wait
fi
