"""Content hashes that bind what was validated to what is sent.

Each hash is SHA-256 over a canonical JSON form (sorted keys, no whitespace, floats in Python's
shortest round-trip repr), so a document read back from its file hashes exactly as the object
that was written: ``plan.json`` saved and loaded gives the same :func:`plan_sha256`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from planner.plan import PlanResult
    from planner.scenario import Scenario


def canonical_json(doc: Any) -> bytes:
    """``doc`` as canonical JSON bytes (sorted keys, compact, NaN/inf refused)."""
    return json.dumps(
        doc, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True
    ).encode("ascii")


def document_sha256(doc: Any) -> str:
    """SHA-256 (hex) of :func:`canonical_json` of ``doc``."""
    return hashlib.sha256(canonical_json(doc)).hexdigest()


@dataclass(frozen=True)
class HashedRecord:
    """One item of :func:`arrays_sha256`: a text header, then its arrays' exact values."""

    header: str
    """Identifying fields, one per line (e.g. ``"uav1\\n20.0\\n301\\n"``)."""
    arrays: Sequence[np.ndarray]
    """Hashed as contiguous little-endian float64, in this order."""


def arrays_sha256(tag: bytes, records: Iterable[HashedRecord]) -> str:
    """SHA-256 (hex) of ``tag``, then each record's header (UTF-8) and arrays (``<f8``).

    Exact: any changed sample, count, id or order changes it. Used for the setpoint streams
    (:func:`planner.trajectory.stream_sha256`) and the waypoint routes of mission mode.
    """
    h = hashlib.sha256()
    h.update(tag)
    for record in records:
        h.update(record.header.encode())
        for arr in record.arrays:
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    return h.hexdigest()


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def scenario_sha256(scenario: Scenario) -> str:
    """Hash of the whole normalised scenario (every default filled in, limits resolved)."""
    return document_sha256(scenario.normalised())


def plan_sha256(plan: PlanResult) -> str:
    """Hash of everything in a plan that decides where vehicles go and what is safe: the
    normalised scenario, method, status and every trajectory array."""
    return document_sha256(
        {
            "scenario": plan.scenario.normalised(),
            "method": plan.method.value,
            "status": plan.status.value,
            "vehicles": [
                {
                    "id": t.id,
                    "position_m": t.position_m.tolist(),
                    "velocity_m_s": t.velocity_m_s.tolist(),
                    "force_n": t.force_n.tolist(),
                }
                for t in plan.trajectories
            ],
        }
    )
