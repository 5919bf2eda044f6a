"""A PD controller for aerial-hil that imports only pymavlink: the contract (docs/controller-contract.md)
followed by hand. Run by the harness:

    hil run scenarios/dock_wall.yaml --controller "python examples/pymavlink_pd/pd_controller.py"

The harness passes the plant's URL and the config file in $HIL_MAVLINK_URL and $HIL_CONFIG.
Frames: NED world (north towards the wall), FRD body; SI units.
"""

import json
import math
import os
import signal
import socket
import sys
import time

from pymavlink import mavutil

MASS_KG, G = 0.65, 9.81  # the contract's nominal vehicle
THRUST_FULL_SCALE_N = 4 * 5.58  # SET_ATTITUDE_TARGET.thrust = 1.0
PUSH_N = 0.5  # contact force when the reference asks for none (rule (11) wants > 0.2 N)
FORCE_SET = mavutil.mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_RATES = 7  # type_mask: body roll/pitch/yaw rates ignored
MAX_TILT = 0.35  # rad


def euler_to_quat(roll, pitch, yaw):
    """ZYX Euler angles (rad) -> quaternion (w, x, y, z), FRD body in NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def yaw_of(q):
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def clip(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


class PD:
    """Cascaded PD: position -> velocity -> acceleration -> tilt and thrust; presses the wall on contact."""

    def __init__(self, surface_x, offset):
        self.wall = None if surface_x is None else surface_x - offset  # CoG north at which the pad touches
        self.pos = self.vel = None
        self.t_pos = None
        self.yaw = 0.0
        self.ref = None  # (pos, vel, yaw, force)
        self.touch = 0.0

    def on_mocap(self, t_us, p):
        if not all(math.isfinite(c) and abs(c) < 1e4 for c in p):
            return  # reject, carry on
        if self.pos is not None and t_us > self.t_pos:
            dt = (t_us - self.t_pos) * 1e-6
            raw = [(a - b) / dt for a, b in zip(p, self.pos, strict=True)]
            self.vel = (
                [0.7 * v + 0.3 * r for v, r in zip(self.vel or raw, raw, strict=True)]
                if dt < 0.5
                else [0.0] * 3
            )
        self.pos, self.t_pos = list(p), t_us

    def step(self):
        """(roll, pitch, yaw, thrust N) for this tick."""
        if self.pos is None:
            return 0.0, 0.0, self.yaw, MASS_KG * G
        vel = self.vel or [0.0] * 3
        rp, rv, ryaw, force = self.ref or (self.pos, [0.0] * 3, self.yaw, None)
        acc = []
        for i, (kp, kv, vmax) in enumerate(((1.2, 2.2, 0.5), (1.2, 2.2, 0.5), (2.0, 3.0, 0.6))):
            v_des = clip(rv[i] + kp * (rp[i] - self.pos[i]), -vmax, vmax)
            if i == 0 and self.wall is not None:  # slow down towards the wall: touch at about 0.1 m/s
                v_des = min(v_des, 0.1 + 0.8 * max(0.0, self.wall - self.pos[0]))
            acc.append(kv * (v_des - vel[i]))
        pressing = self.touch > 0.05 or (
            self.wall is not None and self.wall - self.pos[0] < 0.02 and rp[0] > self.wall
        )
        if pressing:  # hold the force pitch (touch pushing, no bounce): F_x = m a_north
            acc[0] = (force if force is not None else PUSH_N) / MASS_KG
        pitch_w = clip(-math.atan2(acc[0], G), -MAX_TILT, MAX_TILT)  # nose down accelerates north
        roll_w = clip(math.atan2(acc[1], G), -MAX_TILT, MAX_TILT)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        roll, pitch = s * pitch_w + c * roll_w, c * pitch_w - s * roll_w
        thrust = MASS_KG * (G - acc[2]) / max(0.5, math.cos(roll) * math.cos(pitch))
        return roll, pitch, ryaw, thrust


def frames(data):
    """The frames of one datagram, parsed on their own: a frame never spans datagrams, and mavutil's
    connections parse UDP as a stream (a truncated frame would swallow the start of the next datagram)."""
    rx = mavutil.mavlink.MAVLink(None)
    rx.robust_parsing = True  # bad CRC, garbage: BAD_DATA instead of an exception
    return [m for m in rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def main():
    host, port = os.environ["HIL_MAVLINK_URL"].split(":")[1:]
    plant = (host, int(port))
    with open(os.environ["HIL_CONFIG"]) as f:
        cfg = json.load(f)
    surface = cfg.get("surface")
    law = PD(surface["x_ned"] if surface else None, cfg.get("contact_offset_m", 0.312))
    # our own socket on a free port, sending to the plant's (pymavlink's "udp:" URL would bind the plant's)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    tx = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=191)

    def send(msg):
        sock.sendto(msg.pack(tx), plant)

    def heartbeat():
        send(
            tx.heartbeat_encode(
                mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4
            )
        )

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    parent, connected, last_hb, last_rx = os.getppid(), False, 0.0, time.monotonic()
    while os.getppid() == parent and time.monotonic() - last_rx < 30:  # exits when the harness is gone
        if not connected and time.monotonic() - last_hb > 0.5:
            heartbeat()
            last_hb = time.monotonic()
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        for msg in frames(data):
            connected, last_rx = True, time.monotonic()
            handle(law, msg, send, heartbeat)


def handle(law, msg, send, heartbeat):
    """One received frame: sensors and the reference update the law; SYSTEM_TIME is answered now."""
    kind = msg.get_type()
    if kind == "ATT_POS_MOCAP":
        law.on_mocap(msg.time_usec, (msg.x, msg.y, msg.z))
    elif kind == "ATTITUDE_QUATERNION" and all(map(math.isfinite, (msg.q1, msg.q2, msg.q3, msg.q4))):
        law.yaw = yaw_of((msg.q1, msg.q2, msg.q3, msg.q4))
    elif kind == "NAMED_VALUE_FLOAT" and msg.name == "TAC_FRONT" and math.isfinite(msg.value):
        law.touch = msg.value
    elif kind == "SET_POSITION_TARGET_LOCAL_NED":
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw)
        if all(math.isfinite(v) for v in vals):
            force = msg.afx if msg.type_mask & FORCE_SET and math.isfinite(msg.afx) else None
            law.ref = ([msg.x, msg.y, msg.z], [msg.vx, msg.vy, msg.vz], msg.yaw, force)
    elif kind == "SYSTEM_TIME":  # a tick: answer it now, with its own stamp
        roll, pitch, yaw, thrust = law.step()
        if msg.time_boot_ms % 1000 == 0:
            heartbeat()
        q = euler_to_quat(roll, pitch, yaw)
        t = clip(thrust / THRUST_FULL_SCALE_N, 0.0, 1.0)
        send(
            mavutil.mavlink.MAVLink_set_attitude_target_message(
                msg.time_boot_ms, 1, 1, IGNORE_RATES, q, 0, 0, 0, t
            )
        )


if __name__ == "__main__":
    main()
