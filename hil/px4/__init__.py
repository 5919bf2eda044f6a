"""The ``px4-offboard`` link profile: the plant side of the link behaves as a PX4 autopilot.

An unmodified offboard application (MAVSDK, MAVROS) is the unit under test. It connects to the run's UDP
port, sees a PX4 vehicle (HEARTBEAT, parameters, COMMAND_ACK, telemetry at PX4's onboard-link rates), arms,
switches to offboard and streams setpoints. Everything PX4-like lives in this package; the runner hands the
profile the sensor frames (after faults) and applies the attitude command it returns. See docs/px4-offboard.md.
"""

from hil.px4.autopilot import PROFILE_NAME, PROFILES, Px4Autopilot, check_profile

__all__ = ["PROFILES", "PROFILE_NAME", "Px4Autopilot", "check_profile"]
