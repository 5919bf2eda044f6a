"""Start-up: what a command imports before it answers.

A one-line rejection of a bad scenario and ``hil --help`` must not pay for MuJoCo, numpy, python-can,
cantools, the recorder (mcap, protobuf), scipy or matplotlib: those imports were most of the ~5 s a
rejection took. The wall time itself is a benchmark figure (docs/results.md), not asserted here.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from tests.conftest import REPO, SCENARIOS, hil, sigint_default, write_scenario

#: Packages the scenario model must load without (each costs 0.1-1 s of import on this machine).
HEAVY = (
    "numpy",
    "mujoco",
    "can",
    "cantools",
    "mcap",
    "google.protobuf",
    "scipy",
    "matplotlib",
    "numba",
    "pymavlink",
)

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


@pytest.mark.unit
@pytest.mark.timeout(90)
def test_scenario_model_loads_without_heavy_packages(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: 1\nduration_s: 1\nmisson: {}\n")
    assert _heavy(_loaded_after(str(bad))) == []
    # A valid scenario's mission is checked against its duration with the plant's geometry (numpy,
    # MuJoCo), which the run needs next anyway; nothing else heavy is loaded for it.
    loaded = _heavy(_loaded_after(str(SCENARIOS / "dock_wall.yaml")))
    assert [m for m in loaded if m not in ("numpy", "mujoco")] == []


@pytest.mark.timeout(90)
def test_bad_scenario_rejection_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: 1\nduration_s: 1\nmisson: {}\n")
    r = hil("run", str(bad), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(bad) in lines[0], r.stderr
    assert "Traceback" not in r.stderr


_CLI_PROBE = """
import json, sys
from hil.cli import main
code = main(["run", *sys.argv[1:]])
print(json.dumps([code, sorted(m for m in sys.modules)]))
"""


@pytest.mark.unit
@pytest.mark.timeout(90)
@pytest.mark.parametrize("edit", ["misson: {hover: {}}", "mission: {hover: {}}\nnoise: {mocap_pos_m: 5}"])
def test_hil_run_rejects_the_common_bad_file_before_pydantic(tmp_path, edit):
    # hil.precheck answers a misspelt key or an out-of-range number with pydantic's line (tests/test_precheck.py)
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"name: x\nseed: 1\nduration_s: 1\n{edit}\n")
    out = subprocess.run(
        [sys.executable, "-c", _CLI_PROBE, str(bad)], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    code, mods = json.loads(out.stdout)
    assert code == 2 and out.stderr.startswith(f"error: {bad}: "), out.stderr
    assert [m for m in mods if m == "pydantic" or m.startswith("pydantic.")] == []


@pytest.mark.scenario
@pytest.mark.timeout(180)
def test_run_reports_its_start_up(tmp_path):
    from hil.record.reader import summary

    sc = write_scenario(tmp_path / "hover1.yaml", duration_s=1)
    r = hil("run", str(sc), "--out", str(tmp_path / "out"), timeout=150)
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(
        r"start-up: controller HEARTBEAT ([0-9.]+) s after its start, first tick ([0-9.]+) s", r.stdout
    )
    assert m, r.stdout
    heartbeat, first_tick = float(m.group(1)), float(m.group(2))
    assert 0 < heartbeat < first_tick  # the harness started before the controller, and waited for it
    meta = summary(next((tmp_path / "out").glob("*.mcap"))).metadata["verdict"]
    assert float(meta["startup_heartbeat_s"]) == pytest.approx(heartbeat, abs=0.006)
    assert float(meta["startup_first_tick_s"]) == pytest.approx(first_tick, abs=0.006)


@pytest.mark.scenario
@pytest.mark.timeout(180)
def test_start_up_timeout_says_how_long_and_what_the_controller_printed(tmp_path):
    slow = tmp_path / "slow.py"
    slow.write_text("import sys, time\nprint('loading my tables', flush=True)\ntime.sleep(60)\n")
    sc = write_scenario(tmp_path / "h.yaml", duration_s=1, clock={"startup_timeout_s": 2})
    r = hil("run", str(sc), "--out", str(tmp_path / "out"), "-q", "--controller", f"{sys.executable} {slow}")
    assert r.returncode == 1, r.stdout + r.stderr
    text = " ".join(r.stdout.split())  # the table wraps long reasons
    assert "no HEARTBEAT within 2 s" in text, r.stdout
    m = re.search(r"it had run ([0-9.]+) s", text)
    assert m and float(m.group(1)) >= 2.0, r.stdout
    assert "loading my tables" in text, r.stdout


@pytest.mark.unit
def test_an_import_broken_by_ctrl_c_counts_as_interrupted():
    from hil.startup import interrupted

    def init_extension() -> None:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as e:
            raise ImportError("initialization failed") from e

    with pytest.raises(ImportError) as caught:
        init_extension()
    assert interrupted(caught.value)
    assert interrupted(KeyboardInterrupt())
    assert not interrupted(ImportError("No module named 'mujoco'"))


#: A Ctrl-C caught after it left code run by exec() (as dataclasses build their methods at import).
_EXEC_PROBE = """
import os, signal, sys
from hil.startup import SigintLatch, interrupted
assert SigintLatch.install() is not None
try:
    exec("os.kill(os.getpid(), signal.SIGINT)\\nfor _ in range(1000): pass")
except KeyboardInterrupt as exc:
    sys.stderr.write("interrupted\\n")
    sys.exit(2 if interrupted(exc) else 3)
sys.exit(4)
"""


@pytest.mark.unit
def test_a_ctrl_c_caught_after_exec_code_keeps_the_exit_code(tmp_path):
    """CPython 3.11 flags an exact KeyboardInterrupt leaving exec()'d code as unhandled even when it is
    caught, and ``python -m`` then ends by SIGINT (-2) after printing "interrupted": the CLI's handler
    raises a subclass, which the flag's test does not match."""
    (tmp_path / "probe_exec.py").write_text(_EXEC_PROBE)
    r = subprocess.run(
        [sys.executable, "-m", "probe_exec"],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=sigint_default,
    )
    assert (r.returncode, r.stderr) == (2, "interrupted\n")


@pytest.mark.unit
def test_any_error_after_a_ctrl_c_counts_as_interrupted():
    """pybind11 turns a KeyboardInterrupt in an argument conversion into a TypeError naming nothing of
    it: once the latch has seen a Ctrl-C, any exception is the Ctrl-C's."""
    import signal

    from hil.startup import SigintLatch, interrupted, sigint_seen

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        latch = SigintLatch.install()
        assert latch is not None and not sigint_seen()
        assert not interrupted(TypeError("incompatible function arguments"))
        with pytest.raises(KeyboardInterrupt):
            latch(signal.SIGINT, None)
        assert sigint_seen() and interrupted(TypeError("incompatible function arguments"))
    finally:
        signal.signal(signal.SIGINT, before)
    assert not sigint_seen()
