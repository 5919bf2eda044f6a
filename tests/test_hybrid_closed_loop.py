"""hybrid-online in the loop: dock_wall and press_wall through the harness (MuJoCo plant, the
controller node as a real process over UDP, lockstep), the docking's first touch without lift-off
(online and explicit law), the touch-down on the PWA model, plus the controller's documented fallback
on a state outside the feasible set."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.base import ControlInput, Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.controller import TOUCHDOWN_STEPS, HybridOnline
from controllers.hybrid.pwa import pwa_system
from hil.record import read_json
from hil.runner import RunResult, run
from hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _run(
    name: str, tmp_path: Path, controller: str = "hybrid-online", seed: int | None = None
) -> tuple[RunResult, dict[str, float]]:
    res = run(load_scenario(ROOT / "scenarios" / f"{name}.yaml"), tmp_path, controller=controller, seed=seed)
    return res, {c.name: c.measured for c in res.verdict.checks}


@pytest.mark.timeout(90)
def test_dock_wall_hybrid_online(tmp_path: Path) -> None:
    res, m = _run("dock_wall", tmp_path)
    assert res.verdict.passed, res.verdict.reason
    # measured (seed 1): touch at 0.087 m/s, no lift-off (0 mm gap), 0.40 N min force, 0.078 rad max pitch
    assert m["contact_speed"] <= 0.15
    assert m["no_rebound"] <= 0.01
    assert m["min_force_in_contact"] >= 0.2
    assert m["max_pitch_in_contact"] <= math.pi / 12
    assert m["docked_for"] >= 5.0
    # The recording explains the docking: the touch-down ticks come just before the controller's first
    # contact, and from then on it reads the front pad pressing (measured: 6 ticks, 7.20-7.30 s; contact
    # from 7.32 s; 0.50 N at the end).
    internal = read_json(res.recording, "/ctrl/internal")
    touchdown = [t for t, msg in internal if msg["touchdown"] == 1.0]
    contact = [t for t, msg in internal if msg["contact"] == 1.0]
    assert touchdown and contact
    assert 1 <= len(touchdown) <= 10 and max(touchdown) < contact[0] <= max(touchdown) + 100_000
    assert internal[-1][1]["tactile_front"] >= 0.2 and internal[-1][1]["force_ref"] is None


@pytest.mark.timeout(90)
@pytest.mark.parametrize("controller", ["hybrid-online", "hybrid-explicit"])
@pytest.mark.parametrize("seed", [3, 9])
def test_dock_wall_first_touch_does_not_lift_off(tmp_path: Path, controller: str, seed: int) -> None:
    """The pad stays on the wall from the first touch to the end of the run (truth, 100 Hz).

    Before the touch-down (controller.TOUCHDOWN_STEPS) these seeds touched level / nose-up (theta =
    -0.000 / +0.024 rad, no push), the first contact lasted 70 / 60 ms, the pad left the wall by
    3.5 / 4.5 mm and rule (11) failed on the last sample before the lift-off (0.093 / 0.160 N).
    Measured with it: no lift-off, gap 0 mm, min force 0.41 / 0.37 N, touch at theta = -0.060 /
    -0.055 rad, 0.11 / 0.08 m/s (both laws alike).
    """
    res, m = _run("dock_wall", tmp_path, controller, seed)
    assert res.verdict.passed, res.verdict.reason
    if controller == "hybrid-explicit":  # the complete table: no step falls back to an online solve
        internal = read_json(res.recording, "/ctrl/internal")
        assert len(internal) > 500 and all(msg["n_partial_online"] == 0.0 for _, msg in internal)
    truth = [msg for _, msg in read_json(res.recording, "/sim/truth/state")]
    touch = np.array([max(msg["touch_n"]) for msg in truth])
    x_pad = np.array([msg["x_surface"] for msg in truth])
    first = int(np.flatnonzero(touch > 0.0)[0])
    lifted = np.flatnonzero(touch[first:] <= 0.0)
    assert lifted.size == 0, f"lift-off {10 * lifted[0]} ms after the first touch"
    assert max(0.0, -float(x_pad[first:].min())) < 0.001  # gap after the first touch, m
    assert m["min_force_in_contact"] >= 0.2
    assert m["contact_speed"] <= 0.3


@pytest.mark.timeout(30)
def test_touchdown_presses_in_the_last_ticks_before_the_touch() -> None:
    """On the PWA model (3) from 0.3 m off the wall: the touch-down takes the last few FF ticks before the
    touch (at most a horizon, starting once the docking plan touches within TOUCHDOWN_STEPS samples),
    commands the PI mode's pressing pitch, and the vehicle touches pushing (rule (11) at the touch).
    With the tactile input stale (contact unknown) there is no touch-down."""
    for fresh in (True, False):
        ctrl = HybridOnline()
        m = ctrl.model
        lon = pwa_system("lon", m)
        x = np.array([-0.3, 0.0, 0.0, 0.0])
        ref = Reference(x=0.05, y=0.0, z=-1.0)
        ticks: list[tuple[int, bool, str, float]] = []
        touch_k, theta_touch = None, math.nan
        for k in range(120):
            inp = ControlInput(
                t=k * m.Ts,
                x_lon=x.copy(),
                x_lat=np.zeros(4),
                x_alt=np.array([-1.0, 0.0]),
                psi=0.0,
                contact=touch_k is not None,
                ref=ref,
                tactile_fresh=fresh,
            )
            out = ctrl.step(inp)
            ticks.append((k, out.internals["touchdown"] == 1.0, out.mode, out.pitch))
            if touch_k is not None:
                break
            x = lon.step("FF", x, out.pitch)
            if x[0] >= 0.0:
                touch_k, theta_touch = k, float(x[2])
        assert touch_k is not None
        td = [k for k, on, _, _ in ticks if on]
        if not fresh:
            assert td == []
            continue
        assert 1 <= len(td) <= m.N and td == list(range(td[0], touch_k + 1))  # contiguous, up to the touch
        assert touch_k - td[0] <= TOUCHDOWN_STEPS  # engaged within TOUCHDOWN_STEPS of the touch
        assert all(mode == str(Mode.FF) and pitch < 0.0 for k, on, mode, pitch in ticks if on)
        assert ticks[-1][2] == str(Mode.PI) and not ticks[-1][1]  # the guard map docks; touch-down over
        assert -m.m * m.g * theta_touch >= ctrl.config.force_min  # touched pushing (measured 0.25 N)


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
    # the force the controller was asked for is on the recording, as the mission's reference gives it
    internal = {t: msg["force_ref"] for t, msg in read_json(res.recording, "/ctrl/internal")}
    asked = {t: msg["force_n"] for t, msg in read_json(res.recording, "/sim/reference") if t in internal}
    pressing = [t for t, f in asked.items() if f is not None and f > 0]
    assert pressing and all(internal[t] == pytest.approx(asked[t], abs=1e-6) for t in pressing)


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
