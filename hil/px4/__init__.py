"""The ``px4-offboard`` link profile: the plant side of the link behaves as a PX4 autopilot.

An unmodified offboard application (MAVSDK, MAVROS) is the unit under test. It connects to the run's UDP
port, sees a PX4 vehicle (HEARTBEAT, parameters, COMMAND_ACK, telemetry at PX4's onboard-link rates), arms,
switches to offboard and streams setpoints. Everything PX4-like lives in this package; the runner hands the
profile the sensor frames (after faults) and applies the attitude command it returns. See docs/px4-offboard.md.

``Px4Autopilot`` is imported on first use (PEP 562): checking a profile name (``hil.px4.profile``) must not
pay for numpy and pymavlink, so that ``hil run`` rejects a bad file at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hil.px4.profile import PROFILE_NAME, PROFILES, check_profile

if TYPE_CHECKING:
    from hil.px4.autopilot import Px4Autopilot

__all__ = ["PROFILES", "PROFILE_NAME", "Px4Autopilot", "check_profile"]


def __getattr__(name: str) -> Any:
    if name == "Px4Autopilot":
        from hil.px4.autopilot import Px4Autopilot

        return Px4Autopilot
    raise AttributeError(f"module 'hil.px4' has no attribute {name!r}")
