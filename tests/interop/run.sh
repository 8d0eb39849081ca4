#!/usr/bin/env bash
# Interoperability runner: for each client script (pymavlink, then MAVSDK), start the SITL as
# a separate real-time process on PROTOCOL.md's ports, run the script against vehicle 1, and
# stop the SITL by its process id. A fresh SITL per script, so each starts from a vehicle on
# the ground. Exits non-zero when a script fails or cannot run.
#
#   SITL_CMD   command that runs the SITL (default: the formation CLI, release build)
#              e.g. SITL_CMD="target/release/examples/sitl_paper" before the CLI exists
#   SCRIPTS    the client scripts, space-separated (default: the pymavlink and MAVSDK flights)
#   PYTHON     interpreter (default: python3)
#
# Build first (cargo build --release, or --example sitl_paper); needs
# pip install pymavlink 'mavsdk>=4'.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1

SITL_CMD=${SITL_CMD:-"target/release/formation sitl config/paper.toml --disturbance none"}
SCRIPTS=${SCRIPTS:-"tests/interop/pymavlink_offboard.py tests/interop/mavsdk_offboard.py"}
PYTHON=${PYTHON:-python3}

if ! "$PYTHON" -c "import pymavlink, mavsdk.asyncio" 2>/dev/null; then
    echo "interop: FAIL: needs pymavlink and mavsdk >= 4: pip install pymavlink 'mavsdk>=4'" >&2
    exit 1
fi

status=0
passed=0
failed=0
# shellcheck disable=SC2086 # SCRIPTS is a list, split on purpose.
for script in $SCRIPTS; do
    log=$(mktemp)
    # shellcheck disable=SC2086 # SITL_CMD is a command line, split on purpose.
    $SITL_CMD >"$log" 2>&1 &
    sitl=$!
    # No fixed wait: each script waits (with its own timeout) for the vehicle's heartbeat.
    echo "== $script (SITL pid $sitl)"
    if "$PYTHON" "$script"; then
        passed=$((passed + 1))
    else
        status=1
        failed=$((failed + 1))
        kill -0 "$sitl" 2>/dev/null || echo "interop: the SITL ($SITL_CMD) is not running" >&2
        echo "interop: FAIL: $script; SITL output:" >&2
        tail -n 20 "$log" >&2
    fi
    kill -TERM "$sitl" 2>/dev/null
    wait "$sitl" 2>/dev/null
    rm -f "$log"
done
echo "interop: $passed passed, $failed failed"
exit "$status"
