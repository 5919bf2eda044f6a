"""hybrid-online in the loop: dock_wall and press_wall through the harness (MuJoCo plant, the
controller node as a real process over UDP, lockstep), plus the controller's documented fallback on a
state outside the feasible set."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.base import ControlInput, Reference
from controllers.hybrid.controller import HybridOnline
from hil.runner import RunResult, run
from hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _run(name: str, tmp_path: Path) -> tuple[RunResult, dict[str, float]]:
    res = run(load_scenario(ROOT / "scenarios" / f"{name}.yaml"), tmp_path, controller="hybrid-online")
    return res, {c.name: c.measured for c in res.verdict.checks}


@pytest.mark.timeout(90)
def test_dock_wall_hybrid_online(tmp_path: Path) -> None:
    res, m = _run("dock_wall", tmp_path)
    assert res.verdict.passed, res.verdict.reason
    # measured (seed 1): touch at 0.059 m/s, 4.9 mm worst gap, 0.44 N min force, 0.073 rad max pitch
    assert m["contact_speed"] <= 0.15
    assert m["no_rebound"] <= 0.01
    assert m["min_force_in_contact"] >= 0.2
    assert m["max_pitch_in_contact"] <= math.pi / 12
    assert m["docked_for"] >= 5.0


@pytest.mark.timeout(90)
def test_press_wall_hybrid_online(tmp_path: Path) -> None:
    res, m = _run("press_wall", tmp_path)
    assert res.verdict.passed, res.verdict.reason
    # measured (seed 1): force RMSE 0.022 N after 1 s settling per step, min force 0.26 N
    assert m["force_rmse"] <= 0.1
    assert m["min_force_in_contact"] >= 0.2
    assert m["max_pitch_in_contact"] <= math.pi / 12
    assert m["no_rebound"] <= 0.01
    assert m["contact_established"] < 9.0
    # No loss of contact while tracking the force (from 9 s on; the docking bounce is no_rebound's).
    assert m["contact_fraction"] == 1.0


def test_infeasible_state_gives_documented_fallback() -> None:
    """1.4 m/s towards the wall, 1 mm from it: no plan can stop (FF terminal set) nor dock at
    |xdot| <= dx_min, so no sequence is feasible -> saturated LQR fallback, feasible = 0, counted."""
    ctrl = HybridOnline()
    before = ctrl.n_fallback
    inp = ControlInput(
        t=0.0,
        x_lon=np.array([-0.001, 1.4, 0.0, 0.0]),
        x_lat=np.zeros(4),
        x_alt=np.array([-1.0, 0.0]),
        psi=0.0,
        contact=False,
        ref=Reference(x=0.05, y=0.0, z=-1.0),
    )
    out = ctrl.step(inp)
    assert out.internals["feasible_lon"] == 0.0 and out.internals["feasible"] == 0.0
    assert out.internals["sequence"] == -1.0
    assert ctrl.n_fallback == before + 1
    assert all(math.isfinite(v) for v in (out.roll, out.pitch, out.yaw, out.thrust))
    # the fallback brakes (nose-up, theta_r > 0) within the input bound
    assert 0.0 < out.pitch <= ctrl.config.tilt_ref_max + 1e-12
