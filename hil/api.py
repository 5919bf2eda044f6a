"""The Python API for users: run a scenario, load a recording (``hil.run_scenario``, ``hil.load_recording``).

What ``hil run`` and ``hil review`` do, as two calls for scripts and notebooks::

    import hil

    res = hil.run_scenario("scenarios/hover.yaml", duration_s=3, seed=2)
    print(res.verdict.passed, res.verdict.reason)
    run = hil.load_recording(res.recording)
    truth = run.truth()  # t (s), pos (N x 3, world, m), rpy (N x 3, rad, NED/FRD), ...
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from hil.record.reader import Run, load
from hil.runner import RunResult, run
from hil.scenario import Scenario, ScenarioError, load_scenario, parse_scenario


def run_scenario(
    scenario: str | Path | Scenario, out_dir: str | Path = "runs", **overrides: Any
) -> RunResult:
    """Run one scenario, like ``hil run``, and return its result (verdict, checks, recording path).

    ``scenario``: a scenario YAML file or a :class:`~hil.scenario.Scenario` model. ``overrides``:
    top-level scenario keys replacing the file's (``seed=2``, ``duration_s=3``, ``controller="baseline"``,
    ``clock={"mode": "realtime"}``), validated like the file. When there are overrides (or a model
    is given) the scenario actually run is written to ``out_dir/<name>.scenario.yaml`` and attached
    to the recording, so the recording says what ran. Raises ScenarioError (one line) on bad input.
    """
    out = Path(out_dir)
    if isinstance(scenario, Scenario):
        data = scenario.model_dump(mode="json", exclude_unset=True)
        base_dir: Path | None = None
        source = f"<{scenario.name}>"
    else:
        path = Path(scenario)
        if not overrides:
            return run(load_scenario(path), out, scenario_path=path)
        load_scenario(path)  # the file's own errors first, naming the file
        data = yaml.safe_load(path.read_text())
        base_dir = path.parent
        source = str(path)
    data.update(overrides)
    model = data.get("controller_model")
    if base_dir is not None and isinstance(model, str) and not Path(model).is_absolute():
        data["controller_model"] = str((base_dir / model).resolve())  # relative to the original file
    sc = parse_scenario(data, f"{source} with overrides {sorted(overrides)}" if overrides else source)
    out.mkdir(parents=True, exist_ok=True)
    effective = out / f"{sc.name}.scenario.yaml"
    try:
        effective.write_text(yaml.safe_dump(data, sort_keys=False))
    except OSError as e:
        raise ScenarioError(f"{effective}: cannot write the scenario run ({e.strerror or e})") from None
    return run(sc, out, scenario_path=effective)


def load_recording(path: str | Path) -> Run:
    """Read a recording (finished, or a ``.partial`` left by a crash) into a :class:`~hil.record.Run`:
    its typed views (``truth()``, ``reference()``, ``internal()``, ``modes()``, ``fault_windows()``,
    ``checks()``, ``verdict()``) and every topic's messages. Raises RecordingError (one line)."""
    return load(Path(path))


__all__ = ["load_recording", "run_scenario"]
