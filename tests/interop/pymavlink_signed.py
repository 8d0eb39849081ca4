#!/usr/bin/env python3
"""Interoperability check of MAVLink 2 signing with pymavlink against the built-in SITL.

Run the SITL as a separate process first, with a signing key, in real time and without
disturbance:

    formation keygen /tmp/interop.key
    formation sitl config/paper.toml --disturbance none --signing-key /tmp/interop.key

then: python3 tests/interop/pymavlink_signed.py --key /tmp/interop.key

Without the key (pymavlink's signing off) it sends ARM and Offboard commands: none is
answered, the vehicle stays disarmed, and its SYS_STATUS counts each one dropped
(`errors_count4`, where the SITL counts signing refusals; `formation sitl` prints them by
reason at its end). Then it turns signing on with `setup_signing(key)` and flies exactly as
pymavlink_offboard.py does (arm, Offboard, arrival, land), every frame it receives verified
with the key. Exits 0 on success, 1 with a message naming what failed, 2 on the global
timeout. Needs: pip install pymavlink.
"""

import time

from pymavlink_offboard import (
    CUSTOM_MODE_ENABLED, MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, SAFETY_ARMED,
    Vehicle, arguments, fail, fly, global_timeout, wait_heartbeat,
)

NAME = "pymavlink signed interop"
UNSIGNED_TRIES = 3


def sys_status(vehicle, timeout_s=2.0):
    """The next SYS_STATUS of the vehicle (5 Hz by default)."""
    found = []

    def keep(message):
        if message.get_type() == "SYS_STATUS" and message.get_srcSystem() == vehicle.system_id:
            found.append(message)

    deadline = time.monotonic() + timeout_s
    while not found and time.monotonic() < deadline:
        message = vehicle.link.recv_match(blocking=True, timeout=0.05)
        if message is not None:
            keep(message)
            vehicle.handle(message)
    if not found:
        fail(f"no SYS_STATUS within {timeout_s} s")
    return found[0]


def unanswered(vehicle, command, params):
    """Sends `command` unsigned UNSIGNED_TRIES times, 0.5 s apart; fails if it is answered."""
    for confirmation in range(UNSIGNED_TRIES):
        vehicle.acks.clear()
        vehicle.link.mav.command_long_send(vehicle.system_id, 1, command, confirmation, *params)
        vehicle.pump(0.5)
        if any(ack.command == command for ack in vehicle.acks):
            fail(f"unsigned command {command} was answered: {vehicle.acks}")


def main():
    parser = arguments(__doc__.split("\n")[0])
    parser.add_argument("--key", required=True, help="the SITL's key file (64 hex characters)")
    args = parser.parse_args()
    global_timeout(args.timeout, NAME)
    with open(args.key, encoding="ascii") as f:
        key = bytes.fromhex(f.read().strip())

    vehicle = Vehicle(args.url, args.system)
    wait_heartbeat(vehicle, args)
    before = sys_status(vehicle).errors_count4
    unanswered(vehicle, MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0])
    unanswered(vehicle, MAV_CMD_DO_SET_MODE, [CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0, 0])
    after = sys_status(vehicle).errors_count4
    dropped = (after - before) % 65536
    if dropped < 2 * UNSIGNED_TRIES:
        fail(f"SYS_STATUS errors_count4 rose by {dropped}, not by the {2 * UNSIGNED_TRIES} unsigned commands")
    if vehicle.heartbeat.base_mode & SAFETY_ARMED:
        fail("the vehicle armed on an unsigned command")
    print(f"without the key: {2 * UNSIGNED_TRIES} commands unanswered, {dropped} frames counted dropped")

    vehicle.link.setup_signing(key, sign_outgoing=True)
    fly(vehicle, args)
    signing = vehicle.link.mav.signing
    if signing.goodsig_count == 0 or signing.badsig_count != 0:
        fail(f"frames verified with the key: {signing.goodsig_count} good, {signing.badsig_count} bad")
    print(f"with the key: flown, {signing.goodsig_count} frames verified, none bad")
    print(f"{NAME}: OK")


if __name__ == "__main__":
    main()
