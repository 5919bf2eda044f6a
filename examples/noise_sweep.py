"""Seed sweep of dock_position_loss with the sensor noise raised in steps (issue 18, item 17).

Prints a markdown table: per step (mocap position noise x m, gyro/accel noise x i of hil.scenario.NoiseCfg's
defaults) the number of seeds whose verdict passes, and the worst lift-off gap (m) and the lowest
in-contact force (N) over them. Usage: python examples/noise_sweep.py [--seeds 1-6] [--controller NAME]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import yaml

from hil.runner import run
from hil.scenario import NoiseCfg, load_scenario

__all__ = ["STEPS", "main"]

ROOT = Path(__file__).resolve().parents[1]
STEPS = [(1.0, 1.0), (2.0, 1.5), (3.0, 2.0), (5.0, 3.0)]  # (mocap x, IMU x)


def _scenario(path: Path, mocap: float, imu: float) -> Path:
    doc = yaml.safe_load((ROOT / "scenarios" / "dock_position_loss.yaml").read_text())
    base = NoiseCfg()
    doc["noise"] = {
        "mocap_pos_m": base.mocap_pos_m * mocap,
        "gyro_rad_s": base.gyro_rad_s * imu,
        "accel_m_s2": base.accel_m_s2 * imu,
    }
    doc["clock"] = {"startup_timeout_s": 300}  # a loaded machine starts the controller slowly
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the sweep one scenario at a time and print the table (stdout) and one line per run (stderr)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-6", help="first-last (inclusive)")
    ap.add_argument("--controller", default="hybrid-online")
    args = ap.parse_args(argv)
    lo, _, hi = args.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for mocap, imu in STEPS:
            sc = load_scenario(_scenario(Path(tmp) / f"noise_{mocap:g}_{imu:g}.yaml", mocap, imu))
            passed, gap, force = 0, 0.0, math.inf
            for seed in seeds:
                res = run(sc, Path(tmp), controller=args.controller, seed=seed)
                m = {c.name: c.measured for c in res.verdict.checks}
                passed += res.verdict.passed
                gap = max(gap, m.get("no_rebound", math.nan))
                force = min(force, m.get("min_force_in_contact", math.nan))
                sys.stderr.write(f"mocap x{mocap:g} imu x{imu:g} seed {seed}: {res.verdict.reason}\n")
            rows.append(f"| {mocap:g}x | {imu:g}x | {passed}/{len(seeds)} | {gap * 1e3:.1f} | {force:.3f} |")
    head = "| mocap noise | IMU noise | pass | worst gap (mm) | lowest force in contact (N) |\n|---|---|---|---|---|"
    sys.stdout.write("\n".join([head, *rows]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
