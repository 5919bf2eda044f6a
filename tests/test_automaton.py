"""Flow maps (3)-(5), guard map (Table I) and reset map of controllers.hybrid.automaton."""

import numpy as np
import pytest

from controllers.hybrid.automaton import Edge, Mode, aux_mode, flow_map, guard_map, next_mode, reset_map
from controllers.model import VehicleModel

M = VehicleModel()
DX = M.dx_min


@pytest.mark.timeout(10)
def test_flow_maps_match_equations():
    ff = flow_map("lon", Mode.FF, M)
    assert ff.A_closed[1, 1] == -1.25 and ff.A_closed[1, 2] == -M.g
    assert ff.B[3, 0] == 491.0 and ff.A[3, 2] == -491.0 and ff.A[3, 3] == -59.71
    pi = flow_map("lon", Mode.PI, M)
    assert np.all(pi.A_closed[1] == 0.0)  # forward motion constrained
    assert pi.A_closed[3, 2] == pytest.approx(-491.0 + M.l_E * M.m * M.g / M.pitch_inertia)
    assert M.l_E == pytest.approx(0.3 * np.sin(0.14 + 0.035))
    # output F_x = -m g theta > 0 for a forward push (theta < 0)
    assert (pi.C @ np.array([0, 0, -0.1, 0]))[4] == pytest.approx(0.1 * M.m * M.g)
    lat_ff, lat_pi = flow_map("lat", "FF", M), flow_map("lat", "PI", M)
    assert lat_ff.A[1, 2] == M.g and lat_ff.A[1, 1] == -1.25 and lat_pi.A[1, 1] == -M.lambda_lat_pi
    alt = flow_map("alt", "PI", M)
    assert alt.B[1, 0] == pytest.approx(-1 / M.m) and alt.A[1, 1] == -M.lambda_alt_pi
    with pytest.raises(ValueError):
        flow_map("yaw", "FF", M)


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    "mode, s, v, v_prev, edge",
    [
        (Mode.FF, True, 0.01, 0.3, Edge.DOCK),  # stopped by the wall, tactile on
        (Mode.FF, True, 0.0, 0.0, Edge.DOCK),  # resting on the wall
        (Mode.FF, True, -0.3, 0.4, Edge.REBOUND),  # bounced back
        (Mode.FF, False, -0.3, 0.4, Edge.REBOUND),  # rebound needs no tactile
        (Mode.FF, False, 0.0, 0.3, None),  # stopped in the air: no contact
        (Mode.FF, True, 0.2, 0.3, None),  # still approaching fast
        (Mode.FF, False, 0.3, 0.3, None),
        (Mode.PI, False, -0.2, 0.0, Edge.UNDOCK),
        (Mode.PI, False, -0.01, 0.0, None),  # below the threshold: stay
        (Mode.PI, True, -0.2, 0.0, None),  # tactile still on
        (Mode.FF, True, float("nan"), 0.0, None),
    ],
)
def test_guard_map_table_one(mode, s, v, v_prev, edge):
    assert guard_map(mode, s, v, v_prev, DX) is edge
    expect = mode if edge is None else edge.value[1]
    assert next_mode(mode, s, v, v_prev, DX) is expect


@pytest.mark.timeout(10)
def test_aux_mode_follows_lon():
    assert aux_mode(Mode.PI) is Mode.PI and aux_mode("FF") is Mode.FF


@pytest.mark.timeout(10)
def test_reset_map():
    x = np.array([0.0, 0.4, -0.05, 0.1])
    r = reset_map(Edge.REBOUND, x, M)
    assert r[1] == pytest.approx(-M.restitution * 0.4)
    assert r[3] == pytest.approx(0.1 - M.l_E * M.m * (1 + M.restitution) * 0.4 / M.pitch_inertia)
    d = reset_map(Edge.DOCK, np.array([-1e-4, 0.03, -0.05, 0.0]), M)
    assert d[0] == 0.0 and d[1] == 0.0 and d[3] < 0.0
    assert np.array_equal(reset_map(Edge.UNDOCK, x, M), x)
