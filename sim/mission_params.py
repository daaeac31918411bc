"""Which firmware's mission mode the replay models, and the navigator parameters it reads.

The parameter dataclasses hold exactly what the models read, in SI units; default-constructed
they are the firmwares' own defaults (what a vehicle flies with a parameter nobody set). The
values a validation assumes come from the exported parameter files' records
(:mod:`mavlink_bridge.autopilot_params`; ``dcaswarm.delivery.mission_nav_params`` converts
them, filling what the files do not set with these defaults), so that ``sim`` stays free of
``mavlink_bridge``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any

from sim.errors import ReplayInputError


class MissionModel(str, Enum):
    """The mission-mode model a replay flies (and a validation record names)."""

    #: Firmware-neutral: each item's acceptance radius, a braking profile, turns inscribed in
    #: the acceptance circle (:class:`sim.mission_route.MissionGains`). Evidence for neither
    #: firmware.
    GENERIC = "generic"
    #: PX4 multicopter mission (navigator acceptance + FlightTaskAuto's PositionSmoothing).
    PX4 = "px4"
    #: ArduPilot Copter AUTO (AP_Mission + AC_WPNav S-curves; param2 is ignored).
    ARDUPILOT = "ardupilot"


def _check_positive(obj: object, zero_ok: tuple[str, ...] = ()) -> None:
    for name, value in asdict(obj).items():  # type: ignore[call-overload]
        v = float(value)
        ok = math.isfinite(v) and (v >= 0.0 if name in zero_ok else v > 0.0)
        if not ok:
            sign = "≥" if name in zero_ok else ">"
            raise ReplayInputError(f"{type(obj).__name__}.{name}", f"{value!r}: need {sign} 0")


@dataclass(frozen=True)
class Px4NavParams:
    """The PX4 parameters the ``px4`` model reads (PX4 defaults)."""

    nav_acc_rad_m: float = 10.0
    """NAV_ACC_RAD: acceptance radius of items whose param2 is 0 [m]."""
    nav_mc_alt_rad_m: float = 0.8
    """NAV_MC_ALT_RAD: vertical acceptance; also the altitude change at a waypoint above which
    the smoothing stops there instead of turning (``computeStartXYSpeedFromWaypoints``) [m]."""
    mpc_xy_cruise_m_s: float = 5.0
    """MPC_XY_CRUISE: horizontal cruise before any DO_CHANGE_SPEED [m/s]."""
    mpc_acc_hor_m_s2: float = 3.0
    """MPC_ACC_HOR: horizontal acceleration limit of the trajectory [m/s²]."""
    mpc_jerk_auto_m_s3: float = 4.0
    """MPC_JERK_AUTO: jerk limit of the trajectory [m/s³]."""
    mpc_xy_traj_p: float = 0.5
    """MPC_XY_TRAJ_P: share of MPC_ACC_HOR a turn may use (``max_acc_xy_radius_scale``) [-]."""
    mpc_z_v_auto_up_m_s: float = 3.0
    """MPC_Z_V_AUTO_UP: climb speed limit [m/s]."""
    mpc_z_v_auto_dn_m_s: float = 1.5
    """MPC_Z_V_AUTO_DN: descent speed limit [m/s]."""
    mpc_acc_up_max_m_s2: float = 4.0
    """MPC_ACC_UP_MAX: upward acceleration limit [m/s²]."""
    mpc_acc_down_max_m_s2: float = 3.0
    """MPC_ACC_DOWN_MAX: downward acceleration limit [m/s²]."""

    def __post_init__(self) -> None:
        _check_positive(self)
        if self.mpc_xy_traj_p > 1.0:
            raise ReplayInputError("Px4NavParams.mpc_xy_traj_p", "PX4 allows at most 1")

    def to_dict(self) -> dict[str, float]:
        """Field → value (the validation record's form)."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class ArduPilotNavParams:
    """The ArduPilot Copter parameters the ``ardupilot`` model reads (ArduPilot defaults)."""

    wpnav_speed_m_s: float = 10.0
    """WPNAV_SPEED: horizontal speed before any DO_CHANGE_SPEED [m/s]."""
    wpnav_radius_m: float = 2.0
    """WPNAV_RADIUS: a stop waypoint is reached within it; a corner's apex stays within it [m]."""
    wpnav_accel_m_s2: float = 2.5
    """WPNAV_ACCEL: horizontal acceleration limit along a leg [m/s²]."""
    wpnav_accel_c_m_s2: float = 0.0
    """WPNAV_ACCEL_C: corner acceleration limit at a corner's apex (0: 2 × WPNAV_ACCEL) [m/s²]."""
    wpnav_jerk_m_s3: float = 1.0
    """WPNAV_JERK: jerk limit along a leg [m/s³]."""
    wpnav_speed_up_m_s: float = 2.5
    """WPNAV_SPEED_UP: climb speed limit [m/s]."""
    wpnav_speed_dn_m_s: float = 1.5
    """WPNAV_SPEED_DN: descent speed limit [m/s]."""
    wpnav_accel_z_m_s2: float = 1.0
    """WPNAV_ACCEL_Z: vertical acceleration limit [m/s²]."""

    def __post_init__(self) -> None:
        _check_positive(self, zero_ok=("wpnav_accel_c_m_s2",))

    @property
    def corner_accel_m_s2(self) -> float:
        """``AC_WPNav::get_corner_acceleration``: WPNAV_ACCEL_C, or 2 × WPNAV_ACCEL if 0 [m/s²]."""
        c = self.wpnav_accel_c_m_s2
        return c if c > 0.0 else 2.0 * self.wpnav_accel_m_s2

    def to_dict(self) -> dict[str, float]:
        """Field → value (the validation record's form)."""
        return {k: float(v) for k, v in asdict(self).items()}


NavParams = Px4NavParams | ArduPilotNavParams


def params_doc(params: NavParams | None) -> dict[str, Any] | None:
    """The record form of one vehicle's parameters (None for ``generic``)."""
    return None if params is None else params.to_dict()


#: PX4 parameter → ``Px4NavParams`` field (PX4 stores these in SI units).
PX4_NAMES = {
    "NAV_ACC_RAD": "nav_acc_rad_m",
    "NAV_MC_ALT_RAD": "nav_mc_alt_rad_m",
    "MPC_XY_CRUISE": "mpc_xy_cruise_m_s",
    "MPC_ACC_HOR": "mpc_acc_hor_m_s2",
    "MPC_JERK_AUTO": "mpc_jerk_auto_m_s3",
    "MPC_XY_TRAJ_P": "mpc_xy_traj_p",
    "MPC_Z_V_AUTO_UP": "mpc_z_v_auto_up_m_s",
    "MPC_Z_V_AUTO_DN": "mpc_z_v_auto_dn_m_s",
    "MPC_ACC_UP_MAX": "mpc_acc_up_max_m_s2",
    "MPC_ACC_DOWN_MAX": "mpc_acc_down_max_m_s2",
}
#: ArduPilot parameter → (``ArduPilotNavParams`` field, factor to SI): WPNAV_* speeds,
#: distances and accelerations are stored in centimetres, WPNAV_JERK in m/s³.
ARDUPILOT_NAMES = {
    "WPNAV_SPEED": ("wpnav_speed_m_s", 0.01),
    "WPNAV_RADIUS": ("wpnav_radius_m", 0.01),
    "WPNAV_ACCEL": ("wpnav_accel_m_s2", 0.01),
    "WPNAV_ACCEL_C": ("wpnav_accel_c_m_s2", 0.01),
    "WPNAV_JERK": ("wpnav_jerk_m_s3", 1.0),
    "WPNAV_SPEED_UP": ("wpnav_speed_up_m_s", 0.01),
    "WPNAV_SPEED_DN": ("wpnav_speed_dn_m_s", 0.01),
    "WPNAV_ACCEL_Z": ("wpnav_accel_z_m_s2", 0.01),
}


def from_firmware(model: MissionModel, values: Mapping[str, float]) -> NavParams | None:
    """The parameters ``model`` flies with, read from firmware parameters by name in the
    firmware's own units (a vehicle's store, or a parameter file's record); a parameter
    ``values`` does not hold keeps the firmware's default. None for ``generic``.

    Raises:
        ReplayInputError: a value the model cannot fly with (not finite, not positive).
    """
    if model is MissionModel.PX4:
        px4 = {f: float(values[n]) for n, f in PX4_NAMES.items() if n in values}
        return Px4NavParams(**px4)
    if model is MissionModel.ARDUPILOT:
        ap = {f: float(values[n]) * k for n, (f, k) in ARDUPILOT_NAMES.items() if n in values}
        return ArduPilotNavParams(**ap)
    return None
