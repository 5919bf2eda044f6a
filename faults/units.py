"""MAV_CMD_INJECT_FAILURE's vocabulary (FAILURE_UNIT, FAILURE_TYPE) mapped onto this harness's faults.

| FAILURE_UNIT                 | target        | FAILURE_TYPE -> fault type                                   |
|------------------------------|---------------|--------------------------------------------------------------|
| SENSOR_GYRO, SENSOR_ACCEL    | imu           | OFF, STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT (same names) |
| SENSOR_VIO                   | mocap         | same as above (the motion-capture pose is PX4's external vision) |
| SENSOR_DISTANCE_SENSOR       | tactile       | same as above (the docking pads' touch sensors)              |
| SYSTEM_MOTOR (instance 0 = all, 1-4 = rotor0-3) | rotorN | OFF -> thrust_loss (fraction 1)                 |
| SYSTEM_MAVLINK_SIGNAL        | mavlink       | OFF -> partition, GARBAGE -> corruption, DELAYED -> latency, INTERMITTENT -> loss |

Sensor instances: 0 (all) or 1 (the one there is). Everything else is answered MAV_RESULT_UNSUPPORTED.
FAILURE_TYPE_OK clears the running faults of the unit's targets.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from faults.spec import ROTOR_TARGETS

FAILURE_TYPE_OK = mavlink2.FAILURE_TYPE_OK

_SENSOR_TYPES = {
    mavlink2.FAILURE_TYPE_OFF: "off",
    mavlink2.FAILURE_TYPE_STUCK: "stuck",
    mavlink2.FAILURE_TYPE_GARBAGE: "garbage",
    mavlink2.FAILURE_TYPE_WRONG: "wrong",
    mavlink2.FAILURE_TYPE_SLOW: "slow",
    mavlink2.FAILURE_TYPE_DELAYED: "delayed",
    mavlink2.FAILURE_TYPE_INTERMITTENT: "intermittent",
}
_SENSOR_UNITS = {
    mavlink2.FAILURE_UNIT_SENSOR_GYRO: "imu",
    mavlink2.FAILURE_UNIT_SENSOR_ACCEL: "imu",
    mavlink2.FAILURE_UNIT_SENSOR_VIO: "mocap",
    mavlink2.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR: "tactile",
}
_LINK_TYPES = {
    mavlink2.FAILURE_TYPE_OFF: "partition",
    mavlink2.FAILURE_TYPE_GARBAGE: "corruption",
    mavlink2.FAILURE_TYPE_DELAYED: "latency",
    mavlink2.FAILURE_TYPE_INTERMITTENT: "loss",
}


@dataclass(frozen=True)
class Mapped:
    """What an INJECT_FAILURE asks for here: the targets and (unless it is FAILURE_TYPE_OK) the type."""

    targets: tuple[str, ...]
    type: str | None  # None: FAILURE_TYPE_OK, clear


def name_of(enum: str, value: int) -> str:
    """The MAVLink name of ``value`` in enum ``enum`` (e.g. FAILURE_UNIT_SENSOR_VIO), or the number."""
    entry = mavlink2.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


def targets_of(unit: int, instance: int) -> tuple[str, ...]:
    """The targets of ``unit``/``instance``; empty when there is no such unit here."""
    if unit in _SENSOR_UNITS:
        return (_SENSOR_UNITS[unit],) if instance in (0, 1) else ()
    if unit == mavlink2.FAILURE_UNIT_SYSTEM_MOTOR:
        if instance == 0:
            return ROTOR_TARGETS
        return (ROTOR_TARGETS[instance - 1],) if 1 <= instance <= len(ROTOR_TARGETS) else ()
    if unit == mavlink2.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
        return ("mavlink",) if instance in (0, 1) else ()
    return ()


def map_failure(unit: int, failure_type: int, instance: int) -> Mapped | None:
    """The harness fault for an INJECT_FAILURE, or None when unsupported."""
    targets = targets_of(unit, instance)
    if not targets:
        return None
    if failure_type == FAILURE_TYPE_OK:
        return Mapped(targets, None)
    if unit in _SENSOR_UNITS:
        kind = _SENSOR_TYPES.get(failure_type)
    elif unit == mavlink2.FAILURE_UNIT_SYSTEM_MOTOR:
        kind = "thrust_loss" if failure_type == mavlink2.FAILURE_TYPE_OFF else None
    else:
        kind = _LINK_TYPES.get(failure_type)
    return None if kind is None else Mapped(targets, kind)
