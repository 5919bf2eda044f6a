"""Dock on the wall with position/velocity setpoints (MAVSDK Offboard.set_position_velocity_ned).

PX4's own position controller (emulated by the harness) flies: the app streams a reference that moves
towards the wall at --speed with its velocity as feed-forward, and once the pad touches (NAMED_VALUE_FLOAT
TAC_FRONT, or the pad at the wall) holds a position --push-m behind the surface, which presses the pad
through PX4's position and velocity integrators.

    python examples/mavsdk_offboard/position_dock.py --connect udpout://127.0.0.1:PORT --config RUN.json
"""

from __future__ import annotations

import argparse
import os
import time

from common import Vehicle, log, report_counts, wall_from_config
from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", default=os.environ.get("HIL_MAVLINK_URL", "udpin://0.0.0.0:14540"))
    ap.add_argument("--config", default=None)
    ap.add_argument("--speed", type=float, default=0.15, help="approach speed (m/s)")
    ap.add_argument("--push-m", type=float, default=0.05, help="reference this far behind the surface (m)")
    a = ap.parse_args()
    wall_n, offset = wall_from_config(a.config)
    v = Vehicle(a.connect)
    v.wait_health()
    s = v.state
    n0, e0, d0 = s.pos
    yaw = s.yaw_deg
    v.action.arm()
    log("armed")
    ref = {"n": n0, "vn": 0.0}

    def send() -> None:
        v.offboard.set_position_velocity_ned(
            PositionNedYaw(ref["n"], e0, d0, yaw), VelocityNedYaw(ref["vn"], 0.0, 0.0, yaw)
        )

    v.start_offboard(send)
    t0 = v.vehicle_time()
    contact_n = wall_n - offset
    touched = False
    last_report = time.monotonic()
    while True:
        t = v.vehicle_time() - t0
        with s.lock:
            n = s.pos[0]
        if not touched and (s.tac_front > 0.05 or n >= contact_n - 0.002):
            touched = True
            log(f"contact at t={t:.2f} s (pad {s.tac_front:.2f} N, north {n:.3f} m)")
        if touched:
            ref["n"], ref["vn"] = contact_n + a.push_m, 0.0
        elif t > 1.0:
            ref["n"], ref["vn"] = min(n0 + a.speed * (t - 1.0), contact_n + a.push_m), a.speed
        send()
        if time.monotonic() - last_report > 1.0:
            report_counts(v)
            last_report = time.monotonic()
        time.sleep(0.02)


if __name__ == "__main__":
    main()
