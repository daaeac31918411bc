"""Errors raised by the MAVLink bridge.

Every deliberate bridge error derives from :class:`BridgeError`, so a caller (the CLI) can turn
it into one clear line without catching unrelated bugs. Each subclass keeps its cause as
attributes; ``str(err)`` is always a single line.
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base class of every deliberate mavlink_bridge error."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class OriginConfigError(BridgeError):
    """A per-vehicle origin (delivery config) entry is malformed.

    Attributes:
        field: path of the offending field, e.g. ``origins.uav2.lat_deg``.
        reason: what is wrong with it.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(_one_line(f"{field}: {reason}"))


class MissingHomeError(BridgeError):
    """Mission files need a geodetic home, and the scenario has none.

    Attributes:
        scenario: the scenario name.
    """

    def __init__(self, scenario: str) -> None:
        self.scenario = scenario
        super().__init__(
            f"scenario {scenario!r} has no 'home' (lat_deg, lon_deg, alt_m): "
            "mission files need the geodetic position of the plan origin"
        )


class MissionBuildError(BridgeError):
    """A mission cannot be built from a setpoint stream with the options given.

    Attributes:
        vehicle_id: the vehicle, or "" when the problem is not vehicle-specific.
        reason: what is wrong.
    """

    def __init__(self, vehicle_id: str, reason: str) -> None:
        self.vehicle_id = vehicle_id
        self.reason = reason
        prefix = f"{vehicle_id}: " if vehicle_id else ""
        super().__init__(_one_line(prefix + reason))


class ExportError(BridgeError):
    """Exporting mission files failed (bad option, inconsistent inputs, unreadable output).

    Attributes:
        path: the file or folder concerned ("" if none).
        reason: what went wrong.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        prefix = f"{path}: " if path else ""
        super().__init__(_one_line(prefix + reason))


class ValidationGateError(BridgeError):
    """The send/export gate refused: no passed validation matches these setpoint streams.

    Attributes:
        path: the ``validation.json`` looked at.
        reason: why the gate refused (one line).
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(_one_line(f"{path}: {reason}"))


class ValidationMissingError(ValidationGateError):
    """There is no ``validation.json`` in the output folder."""

    def __init__(self, path: str) -> None:
        super().__init__(path, "no validation found; run the simulation validation first")


class ValidationUnreadableError(ValidationGateError):
    """``validation.json`` exists but is not a readable ``dcaswarm-validation/1`` document.

    Attributes:
        detail: what could not be read (exception class or field).
    """

    def __init__(self, path: str, detail: str) -> None:
        self.detail = detail
        super().__init__(path, f"validation file unreadable ({detail})")


class ValidationFailedError(ValidationGateError):
    """The validation ran but did not pass."""

    def __init__(self, path: str) -> None:
        super().__init__(path, "validation did not pass; refusing to export or send")


class StreamMismatchError(ValidationGateError):
    """The validation passed, but for other setpoint streams than the ones given.

    Attributes:
        expected: ``stream_sha256`` of the streams given.
        found: ``stream_sha256`` recorded in ``validation.json``.
    """

    def __init__(self, path: str, expected: str, found: str) -> None:
        self.expected = expected
        self.found = found
        super().__init__(
            path,
            f"validated streams differ from these (stream_sha256 {found[:12]}… recorded, "
            f"{expected[:12]}… given); validate again",
        )
