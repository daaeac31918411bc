"""The autopilot parameters a validated plan assumes, one typed record per firmware.

The mission-mode models (the replay), the parameter files (:mod:`mavlink_bridge.param_export`),
``dcaswarm upload --set-params`` and the simulated vehicles' parameter stores
(:mod:`sim.param_server`) all take their values from here: :class:`Px4NavParams` and
:class:`ArduPilotNavParams`. Default-constructed, each holds the firmware's *own* defaults;
:meth:`Px4NavParams.from_limits` / :meth:`ArduPilotNavParams.from_limits` derive the values a
validation assumed from plain numbers (:class:`NavLimits`; :func:`mavlink_bridge.param_export.
nav_limits` computes them from a plan's mission). Fields carry SI-or-firmware units in their
names (``_cm_s`` where the firmware counts centimetres); :meth:`to_firmware` gives the firmware
name → value mapping, :meth:`params` the same with MAVLink types, units and documented ranges.

Sources (names, units, defaults, ranges), read from the firmwares' own definitions:

* PX4: ``src/modules/navigator/navigator_params.c`` (NAV_ACC_RAD 10 m, NAV_MC_ALT_RAD 0.8 m),
  ``src/modules/mc_pos_control/multicopter_autonomous_params.c`` (MPC_XY_CRUISE 5 m/s,
  MPC_Z_V_AUTO_UP 3 / _DN 1.5 m/s, MPC_ACC_HOR 3 m/s², MPC_JERK_AUTO 4 m/s³),
  ``multicopter_position_control_limits_params.c`` (MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3,
  MPC_Z_VEL_MAX_DN 1 m/s), ``src/modules/commander/commander_params.c`` (COM_OF_LOSS_T 1 s,
  COM_OBL_RC_ACT 0..7; COM_OBL_ACT no longer exists), ``src/modules/navigator/
  geofence_params.c`` (GF_ACTION 0..5 default 2, GF_MAX_HOR_DIST / GF_MAX_VER_DIST m, 0 off).
  Every PX4 parameter is INT32 or REAL32.
* ArduPilot Copter (4.x): ``libraries/AC_WPNav/AC_WPNav.cpp`` (WPNAV_SPEED 1000 cm/s,
  WPNAV_RADIUS 200 cm, WPNAV_SPEED_UP 250 / _DN 150 cm/s, WPNAV_ACCEL 250 cm/s² range 50–500,
  WPNAV_ACCEL_C cm/s² with 0 = 2 × WPNAV_ACCEL, WPNAV_JERK 1 m/s³ range 1–20: all AP_Float),
  ``libraries/AC_Fence/AC_Fence.cpp`` (FENCE_ENABLE, FENCE_TYPE bitmask, FENCE_ACTION: AP_Int8;
  FENCE_ALT_MAX m range 10–1000: AP_Float), ``ArduCopter/Parameters.cpp`` (GUID_TIMEOUT s,
  range 0.1–5, default 3). ArduPilot 4.7 renames the WPNAV_* parameters (WP_SPD in m/s, …);
  these files are for the WPNAV_* firmwares.

Documented ranges are not enforced by either firmware on PARAM_SET; a derived value outside one
is kept (the validation assumed it) and reported by :func:`out_of_range`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import Enum

#: MAV_AUTOPILOT of each firmware value ("px4" / "ardupilot", as ``missions.Autopilot``).
MAV_AUTOPILOT = {"px4": 12, "ardupilot": 3}


class ParamType(str, Enum):
    """MAVLink parameter type (MAV_PARAM_TYPE) of a firmware parameter."""

    #: 8-bit signed integer, MAV_PARAM_TYPE_INT8 = 2 (ArduPilot AP_Int8).
    INT8 = "int8"
    #: 16-bit signed integer, MAV_PARAM_TYPE_INT16 = 4 (ArduPilot AP_Int16).
    INT16 = "int16"
    #: 32-bit signed integer, MAV_PARAM_TYPE_INT32 = 6 (PX4 integers, ArduPilot AP_Int32).
    INT32 = "int32"
    #: 32-bit float, MAV_PARAM_TYPE_REAL32 = 9.
    REAL32 = "real32"

    @property
    def mav_type(self) -> int:
        """The MAV_PARAM_TYPE number (the last column of a QGC parameter file)."""
        return {"int8": 2, "int16": 4, "int32": 6, "real32": 9}[self.value]

    @property
    def is_integer(self) -> bool:
        """Whether values are whole numbers (set with ``set_param_int``)."""
        return self is not ParamType.REAL32

    @classmethod
    def from_mav_type(cls, mav_type: int) -> ParamType:
        """The type of MAV_PARAM_TYPE ``mav_type``; ValueError for one not used here."""
        for member in cls:
            if member.mav_type == mav_type:
                return member
        raise ValueError(f"MAV_PARAM_TYPE {mav_type} is not a type these files use")


class OffboardLossAction(str, Enum):
    """What a vehicle does when its offboard setpoints stop."""

    #: PX4 Position mode (COM_OBL_RC_ACT 0, PX4's default; needs RC sticks).
    POSITION = "position"
    #: Return to launch (COM_OBL_RC_ACT 3).
    RETURN = "return"
    #: Land where it is (COM_OBL_RC_ACT 4).
    LAND = "land"
    #: Hold where it is (COM_OBL_RC_ACT 5; what the simulated vehicles do).
    HOLD = "hold"

    @property
    def px4_code(self) -> int:
        """COM_OBL_RC_ACT value."""
        return {"position": 0, "return": 3, "land": 4, "hold": 5}[self.value]


class FenceAction(str, Enum):
    """What a vehicle does on a geofence breach."""

    #: Report only (PX4 GF_ACTION 1 Warning, ArduPilot FENCE_ACTION 0).
    REPORT = "report"
    #: Stop and hold (PX4 GF_ACTION 2 Hold, PX4's default; ArduPilot 4 Brake or Land).
    HOLD = "hold"
    #: Return to launch (PX4 3; ArduPilot 1 RTL or Land, ArduPilot's default).
    RETURN = "return"
    #: Land (PX4 5; ArduPilot 2 Always Land).
    LAND = "land"

    @property
    def px4_code(self) -> int:
        """GF_ACTION value."""
        return {"report": 1, "hold": 2, "return": 3, "land": 5}[self.value]

    @property
    def ardupilot_code(self) -> int:
        """FENCE_ACTION value (Copter)."""
        return {"report": 0, "hold": 4, "return": 1, "land": 2}[self.value]


@dataclass(frozen=True)
class FirmwareParam:
    """One parameter as the firmware stores it."""

    name: str
    """Firmware parameter name (≤ 16 characters)."""
    value: float
    """Value in the firmware's unit (a whole number for integer types)."""
    type: ParamType
    """MAVLink type the firmware declares."""
    unit: str
    """The firmware's unit ("" for enums and flags)."""
    description: str
    """What the validation assumes it to be."""
    documented_range: tuple[float, float] | None = None
    """The firmware's documented (not enforced) range."""

    def value_text(self) -> str:
        """The value as both file formats write it: an integer, or the shortest decimal that
        reads back as the same float32 (never exponent notation, never ``nan``)."""
        if self.type.is_integer:
            return str(int(self.value))
        import numpy as np

        return str(np.format_float_positional(np.float32(self.value), unique=True, trim="-"))


@dataclass(frozen=True)
class NavLimits:
    """What a validation assumed of one vehicle, in SI units (planner-agnostic)."""

    cruise_speed_m_s: float
    """Top commanded mission speed (largest DO_CHANGE_SPEED) [m/s]."""
    climb_speed_m_s: float
    """Fastest climb of the validated stream [m/s]."""
    descent_speed_m_s: float
    """Fastest descent of the validated stream (positive) [m/s]."""
    accel_m_s2: float
    """Braking and cornering acceleration the mission model uses [m/s²]."""
    acceptance_radius_m: float
    """Smallest waypoint acceptance radius of the mission [m]."""
    fence_alt_max_m: float
    """Geofence ceiling above the vehicle's home [m]."""
    fence_max_horizontal_m: float
    """Farthest geofence point from the vehicle's home, horizontally [m]."""
    offboard_loss_timeout_s: float = 1.0
    """Setpoint gap after which the vehicle leaves offboard [s] (the simulator's rule)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = float(getattr(self, f.name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"NavLimits.{f.name}: {value!r} is not a finite number ≥ 0")


def _check_fields(record: object) -> None:
    """Every numeric field finite and ≥ 0 (enums pass)."""
    for f in fields(record):  # type: ignore[arg-type]
        value = getattr(record, f.name)
        if isinstance(value, Enum):
            continue
        if not (math.isfinite(float(value)) and float(value) >= 0.0):
            raise ValueError(f"{type(record).__name__}.{f.name}: {value!r} is not finite ≥ 0")


@dataclass(frozen=True)
class Px4NavParams:
    """PX4 multicopter parameters of mission mode, offboard loss and geofence.

    Defaults are PX4's; :meth:`from_limits` gives a validation's values.
    """

    nav_acc_rad_m: float = 10.0
    """NAV_ACC_RAD [m]: acceptance radius of a waypoint whose param2 is 0."""
    nav_mc_alt_rad_m: float = 0.8
    """NAV_MC_ALT_RAD [m]: vertical acceptance of every multicopter waypoint."""
    mpc_xy_cruise_m_s: float = 5.0
    """MPC_XY_CRUISE [m/s]: mission speed until a DO_CHANGE_SPEED."""
    mpc_xy_vel_max_m_s: float = 12.0
    """MPC_XY_VEL_MAX [m/s]: cap on every horizontal speed, DO_CHANGE_SPEED included."""
    mpc_z_v_auto_up_m_s: float = 3.0
    """MPC_Z_V_AUTO_UP [m/s]: climb speed in missions."""
    mpc_z_v_auto_dn_m_s: float = 1.5
    """MPC_Z_V_AUTO_DN [m/s]: descent speed in missions."""
    mpc_z_vel_max_up_m_s: float = 3.0
    """MPC_Z_VEL_MAX_UP [m/s]: cap on climb in every mode (offboard too)."""
    mpc_z_vel_max_dn_m_s: float = 1.0
    """MPC_Z_VEL_MAX_DN [m/s]: cap on descent in every mode (offboard too)."""
    mpc_acc_hor_m_s2: float = 3.0
    """MPC_ACC_HOR [m/s²]: horizontal acceleration of the mission trajectory."""
    mpc_jerk_auto_m_s3: float = 4.0
    """MPC_JERK_AUTO [m/s³]: jerk limit of the mission trajectory."""
    com_of_loss_t_s: float = 1.0
    """COM_OF_LOSS_T [s]: setpoint gap that triggers the offboard-loss action."""
    com_obl_rc_act: OffboardLossAction = OffboardLossAction.POSITION
    """COM_OBL_RC_ACT: the offboard-loss action."""
    gf_action: FenceAction = FenceAction.HOLD
    """GF_ACTION: the geofence breach action."""
    gf_max_hor_dist_m: float = 0.0
    """GF_MAX_HOR_DIST [m]: horizontal distance from home that breaches (0: off)."""
    gf_max_ver_dist_m: float = 0.0
    """GF_MAX_VER_DIST [m]: height above home that breaches (0: off)."""

    def __post_init__(self) -> None:
        _check_fields(self)

    @classmethod
    def from_limits(cls, limits: NavLimits, jerk_m_s3: float | None = None) -> Px4NavParams:
        """The values a validation with ``limits`` assumed (caps raised to what the plan flies,
        never below PX4's defaults; jerk: PX4's default unless given)."""
        d = cls()
        return cls(
            nav_acc_rad_m=limits.acceptance_radius_m,
            nav_mc_alt_rad_m=limits.acceptance_radius_m,
            mpc_xy_cruise_m_s=limits.cruise_speed_m_s,
            mpc_xy_vel_max_m_s=max(d.mpc_xy_vel_max_m_s, limits.cruise_speed_m_s),
            mpc_z_v_auto_up_m_s=max(d.mpc_z_v_auto_up_m_s, limits.climb_speed_m_s),
            mpc_z_v_auto_dn_m_s=max(d.mpc_z_v_auto_dn_m_s, limits.descent_speed_m_s),
            mpc_z_vel_max_up_m_s=max(d.mpc_z_vel_max_up_m_s, limits.climb_speed_m_s),
            mpc_z_vel_max_dn_m_s=max(d.mpc_z_vel_max_dn_m_s, limits.descent_speed_m_s),
            mpc_acc_hor_m_s2=limits.accel_m_s2,
            mpc_jerk_auto_m_s3=d.mpc_jerk_auto_m_s3 if jerk_m_s3 is None else jerk_m_s3,
            com_of_loss_t_s=limits.offboard_loss_timeout_s,
            com_obl_rc_act=OffboardLossAction.HOLD,
            gf_action=FenceAction.HOLD,
            gf_max_hor_dist_m=limits.fence_max_horizontal_m,
            gf_max_ver_dist_m=limits.fence_alt_max_m,
        )

    def acceptance_radius_m(self, param2_m: float) -> float:
        """Horizontal acceptance of a NAV_WAYPOINT: its param2 when > 0, else NAV_ACC_RAD."""
        return float(param2_m) if param2_m > 0 else self.nav_acc_rad_m

    @property
    def cruise_speed_m_s(self) -> float:
        """Mission speed before any DO_CHANGE_SPEED [m/s]."""
        return self.mpc_xy_cruise_m_s

    @property
    def accel_m_s2(self) -> float:
        """Horizontal acceleration limit [m/s²]."""
        return self.mpc_acc_hor_m_s2

    @property
    def jerk_m_s3(self) -> float:
        """Jerk limit [m/s³]."""
        return self.mpc_jerk_auto_m_s3

    def params(self) -> tuple[FirmwareParam, ...]:
        """Every parameter with its PX4 name, type, unit and documented range."""
        f, i = ParamType.REAL32, ParamType.INT32
        return (
            _p("NAV_ACC_RAD", self.nav_acc_rad_m, f, "m", "fallback acceptance", (0.05, 200)),
            _p("NAV_MC_ALT_RAD", self.nav_mc_alt_rad_m, f, "m", "vertical acceptance", (0.05, 200)),
            _p("MPC_XY_CRUISE", self.mpc_xy_cruise_m_s, f, "m/s", "top mission speed", (3, 20)),
            _p("MPC_XY_VEL_MAX", self.mpc_xy_vel_max_m_s, f, "m/s", "speed cap", (0, 20)),
            _p("MPC_Z_V_AUTO_UP", self.mpc_z_v_auto_up_m_s, f, "m/s", "mission climb", (0.5, 8)),
            _p("MPC_Z_V_AUTO_DN", self.mpc_z_v_auto_dn_m_s, f, "m/s", "mission descent", (0.5, 4)),
            _p("MPC_Z_VEL_MAX_UP", self.mpc_z_vel_max_up_m_s, f, "m/s", "climb cap", (0.5, 8)),
            _p("MPC_Z_VEL_MAX_DN", self.mpc_z_vel_max_dn_m_s, f, "m/s", "descent cap", (0.5, 4)),
            _p("MPC_ACC_HOR", self.mpc_acc_hor_m_s2, f, "m/s^2", "brake/corner accel", (2, 15)),
            _p("MPC_JERK_AUTO", self.mpc_jerk_auto_m_s3, f, "m/s^3", "jerk limit", (1, 80)),
            _p("COM_OF_LOSS_T", self.com_of_loss_t_s, f, "s", "offboard loss timeout", (0, 60)),
            _p("COM_OBL_RC_ACT", self.com_obl_rc_act.px4_code, i, "", "offboard loss: hold"),
            _p("GF_ACTION", self.gf_action.px4_code, i, "", "fence breach: hold", (0, 5)),
            _p("GF_MAX_HOR_DIST", self.gf_max_hor_dist_m, f, "m", "fence radius", (0, 10000)),
            _p("GF_MAX_VER_DIST", self.gf_max_ver_dist_m, f, "m", "fence ceiling", (0, 10000)),
        )

    def to_firmware(self) -> dict[str, float]:
        """PX4 parameter name → value (PX4 units)."""
        return {p.name: p.value for p in self.params()}


#: ArduPilot FENCE_TYPE bits: 1 max altitude, 2 circle around home, 4 inclusion/exclusion
#: polygons and circles, 8 min altitude.
FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON = 1, 2, 4


@dataclass(frozen=True)
class ArduPilotNavParams:
    """ArduPilot Copter parameters of AUTO missions, Guided timeout and geofence.

    Defaults are ArduCopter's; :meth:`from_limits` gives a validation's values. Note the
    firmware's units: centimetres in WPNAV_* except WPNAV_JERK (m/s³).
    """

    wpnav_radius_cm: float = 200.0
    """WPNAV_RADIUS [cm]: acceptance radius of every waypoint (Copter ignores param2)."""
    wpnav_speed_cm_s: float = 1000.0
    """WPNAV_SPEED [cm/s]: mission speed until a DO_CHANGE_SPEED."""
    wpnav_speed_up_cm_s: float = 250.0
    """WPNAV_SPEED_UP [cm/s]: mission climb speed."""
    wpnav_speed_dn_cm_s: float = 150.0
    """WPNAV_SPEED_DN [cm/s]: mission descent speed."""
    wpnav_accel_cm_s2: float = 250.0
    """WPNAV_ACCEL [cm/s²]: horizontal acceleration of the S-curves."""
    wpnav_accel_c_cm_s2: float = 0.0
    """WPNAV_ACCEL_C [cm/s²]: cornering acceleration (0: 2 × WPNAV_ACCEL)."""
    wpnav_jerk_m_s3: float = 1.0
    """WPNAV_JERK [m/s³]: jerk of the S-curves."""
    guid_timeout_s: float = 3.0
    """GUID_TIMEOUT [s]: Guided velocity/acceleration commands older than this stop the vehicle."""
    fence_enable: int = 0
    """FENCE_ENABLE: 1 enables the geofence."""
    fence_type: int = FENCE_TYPE_ALT_MAX | FENCE_TYPE_CIRCLE | FENCE_TYPE_POLYGON
    """FENCE_TYPE: bitmask of the enabled fences."""
    fence_action: FenceAction = FenceAction.RETURN
    """FENCE_ACTION: the breach action."""
    fence_alt_max_m: float = 100.0
    """FENCE_ALT_MAX [m]: ceiling above home."""

    def __post_init__(self) -> None:
        _check_fields(self)

    @classmethod
    def from_limits(cls, limits: NavLimits, jerk_m_s3: float | None = None) -> ArduPilotNavParams:
        """The values a validation with ``limits`` assumed (climb/descent never below
        ArduPilot's defaults; cornering acceleration = WPNAV_ACCEL; jerk: the default unless
        given; fence: max altitude + polygons, the circle left off (FENCE_RADIUS ≥ 30 m))."""
        d = cls()
        accel_cm_s2 = 100.0 * limits.accel_m_s2
        return cls(
            wpnav_radius_cm=100.0 * limits.acceptance_radius_m,
            wpnav_speed_cm_s=100.0 * limits.cruise_speed_m_s,
            wpnav_speed_up_cm_s=max(d.wpnav_speed_up_cm_s, 100.0 * limits.climb_speed_m_s),
            wpnav_speed_dn_cm_s=max(d.wpnav_speed_dn_cm_s, 100.0 * limits.descent_speed_m_s),
            wpnav_accel_cm_s2=accel_cm_s2,
            wpnav_accel_c_cm_s2=accel_cm_s2,
            wpnav_jerk_m_s3=d.wpnav_jerk_m_s3 if jerk_m_s3 is None else jerk_m_s3,
            guid_timeout_s=limits.offboard_loss_timeout_s,
            fence_enable=1,
            fence_type=FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON,
            fence_action=FenceAction.HOLD,
            fence_alt_max_m=limits.fence_alt_max_m,
        )

    def acceptance_radius_m(self, param2_m: float = 0.0) -> float:
        """Acceptance of every NAV_WAYPOINT: WPNAV_RADIUS (param2 is not stored for Copter)."""
        return self.wpnav_radius_cm / 100.0

    @property
    def cruise_speed_m_s(self) -> float:
        """Mission speed before any DO_CHANGE_SPEED [m/s]."""
        return self.wpnav_speed_cm_s / 100.0

    @property
    def accel_m_s2(self) -> float:
        """Horizontal acceleration of the S-curves [m/s²]."""
        return self.wpnav_accel_cm_s2 / 100.0

    @property
    def corner_accel_m_s2(self) -> float:
        """Cornering acceleration [m/s²] (WPNAV_ACCEL_C, or 2 × WPNAV_ACCEL when 0)."""
        c = self.wpnav_accel_c_cm_s2 or 2.0 * self.wpnav_accel_cm_s2
        return c / 100.0

    @property
    def jerk_m_s3(self) -> float:
        """Jerk of the S-curves [m/s³]."""
        return self.wpnav_jerk_m_s3

    def params(self) -> tuple[FirmwareParam, ...]:
        """Every parameter with its ArduPilot name, type, unit and documented range."""
        f, b = ParamType.REAL32, ParamType.INT8
        return (
            _p("WPNAV_RADIUS", self.wpnav_radius_cm, f, "cm", "acceptance radius", (5, 1000)),
            _p("WPNAV_SPEED", self.wpnav_speed_cm_s, f, "cm/s", "top mission speed", (20, 2000)),
            _p("WPNAV_SPEED_UP", self.wpnav_speed_up_cm_s, f, "cm/s", "climb", (10, 1000)),
            _p("WPNAV_SPEED_DN", self.wpnav_speed_dn_cm_s, f, "cm/s", "descent", (10, 500)),
            _p("WPNAV_ACCEL", self.wpnav_accel_cm_s2, f, "cm/s/s", "brake accel", (50, 500)),
            _p("WPNAV_ACCEL_C", self.wpnav_accel_c_cm_s2, f, "cm/s/s", "corner accel", (0, 500)),
            _p("WPNAV_JERK", self.wpnav_jerk_m_s3, f, "m/s/s/s", "S-curve jerk", (1, 20)),
            _p("GUID_TIMEOUT", self.guid_timeout_s, f, "s", "Guided loss timeout", (0.1, 5)),
            _p("FENCE_ENABLE", self.fence_enable, b, "", "geofence on", (0, 1)),
            _p("FENCE_TYPE", self.fence_type, b, "", "max alt + polygons", (0, 15)),
            _p("FENCE_ACTION", self.fence_action.ardupilot_code, b, "", "brake or land", (0, 5)),
            _p("FENCE_ALT_MAX", self.fence_alt_max_m, f, "m", "fence ceiling", (10, 1000)),
        )

    def to_firmware(self) -> dict[str, float]:
        """ArduPilot parameter name → value (ArduPilot units)."""
        return {p.name: p.value for p in self.params()}


NavParams = Px4NavParams | ArduPilotNavParams


def _p(
    name: str,
    value: float,
    ptype: ParamType,
    unit: str,
    description: str,
    documented_range: tuple[float, float] | None = None,
) -> FirmwareParam:
    return FirmwareParam(name, float(value), ptype, unit, description, documented_range)


def default_params(autopilot: str) -> NavParams:
    """The firmware's own defaults for ``autopilot`` ("px4" / "ardupilot")."""
    return _record(autopilot)()


def nav_params(autopilot: str, limits: NavLimits, jerk_m_s3: float | None = None) -> NavParams:
    """The values a validation with ``limits`` assumed, for ``autopilot``."""
    return _record(autopilot).from_limits(limits, jerk_m_s3)


def _record(autopilot: str) -> type[Px4NavParams] | type[ArduPilotNavParams]:
    records: Mapping[str, type[Px4NavParams] | type[ArduPilotNavParams]] = {
        "px4": Px4NavParams,
        "ardupilot": ArduPilotNavParams,
    }
    key = getattr(autopilot, "value", autopilot)
    if key not in records:
        raise ValueError(f"autopilot {autopilot!r} is not one of {', '.join(records)}")
    return records[key]


def param_types(autopilot: str) -> dict[str, ParamType]:
    """Name → MAVLink type of every parameter the files for ``autopilot`` may hold."""
    return {p.name: p.type for p in default_params(autopilot).params()}


def out_of_range(params: tuple[FirmwareParam, ...]) -> list[str]:
    """One line per value outside its firmware's documented range (kept, but worth a note)."""
    notes = []
    for p in params:
        if p.documented_range is not None:
            lo, hi = p.documented_range
            if not lo <= p.value <= hi:
                notes.append(
                    f"{p.name} = {p.value_text()} {p.unit} is outside the documented range "
                    f"{lo:g} to {hi:g} {p.unit}".replace("  ", " ").strip()
                )
    return notes
