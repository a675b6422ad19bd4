#!/bin/sh
# Start a Phalanx fleet by hand, one OS process per role, without Docker or `phalanx up`:
# the same processes docker/compose.yaml starts, on loopback.
#
#   docker/run-fleet.sh [SCENARIO] [RUN_DIR]      start everything; Ctrl-C stops it all
#   docker/run-fleet.sh --setup [SCENARIO]        only make docker/run (credentials, ACL) for compose
#
# Environment: PYTHON (default: python3), PORT (default 7447), DURATION (seconds; default: until Ctrl-C).
set -eu

PYTHON=${PYTHON:-python3}
PORT=${PORT:-7447}
PX="$PYTHON -m phalanx"
HERE=$(cd "$(dirname "$0")" && pwd)

if [ "${1:-}" = "--setup" ]; then
    SCENARIO=${2:-$HERE/../examples/paper_static_calibrated.toml}
    rm -rf "$HERE/run"
    $PX router --run-dir "$HERE/run" --scenario "$SCENARIO" --endpoint tcp/router:7447 --print-config > /dev/null
    mkdir -p "$HERE/out"
    echo "run directory $HERE/run ready; now: docker compose -f $HERE/compose.yaml up"
    exit 0
fi

SCENARIO=${1:-$HERE/../examples/paper_static_calibrated.toml}
RUN=${2:-$(mktemp -d /tmp/phalanx-fleet-XXXXXX)}
ROBOTS=$($PYTHON -c "import sys; from phalanx.scenario import load_scenario; print(' '.join(str(r.id) for r in load_scenario(sys.argv[1]).robots))" "$SCENARIO")
mkdir -p "$RUN/logs"
PIDS=""

start() {  # start NAME CMD...: one process, its log in $RUN/logs/NAME.log
    name=$1; shift
    "$@" > "$RUN/logs/$name.log" 2>&1 &
    PIDS="$PIDS $!"
    echo "run-fleet started name=$name pid=$!"
}

stop_all() {
    echo "run-fleet stopping"
    for p in $PIDS; do kill -INT "$p" 2>/dev/null || true; done
    sleep 3
    for p in $PIDS; do kill -TERM "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    echo "run-fleet stopped; logs in $RUN/logs"
}
trap stop_all INT TERM

start router $PX router --run-dir "$RUN/run" --scenario "$SCENARIO" --endpoint "tcp/127.0.0.1:$PORT"
i=0
until [ -f "$RUN/run/run.json" ] && $PYTHON -c "import socket,sys; socket.create_connection(('127.0.0.1', int(sys.argv[1])), 0.2)" "$PORT" 2>/dev/null; do
    i=$((i + 1)); [ $i -gt 100 ] && { echo "router did not start"; stop_all; exit 1; }
    sleep 0.1
done
C="$RUN/run/credentials"
start recorder $PX record --out "$RUN/run.mcap" --credentials "$C/recorder.json"
start world $PX world "$SCENARIO" --credentials "$C/world.json"
start operator $PX operator --scenario "$SCENARIO" --credentials "$C/operator.json" serve --play-scenario
for k in $ROBOTS; do
    start "agent-$k" $PX agent "$SCENARIO" --id "$k" --credentials "$C/agent-$k.json"
done

if [ -n "${DURATION:-}" ]; then
    sleep "$DURATION"
    stop_all
else
    wait
fi
