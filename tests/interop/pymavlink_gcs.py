#!/usr/bin/env python3
"""pymavlink as a ground station of `formation fly --gcs udpout:127.0.0.1:PORT`: listens on
PORT (udpin, as QGroundControl and MAVProxy do), prints "ready", then collects until the
companion's STATUSTEXT "mission completed" (or TIMEOUT seconds).

Run: python3 tests/interop/pymavlink_gcs.py PORT VEHICLES [TIMEOUT], then start
`formation fly MISSION --sitl --gcs udpout:127.0.0.1:PORT`.

Checks that pymavlink sees a HEARTBEAT of every vehicle 1..VEHICLES (component 1) and of the
companion (system 245, component 191,
MAV_TYPE_ONBOARD_CONTROLLER); ODOMETRY, GLOBAL_POSITION_INT and ATTITUDE_QUATERNION of every
vehicle under its own system id; the STATUSTEXT lines "mission started" before "mission
completed"; NAMED_VALUE_FLOAT shape_err (finite, >= 0) and s_abs_N of every vehicle. Prints
one line of counts and "pymavlink_gcs: ok"; exits 1 naming what failed. Needs: pip install
pymavlink.
"""

import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

COMPANION = (245, 191)


def main() -> int:
    port, vehicles = int(sys.argv[1]), int(sys.argv[2])
    timeout_s = float(sys.argv[3]) if len(sys.argv) > 3 else 60.0
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    print("ready", flush=True)
    heartbeats, texts, shape, sliding, kinds = {}, [], [], set(), set()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and "mission completed" not in texts:
        message = gcs.recv_match(blocking=True, timeout=0.5)
        if message is None:
            continue
        system, component, kind = message.get_srcSystem(), message.get_srcComponent(), message.get_type()
        kinds.add((system, kind))
        if kind == "HEARTBEAT":
            heartbeats[(system, component)] = message.type
        elif kind == "STATUSTEXT" and (system, component) == COMPANION:
            texts.append(message.text)
        elif kind == "NAMED_VALUE_FLOAT":
            if message.name == "shape_err":
                shape.append(message.value)
            else:
                sliding.add(message.name)
    problems = []
    if heartbeats.get(COMPANION) != mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
        problems.append(f"no companion heartbeat (onboard controller) in {heartbeats}")
    for vehicle in range(1, vehicles + 1):
        if (vehicle, 1) not in heartbeats:
            problems.append(f"no heartbeat of vehicle {vehicle} in {sorted(heartbeats)}")
        for kind in ("ODOMETRY", "GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION"):
            if (vehicle, kind) not in kinds:
                problems.append(f"no {kind} of vehicle {vehicle}")
        if f"s_abs_{vehicle}" not in sliding:
            problems.append(f"no s_abs_{vehicle} in {sorted(sliding)}")
    started = [i for i, t in enumerate(texts) if t.startswith("mission started")]
    if not started or "mission completed" not in texts or started[0] > texts.index("mission completed"):
        problems.append(f"no 'mission started' before 'mission completed' in {texts}")
    if not shape or not all(math.isfinite(v) and v >= 0.0 for v in shape):
        problems.append(f"shape_err values {shape[:10]}")
    print(f"heartbeats {len(heartbeats)}, texts {len(texts)}, shape_err {len(shape)} (max {max(shape, default=0):.6f} m)")
    if problems:
        print("pymavlink_gcs: FAIL: " + "; ".join(problems))
        return 1
    print("pymavlink_gcs: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
