"""Every fault type of the scenario vocabulary (faults/spec.py), CAN included, writes its start, its end and
its effect to /fault/state. One real run carries them all, each in its own window of sim time."""

from __future__ import annotations

from pathlib import Path

import pytest

from faults import spec as fs
from hil.record import read_json
from hil.runner import Runner
from hil.scenario import load_scenario
from tests.conftest import write_scenario

pytestmark = pytest.mark.timeout(300)

#: type -> (target, params); every (kind, type) of TYPES_BY_KIND appears once
FAULTS: dict[tuple[str, str], tuple[str, dict[str, object]]] = {
    ("sensor", "off"): ("mocap", {}),
    ("sensor", "stuck"): ("attitude", {}),
    ("sensor", "garbage"): ("imu", {"amplitude": 0.5}),
    ("sensor", "wrong"): ("mocap", {"offset": [0.01, 0.0, 0.0]}),
    ("sensor", "slow"): ("attitude", {"rate_hz": 50}),
    ("sensor", "delayed"): ("imu", {"delay_s": 0.02}),
    ("sensor", "intermittent"): ("mocap", {"drop_p": 0.5}),
    ("sensor", "drift"): ("mocap", {"rate": [0.01, 0.0, 0.0]}),
    ("link", "loss"): ("mavlink", {"rate": 0.5}),
    ("link", "burst"): ("mavlink", {"p_enter": 0.5, "p_exit": 0.5}),
    ("link", "latency"): ("mavlink", {"delay_s": 0.01}),
    ("link", "corruption"): ("mavlink", {"byte_rate": 0.01}),
    ("link", "partition"): ("mavlink", {}),
    ("rotor", "thrust_loss"): ("rotor0", {"fraction": 0.1}),
    ("world", "gust"): ("world", {"force_n": [-0.2, 0.0, 0.0]}),
    ("world", "wall_turbulence"): ("world", {"range_m": 5.0, "decay_m": 5.0}),
    ("can", "drop"): ("can", {"messages": ["TACTILE_FRONT"], "rate": 1.0}),
    ("can", "stuck"): ("can", {"messages": ["TACTILE_BACK"]}),
    ("can", "bus_off"): ("can", {}),
    ("can", "error_frames"): ("can", {"rate_hz": 100}),
    ("can", "babble"): ("can", {"message": "TACTILE_FRONT", "contact": False, "force_n": 0.0}),
    ("controller", "hang"): ("controller", {}),
    ("controller", "crash"): ("controller", {}),  # last: it ends the run
}


def test_the_faults_cover_the_whole_vocabulary() -> None:
    assert set(FAULTS) == {(k, t) for k, types in fs.TYPES_BY_KIND.items() for t in types}


def test_every_fault_type_writes_start_end_and_effect_to_fault_state(tmp_path: Path) -> None:
    faults = []
    for i, ((kind, type_), (target, params)) in enumerate(FAULTS.items()):
        start = 0.5 + 0.2 * i
        end = {"kind": "duration", "s": 0.1} if type_ != "crash" else {"kind": "never"}
        faults.append(
            {
                "name": f"{kind}-{type_}",
                "target": target,
                "type": type_,
                "params": params,
                "trigger": {"kind": "time", "t_s": round(start, 3)},
                "end": end,
            }
        )
    duration = 0.5 + 0.2 * len(FAULTS) + 0.5
    sc = load_scenario(
        write_scenario(
            tmp_path / "all.yaml",
            duration_s=duration,
            faults=faults,
            checks=[{"type": "fault_took_effect"}],
            links={"route": {"tactile": "can"}, "can": {"interface": "udp_multicast"}},
        )
    )
    res = Runner(sc, tmp_path).run()
    assert res.verdict.reason.startswith("controller exited (signal 9)"), res.verdict.reason
    events = {(d["fault"], d["event"]): d for _, d in read_json(res.recording, "/fault/state")}
    for kind, type_ in FAULTS:
        name = f"{kind}-{type_}"
        start, end = events[(name, "start")], events[(name, "end")]
        assert (start["target"], start["type"]) == (FAULTS[(kind, type_)][0], type_)
        assert start["started_s"] == pytest.approx(0.5 + 0.2 * list(FAULTS).index((kind, type_)))
        assert end["ended_s"] is not None and end["ended_s"] >= start["started_s"], name
        assert end["took_effect"], (name, end["counters"])
    (check,) = [c for c in res.verdict.checks if c.name == "fault_took_effect"]
    assert check.measured == 0, check.detail
