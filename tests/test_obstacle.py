"""Obstacle avoidance (paper Sec. III-D, eq. (14)): coupled model, guard constraints, wrapper, closed loop."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from controllers.base import ControlInput, ControlOutput, Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.mpc import MPCConfig, build_specs
from controllers.hybrid.obstacle import (
    FACES,
    NX,
    POS,
    SLICES,
    CoupledMPC,
    GuardBox,
    ObstacleAvoidance,
    braking_penetration,
    coupled_pwa,
    guards_from_config,
)
from controllers.hybrid.pwa import pwa_system
from controllers.model import VehicleModel
from tests.conftest import SCENARIOS, hil

MODEL = VehicleModel()
BOX = GuardBox(np.array([-3.0, 0.0, -1.5]), np.array([0.45, 0.45, 0.45]))


@pytest.fixture(scope="module")
def mpc() -> CoupledMPC:
    return CoupledMPC(build_specs(MODEL, MPCConfig()), [BOX])


def test_coupled_model_matches_the_three_decoupled_pwa_models() -> None:
    """Free flight (and persistent contact): one coupled step = the lon, lat, alt PWA steps side by side."""
    cp = coupled_pwa(MODEL)
    parts = {name: pwa_system(name, MODEL) for name in SLICES}
    rng = np.random.default_rng(1)
    for mode in (Mode.FF, Mode.PI):
        for _ in range(50):
            s = rng.normal(size=NX)
            u = rng.normal(size=3) * np.array([0.3, 0.3, 3.0])
            got = cp.step(mode, s, u)
            want = np.concatenate(
                [
                    parts[name].modes[mode].step(s[sl], float(u[j]))
                    for j, (name, sl) in enumerate(SLICES.items())
                ]
            )
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_guard_box_from_ned_uses_the_node_surface_coordinate() -> None:
    cfg = {
        "surface": {"x_ned": 2.8},
        "contact_offset_m": 0.312,
        "guards_ned": [{"center": [0.6, 0.0, -1.0], "half_size": [0.45, 0.45, 0.45]}],
    }
    (g,) = guards_from_config(cfg)
    np.testing.assert_allclose(g.center, [0.6 + 0.312 - 2.8, 0.0, -1.0])
    assert g.distance(g.center) == 0.0
    assert g.distance(g.center + np.array([0.0, 0.0, 1.45])) == pytest.approx(1.0)


def _random_near_guard(rng: np.random.Generator, tau: np.ndarray) -> np.ndarray:
    """A state outside the guard, within 0.3 m of it, small tilt, velocity up to 0.5 m/s per axis but
    closing on each face at most gap / tau_a (the states the braking constraint keeps; faster ones
    cannot stop outside within the tilt limit, e.g. 0.5 m/s at 2 cm)."""
    while True:
        p = BOX.center + rng.uniform(-1.0, 1.0, size=3) * (BOX.half_size + 0.3)
        d = BOX.distance(p)
        if 0.0 < d < 0.3:
            break
    s = np.zeros(NX)
    s[list(POS)] = p
    v = rng.uniform(-0.5, 0.5, size=3)
    rel = p - BOX.center
    for a in range(3):
        gap = abs(rel[a]) - BOX.half_size[a]
        closing = -np.sign(rel[a]) * v[a]
        if gap > 0 and closing > gap / tau[a]:
            v[a] = -np.sign(rel[a]) * gap / tau[a]
    s[[1, 5, 9]] = v
    s[[2, 6]] = rng.uniform(-0.05, 0.05, size=2)
    return s


def test_predicted_trajectory_never_enters_the_guard(mpc: CoupledMPC) -> None:
    """Random states near the guard, references through its centre: every feasible plan stays out at
    steps 1..N; infeasible ones return the bounded hover-brake, no exception. The guard costs almost no
    feasibility: of the states where the problem without the guard is feasible (the decoupled terminal
    sets and limits decide that), at least 95 % stay feasible with it."""
    free = CoupledMPC(mpc.specs, [])
    rng = np.random.default_rng(7)
    n_base = n_both = 0
    for _ in range(150):
        s = _random_near_guard(rng, mpc.tau_brake)
        tgt = BOX.center + rng.uniform(-0.3, 0.3, size=3)
        ref = Reference(float(tgt[0]), float(tgt[1]), float(tgt[2]))
        sol = mpc.solve(s, ref)
        assert np.all(np.isfinite(sol.u0))
        assert np.all(np.abs(sol.u0) <= mpc.u_max[:3] + 1e-9)
        if sol.feasible:
            assert mpc.predicted_guard_depth(sol) <= 1e-6
        if free.solve(s, ref).feasible:
            n_base += 1
            n_both += sol.feasible
    assert n_base >= 50, n_base  # enough plans to check, not only fallbacks
    assert n_both >= 0.95 * n_base, (n_both, n_base)


def test_one_switch_face_sequences_lose_nothing_against_full_enumeration(mpc: CoupledMPC) -> None:
    """Near the front/top edge (two candidate faces): the optimum over a^k b^(N-k) equals the optimum over
    all 2^N per-step face assignments (the exact disjunction restricted to those faces)."""
    rng = np.random.default_rng(3)
    checked = 0
    while checked < 3:
        s = np.zeros(NX)
        s[0] = BOX.center[0] - BOX.half_size[0] - rng.uniform(0.0, 0.08)
        s[8] = BOX.center[2] - BOX.half_size[2] + rng.uniform(-0.08, 0.08)
        s[1], s[9] = rng.uniform(0.0, 0.3), rng.uniform(-0.3, 0.0)
        active, per_box = mpc.face_sequences(s)
        faces = sorted({f for seq, _ in per_box[0] for f in seq}) if active else []
        if len(faces) != 2:
            continue
        ref = Reference(-0.3, 0.0, -1.8)
        sol = mpc.solve(s, ref)
        full = mpc.solve(s, ref, sequences=[(seq,) for seq in itertools.product(faces, repeat=mpc.N)])
        assert sol.feasible and full.feasible
        assert sol.cost == pytest.approx(full.cost, rel=1e-7)
        checked += 1


def test_braking_constraint_absorbs_what_the_short_horizon_cannot_see(mpc: CoupledMPC) -> None:
    """N Ts = 0.2 s: approaching at 0.3 m/s the plain (14) runs into the guard (found infeasible too late,
    braked by the fallback); with the terminal braking constraint it stops outside."""
    plain = CoupledMPC(mpc.specs, [BOX], brake_constraint=False)
    assert braking_penetration(plain, 0.3) > 0.02
    assert braking_penetration(mpc, 0.3) == 0.0


def test_no_exception_on_bad_input_and_inside_the_guard(mpc: CoupledMPC) -> None:
    s = np.full(NX, np.nan)
    sol = mpc.solve(s, Reference(0.0, 0.0, -1.0))
    assert not sol.feasible and np.all(np.isfinite(sol.u0))
    # 5 cm inside the front face, at rest: the exit relaxation gives a plan that moves out
    s = np.zeros(NX)
    s[list(POS)] = BOX.center - np.array([BOX.half_size[0] - 0.05, 0.0, 0.0])
    sol = mpc.solve(s, Reference(float(BOX.center[0]), 0.0, float(BOX.center[2])))
    assert sol.feasible
    assert sol.X[-1, 0] < s[0]  # heads out through the front face (-x)
    assert FACES[sol.faces[0][0]] == (0, -1.0)


class _Inner:
    """A stand-in decoupled law: level attitude, hover thrust, reports contact as PI."""

    name = "inner"

    def __init__(self) -> None:
        self.calls = 0

    def step(self, inp: ControlInput) -> ControlOutput:
        self.calls += 1
        return ControlOutput(0.0, 0.0, 0.0, MODEL.m * MODEL.g, "PI" if inp.contact else "FF", {"inner": 1.0})


def _inp(p: np.ndarray, contact: bool = False, ref: Reference | None = None) -> ControlInput:
    r = (
        ref
        if ref is not None
        else Reference(float(BOX.center[0]), float(BOX.center[1]), float(BOX.center[2]))
    )
    return ControlInput(
        0.0,
        np.array([p[0], 0.3, 0.0, 0.0]),
        np.array([p[1], 0.0, 0.0, 0.0]),
        np.array([p[2], 0.0]),
        0.0,
        contact,
        r,
    )


def test_wrapper_uses_the_coupled_law_only_in_free_flight_near_a_guard() -> None:
    inner = _Inner()
    w = ObstacleAvoidance(inner, [BOX], MODEL, MPCConfig(), d_on=1.0, d_off=1.1)
    near = BOX.center - np.array([BOX.half_size[0] + 0.05, 0.0, 0.0])
    out = w.step(_inp(near))
    assert w.active and out.internals["obstacle_active"] == 1.0
    assert out.pitch >= 0.0  # moving at 0.3 m/s 5 cm from the face: it brakes (nose up), the inner would not
    far = BOX.center - np.array([BOX.half_size[0] + 1.5, 0.0, 0.0])
    out = w.step(_inp(far))
    assert not w.active and "obstacle_active" not in out.internals
    out = w.step(_inp(near, contact=True))
    assert not w.active and out.mode == "PI"
    # hysteresis: on at d < 1.0, stays on until d > 1.1
    w.step(_inp(near))
    mid = BOX.center - np.array([BOX.half_size[0] + 1.05, 0.0, 0.0])
    w.step(_inp(mid))
    assert w.active
    assert inner.calls == 5  # the wrapped law runs every tick (its guard map keeps the mode)


@pytest.mark.timeout(150)
def test_closed_loop_scenario_has_zero_penetration(tmp_path: Path) -> None:
    """The Fig. 7 scenario through the real harness and controller process (hybrid-online): the path
    leads through the obstacle; the vehicle goes over it without touching it, then docks."""
    data = yaml.safe_load((SCENARIOS / "obstacle_avoidance.yaml").read_text())
    data["duration_s"] = 13.0
    data["checks"] = [
        {"type": "no_penetration", "bound_m": 0.0},
        {"type": "contact_established", "before_s": 13.0},
        {"type": "max_tilt", "bound_deg": 20},
    ]
    sc = tmp_path / "obstacle13.yaml"
    sc.write_text(yaml.safe_dump(data))
    res_json = tmp_path / "result.json"
    r = hil(
        "run",
        str(sc),
        "--controller",
        "hybrid-online",
        "--out",
        str(tmp_path),
        "--result-json",
        str(res_json),
        timeout=140,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    text = res_json.read_text()
    assert "no_penetration" in text
    checks = _find_checks(json.loads(text))
    pen = next(c for c in checks if c.get("name") == "no_penetration")
    measured = pen["measured"]
    assert pen["passed"] is True and isinstance(measured, int | float) and measured == 0.0


def _find_checks(obj: object) -> list[dict[str, object]]:
    """Every dict with a 'name' and a 'measured' key anywhere in the result JSON."""
    out: list[dict[str, object]] = []
    if isinstance(obj, dict):
        if "name" in obj and "measured" in obj:
            out.append(obj)
        for v in obj.values():
            out += _find_checks(v)
    elif isinstance(obj, list):
        for v in obj:
            out += _find_checks(v)
    return out
