"""pymavlink plays a vehicle whose GPS reports a fix type the rust-mavlink dialect lacks (issue 15).

Connects with `udpout:127.0.0.1:PORT` to groundcam's `udpin` and sends, for --seconds: HEARTBEAT
(4 Hz) and GPS_RAW_INT with fix_type --fix (default 9, past GPS_FIX_TYPE_PPP = 8) but otherwise
excellent: 0.4 m h_acc, 0.6 m v_acc, HDOP 0.7, 17 satellites (5 Hz). pymavlink does not check
enum values, so it sends the value as given. Prints one JSON object with what it sent.
"""
import argparse
import json
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--port", type=int, required=True)
p.add_argument("--fix", type=int, default=9)
p.add_argument("--seconds", type=float, default=4.0)
a = p.parse_args()

m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{a.port}", source_system=1,
                               source_component=1, dialect="ardupilotmega")
mav = m.mav
A = mavutil.mavlink
start = time.monotonic()
next_hb = next_gps = start
sent = {"HEARTBEAT": 0, "GPS_RAW_INT": 0}
while time.monotonic() - start < a.seconds:
    now = time.monotonic()
    if now >= next_hb:
        next_hb = now + 0.25
        mav.heartbeat_send(A.MAV_TYPE_QUADROTOR, A.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, A.MAV_STATE_ACTIVE)
        sent["HEARTBEAT"] += 1
    if now >= next_gps:
        next_gps = now + 0.2
        boot_us = int((now - start) * 1e6)
        # time_usec, fix_type, lat, lon, alt, eph, epv, vel, cog, satellites_visible,
        # alt_ellipsoid, h_acc, v_acc, vel_acc, hdg_acc, yaw (mm, mm/s, degE5)
        mav.gps_raw_int_send(boot_us, a.fix, 473977419, 85455938, 500000, 70, 110, 0, 0, 17,
                             0, 400, 600, 100, 0, 0)
        sent["GPS_RAW_INT"] += 1
    # Drain what groundcam sends (its heartbeat, stream requests) so the socket never fills.
    while m.recv_match(blocking=False) is not None:
        pass
    time.sleep(0.005)
print(json.dumps(sent))
