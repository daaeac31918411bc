"""Per-vehicle setpoint CSV files in the vehicle's local NED frame (its origin applied).

``OUT/setpoints/<id>.csv``: header :data:`HEADER`, one row per setpoint, every value written with
``repr`` (shortest string that reads back to the same float64).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavlink_bridge.frames import VehicleOrigin, enu_to_ned, to_local_ned
from planner.plan import write_text_atomic
from planner.trajectory import SetpointStream

HEADER = "t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,an_m_s2,ae_m_s2,ad_m_s2"


def setpoint_table(stream: SetpointStream, origin: VehicleOrigin | None = None) -> np.ndarray:
    """(M, 10) rows: t, position NED (origin applied), velocity NED, acceleration NED."""
    return np.column_stack(
        [
            np.asarray(stream.t_s, dtype=float),
            to_local_ned(stream.position_m, origin),
            enu_to_ned(stream.velocity_m_s),
            enu_to_ned(stream.acceleration_m_s2),
        ]
    )


def setpoint_csv_text(stream: SetpointStream, origin: VehicleOrigin | None = None) -> str:
    """The CSV text of one stream."""
    lines = [HEADER]
    lines.extend(",".join(repr(float(v)) for v in row) for row in setpoint_table(stream, origin))
    return "\n".join(lines) + "\n"


def write_setpoint_csv(
    path: str | Path, stream: SetpointStream, origin: VehicleOrigin | None = None
) -> Path:
    """Write one vehicle's setpoint CSV atomically."""
    path = Path(path)
    write_text_atomic(path, setpoint_csv_text(stream, origin))
    return path
