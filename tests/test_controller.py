"""HybridOnline: the Controller protocol, closed-loop docking on the PWA model, bad inputs, yaw."""

import math

import numpy as np
import pytest

from controllers.base import ControlInput, Controller, Reference
from controllers.hybrid.controller import HybridOnline, rotate_tilt
from controllers.hybrid.pwa import pwa_system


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
