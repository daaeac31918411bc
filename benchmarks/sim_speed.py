"""Real-time factor of the pybullet validation for 15 and 50 vehicles.

Builds a conflict-free plan by hand (vehicles in parallel lanes, each accelerating and braking
with bang-bang force inside its limits — the physics cost does not depend on how congested the
plan is), samples it at 20 Hz and replays it in ``track`` and ``forces`` mode at 240 Hz.
Writes ``benchmarks/results/sim_speed.md``.

Usage::

    python benchmarks/sim_speed.py [--sizes 15 50] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from planner import Method, PlanResult, PlanStatus, VehicleTrajectory  # noqa: E402
from planner.plan import write_text_atomic  # noqa: E402
from planner.scenario import scenario_from_dict  # noqa: E402
from planner.trajectory import SwarmTrajectory  # noqa: E402
from sim.replay import ReplayMode, ReplayOptions  # noqa: E402
from sim.validate import validate  # noqa: E402

log = logging.getLogger("sim_speed")

STEPS, DT_S, LANE_M, FORCE_N = 31, 1.0, 8.0, 1.0


def lane_plan(n: int) -> PlanResult:
    """``n`` vehicles in parallel east-going lanes: accelerate 10 s, cruise, brake 10 s (zoh)."""
    forces = np.zeros((STEPS, 3))
    forces[:10, 0], forces[20:30, 0] = FORCE_N, -FORCE_N
    p, v = np.zeros((STEPS, 3)), np.zeros((STEPS, 3))
    for k in range(STEPS - 1):
        v[k + 1] = v[k] + DT_S * forces[k]
        p[k + 1] = p[k] + DT_S * v[k] + 0.5 * DT_S**2 * forces[k]
    y = (np.arange(n) - (n - 1) / 2) * LANE_M
    vehicles, trajs = [], []
    for i in range(n):
        start = np.array([-100.0, y[i], 10.0])
        vehicles.append(
            {"id": f"uav{i + 1}", "start_m": start.tolist(), "goal_m": (start + p[-1]).tolist()}
        )
        trajs.append(VehicleTrajectory(f"uav{i + 1}", start + p, v.copy(), forces.copy()))
    doc = {
        "name": f"lanes_{n}",
        "separation_m": 5.0,
        "horizon": {"steps": STEPS, "dt_s": DT_S},
        "bounds_m": {"min": [-150, float(y[0] - 20), 0], "max": [150, float(y[-1] + 20), 30]},
        "vehicle_defaults": {"mass_kg": 1.0, "max_speed_m_s": 12.0, "max_force_n": 2.0},
        "vehicles": vehicles,
    }
    return PlanResult(
        scenario_from_dict(doc), Method.DCA, PlanStatus.CONVERGED, tuple(trajs), 1, 0.0
    )


def measure(n: int, mode: ReplayMode) -> dict[str, float]:
    """Wall time and real-time factor of one validation replay."""
    plan = lane_plan(n)
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    report = validate(plan, streams, ReplayOptions(mode=mode))
    wall = time.perf_counter() - t0
    sim_s = (STEPS - 1) * DT_S
    return {
        "vehicles": n,
        "mode": mode.value,
        "sim_s": sim_s,
        "wall_s": wall,
        "cpu_s": time.process_time() - cpu0,
        "rtf": sim_s / wall,
        "passed": report.passed,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[15, 50])
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    rows = [measure(n, mode) for n in args.sizes for mode in (ReplayMode.TRACK, ReplayMode.FORCES)]
    lines = [
        "# pybullet validation speed",
        "",
        f"{date.today().isoformat()}, {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; 240 Hz physics, 20 Hz setpoints, 30 s plans "
        "(`python benchmarks/sim_speed.py`). Real-time factor = simulated s / wall s.",
        "",
        "| vehicles | mode | simulated [s] | wall [s] | CPU [s] | real-time factor | passed |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['vehicles']} | {r['mode']} | {r['sim_s']:.0f} | {r['wall_s']:.2f} | "
            f"{r['cpu_s']:.2f} | {r['rtf']:.1f}× | {'yes' if r['passed'] else 'NO'} |"
        )
    path = args.out / "sim_speed.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
