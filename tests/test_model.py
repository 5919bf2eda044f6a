"""VehicleModel: defaults, YAML round trip, unknown keys, dead-time keys."""

import subprocess
import sys

import pytest

from controllers.model import VehicleModel


@pytest.mark.timeout(10)
def test_yaml_round_trip_and_override(tmp_path):
    m = VehicleModel()
    p = tmp_path / "m.yaml"
    m.to_yaml(p)
    assert VehicleModel.from_yaml(p) == m
    p.write_text("b_pitch: 480.0\nc_pitch: 470\nN: 6\n")
    m2 = VehicleModel.from_yaml(p)
    assert m2.attitude("pitch") == (480.0, 59.71, 470.0) and m2.N == 6 and m2.m == 0.65


@pytest.mark.timeout(10)
def test_unknown_key_names_the_key(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("b_ptich: 480.0\n")
    with pytest.raises(ValueError, match="b_ptich"):
        VehicleModel.from_yaml(p)
    p.write_text("b_pitch: fast\n")
    with pytest.raises(ValueError, match="b_pitch"):
        VehicleModel.from_yaml(p)
    for bad in (".nan", ".inf", "-.inf"):
        p.write_text(f"bd_roll: {bad}\n")
        with pytest.raises(ValueError, match="'bd_roll' must be a finite number"):
            VehicleModel.from_yaml(p)


@pytest.mark.timeout(10)
def test_dead_time_keys(tmp_path):
    """tau_<axis> (s): default 0 (stored as None, so the shipped explicit tables' header still matches),
    read by dead_time(), round trip through YAML."""
    m = VehicleModel()
    assert m.tau_pitch is None and m.dead_time("pitch") == 0.0
    assert VehicleModel(tau_roll=0.0) == m  # 0 s is the default, one spelling
    p = tmp_path / "m.yaml"
    p.write_text("tau_pitch: 0.016\ntau_roll: 0\n")
    m2 = VehicleModel.from_yaml(p)
    assert m2.dead_time("pitch") == 0.016 and m2.dead_time("roll") == 0.0 and m2.dead_time("yaw") == 0.0
    m2.to_yaml(p)
    assert VehicleModel.from_yaml(p) == m2


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    "text", ["tau_pitch: -0.001", "tau_pitch: .nan", "tau_pitch: 0.02", "tau_pitch: fast"]
)
def test_bad_dead_time_is_an_input_error(tmp_path, text):
    """Negative, NaN, >= Ts (0.02 s) or not a number: ValueError, one line naming the key."""
    p = tmp_path / "m.yaml"
    p.write_text(text + "\n")
    with pytest.raises(ValueError, match="tau_pitch") as exc:
        VehicleModel.from_yaml(p)
    assert "\n" not in str(exc.value)
    # Ts is the model's own: a larger Ts admits the same dead time
    assert VehicleModel.from_mapping({"Ts": 0.05, "tau_pitch": 0.02}).dead_time("pitch") == 0.02


@pytest.mark.timeout(30)
def test_bad_dead_time_stops_the_controller_node(tmp_path):
    """The controller process refuses the file at start-up: exit 2, one log line naming the key."""
    p = tmp_path / "m.yaml"
    p.write_text("tau_roll: -0.005\n")
    res = subprocess.run(
        [sys.executable, "-m", "controllers.node", "--controller", "hybrid-online"]
        + ["--mavlink", "udp:127.0.0.1:9", "--model", str(p)],
        capture_output=True,
        text=True,
        timeout=25,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "tau_roll" in lines[0], res.stderr
