"""hil.links.frames: the world <-> NED/FRD conversion, both ways."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hil.links import frames

angles = st.floats(-1.4, 1.4)


def test_world_x_is_north_and_up_is_minus_down() -> None:
    assert np.allclose(frames.world_to_ned(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])
    assert np.allclose(frames.ned_to_world(frames.world_to_ned(np.array([0.3, -0.2, 1.0]))), [0.3, -0.2, 1.0])


@given(angles, angles, st.floats(-3.1, 3.1))
def test_euler_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = frames.euler_to_quat(roll, pitch, yaw)
    assert math.isclose(float(np.linalg.norm(q)), 1.0, rel_tol=1e-12)
    r, p, y = frames.quat_to_euler(q)
    assert np.allclose([r, p, y], [roll, pitch, yaw], atol=1e-9)


@given(angles, angles, st.floats(-3.1, 3.1))
def test_attitude_conversion_is_an_involution(roll: float, pitch: float, yaw: float) -> None:
    q = frames.euler_to_quat(roll, pitch, yaw)
    assert np.allclose(frames.quat_ned_frd_to_world_flu(frames.quat_world_flu_to_ned_frd(q)), q)


def test_nose_down_in_world_is_negative_pitch_on_the_wire() -> None:
    # A rotation about world +y by +0.1 rad tilts the FLU nose towards -z (down) ...
    q_world = np.array([math.cos(0.05), 0.0, math.sin(0.05), 0.0])
    _, pitch, _ = frames.quat_to_euler(frames.quat_world_flu_to_ned_frd(q_world))
    # ... which is pitch -0.1 in FRD/NED (nose-up positive), the paper's forward push (theta < 0).
    assert math.isclose(pitch, -0.1, abs_tol=1e-12)


def test_yaw_left_in_world_is_negative_yaw_in_ned() -> None:
    q_world = np.array([math.cos(0.25), 0.0, 0.0, math.sin(0.25)])  # +0.5 rad about world +z (to the left)
    _, _, yaw = frames.quat_to_euler(frames.quat_world_flu_to_ned_frd(q_world))
    assert math.isclose(yaw, -0.5, abs_tol=1e-12)
