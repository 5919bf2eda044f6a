"""PX4's flight modes as MAVLink carries them: HEARTBEAT.custom_mode = main << 16 | sub << 24.

The encoding is PX4's ``px4_custom_mode.h`` (main modes MANUAL 1 ... OFFBOARD 6, AUTO sub-modes READY 1 ...
LAND 6); MAVSDK's Offboard plugin sends MAV_CMD_DO_SET_MODE with param2 = 6 (OFFBOARD).
"""

from __future__ import annotations

__all__ = ["MAIN", "AUTO_SUB", "NAV_STATES", "custom_mode", "nav_state_of"]

MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

#: The emulated navigation states and their (main, sub) mode.
NAV_STATES: dict[str, tuple[int, int]] = {
    "POSCTL": (MAIN["POSCTL"], 0),
    "HOLD": (MAIN["AUTO"], AUTO_SUB["LOITER"]),
    "OFFBOARD": (MAIN["OFFBOARD"], 0),
    "TAKEOFF": (MAIN["AUTO"], AUTO_SUB["TAKEOFF"]),
    "LAND": (MAIN["AUTO"], AUTO_SUB["LAND"]),
    "RTL": (MAIN["AUTO"], AUTO_SUB["RTL"]),
}


def custom_mode(nav: str) -> int:
    """HEARTBEAT.custom_mode of the navigation state ``nav``."""
    main, sub = NAV_STATES[nav]
    return (main << 16) | (sub << 24)


def nav_state_of(main: int, sub: int) -> str | None:
    """The emulated navigation state a DO_SET_MODE (main, sub) asks for; None when not emulated."""
    if main == MAIN["AUTO"] and sub == 0:
        sub = AUTO_SUB["LOITER"]
    for name, (m, s) in NAV_STATES.items():
        if m == main and (s == sub or main != MAIN["AUTO"]):
            return name
    return None
