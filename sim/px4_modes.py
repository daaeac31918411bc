"""PX4 flight modes as a simulated vehicle reports them in HEARTBEAT.custom_mode.

Numbers from ``px4_custom_mode.h`` (PX4-Autopilot src/modules/commander/px4_custom_mode.h):
``custom_mode = main_mode << 16 | sub_mode << 24``. (``mavlink_bridge.px4_modes`` holds the
ground-station side; ``sim`` and ``mavlink_bridge`` do not import each other.)
"""

from __future__ import annotations

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = (
    1,
    2,
    3,
    4,
    5,
    6,
)
MAIN_NAMES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
}
AUTO_SUB_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode (``union px4_custom_mode``)."""
    return (main << 16) | (sub << 24)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` of a PX4 HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(main: int, sub: int) -> str:
    if main == MAIN_AUTO:
        return f"AUTO.{AUTO_SUB_NAMES.get(sub, str(sub))}"
    return MAIN_NAMES.get(main, str(main))
