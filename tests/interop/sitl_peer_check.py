"""pymavlink, as an independent MAVLink implementation, checks groundcam's SITL peer
(tests/it/sitl_pymavlink.rs).

Both modes bind `udpin:127.0.0.1:0` and print `PORT <n>` first, so the Rust side can point the
peer (`udpout:`) at it; then one JSON object on the last line. Exit 0 when every check passed.

- `autopilot`: plays the companion. Checks that every message type of the simulated autopilot
  decodes with sane values (HEARTBEAT, GPS_RAW_INT, GLOBAL_POSITION_INT, ATTITUDE,
  EKF_STATUS_REPORT, SYSTEM_TIME, GPS_GLOBAL_ORIGIN), that GNSS degrades inside the outage
  window (given in vehicle seconds) and recovers after it, and that REQUEST_MESSAGE,
  SET_EKF_SOURCE_SET and SET_MESSAGE_INTERVAL are acknowledged and honoured.
- `timing`: receives a replayed tlog and reports each message's arrival time (monotonic) with
  its sequence number, for the Rust side to compare with the recorded intervals.
"""
import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("mode", choices=["autopilot", "timing"])
p.add_argument("--count", type=int, default=0, help="timing: messages to receive")
p.add_argument("--lat", type=float, default=0.0, help="autopilot: site latitude, degrees")
p.add_argument("--lon", type=float, default=0.0, help="autopilot: site longitude, degrees")
p.add_argument("--boot-s", type=float, default=0.0, help="autopilot: time since boot at t = 0")
p.add_argument("--outage", type=float, nargs=2, default=[0.0, 0.0],
               help="autopilot: outage window, vehicle seconds")
p.add_argument("--timeout-s", type=float, default=20.0)
a = p.parse_args()

m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=197,
                               dialect="ardupilotmega")
print(f"PORT {m.port.getsockname()[1]}", flush=True)
A = mavutil.mavlink
errors = []


def check(cond, msg):
    if not cond and msg not in errors:
        errors.append(msg)


def timing():
    arrivals = []
    deadline = time.monotonic() + a.timeout_s
    while len(arrivals) < a.count and time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=1.0)
        if msg is None or msg.get_type() == "BAD_DATA":
            continue
        arrivals.append({"t": time.monotonic(), "seq": msg.get_seq(), "type": msg.get_type(),
                         "sys": msg.get_srcSystem(), "comp": msg.get_srcComponent()})
    check(len(arrivals) == a.count, f"received {len(arrivals)} of {a.count} messages")
    return {"arrivals": arrivals}


def autopilot():
    seen = {}
    acks = {}
    fixes_in, fixes_out_after, glitch_in, glitch_out = [], [], [], []
    att_boot_ms = []
    origin = None
    requested = False
    start = time.monotonic()
    while time.monotonic() - start < a.timeout_s:
        msg = m.recv_match(blocking=True, timeout=1.0)
        if msg is None or msg.get_type() == "BAD_DATA":
            continue
        t = msg.get_type()
        seen[t] = seen.get(t, 0) + 1
        check(msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1, f"{t} from "
              f"({msg.get_srcSystem()}, {msg.get_srcComponent()})")
        if t == "HEARTBEAT":
            check(msg.type == A.MAV_TYPE_QUADROTOR, f"HEARTBEAT type {msg.type}")
            check(msg.autopilot == A.MAV_AUTOPILOT_ARDUPILOTMEGA, f"autopilot {msg.autopilot}")
            check(msg.base_mode & A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "custom mode flag")
            check(msg.custom_mode in (3, 9), f"custom_mode {msg.custom_mode}")
            if not requested:
                requested = True
                m.mav.heartbeat_send(A.MAV_TYPE_ONBOARD_CONTROLLER, A.MAV_AUTOPILOT_INVALID,
                                     0, 0, A.MAV_STATE_ACTIVE)
                m.mav.command_long_send(1, 1, A.MAV_CMD_REQUEST_MESSAGE, 0,
                                        A.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
                m.mav.command_long_send(1, 1, A.MAV_CMD_SET_EKF_SOURCE_SET, 0, 2, 0, 0, 0, 0,
                                        0, 0)
                m.mav.command_long_send(1, 1, A.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        A.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
        elif t == "COMMAND_ACK":
            acks[msg.command] = msg.result
            check(msg.target_system == 1 and msg.target_component == 197,
                  f"ACK addressed to ({msg.target_system}, {msg.target_component})")
        elif t == "GPS_GLOBAL_ORIGIN":
            origin = msg
            check(abs(msg.latitude * 1e-7 - a.lat) < 0.01 and abs(msg.longitude * 1e-7 - a.lon)
                  < 0.01, f"origin {msg.latitude} {msg.longitude}")
            check(300_000 < msg.altitude < 700_000, f"origin altitude {msg.altitude} mm")
        elif t == "GPS_RAW_INT":
            # time_usec is the last fix time since boot: frozen inside the outage.
            check(msg.lat != 0 and abs(msg.lat * 1e-7 - a.lat) < 0.01, f"GPS lat {msg.lat}")
            check(abs(msg.lon * 1e-7 - a.lon) < 0.01, f"GPS lon {msg.lon}")
            if msg.fix_type == 6:
                vt = msg.time_usec * 1e-6 - a.boot_s
                check(msg.satellites_visible >= 10, f"RTK with {msg.satellites_visible} sats")
                check(msg.eph < 200 and msg.h_acc < 100 and msg.v_acc < 100,
                      f"RTK accuracy eph {msg.eph} h_acc {msg.h_acc} v_acc {msg.v_acc}")
                check(not (a.outage[0] <= vt < a.outage[1]), f"RTK fixed at {vt:.2} s in outage")
                if vt >= a.outage[1]:
                    fixes_out_after.append(vt)
            else:
                check(msg.fix_type == 1, f"fix type {msg.fix_type}")
                check(msg.eph == 9999 and msg.h_acc >= 20000, "no-fix accuracy")
                fixes_in.append(msg.fix_type)
        elif t == "GLOBAL_POSITION_INT":
            check(abs(msg.lat * 1e-7 - a.lat) < 0.01 and abs(msg.lon * 1e-7 - a.lon) < 0.01,
                  f"GLOBAL_POSITION_INT {msg.lat} {msg.lon}")
            check(-1000 < msg.relative_alt < 50_000, f"relative_alt {msg.relative_alt}")
            check(msg.hdg < 36000, f"hdg {msg.hdg}")
            check(max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) < 2000, "velocity")
        elif t == "ATTITUDE":
            check(abs(msg.roll) < 0.8 and abs(msg.pitch) < 0.8, f"tilt {msg.roll} {msg.pitch}")
            check(abs(msg.yaw) <= math.pi + 1e-6, f"yaw {msg.yaw}")
            check(all(math.isfinite(x) for x in (msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
                  "rates")
            if acks.get(A.MAV_CMD_SET_MESSAGE_INTERVAL) == 0:
                att_boot_ms.append(msg.time_boot_ms)
        elif t == "EKF_STATUS_REPORT":
            check(msg.flags & A.EKF_ATTITUDE, "EKF attitude flag")
            # EKF3 raises the GPS-glitch flag only while GPS is the active horizontal source
            # (AP_NavEKF3_Control.cpp): after the accepted switch to source set 2 it is clear.
            switched = acks.get(A.MAV_CMD_SET_EKF_SOURCE_SET) == A.MAV_RESULT_ACCEPTED
            if switched:
                (glitch_in if msg.flags & 32768 else glitch_out).append(1)
        elif t == "SYSTEM_TIME":
            check(msg.time_unix_usec > 1_700_000_000_000_000, f"unix {msg.time_unix_usec}")
            check(msg.time_boot_ms >= 0, "boot ms")
        done = (origin is not None and fixes_out_after and len(att_boot_ms) >= 30
                and len(acks) >= 3 and "SYSTEM_TIME" in seen and len(glitch_out) >= 3)
        if done:
            break
    for name in ("HEARTBEAT", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE",
                 "EKF_STATUS_REPORT", "SYSTEM_TIME", "GPS_GLOBAL_ORIGIN", "COMMAND_ACK"):
        check(seen.get(name, 0) > 0, f"no {name}")
    for cmd in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_SET_EKF_SOURCE_SET,
                A.MAV_CMD_SET_MESSAGE_INTERVAL):
        check(acks.get(cmd) == A.MAV_RESULT_ACCEPTED, f"ACK for {cmd}: {acks.get(cmd)}")
    check(len(fixes_in) >= 3, f"{len(fixes_in)} no-fix reports in the outage")
    check(fixes_out_after, "no RTK fix after the outage")
    check(not glitch_in and glitch_out, f"EKF glitch flag set {len(glitch_in)} times on source set 2")
    steps = [b - c for c, b in zip(att_boot_ms, att_boot_ms[1:])]
    # After the first interval at the old rate, ATTITUDE comes every 20 ms of vehicle time.
    check(len(steps) >= 20 and all(s == 20 for s in steps[2:]), f"ATTITUDE steps {steps[:40]}")
    return {"seen": seen, "acks": {str(k): v for k, v in acks.items()},
            "no_fix_reports": len(fixes_in), "attitude_steps_ms": sorted(set(steps[2:]))}


report = timing() if a.mode == "timing" else autopilot()
report["errors"] = errors
print(json.dumps(report))
sys.exit(1 if errors else 0)
