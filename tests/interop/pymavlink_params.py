#!/usr/bin/env python3
"""The SITL's parameters through pymavlink's parameter calls, as MAVProxy's `param fetch` uses
them: PARAM_REQUEST_LIST (`param_fetch_all`), every PARAM_VALUE collected by index until
`param_count` have come, then one PARAM_REQUEST_READ by id (`param_fetch_one`).

Run the SITL as a separate process first (formation sitl config/paper.toml --disturbance none),
then: python3 tests/interop/pymavlink_params.py [--url udpin:0.0.0.0:14540]

Checks that the list completes with unique indices, holds every FMT_ parameter with the paper's
values (FMT_PROTO an INT32 of 1 in PX4's byte-wise encoding), and that a read by id answers.
Exits 0 on success, 1 naming what failed. Needs: pip install pymavlink.
"""

import argparse
import os
import struct
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

EXPECTED = {
    "FMT_K1_X": 1.0, "FMT_K1_Y": 1.0, "FMT_K1_Z": 1.0,
    "FMT_K2_X": 2.0, "FMT_K2_Y": 2.0, "FMT_K2_Z": 2.0,
    "FMT_K3_X": 3.0, "FMT_K3_Y": 3.0, "FMT_K3_Z": 3.0,
    "FMT_K4_X": 3.0, "FMT_K4_Y": 3.0, "FMT_K4_Z": 3.0,
    "FMT_MASS": 1.0, "FMT_IXX": 0.015, "FMT_IYY": 0.015, "FMT_IZZ": 0.015,
    "FMT_ROT_TAU": 0.015, "FMT_ROT_FMIN": 0.0, "FMT_ROT_FMAX": 6.0,
}


def fail(message):
    print(f"pymavlink params: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="udpin:0.0.0.0:14540", help="pymavlink connection")
    parser.add_argument("--timeout", type=float, default=20.0, help="for the whole list, s")
    args = parser.parse_args()

    link = mavutil.mavlink_connection(args.url, source_system=255, source_component=190, dialect="common")
    if link.wait_heartbeat(timeout=15) is None:
        fail(f"no heartbeat on {args.url} within 15 s (is the SITL running?)")
    link.target_system, link.target_component = link.target_system or 1, 1
    link.param_fetch_all()
    values, count, deadline = {}, None, time.monotonic() + args.timeout
    while count is None or len(values) < count:
        if time.monotonic() > deadline:
            fail(f"{len(values)} of {count} parameters after {args.timeout} s")
        message = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if message is None:
            continue
        count = message.param_count
        values[message.param_index] = message
    names = {m.param_id: m for m in values.values()}
    if len(names) != count:
        fail(f"{count} parameters, {len(names)} distinct ids")
    for name, value in EXPECTED.items():
        if name not in names:
            fail(f"{name} is not in the list: {sorted(names)}")
        if abs(names[name].param_value - value) > 1e-6:
            fail(f"{name} = {names[name].param_value}, expected {value}")
    proto = names.get("FMT_PROTO")
    if proto is None or proto.param_type != mavutil.mavlink.MAV_PARAM_TYPE_INT32:
        fail(f"FMT_PROTO missing or not INT32: {proto}")
    proto_int = struct.unpack("<i", struct.pack("<f", proto.param_value))[0]
    if proto_int != 1:
        fail(f"FMT_PROTO decodes byte-wise to {proto_int}, expected 1")
    link.param_fetch_one("FMT_K3_Y")
    reply = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=5.0,
                            condition="PARAM_VALUE.param_id == 'FMT_K3_Y'")
    if reply is None:
        fail("no PARAM_VALUE for a read of FMT_K3_Y by id")
    print(f"{count} parameters, FMT_PROTO {proto_int}, FMT_K3_Y {reply.param_value}")
    print("pymavlink params: OK")


if __name__ == "__main__":
    main()
