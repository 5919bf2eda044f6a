"""``HybridOnline``: the paper's hybrid MPC, solved online, behind the ``Controller`` protocol.

Per tick: the longitudinal mode comes from the guard map (Table I) on the tactile flag and the
velocity; the lateral/altitude automata follow it through the auxiliary boolean. The longitudinal MPC
enumerates its admissible sequences; lateral and altitude solve one QP each along the chosen
longitudinal mode sequence (their mode is the auxiliary boolean, predicted to switch when lon docks).

Frames: the input is in the surface frame (x towards the surface, NED/FRD), psi is the yaw of the body
relative to it. theta/phi of the state are yaw-relative Euler angles, so they (and their rates) are
rotated by -psi into the surface frame, and the commanded theta_r/phi_r are rotated back by psi
(paper Sec. III-E); with psi = 0 both rotations are the identity.
Thrust: (m g + T_r) / (cos phi cos theta) with the estimated attitude, cos product floored at cos^2(45 deg).
Input dead time (model keys tau_pitch, tau_roll > 0): the lon/lat state the MPC starts from is predicted
tau ahead (:meth:`HybridOnline.predict_delay`), so that the plan's first input acts on the state it will
meet; with tau = 0 (the default) the measured state is used as is.
Touch-down: once the lon MPC's plan docks within TOUCHDOWN_STEPS samples, the last ticks before the
tactile contact apply the PI mode's MPC (staying in contact) instead of re-planning the docking
(:meth:`HybridOnline._touchdown_phase`); the mode stays FF until the guard map sees the contact.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from controllers.base import ControlInput, ControlOutput, Reference
from controllers.hybrid.automaton import Mode, aux_mode, flow_map, next_mode
from controllers.hybrid.mpc import (
    DEFAULT_SOLVER,
    HybridMPC,
    MPCConfig,
    MPCSolution,
    alt_reference,
    build_specs,
    is_docking_form,
    lat_reference,
    lon_reference,
)
from controllers.hybrid.pwa import zoh
from controllers.model import VehicleModel
from hil.links.contract import ControllerConfig

FORCE_RATE_N_S = 0.5  # largest change of the tracked contact force per second (N/s)
# A docking plan that touches within this many samples (80 ms, the order of the closed-loop pitch's slow
# pole, ~0.1 s) starts the touch-down. Measured on dock_wall seeds 1-12 (hybrid-online): 3, 4 and 6 all
# dock without lift-off (pitch at the touch -0.049 ... -0.067 rad, min force 0.34-0.43 N); the touch
# speed grows with it (0.07-0.11, 0.08-0.11, 0.11-0.13 m/s).
TOUCHDOWN_STEPS = 4


def rotate_tilt(theta: float, phi: float, psi: float) -> tuple[float, float]:
    """Rotate a (pitch, roll) tilt pair from the surface frame into a frame yawed by psi (rad).

    Small-angle acceleration a = g [-theta, phi] rotates like a planar vector:
    theta_b = cos(psi) theta - sin(psi) phi, phi_b = sin(psi) theta + cos(psi) phi.
    """
    c, s = math.cos(psi), math.sin(psi)
    return c * theta - s * phi, s * theta + c * phi


class HybridOnline:
    """Online hybrid MPC controller (name "hybrid-online").

    Parameters: ``model`` (defaults to the paper's figures), ``solver`` ('daqp' or 'osqp'),
    ``config`` (weights and limits). Building takes about a second (LQR + MPI sets + QP matrices).
    """

    name = "hybrid-online"
    obstacle_avoidance = True  # the runtime wraps it in the coupled law (14) when the config has guards

    def __init__(
        self, model: VehicleModel | None = None, solver: str = DEFAULT_SOLVER, config: MPCConfig | None = None
    ) -> None:
        self.model = VehicleModel() if model is None else model
        self.config = MPCConfig() if config is None else config
        self.specs = build_specs(self.model, self.config)
        self.solver = solver
        self.lon = HybridMPC(self.specs.lon, solver)
        self.lat = HybridMPC(self.specs.lat, solver)
        self.alt = HybridMPC(self.specs.alt, solver)
        self.mode = Mode.FF
        self._xdot_prev = 0.0
        self.n_nonfinite = 0
        self.n_fallback = 0
        self._force: float | None = None  # the rate-limited force reference (N)
        # Dead-time predictor: per subsystem with tau > 0, the exact ZOH map over tau of each mode's flow,
        # x(t + tau) = A x(t) + B u_prev + f, and the last tilt command sent (rad, surface frame).
        taus = {"lon": self.model.dead_time("pitch"), "lat": self.model.dead_time("roll")}
        self._delay_maps = {
            sub: {mode: zoh(flow_map(sub, mode, self.model), tau) for mode in (Mode.FF, Mode.PI)}
            for sub, tau in taus.items()
            if tau > 0.0
        }
        self._u_sent = {"lon": 0.0, "lat": 0.0}  # before the first answer the plant holds level
        # Touch-down (see _touchdown_phase): the sequence that stays in contact over the whole horizon,
        # the last feasible FF plan that docks as (tick, samples to its touch), the tick the touch-down
        # began (None: not in it), and a tick counter (sim ticks of this controller, not wall time).
        self._stay_in_contact = self.lon.sequences.index(tuple([Mode.PI] * self.model.N))
        self._dock_plan: tuple[int, int] | None = None
        self._touchdown: int | None = None
        self._touchdown_unsure = False  # the touch-down began on the estimate's uncertainty (sigma_x)
        self._tick = 0
        self.n_touchdown = 0  # ticks spent in the touch-down

    def reset(self, config: ControllerConfig | None = None) -> None:
        """Back to free flight, counters kept (the run's config changes nothing the law holds)."""
        self.mode = Mode.FF
        self._xdot_prev = 0.0
        self._dock_plan = None
        self._touchdown = None

    def _touchdown_phase(
        self, mode: Mode, s_lon: MPCSolution, x_lon: np.ndarray, fresh: bool, sigma_x: float = 0.0
    ) -> bool:
        """Whether this tick belongs to the touch-down: the last samples of a docking, before the touch.

        Why: the docking sequences FF^k PI^(N-k) must reach x = 0 exactly at a sample with |xdot| <= dx_min.
        The touch happens between samples, the plant does not follow the model exactly (rotor lag), and
        the closer the touch, the fewer inputs are left to re-time it: the re-planned first input swings
        between +-0.2 rad from tick to tick, the plans delay the touch by braking nose-up, and the last
        1-3 ticks have no feasible sequence at all, so the documented fallback (the FF LQR law towards its
        terminal target 1 cm off the surface) brakes nose-up too. Measured on dock_wall (seeds 1-12, before
        this): the pad touched at theta = -0.002 ... +0.040 rad, i.e. without pushing (F_x <= 0.013 N), the
        compliant pad threw the vehicle back (seeds 1, 3, 9: xdot -0.025 ... -0.04 m/s), the PI law's step to
        the force pitch (-0.2 rad at first) swung the pad, 4.2 cm below the CoG, further off: 3.2-4.6 mm
        of lift-off after 50-70 ms of contact, and rule (11) decided by the last sample before it. Open
        loop on the plant, a touch with the force pitch already held does not lift off at 0.02-0.09 m/s;
        with theta = 0 it does at any of those speeds.

        So once the MPC's plan docks within TOUCHDOWN_STEPS samples (or, on a tick without a feasible
        sequence, the last docking plan's touch is that close), the input comes from the PI mode's MPC at
        the pinned state (x = xdot = 0, staying in contact): the vehicle presses towards the surface with
        the force pitch and touches pushing. It also begins, while approaching, once the estimated gap is
        within ``sigma_x`` (the estimate's 1-sigma, m) and that exceeds those samples' travel: with mocap
        lost the gap is dead-reckoned and can be off by more than the last samples cover (measured on
        dock_position_loss with mocap noise 5x, IMU noise 3x, seed 1: the plan was still braking, all FF,
        while the estimate was 17 mm short; the pad touched at theta = +0.033 rad, lifted off 6.3 mm, and
        rule (11) failed at 0.145 N). It ends on contact (the guard map's PI), after one horizon
        without it, or when the tactile input is stale (contact unknown: no pressing on a guess).
        """
        N = self.model.N
        if mode is Mode.PI or not fresh or not bool(np.all(np.isfinite(x_lon))):
            self._touchdown = None
            self._dock_plan = None
            return False
        unsure = sigma_x > 0.0 and -float(x_lon[0]) <= sigma_x  # the surface may be here already
        # No contact within a horizon: the estimate was off, plan afresh; but not while a touch-down begun
        # on the estimate's uncertainty is still within it (the estimate, clamped at the surface, would
        # plan a hover there and the pad would meet the wall level and unsettled).
        expired = self._touchdown is not None and self._tick - self._touchdown >= N
        if expired and not (self._touchdown_unsure and unsure):
            self._touchdown = None
        if s_lon.feasible:
            k = sum(1 for q in s_lon.sequence if q is Mode.FF) if is_docking_form(s_lon.sequence) else N
            self._dock_plan = (self._tick, k) if 1 <= k < N else None
        if self._touchdown is None and self._dock_plan is not None:
            t_plan, k = self._dock_plan
            if self._tick - t_plan < N and k - (self._tick - t_plan) <= TOUCHDOWN_STEPS:
                self._touchdown = self._tick
        # Approaching with an estimate less certain than the travel the last TOUCHDOWN_STEPS samples cover
        # (a mocap blackout), and the surface may already be there. With mocap the window is wider than
        # sigma_x and this never fires: the docking plan times the touch as before.
        travel = float(x_lon[1]) * TOUCHDOWN_STEPS * self.model.Ts
        if self._touchdown is None:
            self._touchdown_unsure = 0.0 < travel < sigma_x and unsure
            if self._touchdown_unsure:
                self._touchdown = self._tick
        return self._touchdown is not None

    def predict_delay(self, sub: str, x: np.ndarray, mode: Mode) -> np.ndarray:
        """State of subsystem ``sub`` ('lon', 'lat') tau (its axis's dead time, s) after ``x``, in ``mode``.

        Over the next tau the attitude loop still answers the command already sent (the previous tick's),
        whatever the MPC decides now; the MPC's first input takes effect only then, so the plan starts
        from there (a Smith-predictor-style compensation of the dead time of (1)). ``x`` unchanged (the
        same array) when tau = 0."""
        maps = self._delay_maps.get(sub)
        if maps is None:
            return x
        A, B, f = maps[mode]
        return np.asarray(A @ x + B[:, 0] * self._u_sent[sub] + f)

    def _limit_force(self, ref: Reference, dt: float) -> Reference:
        """The mission's force reference, rate-limited to FORCE_RATE_N_S: a force step is a pitch step,
        and pitching about the CoG swings the pad (below the CoG) off the wall faster than the thrust
        can follow; a prefilter on the reference keeps the pad on it (measured: 1.5 mm lift-off at a
        0.5 N step without it)."""
        if ref.force is None or not math.isfinite(ref.force):
            return ref
        if self._force is None:
            self._force = float(ref.force)
        step = FORCE_RATE_N_S * dt
        self._force += min(max(float(ref.force) - self._force, -step), step)
        return replace(ref, force=self._force)

    def step(self, inp: ControlInput) -> ControlOutput:
        """Compute the attitude/thrust setpoint for one tick (never raises on bad numbers)."""
        t0 = time.perf_counter()
        self._tick += 1
        m = self.model
        N = m.N
        psi = float(inp.psi) if math.isfinite(inp.psi) else 0.0
        x_lon = np.array(inp.x_lon, dtype=float).reshape(4)
        x_lat = np.array(inp.x_lat, dtype=float).reshape(4)
        x_alt = np.array(inp.x_alt, dtype=float).reshape(2)
        # attitude into the surface frame (inverse of rotate_tilt)
        x_lon[2], x_lat[2] = rotate_tilt(x_lon[2], x_lat[2], -psi)
        x_lon[3], x_lat[3] = rotate_tilt(x_lon[3], x_lat[3], -psi)
        finite_in = bool(
            np.all(np.isfinite(x_lon)) and np.all(np.isfinite(x_lat)) and np.all(np.isfinite(x_alt))
        )
        if not finite_in:
            self.n_nonfinite += 1
        # guard map (Table I) on the tactile flag and xdot
        xdot = float(x_lon[1])
        self.mode = next_mode(self.mode, bool(inp.contact), xdot, self._xdot_prev, m.dx_min)
        if self.mode is Mode.PI and not inp.tactile_fresh:
            # The tactile input went silent (a bus-off, a dead sensor): contact is unknown, and Table I
            # keeps PI only on s = 1. Plan as free flight (which holds off the surface) and dock again
            # through the guard map once the pads report.
            self.mode = Mode.FF
        if math.isfinite(xdot):
            self._xdot_prev = xdot
        mode_lon = self.mode
        if mode_lon is Mode.PI:
            x_lon[0] = 0.0  # pinned in contact
            x_lon[1] = 0.0
        elif math.isfinite(x_lon[0]):
            x_lon[0] = min(x_lon[0], 0.0)  # FF domain x <= 0
        mode_aux = aux_mode(mode_lon)
        if self._delay_maps:
            x_lon = self.predict_delay("lon", x_lon, mode_lon)
            if mode_lon is Mode.FF and math.isfinite(x_lon[0]):
                x_lon[0] = min(x_lon[0], 0.0)  # FF domain again: a touch is sensed (guard map), not predicted
            x_lat = self.predict_delay("lat", x_lat, mode_aux)
        ref = self._limit_force(inp.ref, inp.dt)
        r_lon = lon_reference(m, self.config, ref, x_lon, N)
        s_lon = self.lon.solve(x_lon, mode_lon, r_lon)
        seq_idx = s_lon.sequence_index if s_lon.feasible else None
        touchdown = self._touchdown_phase(mode_lon, s_lon, x_lon, inp.tactile_fresh, float(inp.sigma_x))
        if touchdown:
            # the PI mode's MPC from the pinned state (as the PI branch above pins it), staying in contact;
            # lat/alt keep their own (FF) sequences: the auxiliary boolean switches with the guard, not here
            self.n_touchdown += 1
            x_pin = x_lon.copy()
            x_pin[0] = x_pin[1] = 0.0
            s_lon = self.lon.solve(
                x_pin, Mode.PI, lon_reference(m, self.config, ref, x_pin, N), self._stay_in_contact
            )
            seq_idx = None
        # lat/alt: along lon's chosen sequence (aux boolean), else their own current-mode sequences
        r_lat = lat_reference(m, self.config, ref, x_lat, N)
        s_lat = self.lat.solve(x_lat, mode_aux, r_lat, seq_idx)
        if not s_lat.feasible and seq_idx is not None:
            s_lat = self.lat.solve(x_lat, mode_aux, r_lat)
        r_alt = alt_reference(m, self.config, ref, x_alt, N)
        s_alt = self.alt.solve(x_alt, mode_aux, r_alt, seq_idx)
        if not s_alt.feasible and seq_idx is not None:
            s_alt = self.alt.solve(x_alt, mode_aux, r_alt)
        feasible = s_lon.feasible and s_lat.feasible and s_alt.feasible
        if not feasible:
            self.n_fallback += 1
        theta_r, phi_r = rotate_tilt(s_lon.u0, s_lat.u0, psi)
        for sub, u0 in (("lon", s_lon.u0), ("lat", s_lat.u0)):
            if math.isfinite(u0):
                self._u_sent[sub] = float(u0)
        th_est = float(inp.x_lon[0 + 2]) if math.isfinite(inp.x_lon[2]) else 0.0
        ph_est = float(inp.x_lat[2]) if math.isfinite(inp.x_lat[2]) else 0.0
        tilt = max(math.cos(th_est) * math.cos(ph_est), math.cos(math.pi / 4) ** 2)
        thrust = (m.m * m.g + s_alt.u0) / tilt
        yaw = float(ref.yaw) if math.isfinite(ref.yaw) else psi
        internals: dict[str, float] = {
            "mode": 1.0 if mode_lon is Mode.PI else 0.0,
            "cost_lon": s_lon.cost,
            "cost_lat": s_lat.cost,
            "cost_alt": s_alt.cost,
            "sequence_index": float(s_lon.sequence_index),
            "feasible": 1.0 if feasible else 0.0,
            "feasible_lon": 1.0 if s_lon.feasible else 0.0,
            "feasible_lat": 1.0 if s_lat.feasible else 0.0,
            "feasible_alt": 1.0 if s_alt.feasible else 0.0,
            "solve_time_lon": s_lon.solve_time,
            "solve_time_lat": s_lat.solve_time,
            "solve_time_alt": s_alt.solve_time,
            "solve_time": time.perf_counter() - t0,
            "n_fallback": float(self.n_fallback),
            "n_nonfinite": float(self.n_nonfinite),
            "touchdown": 1.0 if touchdown else 0.0,
            "n_touchdown": float(self.n_touchdown),
            "theta_r": theta_r,
            "phi_r": phi_r,
            "T_r": s_alt.u0,
            # the wire's INTERNAL_FIELDS names (hil.links.protocol), so the recording carries them
            "sequence": float(s_lon.sequence_index),
            "cost": s_lon.cost + s_lat.cost + s_alt.cost,
            "force_est": -m.m * m.g * th_est,  # model output F_x ~= -m g theta (N), from the estimate
        }
        return ControlOutput(
            roll=float(phi_r),
            pitch=float(theta_r),
            yaw=yaw,
            thrust=float(thrust),
            mode=str(mode_lon),
            internals=internals,
        )
