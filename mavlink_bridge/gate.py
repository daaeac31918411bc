"""The send/export gate: nothing leaves for a vehicle unless a passed validation covers it.

``OUT/validation.json`` (format ``dcaswarm-validation/1``, written by the simulation stage)
must say ``"passed": true`` and record the ``stream_sha256`` of exactly the setpoint streams
about to be exported or sent (:func:`planner.trajectory.stream_sha256`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.errors import (
    StreamMismatchError,
    ValidationFailedError,
    ValidationMissingError,
    ValidationUnreadableError,
)
from planner.trajectory import SetpointStream, stream_sha256

VALIDATION_FORMAT = "dcaswarm-validation/1"
VALIDATION_FILE = "validation.json"


@dataclass(frozen=True)
class ValidationRecord:
    """The passed validation an export or upload came from."""

    path: Path
    """The ``validation.json``."""
    stream_sha256: str
    """Hash of the validated streams (equal to the streams given)."""
    file_sha256: str
    """SHA-256 of the ``validation.json`` bytes."""


def require_validated(
    out_dir: str | Path, streams: tuple[SetpointStream, ...] | list[SetpointStream]
) -> ValidationRecord:
    """Check that ``OUT/validation.json`` passed for exactly ``streams``.

    Raises:
        ValidationMissingError: no file.
        ValidationUnreadableError: not readable JSON, wrong format, or fields of wrong type.
        ValidationFailedError: ``passed`` is false.
        StreamMismatchError: its ``stream_sha256`` is not that of ``streams``.
    """
    path = Path(out_dir) / VALIDATION_FILE
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValidationMissingError(str(path)) from None
    except OSError as err:
        raise ValidationUnreadableError(str(path), err.__class__.__name__) from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValidationUnreadableError(str(path), f"not JSON: {err.__class__.__name__}") from None
    if not isinstance(doc, dict) or doc.get("format") != VALIDATION_FORMAT:
        raise ValidationUnreadableError(str(path), f"format is not {VALIDATION_FORMAT}")
    passed, found = doc.get("passed"), doc.get("stream_sha256")
    if not isinstance(passed, bool):
        raise ValidationUnreadableError(str(path), "'passed' missing or not true/false")
    if not isinstance(found, str):
        raise ValidationUnreadableError(str(path), "'stream_sha256' missing or not a string")
    if not passed:
        raise ValidationFailedError(str(path))
    expected = stream_sha256(streams)
    if found != expected:
        raise StreamMismatchError(str(path), expected, found)
    return ValidationRecord(path, found, hashlib.sha256(raw).hexdigest())
