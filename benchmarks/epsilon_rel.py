"""What the split mode's relative stopping tolerance ε_rel costs and saves.

Plans a few scaling scenarios (dcaswarm's continuous-safe default model, ``coupling: split``,
two workers) with ``planner.epsilon_rel`` ∈ {0 (the paper's absolute ε only), 1e-4,
1e-3} and writes ``benchmarks/results/epsilon_rel.md``: iterations, time, objective and
the objective loss against ε_rel = 0 (all with ε = 1e-3 absolute, τ schedule adaptive).

Usage::

    python benchmarks/epsilon_rel.py [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
for _p in (str(REPO), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import scenarios  # noqa: E402

from planner import plan, scenario_from_dict  # noqa: E402

CASES = (("circle_swap", 25), ("random_box", 50), ("circle_swap", 64))
VALUES = (0.0, 1e-4, 1e-3)
#: Iteration cap of every run (ε_rel = 0 may need it).
MAX_ITERATIONS = 200


def run_case(family: str, n: int, eps_rel: float) -> dict[str, float | int | str]:
    """One plan; its status, iterations, wall time and objective."""
    doc = scenarios.make(family, n, model="default")
    doc["planner"] = {
        **doc["planner"],
        "coupling": "split",
        "workers": 2,
        "epsilon_rel": eps_rel,
        "max_iterations": MAX_ITERATIONS,
    }
    res = plan(scenario_from_dict(doc))
    obj = res.objective
    return {
        "status": res.status.value,
        "iterations": res.iterations,
        "time_s": res.wall_time_s,
        "objective": float("nan") if obj is None else obj.total,
    }


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "results")
    args = ap.parse_args(argv)
    lines = [
        "# Relative stopping tolerance of the split mode",
        "",
        f"Generated {dt.datetime.now().astimezone().isoformat(timespec='seconds')} by "
        "`benchmarks/epsilon_rel.py` (2-core machine, split coupling, 2 workers, "
        f"ε = 1e-3 absolute, at most {MAX_ITERATIONS} iterations). *Loss* = objective above "
        "the ε_rel = 0 run (the paper's absolute rule only).",
        "",
        "| scenario | ε_rel | status | iterations | time [s] | objective | loss [%] |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for family, n in CASES:
        base: float | None = None
        for eps in VALUES:
            r = run_case(family, n, eps)
            obj = float(r["objective"])
            if eps == 0.0:
                base = obj
            loss = "" if base is None or eps == 0.0 else f"{100.0 * (obj - base) / base:+.3f}"
            lines.append(
                f"| {family} N={n} | {eps:g} | {r['status']} | {r['iterations']} | "
                f"{float(r['time_s']):.1f} | {obj:.2f} | {loss} |"
            )
            print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "epsilon_rel.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
