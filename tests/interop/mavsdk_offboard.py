#!/usr/bin/env python3
"""Interoperability check with MAVSDK (PyPI `mavsdk` >= 4: the real C++ core through its C
wrapper, no mavsdk_server) against the built-in SITL.

Run the SITL as a separate process first, in real time and without disturbance:

    formation sitl config/paper.toml --disturbance none
    (or: cargo run --release -p formation-sitl --example sitl_paper)

then: python3 tests/interop/mavsdk_offboard.py [--url udpin://0.0.0.0:14540]

It connects as a ground station, waits for vehicle 1 as an autopilot, reads its telemetry
(local position, attitude quaternion, armed state, flight mode: Hold), arms, sets a position
setpoint, starts Offboard (retried while the vehicle refuses because the setpoint stream is
not yet 1 s old, as PX4 does), checks that the vehicle reaches the target within
--tolerance, then lands. Exits 0 on success, 1 with a message naming what failed, 2 on the
global timeout. Needs: pip install "mavsdk>=4".
"""

import argparse
import asyncio
import math
import sys
import time


def fail(message):
    print(f"mavsdk interop: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


async def first(generator, timeout_s, what):
    """The first item of an async generator within `timeout_s`."""
    async def take():
        async for item in generator:
            return item
        return None

    try:
        return await asyncio.wait_for(take(), timeout_s)
    except asyncio.TimeoutError:
        fail(f"no {what} within {timeout_s} s")


async def wait_until(generator, predicate, timeout_s, what):
    """The first item satisfying `predicate` within `timeout_s`."""
    async def take():
        async for item in generator:
            if predicate(item):
                return item
        return None

    try:
        return await asyncio.wait_for(take(), timeout_s)
    except asyncio.TimeoutError:
        fail(f"{what} not seen within {timeout_s} s")


async def run(args):
    try:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.offboard import OffboardError, PositionNedYaw
        from mavsdk.plugins.telemetry import FlightMode
    except ImportError as error:
        fail(f"cannot import mavsdk >= 4 ({error}): pip install 'mavsdk>=4'")

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(args.url)
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        if system is None:
            fail(f"no autopilot seen on {args.url} within 15 s (is the SITL running?)")
        system_id = await system.get_system_id()
        if system_id != args.system:
            fail(f"first autopilot has system id {system_id}, expected {args.system}")
        print(f"system {system_id}: autopilot {await system.autopilot_type()}, "
              f"vehicle {await system.vehicle_type()}")

        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)

        pv = await first(telemetry.subscribe_position_velocity_ned(), 10, "local position")
        start = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        q = await first(telemetry.subscribe_attitude_quaternion(), 10, "attitude quaternion")
        armed = await first(telemetry.subscribe_armed(), 10, "armed state")
        mode = await first(telemetry.subscribe_flight_mode(), 10, "flight mode")
        print(f"telemetry: position NED {start}, attitude (w, x, y, z) = "
              f"({q.w:.3f}, {q.x:.3f}, {q.y:.3f}, {q.z:.3f}), armed {armed}, mode {mode.name}")
        if armed:
            fail("the vehicle is armed before we armed it")
        if mode != FlightMode.HOLD:
            fail(f"flight mode {mode.name}: the vehicle spawns in HOLD")
        if abs(math.sqrt(q.w**2 + q.x**2 + q.y**2 + q.z**2) - 1) > 1e-3 or q.w < 0:
            fail(f"attitude quaternion ({q.w}, {q.x}, {q.y}, {q.z}) is not unit with w >= 0")

        await action.arm()
        await wait_until(telemetry.subscribe_armed(), lambda a: a, 5, "armed")
        print("armed")

        north, east, down = (s + d for s, d in zip(start, args.offset))
        target = (north, east, down)
        await offboard.set_position_ned(PositionNedYaw(north, east, down, 0.0))
        streamed = time.monotonic()
        attempts = 0
        while True:
            attempts += 1
            try:
                await offboard.start()
                break
            except OffboardError as error:
                if time.monotonic() - streamed > 5:
                    fail(f"offboard.start() still refused 5 s after the first setpoint: {error}")
                await asyncio.sleep(0.25)
        print(f"offboard started after {attempts} attempt(s), "
              f"{time.monotonic() - streamed:.2f} s of setpoints")
        if attempts == 1 and time.monotonic() - streamed < 1.0:
            fail("offboard accepted before the setpoint stream was 1 s old")
        await wait_until(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5,
                         "flight mode OFFBOARD")

        started = time.monotonic()

        def arrived(pv):
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), target) < args.tolerance

        pv = await wait_until(telemetry.subscribe_position_velocity_ned(), arrived, 30,
                              f"arrival within {args.tolerance} m of {target}")
        p = pv.position
        error = math.dist((p.north_m, p.east_m, p.down_m), target)
        print(f"arrived within {error:.3f} m of {target} after {time.monotonic() - started:.1f} s")

        await action.land()
        await wait_until(telemetry.subscribe_armed(), lambda a: not a, 30, "disarm after landing")
        print("landed and disarmed")
    print("mavsdk interop: OK")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="udpin://0.0.0.0:14540", help="MAVSDK connection URL")
    parser.add_argument("--system", type=int, default=1, help="expected vehicle system id")
    parser.add_argument("--offset", type=float, nargs=3, default=(1.0, -1.0, -2.0),
                        metavar=("N", "E", "D"), help="target relative to the start, NED m")
    parser.add_argument("--tolerance", type=float, default=0.1, help="arrival radius, m")
    parser.add_argument("--timeout", type=float, default=120.0, help="global timeout, s")
    args = parser.parse_args()
    try:
        asyncio.run(asyncio.wait_for(run(args), args.timeout))
    except asyncio.TimeoutError:
        print(f"mavsdk interop: FAIL: global timeout of {args.timeout} s", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
