#!/usr/bin/env python3
"""Interoperability check with pymavlink, a stock MAVLink client, against the built-in SITL.

Run the SITL as a separate process first, in real time and without disturbance:

    formation sitl config/paper.toml --disturbance none
    (or: cargo run --release -p formation-sitl --example sitl_paper)

then: python3 tests/interop/pymavlink_offboard.py [--url udpin:0.0.0.0:14540]

It waits for vehicle 1's heartbeat (HEXAROTOR, PX4), reads ODOMETRY (LOCAL_NED / BODY_FRD, or
LOCAL_NED / LOCAL_NED from PX4),
arms, streams position setpoints for more than 1 s, switches to Offboard (PX4 custom mode 6),
checks that the vehicle arrives within --tolerance of the target, lands and checks that it
disarms on touchdown. Exits 0 on success, 1 with a message naming what failed, 2 on the
global timeout. Needs: pip install pymavlink.
"""

import argparse
import math
import os
import signal
import sys
import time

# MAVLink 2 (ODOMETRY is id 331, which MAVLink 1 cannot carry).
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
CUSTOM_MODE_ENABLED = 1
SAFETY_ARMED = 128
PX4_OFFBOARD = 6 << 16
POSITION_ONLY = 3576
SETPOINT_PERIOD_S = 0.05


def fail(message):
    print(f"pymavlink interop: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


class Vehicle:
    """The vehicle as pymavlink sees it, with a 20 Hz setpoint stream pumped by `pump`."""

    def __init__(self, url, system_id):
        self.link = mavutil.mavlink_connection(
            url, source_system=245, source_component=191, dialect="common"
        )
        self.system_id = system_id
        self.heartbeat = None
        self.odometry = None
        self.acks = []
        self.target_ned = None
        self.next_setpoint = 0.0
        self.start = time.monotonic()

    def handle(self, message):
        if message.get_srcSystem() != self.system_id or message.get_srcComponent() != 1:
            return
        kind = message.get_type()
        if kind == "HEARTBEAT":
            self.heartbeat = message
        elif kind == "ODOMETRY":
            self.odometry = message
        elif kind == "COMMAND_ACK":
            self.acks.append(message)

    def pump_until(self, done, timeout_s, step_s=0.1):
        """Pumps until `done()` holds or `timeout_s` passes; returns whether it holds."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.pump(step_s)
        return True

    def pump(self, seconds):
        """Receives for `seconds`, sending setpoints at 20 Hz when a target is set."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if self.target_ned is not None and now >= self.next_setpoint:
                north, east, down = self.target_ned
                self.link.mav.set_position_target_local_ned_send(
                    int((now - self.start) * 1000),
                    self.system_id,
                    1,
                    mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                    POSITION_ONLY,
                    north, east, down,
                    0, 0, 0, 0, 0, 0, 0, 0,
                )
                self.next_setpoint = now + SETPOINT_PERIOD_S
            if now >= end:
                return
            wait = min(end, self.next_setpoint if self.target_ned else end) - now
            message = self.link.recv_match(blocking=True, timeout=max(wait, 0.001))
            if message is not None:
                self.handle(message)

    def command(self, command, params, attempts=3):
        """COMMAND_LONG with retries (0.5 s each, confirmation incremented); the result."""
        for confirmation in range(attempts):
            self.acks.clear()
            self.link.mav.command_long_send(
                self.system_id, 1, command, confirmation, *params
            )
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                self.pump(0.02)
                for ack in self.acks:
                    if ack.command == command:
                        if (ack.target_system, ack.target_component) != (245, 191):
                            fail(f"COMMAND_ACK for {command} addressed to "
                                 f"{ack.target_system}/{ack.target_component}, not to us")
                        return ack.result
        fail(f"no COMMAND_ACK for command {command} after {attempts} attempts of 0.5 s")

    def position_ned(self):
        o = self.odometry
        return (o.x, o.y, o.z) if o is not None else None


def arguments(description):
    """The command line shared with the signed variant (tests/interop/pymavlink_signed.py)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--url", default="udpin:0.0.0.0:14540", help="pymavlink connection")
    parser.add_argument("--system", type=int, default=1, help="vehicle system id")
    parser.add_argument("--offset", type=float, nargs=3, default=(1.0, 1.0, -2.0),
                        metavar=("N", "E", "D"), help="target relative to the start, NED m")
    parser.add_argument("--tolerance", type=float, default=0.1, help="arrival radius, m")
    parser.add_argument("--timeout", type=float, default=90.0, help="global timeout, s")
    return parser


def global_timeout(seconds, name):
    """Exits with status 2 after `seconds`."""
    def on_timeout(_signum, _frame):
        print(f"{name}: FAIL: global timeout of {seconds} s", file=sys.stderr)
        sys.exit(2)

    signal.signal(signal.SIGALRM, on_timeout)
    signal.alarm(int(math.ceil(seconds)))


def wait_heartbeat(vehicle, args):
    """Waits for the vehicle's heartbeat and checks it is a PX4 hexarotor."""
    vehicle.pump_until(lambda: vehicle.heartbeat is not None, 15)
    hb = vehicle.heartbeat
    if hb is None:
        fail(f"no heartbeat from system {args.system} component 1 on {args.url} within 15 s "
             "(is the SITL running?)")
    if hb.type != mavutil.mavlink.MAV_TYPE_HEXAROTOR or hb.autopilot != mavutil.mavlink.MAV_AUTOPILOT_PX4:
        fail(f"heartbeat type {hb.type} autopilot {hb.autopilot}: expected HEXAROTOR (13), PX4 (12)")
    print(f"heartbeat: custom_mode {hb.custom_mode:#010x}, base_mode {hb.base_mode}, "
          f"status {hb.system_status}")


def fly(vehicle, args):
    """Reads ODOMETRY, arms, flies Offboard to the target, lands and disarms."""
    # ODOMETRY at 50 Hz for a finer arrival check.
    vehicle.command(MAV_CMD_SET_MESSAGE_INTERVAL, [331, 20000, 0, 0, 0, 0, 0])
    vehicle.pump_until(lambda: vehicle.odometry is not None, 5, 0.05)
    o = vehicle.odometry
    if o is None:
        fail("no ODOMETRY within 5 s")
    # This project's firmware sends the velocity in body FRD; PX4 1.14+ (--autopilot px4) in NED.
    children = (mavutil.mavlink.MAV_FRAME_BODY_FRD, mavutil.mavlink.MAV_FRAME_LOCAL_NED)
    if o.frame_id != mavutil.mavlink.MAV_FRAME_LOCAL_NED or o.child_frame_id not in children:
        fail(f"ODOMETRY frames {o.frame_id}/{o.child_frame_id}: expected LOCAL_NED (1) / BODY_FRD (12) or LOCAL_NED (1)")
    if o.q[0] < 0:
        fail(f"ODOMETRY quaternion with w = {o.q[0]} < 0")
    start_ned = vehicle.position_ned()
    target = tuple(s + d for s, d in zip(start_ned, args.offset))
    print(f"odometry: start at NED {start_ned}, target {target}")

    result = vehicle.command(MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0])
    if result != MAV_RESULT_ACCEPTED:
        fail(f"arming answered {result}")

    # Stream the start point first: Offboard needs more than 1 s of setpoints.
    vehicle.target_ned = start_ned
    offboard_params = [CUSTOM_MODE_ENABLED | SAFETY_ARMED, 6, 0, 0, 0, 0, 0]
    early = vehicle.command(MAV_CMD_DO_SET_MODE, offboard_params)
    if early == MAV_RESULT_ACCEPTED:
        fail("Offboard accepted before the setpoint stream was 1 s old")
    vehicle.pump(1.2)
    deadline = time.monotonic() + 5
    while True:
        result = vehicle.command(MAV_CMD_DO_SET_MODE, offboard_params)
        if result == MAV_RESULT_ACCEPTED:
            break
        if result != MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() > deadline:
            fail(f"switch to Offboard answered {result}")
        vehicle.pump(0.2)
    # The next heartbeat (1 Hz) shows the new mode.
    vehicle.heartbeat = None
    vehicle.pump_until(lambda: vehicle.heartbeat is not None, 3)
    hb = vehicle.heartbeat
    if hb is None:
        fail("no heartbeat within 3 s after the switch to Offboard")
    if hb.custom_mode != PX4_OFFBOARD or not hb.base_mode & SAFETY_ARMED:
        fail(f"after the switch: custom_mode {hb.custom_mode:#010x}, base_mode {hb.base_mode}")
    print("offboard: accepted, armed")

    vehicle.target_ned = target
    started = time.monotonic()
    deadline = started + 30
    while True:
        vehicle.pump(0.1)
        position = vehicle.position_ned()
        error = math.dist(position, target)
        if error < args.tolerance:
            break
        if time.monotonic() > deadline:
            fail(f"not at the target after 30 s: at {position}, {error:.3f} m away")
    print(f"arrived within {error:.3f} m after {time.monotonic() - started:.1f} s")

    # Land: descends and disarms on touchdown.
    result = vehicle.command(MAV_CMD_DO_SET_MODE, [CUSTOM_MODE_ENABLED, 4, 6, 0, 0, 0, 0])
    if result != MAV_RESULT_ACCEPTED:
        fail(f"switch to Land answered {result}")
    vehicle.target_ned = None
    if not vehicle.pump_until(lambda: not vehicle.heartbeat.base_mode & SAFETY_ARMED, 30, 0.2):
        fail(f"still armed 30 s after Land, at {vehicle.position_ned()}")
    print(f"landed and disarmed at NED {vehicle.position_ned()}")


def main():
    args = arguments(__doc__.split("\n")[0]).parse_args()
    global_timeout(args.timeout, "pymavlink interop")
    vehicle = Vehicle(args.url, args.system)
    wait_heartbeat(vehicle, args)
    fly(vehicle, args)
    print("pymavlink interop: OK")


if __name__ == "__main__":
    main()
