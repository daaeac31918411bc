"""The outcome of one vehicle's upload (mission and geofence), and its one-line summary.

Shared by the MAVSDK upload (:mod:`mavlink_bridge.upload`, which re-exports both names) and the
signed pymavlink upload (:mod:`mavlink_bridge.mission_upload_signed`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from mavlink_bridge.errors import UploadError


@dataclass(frozen=True)
class UploadResult:
    """What happened to one vehicle's mission."""

    vehicle_id: str
    ok: bool
    """True when the upload succeeded and (if requested) the download-back matched."""
    items_sent: int
    """Items in the mission when the upload completed (0 when it did not)."""
    items_verified: int
    """Leading items the download-back matched (all of them when ok and verified)."""
    error: str | None
    """One line naming the vehicle and the failure, or None."""
    elapsed_s: float
    system_id: int | None = None
    """MAVLink system id of the autopilot found on the endpoint."""
    attempts: int = 0
    """Transfer attempts made (uploads + downloads)."""
    exception: UploadError | None = field(default=None, compare=False, repr=False)
    """The error with its attributes (a :class:`~mavlink_bridge.errors.UploadError` subclass)."""
    fence_items_sent: int = 0
    """Geofence items uploaded (0 when no fence was given or its upload did not complete)."""
    fence_items_verified: int = 0
    """Leading geofence items the download-back matched."""
    params_verified: int = 0
    """Parameters set and read back (``--set-params``; 0 when none were given)."""


def summarize(results: Mapping[str, UploadResult]) -> list[str]:
    """One line per vehicle for the CLI: ``uav1: ok, 9/9 items verified in 1.2 s`` / the error."""
    lines = []
    for vid, r in results.items():
        if r.ok:
            fence = f", fence {r.fence_items_verified}/{r.fence_items_sent}" * bool(
                r.fence_items_sent
            )
            fence += f", {r.params_verified} params" * bool(r.params_verified)
            lines.append(
                f"{vid}: ok, {r.items_verified}/{r.items_sent} items{fence} verified in "
                f"{r.elapsed_s:.1f} s (system {r.system_id})"
            )
        else:
            lines.append(f"FAILED {r.error} [{r.elapsed_s:.1f} s]")
    return lines
