"""The send/export gate: nothing leaves for a vehicle unless a passed validation covers it.

A validation record (``OUT/validation.json``, or ``OUT/mission_validation.json`` for missions;
format ``dcaswarm-validation/1``) is never trusted for its ``passed`` flag alone. The gate

1. reads it through :func:`planner.documents.read_document` and its schema
   (:mod:`mavlink_bridge.records`): one clear error per bad field;
2. refuses a record that says ``passed: false`` (or ``status`` other than ``passed``);
3. reads ``OUT/plan.json`` and refuses a plan that is not ``flyable``;
4. compares the record's ``plan_sha256`` / ``scenario_sha256`` with the hashes of that plan
   (:mod:`planner.digest`: the whole normalised scenario, method, status, every trajectory);
5. re-derives the verdict (:func:`verdict`): every required check present once and passed, its
   limit the one the bound scenario implies, its value on the right side of that limit,
   ``min_separation_m ≥ required_separation_m = d``, the recorded limits equal to the
   scenario's, the Monte Carlo summary consistent, the plan's status as validated, and the
   recorded ``stream_sha256`` equal to that of the plan's own streams at ``rate_hz``; for a
   scenario with obstacles also ``obstacle_clearance`` (margin ≥ 0 over the scenario's own
   clearances) and ``obstacle_crosscheck`` (records of scenarios without obstacles need
   neither, so older ones still pass);
6. checks the streams about to leave hash to that ``stream_sha256``;
7. for missions, also that the record's ``routes_sha256`` is that of the missions about to
   leave and its ``mission_model`` the one of their firmware (``px4`` / ``ardupilot``): a
   record of another firmware's model (or of the firmware-neutral ``generic`` one, or none,
   as in records written before the firmware models) is refused.

It binds content, it does not authenticate it: someone who rewrites a record *and* recomputes
every hash consistently is not stopped by a hash (that needs a key).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.errors import (
    PlanMismatchError,
    PlanNotFlyableError,
    Problem,
    RecordFieldError,
    RecordHashMismatchError,
    StreamMismatchError,
    ValidationFailedError,
    VerdictError,
)
from mavlink_bridge.records import (
    MISSION_VALIDATION_FILE,
    VALIDATION_FILE,
    VALIDATION_FORMAT,
    ValidationDoc,
    ValidationHeader,
    parse_record,
    read_json,
)
from planner.check_limits import CheckLimits
from planner.digest import plan_sha256, scenario_sha256
from planner.plan import SEPARATION_TOL_M, PlanResult
from planner.trajectory import SetpointStream, SwarmTrajectory, stream_sha256

__all__ = [
    "VALIDATION_FILE",
    "VALIDATION_FORMAT",
    "MISSION_VALIDATION_FILE",
    "ValidationRecord",
    "verdict",
    "require_validated",
    "require_mission_validated",
]

#: Relative tolerance on the force and speed ratios (the planner's 1e-6 contract).
RATIO_RTOL = 1e-6
#: Checks every stream or mission validation must contain (plus ``monte_carlo`` if it was one).
REQUIRED_CHECKS = (
    "separation",
    "max_force",
    "max_speed",
    "geofence",
    "goal_error",
    "tracking_error",
    "pybullet_crosscheck",
)
#: Checks a validation must also contain when the plan's scenario has obstacles.
OBSTACLE_CHECKS = ("obstacle_clearance", "obstacle_crosscheck")
#: Modes whose tracking error is information only.
INFORMATIONAL_TRACKING = ("forces", "mission")
STREAM_MODES = ("track", "forces")


@dataclass(frozen=True)
class ValidationRecord:
    """The passed validation an export, upload or stream came from."""

    path: Path
    """The record file (``validation.json`` or ``mission_validation.json``)."""
    stream_sha256: str
    """Hash of the validated streams (equal to the streams given)."""
    file_sha256: str
    """SHA-256 of the record's bytes."""
    required_separation_m: float
    """d the validation checked against [m] (equal to the bound scenario's)."""
    plan_sha256: str
    """Hash of the validated plan (equal to ``plan.json``'s)."""
    scenario_sha256: str
    """Hash of its normalised scenario."""
    min_separation_m: float | None
    """Closest approach in the validation [m] (None with one vehicle)."""
    rate_hz: float
    """Setpoint rate of the validated streams [Hz]."""
    mode: str
    """Replay mode (``track``, ``forces``, ``mission``)."""


def _same(a: object, b: object) -> bool:
    """Equal numbers (to 1e-12 relative) / lists / dicts."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    return a == b


def _check_limits(doc: ValidationDoc, want: CheckLimits) -> list[Problem]:
    """Per check: expected limit and the largest (upper) or smallest (lower) passing value."""
    rules = {  # name: (limit, upper bound?, tolerance)
        "separation": (want.separation_m, False, SEPARATION_TOL_M),
        "max_force": (want.max_force_ratio, True, RATIO_RTOL),
        "max_speed": (want.max_speed_ratio, True, RATIO_RTOL),
        "geofence": (float(want.geofence_violations), True, 0.0),
        "goal_error": (want.goal_error_m, True, 0.0),
        "tracking_error": (want.tracking_error_m, True, 0.0),
        "pybullet_crosscheck": (0.0, True, 0.0),
        "obstacle_clearance": (0.0, False, SEPARATION_TOL_M),
        "obstacle_crosscheck": (0.0, True, 0.0),
        "monte_carlo": (0.0, True, 0.0),
    }
    problems: list[Problem] = []
    n = len(want.mass_kg)
    for i, c in enumerate(doc.checks):
        where = f"checks[{i}]"
        if c.name not in rules:
            problems.append(Problem(f"{where}.name", f"unknown check {c.name!r}", found=c.name))
            continue
        limit, upper, tol = rules[c.name]
        if not c.passed:
            problems.append(Problem(f"{where}.passed", f"check {c.name} failed", True, False))
        if c.limit is None or not _same(c.limit, limit):
            problems.append(
                Problem(
                    f"{where}.limit",
                    f"{c.name} limit {c.limit} is not the {limit:g} the plan's scenario implies",
                    limit,
                    c.limit,
                )
            )
        if c.value is None:
            if not (c.name == "separation" and n < 2):
                problems.append(Problem(f"{where}.value", f"{c.name} has no value", found=None))
            continue
        informational = c.name == "tracking_error" and doc.mode in INFORMATIONAL_TRACKING
        if c.informational and not informational:
            problems.append(
                Problem(
                    f"{where}.informational",
                    f"{c.name} is a pass condition in {doc.mode} mode",
                    False,
                    True,
                )
            )
        if informational:
            continue
        bad = c.value > limit + tol if upper else c.value < limit - tol
        if bad:
            side = "above" if upper else "below"
            problems.append(
                Problem(
                    f"{where}.value",
                    f"{c.name} value {c.value:g} is {side} its limit {limit:g}",
                    limit,
                    c.value,
                )
            )
    return problems


def _check_set(doc: ValidationDoc, obstacles: bool) -> list[Problem]:
    names = [c.name for c in doc.checks]
    required = list(REQUIRED_CHECKS) + (["monte_carlo"] if doc.monte_carlo is not None else [])
    required += list(OBSTACLE_CHECKS) if obstacles else []
    problems = [
        Problem("checks", f"check {name} missing", name, None)
        for name in required
        if name not in names
    ]
    problems += [
        Problem("checks", f"check {name} appears {names.count(name)} times", 1, names.count(name))
        for name in sorted(set(names))
        if names.count(name) > 1
    ]
    if doc.monte_carlo is None and "monte_carlo" in names:
        problems.append(Problem("monte_carlo", "a monte_carlo check without its summary"))
    return problems


def _check_obstacles(doc: ValidationDoc, plan: PlanResult) -> list[Problem]:
    """``obstacle_clearance`` measured the scenario's obstacles with their own clearances, and
    the document's ``obstacle_clearance`` summary agrees with it."""
    obstacles = plan.scenario.convex_obstacles()
    found = [c for c in doc.checks if c.name == "obstacle_clearance"]
    if not obstacles or not found:
        return []  # a missing check is _check_set's problem
    problems = []
    want = {o.id: float(o.clearance_m) for o in obstacles}
    got = (found[0].model_extra or {}).get("clearances_m")
    if not (isinstance(got, dict) and _same(got, want)):
        problems.append(
            Problem(
                "checks.obstacle_clearance.clearances_m",
                f"{got} are not the scenario's obstacle clearances {want}",
                want,
                got,
            )
        )
    summary = (doc.model_extra or {}).get("obstacle_clearance")
    margin = summary.get("min_margin_m") if isinstance(summary, dict) else None
    if margin is None or not _same(margin, found[0].value):
        problems.append(
            Problem(
                "obstacle_clearance.min_margin_m",
                f"{margin} differs from the obstacle_clearance check's value {found[0].value}",
                found[0].value,
                margin,
            )
        )
    return problems


def _check_monte_carlo(doc: ValidationDoc, d: float) -> list[Problem]:
    mc = doc.monte_carlo
    if mc is None:
        return []
    problems = []
    if len(mc.per_run) != mc.runs or mc.passed_runs != mc.runs:
        problems.append(
            Problem(
                "monte_carlo.passed_runs",
                f"{mc.passed_runs} of {mc.runs} runs passed ({len(mc.per_run)} listed)",
                mc.runs,
                mc.passed_runs,
            )
        )
    for i, r in enumerate(mc.per_run):
        sep_bad = r.min_separation_m is not None and r.min_separation_m < d - SEPARATION_TOL_M
        if not r.passed or r.failed_checks or sep_bad:
            problems.append(
                Problem(
                    f"monte_carlo.per_run[{i}]",
                    f"run {r.run} did not pass ({', '.join(r.failed_checks) or 'separation'})",
                )
            )
    return problems


def _check_summary(doc: ValidationDoc, plan: PlanResult, d: float) -> list[Problem]:
    """Top-level fields: d, separation, ratios, vehicles, status, the plan's own streams."""
    sc = plan.scenario
    problems = []
    if not _same(doc.required_separation_m, d):
        problems.append(
            Problem(
                "required_separation_m",
                f"{doc.required_separation_m:g} m is not the scenario's d = {d:g} m",
                d,
                doc.required_separation_m,
            )
        )
    sep = doc.min_separation_m
    if sep is None and sc.n_vehicles >= 2:
        problems.append(Problem("min_separation_m", "missing for a swarm", found=None))
    elif sep is not None and sep < d - SEPARATION_TOL_M:
        problems.append(Problem("min_separation_m", f"{sep:g} m is below d = {d:g} m", d, sep))
    sep_check = [c.value for c in doc.checks if c.name == "separation"]
    if sep_check and sep_check[0] != sep:
        problems.append(
            Problem(
                "min_separation_m",
                f"{sep} differs from the separation check's value {sep_check[0]}",
                sep_check[0],
                sep,
            )
        )
    for name in ("max_force_ratio", "max_speed_ratio"):
        value = getattr(doc, name)
        if value is None or value > 1.0 + RATIO_RTOL:
            problems.append(Problem(name, f"{value} exceeds the limit 1", 1.0, value))
    if doc.geofence_violations:
        problems.append(
            Problem(
                "geofence_violations", "samples outside the geofence", 0, doc.geofence_violations
            )
        )
    ids = [v.id for v in doc.per_vehicle]
    if ids != sc.ids:
        problems.append(
            Problem("per_vehicle", f"vehicles {ids} are not the plan's {sc.ids}", sc.ids, ids)
        )
    if doc.status not in (None, "passed"):
        problems.append(Problem("status", f"{doc.status!r} with passed true", "passed", doc.status))
    if doc.plan_status != plan.status.value:
        problems.append(
            Problem(
                "plan_status",
                f"validated a {doc.plan_status} plan, plan.json is {plan.status.value}",
                plan.status.value,
                doc.plan_status,
            )
        )
    own = stream_sha256(SwarmTrajectory.from_plan(plan).sample(doc.rate_hz))
    if doc.stream_sha256 != own:
        problems.append(
            Problem(
                "stream_sha256",
                f"not the hash of the plan's own streams at {doc.rate_hz:g} Hz",
                own,
                doc.stream_sha256,
            )
        )
    return problems


def verdict(
    doc: ValidationDoc, plan: PlanResult, modes: Sequence[str] = STREAM_MODES
) -> list[Problem]:
    """Every reason ``doc`` does not show that ``plan`` passed; empty when it does.

    The pass is re-derived from the record's checks, limits and hashes against ``plan`` (see
    the module docstring); the ``passed`` flag itself counts only as one more condition.
    """
    sc = plan.scenario
    want = CheckLimits.of(sc)
    d = float(sc.separation_m)
    problems = []
    if not doc.passed:
        problems.append(Problem("passed", "the record says it did not pass", True, False))
    if doc.mode not in modes:
        problems.append(
            Problem(
                "mode",
                f"a {doc.mode} validation where {'/'.join(modes)} is needed",
                list(modes),
                doc.mode,
            )
        )
    for field, expected in (
        ("plan_sha256", plan_sha256(plan)),
        ("scenario_sha256", scenario_sha256(sc)),
    ):
        if getattr(doc, field) != expected:
            problems.append(
                Problem(field, "validated for another plan", expected, getattr(doc, field))
            )
    wanted = want.to_dict()
    limits = doc.limits.model_dump(include=set(wanted))
    for key, expected in wanted.items():
        if not _same(limits.get(key), expected):
            problems.append(
                Problem(
                    f"limits.{key}",
                    f"{limits.get(key)} is not the scenario's {expected}",
                    expected,
                    limits.get(key),
                )
            )
    problems += _check_set(doc, bool(sc.obstacles))
    problems += _check_obstacles(doc, plan)
    problems += _check_limits(doc, want)
    problems += _check_summary(doc, plan, d)
    problems += _check_monte_carlo(doc, d)
    return problems


def _bound_plan(out_dir: Path, plan: PlanResult | None) -> PlanResult:
    """The plan the record must cover: ``plan`` or ``OUT/plan.json``; refused if not flyable."""
    plan = PlanResult.load(out_dir / "plan.json") if plan is None else plan
    if not plan.flyable:
        raise PlanNotFlyableError(str(out_dir / "plan.json"), plan.status.value)
    return plan


def _read_passed(path: Path, missing: str = "", file_sha256: str = "") -> tuple[dict, str]:
    """The record's document and file hash, if it is readable and claims a pass (and, given
    ``file_sha256``, its bytes hash to it: the manifest's record of it)."""
    raw, file_sha = read_json(path, missing)
    if file_sha256 and file_sha != file_sha256:
        raise RecordHashMismatchError(
            str(path.parent / "manifest.json"),
            "mission_validation.sha256",
            file_sha,
            file_sha256,
            f"{path.name} now",
        )
    header = parse_record(raw, ValidationHeader, str(path))
    if not header.passed:
        raise ValidationFailedError(str(path), header.status or "", header.reason or "")
    return raw, file_sha


def _require(
    path: Path, raw: dict, file_sha: str, plan: PlanResult, plan_path: Path, modes: Sequence[str]
) -> tuple[ValidationRecord, ValidationDoc]:
    """Schema-check one record and re-derive its verdict for ``plan``."""
    doc = parse_record(raw, ValidationDoc, str(path))
    for field, expected in (
        ("plan_sha256", plan_sha256(plan)),
        ("scenario_sha256", scenario_sha256(plan.scenario)),
    ):
        if getattr(doc, field) != expected:
            raise PlanMismatchError(str(path), field, expected, getattr(doc, field), str(plan_path))
    problems = verdict(doc, plan, modes)
    if problems:
        raise VerdictError(str(path), problems)
    record = ValidationRecord(
        path,
        doc.stream_sha256,
        file_sha,
        float(doc.required_separation_m),
        doc.plan_sha256,
        doc.scenario_sha256,
        doc.min_separation_m,
        float(doc.rate_hz),
        doc.mode,
    )
    return record, doc


def _same_streams(record: ValidationRecord, streams: Sequence[SetpointStream]) -> None:
    expected = stream_sha256(tuple(streams))
    if record.stream_sha256 != expected:
        raise StreamMismatchError(str(record.path), expected, record.stream_sha256)


def require_validated(
    out_dir: str | Path,
    streams: tuple[SetpointStream, ...] | list[SetpointStream],
    plan: PlanResult | None = None,
) -> ValidationRecord:
    """Check that ``OUT/validation.json`` is a pass, for the plan in ``OUT/plan.json`` (or
    ``plan``), of exactly ``streams``.

    Raises:
        ValidationMissingError: no file.
        ValidationUnreadableError / RecordFieldError: unreadable, or a field of wrong type.
        ValidationFailedError: the record says it did not pass.
        PlanFileError: ``plan.json`` missing or unreadable (``plan`` not given).
        PlanNotFlyableError: the plan is not flyable.
        PlanMismatchError: the record is for another plan or scenario.
        VerdictError: its checks, limits or hashes do not support a pass.
        StreamMismatchError: ``streams`` are not the validated streams.
    """
    out = Path(out_dir)
    path = out / VALIDATION_FILE
    raw, file_sha = _read_passed(path)
    bound = _bound_plan(out, plan)
    record, _ = _require(path, raw, file_sha, bound, out / "plan.json", STREAM_MODES)
    _same_streams(record, streams)
    return record


def require_mission_validated(
    out_dir: str | Path,
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    routes_sha256: str,
    file_sha256: str,
    mission_model: str | None = None,
) -> ValidationRecord:
    """Check ``OUT/mission_validation.json`` is a pass of exactly these missions.

    Args:
        routes_sha256: hash of the routes rebuilt from the manifest's mission options.
        file_sha256: the SHA-256 the manifest records for the file.
        mission_model: the model the missions' firmware needs (``px4``, ``ardupilot``): the
            record's ``mission_model`` must be it (None: not checked).

    Raises:
        RecordMissingError: no file; RecordHashMismatchError: the file or its routes differ
        from what the manifest / the rebuilt missions say; RecordFieldError: validated with
        another firmware's model (or none recorded); and as :func:`require_validated`.
    """
    out = Path(out_dir)
    path = out / MISSION_VALIDATION_FILE
    raw, file_sha = _read_passed(path, "run `dcaswarm export` again", file_sha256)
    bound = _bound_plan(out, plan)
    record, doc = _require(path, raw, file_sha, bound, out / "plan.json", ("mission",))
    found_routes = doc.routes_sha256
    if found_routes != routes_sha256:
        raise RecordHashMismatchError(
            str(path),
            "routes_sha256",
            routes_sha256,
            str(found_routes),
            "the missions rebuilt from the manifest",
        )
    found_model = raw.get("mission_model")
    if mission_model is not None and found_model != mission_model:
        raise RecordFieldError(
            str(path),
            "mission_model",
            f"validated with the {found_model or 'generic'} mission model, not {mission_model}'s:"
            f" run `dcaswarm export --autopilot {mission_model}` again",
        )
    _same_streams(record, streams)
    return record
