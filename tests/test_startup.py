"""Start-up: what a command imports before it answers.

A one-line rejection of a bad scenario and ``hil --help`` must not pay for MuJoCo, numpy, python-can,
cantools, the recorder (mcap, protobuf), scipy or matplotlib: those imports were most of the ~5 s a
rejection took. The wall time itself is a benchmark figure (docs/results.md), not asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO, SCENARIOS, hil

pytestmark = pytest.mark.unit

#: Packages the scenario model must load without (each costs 0.1-1 s of import on this machine).
HEAVY = ("numpy", "mujoco", "can", "cantools", "mcap", "google.protobuf", "scipy", "matplotlib", "numba")

_PROBE = """
import json, sys
from hil.errors import InputError
from hil.scenario import load_scenario
for path in sys.argv[1:]:
    try:
        load_scenario(path)
    except InputError:
        pass
print(json.dumps(sorted(m for m in sys.modules)))
"""


def _loaded_after(*paths: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, *paths], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout))


def _heavy(mods: set[str]) -> list[str]:
    return [h for h in HEAVY if h in mods or any(m.startswith(h + ".") for m in mods)]


@pytest.mark.timeout(90)
def test_scenario_model_loads_without_heavy_packages(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: 1\nduration_s: 1\nmisson: {}\n")
    assert _heavy(_loaded_after(str(bad))) == []
    # A shipped scenario without CAN links validates without them as well.
    assert _heavy(_loaded_after(str(SCENARIOS / "dock_wall.yaml"))) == []


@pytest.mark.timeout(90)
def test_bad_scenario_rejection_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: 1\nduration_s: 1\nmisson: {}\n")
    r = hil("run", str(bad), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(bad) in lines[0], r.stderr
    assert "Traceback" not in r.stderr
