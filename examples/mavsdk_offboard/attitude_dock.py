"""Dock on the wall with attitude setpoints (MAVSDK Offboard.set_attitude), hold contact by pitch.

The app's own position loop: PD on the local position PX4 reports, out as roll/pitch/yaw and normalised
thrust (PX4's MPC_THR_HOVER read over the parameter protocol). It approaches at --speed, and once the
front pad reads a force (NAMED_VALUE_FLOAT TAC_FRONT) or the pad reaches the wall, pushes with the
pitch that gives --force-n: F = m g tan(-pitch).

    python examples/mavsdk_offboard/attitude_dock.py --connect udpout://127.0.0.1:PORT --config RUN.json
"""

from __future__ import annotations

import argparse
import math
import os
import time

from common import G, Vehicle, log, report_counts, wall_from_config
from mavsdk.plugins.offboard import Attitude


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", default=os.environ.get("HIL_MAVLINK_URL", "udpin://0.0.0.0:14540"))
    ap.add_argument("--config", default=None)
    ap.add_argument("--speed", type=float, default=0.15, help="approach speed (m/s)")
    ap.add_argument("--force-n", type=float, default=0.5, help="contact force to hold (N)")
    ap.add_argument("--mass", type=float, default=0.65, help="vehicle mass (kg)")
    ap.add_argument("--stop-after", type=float, default=math.inf, help="stop streaming after S s of offboard")
    a = ap.parse_args()
    wall_n, offset = wall_from_config(a.config)
    v = Vehicle(a.connect)
    v.wait_health()
    hover = v.param.get_param_float("MPC_THR_HOVER")
    log(f"MPC_THR_HOVER = {hover:.4f}")
    s = v.state
    n0, e0, d0 = s.pos
    yaw = s.yaw_deg
    v.action.arm()
    log("armed")
    cmd = {"roll": 0.0, "pitch": 0.0, "thrust": hover}

    def send() -> None:
        v.offboard.set_attitude(
            Attitude(math.degrees(cmd["roll"]), math.degrees(cmd["pitch"]), yaw, cmd["thrust"])
        )

    v.start_offboard(send)
    t0 = v.vehicle_time()
    contact_n = wall_n - offset  # CoG north when the front pad touches
    touched_at = None
    push = -math.atan(a.force_n / (a.mass * G))
    last_report = time.monotonic()
    while True:
        t = v.vehicle_time() - t0
        if t > a.stop_after:
            log("stopping the setpoint stream (test of PX4's offboard-loss failsafe)")
            v.offboard.destroy()
            while True:
                time.sleep(1.0)
        with s.lock:
            (n, e, d), (vn, ve, vd) = s.pos, s.vel
        settle = 1.0
        ref_n = n0 if t < settle else min(n0 + a.speed * (t - settle), contact_n + 0.03)
        ref_vn = 0.0 if t < settle or ref_n >= contact_n + 0.03 else a.speed
        if touched_at is None and (s.tac_front > 0.05 or n >= contact_n - 0.002):
            touched_at = t
            log(f"contact at t={t:.2f} s (pad {s.tac_front:.2f} N, north {n:.3f} m)")
        an = 2.0 * (ref_n - n) + 2.8 * (ref_vn - vn)
        ae = 2.0 * (e0 - e) - 2.8 * ve
        ad = 3.0 * (d0 - d) - 3.0 * vd
        pitch = -math.atan2(an, G)
        if touched_at is not None:
            pitch = push  # hold contact: the force is set by pitch
        roll = math.atan2(ae * math.cos(pitch), G)
        lim = math.radians(15.0)
        cmd["pitch"] = max(-lim, min(lim, pitch))
        cmd["roll"] = max(-lim, min(lim, roll))
        cmd["thrust"] = max(
            0.05, min(0.9, hover * (G - ad) / G / (math.cos(cmd["roll"]) * math.cos(cmd["pitch"])))
        )
        send()
        if time.monotonic() - last_report > 1.0:
            report_counts(v)
            last_report = time.monotonic()
        time.sleep(0.02)


if __name__ == "__main__":
    main()
