"""What obstacles cost the planner: the same swarms planned with 0, 10 and 50 obstacles.

Plans the random-box scenarios of ``benchmarks/scenarios.py`` (25 and 50 UAVs, dcaswarm's
continuous-safe default model and default coupling) as they are and with 10 and 50 random
obstacles (:func:`scenarios.add_obstacles`: boxes, turned boxes, cylinders and prisms
covering 12 % of the floor), and writes ``benchmarks/results/obstacles.md``: status,
iterations, wall time, objective, the continuous minimum pairwise separation, the least
margin over any obstacle's clearance, and time / iterations relative to the run without
obstacles (same machine, same session).

Usage::

    python benchmarks/obstacles.py [--out benchmarks/results] [--sizes 25 50] [--counts 10 50]
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
for _p in (str(REPO), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import numpy as np  # noqa: E402
import scenarios  # noqa: E402

from planner import plan, scenario_from_dict  # noqa: E402

#: Wall-time cap of each plan [s].
TIME_LIMIT_S = 600.0


def straight_line_hits(doc: dict[str, Any]) -> int:
    """Vehicles whose straight start→goal line comes within an obstacle's clearance."""
    sc = scenario_from_dict(doc)
    k = np.linspace(0.0, 1.0, sc.horizon.steps)[None, :, None]
    line = sc.starts_m[:, None, :] + k * (sc.goals_m - sc.starts_m)[:, None, :]
    hit = np.zeros(sc.n_vehicles, dtype=bool)
    for obstacle in sc.convex_obstacles():
        hit |= (obstacle.distance(line) < obstacle.clearance_m).any(axis=1)
    return int(hit.sum())


def run_case(doc: dict[str, Any]) -> dict[str, Any]:
    """One plan and its figures."""
    res = plan(scenario_from_dict(doc), time_limit_s=TIME_LIMIT_S)
    approach = res.obstacle_approach
    obj = res.objective
    return {
        "status": res.status.value,
        "iterations": res.iterations,
        "time_s": res.wall_time_s,
        "objective": float("nan") if obj is None else obj.total,
        "min_sep_m": res.min_separation_continuous_m,
        "margin_m": None if approach is None else -approach.shortfall_m,
        "max_rows": res.solver_info.to_dict().get("max_cut_rows"),
        "coupling": res.solver_info.to_dict().get("coupling"),
    }


def _row(n: int, count: int, hits: int, r: dict[str, Any], base: dict[str, Any]) -> str:
    margin = "" if r["margin_m"] is None else f"{r['margin_m']:.4f}"
    sep = "" if r["min_sep_m"] is None else f"{r['min_sep_m']:.4f}"
    ratio_t = f"{r['time_s'] / base['time_s']:.2f}" if count else ""
    ratio_i = f"{r['iterations'] / max(base['iterations'], 1):.2f}" if count else ""
    return (
        f"| random box N={n} | {count} | {hits} | {r['coupling']} | {r['status']} | "
        f"{r['iterations']} | {r['time_s']:.1f} | {r['objective']:.2f} | {sep} | {margin} | "
        f"{r['max_rows']} | {ratio_t} | {ratio_i} |"
    )


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "results")
    ap.add_argument("--sizes", type=int, nargs="+", default=[25, 50])
    ap.add_argument("--counts", type=int, nargs="+", default=[10, 50])
    args = ap.parse_args(argv)
    lines = [
        "# Obstacles",
        "",
        f"Generated {dt.datetime.now().astimezone().isoformat(timespec='seconds')} by "
        "`benchmarks/obstacles.py` (2-core machine, default model and coupling, "
        f"{TIME_LIMIT_S:.0f} s cap). *Hit* = vehicles whose straight line comes within an "
        "obstacle's clearance; *margin* = least distance over any obstacle's clearance r at "
        "any instant (exact per step); *×time*, *×it* = against the same swarm without "
        "obstacles, same session.",
        "",
        "| scenario | obstacles | hit | coupling | status | iterations | time [s] | objective "
        "| min sep [m] | margin [m] | max rows | ×time | ×it |",
        "|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in args.sizes:
        doc = scenarios.make("random_box", n, model="default")
        base = run_case(doc)
        lines.append(_row(n, 0, 0, base, base))
        print(lines[-1], flush=True)
        for count in args.counts:
            with_obstacles = scenarios.add_obstacles(doc, count)
            r = run_case(with_obstacles)
            lines.append(_row(n, count, straight_line_hits(with_obstacles), r, base))
            print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "obstacles.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
