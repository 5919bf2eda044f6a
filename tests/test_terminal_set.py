"""The LQR terminal sets are positively invariant under the LQR law and satisfy the constraints."""

import numpy as np
import pytest
from scipy.spatial import HalfspaceIntersection

from controllers.hybrid.automaton import Mode
from controllers.hybrid.mpc import build_specs
from controllers.hybrid.terminal_set import Polyhedron, dlqr, lqr_terminal_set, max_positively_invariant
from controllers.model import VehicleModel

TOL = 1e-7


@pytest.fixture(scope="module")
def specs():
    return build_specs(VehicleModel())


def _reduced(sub, mode, specs):
    """(Polyhedron in z = [e_kept; p], embed z -> (e, p), and the check function)."""
    spec = getattr(specs, sub)
    ms = spec.modes[mode]
    t = ms.terminal
    pm = spec.pwa.modes[mode]
    n = spec.pwa.n
    full = np.hstack([t.H_e, t.H_p])
    keep = np.where(np.abs(full).max(axis=0) > 0)[0]
    poly = Polyhedron(full[:, keep], t.h)

    def embed(z):
        w = np.zeros(n + 1)
        w[keep] = z
        return w[:n], w[n:]

    def step_and_check(z):
        e, p = embed(z)
        x = e + ms.S[:, 0] * p[0]
        u = float(ms.L[0, 0] * p[0] - t.K[0] @ e)
        assert abs(u) <= spec.u_max + TOL
        assert np.all(ms.Hx @ x <= ms.hx + TOL)
        assert np.all(ms.Hr @ x <= ms.hr + TOL)
        if sub == "lon" and mode is Mode.FF:
            assert x[0] <= TOL
        e_next = (pm.A - pm.B @ t.K) @ e  # steady state x_s = S p, u_s = L p is an equilibrium
        assert t.contains(e_next, p, tol=TOL)

    return poly, step_and_check


def _hit_and_run(poly, rng, n):
    z, _ = poly.chebyshev_centre()
    out = []
    for _ in range(n):
        d = rng.normal(size=z.size)
        d /= np.linalg.norm(d)
        hd = poly.H @ d
        slack = poly.h - poly.H @ z
        with np.errstate(divide="ignore"):
            ratios = slack / hd
        tmax = np.min(ratios[hd > 1e-14], initial=np.inf)
        tmin = np.max(ratios[hd < -1e-14], initial=-np.inf)
        z = z + rng.uniform(tmin, tmax) * d
        out.append(z.copy())
    return out


CASES = [
    ("lon", Mode.FF),
    ("lon", Mode.PI),
    ("lat", Mode.FF),
    ("lat", Mode.PI),
    ("alt", Mode.FF),
    ("alt", Mode.PI),
]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("sub, mode", CASES)
def test_invariant_on_samples(specs, sub, mode):
    poly, check = _reduced(sub, mode, specs)
    rng = np.random.default_rng(11)
    for z in _hit_and_run(poly, rng, 400):
        check(z)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("sub, mode", CASES)
def test_invariant_on_vertices(specs, sub, mode):
    poly, check = _reduced(sub, mode, specs)
    centre, radius = poly.chebyshev_centre()
    assert radius > 0
    hs = HalfspaceIntersection(np.hstack([poly.H, -poly.h[:, None]]), centre)
    assert len(hs.intersections) > 0
    for v in hs.intersections:
        check(v)


@pytest.mark.timeout(10)
def test_double_integrator_known_case():
    # x+ = x + v, v+ = v + u: MPI set with |x| <= 1, |u| <= 1 is bounded, invariant, contains 0
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    ts = lqr_terminal_set(A, B, np.eye(2), np.eye(1), np.array([[1.0, 0], [-1.0, 0]]), np.ones(2), 1.0)
    assert ts.contains(np.zeros(2)) and not ts.contains(np.array([1.5, 0.0]))
    K, _ = dlqr(A, B, np.eye(2), np.eye(1))
    poly = max_positively_invariant(A - B @ K, np.vstack([np.eye(2)[:1], -np.eye(2)[:1], -K, K]), np.ones(4))
    assert poly.H.shape[0] >= 4
