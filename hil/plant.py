"""The MuJoCo plant: the ASLquad, its rotors, its emulated low-level attitude loop, drag, and the world.

The vehicle is rigid-body MuJoCo; what a real autopilot would do below the attitude setpoint is emulated
here so that the closed-loop attitude behaves like the paper's eq. (1):
    lambda_ddot = -b * lambda - b_d * lambda_dot + c * lambda_ref   (lambda in roll, pitch, yaw)
The loop computes the Euler accelerations eq. (1) asks for, turns them into body torques, mixes torques and
total thrust into four rotor thrusts, and passes those through a first-order lag (different up and down
time constants) and the rotors' thrust limits. With zero lag and no saturation the response is eq. (1).
Angles handed in and out of the loop are in the wire's NED/FRD convention (pitch positive nose-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from hil.links.frames import quat_to_euler

ASSET = "aslquad.xml"
PAD_RADIUS_M = 0.015
PAD_FRONT_X_M = 0.297  # body x of the front pad centre, as in aslquad.xml
CONTACT_OFFSET_M = PAD_FRONT_X_M + PAD_RADIUS_M  # CoG to the front contact point along body x
PEN_OFFSET_Z_M = -0.042  # body z of the pen tip (below the CoG), as in aslquad.xml
CONTACT_SOLREF = (0.06, 0.7)  # time constant (s), damping ratio: as the pads in aslquad.xml
CONTACT_SOLIMP = (0.2, 0.5, 0.001)  # impedance: soft enough that 50 Hz attitude steps do not unload the pad


@dataclass(frozen=True)
class AxisLoop:
    """Closed-loop parameters of one attitude axis, eq. (1): b (1/s^2), b_d (1/s), c (1/s^2)."""

    b: float
    b_d: float
    c: float


@dataclass(frozen=True)
class AttitudeLoop:
    """The emulated autopilot's closed-loop attitude response: the plant's truth for eq. (1).

    Roll and pitch are the ASLquad grey-box values of DESIGN §8; yaw is slower, as multirotor yaw is.
    """

    roll: AxisLoop = AxisLoop(419.1, 54.9, 419.1)
    pitch: AxisLoop = AxisLoop(491.0, 59.71, 491.0)
    yaw: AxisLoop = AxisLoop(100.0, 20.0, 100.0)


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the emulated vehicle (SI). Scenario ``vehicle:`` keys override these."""

    mass_kg: float = 0.65
    inertia_kgm2: tuple[float, float, float] = (0.007, 0.007, 0.012)
    rotor_tau_up_s: float = 0.0125
    rotor_tau_down_s: float = 0.025
    rotor_max_thrust_n: float = 5.58  # 4 x 5.58 N = 3.5 m g
    drag_per_s: tuple[float, float, float] = (1.25, 1.25, 1.25)  # linear drag lambda, world x, y, z
    attitude: AttitudeLoop = field(default_factory=AttitudeLoop)


@dataclass(frozen=True)
class Wall:
    """A flat wall whose surface is the plane x = x_m (world), outward normal -x."""

    x_m: float = 2.0
    width_m: float = 6.0
    height_m: float = 4.0
    friction: float = 0.3


@dataclass(frozen=True)
class PipeWall:
    """A boiler pipe-wall: ``count`` vertical tubes whose front line is the plane x = x_m (world)."""

    x_m: float = 2.0
    tube_radius_m: float = 0.03
    pitch_m: float = 0.065
    count: int = 9
    height_m: float = 3.0
    friction: float = 0.6

    def tube_y(self) -> np.ndarray:
        """World y (m) of the tube axes, centred on y = 0."""
        return (np.arange(self.count) - (self.count - 1) / 2) * self.pitch_m


@dataclass(frozen=True)
class Obstacle:
    """A box obstacle (world, m): centre and half sizes."""

    center: tuple[float, float, float]
    half_size: tuple[float, float, float]


@dataclass(frozen=True)
class World:
    """The world the vehicle flies in: one inspected surface (wall or pipe-wall) and obstacles."""

    wall: Wall | None = field(default_factory=Wall)
    pipe_wall: PipeWall | None = None
    obstacles: tuple[Obstacle, ...] = ()

    def surface_x(self) -> float | None:
        """World x (m) of the inspected surface (a pipe-wall's front line), the controller's a-priori
        geometry."""
        if self.wall is not None:
            return self.wall.x_m
        return None if self.pipe_wall is None else self.pipe_wall.x_m


@dataclass
class Truth:
    """The plant's true state at one instant (world frame, FLU body; SI)."""

    t_us: int
    pos: np.ndarray
    quat: np.ndarray  # w, x, y, z, body FLU in world
    vel: np.ndarray
    angvel_body: np.ndarray  # FLU
    rpy_ned: tuple[float, float, float]  # roll, pitch, yaw in the wire's NED/FRD convention
    touch_n: tuple[float, float]  # front, back pad normal force
    rotor_thrust_n: np.ndarray
    accel_body: np.ndarray  # specific force, FLU
    gyro_body: np.ndarray  # FLU
    x_surface: float | None  # paper's x: front pad to surface (m), <= 0 in free flight

    @property
    def contact(self) -> bool:
        """True while either pad is pressed against something."""
        return max(self.touch_n) > 0.0


def model_xml(world: World) -> str:
    """The MJCF of the vehicle in ``world``, as compiled (also attached to the recording)."""
    return _spec(world).to_xml()


def _spec(world: World) -> mujoco.MjSpec:
    text = resources.files("hil.assets").joinpath(ASSET).read_text()
    spec = mujoco.MjSpec.from_string(text)
    if world.wall is not None:
        w = world.wall
        g = spec.worldbody.add_geom()
        g.name = "wall"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.05, w.width_m / 2, w.height_m / 2]
        g.pos = [w.x_m + 0.05, 0.0, w.height_m / 2]
        g.friction = [w.friction, 0.005, 0.0001]
        g.solref = list(CONTACT_SOLREF)
        g.solimp = [*CONTACT_SOLIMP, 0.5, 2.0]
        g.contype = 1
        g.conaffinity = 1
        g.rgba = [0.75, 0.7, 0.6, 1.0]
    if world.pipe_wall is not None:
        pw = world.pipe_wall
        for i, y in enumerate(pw.tube_y()):
            g = spec.worldbody.add_geom()
            g.name = f"tube{i}"
            g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            g.size = [pw.tube_radius_m, pw.height_m / 2, 0.0]
            g.pos = [pw.x_m + pw.tube_radius_m, float(y), pw.height_m / 2]
            g.friction = [pw.friction, 0.005, 0.0001]
            g.solref = list(CONTACT_SOLREF)
            g.solimp = [*CONTACT_SOLIMP, 0.5, 2.0]
            g.contype = 1
            g.conaffinity = 1
            g.rgba = [0.45, 0.42, 0.4, 1.0]
    for i, ob in enumerate(world.obstacles):
        g = spec.worldbody.add_geom()
        g.name = f"obstacle{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = list(ob.half_size)
        g.pos = list(ob.center)
        g.contype = 1
        g.conaffinity = 1
        g.rgba = [0.8, 0.2, 0.2, 1.0]
    return spec


WARNING_CHECK_US = 10_000  # read MuJoCo's warning counters every 10 ms of sim time (Plant.new_warning)


class Plant:
    """The MuJoCo plant. Time advances only through :meth:`step`; it never reads the wall clock."""

    def __init__(self, world: World, vehicle: VehicleParams, physics_dt_us: int = 1000) -> None:
        self.world = world
        self.vehicle = vehicle
        self.dt_us = physics_dt_us
        spec = _spec(world)
        self.model = spec.compile()
        self.model.opt.timestep = physics_dt_us * 1e-6
        m = self.model
        body = m.body("quad")
        m.body_mass[body.id] = vehicle.mass_kg
        m.body_inertia[body.id] = vehicle.inertia_kgm2
        for i in range(4):
            m.actuator_ctrlrange[i] = (0.0, vehicle.rotor_max_thrust_n)
        self.data = mujoco.MjData(m)
        self._body = body.id
        self._pad_sites = (m.site("pad_front").id, m.site("pad_back").id)
        self._pen_site = m.site("pen_tip").id
        self._bound_sites = np.array(
            [m.site(n).id for n in ("rotor0", "rotor1", "rotor2", "rotor3", "pad_front")]
        )
        self._s_touch = (m.sensor("touch_front").adr[0], m.sensor("touch_back").adr[0])
        self._s_acc = m.sensor("accel").adr[0]
        self._s_gyro = m.sensor("gyro").adr[0]
        self._mix_rows = [list(map(float, row)) for row in self._mixer_inverse()]
        dt = physics_dt_us * 1e-6
        self._alpha_up = 1.0 - math.exp(-dt / vehicle.rotor_tau_up_s) if vehicle.rotor_tau_up_s > 0 else 1.0
        self._alpha_down = (
            1.0 - math.exp(-dt / vehicle.rotor_tau_down_s) if vehicle.rotor_tau_down_s > 0 else 1.0
        )
        self._rotor = [0.0] * 4
        self.t_us = 0
        self.rotor_efficiency = [1.0] * 4  # thrust-loss faults scale a rotor's output
        self.external_force = np.zeros(3)  # world-frame force (N) from gusts, wall turbulence
        self.command = (0.0, 0.0, 0.0, vehicle.mass_kg * 9.81)
        self._warnings_seen = 0
        # Views into mjData (valid for its lifetime) and the loop's constants, for advance()'s hot path.
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._xf = self.data.xfrc_applied[self._body]
        self._sensordata, self._site_xpos = self.data.sensordata, self.data.site_xpos
        self._surface_x = world.surface_x()
        a = vehicle.attitude
        ix, iy, iz = vehicle.inertia_kgm2
        self._k = (
            a.roll.c, a.roll.b, a.roll.b_d, a.pitch.c, a.pitch.b, a.pitch.b_d,
            a.yaw.c, a.yaw.c - a.yaw.b, a.yaw.b_d, ix, iy, iz, iz - iy, ix - iz, iy - ix,
        )  # fmt: skip

    def _mixer_inverse(self) -> np.ndarray:
        m = self.model
        rows = np.zeros((4, 4))
        for i in range(4):
            sid = m.actuator_trnid[i, 0]
            x, y, _ = m.site_pos[sid]
            k = m.actuator_gear[i, 5]
            rows[:, i] = (1.0, y, -x, k)  # thrust, roll, pitch, yaw torque (FLU) per newton of rotor i
        return np.linalg.inv(rows)

    def reset(self, pos_world: np.ndarray, yaw_rad: float = 0.0) -> None:
        """Place the vehicle at rest, hovering, at ``pos_world`` (m) with yaw (rad, world, about +z)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = pos_world
        self.data.qpos[3:7] = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        hover = self.vehicle.mass_kg * 9.81
        self._rotor = [hover / 4] * 4
        # NED yaw is the negative of the world yaw about +z.
        self.command = (0.0, 0.0, -yaw_rad, hover)
        self.t_us = 0
        mujoco.mj_forward(self.model, self.data)

    def set_command(self, roll: float, pitch: float, yaw: float, thrust_n: float) -> None:
        """Attitude references (rad, NED/FRD Euler ZYX) and total thrust (N) for the emulated loop."""
        self.command = (roll, pitch, yaw, thrust_n)

    def step(self) -> None:
        """Advance one physics step: attitude loop, mixer, rotor lag, drag, MuJoCo."""
        self.advance(1)

    def advance(self, n: int) -> int:
        """Advance ``n`` physics steps (each: attitude loop, mixer, rotor lag, drag, MuJoCo) with the
        command, rotor efficiencies and external force as they are now; returns the steps done.

        Stops early, after the step where MuJoCo reset mjData (its time left the plant's clock), so that
        :meth:`new_warning` reports it at that step. The arithmetic is that of the plain per-step loop,
        operation for operation, on Python floats (the same IEEE doubles numpy would compute), so the
        trajectory is bit-identical whatever ``n`` the caller groups the steps by.
        """
        d = self.data
        qpos, qvel, ctrl, xf = self._qpos, self._qvel, self._ctrl, self._xf
        model = self.model
        mj_step = mujoco.mj_step
        atan2, asin, sin, cos, tan, remainder = (
            math.atan2,
            math.asin,
            math.sin,
            math.cos,
            math.tan,
            math.remainder,
        )
        (kr_c, kr_b, kr_bd, kp_c, kp_b, kp_bd, ky_c, ky_cb, ky_bd, ix, iy, iz, izy, ixz, iyx) = self._k
        m0, m1, m2, m3 = self._mix_rows
        fmax = self.vehicle.rotor_max_thrust_n
        a_up, a_down = self._alpha_up, self._alpha_down
        m_kg = self.vehicle.mass_kg
        lx, ly, lz = self.vehicle.drag_per_s
        rotor = self._rotor
        dt_us = self.dt_us
        two_pi = 2 * math.pi
        tol = 0.5e-6 * dt_us
        rr, pr, yr, thrust = self.command
        e0, e1, e2, e3 = self.rotor_efficiency
        ef0, ef1, ef2 = self.external_force.tolist()
        f0, f1, f2, f3 = rotor
        done = 0
        while done < n:
            _, _, _, w, x, qy, qz = qpos.tolist()
            # quat_to_euler of (w, x, -y, -z): FLU/world -> FRD/NED
            y = -qy
            z = -qz
            roll = atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            pitch = asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            yaw = atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            v0, v1, v2, wx, wy, wz = qvel.tolist()
            p, q, r = wx, -wy, -wz  # body rates FLU -> FRD
            sr, cr = sin(roll), cos(roll)
            cp, tp = cos(pitch), tan(pitch)
            droll = p + sr * tp * q + cr * tp * r
            dpitch = cr * q - sr * r
            dyaw = (sr * q + cr * r) / cp
            acc_roll = kr_c * rr - kr_b * roll - kr_bd * droll
            acc_pitch = kp_c * pr - kp_b * pitch - kp_bd * dpitch
            # c*yr - b*yaw written so that the yaw error wraps at +-pi.
            yerr = remainder(yr - yaw, two_pi)
            acc_yaw = ky_c * yerr + ky_cb * yaw - ky_bd * dyaw
            # Body angular accelerations that realise those Euler accelerations (W^-1, dW/dt * w neglected).
            wp = acc_roll - sin(pitch) * acc_yaw
            wq = cr * acc_pitch + sr * cp * acc_yaw
            wr = -sr * acc_pitch + cr * cp * acc_yaw
            # Body torques (FRD), then to FLU (flip y, z), then the mixer and each rotor's first-order lag.
            tx = ix * wp + izy * q * r
            ty = -(iy * wq + ixz * p * r)
            tz = -(iz * wr + iyx * p * q)
            c = m0[0] * thrust + m0[1] * tx + m0[2] * ty + m0[3] * tz
            c = 0.0 if c < 0.0 else (fmax if c > fmax else c)
            f0 += (a_up if c > f0 else a_down) * (c - f0)
            c = m1[0] * thrust + m1[1] * tx + m1[2] * ty + m1[3] * tz
            c = 0.0 if c < 0.0 else (fmax if c > fmax else c)
            f1 += (a_up if c > f1 else a_down) * (c - f1)
            c = m2[0] * thrust + m2[1] * tx + m2[2] * ty + m2[3] * tz
            c = 0.0 if c < 0.0 else (fmax if c > fmax else c)
            f2 += (a_up if c > f2 else a_down) * (c - f2)
            c = m3[0] * thrust + m3[1] * tx + m3[2] * ty + m3[3] * tz
            c = 0.0 if c < 0.0 else (fmax if c > fmax else c)
            f3 += (a_up if c > f3 else a_down) * (c - f3)
            ctrl[:] = (f0 * e0, f1 * e1, f2 * e2, f3 * e3)
            xf[:3] = (-m_kg * lx * v0 + ef0, -m_kg * ly * v1 + ef1, -m_kg * lz * v2 + ef2)
            mj_step(model, d)
            self.t_us += dt_us
            done += 1
            if abs(d.time - self.t_us * 1e-6) > tol:
                break  # MuJoCo reset mjData: new_warning says so at this step
        rotor[:] = (f0, f1, f2, f3)
        return done

    def new_warning(self, counters_every_us: int = WARNING_CHECK_US) -> str | None:
        """One line when MuJoCo has warned since the last call (unstable state, contact or constraint
        buffer full, bad control), else None; call it after each :meth:`step`.

        MuJoCo answers an unstable state (NaN, Inf or huge qacc) by resetting mjData, time included, and
        going on: a run would pass on a vehicle teleported back to the origin. That reset shows at every
        step as mjData.time leaving the plant's clock. The warning counters take ~20 us to read, so they
        are read every ``counters_every_us`` of sim time.
        """
        d = self.data
        t = self.t_us
        reset = abs(d.time - t * 1e-6) > 0.5e-6 * self.dt_us
        if not reset and t % counters_every_us:
            return None
        counts = d.warning.number
        total = int(counts.sum())
        if total == self._warnings_seen and not reset:
            return None
        self._warnings_seen = total
        raised = [
            f"{mujoco.mjtWarning(i).name} x{int(n)} (info {int(d.warning[i].lastinfo)})"
            for i, n in enumerate(counts)
            if n
        ]
        what = ", ".join(raised) or "mjData reset (time went back)"
        return f"simulation unstable at t={t / 1e6:.3f} s: MuJoCo {what}"

    def pen_tip(self) -> np.ndarray:
        """World position (m) of the pen tip."""
        return self.data.site_xpos[self._pen_site].copy()

    def vehicle_points(self) -> np.ndarray:
        """World positions (m) of the points that bound the vehicle: CoG, rotor centres, pads (6 x 3)."""
        out = np.empty((6, 3))
        out[0] = self._qpos[:3]
        out[1:] = self._site_xpos[self._bound_sites]
        return out

    def truth(self) -> Truth:
        """The true state now."""
        qpos = self._qpos
        x_surface = None
        sx = self._surface_x
        if sx is not None:
            x_surface = float(self._site_xpos[self._pad_sites[0], 0] + PAD_RADIUS_M - sx)
        w, x, y, z = qpos[3:7].tolist()
        sd = self._sensordata
        a, g = self._s_acc, self._s_gyro
        qvel = self._qvel
        return Truth(
            t_us=self.t_us,
            pos=qpos[:3].copy(),
            quat=qpos[3:7].copy(),
            vel=qvel[:3].copy(),
            angvel_body=qvel[3:6].copy(),
            rpy_ned=quat_to_euler((w, x, -y, -z)),  # quat_world_flu_to_ned_frd: y and z negated
            touch_n=(float(sd[self._s_touch[0]]), float(sd[self._s_touch[1]])),
            rotor_thrust_n=np.array(self._rotor) * np.array(self.rotor_efficiency),
            accel_body=sd[a : a + 3].copy(),
            gyro_body=sd[g : g + 3].copy(),
            x_surface=x_surface,
        )

    def contact_wrench(self) -> np.ndarray:
        """Total contact force (N, world) on the vehicle's pads from the world, and the torque about the CoG."""
        m, d = self.model, self.data
        total = np.zeros(6)
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if self._body not in (b1, b2):
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            frame = c.frame.reshape(3, 3)
            f_world = frame.T @ f6[:3]
            if b1 == self._body:
                f_world = -f_world
            total[:3] += f_world
            total[3:] += np.cross(c.pos - d.qpos[:3], f_world)
        return total


def asset_path() -> Path:
    """Path of the vehicle MJCF inside the package."""
    return Path(str(resources.files("hil.assets").joinpath(ASSET)))
