"""Docking with mocap lost under raised sensor noise (issue 18, item 17): the touch-down stays on the wall.

dock_position_loss with mocap noise 5x and IMU noise (gyro, accel) 3x the defaults (hil.scenario.NoiseCfg).
Before the touch-down counted the estimate's uncertainty, seed 1 touched while the dead-reckoned gap was
17 mm off, lifted off by 6.3 mm and failed rule (11) at 0.145 N.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from hil.runner import run
from hil.scenario import NoiseCfg, load_scenario

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.scenario


def noisy_dock(path: Path, mocap: float = 5.0, imu: float = 3.0) -> Path:
    """dock_position_loss with noise.mocap_pos_m x ``mocap`` and gyro/accel noise x ``imu``, at ``path``."""
    doc = yaml.safe_load((ROOT / "scenarios" / "dock_position_loss.yaml").read_text())
    base = NoiseCfg()
    doc["noise"] = {
        "mocap_pos_m": base.mocap_pos_m * mocap,
        "gyro_rad_s": base.gyro_rad_s * imu,
        "accel_m_s2": base.accel_m_s2 * imu,
    }
    doc["clock"] = {"startup_timeout_s": 300}  # a loaded CI machine starts the controller slowly
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.timeout(600)
@pytest.mark.parametrize("controller", ["hybrid-online", "hybrid-explicit"])
def test_noisy_dock_position_loss_passes(tmp_path: Path, controller: str) -> None:
    sc = load_scenario(noisy_dock(tmp_path / "noisy.yaml"))
    res = run(sc, tmp_path, controller=controller, seed=1)
    m = {c.name: c.measured for c in res.verdict.checks}
    assert res.verdict.passed, (res.verdict.reason, m)
    assert m["no_rebound"] <= 0.01 and m["min_force_in_contact"] >= 0.2
