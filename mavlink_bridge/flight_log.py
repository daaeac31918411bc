"""What happened during a streamed flight: per-vehicle records, the report, ``OUT/flight.json``.

``flight.json`` (format ``dcaswarm-flight/1``) is written atomically (temporary file in the same
folder, fsync, ``os.replace``) by :func:`write_flight_json`. Times ``t_s`` are seconds on the
stream clock (monotonic, 0 when :func:`mavlink_bridge.stream.stream_swarm` opened its links);
``stream_start_t_s`` is the common start of every vehicle's stream on that clock.

Datagram loss is estimated from the MAVLink ``seq`` byte of every message received from a
vehicle's autopilot component: a jump of ``k`` (mod 256) over the expected next value counts
``k`` lost messages (UDP is unordered in principle; on one link reordering is rare and would
count as loss).

Link identity and screening (per vehicle): ``expected_system_id`` (``@SYSID`` or the PX4 SITL
layout), the pinned ``source_address``, the ``identity`` check passed before arming (position,
distance to the plan start, rule, tolerance), and the datagrams dropped before parsing —
``garbage_datagrams`` (not whole MAVLink frames), ``unsigned_datagrams`` (signing required),
``foreign_datagrams`` (another source address or system id than the pinned vehicle's, plus
messages of another system id on links that are not screened). ``signals_received`` lists the
stop signals (SIGINT, SIGTERM, SIGHUP) in order; the first one is the abort detail of an
``interrupted`` flight.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_bridge.datagram_filter import FilterCounts
from planner.plan import write_text_atomic

FLIGHT_FORMAT = "dcaswarm-flight/1"
FLIGHT_FILE = "flight.json"
#: Shortest interval between two kept telemetry positions of a vehicle's track [s] (10 Hz:
#: 200 vehicles × 60 s is 120,000 rows, ~5 MB of flight.json).
TRACK_PERIOD_S = 0.1


class StreamPhase(str, Enum):
    """Where a streamed flight is (the monitor snapshots' ``phase``), in order."""

    #: Links opened, waiting for every vehicle's heartbeat.
    DISCOVER = "discover"
    #: Every vehicle heard: checking system ids and positions against the plan start.
    IDENTIFY = "identify"
    #: Holding the first setpoint while arming and switching to OFFBOARD / GUIDED.
    START = "start"
    #: Sending the validated setpoint streams, in step.
    STREAM = "stream"
    #: Streams finished: every vehicle told to hold at its last setpoint.
    END = "end"
    #: Stopped early (fault, lost link, signal): every commanded vehicle told to hold.
    ABORT = "abort"


@dataclass
class VehicleLog:
    """Running record of one vehicle (mutated by the streamer)."""

    vehicle_id: str
    endpoint: str
    expected_system_id: int = 0
    """The system id the link must answer with (``@SYSID`` or the PX4 SITL layout)."""
    system_id: int = 0
    component_id: int = 0
    source_address: str = ""
    """``ip:port`` the vehicle was pinned to (UDP); only it is accepted afterwards."""
    identity: dict[str, Any] | None = None
    """The identity check passed before arming (position, distance to start, rule)."""
    foreign_datagrams: int = 0
    """Dropped: from another source address or system id than the pinned vehicle's."""
    foreign_messages: int = 0
    """Parsed messages from another system id, ignored (before the pin, or off UDP)."""
    garbage_datagrams: int = 0
    """Dropped before parsing: not whole MAVLink frames."""
    unsigned_datagrams: int = 0
    """Dropped before parsing: unsigned while signing is required."""
    autopilot: str = ""
    start_setpoints_sent: int = 0
    """SET_POSITION_TARGET_LOCAL_NED at the start point sent before the common start."""
    setpoints_sent: int = 0
    """Stream samples sent (equals the stream length when not aborted)."""
    first_stream_send_t_s: float | None = None
    telemetry_received: int = 0
    max_tracking_error_m: float = 0.0
    final_error_to_goal_m: float | None = None
    min_separation_m: float = math.inf
    heartbeats_received: int = 0
    heartbeat_gaps_max_s: float = 0.0
    last_heartbeat_t_s: float | None = None
    seq_received: int = 0
    seq_lost: int = 0
    commands: list[dict[str, Any]] = field(default_factory=list)
    _last_seq: int | None = None

    def on_heartbeat(self, t_s: float) -> None:
        if self.last_heartbeat_t_s is not None:
            gap = t_s - self.last_heartbeat_t_s
            self.heartbeat_gaps_max_s = max(self.heartbeat_gaps_max_s, gap)
        self.last_heartbeat_t_s = t_s
        self.heartbeats_received += 1

    def on_seq(self, seq: int) -> None:
        if self._last_seq is not None:
            self.seq_lost += (seq - self._last_seq - 1) % 256
        self._last_seq = seq
        self.seq_received += 1

    def on_filter(self, counts: FilterCounts) -> None:
        """Take the link's datagram screening counts."""
        self.foreign_datagrams = counts.foreign + self.foreign_messages
        self.garbage_datagrams = counts.not_mavlink
        self.unsigned_datagrams = counts.unsigned

    def close(self, t_end_s: float) -> None:
        """Count the silence since the last heartbeat as a gap too."""
        if self.last_heartbeat_t_s is not None:
            self.on_heartbeat(t_end_s)
            self.heartbeats_received -= 1

    def to_dict(self) -> dict[str, Any]:
        doc = {k: v for k, v in asdict(self).items() if not k.startswith("_")}
        doc["min_separation_m"] = _finite(self.min_separation_m)
        doc.pop("last_heartbeat_t_s")
        total = self.seq_received + self.seq_lost
        doc["datagram_loss"] = {
            "received": self.seq_received,
            "lost": self.seq_lost,
            "fraction": self.seq_lost / total if total else 0.0,
        }
        return doc


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def jitter_stats_ms(jitter_s: list[float]) -> dict[str, float | int | None]:
    """``{p50, p99, max, count}`` of send-time jitter (actual − scheduled) in milliseconds."""
    if not jitter_s:
        return {"p50": None, "p99": None, "max": None, "count": 0}
    arr = np.asarray(jitter_s, dtype=float) * 1e3
    return {
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
        "count": int(arr.size),
    }


@dataclass
class AbortReason:
    """Why a flight was aborted."""

    vehicle: str | None
    """The vehicle that triggered it (``None`` for Ctrl-C or a swarm-level cause)."""
    reason: str
    """e.g. ``heartbeat lost``, ``tracking error``, ``separation``, ``interrupted``."""
    t_s: float
    """Stream-clock time of the decision [s]."""
    detail: str = ""


@dataclass
class FlightReport:
    """The result of :func:`mavlink_bridge.stream.stream_swarm` (also ``OUT/flight.json``)."""

    autopilot: str
    stream_sha256: str
    rate_hz: float
    samples: int
    separation_m: float
    max_tracking_error_m: float
    started_utc: str
    ended_utc: str = ""
    vehicles: dict[str, VehicleLog] = field(default_factory=dict)
    stream_start_t_s: float | None = None
    achieved_rate_hz: float | None = None
    send_jitter_ms: dict[str, Any] = field(default_factory=dict)
    min_separation_m: float = math.inf
    min_separation_pair: tuple[str, str] | None = None
    min_separation_t_s: float | None = None
    aborted: bool = False
    abort_reason: AbortReason | None = None
    end_action: str = "hold"
    completed: bool = False
    identity_tolerance_m: float | None = None
    """Start-position tolerance of the identity check [m]."""
    signals_received: list[str] = field(default_factory=list)
    """Stop signals received during the flight, in order (e.g. ``["SIGTERM"]``)."""
    track: dict[str, list[tuple[float, float, float, float]]] = field(default_factory=dict)
    """Per vehicle, its telemetry position while streaming, at most every
    :data:`TRACK_PERIOD_S`: (plan time [s] = stream clock − ``stream_start_t_s``, ENU x, y, z
    in the plan frame [m])."""

    def to_dict(self) -> dict[str, Any]:
        lost = sum(v.seq_lost for v in self.vehicles.values())
        got = sum(v.seq_received for v in self.vehicles.values())
        return {
            "format": FLIGHT_FORMAT,
            "autopilot": self.autopilot,
            "stream_sha256": self.stream_sha256,
            "started_utc": self.started_utc,
            "ended_utc": self.ended_utc,
            "completed": self.completed,
            "aborted": self.aborted,
            "abort_reason": asdict(self.abort_reason) if self.abort_reason else None,
            "end_action": self.end_action,
            "signals_received": list(self.signals_received),
            "identity_tolerance_m": self.identity_tolerance_m,
            "rate_hz": self.rate_hz,
            "send_rate_hz": {"nominal": self.rate_hz, "achieved": self.achieved_rate_hz},
            "samples": self.samples,
            "stream_start_t_s": self.stream_start_t_s,
            "send_jitter_ms": self.send_jitter_ms,
            "separation_m": self.separation_m,
            "max_tracking_error_limit_m": self.max_tracking_error_m,
            "min_separation": {
                "m": _finite(self.min_separation_m),
                "pair": list(self.min_separation_pair) if self.min_separation_pair else None,
                "t_s": self.min_separation_t_s,
                "source": "telemetry",
            },
            "datagram_loss": {
                "received": got,
                "lost": lost,
                "fraction": lost / (got + lost) if got + lost else 0.0,
                "method": "gaps in the MAVLink seq of received telemetry",
            },
            "vehicles": {vid: v.to_dict() for vid, v in self.vehicles.items()},
            "telemetry_track": {
                "period_s": TRACK_PERIOD_S,
                "time": "plan time [s]: stream clock - stream_start_t_s",
                "frame": "plan ENU [m]",
                "vehicles": {vid: [list(row) for row in rows] for vid, rows in self.track.items()},
            },
        }


def record_track(report: FlightReport, vid: str, t_plan_s: float, enu_m: np.ndarray) -> None:
    """Keep ``vid``'s telemetry position ``enu_m`` (plan frame) at plan time ``t_plan_s`` in
    the report's track, when :data:`TRACK_PERIOD_S` has passed since its last kept one."""
    rows = report.track.setdefault(vid, [])
    if rows and t_plan_s - rows[-1][0] < TRACK_PERIOD_S - 1e-9:
        return
    x, y, z = (round(float(v), 4) for v in enu_m)
    rows.append((round(float(t_plan_s), 4), x, y, z))


def update_separation(
    report: FlightReport, ids: list[str], enu_m: np.ndarray, t_s: float, moved: int | None = None
) -> tuple[float, str, str]:
    """Record the separation of the latest telemetry ``enu_m`` (n, 3) of ``ids`` at ``t_s``.

    Args:
        moved: index of the one vehicle whose position just changed: only its n − 1 pairs are
            evaluated (the others were when their own vehicles last moved). None: all pairs.

    Returns ``(smallest distance among the pairs evaluated [m], vehicle a, vehicle b)``.
    """
    if moved is None:
        dist = np.linalg.norm(enu_m[:, None] - enu_m[None, :], axis=-1)
        np.fill_diagonal(dist, np.inf)
        for i, vid in enumerate(ids):
            log = report.vehicles[vid]
            log.min_separation_m = min(log.min_separation_m, float(dist[i].min()))
        flat = np.unravel_index(int(np.argmin(dist)), dist.shape)
        i, j = int(flat[0]), int(flat[1])
        d = float(dist[i, j])
    else:
        row = np.linalg.norm(enu_m - enu_m[moved], axis=1)
        row[moved] = np.inf
        i, j = moved, int(np.argmin(row))
        d = float(row[j])
        logs = [report.vehicles[vid] for vid in ids]
        logs[i].min_separation_m = min(logs[i].min_separation_m, d)
        for q in np.flatnonzero(row < [log.min_separation_m for log in logs]):
            logs[q].min_separation_m = float(row[q])  # its pair with the moved vehicle
    a, b = sorted((ids[i], ids[j]))
    if d < report.min_separation_m:
        report.min_separation_m, report.min_separation_pair, report.min_separation_t_s = (
            d,
            (a, b),
            t_s,
        )
    return d, a, b


def finish_report(
    report: FlightReport,
    t_end_s: float,
    jitter_s: list[float],
    stream_ticks: list[float],
    final_errors_m: dict[str, float],
) -> None:
    """Close the per-vehicle records and fill the swarm-level statistics."""
    for vid, log in report.vehicles.items():
        log.close(t_end_s)
        log.final_error_to_goal_m = final_errors_m.get(vid)
    report.send_jitter_ms = jitter_stats_ms(jitter_s)
    if len(stream_ticks) > 1 and stream_ticks[-1] > stream_ticks[0]:
        report.achieved_rate_hz = (len(stream_ticks) - 1) / (stream_ticks[-1] - stream_ticks[0])
    report.ended_utc = datetime.now(timezone.utc).isoformat(timespec="seconds")


def write_flight_json(report: FlightReport, out_dir: str | Path) -> Path:
    """Write ``OUT/flight.json`` atomically; returns its path."""
    path = Path(out_dir) / FLIGHT_FILE
    write_text_atomic(path, json.dumps(report.to_dict(), indent=2, allow_nan=False) + "\n")
    return path
