"""Sensor faults: each FAILURE_TYPE alters the channel's frames as specified (frames from the real sensor
suite on the real plant), and a real run shows them on the wire."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from faults.engine import _CLASSES
from faults.sensor import SensorFault
from faults.spec import AtTime, FaultSpec
from hil.links.frames import quat_to_euler
from hil.plant import Plant, VehicleParams, World
from hil.record import read_json
from hil.sensors import SensorFrame, SensorNoise, SensorRates, SensorSuite
from tests._faultruns import mavlink_times, run_faults, summary_of

pytestmark = pytest.mark.timeout(90)


def _frames(channel: str, n: int, period_us: int) -> list[SensorFrame]:
    plant = Plant(World(), VehicleParams())
    plant.reset(np.array([0.5, 0.0, 1.0]))
    suite = SensorSuite(np.random.default_rng(0), SensorNoise(), SensorRates())
    out = []
    for k in range(n):
        while plant.t_us < k * period_us:
            plant.step()
        out.append(suite.sample(channel, plant.truth()))
    return out


def _fault(channel: str, kind: str, **params: Any) -> SensorFault:
    spec = FaultSpec(target=channel, type=kind, trigger=AtTime(kind="time", t_s=0), params=params)
    f = _CLASSES["sensor"][kind](spec, "f", np.random.default_rng(1))
    assert isinstance(f, SensorFault)
    return f


def _apply(f: SensorFault, frames: list[SensorFrame], start: int = 0) -> list[SensorFrame | None]:
    out: list[SensorFrame | None] = []
    for i, fr in enumerate(frames):
        if i == start:  # as the engine does: the step hook starts the fault before the step's frames
            f.start_us = fr.t_us
            f.active = True
            f.on_start(None, fr.t_us)  # type: ignore[arg-type]  # sensor faults do not use the runner
        f.watch(fr)
        out.append(f.frame(fr) if f.active else fr)
    return out


MOCAP = _frames("mocap", 40, 10_000)


def test_off_suppresses_every_frame() -> None:
    f = _fault("mocap", "off")
    out = _apply(f, MOCAP, start=5)
    assert out[:5] == MOCAP[:5] and all(o is None for o in out[5:])
    assert f.record.counters["frames_suppressed"] == 35 and f.record.took_effect()


def test_stuck_freezes_values_at_the_last_frame_before_with_fresh_stamps() -> None:
    f = _fault("mocap", "stuck")
    out = _apply(f, MOCAP, start=10)
    for o, fr in zip(out[10:], MOCAP[10:], strict=True):
        assert o is not None and o.t_us == fr.t_us
        np.testing.assert_array_equal(o.data["pos"], MOCAP[9].data["pos"])
    assert f.record.counters["frames_altered"] == 30


def test_garbage_replaces_values_within_amplitude() -> None:
    f = _fault("imu", "garbage", amplitude=3.0)
    frames = _frames("imu", 20, 4000)
    out = _apply(f, frames)
    accs = np.array([o.data["acc"] for o in out if o is not None])
    assert np.all(np.abs(accs) <= 3.0) and accs.std() > 1.0  # uniform in [-3, 3], not the ~9.8 m/s^2 of hover
    assert abs(accs[:, 2].mean()) < 1.5


def test_wrong_and_drift_bias_the_main_field() -> None:
    f = _fault("mocap", "wrong", offset=[0.5, -0.2, 0.0])
    out = _apply(f, MOCAP)
    for o, fr in zip(out, MOCAP, strict=True):
        assert o is not None
        np.testing.assert_allclose(o.data["pos"] - fr.data["pos"], [0.5, -0.2, 0.0])
    d = _fault("attitude", "drift", rate=[0.1, 0.0, 0.0])  # roll drifts at 0.1 rad/s
    att = _frames("attitude", 30, 4000)
    out = _apply(d, att)
    last = out[-1]
    assert last is not None
    droll = quat_to_euler(last.data["q"])[0] - quat_to_euler(att[-1].data["q"])[0]
    assert droll == pytest.approx(0.1 * (att[-1].t_us - att[0].t_us) * 1e-6, abs=1e-6)


def test_slow_keeps_only_the_slower_grid() -> None:
    f = _fault("mocap", "slow", rate_hz=20.0)
    out = _apply(f, MOCAP)
    kept = [o.t_us for o in out if o is not None]
    assert kept == [fr.t_us for fr in MOCAP if fr.t_us % 50_000 == 0]
    assert f.record.counters["frames_suppressed"] == 32


def test_delayed_releases_old_frames_with_their_stamps() -> None:
    f = _fault("mocap", "delayed", delay_s=0.05)
    out = _apply(f, MOCAP)
    assert all(o is None for o in out[:5])
    for i in range(5, 40):
        o = out[i]
        assert o is not None and o.t_us == MOCAP[i - 5].t_us
        np.testing.assert_array_equal(o.data["pos"], MOCAP[i - 5].data["pos"])


def test_intermittent_drops_about_drop_p_seeded() -> None:
    frames = _frames("tactile", 400, 10_000)
    a = _apply(_fault("tactile", "intermittent", drop_p=0.3), frames)
    b = _apply(_fault("tactile", "intermittent", drop_p=0.3), frames)
    dropped = sum(o is None for o in a)
    assert 80 < dropped < 160
    assert [o is None for o in a] == [o is None for o in b]  # same seed, same drops


def test_a_real_run_shows_sensor_faults_on_the_wire(tmp_path: Path) -> None:
    faults = [
        {
            "name": "slow_att",
            "target": "attitude",
            "type": "slow",
            "params": {"rate_hz": 50},
            "trigger": {"kind": "time", "t_s": 1.0},
            "end": {"kind": "duration", "s": 0.5},
        },
        {
            "name": "wrong_mocap",
            "target": "mocap",
            "type": "wrong",
            "params": {"offset": [0.02, 0, 0]},
            "trigger": {"kind": "time", "t_s": 1.0},
            "end": {"kind": "duration", "s": 0.5},
        },
    ]
    code, out, rec = run_faults(tmp_path, faults, duration_s=2.5, checks=[])
    assert code == 0, out
    att = np.array(mavlink_times(rec, "ATTITUDE_QUATERNION"))
    inside = att[(att >= 1.0) & (att < 1.5)]
    before = att[(att >= 0.5) & (att < 1.0)]
    assert len(before) == 125 and len(inside) == 25  # 250 Hz -> 50 Hz
    assert summary_of(rec, "slow_att")["counters"]["frames_suppressed"] == 100
    moc = {t: d for t, d in read_json(rec, "/bus/mavlink/ATT_POS_MOCAP") if d["direction"] == "plant->ctrl"}
    truth = {t: d["pos"] for t, d in read_json(rec, "/sim/truth/state")}
    dx_in = [moc[t]["x"] - truth[t][0] for t in moc if 1.0e6 <= t < 1.5e6]
    dx_out = [moc[t]["x"] - truth[t][0] for t in moc if t >= 1.6e6]
    assert np.mean(dx_in) == pytest.approx(0.02, abs=0.003) and abs(np.mean(dx_out)) < 0.003
