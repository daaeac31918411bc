"""Schemas of the records the gate reads: ``validation.json``, ``mission_validation.json``
(both ``dcaswarm-validation/1``) and ``manifest.json`` (``dcaswarm-missions/1``).

Every record is read with :func:`planner.documents.read_document` (duplicate keys, nesting and
digit limits refused) and then checked against a pydantic model here, so a wrong field is one
:class:`~mavlink_bridge.errors.RecordFieldError` naming the file and the field, never a
traceback. Fields are only ever added to these formats: unknown fields are kept, not refused.
Numbers are strict (no strings, no booleans, no NaN/inf); enums take their string values.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError

from mavlink_bridge.errors import (
    RecordFieldError,
    RecordMissingError,
    ValidationMissingError,
    ValidationUnreadableError,
)
from mavlink_bridge.fence import FenceObstacles
from mavlink_bridge.missions import Autopilot, EndAction
from planner.documents import DocumentFormat, read_document
from planner.errors import DocumentError

VALIDATION_FORMAT = "dcaswarm-validation/1"
MANIFEST_FORMAT = "dcaswarm-missions/1"
VALIDATION_FILE = "validation.json"
MISSION_VALIDATION_FILE = "mission_validation.json"
MANIFEST_FILE = "manifest.json"

Finite = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Positive = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0)]
NonNegative = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0)]
Count = Annotated[int, Strict(), Field(ge=0)]
Sha256 = Annotated[str, Strict(), Field(pattern=r"^[0-9a-f]{64}$")]
Text = Annotated[str, Strict()]
Flag = Annotated[bool, Strict()]


class _Record(BaseModel):
    """Common configuration: unknown fields kept (formats only grow), models frozen."""

    model_config = ConfigDict(extra="allow", frozen=True)


class ValidationHeader(_Record):
    """The part of a validation record read before anything else."""

    format: Literal["dcaswarm-validation/1"]
    """The record format."""
    passed: Flag
    """The writer's verdict (never trusted alone: see ``gate.verdict``)."""
    status: Text | None = None
    """``passed`` / ``failed`` / ``engine_error`` (absent in records before it existed)."""
    reason: Text | None = None
    """Why it did not pass, for ``engine_error``."""


class CheckDoc(_Record):
    """One check of a validation."""

    name: Text
    """Check name (``separation``, ``max_force``…)."""
    passed: Flag
    """The check's own verdict."""
    value: Finite | None
    """Measured value (None where none exists: separation with one vehicle)."""
    limit: Finite | None
    """The limit it was compared with."""
    informational: Flag = False
    """Reported but not a pass condition (tracking error in forces and mission mode)."""


class BoundsDoc(_Record):
    """A geofence box."""

    min: list[Finite]
    """Lower corner [m]."""
    max: list[Finite]
    """Upper corner [m]."""


class LimitsDoc(_Record):
    """The limits a validation's checks used (``sim.validate.scenario_limits``)."""

    separation_m: Positive
    """Required separation d [m]."""
    goal_error_m: Positive
    """Final goal distance allowed [m]."""
    tracking_error_m: Positive
    """Tracking error allowed [m]."""
    max_force_ratio: Positive
    """Force / limit allowed."""
    max_speed_ratio: Positive
    """Speed / limit allowed."""
    geofence_violations: Count
    """Samples outside the box allowed."""
    mass_kg: list[Positive]
    """Per-vehicle mass [kg]."""
    max_speed_m_s: list[Positive]
    """Per-vehicle speed limit [m/s]."""
    max_force_n: list[Positive]
    """Per-vehicle force limit [N]."""
    bounds_m: BoundsDoc
    """The geofence box [m]."""


class PerVehicleDoc(_Record):
    """A vehicle's row of a validation."""

    id: Text
    """Vehicle id."""


class MonteCarloRunDoc(_Record):
    """One disturbed replay of a Monte Carlo validation."""

    run: Count
    """Run index."""
    passed: Flag
    """Its verdict."""
    min_separation_m: Finite | None
    """Its closest approach [m]."""
    failed_checks: list[Text]
    """Names of its failed checks."""


class MonteCarloDoc(_Record):
    """Summary of a Monte Carlo validation."""

    runs: Annotated[int, Strict(), Field(ge=1)]
    """Replays run."""
    passed_runs: Count
    """Replays that passed."""
    per_run: list[MonteCarloRunDoc]
    """Every replay."""


class ValidationDoc(ValidationHeader):
    """A passed-claiming validation record: every field the gate re-derives the verdict from."""

    mode: Literal["track", "forces", "mission"]
    """Replay mode."""
    rate_hz: Positive
    """Setpoint rate of the validated streams [Hz]."""
    min_separation_m: Finite | None
    """Closest approach over every physics step [m] (None with one vehicle)."""
    required_separation_m: Positive
    """d the separation check used [m]."""
    max_force_ratio: Finite | None
    """Largest force / limit."""
    max_speed_ratio: Finite | None
    """Largest speed / limit."""
    geofence_violations: Count
    """Samples outside the box."""
    checks: list[CheckDoc]
    """Every check."""
    stream_sha256: Sha256
    """Hash of the validated streams."""
    plan_sha256: Sha256
    """Hash of the validated plan (``planner.digest.plan_sha256``)."""
    scenario_sha256: Sha256
    """Hash of its normalised scenario."""
    plan_status: Text
    """The plan's status when validated."""
    limits: LimitsDoc
    """The limits the checks used."""
    per_vehicle: list[PerVehicleDoc]
    """One row per vehicle, in plan order."""
    monte_carlo: MonteCarloDoc | None = None
    """Monte Carlo summary, if it was one."""
    routes_sha256: Sha256 | None = None
    """Mission mode: hash of the flown routes."""


class ValidationRef(_Record):
    """The manifest's pointer to the stream validation it came from."""

    file: Text
    """File name."""
    sha256: Sha256
    """SHA-256 of its bytes at export time."""
    stream_sha256: Sha256
    """Hash of the validated streams."""


class MissionValidationRef(_Record):
    """The manifest's pointer to the mission-mode validation."""

    file: Literal["mission_validation.json"]
    """File name."""
    sha256: Sha256
    """SHA-256 of its bytes at export time."""
    routes_sha256: Sha256
    """Hash of the flown routes."""
    passed: Flag
    """Its verdict (informational: upload re-derives it)."""
    min_separation_m: Finite | None
    """Its closest approach [m]."""


class MissionOptionsDoc(_Record):
    """How the missions were built (upload rebuilds them exactly)."""

    autopilot: Autopilot
    """Target firmware."""
    end: EndAction
    """Final item."""
    waypoint_every_s: Positive | None
    """Fixed waypoint spacing [s], or None."""
    max_deviation_m: NonNegative | None
    """Deviation bound [m], or None."""
    origins: dict[str, Any] | None
    """Per-vehicle origins (delivery config), or None."""
    fence_obstacles: FenceObstacles = FenceObstacles.AUTO
    """Which obstacles the geofence excludes (absent in older manifests: the default)."""


class ManifestDoc(_Record):
    """``manifest.json`` as far as upload reads it."""

    format: Literal["dcaswarm-missions/1"]
    """The record format."""
    autopilot: Autopilot
    """Firmware the missions were built for."""
    end_action: EndAction
    """Final item."""
    rate_hz: Positive | None
    """Setpoint rate [Hz]."""
    validation: ValidationRef
    """The stream validation."""
    files: dict[str, dict[str, Any]]
    """Relative path → {sha256}."""
    vehicles: list[dict[str, Any]]
    """Per-vehicle entries."""
    mission_options: MissionOptionsDoc | None = None
    """Absent when no mission file was exported."""
    mission_validation: MissionValidationRef | None = None
    """Absent when no mission file was exported."""


M = TypeVar("M", bound=BaseModel)


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not str(part).startswith(("function-", "literal[", "constrained-")):
            out += ("." if out else "") + str(part)
    return out


def parse_record(doc: Any, model: type[M], path: str) -> M:
    """Check ``doc`` against ``model``.

    Raises:
        RecordFieldError: the first wrong field, with its path.
    """
    if not isinstance(doc, dict):
        raise RecordFieldError(path, "", f"expected a JSON object, found {type(doc).__name__}")
    try:
        return model.model_validate(doc)
    except ValidationError as err:
        first = err.errors()[0]
        value = first.get("input")
        shown = "" if first["type"] == "missing" else f" (found {str(value)[:40]!r})"
        msg = re.sub(r" or instance of \w+", "", first["msg"])
        raise RecordFieldError(path, _loc(first["loc"]), msg + shown) from None


def read_json(path: Path, missing: str = "") -> tuple[Any, str]:
    """Parse a record file; returns the document and the SHA-256 of its bytes.

    Args:
        missing: the hint for a missing file ("" → :class:`ValidationMissingError`).

    Raises:
        ValidationMissingError / RecordMissingError: no such file.
        ValidationUnreadableError: a folder, unreadable, not JSON, duplicate keys, too deep.
    """
    if not os.path.lexists(path):
        if missing:
            raise RecordMissingError(str(path), missing)
        raise ValidationMissingError(str(path))
    try:
        doc = read_document(path, DocumentFormat.JSON)
        raw = path.read_bytes()
    except DocumentError as err:
        raise ValidationUnreadableError(str(path), err.reason) from None
    except OSError as err:
        raise ValidationUnreadableError(str(path), err.strerror or type(err).__name__) from None
    return doc, hashlib.sha256(raw).hexdigest()


def read_manifest(out_dir: Path) -> tuple[ManifestDoc, str]:
    """``OUT/manifest.json``, schema-checked, and the SHA-256 of its bytes."""
    path = out_dir / MANIFEST_FILE
    doc, sha = read_json(path, missing="no export: run `dcaswarm export` first")
    return parse_record(doc, ManifestDoc, str(path)), sha
