"""The Python API (#18): hil.run_scenario, hil.load_recording, the exported model, __all__, py.typed."""

from __future__ import annotations

import importlib
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest
import yaml

import hil
from tests.conftest import REPO, SCENARIOS

PACKAGES = ("hil", "hil.links", "hil.record", "controllers", "controllers.hybrid", "faults")


@pytest.fixture(scope="module")
def hover(tmp_path_factory: pytest.TempPathFactory) -> hil.RunResult:
    """One real run through the API: hover.yaml with two overrides."""
    out = tmp_path_factory.mktemp("api")
    return hil.run_scenario(SCENARIOS / "hover.yaml", out, duration_s=1.5, seed=7)


@pytest.mark.timeout(300)
def test_run_scenario_applies_overrides_and_records_what_ran(hover: hil.RunResult) -> None:
    assert isinstance(hover, hil.RunResult) and hover.seed == 7
    assert hover.sim_time_s == pytest.approx(1.5, abs=0.02)
    assert hover.recording.is_file() and [c.name for c in hover.verdict.checks]
    run = hil.load_recording(hover.recording)
    attached = yaml.safe_load(run.attachments["scenario.yaml"].data)
    assert attached["duration_s"] == 1.5 and attached["seed"] == 7
    assert attached["mission"] == yaml.safe_load((SCENARIOS / "hover.yaml").read_text())["mission"]


@pytest.mark.timeout(300)
def test_load_recording_gives_the_runs_typed_data(hover: hil.RunResult) -> None:
    run = hil.load_recording(str(hover.recording))
    assert isinstance(run, hil.Run) and run.finished
    truth = run.truth()
    assert truth["pos"].shape == (len(truth["t"]), 3) and truth["t"][-1] == pytest.approx(1.5, abs=0.02)
    assert run.verdict() == {
        "passed": hover.verdict.passed,
        "reason": hover.verdict.reason,
        "exit_code": hover.verdict.exit_code,
    }
    assert [c["name"] for c in run.checks()] == [c.name for c in hover.verdict.checks]
    assert [c["measured"] for c in run.checks()] == pytest.approx([c.measured for c in hover.verdict.checks])
    with pytest.raises(hil.RecordingError, match="nope.mcap: no such file"):
        hil.load_recording(hover.recording.with_name("nope.mcap"))


@pytest.mark.timeout(300)
def test_run_scenario_takes_a_model(tmp_path: Path) -> None:
    sc = hil.load_scenario(SCENARIOS / "hover.yaml")
    assert isinstance(sc, hil.Scenario)
    res = hil.run_scenario(sc, tmp_path, duration_s=0.5)
    assert res.scenario == sc.name and res.sim_time_s == pytest.approx(0.5, abs=0.02)
    assert yaml.safe_load((tmp_path / f"{sc.name}.scenario.yaml").read_text())["duration_s"] == 0.5


def test_run_scenario_bad_override_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(hil.ScenarioError) as e:
        hil.run_scenario(SCENARIOS / "hover.yaml", tmp_path, duration_s=-1)
    assert "hover.yaml" in str(e.value) and "duration_s" in str(e.value) and "\n" not in str(e.value)
    assert not list(tmp_path.iterdir())  # nothing ran, nothing written


def test_every_package_has_all_and_its_names_resolve() -> None:
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        assert isinstance(getattr(pkg, "__all__", None), list), name
        for attr in pkg.__all__:
            if not hasattr(pkg, attr):  # a submodule listed for `from pkg import *`
                importlib.import_module(f"{name}.{attr}")


def test_import_hil_is_lazy() -> None:
    """`import hil` must not import the simulator, numpy or the recorder (start-up time of `hil`)."""
    code = "import sys, hil; print(sorted(m for m in ('numpy', 'mujoco', 'mcap', 'hil.runner') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_py_typed_is_shipped() -> None:
    for pkg in ("hil", "controllers", "faults"):
        assert resources.files(pkg).joinpath("py.typed").is_file(), pkg
