"""hil report: one static HTML page over a directory of real recordings (passing, failing, killed)."""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import pytest

from hil import plots
from tests._hilruns import Recordings, get, hil


@pytest.fixture(scope="module")
def recs(tmp_path_factory: pytest.TempPathFactory) -> Recordings:
    return get(tmp_path_factory)


@pytest.fixture
def suite_dir(recs: Recordings, tmp_path: Path) -> Path:
    d = tmp_path / "suite"
    d.mkdir()
    for p in (recs.hover, recs.failing, recs.partial):
        shutil.copy(p, d / p.name)
    (d / "garbage.mcap").write_bytes(b"this is not an mcap file\n")
    return d


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", head[16:24])
    return w, h


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_report_page_with_figures_next_to_it(recs: Recordings, suite_dir: Path) -> None:
    res = hil("report", str(suite_dir))
    assert res.returncode == 1, res.stdout + res.stderr  # not every recording passed
    page = suite_dir / "report.html"
    doc = page.read_text()
    assert "4 recordings, 1 passed" in doc or ("4 recordings, 0 passed" in doc and recs.run_rc["hover"] == 1)
    for p in (recs.hover, recs.failing, recs.partial):
        assert p.name in doc
    assert "garbage.mcap" in doc and "not an MCAP file" in doc
    assert "NO VERDICT" in doc and "NOT finished" in doc  # the killed run
    assert "position_rmse" in doc and 'class="fail">FAIL' in doc  # the failing run's check table
    srcs = re.findall(r'<img alt="([a-z_]+)" src="([^"]+)"', doc)
    assert len(srcs) == 3 * 4  # four figures for each readable recording
    for name, src in srcs:
        png = page.parent / src
        assert png.stat().st_size > 10_000
        assert _png_size(png) == plots.pixel_size(name)


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_report_inline_is_one_file(recs: Recordings, suite_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "elsewhere" / "page.html"
    res = hil("report", str(suite_dir), "--out", str(out), "--inline")
    assert res.returncode == 1
    doc = out.read_text()
    assert len(re.findall(r'src="data:image/png;base64,[A-Za-z0-9+/=]{1000,}"', doc)) == 12
    assert not (out.parent / "report_files").exists()


@pytest.mark.timeout(60)
def test_report_bad_input_exits_2(tmp_path: Path) -> None:
    for d in (tmp_path / "missing", tmp_path):
        res = hil("report", str(d))
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
