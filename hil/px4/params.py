"""The emulated PX4's parameters and the MAVLink parameter protocol MAVSDK uses (read at connect, get/set).

Values are PX4 v1.13's defaults except where the vehicle differs (MPC_THR_HOVER, set per run from the
vehicle's mass: the ASLquad hovers at 0.65 kg x 9.81 / 22.32 N = 0.2857). INT32 values travel bytewise in
PARAM_VALUE's float, as PX4 sends them.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["Params", "DEFAULTS"]

_F = mavlink2.MAV_PARAM_TYPE_REAL32
_I = mavlink2.MAV_PARAM_TYPE_INT32

#: name -> (default, MAVLink type, allowed range or None)
DEFAULTS: dict[str, tuple[float, int, tuple[float, float] | None]] = {
    "COM_OF_LOSS_T": (1.0, _F, (0.0, 60.0)),  # s: offboard setpoints older than this = offboard lost
    "COM_OBL_ACT": (0, _I, (-1, 2)),  # offboard-loss action: -1 none, 0 Land, 1 Hold, 2 Return
    "COM_OBL_RC_ACT": (0, _I, (-1, 5)),  # with RC (there is none here): kept for completeness
    "EKF2_NOAID_TOUT": (5_000_000, _I, (500_000, 10_000_000)),  # us of dead reckoning before pos invalid
    "MIS_TAKEOFF_ALT": (2.5, _F, (0.0, 3.0)),  # m above home
    "MPC_LAND_SPEED": (0.7, _F, (0.1, 2.0)),  # m/s
    "MPC_THR_HOVER": (0.5, _F, (0.1, 0.8)),  # normalised hover thrust; Px4Autopilot sets the vehicle's
    "MPC_XY_P": (0.95, _F, (0.0, 2.0)),  # 1/s position gain
    "MPC_Z_P": (1.0, _F, (0.0, 1.5)),
    "MPC_XY_VEL_P_ACC": (1.8, _F, (1.2, 5.0)),  # 1/s velocity gain (acceleration per m/s)
    "MPC_XY_VEL_I_ACC": (0.4, _F, (0.0, 60.0)),  # 1/s^2
    "MPC_XY_VEL_D_ACC": (0.2, _F, (0.0, 2.0)),  # dimensionless
    "MPC_Z_VEL_P_ACC": (4.0, _F, (2.0, 15.0)),
    "MPC_Z_VEL_I_ACC": (2.0, _F, (0.2, 3.0)),
    "MPC_Z_VEL_D_ACC": (0.0, _F, (0.0, 2.0)),
    "MPC_XY_VEL_MAX": (12.0, _F, (0.0, 20.0)),  # m/s
    "MPC_Z_VEL_MAX_UP": (3.0, _F, (0.5, 8.0)),
    "MPC_Z_VEL_MAX_DN": (1.5, _F, (0.5, 4.0)),
    "MPC_TILTMAX_AIR": (45.0, _F, (20.0, 89.0)),  # deg
    "SYS_AUTOSTART": (4001, _I, None),
    "MAV_SYS_ID": (1, _I, None),
}


def _to_wire(value: float, ptype: int) -> float:
    if ptype == _I:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def _from_wire(value: float, ptype: int) -> float:
    if ptype == _I:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


@dataclass
class Params:
    """The parameter table; ``changed`` lists (name, value) set over MAVLink, for the recording."""

    values: dict[str, float] = field(default_factory=lambda: {k: float(v[0]) for k, v in DEFAULTS.items()})
    changed: list[tuple[str, float]] = field(default_factory=list)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def _value_msg(self, name: str) -> Any:
        names = list(self.values)
        ptype = DEFAULTS[name][1]
        return mavlink2.MAVLink_param_value_message(
            name.encode(), _to_wire(self.values[name], ptype), ptype, len(names), names.index(name)
        )

    def handle(self, msg: Any) -> list[Any]:
        """PARAM_VALUE answers to PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (others: none)."""
        kind = msg.get_type()
        names = list(self.values)
        if kind == "PARAM_REQUEST_LIST":
            return [self._value_msg(n) for n in names]
        if kind == "PARAM_REQUEST_READ":
            pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index >= 0:
                return [self._value_msg(names[msg.param_index])] if msg.param_index < len(names) else []
            return [self._value_msg(pid)] if pid in self.values else []
        if kind == "PARAM_SET":
            pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if pid not in self.values:
                return []
            _, ptype, bounds = DEFAULTS[pid]
            value = _from_wire(float(msg.param_value), ptype)
            if math.isfinite(value) and (bounds is None or bounds[0] <= value <= bounds[1]):
                self.values[pid] = value
                self.changed.append((pid, value))
            return [self._value_msg(pid)]  # PX4 answers with the value it holds, set or not
        return []
