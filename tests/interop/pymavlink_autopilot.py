"""pymavlink plays ArduPilot against groundcam over UDP (interop test, see tests/it/link_pymavlink.rs).

It connects with `udpout:127.0.0.1:PORT` to groundcam's `udpin`, sends HEARTBEAT,
GPS_RAW_INT (RTK fixed, then no fix) and ATTITUDE, answers COMMAND_LONG with COMMAND_ACK and
GPS_GLOBAL_ORIGIN requests with the origin, and checks everything groundcam sends:
its HEARTBEAT, the SET_MESSAGE_INTERVAL and REQUEST_MESSAGE commands, VISION_POSITION_ESTIMATE
(fields, covariance, NaN attitude, rate, silence while GNSS is good) and
MAV_CMD_SET_EKF_SOURCE_SET. It also sends TIMESYNC requests (tc1 = 0) and checks the answers
against the MAVLink spec (tc1 = groundcam's time, ts1 echoed, targeted to us), and answers
groundcam's PARAM_REQUEST_READ with real PARAM_VALUE messages (EK3_SRC2_YAW left at
ArduPilot's default 0, which groundcam must report; the Rust side checks that).
Prints one JSON object; exits 0 when every check passed, 1 otherwise.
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
p.add_argument("--port", type=int, required=True)
p.add_argument("--expect-x", type=float, required=True)
p.add_argument("--expect-sigma", type=float, nargs=3, required=True)
p.add_argument("--good-s", type=float, default=3.0)
p.add_argument("--min-estimates", type=int, default=20)
p.add_argument("--timeout-s", type=float, default=40.0)
a = p.parse_args()

m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{a.port}", source_system=1,
                               source_component=1, dialect="ardupilotmega")
mav = m.mav
A = mavutil.mavlink
errors = []
report = {"heartbeat": None, "intervals": {}, "origin_requests": 0, "estimates": 0,
          "estimates_while_good": 0, "switch": None, "rate_hz": None, "timesync_answers": 0,
          "params_read": []}
# The vehicle's parameters: set up as config/ardupilot-extnav.parm says, but for EK3_SRC2_YAW.
params = {"VISO_TYPE": 1, "EK3_SRC2_POSXY": 6, "EK3_SRC2_VELXY": 0, "EK3_SRC2_VELZ": 0,
          "EK3_SRC2_POSZ": 1, "EK3_SRC2_YAW": 0, "EK3_SRC_OPTIONS": 0}
timesync_sent = set()


def check(cond, msg):
    if not cond:
        errors.append(msg)


start = time.monotonic()
next_hb = next_gps = next_att = next_ts = start
fix = 6
bad_since = None
vpe_times, vpe_usec = [], []
origin = dict(latitude=473977419, longitude=85455938, altitude=488000, time_usec=0)

while time.monotonic() - start < a.timeout_s:
    now = time.monotonic()
    boot_ms = int((now - start) * 1000)
    if now >= next_hb:
        next_hb = now + 0.25
        mav.heartbeat_send(A.MAV_TYPE_QUADROTOR, A.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, A.MAV_STATE_ACTIVE)
    if now >= next_gps:
        next_gps = now + 0.2
        mav.gps_raw_int_send(boot_ms * 1000, fix, 473977419, 85455938, 500000, 70, 110, 0, 0,
                             17 if fix >= 3 else 0, 0, 15, 25, 40, 0, 0)
    if now >= next_ts:
        next_ts = now + 0.5
        ts1 = time.monotonic_ns()
        timesync_sent.add(ts1)
        mav.timesync_send(0, ts1)
    if now >= next_att:
        next_att = now + 0.05
        mav.attitude_send(boot_ms, 0.01, -0.02, 1.5, 0, 0, 0)
    if fix == 6 and report["heartbeat"] and now - start > a.good_s and len(report["intervals"]) >= 2:
        fix = 1
        bad_since = now

    msg = m.recv_match(blocking=True, timeout=0.01)
    if msg is None:
        continue
    t = msg.get_type()
    if t == "BAD_DATA":
        errors.append("undecodable bytes from groundcam")
        continue
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    if t == "HEARTBEAT" and report["heartbeat"] is None:
        report["heartbeat"] = dict(type=msg.type, autopilot=msg.autopilot, base_mode=msg.base_mode,
                                   system=src[0], component=src[1],
                                   version=msg.get_msgbuf()[0])
    elif t == "TIMESYNC":
        report["timesync_answers"] += 1
        check(msg.tc1 > 0, f"TIMESYNC answer tc1 = {msg.tc1}")
        check(msg.ts1 in timesync_sent, f"TIMESYNC answer ts1 = {msg.ts1} is not one we sent")
        # target_system/target_component are MAVLink 2 extension fields (bytes 16, 17 of the
        # payload) that this pymavlink's TIMESYNC definition predates: read them raw.
        buf = msg.get_msgbuf()
        payload = bytes(buf[10:10 + buf[1]]) + bytes(18)
        check((payload[16], payload[17]) == (1, 1),
              f"TIMESYNC answer targeted to {payload[16]}/{payload[17]}")
        check(src == (1, 197), f"TIMESYNC answer from {src}")
    elif t == "PARAM_REQUEST_READ":
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
        check((msg.target_system, msg.target_component) == (1, 1), f"PARAM_REQUEST_READ to "
              f"{msg.target_system}/{msg.target_component}")
        check(msg.param_index == -1, f"PARAM_REQUEST_READ by index {msg.param_index}")
        report["params_read"].append(name)
        if name in params:
            mav.param_value_send(name.encode(), float(params[name]),
                                 A.MAV_PARAM_TYPE_INT8, 900, list(params).index(name))
    elif t == "COMMAND_LONG":
        check((msg.target_system, msg.target_component) == (1, 1),
              f"command {msg.command} addressed to {msg.target_system}/{msg.target_component}")
        mav.command_ack_send(msg.command, A.MAV_RESULT_ACCEPTED)
        if msg.command == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            report["intervals"][str(int(msg.param1))] = msg.param2
        elif msg.command == A.MAV_CMD_REQUEST_MESSAGE:
            report["origin_requests"] += 1
            check(int(msg.param1) == 49, f"REQUEST_MESSAGE for {msg.param1}")
            mav.gps_global_origin_send(**origin)
        elif msg.command == A.MAV_CMD_SET_EKF_SOURCE_SET:
            report["switch"] = dict(param1=msg.param1, after_bad=bad_since is not None)
    elif t == "VISION_POSITION_ESTIMATE":
        if bad_since is None:
            report["estimates_while_good"] += 1
            continue
        report["estimates"] += 1
        vpe_times.append(time.monotonic())
        vpe_usec.append(msg.usec)
        c = list(msg.covariance)
        check(len(c) == 21, "covariance has 21 entries")
        check(all(math.isfinite(v) for v in c), "covariance finite")
        for i, s in zip((0, 6, 11), a.expect_sigma):
            check(abs(c[i] - s * s) < 1e-4, f"covariance[{i}] = {c[i]}, want {s * s}")
        for i in (15, 18, 20):
            check(c[i] >= 1.0, f"attitude variance covariance[{i}] = {c[i]} is not large")
        for i in set(range(21)) - {0, 6, 11, 15, 18, 20}:
            check(c[i] == 0.0, f"off-diagonal covariance[{i}] = {c[i]}")
        check(abs(msg.x - a.expect_x) < 1e-4 and math.isfinite(msg.y) and math.isfinite(msg.z),
              f"position {msg.x} {msg.y} {msg.z}")
        check(math.isnan(msg.roll) and math.isnan(msg.pitch) and math.isnan(msg.yaw),
              f"roll/pitch/yaw {msg.roll} {msg.pitch} {msg.yaw}: a ground camera measures none")
        check(msg.reset_counter == 0, f"reset_counter {msg.reset_counter}")
        check(src == (1, 197), f"estimate from {src}")
    if report["estimates"] >= a.min_estimates and report["switch"] \
            and report["timesync_answers"] >= 3 and set(params) <= set(report["params_read"]):
        break

check(report["heartbeat"] is not None, "no HEARTBEAT from groundcam")
hb = report["heartbeat"] or {}
check(hb.get("type") == A.MAV_TYPE_ONBOARD_CONTROLLER, f"heartbeat type {hb.get('type')}")
check(hb.get("autopilot") == A.MAV_AUTOPILOT_INVALID, f"heartbeat autopilot {hb.get('autopilot')}")
check(hb.get("base_mode") == 0, f"heartbeat base_mode {hb.get('base_mode')}")
check((hb.get("system"), hb.get("component")) == (1, 197), "heartbeat ids")
check(hb.get("version") == 0xFD, "heartbeat sent as MAVLink 2")
check(report["intervals"].get("33") == 100000.0, f"GLOBAL_POSITION_INT interval {report['intervals']}")
check(report["intervals"].get("24") == 200000.0, f"GPS_RAW_INT interval {report['intervals']}")
check(report["timesync_answers"] >= 3, f"{report['timesync_answers']} TIMESYNC answers")
check(set(params) <= set(report["params_read"]), f"parameters read: {report['params_read']}")
check(report["origin_requests"] >= 1, "no GPS_GLOBAL_ORIGIN request")
check(report["estimates_while_good"] == 0, f"{report['estimates_while_good']} estimates while GNSS good")
check(report["estimates"] >= a.min_estimates, f"only {report['estimates']} estimates")
check(report["switch"] is not None and report["switch"]["param1"] == 2.0
      and report["switch"]["after_bad"], f"source switch {report['switch']}")
check(all(b > a_ for a_, b in zip(vpe_usec, vpe_usec[1:])), "usec strictly increasing")
if len(vpe_times) > 1:
    report["rate_hz"] = (len(vpe_times) - 1) / (vpe_times[-1] - vpe_times[0])
report["errors"] = errors
print(json.dumps(report))
sys.exit(1 if errors else 0)
