"""A controller that breaks one rule of the contract on purpose (MODE); pymavlink only.

never_answer: heartbeats, no setpoint; wrong_stamp: from tick 1000 ms on, answers stamped +7 ms;
nan: NaN thrust; exit_2s: correct, but exits 2 s after start; garbage: sends random bytes only.
"""

import math
import os
import random
import socket
import sys
import time

from pymavlink import mavutil

mode = sys.argv[1]
url = os.environ["HIL_MAVLINK_URL"]  # udp:127.0.0.1:PORT, the plant's socket
host, port = url.split(":")[1], int(url.split(":")[2])
start = time.monotonic()
if mode == "garbage":
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(1)
    while time.monotonic() - start < 60:
        sock.sendto(bytes(rng.getrandbits(8) for _ in range(64)), (host, port))
        time.sleep(0.05)
    sys.exit(0)
mav = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=1, source_component=191)
last_hb = 0.0
while time.monotonic() - start < 60:
    if mode == "exit_2s" and time.monotonic() - start > 2.0:
        sys.exit(0)
    if time.monotonic() - last_hb > 0.5:
        mav.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4
        )
        last_hb = time.monotonic()
    msg = mav.recv_match(type="SYSTEM_TIME", blocking=True, timeout=0.1)
    if msg is None or mode == "never_answer":
        continue
    t = msg.time_boot_ms
    stamp = t + 7 if mode == "wrong_stamp" and t >= 1000 else t
    thrust = math.nan if mode == "nan" else 0.286
    mav.mav.set_attitude_target_send(stamp, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust)
