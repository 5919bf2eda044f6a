"""mp-QP solver: regions reproduce the QP optimum and cover exactly its feasible set; raw_qp == mpc.py."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

from controllers.hybrid.bench import random_case
from controllers.hybrid.explicit import (
    TableSpec,
    reduce_qp,
    reference_manifold,
    table_key_layout,
    table_specs,
)
from controllers.hybrid.mpc import HybridMPC, MPCConfig, build_specs
from controllers.hybrid.mpqp import MPQP, solve_mpqp
from controllers.hybrid.parametric import RefLayout, check_raw, raw_qp
from controllers.model import VehicleModel


def _double_integrator(N: int = 6) -> MPQP:
    """Condensed MPC of a double integrator: |u| <= 1, |v_k| <= 1, parameter x0 in a box."""
    Ts = 0.1
    A = np.array([[1, Ts], [0, 1]])
    B = np.array([[0.5 * Ts**2], [Ts]])
    n = 2
    Sx = np.zeros(((N + 1) * n, n))
    Su = np.zeros(((N + 1) * n, N))
    Sx[:n] = np.eye(n)
    for k in range(N):
        Sx[(k + 1) * n : (k + 2) * n] = A @ Sx[k * n : (k + 1) * n]
        Su[(k + 1) * n : (k + 2) * n] = A @ Su[k * n : (k + 1) * n]
        Su[(k + 1) * n : (k + 2) * n, k] += B[:, 0]
    Q = np.kron(np.eye(N + 1), np.diag([1.0, 0.1]))
    H = 2 * (Su.T @ Q @ Su + 0.1 * np.eye(N))
    F = 2 * Su.T @ Q @ Sx
    rows, b, S = [], [], []
    for i in range(N):
        e = np.zeros(N)
        e[i] = 1
        rows += [e, -e]
        b += [1.0, 1.0]
        S += [np.zeros(n), np.zeros(n)]
    for k in range(1, N + 1):
        for s in (1, -1):
            rows.append(s * Su[k * n + 1])
            b.append(1.0)
            S.append(-s * Sx[k * n + 1])
    return MPQP(
        H,
        F,
        np.zeros(N),
        np.array(rows),
        np.array(b),
        np.array(S),
        np.zeros(len(b), bool),
        np.array([-3.0, -1.5]),
        np.array([3.0, 1.5]),
    )


def test_regions_reproduce_qp_and_cover_feasible_set() -> None:
    p = _double_integrator()
    sol = solve_mpqp(p, n_check=500)
    assert sol.stats["complete"] == 1.0 and len(sol.regions) > 20
    rng = np.random.default_rng(7)
    n_feas = n_infeas = 0
    for _ in range(1000):
        z = rng.uniform(p.lo, p.hi)
        U, _, flag, _ = daqp.solve(
            p.H,
            p.F @ z,
            p.A,
            p.b + p.S @ z,
            np.full(len(p.b), -1e30),
            np.zeros(len(p.b), dtype=np.intc),
            primal_tol=1e-10,
        )
        inside = [r for r in sol.regions if r.contains(z, 1e-9)]
        if flag != 1:
            n_infeas += 1
            assert not inside, "a region covers a parameter where the QP is infeasible"
            continue
        n_feas += 1
        assert inside, f"feasible parameter {z} not covered"
        J = 0.5 * U @ p.H @ U + (p.F @ z) @ U
        for r in inside:
            np.testing.assert_allclose(r.Fu @ z + r.Gu, U, atol=1e-7)
            assert abs(z @ r.Q @ z + r.f @ z + r.g - J) <= 1e-8 * (1 + abs(J))
    assert n_feas > 500 and n_infeas > 10  # both kinds of parameter were exercised


def test_raw_qp_matches_mpc_solve() -> None:
    model = VehicleModel.from_mapping({"N": 3})
    specs = build_specs(model)
    rng = np.random.default_rng(3)
    for sub in ("lon", "lat", "alt"):
        spec = getattr(specs, sub)
        mpc = HybridMPC(spec)
        layout = RefLayout(spec.N, spec.pwa.ny, spec.pwa.n)
        raws = [raw_qp(q, layout) for q in mpc._qps]
        n_ok = 0
        for _ in range(60):
            c = random_case(sub, specs, rng)
            for q, r in zip(mpc._qps, raws, strict=True):
                if q.seq[0] is c.mode:
                    assert check_raw(q, r, layout, c.x0, c.mref) < 1e-9
                    n_ok += 1
        assert n_ok > 60


def test_reduction_refuses_missing_parameter() -> None:
    """Dropping the reference velocity from the lateral parameters must be detected, not ignored."""
    model = VehicleModel.from_mapping({"N": 3})
    cfg = MPCConfig()
    specs = build_specs(model, cfg)
    ts = next(t for t in table_specs(model, cfg) if t.key == "lat/FF")
    man = reference_manifold(ts, model, cfg, 3, n_samples=100)
    layout = table_key_layout(specs.lat)
    from controllers.hybrid.explicit import zeta_matrix

    Zv = zeta_matrix(ts, layout)
    keep = [i for i, nm in enumerate(ts.names) if nm != "vy"]
    small = TableSpec(
        "lat",
        ts.mode,
        tuple(ts.names[i] for i in keep),
        tuple(ts.lo[i] for i in keep),
        tuple(ts.hi[i] for i in keep),
    )
    qp = HybridMPC(specs.lat)._qps[0]
    with pytest.raises(ValueError, match="depends on more than"):
        reduce_qp(raw_qp(qp, layout), man, Zv[keep], small)
    reduce_qp(raw_qp(qp, layout), man, Zv, ts)  # the full set suffices
