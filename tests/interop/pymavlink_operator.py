#!/usr/bin/env python3
"""pymavlink as the operator's ground station of a real-time `formation fly --sitl --gcs
udpout:127.0.0.1:PORT`: it pauses, resumes and lands the flight with COMMAND_LONG, and checks
that a stranger's pause is refused.

Run: python3 tests/interop/pymavlink_operator.py PORT VEHICLES [TIMEOUT], then start
`formation fly MISSION --sitl --gcs udpout:127.0.0.1:PORT`.

Listens on PORT (udpin, as QGroundControl does) as system 255, component 190, and prints
"ready". Then, each step bounded in time (TIMEOUT seconds in all, default 120):
- waits for the companion's HEARTBEAT (system 245, component 191) and for MISSION_CURRENT
  mission_state ACTIVE, the mission's start;
- 1.5 s into the mission, a second socket (another port: an address not listed by --gcs,
  system 254) sends MAV_CMD_DO_PAUSE_CONTINUE 0; it must get COMMAND_ACK DENIED (command 193,
  target 254/190), and MISSION_CURRENT must stay ACTIVE until the operator's own pause;
- 3 s into the mission, with some vehicle moving faster than 5 cm/s, pauses
  (DO_PAUSE_CONTINUE 0): COMMAND_ACK ACCEPTED for 193 addressed to 255/190, then
  MISSION_CURRENT PAUSED within the ramp the companion's STATUSTEXT line names
  ("... over R s ...") plus 3 s;
- holds 3 s past PAUSED, MISSION_CURRENT PAUSED throughout; every vehicle's forwarded
  ODOMETRY and LOCAL_POSITION_NED speed from 3 s after the pause's ACK (past the ramp, whose
  length is printed) to the resume must stay below 5 cm/s, with samples of every vehicle
  1..VEHICLES;
- resumes (DO_PAUSE_CONTINUE 1): ACCEPTED, then MISSION_CURRENT ACTIVE again;
- 2 s later lands (MAV_CMD_NAV_LAND): ACCEPTED.
An unanswered command is sent again each second with `confirmation` raised (the command
protocol; the companion answers a retransmission without asking the flight twice), three
times at most; COMMAND_ACK IN_PROGRESS is not an answer. Prints the ACK latencies, the ramp
and the speeds while paused, then "pymavlink_operator: ok"; exits 1 with
"pymavlink_operator: FAIL: WHAT" at the first check that does not hold. Needs: pip install
pymavlink.
"""

import math
import os
import re
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink
COMPANION = (245, 191)
OPERATOR = (255, 190)
STRANGER = (254, 190)
# The speed every vehicle keeps under while the mission clock is stopped, m/s.
PAUSED_SPEED_MPS = 0.05
# From the pause's ACK to the first speed sample judged, s: the ramp and the vehicles'
# settling after it (the ramp the companion names is printed; the check fails if it is longer).
SETTLE_S = 3.0


class Failed(Exception):
    """A check that did not hold: its message says what and what was seen."""


class Station:
    """The operator's socket and everything it has heard, by kind, with its arrival time."""

    def __init__(self, port: int, deadline: float):
        self.link = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=OPERATOR[0], source_component=OPERATOR[1]
        )
        self.deadline = deadline
        self.heartbeat = False
        self.states = []  # (time, mission_state)
        self.acks = []  # (time, COMMAND_ACK)
        self.texts = []  # (time, text)
        self.speeds = []  # (time, vehicle, kind, m/s)
        self.chunks = {}  # STATUSTEXT id -> the bytes of its chunks so far

    def pump(self, seconds: float) -> None:
        """Reads for up to `seconds` (never past the deadline), keeping what matters."""
        until = min(time.monotonic() + seconds, self.deadline)
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return
            message = self.link.recv_match(blocking=True, timeout=min(left, 0.1))
            if message is not None:
                self.keep(message, time.monotonic())

    def keep(self, message, now: float) -> None:
        source, kind = (message.get_srcSystem(), message.get_srcComponent()), message.get_type()
        if source == COMPANION:
            if kind == "HEARTBEAT":
                self.heartbeat = True
            elif kind == "MISSION_CURRENT":
                self.states.append((now, message.mission_state))
            elif kind == "COMMAND_ACK":
                self.acks.append((now, message))
            elif kind == "STATUSTEXT":
                self.statustext(message, now)
        elif kind in ("ODOMETRY", "LOCAL_POSITION_NED"):
            speed = math.sqrt(message.vx**2 + message.vy**2 + message.vz**2)
            self.speeds.append((now, source[0], kind, speed))

    def statustext(self, message, now: float) -> None:
        """Keeps a line once its last chunk is in: the chunks of one id are 50 bytes each but
        the last (shorter, NUL-ended), joined as bytes, since a chunk may end inside a UTF-8
        character (pymavlink decodes each chunk alone)."""
        frame = message.get_msgbuf()
        # MAVLink 2 payload after the 10-byte header, its trailing zeros restored: severity,
        # text[50], id (uint16), chunk_seq.
        payload = bytes(frame[10 : 10 + frame[1]]).ljust(54, b"\0")
        text = payload[1:51]
        chunk = text.split(b"\0", 1)[0]
        pending = self.chunks.setdefault(message.id, []) if message.id else []
        pending.append(chunk)
        if len(chunk) == 50 and message.id:
            return
        self.chunks.pop(message.id, None)
        self.texts.append((now, b"".join(pending).decode("utf-8", errors="replace")))

    def wait_for(self, what: str, condition, timeout_s: float) -> float:
        """Pumps until `condition()` holds; its time. Fails naming `what` after `timeout_s`."""
        until = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() >= min(until, self.deadline):
                raise Failed(f"no {what} within {timeout_s:.1f} s")
            self.pump(0.05)
        return time.monotonic()

    def state_since(self, since: float, state: int):
        """The first MISSION_CURRENT with `state` after `since`: its time, or None."""
        return next((t for t, s in self.states if t > since and s == state), None)


def final_ack(acks, since: float, command: int, target):
    """The first COMMAND_ACK after `since` for `command` to `target` that is not IN_PROGRESS."""
    for t, ack in acks:
        if (
            t > since
            and ack.command == command
            and (ack.target_system, ack.target_component) == target
            and ack.result != MAV.MAV_RESULT_IN_PROGRESS
        ):
            return t, ack
    return None


def command(station: Station, link, acks, name: str, number: int, param1: float, target) -> tuple:
    """Sends COMMAND_LONG `number` with `param1` to the companion on `link` until its final
    COMMAND_ACK (to `target`) is in `acks`: (latency s from the first send, result)."""
    sent = time.monotonic()
    # The operator's ACK is stamped as the station reads it; another link's as `acks()` does,
    # so that one is polled every millisecond.
    slice_s = 0.02 if link is station.link else 0.001
    for confirmation in range(3):
        link.mav.command_long_send(COMPANION[0], COMPANION[1], number, confirmation, param1, 0, 0, 0, 0, 0, 0)
        until = time.monotonic() + 1.0
        while time.monotonic() < until:
            station.pump(slice_s)
            found = final_ack(acks(), sent, number, target)
            if found is not None:
                return found[0] - sent, found[1].result
    seen = [(a.command, a.result, a.target_system, a.target_component) for t, a in acks() if t > sent]
    raise Failed(
        f"no COMMAND_ACK for {name} ({number}) to {target[0]}/{target[1]} after 3 sends over 3 s;"
        f" (command, result, target system, component) seen: {seen}"
    )


def accepted(station: Station, name: str, number: int, param1: float) -> float:
    """The operator's command, which must be ACCEPTED: its ACK latency, s."""
    latency_s, result = command(station, station.link, lambda: station.acks, name, number, param1, OPERATOR)
    if result != MAV.MAV_RESULT_ACCEPTED:
        lines = [text for _, text in station.texts[-3:]]
        raise Failed(f"{name}: COMMAND_ACK result {result}, not ACCEPTED ({MAV.MAV_RESULT_ACCEPTED}); lines {lines}")
    print(f"{name}: ACCEPTED in {latency_s * 1000:.1f} ms")
    return latency_s


def stranger_pause(station: Station) -> float:
    """A pause from a second socket (an unlisted address) must be DENIED: the refusal's time."""
    # The address the companion's frames come from (the only sender this socket has heard).
    host, port = sorted(station.link.clients)[0]
    stranger = mavutil.mavlink_connection(
        f"udpout:{host}:{port}", source_system=STRANGER[0], source_component=STRANGER[1]
    )
    heard = []

    def acks():
        while True:
            message = stranger.recv_match(type="COMMAND_ACK", blocking=False)
            if message is None:
                return heard
            heard.append((time.monotonic(), message))

    try:
        latency_s, result = command(
            station, stranger, acks, "a stranger's pause", MAV.MAV_CMD_DO_PAUSE_CONTINUE, 0, STRANGER
        )
        port = stranger.port.getsockname()[1]
    finally:
        stranger.close()
    if result != MAV.MAV_RESULT_DENIED:
        raise Failed(f"a stranger's pause: COMMAND_ACK result {result}, not DENIED ({MAV.MAV_RESULT_DENIED})")
    print(f"a stranger's pause (from port {port}): DENIED in {latency_s * 1000:.1f} ms")
    return time.monotonic()


def ramp_named(station: Station, since: float) -> float:
    """The ramp length the pause's STATUSTEXT line names ("... over R s ..."), s."""
    lines = lambda: [x for t, x in station.texts if t > since and "pausing" in x]  # noqa: E731
    station.wait_for("STATUSTEXT 'pausing: ...'", lambda: bool(lines()), 3.0)
    line = lines()[0]
    found = re.search(r"over ([0-9.]+) s", line)
    if found is None:
        raise Failed(f"the pause's line names no ramp: {line!r}")
    return float(found.group(1))


def paused_speeds(station: Station, since: float, until: float, vehicles: int) -> None:
    """Every vehicle's speeds in [since, until] below PAUSED_SPEED_MPS, with samples of each."""
    window = [(v, kind, s) for t, v, kind, s in station.speeds if since <= t <= until]
    for vehicle in range(1, vehicles + 1):
        mine = [(kind, s) for v, kind, s in window if v == vehicle]
        if not mine:
            raise Failed(f"no ODOMETRY or LOCAL_POSITION_NED of vehicle {vehicle} while paused")
        kinds = sorted({kind for kind, _ in mine})
        top = max(s for _, s in mine)
        print(f"vehicle {vehicle} paused: {len(mine)} samples ({', '.join(kinds)}), max speed {top * 100:.2f} cm/s")
        if top >= PAUSED_SPEED_MPS:
            allowed = f"allowed below {PAUSED_SPEED_MPS} m/s"
            raise Failed(f"vehicle {vehicle} moved at {top:.3f} m/s while paused ({allowed})")


def moving(station: Station, since: float, until: float) -> None:
    """The formation moves faster than PAUSED_SPEED_MPS in [since, until] (so that its stop
    is the pause's doing)."""
    top = max((s for t, _, _, s in station.speeds if since <= t <= until), default=0.0)
    print(f"before the pause: max speed {top:.2f} m/s")
    if top <= PAUSED_SPEED_MPS:
        raise Failed(f"the formation moved at {top:.3f} m/s at most before the pause: nothing to stop")


def fly(station: Station, vehicles: int) -> None:
    station.wait_for("companion HEARTBEAT (245/191)", lambda: station.heartbeat, 60.0)
    active = MAV.MISSION_STATE_ACTIVE
    start = station.wait_for("MISSION_CURRENT ACTIVE", lambda: station.state_since(0, active) is not None, 90.0)
    station.pump(start + 1.5 - time.monotonic())
    refused = stranger_pause(station)
    station.pump(start + 3.0 - time.monotonic())
    after = [s for t, s in station.states if t > refused]
    if len(after) < 3 or any(s != active for s in after):
        raise Failed(f"MISSION_CURRENT after the stranger's pause: {after} (want ACTIVE only, 3 or more)")
    print(f"after the refusal: {len(after)} MISSION_CURRENT, all ACTIVE")

    pause_sent = time.monotonic()
    moving(station, pause_sent - 1.0, pause_sent)
    accepted(station, "pause", MAV.MAV_CMD_DO_PAUSE_CONTINUE, 0)
    ack_at = time.monotonic()
    ramp_s = ramp_named(station, pause_sent)
    print(f"pause ramp: {ramp_s:.2f} s")
    if ramp_s >= SETTLE_S:
        raise Failed(f"the pause's ramp {ramp_s:.2f} s is not shorter than the {SETTLE_S} s settling allowed")
    paused_at = station.wait_for(
        "MISSION_CURRENT PAUSED",
        lambda: station.state_since(pause_sent, MAV.MISSION_STATE_PAUSED) is not None,
        ramp_s + 3.0,
    )
    print(f"PAUSED {paused_at - ack_at:.2f} s after the ACK")
    station.pump(max(paused_at + 3.0, ack_at + SETTLE_S + 1.0) - time.monotonic())
    resume_sent = time.monotonic()
    held = [s for t, s in station.states if paused_at < t <= resume_sent]
    if len(held) < 3 or any(s != MAV.MISSION_STATE_PAUSED for s in held):
        raise Failed(f"MISSION_CURRENT while paused: {held} (want PAUSED only, 3 or more)")
    print(f"while paused: {len(held)} MISSION_CURRENT, all PAUSED")
    paused_speeds(station, ack_at + SETTLE_S, resume_sent, vehicles)

    accepted(station, "resume", MAV.MAV_CMD_DO_PAUSE_CONTINUE, 1)
    active_at = station.wait_for(
        "MISSION_CURRENT ACTIVE again", lambda: station.state_since(resume_sent, active) is not None, 5.0
    )
    print(f"ACTIVE {active_at - resume_sent:.2f} s after the resume")
    station.pump(resume_sent + 2.0 - time.monotonic())
    accepted(station, "land", MAV.MAV_CMD_NAV_LAND, 0)


def main() -> int:
    port, vehicles = int(sys.argv[1]), int(sys.argv[2])
    timeout_s = float(sys.argv[3]) if len(sys.argv) > 3 else 120.0
    station = Station(port, time.monotonic() + timeout_s)
    print("ready", flush=True)
    try:
        fly(station, vehicles)
    except Failed as failure:
        print(f"pymavlink_operator: FAIL: {failure}", flush=True)
        return 1
    print("pymavlink_operator: ok", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
