"""HybridOnline: the Controller protocol, closed-loop docking on the PWA model, bad inputs, yaw, dead time."""

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers.base import ControlInput, Controller, Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.controller import HybridOnline, rotate_tilt
from controllers.hybrid.mpc import contact_stiffness
from controllers.hybrid.pwa import pwa_system
from controllers.model import VehicleModel


@pytest.fixture(scope="module")
def ctrl():
    return HybridOnline()


def _inp(x_lon, contact=False, ref=None, psi=0.0, x_lat=None, x_alt=None):
    return ControlInput(
        t=0.0,
        x_lon=np.asarray(x_lon, dtype=float),
        x_lat=np.zeros(4) if x_lat is None else np.asarray(x_lat, dtype=float),
        x_alt=np.array([-1.0, 0.0]) if x_alt is None else np.asarray(x_alt, dtype=float),
        psi=psi,
        contact=contact,
        ref=ref or Reference(x=-0.2, y=0.0, z=-1.0),
    )


@pytest.mark.timeout(30)
def test_protocol_and_hover(ctrl):
    typed: Controller = ctrl  # structural check by mypy; at run time, the protocol's members
    assert callable(typed.step) and isinstance(typed.name, str)
    assert ctrl.name == "hybrid-online"
    ctrl.reset()
    out = ctrl.step(_inp([-0.2, 0, 0, 0]))
    m = ctrl.model
    assert out.mode == "FF" and out.internals["feasible"] == 1.0
    assert abs(out.pitch) < 1e-6 and abs(out.roll) < 1e-6
    assert out.thrust == pytest.approx(m.m * m.g, abs=1e-6)
    for k in ("mode", "cost_lon", "cost_lat", "cost_alt", "sequence_index", "solve_time", "feasible"):
        assert k in out.internals


@pytest.mark.timeout(30)
def test_closed_loop_docking_and_force_tracking(ctrl):
    """From 0.3 m off the wall with x_ref 5 cm behind it: docks, then presses with ~F_ref, (11)-(12) hold."""
    ctrl.reset()
    m = ctrl.model
    lon = pwa_system("lon", m)
    x = np.array([-0.3, 0.0, 0.0, 0.0])
    contact = False
    ref = Reference(x=0.05, y=0.0, z=-1.0, force=0.8)
    docked_at = None
    for k in range(150):
        out = ctrl.step(_inp(x.copy(), contact, ref))
        if contact:
            x = lon.step("PI", x, out.pitch)
        else:
            x = lon.step("FF", x, out.pitch)
            if x[0] >= 0.0:  # plastic impact on the wall
                x[0] = x[1] = 0.0
                contact = True
                docked_at = k
        if docked_at is not None and k > docked_at + 10:
            assert out.mode == "PI"
            assert -m.m * m.g * x[2] >= 0.2 - 1e-6 and abs(x[2]) <= math.pi / 12
    assert docked_at is not None and docked_at < 100
    assert -m.m * m.g * x[2] == pytest.approx(0.8, abs=0.05)


@pytest.mark.timeout(30)
def test_nan_input_gives_fallback_not_exception(ctrl):
    ctrl.reset()
    n0 = ctrl.n_nonfinite
    out = ctrl.step(_inp([float("nan"), 0.0, 0.0, 0.0], x_alt=[float("nan"), 0.0]))
    assert out.internals["feasible"] == 0.0 and ctrl.n_nonfinite == n0 + 1
    assert all(math.isfinite(v) for v in (out.roll, out.pitch, out.yaw, out.thrust))


@pytest.mark.timeout(30)
def test_yaw_rotation(ctrl):
    assert rotate_tilt(0.1, 0.0, 0.0) == (0.1, 0.0)
    th, ph = rotate_tilt(0.1, 0.0, math.pi / 2)
    assert th == pytest.approx(0.0, abs=1e-12) and ph == pytest.approx(0.1)
    ctrl.reset()
    a = ctrl.step(_inp([-0.25, 0, 0, 0], ref=Reference(x=-0.2, y=0.0, z=-1.0)))
    ctrl.reset()
    b = ctrl.step(_inp([-0.25, 0, 0, 0], ref=Reference(x=-0.2, y=0.0, z=-1.0), psi=math.pi / 2))
    assert b.roll == pytest.approx(a.pitch, abs=1e-9) and b.pitch == pytest.approx(-a.roll, abs=1e-9)


def test_silent_tactile_leaves_contact_mode(ctrl):
    """Docked (PI), then the tactile input goes stale: contact is unknown, so the law must not go on
    claiming it (mode FF), and it docks again once the pads report contact."""
    ref = Reference(0.05, 0.0, -1.0, force=0.5)
    docked = [0.0, 0.0, -0.078, 0.0]
    for _ in range(3):
        out = ctrl.step(_inp(docked, contact=True, ref=ref))
    assert out.internals["mode"] == 1.0
    stale = ControlInput(
        0.0, np.array(docked), np.zeros(4), np.array([-1.0, 0.0]), 0.0, False, ref, tactile_fresh=False
    )
    assert ctrl.step(stale).internals["mode"] == 0.0
    assert ctrl.step(_inp(docked, contact=True, ref=ref)).internals["mode"] == 1.0


# -- input dead time (model keys tau_pitch, tau_roll) ----------------------------------------------------
def _rk4_delayed(f, x0, u_before, u_after, tau, n=4000):
    """x(tau) of x' = f(x, u(s - tau)) from x(0) = x0, with the command u_before in force until s = 0 and
    u_after from then on (so over [0, tau] the dead time still shows u_before), fixed-step RK4. The input
    is piecewise constant with its switch on a step boundary: each step holds its midpoint value."""
    h = tau / n
    x = np.array(x0, dtype=float)
    for k in range(n):
        u = u_before if (k + 0.5) * h - tau < 0.0 else u_after
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.timeout(30)
def test_dead_time_zero_leaves_the_state_untouched(ctrl):
    x = np.array([-0.3, 0.2, 0.05, -0.4])
    assert ctrl.model.dead_time("pitch") == 0.0 and ctrl.model.dead_time("roll") == 0.0
    for sub in ("lon", "lat"):
        for mode in (Mode.FF, Mode.PI):
            got = ctrl.predict_delay(sub, x, mode)
            assert got is x and np.array_equal(got, [-0.3, 0.2, 0.05, -0.4])


@pytest.mark.timeout(60)
def test_dead_time_prediction_matches_eq1_with_a_dead_time():
    """With tau > 0 the state the MPC starts from is the state tau later under (3)-(4) and eq. (1) with a
    dead time, driven by the command already sent (simulated here finely, by hand from the equations)."""
    b, bd, c = 966.1, 90.83, 966.1  # of the order of the identified default-lag pitch model
    model = VehicleModel(b_pitch=b, bd_pitch=bd, c_pitch=c, tau_pitch=0.016, tau_roll=0.012)
    ctl = HybridOnline(model)
    g, lam = model.g, model.lambda_lon_ff
    # a first tick sends a command; the next tick's prediction must use it
    out = ctl.step(_inp([-0.4, 0.3, 0.0, 0.0], x_lat=[0.1, 0.0, 0.0, 0.0]))
    u_lon, u_lat = out.pitch, out.roll  # psi = 0: surface frame = body frame
    assert abs(u_lon) > 1e-3 and abs(u_lat) > 1e-3  # the test needs commands that matter
    x = np.array([-0.3, 0.2, 0.05, -0.4])

    def lon_ff(s, u):
        return np.array([s[1], -lam * s[1] - g * s[2], s[3], -b * s[2] - bd * s[3] + c * u])

    k_c = contact_stiffness(model)

    def lon_pi(s, u):
        return np.array([0.0, 0.0, s[3], -(b - k_c) * s[2] - bd * s[3] + c * u])

    br, bdr, cr = model.attitude("roll")

    def lat_ff(s, u):
        return np.array(
            [s[1], -model.lambda_lat_ff * s[1] + g * s[2], s[3], -br * s[2] - bdr * s[3] + cr * u]
        )

    # u_after is what the MPC would send now; it must not show within tau
    cases = [
        ("lon", Mode.FF, x, lon_ff, u_lon, 0.016),
        ("lon", Mode.PI, np.array([0.0, 0.0, -0.05, 0.3]), lon_pi, u_lon, 0.016),
        ("lat", Mode.FF, x, lat_ff, u_lat, 0.012),
    ]
    for sub, mode, x0, f, u_prev, tau in cases:
        want = _rk4_delayed(f, x0, u_prev, u_after=0.17, tau=tau)
        got = ctl.predict_delay(sub, x0, mode)
        assert got == pytest.approx(want, rel=1e-7, abs=1e-9), (sub, mode)
        assert not np.allclose(got, x0)  # tau matters at this state


@pytest.mark.timeout(60)
def test_dead_time_controller_plans_from_the_predicted_state():
    """HybridOnline with tau > 0 gives the input the tau = 0 law gives at the predicted state."""
    model = VehicleModel(tau_pitch=0.016, tau_roll=0.012)
    ctl, ctl0 = HybridOnline(model), HybridOnline(replace(model, tau_pitch=0.0, tau_roll=0.0))
    assert ctl0.model == VehicleModel()
    first = _inp([-0.4, 0.3, 0.0, 0.0], x_lat=[0.1, 0.0, 0.0, 0.0])
    ctl.step(first)
    ctl0.step(first)
    x_lon, x_lat = np.array([-0.3, 0.25, -0.02, 0.3]), np.array([0.08, -0.05, 0.01, -0.2])
    pred_lon, pred_lat = ctl.predict_delay("lon", x_lon, Mode.FF), ctl.predict_delay("lat", x_lat, Mode.FF)
    out = ctl.step(_inp(x_lon, x_lat=x_lat))
    out0 = ctl0.step(_inp(pred_lon, x_lat=pred_lat))
    assert out.pitch == pytest.approx(out0.pitch, abs=1e-9) and out.roll == pytest.approx(out0.roll, abs=1e-9)
    out_raw = HybridOnline(VehicleModel()).step(_inp(x_lon, x_lat=x_lat))
    assert abs(out.pitch - out_raw.pitch) > 1e-4  # and the prediction changed the plan
