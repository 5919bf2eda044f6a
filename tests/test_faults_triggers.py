"""Triggers and ends on the real plant's truth: time, distance, mode change, random (seeded), command;
duration, contact, clearing command."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from faults import spec as fs
from faults.triggers import EndState, StepContext, TriggerState
from hil.plant import CONTACT_OFFSET_M, Plant, VehicleParams, Wall, World
from tests._faultruns import fault_events, mavlink_times, run_faults

pytestmark = pytest.mark.timeout(90)
WALL_X = 2.0


@dataclass
class _Holder:
    """What StepContext reads from a runner: its plant (a real MuJoCo plant here)."""

    plant: Plant


def _plant_at(x: float) -> Plant:
    p = Plant(World(Wall(x_m=WALL_X)), VehicleParams())
    p.reset(np.array([x, 0.0, 1.0]))
    return p


def _ctx(plant: Plant) -> StepContext:
    return StepContext(_Holder(plant), plant.t_us)  # type: ignore[arg-type]


def test_distance_trigger_fires_below_d_on_truth() -> None:
    trig = TriggerState(fs.Distance(kind="distance", below_m=0.4), np.random.default_rng(0))
    far = WALL_X - CONTACT_OFFSET_M - 0.41  # front pad 0.41 m from the surface
    assert not trig.fires(_ctx(_plant_at(far)))
    assert trig.fires(_ctx(_plant_at(far + 0.02)))  # 0.39 m


def test_time_trigger_and_duration_end() -> None:
    plant = _plant_at(0.5)
    trig = TriggerState(fs.AtTime(kind="time", t_s=0.005), np.random.default_rng(0))
    fired = None
    while fired is None:
        if trig.fires(_ctx(plant)):
            fired = plant.t_us
        plant.step()
    assert fired == 5000
    end = EndState(fs.Duration(kind="duration", s=0.003), wall=False)
    reasons = []
    for _ in range(5):
        reasons.append(end.reason(_ctx(plant), fired))
        plant.step()
    assert reasons == ["", "", "duration 0.003 s", "duration 0.003 s", "duration 0.003 s"]


def test_mode_trigger_and_contact_end_follow_the_touch_sensor() -> None:
    # Start a hair from the wall, pushed towards it: the pad touches within a few steps.
    plant = _plant_at(WALL_X - CONTACT_OFFSET_M - 0.002)
    plant.data.qvel[0] = 0.3
    trig = TriggerState(fs.ModeChange(kind="mode", to="contact"), np.random.default_rng(0))
    end = EndState(fs.ContactDetected(kind="contact"), wall=False)
    fired_at = None
    for _ in range(100):
        ctx = _ctx(plant)
        if trig.fires(ctx):
            fired_at = plant.t_us
            assert ctx.contact and end.reason(ctx, 0) == "contact detected"
            break
        assert end.reason(ctx, 0) == ""
        plant.step()
    assert fired_at is not None and fired_at > 0


def test_random_trigger_is_deterministic_per_seed() -> None:
    r = fs.Random(kind="random", from_s=1.0, to_s=5.0, probability=1.0)
    a = TriggerState(r, np.random.default_rng(np.random.SeedSequence([7, 0xFA17, 0])))
    b = TriggerState(r, np.random.default_rng(np.random.SeedSequence([7, 0xFA17, 0])))
    c = TriggerState(r, np.random.default_rng(np.random.SeedSequence([8, 0xFA17, 0])))
    assert a.at_us == b.at_us != c.at_us
    assert a.at_us is not None and 1_000_000 <= a.at_us <= 5_000_000
    never = TriggerState(
        fs.Random(kind="random", from_s=0.0, to_s=1.0, probability=0.0), np.random.default_rng(0)
    )
    assert never.skipped and not never.fires(_ctx(_plant_at(0.5)))


def test_command_trigger_and_clearing_end() -> None:
    trig = TriggerState(fs.Command(kind="command"), np.random.default_rng(0))
    ctx = _ctx(_plant_at(0.5))
    assert not trig.fires(ctx)
    trig.commanded = True
    assert trig.fires(ctx)
    end = EndState(fs.ClearCommand(kind="command"), wall=False)
    assert end.reason(ctx, 0) == ""
    end.cleared = True
    assert end.reason(ctx, 0) == "FAILURE_TYPE_OK"


def test_a_run_logs_start_and_end_at_their_sim_times(tmp_path: Path) -> None:
    faults = [
        {
            "name": "gap",
            "target": "mocap",
            "type": "off",
            "trigger": {"kind": "time", "t_s": 0.5},
            "end": {"kind": "duration", "s": 0.3},
        },
        {
            "name": "maybe",
            "target": "imu",
            "type": "off",
            "trigger": {"kind": "random", "from_s": 0.2, "to_s": 1.0, "probability": 0.0},
        },
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=1.2, checks=[])
    assert code == 0, out
    ev = fault_events(rec)
    start = next(d for d in ev if d["event"] == "start")
    end = next(d for d in ev if d["event"] == "end")
    assert (start["fault"], start["t_s"], start["target"], start["type"]) == ("gap", 0.5, "mocap", "off")
    assert end["t_s"] == pytest.approx(0.8) and end["counters"]["frames_suppressed"] == 30
    moc = mavlink_times(rec, "ATT_POS_MOCAP")
    assert not [t for t in moc if 0.5 <= t < 0.8]
    assert 0.49 in [round(t, 3) for t in moc] and 0.8 in [round(t, 3) for t in moc]
    maybe = next(d for d in ev if d["event"] == "summary" and d["fault"] == "maybe")
    assert maybe["started_s"] is None  # skipped by its draw, and that is not a failure (run passed)
