"""#18 items 6, 13, 15 and #19 lost flags: JUnit XML valid against the Jenkins junit-4 and xunit junit-10
XSDs (``hil run --junit`` and ``pytest --junitxml`` on collected scenarios), the suite summary's RTF is
sim/wall, the CAN bus is printed and in the ``run`` metadata, the DBC's cycle times are what is sent,
and ``--jobs 2`` keeps ``--gcs-port 0`` / ``--gcs-wait``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from lxml import etree

from hil.record import read_proto, summary
from hil.scenario import RatesCfg
from hil.suite import SuiteEntry, write_junit
from tests.conftest import REPO, hil, write_scenario

pytestmark = pytest.mark.timeout(240)

DATA = Path(__file__).parent / "data"
XSDS = sorted(DATA.glob("*.xsd"))


def _assert_valid(xml: Path) -> None:
    assert len(XSDS) == 2
    doc = etree.parse(str(xml))
    for xsd in XSDS:
        schema = etree.XMLSchema(etree.parse(str(xsd)))
        assert schema.validate(doc), f"{xml.name} against {xsd.name}: {schema.error_log}"


def test_write_junit_is_valid_for_pass_fail_error_and_odd_text(tmp_path: Path) -> None:
    checks = [
        {"name": "max_tilt", "measured": 1.5, "bound": 5.0, "passed": True, "unit": "deg", "evaluated": True},
        {"name": "final_position", "measured": "nan", "bound": 0.05, "passed": False, "unit": "m", "evaluated": False},
    ]  # fmt: skip
    entries = [
        SuiteEntry("a.yaml", "a", 0, True, "all checks passed", 1.0, 2.0, 0.5, "runs/a.mcap", checks[:1]),
        SuiteEntry("b.yaml", "b", 1, False, 'check <max_tilt> "failed" & more', 1.0, 2.0, 0.5, "", checks),
        SuiteEntry("c.yaml", "c", 2, False, "error: c.yaml: seed: bad", 0.0, 0.1, 0.0),
    ]
    out = tmp_path / "j.xml"
    write_junit(entries, out)
    _assert_valid(out)
    root = etree.parse(str(out)).getroot()
    assert (root.get("tests"), root.get("failures"), root.get("errors")) == ("3", "1", "1")
    assert not root.findall(".//testcase/properties") and not root.xpath("//testcase[@file]")
    b = root.find("testcase[@name='b']")
    assert b is not None and b.find("failure").get("message") == 'check <max_tilt> "failed" & more'  # type: ignore[union-attr]
    assert "final_position: measured nan m, bound 0.05 m: not evaluated" in b.findtext("system-out", "")
    assert root.find("properties/property[@name='recording.a']").get("value") == "runs/a.mcap"  # type: ignore[union-attr]


def test_hil_run_junit_summary_rtf_and_can_bus(tmp_path: Path) -> None:
    ok = write_scenario(tmp_path / "ok.yaml", base="hover_all_can.yaml", name="ok", duration_s=1)
    bad = write_scenario(
        tmp_path / "bad.yaml", name="bad", duration_s=1, checks=[{"type": "max_tilt", "bound_deg": 1e-6}]
    )
    junit = tmp_path / "j.xml"
    r = hil("run", str(ok), str(bad), "--out", str(tmp_path / "out"), "-q", "--junit", str(junit))
    assert r.returncode == 1, r.stdout + r.stderr
    _assert_valid(junit)
    cases = etree.parse(str(junit)).getroot().findall("testcase")
    assert [(c.get("name"), c.find("failure") is not None) for c in cases] == [("ok", False), ("bad", True)]
    # The summary's RTF column is its sim column over its wall column.
    rows = re.findall(r"│ (ok|bad)\s+│ (PASS|FAIL)\s+│.*│ ([\d.]+)\s+│ ([\d.]+)\s+│ ([\d.]+)x\s+│", r.stdout)
    assert len(rows) == 2, r.stdout
    for _, _, sim, wall, rtf in rows:
        assert float(rtf) == pytest.approx(float(sim) / float(wall), abs=0.051 + 0.05 * float(rtf))
    # The CAN bus is printed and recorded in the run metadata.
    m = re.search(
        r"CAN bus: udp_multicast channel (\S+) port (\d+) \(routed: attitude, imu, mocap, tactile\)", r.stdout
    )
    assert m, r.stdout
    rec = next((tmp_path / "out").glob("ok-*.mcap"))
    can = json.loads(summary(rec).metadata["run"]["can"])
    assert (can["channel"], can["port"]) == (m.group(1), int(m.group(2))) and can["port"] > 0
    bad_rec = next((tmp_path / "out").glob("bad-*.mcap"))
    assert json.loads(summary(bad_rec).metadata["run"]["can"]) is None


def test_pytest_junitxml_on_collected_scenarios_is_valid(tmp_path: Path) -> None:
    d = tmp_path / "scenarios"
    d.mkdir()
    write_scenario(d / "h.yaml", name="h", duration_s=1)
    junit = tmp_path / "p.xml"
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(d), "--junitxml", str(junit),
         "--hil-out", str(tmp_path / "out"), "--rootdir", str(tmp_path)],
        capture_output=True, text=True, timeout=200, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    _assert_valid(junit)
    root = etree.parse(str(junit)).getroot()
    assert root.xpath("//testcase[@name='h']") and not root.xpath("//testcase/properties")
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["recording.h"].endswith(".mcap") and Path(props["recording.h"]).exists()


def test_dbc_cycle_times_are_the_rates_sent() -> None:
    db = cantools.database.load_file(str(REPO / "hil/links/aerial_hil.dbc"))
    r = RatesCfg()
    period_ms = {
        "TACTILE_FRONT": 1e3 / r.tactile_hz,
        "TACTILE_BACK": 1e3 / r.tactile_hz,
        # sent before the first routed frame of each instant: with the default route (tactile) 10 ms
        "HIL_TIME": 1e3 / r.tactile_hz,
        "ATTITUDE": 1e3 / r.attitude_hz,
        "ANGULAR_RATE": 1e3 / r.attitude_hz,
        "ACCEL": 1e3 / r.imu_hz,
        "MOCAP_POSITION": 1e3 / r.mocap_hz,
        "MOCAP_POSITION_Z": 1e3 / r.mocap_hz,
    }
    for name, ms in period_ms.items():
        assert db.get_message_by_name(name).cycle_time == ms, name


def test_parallel_runs_keep_gcs_port_0_and_gcs_wait(tmp_path: Path) -> None:
    a = write_scenario(tmp_path / "a.yaml", name="a", duration_s=1)
    b = write_scenario(tmp_path / "b.yaml", name="b", duration_s=1)
    out = tmp_path / "out"
    r = hil("run", str(a), str(b), "--jobs", "2", "--gcs-port", "0", "--gcs-wait", "0.3", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    recs = sorted(out.glob("*.mcap"))
    assert len(recs) == 2
    ports = set()
    for rec in recs:
        logs = [m.message for _, m in read_proto(rec, "/log", Log)]
        assert any("ground station: none came after waiting up to 0.3 s" in ln for ln in logs), logs
        (line,) = [ln for ln in logs if re.match(r"ground station: udp 127\.0\.0\.1:\d+", ln)]
        ports.add(int(re.findall(r":(\d+)", line)[0]))
    assert len(ports) == 2 and 14550 not in ports  # each run bound a free port, not the default


def test_foxglove_layout_uses_registered_panel_types() -> None:
    from hil.record import topics
    from hil.scene import foxglove_layout

    config = foxglove_layout()["configById"]
    # Foxglove's panel type names (Lichtblick keeps them): the Log panel registers as "RosOut"
    assert {k.split("!")[0] for k in config} <= {
        "3D",
        "Plot",
        "RosOut",
        "RawMessages",
        "Image",
        "StateTransitions",
    }
    (log,) = [k for k in config if k.startswith("RosOut!")]
    assert config[log]["topicToRender"] == topics.LOG
