"""Hybrid MPC: constraints (8)-(12) along the prediction, docking sequence structure, fallback."""

import math

import numpy as np
import pytest

from controllers.base import Reference
from controllers.hybrid.automaton import Edge, Mode
from controllers.hybrid.bench import constant_sequence_index, feasible_cases, random_case, solve_case
from controllers.hybrid.mpc import (
    HybridMPC,
    MPCConfig,
    all_sequences,
    build_specs,
    is_docking_form,
    lon_reference,
    lon_spec,
    mode_sequences,
)
from controllers.model import VehicleModel

TOL = 1e-6
MODEL = VehicleModel()
CFG = MPCConfig()


@pytest.fixture(scope="module")
def specs():
    return build_specs(MODEL, CFG)


def _check_prediction(spec, sol, x0, case_mode):
    """Every constraint of (8)-(12), the guards and the terminal set on the predicted trajectory."""
    X, U, seq = sol.X, sol.U, sol.sequence
    N = spec.N
    assert seq[0] is case_mode
    assert np.all(np.abs(U) <= spec.u_max + TOL)
    # the prediction is the PWA recursion (with the docking reset)
    x = x0.copy()
    for k in range(N):
        prev = seq[k - 1] if k > 0 else None
        x = spec.pwa.step(seq[k], x, U[k], prev_mode=prev)
        np.testing.assert_allclose(X[k + 1], x, atol=1e-8)
    mg = MODEL.m * MODEL.g
    for k in range(1, N + 1):
        xk = X[k]
        mk = seq[k] if k < N else seq[-1]
        if spec.name == "lon":
            assert abs(xk[1]) <= CFG.v_max + TOL and abs(xk[3]) <= CFG.rate_max + TOL
            if mk is Mode.FF:
                assert xk[0] <= TOL
            else:
                assert abs(xk[0]) <= 1e-6
                if k >= CFG.rule_start:
                    assert -mg * xk[2] >= CFG.force_min - TOL  # (11)
                    assert abs(xk[2]) <= CFG.theta_contact_max + TOL  # (12)
                entering = k < N and seq[k - 1] is Mode.FF
                if entering:
                    assert abs(xk[1]) <= MODEL.dx_min + TOL
                elif k > 1 or case_mode is Mode.PI:
                    assert abs(xk[1]) <= 1e-6
        elif spec.name == "lat":
            assert abs(xk[1]) <= CFG.v_max + TOL and abs(xk[3]) <= CFG.rate_max + TOL
        else:
            assert abs(xk[1]) <= CFG.v_max + TOL


@pytest.mark.timeout(60)
def test_lon_predictions_respect_constraints(specs):
    mpc = HybridMPC(specs.lon, "daqp")
    cases = feasible_cases("lon", specs, mpc, 2000, seed=7)
    assert len(cases) == 2000
    n_pi = n_dock = 0
    for c in cases:
        sol = mpc.solve(c.x0, c.mode, c.mref)
        assert sol.feasible
        _check_prediction(specs.lon, sol, c.x0, c.mode)
        ms = specs.lon.modes[sol.sequence[-1]]
        e = sol.X[-1] - ms.S[:, 0] * c.mref.p[0 if sol.sequence[-1] is Mode.FF else 1]
        assert ms.terminal.contains(e, c.mref.p[[0 if sol.sequence[-1] is Mode.FF else 1]], tol=TOL)
        n_pi += c.mode is Mode.PI
        n_dock += c.mode is Mode.FF and sol.sequence[-1] is Mode.PI
    assert n_pi > 500 and n_dock >= 5  # both modes and some docking plans were exercised


@pytest.mark.timeout(30)
@pytest.mark.parametrize("sub", ["lat", "alt"])
def test_lat_alt_predictions_respect_constraints(specs, sub):
    spec = getattr(specs, sub)
    mpc = HybridMPC(spec, "daqp")
    cases = feasible_cases(sub, specs, mpc, 500, seed=8)
    assert len(cases) == 500
    for c in cases:
        sol = mpc.solve(c.x0, c.mode, c.mref, constant_sequence_index(mpc, c.mode))
        _check_prediction(spec, sol, c.x0, c.mode)


def _touch_and_go(seq):
    """FF^a PI^c FF^b with b >= 1: dock for c samples (c = 1, 2 seen), leave at once."""
    s = "".join("F" if m is Mode.FF else "P" for m in seq)
    return (
        "P" in s
        and not s.endswith("P")
        and not s.startswith("P")
        and "PF" in s
        and s.count("PF") == 1
        and s.count("FP") == 1
    )


@pytest.mark.timeout(40)
def test_docking_optimum_is_ff_then_pi_in_full_enumeration():
    """DESIGN Sec. 8 claim, measured: with all 2^6 sequences the optimum from free flight near the wall
    is FF^k PI^(N-k), except rare one-sample "touch-and-go" plans FF^a PI FF^b (the closure x <= 0 of
    the strict FF guard x < 0 lets a plan leave the wall right after docking). Measured 8 of 3142
    feasible states (0.25 %) with seed 5; the online sequence set (docking + undocking) excludes them.
    """
    N = 6
    spec = lon_spec(MODEL, CFG, N)
    mpc = HybridMPC(spec, "daqp", sequences=all_sequences(N))
    assert len(mpc.sequences) == 64
    rng = np.random.default_rng(5)
    n_feasible = n_docking = n_touch = 0
    for _ in range(1500):
        x0 = np.array(
            [
                rng.uniform(-0.012, 0.0),
                rng.uniform(-0.02, 0.08),
                rng.uniform(-0.15, 0.02),
                rng.uniform(-1.0, 0.5),
            ]
        )
        force = float(rng.uniform(0.25, 1.5))
        ref = Reference(x=float(rng.uniform(-0.02, 0.08)), y=0.0, z=0.0, force=force)
        sol = mpc.solve(x0, Mode.FF, lon_reference(MODEL, CFG, ref, x0, N))
        if not sol.feasible:
            continue
        n_feasible += 1
        if not is_docking_form(sol.sequence):
            assert _touch_and_go(sol.sequence), sol.sequence
            n_touch += 1
        n_docking += sol.sequence[-1] is Mode.PI
    assert n_feasible >= 100
    assert n_docking >= 30  # the claim is tested on states that do dock
    # measured with the closed-loop tuning (r_lon = 300, tilt_ref_max = 0.2, I_yy = 0.007): 11 of 988
    assert n_touch <= 0.02 * n_feasible


@pytest.mark.timeout(20)
def test_sequences_enumeration():
    seqs = mode_sequences(10)
    assert len(seqs) == 20 and len(set(seqs)) == 20
    assert all(is_docking_form(s) for s in seqs[:11]) and not is_docking_form(seqs[12])


@pytest.mark.timeout(20)
@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_infeasible_and_nan_give_fallback(specs, solver):
    mpc = HybridMPC(specs.lon, solver)
    ref = Reference(x=0.05, y=0.0, z=0.0)
    # 1 mm from the surface at 1.4 m/s: cannot stop (FF) and cannot dock at |xdot| <= dx_min
    x0 = np.array([-0.001, 1.4, 0.0, 0.0])
    sol = mpc.solve(x0, Mode.FF, lon_reference(MODEL, CFG, ref, x0, 10))
    assert not sol.feasible and math.isfinite(sol.u0) and abs(sol.u0) <= specs.lon.u_max
    assert mpc.n_fallback == 1 and mpc.n_nonfinite == 0
    x_nan = np.array([np.nan, 0.0, 0.0, 0.0])
    sol = mpc.solve(x_nan, Mode.FF, lon_reference(MODEL, CFG, ref, np.zeros(4), 10))
    assert not sol.feasible and math.isfinite(sol.u0) and sol.reason == "non-finite input"
    ref_nan = Reference(x=float("nan"), y=0.0, z=0.0)
    sol = mpc.solve(np.zeros(4), Mode.FF, lon_reference(MODEL, CFG, ref_nan, np.zeros(4), 10))
    assert not sol.feasible and sol.u0 == 0.0
    assert mpc.n_nonfinite == 2 and mpc.n_fallback == 3


@pytest.mark.timeout(40)
def test_osqp_agrees_with_daqp(specs):
    d, o = HybridMPC(specs.lon, "daqp"), HybridMPC(specs.lon, "osqp")
    rng = np.random.default_rng(9)
    n = 0
    for _ in range(400):
        c = random_case("lon", specs, rng)
        sd, so = d.solve(c.x0, c.mode, c.mref), o.solve(c.x0, c.mode, c.mref)
        if not (sd.feasible and so.feasible):
            continue
        n += 1
        assert so.cost == pytest.approx(sd.cost, rel=1e-4, abs=1e-4)
        assert so.u0 == pytest.approx(sd.u0, abs=2e-3)
    assert n > 50


@pytest.mark.timeout(10)
def test_unknown_solver(specs):
    with pytest.raises(ValueError, match="gurobi"):
        HybridMPC(specs.lat, "gurobi")
    assert solve_case(HybridMPC(specs.alt), random_case("alt", specs, np.random.default_rng(0)))[1] > 0
    assert Edge.DOCK.value == (Mode.FF, Mode.PI)
