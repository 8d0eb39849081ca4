#!/usr/bin/env bash
# Interoperability runner: for each client script of SUITE (pymavlink, MAVSDK, pymavlink with
# MAVLink 2 signing against a SITL with a key, ...), start the SITL as a separate real-time process
# on PROTOCOL.md's ports, run the script against vehicle 1, and stop the SITL by its process
# id. A fresh SITL per script, so each starts from a vehicle on the ground. Exits non-zero
# when a script fails or cannot run.
#
#   SITL_CMD   command that runs the SITL (default: the formation CLI, release build)
#              e.g. SITL_CMD="target/release/examples/sitl_paper" before the CLI exists
#   FORMATION  the formation CLI, for `keygen` (default: the first word of SITL_CMD)
#   SUITE      flights (default: pymavlink, MAVSDK, signed pymavlink), px4 (pymavlink and
#              MAVSDK against the SITL as stock PX4, --autopilot px4) or params (pymavlink's
#              parameter calls, what MAVProxy's `param fetch` does)
#   PYTHON     interpreter (default: python3)
#
# Build first (cargo build --release, or --example sitl_paper); needs
# pip install pymavlink 'mavsdk>=4'.
set -uo pipefail
cd "$(dirname "$0")/../.." || exit 1

SITL_CMD=${SITL_CMD:-"target/release/formation sitl config/paper.toml --disturbance none"}
SUITE=${SUITE:-flights}
PYTHON=${PYTHON:-python3}

if ! "$PYTHON" -c "import pymavlink, mavsdk.asyncio" 2>/dev/null; then
    echo "interop: FAIL: needs pymavlink and mavsdk >= 4: pip install pymavlink 'mavsdk>=4'" >&2
    exit 1
fi

# The signed run's key, made by the CLI the SITL command runs.
FORMATION=${FORMATION:-${SITL_CMD%% *}}
keydir=$(mktemp -d)
key="$keydir/interop.key"
if ! "$FORMATION" keygen "$key" >/dev/null; then
    echo "interop: FAIL: $FORMATION keygen $key" >&2
    exit 1
fi

status=0
passed=0
failed=0

# run SCRIPT "SITL ARGS" "SCRIPT ARGS" [PATTERN]: a fresh SITL (with SITL ARGS), the script
# against it; PATTERN, when given, must be in the SITL's end-of-run lines.
run() {
    local script=$1 sitl_args=$2 script_args=$3 pattern=${4:-}
    local log
    log=$(mktemp)
    # shellcheck disable=SC2086 # SITL_CMD and the arguments are command lines, split on purpose.
    $SITL_CMD $sitl_args >"$log" 2>&1 &
    local sitl=$!
    # No fixed wait: each script waits (with its own timeout) for the vehicle's heartbeat.
    echo "== $script (SITL pid $sitl)"
    # shellcheck disable=SC2086
    if "$PYTHON" "$script" $script_args; then
        ok=1
    else
        ok=0
        kill -0 "$sitl" 2>/dev/null || echo "interop: the SITL ($SITL_CMD $sitl_args) is not running" >&2
    fi
    kill -TERM "$sitl" 2>/dev/null
    wait "$sitl" 2>/dev/null
    if [ "$ok" = 1 ] && [ -n "$pattern" ] && ! grep -Eq "$pattern" "$log"; then
        ok=0
        echo "interop: the SITL's end-of-run lines lack /$pattern/" >&2
    fi
    if [ "$ok" = 1 ]; then
        passed=$((passed + 1))
    else
        status=1
        failed=$((failed + 1))
        echo "interop: FAIL: $script; SITL output:" >&2
        tail -n 20 "$log" >&2
    fi
    rm -f "$log"
}

case "$SUITE" in
flights)
    run tests/interop/pymavlink_offboard.py "" ""
    run tests/interop/mavsdk_offboard.py "" ""
    # Vehicle 1 counted the unsigned commands (3 ARM, 3 Offboard) by reason.
    run tests/interop/pymavlink_signed.py "--signing-key $key" "--key $key" "^vehicle 1 .*unsigned ([6-9]|[1-9][0-9]+),"
    ;;
px4)
    run tests/interop/pymavlink_offboard.py "--autopilot px4" ""
    run tests/interop/mavsdk_offboard.py "--autopilot px4" ""
    ;;
params)
    run tests/interop/pymavlink_params.py "" ""
    ;;
*)
    echo "interop: FAIL: unknown SUITE=$SUITE (flights, px4 or params)" >&2
    status=1
    ;;
esac
rm -rf "$keydir"
echo "interop: $passed passed, $failed failed"
exit "$status"
