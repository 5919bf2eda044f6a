"""hil.links.cbuild: MAVLink 2 C headers from pymavlink's mavgen, compiled by the system C compiler."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.links import cbuild

DATA = Path(__file__).parent / "data"
CC = cbuild.find_compiler()
needs_cc = pytest.mark.skipif(not CC, reason=CC.reason or "no C compiler")


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cbuild-cache")


def test_headers_generated_once_per_pymavlink_version(cache: Path) -> None:
    inc = cbuild.mavlink_headers(cache)
    assert (inc / "common" / "mavlink.h").is_file()
    assert (inc / "common" / "mavlink_msg_set_attitude_target.h").is_file()
    assert inc.name == f"mavlink-c-{cbuild._pymavlink_version()}"
    stamp = (inc / "common" / "mavlink.h").stat().st_mtime_ns
    assert cbuild.mavlink_headers(cache) == inc
    assert (inc / "common" / "mavlink.h").stat().st_mtime_ns == stamp  # cached, not regenerated


def test_missing_compiler_is_a_reason_not_an_exception() -> None:
    cc = cbuild.find_compiler("no-such-cc-aerial-hil")
    assert not cc and cc.path is None
    assert "no-such-cc-aerial-hil" in cc.reason
    with pytest.raises(cbuild.BuildError, match="no C compiler"):
        cbuild.compile_c([DATA / "heartbeat.c"], "/nonexistent/x", compiler=cc)


@needs_cc
@pytest.mark.timeout(120)
def test_c_heartbeat_is_byte_identical_to_pymavlink(
    cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("AERIAL_HIL_CACHE", str(cache))
    exe = cbuild.compile_c([DATA / "heartbeat.c"], tmp_path / "hb")
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True, timeout=30).stdout.strip()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.seq = 0
    ref = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        mavlink2.MAV_STATE_ACTIVE,
        3,
    ).pack(mav)
    assert bytes.fromhex(out) == ref
    assert bytes.fromhex(out)[0] == 0xFD  # MAVLink 2 start byte


@needs_cc
@pytest.mark.timeout(120)
def test_object_file_and_compile_error(cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AERIAL_HIL_CACHE", str(cache))
    obj = cbuild.compile_c([DATA / "heartbeat.c"], tmp_path / "hb.o", object_only=True)
    assert obj.read_bytes()[:4] == b"\x7fELF" or obj.stat().st_size > 0
    bad = tmp_path / "bad.c"
    bad.write_text("int main(void) { return undefined_name; }\n")
    with pytest.raises(cbuild.BuildError, match="undefined_name"):
        cbuild.compile_c([bad], tmp_path / "bad")
