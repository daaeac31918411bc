"""Deliver a validated plan: build missions, validate them in mission mode, export, upload.

Composes ``mavlink_bridge`` (missions, files, gate, upload) with ``sim`` (mission-mode replay);
neither of those imports the other.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge import autopilot_params as ap
from mavlink_bridge.errors import (
    BridgeError,
    ExportError,
    RecordFieldError,
    RecordHashMismatchError,
    ValidationFailedError,
)
from mavlink_bridge.export import (
    ALL_FORMATS,
    MANIFEST_FILE,
    ExportFormat,
    ExportResult,
    export_missions,
)
from mavlink_bridge.fence import FenceObstacles, GeoFence, plan_geofence
from mavlink_bridge.frames import GeoPoint, VehicleOrigin, load_origins, scenario_origins
from mavlink_bridge.gate import VALIDATION_FILE, require_mission_validated, require_validated
from mavlink_bridge.missions import (
    DEFAULT_MAX_DEVIATION_M,
    Autopilot,
    EndAction,
    Mission,
    build_plan_missions,
)
from mavlink_bridge.param_export import vehicle_params
from mavlink_bridge.records import (
    MISSION_VALIDATION_FILE,
    MissionOptionsDoc,
    ValidationDoc,
    ValidationHeader,
    parse_record,
    read_json,
    read_manifest,
)
from planner import PlanResult
from planner.plan import write_bytes_atomic
from planner.trajectory import SetpointStream
from sim.mission_params import MissionModel, NavParams, from_firmware
from sim.mission_replay import WaypointRoute, routes_sha256, validate_missions
from sim.validate import ValidationReport

log = logging.getLogger(__name__)
#: Clearance asked for beyond a mission's measured shortfall when suggesting a replan [m].
CLEARANCE_EXTRA_M = 0.25


class MissionValidationFailed(BridgeError):
    """The waypoint missions, flown in mission mode, fail a check.

    Attributes:
        report: the mission-mode validation report.
        max_deviation_m: the waypoint spacing bound that was used (None for ``--waypoint-every``).
        partial: what was still exported (the setpoint CSVs, stream-validated), if anything.
    """

    def __init__(
        self,
        report: ValidationReport,
        max_deviation_m: float | None,
        partial: ExportResult | None = None,
        plan_margin_m: float = 0.0,
    ) -> None:
        self.report = report
        self.max_deviation_m = max_deviation_m
        self.partial = partial
        self.plan_margin_m = plan_margin_m
        failed = ", ".join(report.failed_checks)
        where, hints = "", []
        worst = report.worst_pair
        if self.separation_only and worst is not None:
            where = (
                f": {worst.vehicle_a} and {worst.vehicle_b} come within "
                f"{report.min_separation_m:.3f} m (d = {report.required_separation_m:g} m) at "
                f"t = {worst.t_s:.2f} s"
            )
            hints.append(
                "the plan leaves too little clearance for mission-mode tracking: "
                f"replan with planner.margin_m ≥ {self.required_margin_m:.2f} m (as "
                "`dcaswarm run --mission-margin auto` does)"
            )
        model = getattr(report, "mission_model", None)
        firmware = model in (MissionModel.PX4, MissionModel.ARDUPILOT)
        if max_deviation_m is None:  # coarse fixed spacing is the likelier cause: say so first
            hints.insert(0, "try --max-deviation (e.g. 0.25) instead of --waypoint-every")
        elif firmware:  # a firmware slows down for each waypoint: more of them lag further
            hints.append(
                f"try a looser --max-deviation than {max_deviation_m:g} m (more waypoints "
                "make a firmware's mission mode lag further behind the plan's timing), or "
                "fly this plan offboard (`dcaswarm stream` / `fly`), which keeps its timing"
            )
        else:
            hints.append(f"try a tighter --max-deviation than {max_deviation_m:g} m")
        hint = "; " + ", or ".join(hints)
        by = f" with the {model.value} model" if model is not None else ""
        super().__init__(f"mission-mode validation{by} failed ({failed}){where}{hint}")

    @property
    def separation_only(self) -> bool:
        """Separation is the only failed check (more planned clearance can fix it)."""
        return (
            self.report.failed_checks == ["separation"]
            and self.report.worst_pair is not None
            and self.report.min_separation_m is not None
        )

    @property
    def required_margin_m(self) -> float:
        """``planner.margin_m`` that would cover the shortfall, plus CLEARANCE_EXTRA_M [m]."""
        short = self.report.required_separation_m - (self.report.min_separation_m or 0.0)
        return self.plan_margin_m + max(0.0, short) + CLEARANCE_EXTRA_M


@dataclass(frozen=True)
class MissionOptions:
    """How validated setpoint streams become waypoint missions."""

    autopilot: Autopilot = Autopilot.PX4
    """Target firmware (ArduPilot's seq 0 is home; PX4 has none)."""
    end: EndAction = EndAction.HOLD
    """Final item: hold at the goal, or land there."""
    waypoint_every_s: float | None = None
    """Place a waypoint every this many seconds of the stream (else use ``max_deviation_m``)."""
    max_deviation_m: float | None = None
    """Fewest waypoints whose legs stay within this distance of the plan (default 0.25 m)."""
    origins: Mapping[str, Any] | None = None
    """Per-vehicle local NED origins (delivery config, see ``mavlink_bridge.frames``)."""
    fence_obstacles: FenceObstacles = FenceObstacles.AUTO
    """Which obstacles the geofence (``.plan`` and upload) excludes (``mavlink_bridge.fence``)."""

    @classmethod
    def from_record(
        cls, record: MissionOptionsDoc, autopilot: Autopilot | None = None
    ) -> MissionOptions:
        """The options a manifest's ``mission_options`` record holds (``autopilot`` overrides
        the recorded firmware when given), so the exported missions are rebuilt exactly."""
        return cls(
            autopilot=autopilot or record.autopilot,
            end=record.end,
            waypoint_every_s=record.waypoint_every_s,
            max_deviation_m=record.max_deviation_m,
            origins=record.origins,
            fence_obstacles=record.fence_obstacles,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON form recorded in the manifest, so upload rebuilds exactly the same missions."""
        return {
            "autopilot": self.autopilot.value,
            "end": self.end.value,
            "waypoint_every_s": self.waypoint_every_s,
            "max_deviation_m": self.max_deviation_m,
            "origins": None if self.origins is None else dict(self.origins),
            "fence_obstacles": self.fence_obstacles.value,
        }


def mission_model(autopilot: Autopilot) -> MissionModel:
    """The mission-mode model that validates missions for ``autopilot``."""
    return MissionModel(autopilot.value)


def mission_nav_params(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    missions: Mapping[str, Mission],
    options: MissionOptions,
) -> dict[str, NavParams]:
    """Per vehicle, the firmware parameters the mission-mode model flies with: exactly the
    values the exported parameter files carry (:func:`mavlink_bridge.param_export.
    vehicle_params`), and the firmware's defaults for what the files do not set."""
    origins = _origins(plan, options)
    fw = options.autopilot.value
    records = vehicle_params(plan.scenario, streams, missions, origins, fw)
    return {vid: model_params(vp.params) for vid, vp in records.items()}


def model_params(record: ap.NavParams) -> NavParams:
    """The mission model's view of one vehicle's parameter record (SI units; parameters the
    record does not hold keep the firmware's default)."""
    model = MissionModel.PX4 if isinstance(record, ap.Px4NavParams) else MissionModel.ARDUPILOT
    params = from_firmware(model, record.to_firmware())
    assert params is not None
    return params


def route_from_mission(mission: Mission) -> WaypointRoute:
    """The mission's waypoints, commanded speeds, acceptance radii and holds for the replay,
    read from the items exactly as written (param1 hold, param2 radius: whichever the firmware
    model uses).

    The speed of each leg is the last DO_CHANGE_SPEED before it, exactly as the autopilot
    would fly it (not the plan's ideal leg speed).
    """
    speeds, radii, holds = [0.0], [0.5], [0.0]
    speed = float(mission.leg_speeds_m_s[0]) if len(mission.leg_speeds_m_s) else 0.0
    start = 1 if mission.autopilot is Autopilot.ARDUPILOT else 0
    for item in mission.items[start + 1 :]:
        if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speed = float(item.param2)
        elif item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            speeds.append(speed)
            radii.append(float(item.param2))
            holds.append(float(item.param1))
    if len(speeds) != len(mission.waypoint_enu_m):
        raise BridgeError(f"{mission.vehicle_id}: mission items do not match its waypoints")
    radii[0] = radii[1] if len(radii) > 1 else radii[0]
    return WaypointRoute(
        vehicle_id=mission.vehicle_id,
        positions_m=np.asarray(mission.waypoint_enu_m, dtype=float),
        speeds_m_s=np.asarray(speeds),
        acceptance_radius_m=np.asarray(radii),
        hold_s=np.asarray(holds),
        final_hold=mission.end is EndAction.HOLD,
    )


def _origins(plan: PlanResult, options: MissionOptions) -> dict[str, VehicleOrigin]:
    sc = plan.scenario
    if sc.home is None:
        from mavlink_bridge.errors import MissingHomeError

        raise MissingHomeError(sc.name)
    home = GeoPoint.from_home(sc.home)
    return load_origins(options.origins, sc.ids, home, defaults=scenario_origins(sc))


def build_missions(
    plan: PlanResult, streams: Iterable[SetpointStream], options: MissionOptions
) -> dict[str, Mission]:
    """One mission per vehicle from its validated stream."""
    sc = plan.scenario
    if sc.home is None:
        from mavlink_bridge.errors import MissingHomeError

        raise MissingHomeError(sc.name)
    return build_plan_missions(
        plan,
        list(streams),
        GeoPoint.from_home(sc.home),
        _origins(plan, options),
        options.autopilot,
        options.end,
        options.waypoint_every_s,
        options.max_deviation_m,
    )


def validated_streams(plan: PlanResult, out_dir: Path) -> tuple[SetpointStream, ...]:
    """The plan's streams at the rate of ``OUT/validation.json``, after the gate passed them.

    Raises:
        ValidationGateError (a subclass): see :func:`mavlink_bridge.gate.require_validated`.
    """
    from dcaswarm.pipeline import plan_streams

    path = out_dir / VALIDATION_FILE
    raw, _ = read_json(path)
    header = parse_record(raw, ValidationHeader, str(path))
    if not header.passed:
        raise ValidationFailedError(str(path), header.status or "", header.reason or "")
    rate = parse_record(raw, ValidationDoc, str(path)).rate_hz
    streams = plan_streams(plan, rate)
    require_validated(out_dir, streams, plan=plan)
    return streams


def _mission_validation_bytes(doc: dict[str, Any], out_dir: Path) -> bytes:
    """The ``mission_validation.json`` bytes; refused (nothing written) if not all finite."""
    try:
        return (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode("utf-8")
    except ValueError:
        raise ExportError(
            str(out_dir / MISSION_VALIDATION_FILE), "not written: a value is not a finite number"
        ) from None


def export_plan(
    out_dir: Path,
    formats: Iterable[ExportFormat | str] = ALL_FORMATS,
    options: MissionOptions | None = None,
) -> tuple[ExportResult, ValidationReport]:
    """Gate → missions → mission-mode validation → files, for the plan in ``out_dir``.

    Every file (missions, setpoints, ``mission_validation.json``, the manifest) is written in
    one all-or-nothing step, after every value was found finite.

    Raises:
        ValidationGateError: ``validation.json`` did not pass for exactly these streams.
        ValidationEngineError: the physics engine failed in mission mode (nothing written).
        MissionValidationFailed: the missions fail in mission mode: no mission file is written
            (the setpoint CSVs still are, if asked for: they rest on the stream validation).
    """
    options = options or MissionOptions()
    plan = PlanResult.load(out_dir)
    streams = validated_streams(plan, out_dir)
    missions = build_missions(plan, streams, options)
    routes = [route_from_mission(missions[s.vehicle_id]) for s in streams]
    from dcaswarm.pipeline import engine_errors, engine_failure

    model = mission_model(options.autopilot)
    nav = mission_nav_params(plan, streams, missions, options)
    try:
        report = validate_missions(
            plan, streams, routes, model=model, params=[nav[s.vehicle_id] for s in streams]
        )
    except engine_errors() as err:  # nothing written: the previous export stays as it was
        raise engine_failure(out_dir / MISSION_VALIDATION_FILE, err) from err
    doc = report.to_dict()
    raw = _mission_validation_bytes(doc, out_dir)
    formats = frozenset(ExportFormat(f) for f in formats)
    if not report.passed:
        # The setpoint CSVs stand on the stream validation alone; mission files need this one.
        formats = formats & {ExportFormat.CSV}
    extra = {
        "mission_validation": {
            "file": MISSION_VALIDATION_FILE,
            "sha256": hashlib.sha256(raw).hexdigest(),
            "routes_sha256": doc["routes_sha256"],
            "passed": doc["passed"],
            "min_separation_m": doc["min_separation_m"],
            "mission_model": doc["mission_model"],
        },
        "mission_options": options.to_dict(),
    }
    if formats:
        result = export_missions(
            out_dir,
            plan,
            streams,
            formats=formats,
            autopilot=options.autopilot,
            origins=options.origins,
            end=options.end,
            waypoint_every_s=options.waypoint_every_s,
            max_deviation_m=options.max_deviation_m,
            missions=missions,
            extra_files={MISSION_VALIDATION_FILE: raw},
            manifest_extra=extra,
            fence_obstacles=options.fence_obstacles,
        )
    else:
        result = None
        write_bytes_atomic(out_dir / MISSION_VALIDATION_FILE, raw)
    if not report.passed:
        bound = options.max_deviation_m
        if bound is None and options.waypoint_every_s is None:
            bound = DEFAULT_MAX_DEVIATION_M
        raise MissionValidationFailed(report, bound, result, plan.scenario.planner.margin_m)
    assert result is not None
    return result, report


def export_first_passing(
    out_dir: Path, formats: Iterable[ExportFormat | str], candidates: Sequence[MissionOptions]
) -> tuple[ExportResult, ValidationReport]:
    """:func:`export_plan` with each of ``candidates`` in turn until one passes mission-mode
    validation; what is on disk is that export.

    Raises:
        MissionValidationFailed: every candidate failed; the one that came closest (separation
            the only failed check first, then the largest mission-mode separation) was
            exported last, so its record is the one written.
    """
    formats = list(formats)
    failures: list[tuple[MissionValidationFailed, MissionOptions]] = []
    for options in candidates:
        try:
            return export_plan(out_dir, formats, options)
        except MissionValidationFailed as err:
            failures.append((err, options))
    if not failures:
        raise ValueError("no candidate mission options")

    def closeness(failure: tuple[MissionValidationFailed, MissionOptions]) -> tuple[bool, float]:
        report = failure[0].report
        return failure[0].separation_only, report.min_separation_m or -math.inf

    best, options = max(failures, key=closeness)
    if options is not failures[-1][1]:
        try:
            return export_plan(out_dir, formats, options)  # its record, not the last one's
        except MissionValidationFailed as err:
            best = err
    raise best


def missions_for_upload(out_dir: Path, autopilot: Autopilot | None) -> dict[str, Mission]:
    """Rebuild the exported missions and check them against the mission-mode validation.

    ``manifest.json`` is schema-checked; ``mission_validation.json`` must exist, hash to what
    the manifest records, pass :func:`mavlink_bridge.gate.verdict` for the current plan and
    streams, and record the hash of exactly the routes rebuilt here.

    Raises:
        PlanFileError / ValidationGateError / BridgeError: something does not match.
    """
    manifest, _ = read_manifest(out_dir)
    manifest_path = str(out_dir / MANIFEST_FILE)
    if manifest.mission_options is None or manifest.mission_validation is None:
        raise RecordFieldError(
            manifest_path,
            "mission_validation",
            "no mission files were exported; run `dcaswarm export` again",
        )
    mopts, recorded = manifest.mission_options, manifest.mission_validation
    plan = PlanResult.load(out_dir)
    streams = validated_streams(plan, out_dir)
    options = MissionOptions.from_record(mopts, autopilot)
    missions = build_missions(plan, streams, options)
    routes = [route_from_mission(missions[s.vehicle_id]) for s in streams]
    rebuilt = routes_sha256(routes)
    if recorded.routes_sha256 != rebuilt:
        raise RecordHashMismatchError(
            manifest_path,
            "mission_validation.routes_sha256",
            rebuilt,
            recorded.routes_sha256,
            "the missions rebuilt from mission_options",
        )
    require_mission_validated(
        out_dir, plan, streams, rebuilt, recorded.sha256, mission_model(options.autopilot).value
    )
    return missions


def fence_for_upload(out_dir: Path, fence_obstacles: FenceObstacles | None) -> GeoFence:
    """The geofence ``dcaswarm upload`` writes: derived from OUT's plan after the same gate as
    the missions (``validation.json`` passed for exactly this plan's streams), with the
    obstacles chosen by ``fence_obstacles`` (None: as exported, from the manifest).

    Raises:
        PlanFileError / ValidationGateError / BridgeError: see :func:`missions_for_upload`.
    """
    manifest, _ = read_manifest(out_dir)
    recorded = manifest.mission_options
    if fence_obstacles is None:
        fence_obstacles = FenceObstacles.AUTO if recorded is None else recorded.fence_obstacles
    plan = PlanResult.load(out_dir)
    validated_streams(plan, out_dir)  # the gate: the fence derives from the validated plan
    return plan_geofence(plan, fence_obstacles)
