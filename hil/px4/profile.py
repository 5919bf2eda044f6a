"""The link profiles a run may use, and which clock each needs (import-free: ``hil run`` checks every file
with it before anything heavy is imported)."""

from __future__ import annotations

__all__ = ["PROFILES", "PROFILE_NAME", "check_profile"]

PROFILE_NAME = "px4-offboard"
PROFILES = ("native", PROFILE_NAME)


def check_profile(profile: str, clock_mode: str) -> str | None:
    """Why ``profile`` cannot run with ``clock_mode`` (one line), or None when it can."""
    if profile not in PROFILES:
        return f"links.profile: unknown profile {profile!r} (expected one of: {', '.join(PROFILES)})"
    if profile == PROFILE_NAME and clock_mode != "realtime":
        return (
            f"links.profile {PROFILE_NAME} needs --clock realtime: the offboard application runs on its own "
            f"clock and knows nothing of lockstep ticks (clock: {clock_mode})"
        )
    return None
