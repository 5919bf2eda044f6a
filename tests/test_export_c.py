"""The explicit law exported as C (``hil-controller export-c``): compiled with the system C compiler, it
agrees with the Python kernel on the 10,000 --verify states per subsystem (same status, same region,
inputs within 1e-9 in double, measured bit-identical; the float32 storage within its stated bound); a table whose problem
fingerprint does not match the model is refused with one line, as the Python loader refuses it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controllers.hybrid.bench_c import compare_c
from controllers.hybrid.export_c import c_compiler
from controllers.hybrid.tables import default_table_path, header_path
from tests._cexport import c_build, verify_draw

NO_CC = c_compiler() is None
N_VERIFY = 10_000
# --float32 (float storage, double arithmetic), measured on the shipped tables (docs/explicit-law.md):
# the same region on all 30,550 states, |du| <= 2.9e-7 rad (lon), 9.8e-8 rad (lat), 2.7e-7 N (alt)
FLOAT32_MAX_DU = 1e-6  # rad (lon/lat) or N (alt)


@pytest.mark.skipif(NO_CC, reason="no C compiler ($CC, cc, gcc or clang) on PATH")
@pytest.mark.timeout(1800)
def test_c_library_agrees_with_python_kernel() -> None:
    c_build(False)
    res = compare_c(N_VERIFY, seed=0, drawn=verify_draw(N_VERIFY))
    for sub in ("lon", "lat", "alt"):
        r = res[sub]
        # the --verify draw (verify_explicit's: N + N/20 + 50 feasible states); lon's table answers 9,131 of
        # its 10,550 (the truncated lon/FF FF^10 partition; hybrid-explicit solves those online)
        assert r["cases"] >= N_VERIFY and r["answered"] >= 0.85 * N_VERIFY, r
        assert r["same_status"] == r["cases"], r  # also where the table cannot answer
        assert r["same_region"] == r["cases"], r
        assert r["max_du"] <= 1e-9, r
        assert r["max_dcost_rel"] <= 1e-9, r  # Algorithm 1's full cost of the chosen region


@pytest.mark.skipif(NO_CC, reason="no C compiler ($CC, cc, gcc or clang) on PATH")
@pytest.mark.timeout(1800)
def test_c_library_float32_within_stated_bound() -> None:
    c_build(True)
    res = compare_c(N_VERIFY, seed=0, float32=True, drawn=verify_draw(N_VERIFY))
    for sub in ("lon", "lat", "alt"):
        r = res[sub]
        assert r["same_region"] == r["cases"], r
        assert r["max_du"] <= FLOAT32_MAX_DU, r


@pytest.mark.timeout(300)
def test_export_c_refuses_table_of_another_problem(tmp_path: Path) -> None:
    src = default_table_path(10)
    table = tmp_path / src.name
    shutil.copy(src, table)
    h = json.loads(header_path(src).read_text())
    h["fingerprint"] = "0" * 64  # a table built for other QPs (another model or mpc.py)
    header_path(table).write_text(json.dumps(h))
    out = tmp_path / "c"
    p = subprocess.run(
        [sys.executable, "-m", "controllers.node", "export-c", "--table", str(table), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert p.returncode == 2, p
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "fingerprint differs" in lines[0] and str(table) in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists() or not any(out.iterdir())  # nothing written for a refused table
