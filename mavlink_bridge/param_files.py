"""Parameter files in the formats the ground stations load, written and strictly re-read.

QGroundControl (``<id>.params``, PX4's file)
    QGC's ``ParameterManager::readParametersFromStream``: a line starting with ``#`` is a
    comment; every other line is split on tabs and used only with exactly 5 fields
    ``vehicle-id component-id name value type`` (others are silently ignored); a file whose
    vehicle id differs from the connected vehicle's system id is refused as a whole; a name the
    vehicle lacks is skipped, and so is a row whose MAV_PARAM_TYPE differs from the vehicle's.
    Written like QGC's own export (``# Onboard parameters for Vehicle N``, ``# Stack: …``,
    ``# Vehicle-Id Component-Id Name Value Type``), component 1 (the autopilot).

Mission Planner (``<id>.param``, ArduPilot's file)
    Mission Planner's ``ParamFile.loadParamFile``: a line starting with ``#`` is a comment;
    every other line is split on space, comma and tab (empty parts dropped) and used only with
    exactly 2 parts, the value read by .NET ``double.Parse`` in the invariant culture (``nan``
    is not a number there); written ``NAME,VALUE`` as its ``SaveParamFile`` does, sorted by
    name. MAVProxy and ArduPilot's ``--defaults`` files read the same lines.

The readers here are stricter than the loaders: every non-comment line must be a valid row
(a row the tool would silently ignore is an error), names unique and ArduPilot/PX4-shaped.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from mavlink_bridge.autopilot_params import FirmwareParam, ParamType
from mavlink_bridge.errors import ParamFileError

#: File name suffix per firmware ("px4" → QGC, "ardupilot" → Mission Planner).
PARAM_FILE_SUFFIX = {"px4": ".params", "ardupilot": ".param"}
#: Component id written in QGC files (MAV_COMP_ID_AUTOPILOT1).
AUTOPILOT_COMPONENT_ID = 1
#: QGC's "Stack:" header line per firmware.
QGC_STACK = {"px4": "PX4 Pro", "ardupilot": "ArduPilot"}
QGC_COLUMNS = "# Vehicle-Id Component-Id Name Value Type"
_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
#: What .NET's invariant ``double.Parse`` accepts of what we write: no nan/inf, no thousands.
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_INTEGER = re.compile(r"^[+-]?\d+$")


@dataclass(frozen=True)
class ParamRow:
    """One parameter read back from a file."""

    name: str
    value: float
    type: ParamType | None
    """The MAVLink type (QGC files carry it; Mission Planner files do not: None)."""
    system_id: int | None = None
    """The vehicle id column (QGC files only)."""
    component_id: int | None = None
    """The component id column (QGC files only)."""


def qgc_params_text(
    params: Sequence[FirmwareParam], system_id: int, autopilot: str, notes: Sequence[str] = ()
) -> str:
    """A QGC parameter file for vehicle ``system_id`` (tab-separated, LF line ends)."""
    lines = [
        f"# Onboard parameters for Vehicle {system_id}",
        "#",
        f"# Stack: {QGC_STACK[autopilot]}",
        "# Vehicle: Multi-Rotor",
        *_comment_lines(params, notes),
        "#",
        QGC_COLUMNS,
    ]
    for p in sorted(params, key=lambda p: p.name):
        row = (system_id, AUTOPILOT_COMPONENT_ID, p.name, p.value_text(), p.type.mav_type)
        lines.append("\t".join(str(x) for x in row))
    return "\n".join(lines) + "\n"


def mission_planner_param_text(
    params: Sequence[FirmwareParam], system_id: int, notes: Sequence[str] = ()
) -> str:
    """A Mission Planner ``.param`` file (``NAME,VALUE`` sorted by name, ``#`` comments)."""
    lines = [
        f"# ArduPilot parameters for vehicle system id {system_id}",
        *_comment_lines(params, notes),
    ]
    lines += [f"{p.name},{p.value_text()}" for p in sorted(params, key=lambda p: p.name)]
    return "\n".join(lines) + "\n"


def _comment_lines(params: Sequence[FirmwareParam], notes: Sequence[str]) -> list[str]:
    out = ["# Written by dcaswarm: the values its mission-mode validation assumed."]
    for p in sorted(params, key=lambda p: p.name):
        unit = f" [{p.unit}]" if p.unit else ""
        out.append(f"# {p.name}{unit}: {p.description}")
    out += [f"# note: {n}" for n in notes]
    return out


def parse_qgc_params(text: str, where: str = "") -> list[ParamRow]:
    """Rows of a QGC parameter file, by QGC's rules and more strictly.

    Raises:
        ParamFileError: a non-comment line that is not 5 tab-separated fields, a bad id, name,
            number or type, a value that is not whole for an integer type, a repeated name, or
            rows of different vehicles (QGC refuses the file for every vehicle but one).
    """
    rows: list[ParamRow] = []
    for n, line in enumerate(_lines(text), start=1):
        if line.startswith("#") or not line:
            continue
        parts = line.split("\t")
        if len(parts) != 5:
            raise ParamFileError(where, n, f"{len(parts)} tab-separated fields, QGC needs 5")
        sysid, compid, name, value, mav_type = parts
        if not (_INTEGER.match(sysid) and _INTEGER.match(compid) and _INTEGER.match(mav_type)):
            raise ParamFileError(where, n, "vehicle id, component id and type must be integers")
        try:
            ptype = ParamType.from_mav_type(int(mav_type))
        except ValueError as err:
            raise ParamFileError(where, n, str(err)) from None
        rows.append(
            ParamRow(
                _name(name, where, n),
                _number(value, ptype, where, n),
                ptype,
                int(sysid),
                int(compid),
            )
        )
    _check_unique(rows, where)
    if len({r.system_id for r in rows}) > 1:
        raise ParamFileError(where, 0, "rows for more than one vehicle id")
    return rows


def parse_mission_planner_params(text: str, where: str = "") -> list[ParamRow]:
    """Rows of a Mission Planner ``.param`` file, by its rules and more strictly.

    Raises:
        ParamFileError: a non-comment line that does not split into exactly NAME and VALUE,
            a bad name or number (``nan`` included), or a repeated name.
    """
    rows: list[ParamRow] = []
    for n, line in enumerate(_lines(text), start=1):
        if line.startswith("#") or not line:
            continue
        parts = [p for p in re.split(r"[ ,\t]", line) if p]
        if len(parts) != 2:
            raise ParamFileError(where, n, f"{len(parts)} parts, Mission Planner needs NAME,VALUE")
        rows.append(ParamRow(_name(parts[0], where, n), _number(parts[1], None, where, n), None))
    _check_unique(rows, where)
    return rows


def _lines(text: str) -> list[str]:
    if "\r" in text:
        raise ParamFileError("", 0, "CR line ends (the files are written with LF)")
    return text.split("\n")[:-1] if text.endswith("\n") else text.split("\n")


def _name(name: str, where: str, n: int) -> str:
    if not _NAME.match(name):
        raise ParamFileError(where, n, f"{name!r} is not a parameter name (A-Z, 0-9, _, ≤ 16)")
    return name


def _number(text: str, ptype: ParamType | None, where: str, n: int) -> float:
    if not _NUMBER.match(text):
        raise ParamFileError(where, n, f"{text!r} is not a number the loaders read")
    value = float(text)
    if ptype is not None and ptype.is_integer and not _INTEGER.match(text):
        raise ParamFileError(where, n, f"{text!r}: type {ptype.value} needs a whole number")
    return value


def _check_unique(rows: list[ParamRow], where: str) -> None:
    seen: set[str] = set()
    for r in rows:
        if r.name in seen:
            raise ParamFileError(where, 0, f"{r.name} appears twice")
        seen.add(r.name)


def parse_param_file(text: str, autopilot: str, where: str = "") -> list[ParamRow]:
    """The rows of a file of ``autopilot``'s format (see :data:`PARAM_FILE_SUFFIX`)."""
    if getattr(autopilot, "value", autopilot) == "px4":
        return parse_qgc_params(text, where)
    return parse_mission_planner_params(text, where)
