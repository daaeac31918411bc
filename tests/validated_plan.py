"""A small real plan and an honest validation of it, for tests that need records the gate accepts.

The plan (:func:`lane_plan`) is the hand-rolled one ``test_stream.make_streams`` always flew: n
vehicles 4 m apart (north), each flying 2 m east in 3 s (K = 4, ΔT = 1 s, ZOH, 1 kg, force +1,
0, −1 N east), with d = 1 m, a wide box and generous limits. :func:`write_validated` saves its
``plan.json`` and writes ``validation.json`` through the real :func:`sim.validate.validate` and
``to_dict`` (no hand-made record), so the gate's checks pass for exactly its streams.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from planner.plan import Method, PlanResult, PlanStatus, VehicleTrajectory, write_json_atomic
from planner.scenario import scenario_from_dict
from planner.trajectory import SetpointStream, SwarmTrajectory, stream_sha256
from sim.validate import ValidationReport, validate

RATE_HZ = 20.0
HOME = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
#: East force per step [N] (mass 1 kg): 2 m east in 3 s, at rest at both ends.
FORCES_E_N = (1.0, 0.0, -1.0, 0.0)


def _rollout(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    forces = np.array([[f, 0.0, 0.0] for f in FORCES_E_N])
    p = np.zeros((n, 4, 3))
    v = np.zeros((n, 4, 3))
    for i in range(n):
        p[i, 0] = [0.0, 4.0 * i, 5.0]
        for k in range(3):
            p[i, k + 1] = p[i, k] + v[i, k] + 0.5 * forces[k]
            v[i, k + 1] = v[i, k] + forces[k]
    return p, v, np.broadcast_to(forces, (n, 4, 3)).copy()


def lane_plan(n: int, home: dict[str, float] | None = HOME) -> PlanResult:
    """The n-vehicle lane plan as a real :class:`PlanResult` (status converged)."""
    p, v, f = _rollout(n)
    doc: dict[str, Any] = {
        "name": f"lanes{n}",
        "separation_m": 1.0,
        "horizon": {"steps": 4, "dt_s": 1.0},
        "discretization": "zoh",
        "bounds_m": {"min": [-50.0, -50.0, 0.0], "max": [50.0, 50.0, 50.0]},
        "vehicle_defaults": {"mass_kg": 1.0, "max_speed_m_s": 5.0, "max_force_n": 5.0},
        "vehicles": [
            {"id": f"uav{i + 1}", "start_m": p[i, 0].tolist(), "goal_m": p[i, -1].tolist()}
            for i in range(n)
        ],
    }
    if home is not None:
        doc["home"] = home
    trajs = tuple(
        VehicleTrajectory(id=f"uav{i + 1}", position_m=p[i], velocity_m_s=v[i], force_n=f[i])
        for i in range(n)
    )
    return PlanResult(scenario_from_dict(doc), Method.DCA, PlanStatus.CONVERGED, trajs, 1, 0.0)


def lane_streams(n: int, rate_hz: float = RATE_HZ) -> tuple[SetpointStream, ...]:
    """The setpoint streams of :func:`lane_plan` at ``rate_hz``."""
    return SwarmTrajectory.from_plan(lane_plan(n)).sample(rate_hz)


def write_validated(out: Path, plan: PlanResult, rate_hz: float = RATE_HZ) -> ValidationReport:
    """Save ``plan`` to ``out/plan.json`` and validate its streams for real into
    ``out/validation.json``; the report must pass."""
    out.mkdir(parents=True, exist_ok=True)
    plan.save(out)
    streams = SwarmTrajectory.from_plan(plan).sample(rate_hz)
    report = validate(plan, streams)
    assert report.passed, f"the test plan fails its own validation: {report.failed_checks}"
    write_json_atomic(out / "validation.json", report.to_dict())
    return report


def write_stream_validation(out: Path, streams: tuple[SetpointStream, ...] | list) -> None:
    """plan.json + validation.json for ``streams``, which must be :func:`lane_streams` (any n,
    any rate): the record is honest only for the plan they were sampled from."""
    streams = tuple(streams)
    plan = lane_plan(len(streams))
    own = SwarmTrajectory.from_plan(plan).sample(streams[0].rate_hz)
    assert stream_sha256(own) == stream_sha256(streams), "streams are not lane_streams(n, rate)"
    write_validated(out, plan, streams[0].rate_hz)
