"""examples/: each controller passes its scenarios by its documented command, and the conformance check."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.links import cbuild
from hil.record.reader import read_json
from tests.conftest import REPO, SCENARIOS, hil

PD = f"{sys.executable} examples/pymavlink_pd/pd_controller.py"
CC = cbuild.find_compiler()


def _passes(controller: str, out: Path, *scenarios: str) -> None:
    paths = [str(SCENARIOS / s) for s in scenarios]
    r = hil("run", *paths, "--controller", controller, "--out", str(out), "-q", timeout=900)
    for s in scenarios:
        (rec,) = out.glob(f"{Path(s).stem}-*.mcap")
        v = read_json(rec, "/test/verdict")[-1][1]
        assert v["passed"], (s, v["reason"], r.stdout[-2000:])
    assert r.returncode == 0


def _conforms(controller: str) -> None:
    r = hil("check-controller", "--json", "--startup-timeout", "240", controller, timeout=400)
    rules = {x["name"]: x for x in json.loads(r.stdout)["rules"]}
    failed = {n: x["evidence"] for n, x in rules.items() if x["required"] and x["passed"] is False}
    assert r.returncode == 0 and not failed, failed


def test_pymavlink_example_imports_only_pymavlink() -> None:
    src = (REPO / "examples/pymavlink_pd/pd_controller.py").read_text()
    imports = {ln.split()[1].split(".")[0] for ln in src.splitlines() if ln.startswith(("import ", "from "))}
    assert imports <= {"json", "math", "os", "signal", "socket", "sys", "time", "pymavlink"}, imports
    assert len(src.splitlines()) <= 180  # "about 150 lines"


@pytest.mark.timeout(1000)
def test_pymavlink_example_passes_hover_and_dock_wall(tmp_path: Path) -> None:
    _passes(PD, tmp_path, "hover.yaml", "dock_wall.yaml")


@pytest.mark.timeout(500)
def test_pymavlink_example_conforms() -> None:
    _conforms(PD)


@pytest.fixture(scope="module")
def sdk_installed() -> Iterator[str]:
    """examples/sdk_law installed into this venv (as a user would), removed again afterwards."""
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps"]
    src = str(REPO / "examples/sdk_law")
    r = subprocess.run([*pip, "--no-build-isolation", src], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:  # the venv lacks the build backend's wheel support: let pip build it isolated
        r = subprocess.run([*pip, src], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.skip(f"cannot install examples/sdk_law with pip: {r.stderr.strip().splitlines()[-1:]}")
    try:
        yield "sdk-pd"
    finally:
        subprocess.run(
            [sys.executable, "-m", "pip", "uninstall", "-q", "-y", "sdk-pd"], capture_output=True, timeout=300
        )


@pytest.mark.timeout(1000)
def test_sdk_example_registers_by_entry_point_and_passes(sdk_installed: str, tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "controllers.registry", "--list"], capture_output=True, text=True, timeout=120
    )
    assert sdk_installed in r.stdout.split()
    _passes(sdk_installed, tmp_path, "hover.yaml", "dock_wall.yaml")
    _conforms(sdk_installed)


@pytest.fixture(scope="module")
def c_pd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not CC:
        pytest.skip(CC.reason)
    out = tmp_path_factory.mktemp("c_pd") / "c_pd"
    # the documented command (examples/c_pd/README.md), into a temporary directory
    cmd = [
        sys.executable,
        "-m",
        "hil.links.cbuild",
        "-o",
        str(out),
        "examples/c_pd/c_pd.c",
        "--",
        "-O2",
        "-lm",
    ]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.timeout(800)
def test_c_example_passes_hover_and_conforms(c_pd: Path, tmp_path: Path) -> None:
    _passes(str(c_pd), tmp_path, "hover.yaml")
    _conforms(str(c_pd))
