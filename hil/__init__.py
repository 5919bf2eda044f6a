"""aerial-hil: a MuJoCo hardware-in-the-loop test harness with fault injection for contact-inspection drones.

The Python API (see :mod:`hil.api`)::

    import hil

    res = hil.run_scenario("scenarios/hover.yaml", duration_s=3)  # -> hil.RunResult
    run = hil.load_recording(res.recording)  # -> hil.Run: truth(), checks(), verdict(), ...
    sc = hil.load_scenario("scenarios/dock_wall.yaml")  # -> hil.Scenario (pydantic model)

Names are imported on first use (PEP 562): ``import hil`` stays cheap, which keeps ``hil --help``
and the recorder's writer process fast to start.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_LAZY = {
    "run_scenario": "hil.api",
    "load_recording": "hil.api",
    "RunResult": "hil.runner",
    "Scenario": "hil.scenario",
    "ScenarioError": "hil.scenario",
    "load_scenario": "hil.scenario",
    "parse_scenario": "hil.scenario",
    "CheckResult": "hil.checks",
    "Verdict": "hil.checks",
    "Run": "hil.record.reader",
    "RecordingError": "hil.record",
}

if TYPE_CHECKING:
    from hil.api import load_recording, run_scenario
    from hil.checks import CheckResult, Verdict
    from hil.record import RecordingError
    from hil.record.reader import Run
    from hil.runner import RunResult
    from hil.scenario import Scenario, ScenarioError, load_scenario, parse_scenario


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hil' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "CheckResult",
    "RecordingError",
    "Run",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "Verdict",
    "load_recording",
    "load_scenario",
    "parse_scenario",
    "run_scenario",
]
