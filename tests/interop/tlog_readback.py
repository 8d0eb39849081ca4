#!/usr/bin/env python3
"""Reads a flight.tlog with pymavlink's mavutil (as MAVExplorer does) and checks that it holds
the companion's setpoints: SET_POSITION_TARGET_LOCAL_NED (type_mask 3576, LOCAL_NED) and
SET_ATTITUDE_TARGET (type_mask 71, unit quaternion) to every vehicle, in pairs with the same
time_boot_ms, with timestamps that never go backwards; and the vehicles' telemetry.

usage: tlog_readback.py FLIGHT.TLOG VEHICLES
Prints "setpoints N" (the number of 84 + 82 frames) and "span_s S" (seconds from the first
record's stamp to the last) and exits non-zero on any failure.
"""
import math
import os
import sys

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def main() -> int:
    path, vehicles = sys.argv[1], int(sys.argv[2])
    log = mavutil.mavlink_connection(path, dialect="common", robust_parsing=False)
    positions, attitudes, odometry = {}, {}, 0
    first_time, last_time, frames = None, 0.0, 0
    pending = {}
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        frames += 1
        stamp = getattr(msg, "_timestamp", 0.0)
        if stamp + 1e-6 < last_time:
            print(f"timestamp goes backwards: {stamp} after {last_time}")
            return 1
        last_time = stamp
        if first_time is None:
            first_time = stamp
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.type_mask != 3576 or msg.coordinate_frame != 1 or msg.target_component != 1:
                print(f"bad position setpoint {msg}")
                return 1
            positions[msg.target_system] = positions.get(msg.target_system, 0) + 1
            pending[msg.target_system] = msg.time_boot_ms
        elif kind == "SET_ATTITUDE_TARGET":
            norm = math.sqrt(sum(q * q for q in msg.q))
            if msg.type_mask != 71 or abs(norm - 1.0) > 1e-3:
                print(f"bad attitude setpoint {msg}")
                return 1
            if pending.get(msg.target_system) != msg.time_boot_ms:
                print(f"attitude setpoint without its position setpoint: {msg}")
                return 1
            attitudes[msg.target_system] = attitudes.get(msg.target_system, 0) + 1
        elif kind == "ODOMETRY":
            odometry += 1
    for v in range(1, vehicles + 1):
        if positions.get(v, 0) == 0 or positions.get(v) != attitudes.get(v):
            print(f"vehicle {v}: {positions.get(v, 0)} position and {attitudes.get(v, 0)} attitude setpoints")
            return 1
    if odometry == 0:
        print("no ODOMETRY in the tlog")
        return 1
    print(f"frames {frames}")
    print(f"odometry {odometry}")
    print(f"setpoints {sum(positions.values()) + sum(attitudes.values())}")
    print(f"span_s {last_time - (first_time or 0.0):.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
