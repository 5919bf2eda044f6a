"""PWA matrices (ZOH) agree with the continuous flow maps integrated by solve_ivp."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers.hybrid.automaton import Edge, Mode, flow_map
from controllers.hybrid.pwa import pwa_system
from controllers.model import VehicleModel

M = VehicleModel()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("sub", ["lon", "lat", "alt"])
@pytest.mark.parametrize("mode", [Mode.FF, Mode.PI])
def test_discrete_step_matches_ode(sub, mode):
    pwa = pwa_system(sub, M)
    fm = flow_map(sub, mode, M)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=pwa.n) * 0.3
        if sub == "lon" and mode is Mode.PI:
            x[:2] = 0.0
        u = float(rng.uniform(-0.5, 0.5))
        sol = solve_ivp(lambda t, z, u=u: fm(z, u), (0.0, M.Ts), x, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(pwa.step(mode, x, u), sol.y[:, -1], rtol=1e-8, atol=1e-10)


@pytest.mark.timeout(10)
def test_guards_and_reset():
    lon = pwa_system("lon", M)
    ff, pi = lon.modes[Mode.FF], lon.modes[Mode.PI]
    assert ff.in_guard(np.array([-0.1, 0.3, 0, 0]), 0.0) and not ff.in_guard(np.array([0.01, 0, 0, 0]), 0.0)
    assert pi.in_guard(np.array([0.0, 0.01, -0.1, 0]), 0.0)
    assert not pi.in_guard(np.array([0.0, 0.2, -0.1, 0]), 0.0)
    assert not pi.in_guard(np.array([-0.01, 0.0, -0.1, 0]), 0.0)
    # PI keeps x = xdot = 0; the docking reset zeroes xdot first
    x = lon.step(Mode.PI, np.array([0.0, 0.02, -0.05, 0.0]), -0.1, prev_mode=Mode.FF)
    assert x[0] == 0.0 and x[1] == 0.0
    np.testing.assert_allclose(
        lon.resets[Edge.DOCK] @ np.array([0, 1.0, 0, 0]), [0, 0, 0, -M.l_E * M.m / M.pitch_inertia]
    )
    assert pwa_system("lat", M).modes[Mode.PI].H.shape == (0, 4)
