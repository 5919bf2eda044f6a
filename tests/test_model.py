"""VehicleModel: defaults, YAML round trip, unknown keys."""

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
