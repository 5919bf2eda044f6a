"""examples/c_explicit: the explicit law as a C controller process in the loop. Built with the system C
compiler (the exported library and pymavlink's mavgen headers, through hil.links.cbuild), it docks in
dock_wall and, through the mocap blackout, in dock_position_loss, passing every check, with measured
values within the stated tolerance of hybrid-explicit's (docs/explicit-law.md)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests._cexport import c_controller_binary

ROOT = Path(__file__).resolve().parents[1]
# |C - hybrid-explicit| per check (units of the check); the C controller has no online solver, and its
# fallback where no region holds the state is the mode's LQR law (docs/explicit-law.md). Both begin the
# touch-down also when the blackout's estimated gap is within the estimate's 1-sigma (issue 18 item 17):
# measured contact speeds C / Python 0.0921 / 0.0872 m/s (dock_wall), 0.1439 / 0.1469 m/s
# (dock_position_loss); before the C port had that rule, 0.089 against 0.147 m/s.
TOLERANCE = {
    "contact_established": 0.5,  # s
    "contact_speed": 0.01,  # m/s
    "docked_for": 0.5,  # s
    "no_rebound": 0.005,  # m
    "min_force_in_contact": 0.1,  # N
    "max_pitch_in_contact": 0.03,  # rad
    "max_tilt": 3.0,  # deg
    "deadline_misses": 0,
    "fault_took_effect": math.inf,  # counts frames suppressed: the timing of the approach decides it
    "estimator_error": 0.01,  # m
    "docked_within": 0.5,  # s
    "contact_fraction": 0.05,
}


@pytest.fixture(scope="module")
def c_controller() -> Path:
    """The compiled controller (built once per session, tests/_cexport.py; skipped without a C compiler)."""
    return c_controller_binary()


def _run(scenario: str, controller: str, out: Path) -> dict[str, dict[str, float]]:
    res = out / "result.json"
    # the shipped scenario, given time to start: hybrid-explicit loads 21 MB of tables and builds its QPs,
    # which took up to ~3 min on the loaded 2-core machine (the startup deadline is not what this tests)
    sc = yaml.safe_load((ROOT / scenario).read_text())
    sc.setdefault("clock", {})["startup_timeout_s"] = 600
    out.mkdir(parents=True, exist_ok=True)
    path = out / Path(scenario).name
    path.write_text(yaml.safe_dump(sc))
    p = subprocess.run(
        [sys.executable, "-m", "hil.cli", "run", str(path), "-q", "--out", str(out)]
        + ["--controller", controller, "--result-json", str(res)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert p.returncode in (0, 1), p.stdout + p.stderr
    entry = json.loads(res.read_text())[0]
    checks = {c["name"]: c for c in entry["checks"]}
    failed = [f"{n}: {c['measured']} vs {c['bound']}" for n, c in checks.items() if not c["passed"]]
    return {"rc": p.returncode, "failed": failed, "checks": checks}  # type: ignore[dict-item]


@pytest.mark.timeout(2400)
@pytest.mark.parametrize("scenario", ["scenarios/dock_wall.yaml", "scenarios/dock_position_loss.yaml"])
def test_c_controller_docks_like_hybrid_explicit(c_controller: Path, scenario: str, tmp_path: Path) -> None:
    c = _run(scenario, f"{c_controller} --mavlink {{mavlink_url}} --config {{config}}", tmp_path / "c")
    assert c["rc"] == 0 and not c["failed"], c["failed"]
    py = _run(scenario, "hybrid-explicit", tmp_path / "py")
    assert py["rc"] == 0, py["failed"]
    for name, chk in c["checks"].items():  # type: ignore[attr-defined]
        a, b = float(chk["measured"]), float(py["checks"][name]["measured"])  # type: ignore[index]
        assert abs(a - b) <= TOLERANCE[name], (name, a, b)
