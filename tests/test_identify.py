"""``hil identify``: grey-box identification of eq. (1) from real harness runs, and its use in closed loop.

The runs (real plant, real controller process) use short excitation windows so the module stays
within ~1-2 min on 2 cores; they are made once per module. "10 % sensor noise" here means white noise
on every measured attitude angle (ATTITUDE_QUATERNION frames and mocap attitude) with sigma = 10 % of
the excitation amplitude (0.4 deg for the 4 deg chirp), 7x the default attitude noise.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from controllers.model import VehicleModel
from hil.excitation import ExcitationCfg, ExcitationHook, schedule
from hil.identify import (
    AxisSignals,
    discrete_equivalent,
    etfe,
    fit_frf,
    identify,
    load_signals,
    simulate,
    vaf_pct,
    write_params,
)
from hil.plant import AttitudeLoop
from hil.record import read_json, summary
from hil.runner import Runner
from hil.scenario import ScenarioError, parse_scenario
from tests.conftest import REPO, SCENARIOS, hil

AMPLITUDE_DEG = 4.0
EXCITATION = {
    "axes": ["roll", "pitch", "yaw"],
    "f0_hz": 0.3,
    "f1_hz": 15.0,
    "bands_hz": {"yaw": [0.15, 5.0]},
    "amplitude_deg": AMPLITUDE_DEG,
    "per_axis_s": 12.0,
    "start_s": 1.5,
    "gap_s": 1.5,
    "taper_s": 0.5,
}
DURATION_S = 1.5 + 3 * (12.0 + 1.5)
NO_LAG = {"rotor_tau_up_s": 0.0, "rotor_tau_down_s": 0.0}
NOISE_RAD = 0.1 * math.radians(AMPLITUDE_DEG)
TRUE = AttitudeLoop()


def _true(axis: str) -> tuple[float, float, float]:
    a = getattr(TRUE, axis)
    return a.b, a.b_d, a.c


def _scenario(path: Path, name: str, **extra: object) -> Path:
    data = yaml.safe_load((SCENARIOS / "identify_attitude.yaml").read_text())
    data.update(name=name, duration_s=DURATION_S, excitation=EXCITATION, **extra)
    path.write_text(yaml.safe_dump(data))
    return path


def _run_all(jobs: dict[str, tuple[Path, Path]]) -> dict[str, Path]:
    """Run the scenarios side by side (lockstep runs use about one core each); name -> recording."""
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "run", str(sc), "--out", str(out), "-q"],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name, (sc, out) in jobs.items()
    }
    recs = {}
    for name, proc in procs.items():
        text, _ = proc.communicate(timeout=240)
        assert proc.returncode == 0, text
        (recs[name],) = sorted(jobs[name][1].glob("*.mcap"))
    return recs


@dataclass(frozen=True)
class Runs:
    no_lag: Path
    lag: Path
    noisy: Path
    hover: Path


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    d = tmp_path_factory.mktemp("identify")
    hover = d / "hover.yaml"
    data = yaml.safe_load((SCENARIOS / "hover.yaml").read_text())
    data["duration_s"] = 2.0
    hover.write_text(yaml.safe_dump(data))
    noise = {"attitude_rad": NOISE_RAD, "mocap_att_rad": NOISE_RAD}
    recs = _run_all(
        {
            "no_lag": (_scenario(d / "nolag.yaml", "id_nolag", vehicle=NO_LAG), d / "nolag"),
            # the shipped scenario as is (20 s per axis): dock_wall flies on what it identifies
            "lag": (SCENARIOS / "identify_attitude.yaml", d / "lag"),
            "noisy": (_scenario(d / "noisy.yaml", "id_noisy", vehicle=NO_LAG, noise=noise), d / "noisy"),
            "hover": (hover, d / "hover"),
        }
    )
    return Runs(**recs)


def _errors_pct(fit_vals: tuple[float, float, float], ref: tuple[float, float, float]) -> list[float]:
    return [100.0 * abs(v / r - 1.0) for v, r in zip(fit_vals, ref, strict=True)]


# -- the excitation itself -----------------------------------------------------------------------------
@pytest.mark.timeout(200)
def test_excitation_recorded_and_applied(runs: Runs) -> None:
    """/sim/excitation has one window per axis; /sim/actuator_applied carries setpoint + excitation."""
    exc = read_json(runs.no_lag, "/sim/excitation")
    windows = {m["window"]: m["axis"] for _, m in exc}
    assert windows == {0: "roll", 1: "pitch", 2: "yaw"}
    amp = max(abs(m["value_rad"]) for _, m in exc)
    assert amp == pytest.approx(math.radians(AMPLITUDE_DEG), rel=0.01)
    applied = dict(read_json(runs.no_lag, "/sim/actuator_applied"))
    sp = read_json(runs.no_lag, "/ctrl/setpoint")
    # At a sample inside the pitch window, applied pitch = the controller's setpoint in force + excitation.
    t_us, m = next((t, m) for t, m in exc if m["axis"] == "pitch" and abs(m["value_rad"]) > 0.03)
    in_force = [s for _, s in sp if s["apply_us"] <= t_us][-1]
    assert applied[t_us]["pitch_ref"] == pytest.approx(in_force["pitch"] + m["value_rad"], abs=1e-12)
    assert applied[t_us]["roll_ref"] == pytest.approx(in_force["roll"], abs=1e-12)


@pytest.mark.timeout(10)
def test_excitation_hook_keeps_the_controller_setpoint() -> None:
    """Between setpoints the hook re-adds the chirp to the controller's reference, never accumulates."""
    sc = parse_scenario(
        yaml.safe_load((SCENARIOS / "hover.yaml").read_text())
        | {"excitation": {"axes": ["roll"], "start_s": 0.0, "per_axis_s": 2.0, "taper_s": 0.0}}
    )
    r = Runner(sc, Path("/tmp"))
    (hook,) = [h for h in r.step_hooks if isinstance(h, ExcitationHook)]
    r.plant.reset(np.zeros(3) + 1.0)
    r.plant.set_command(0.01, 0.02, 0.0, 6.0)
    w = schedule(sc.excitation)[0]  # type: ignore[arg-type]
    for k in range(50):
        r.plant.t_us = 1000 * (k + 1)
        hook(r)
        roll = r.plant.command[0]
        assert roll == pytest.approx(0.01 + w.value(r.plant.t_us / 1e6)[0], abs=1e-15)
        assert r.plant.command[1] == 0.02


@pytest.mark.timeout(10)
def test_excitation_config_is_validated() -> None:
    with pytest.raises(ValueError):
        ExcitationCfg.model_validate({"f0_hz": 5.0, "f1_hz": 1.0})
    with pytest.raises(ScenarioError, match="excitation"):
        parse_scenario(
            yaml.safe_load((SCENARIOS / "hover.yaml").read_text()) | {"excitation": {"axes": ["x"]}}
        )


# -- the estimator on synthetic data -------------------------------------------------------------------
@pytest.mark.timeout(20)
def test_etfe_and_fit_exact_on_synthetic_data() -> None:
    """Eq. (1) simulated exactly (ZOH at 1 kHz, sampled at 250 Hz as the harness does) is recovered."""
    from scipy import signal

    b, bd, c = 491.0, 59.71, 491.0
    cfg = {"axes": ["pitch"], "f0_hz": 0.3, "f1_hz": 15, "per_axis_s": 20, "start_s": 0, "gap_s": 2}
    w = schedule(ExcitationCfg.model_validate(cfg))[0]
    h = 1e-3
    t = np.arange(0, 22, h)
    e = np.array([w.value(x)[0] for x in t])
    u = e + 0.01 * np.sin(2 * np.pi * 0.2 * t)  # a slow "controller" component, uncorrelated with e
    sysd = signal.cont2discrete((np.array([[0, 1], [-b, -bd]]), np.array([[0], [c]]), np.eye(2)[:1], 0), h)
    _, y, _ = signal.dlsim(sysd[:4] + (h,), u)
    idx = np.arange(4, t.size, 4)
    um = np.array([u[i - 4 : i].mean() for i in idx])
    sig = AxisSignals("pitch", t[idx], e[idx], um, y[idx, 0], 0.3, 15.0, h)
    got = fit_frf(etfe(sig), 0.0)
    assert max(_errors_pct(got[:3], (b, bd, c))) < 0.5


# -- identification from real runs ---------------------------------------------------------------------
@pytest.mark.timeout(200)
def test_zero_lag_within_5_percent(runs: Runs) -> None:
    """Rotor lag 0: the loop is eq. (1); every parameter of every axis within 5 % of AttitudeLoop's.

    Also within 2 % of what the plant's explicit 1 kHz loop really realises (discrete_equivalent):
    the residual 1-3 % against the nominal values is the plant's integrator, not the estimator."""
    fits = {f.axis: f for f in identify(runs.no_lag)}
    assert set(fits) == {"roll", "pitch", "yaw"}
    for axis, fit in fits.items():
        got = (fit.b, fit.bd, fit.c)
        assert max(_errors_pct(got, _true(axis))) < 5.0, (axis, got)
        eff = discrete_equivalent(*_true(axis), 1e-3)[:3]
        assert max(_errors_pct(got, eff)) < 2.0, (axis, got, eff)
        assert fit.coherence_mean > 0.9 and fit.vaf_pct > 98.0
        # the model written to the file (c = b, next to no dead time here) is within 5 % as well
        w = fit.written
        assert w.tau_s < 1e-3 and max(_errors_pct((w.b, w.bd, w.c), _true(axis))) < 5.0, (axis, w)


@pytest.mark.timeout(200)
def test_default_lag_vaf(runs: Runs, tmp_path: Path) -> None:
    """Default rotor lag (12.5/25 ms): the loop is third order. The model written to the VehicleModel file,
    eq. (1) with c = b and a fitted dead time, reaches VAF >= 95 % on every axis (re-simulated here from
    the file's parameters); eq. (1) alone, with the fixed pipeline delay, stays near its ceiling (~90 %)."""
    fits = identify(runs.lag)
    params = tmp_path / "params.yaml"
    write_params(fits, params, runs.lag)
    model = VehicleModel.from_yaml(params)
    sigs = {s.axis: s for s in load_signals(runs.lag)}
    for fit in fits:
        b, bd, c = model.attitude(fit.axis)
        tau = model.dead_time(fit.axis)
        assert (b, bd, c, tau) == pytest.approx(
            (fit.written.b, fit.written.bd, fit.written.c, fit.written.tau_s), rel=1e-5
        )
        sig = sigs[fit.axis]
        vaf = vaf_pct(sig.y, simulate(b, bd, c, sig.t, sig.u, sig.y[0], tau))
        assert vaf >= 95.0 and vaf == pytest.approx(fit.written.vaf_pct, abs=0.05), fit.summary()
        assert 0.005 < tau < model.Ts  # of the order of the rotor time constants, and loadable
        assert fit.vaf_pct >= 85.0 and fit.written.vaf_pct > fit.vaf_pct, fit.summary()


@pytest.mark.timeout(200)
def test_noisy_attitude_within_10_percent(runs: Runs) -> None:
    """Attitude noise sigma = 10 % of the excitation amplitude: estimates within 10 %."""
    for fit in identify(runs.noisy):
        got = (fit.b, fit.bd, fit.c)
        assert max(_errors_pct(got, _true(fit.axis))) < 10.0, (fit.axis, got)


@pytest.mark.timeout(200)
def test_truth_source_agrees(runs: Runs) -> None:
    """--source truth and the ATTITUDE_QUATERNION frames give the same model within 2 %."""
    for a, b in zip(identify(runs.no_lag), identify(runs.no_lag, source="truth"), strict=True):
        assert max(_errors_pct((a.b, a.bd, a.c), (b.b, b.bd, b.c))) < 2.0


# -- the CLI, outputs, bad input -----------------------------------------------------------------------
@pytest.mark.timeout(200)
def test_cli_writes_params_plots_and_table(runs: Runs, tmp_path: Path) -> None:
    out = tmp_path / "params.yaml"
    res = hil("identify", str(runs.no_lag), "--out", str(out), "--plots", str(tmp_path / "plots"))
    assert res.returncode == 0, res.stderr
    assert "VAF" in res.stdout and "roll" in res.stdout
    model = VehicleModel.from_yaml(out)
    side = json.loads(out.with_suffix(".fit.json").read_text())
    by_axis = {a["axis"]: a for a in side["axes"]}
    for axis in ("roll", "pitch", "yaw"):
        w = by_axis[axis]["written"]
        assert model.attitude(axis) == pytest.approx((w["b"], w["bd"], w["c"]), rel=1e-5)
        # zero rotor lag: no dead time to speak of (a fitted lead, tau < 0, is written as 0)
        assert model.dead_time(axis) == pytest.approx(w["tau_s"], rel=1e-5, abs=1e-12)
        assert 0.0 <= model.dead_time(axis) < 1e-3
        png = tmp_path / "plots" / f"bode_{axis}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    text = out.read_text()
    assert "# roll: coherence mean" in text and "#   eq. (1) alone (no dead time): b " in text


@pytest.mark.timeout(200)
def test_no_excitation_is_a_clear_error(runs: Runs, tmp_path: Path) -> None:
    res = hil("identify", str(runs.hover), "--out", str(tmp_path / "p.yaml"))
    assert res.returncode == 2
    assert "no excitation" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "p.yaml").exists()


@pytest.mark.timeout(300)
def test_truncated_recording_refuses_the_cut_axes(runs: Runs, tmp_path: Path) -> None:
    """#19: a recording cut inside the pitch window (15-28.5 s) is not fitted as if whole: roll is
    fitted and shown, pitch (cut short) and yaw (missing) are refused by name with what is missing,
    and no parameter file is written (exit 2). Before, this returned 0 with fits from partial data."""
    src = runs.no_lag
    with open(src, "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None
    t0 = int(summary(src).metadata["hil.recording"]["t0_wall_ns"])
    chunks = sorted(summ.chunk_indexes, key=lambda c: c.chunk_start_offset)
    chunk = next(c for c in chunks if c.message_end_time >= t0 + 17_000_000_000)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length])
    assert 17.0 <= (summary(cut).end_log_time_ns - t0) / 1e9 < 28.5  # type: ignore[operator]
    out = tmp_path / "p.yaml"
    res = hil("identify", str(cut), "--out", str(out))
    assert res.returncode == 2, res.stdout + res.stderr
    assert "roll" in res.stdout and "VAF" in res.stdout  # the complete axis: fitted and shown
    assert "pitch refused: window cut short" in res.stderr, res.stderr
    assert "yaw refused: window 28.5-42 s not in the recording" in res.stderr, res.stderr
    assert "truncated" in res.stderr and "no parameters written" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


@pytest.mark.timeout(30)
def test_missing_and_non_mcap_files(tmp_path: Path) -> None:
    res = hil("identify", str(tmp_path / "nope.mcap"))
    assert res.returncode == 2 and "no such file" in res.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    res = hil("identify", str(junk))
    assert res.returncode == 2 and "not an MCAP" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


# -- closed loop with the identified parameters --------------------------------------------------------
@pytest.mark.timeout(200)
def test_dock_wall_passes_with_identified_parameters(runs: Runs, tmp_path: Path) -> None:
    """Identify on the default-lag plant (the one dock_wall flies), hand the file (eq. (1) with a dead time,
    which the hybrid controller compensates) to the controller through the scenario's controller_model key,
    and dock: every dock_wall check passes."""
    params = tmp_path / "params.yaml"
    assert hil("identify", str(runs.lag), "--out", str(params)).returncode == 0
    assert VehicleModel.from_yaml(params).dead_time("pitch") > 0.0  # the compensation is in play
    data = yaml.safe_load((SCENARIOS / "dock_wall.yaml").read_text())
    data["controller_model"] = "params.yaml"  # relative to the scenario file
    sc = tmp_path / "dock_wall_identified.yaml"
    sc.write_text(yaml.safe_dump(data))
    res = hil("run", str(sc), "--out", str(tmp_path / "runs"), "-q")
    (rec,) = sorted((tmp_path / "runs").glob("*.mcap"))
    cmd = summary(rec).metadata["run"]["controller_command"]
    assert f"--model {params.resolve()}" in cmd
    checks = {c["name"]: c for _, c in read_json(rec, "/test/assertions")}
    assert set(checks) == {c["type"] for c in data["checks"]}
    failed = {n: c["measured"] for n, c in checks.items() if not c["passed"]}
    assert not failed, failed
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.timeout(10)
def test_controller_model_missing_file_is_an_input_error(tmp_path: Path) -> None:
    data = yaml.safe_load((SCENARIOS / "hover.yaml").read_text())
    data["controller_model"] = "missing.yaml"
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    res = hil("run", str(sc), "--out", str(tmp_path / "runs"), "-q")
    assert res.returncode == 2 and "controller_model" in res.stderr


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    ("text", "expected"),
    [("b_pitch: .nan\n", "'b_pitch' must be a finite number"), ("b_pitch: [1\n", "not valid YAML")],
)
def test_controller_model_bad_file_is_an_input_error(tmp_path: Path, text: str, expected: str) -> None:
    """A file that is there but wrong: exit 2 before any controller starts, one line naming the file and key."""
    (tmp_path / "params.yaml").write_text(text)
    data = yaml.safe_load((SCENARIOS / "hover.yaml").read_text())
    data["controller_model"] = "params.yaml"
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    res = hil("run", str(sc), "--out", str(tmp_path / "runs"), "-q")
    assert res.returncode == 2, res.stdout + res.stderr
    assert expected in res.stderr and "params.yaml" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
