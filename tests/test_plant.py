"""hil.plant: the emulated attitude loop follows eq. (1); pitch and roll move the vehicle the wire's way;
a slow approach docks and a fast one rebounds."""

import math

import numpy as np
import pytest
from scipy.signal import lsim

from hil.plant import AttitudeLoop, Plant, VehicleParams, Wall, World

HOVER = 0.65 * 9.81


def _plant(**kw: object) -> Plant:
    p = Plant(World(wall=Wall(x_m=5.0)), VehicleParams(**kw))  # type: ignore[arg-type]
    p.reset(np.array([0.5, 0.0, 1.0]))
    return p


def test_hover_holds_still() -> None:
    p = _plant()
    for _ in range(2000):
        p.step()
    tr = p.truth()
    assert np.linalg.norm(tr.pos - [0.5, 0.0, 1.0]) < 1e-3
    assert p.t_us == 2_000_000


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_zero_lag_attitude_step_is_eq_1(axis: str) -> None:
    p = _plant(rotor_tau_up_s=0.0, rotor_tau_down_s=0.0)
    ref = 0.08
    cmd = (ref, 0.0) if axis == "roll" else (0.0, ref)
    p.set_command(cmd[0], cmd[1], 0.0, HOVER / math.cos(ref))
    got = []
    for _ in range(400):
        p.step()
        r, pt, _ = p.truth().rpy_ned
        got.append(r if axis == "roll" else pt)
    loop = getattr(AttitudeLoop(), axis)
    t = np.arange(1, 401) * 1e-3
    _, y, _ = lsim(([loop.c], [1.0, loop.b_d, loop.b]), np.full(400, ref), t - 1e-3)
    assert np.max(np.abs(np.array(got) - y)) < 0.02 * ref


def test_pitch_nose_down_flies_towards_the_wall_and_roll_right_flies_east() -> None:
    p = _plant()
    p.set_command(0.0, -0.1, 0.0, HOVER / math.cos(0.1))
    for _ in range(500):
        p.step()
    assert p.truth().vel[0] > 0.2
    p = _plant()
    p.set_command(0.1, 0.0, 0.0, HOVER / math.cos(0.1))
    for _ in range(500):
        p.step()
    assert p.truth().vel[1] < -0.2  # east is world -y


def test_rotor_lag_and_thrust_limit() -> None:
    p = _plant()
    p.set_command(0.0, 0.0, 0.0, 100.0)
    p.step()
    assert all(f < 5.58 for f in p.truth().rotor_thrust_n)
    for _ in range(300):
        p.step()
    assert np.allclose(p.truth().rotor_thrust_n, 5.58)


def _approach(speed: float) -> float:
    """Largest gap (m) after the first touch when flying into a wall at ``speed`` (m/s), pushing."""
    p = Plant(World(wall=Wall(x_m=0.5 + 0.312 + 0.02)), VehicleParams())
    p.reset(np.array([0.5, 0.0, 1.0]))
    p.data.qvel[0] = speed
    p.set_command(0.0, -0.075, 0.0, HOVER / math.cos(0.075))
    first, gap = None, 0.0
    for i in range(2000):
        p.step()
        tr = p.truth()
        if tr.contact and first is None:
            first = i
        if first is not None and tr.x_surface is not None:
            gap = max(gap, -tr.x_surface)
    assert first is not None
    return gap


def test_slow_approach_docks_fast_one_rebounds() -> None:
    assert _approach(0.3) < 0.002  # measured 0.0 mm
    assert _approach(1.2) > 0.01  # measured 14 mm


def test_touch_sensor_reads_the_push() -> None:
    p = Plant(World(wall=Wall(x_m=0.5 + 0.312 + 0.005)), VehicleParams())
    p.reset(np.array([0.5, 0.0, 1.0]))
    p.set_command(0.0, -0.075, 0.0, HOVER / math.cos(0.075))
    for _ in range(2000):
        p.step()
    front, back = p.truth().touch_n
    # Pushing with pitch -0.075 rad: F_x ~= m g tan(theta) ~= 0.48 N.
    assert 0.35 < front < 0.65 and back == 0.0
    assert p.contact_wrench()[0] < -0.3  # the wall pushes back along -x


def test_steps_run_back_to_back_give_the_same_trajectory_bit_for_bit() -> None:
    """Plant.advance(n) (what the runner calls between events) is n single steps, also in contact."""
    one, many = (Plant(World(wall=Wall(x_m=1.2)), VehicleParams()) for _ in range(2))
    for p in (one, many):
        p.reset(np.array([0.8, 0.0, 1.0]))
        p.set_command(0.0, -0.15, 0.0, HOVER / math.cos(0.15))  # nose down: towards the wall, into it
    for n in (1, 3, 7, 20, 169, 800):
        for _ in range(n):
            one.step()
        assert many.advance(n) == n
        assert one.t_us == many.t_us
        assert np.array_equal(one.data.qpos, many.data.qpos) and np.array_equal(one.data.qvel, many.data.qvel)
        assert one._rotor == many._rotor
    assert max(one.truth().touch_n) > 0.0  # the comparison covered contact with the wall
