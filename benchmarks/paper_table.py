"""Reproduce the paper's Table I (MICP vs. DCP fuel cost) on our 5/10/15-vehicle missions.

For every mission this runs the penalty DCA with the ``latest`` cut policy (our default), the
DCA with ``accumulate`` (the paper's growing set O) and the MICP baseline, then writes
``<out>/paper_table.md`` and per-mission figures and plans into ``<out>/<mission stem>/``.

Usage::

    python benchmarks/paper_table.py [--time-limit S] [--missions missions/paper_5.yaml ...]
                                     [--out benchmarks/results] [--quick]
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from planner import PlanResult, Scenario, load_scenario, plan  # noqa: E402
from planner.figures import plot_plan  # noqa: E402
from planner.plan import IterationRecord, write_text_atomic  # noqa: E402
from planner.scenario import CutPolicy, InitialPoint, Intersample, Schedule  # noqa: E402
from planner.solver_info import MicpInfo  # noqa: E402

log = logging.getLogger("paper_table")

DEFAULT_MISSIONS = tuple(REPO / "missions" / f"paper_{n}.yaml" for n in (5, 10, 15))
DEFAULT_OUT = REPO / "benchmarks" / "results"
#: Paper Table I and Section VI, keyed by vehicle count: (MICP, DCP, DCA iterations).
PAPER = {5: (326.18, 323.17, 34), 10: (1594.11, 1592.32, 470), 15: (2855.25, 2839.97, 219)}
DASH = "—"


@dataclass
class Run:
    """One planner run: its result, or the error that stopped it."""

    label: str
    result: PlanResult | None
    error: str | None = None

    @property
    def cost(self) -> float | None:
        """Paper objective f0 recomputed from the trajectories, None without trajectories."""
        obj = None if self.result is None else self.result.objective
        return None if obj is None else obj.total


@dataclass
class MissionRuns:
    """The three runs of one mission."""

    stem: str
    scenario: Scenario
    latest: Run
    accumulate: Run
    micp: Run


def with_cuts(scenario: Scenario, cuts: CutPolicy) -> Scenario:
    """The paper's problem (separation at the plan points only, no margin) with ``cuts``,
    solved by the paper's algorithm (its τ ramp, from straight lines).

    That is the problem the MICP solves too, so the costs compare like the paper's Table I.
    """
    update = {
        "cuts": cuts,
        "intersample": Intersample.OFF,
        "margin_m": 0.0,
        "schedule": Schedule.PAPER,
        "initial": InitialPoint.STRAIGHT,
    }
    return scenario.model_copy(update={"planner": scenario.planner.model_copy(update=update)})


def _run(label: str, scenario: Scenario, method: str, time_limit_s: float | None) -> Run:
    log.info("%s: %s on %d vehicles ...", scenario.name, label, scenario.n_vehicles)

    def progress(rec: IterationRecord) -> None:
        if rec.iteration % 10 == 0:
            log.info(
                "  %s iteration %d: tau=%.3g f0=%.6g max_slack=%.2e",
                label,
                rec.iteration,
                rec.tau,
                rec.objective,
                rec.max_slack,
            )

    try:
        result = plan(
            scenario,
            method=method,
            time_limit_s=time_limit_s,
            progress=progress if method == "dca" else None,
        )
    except Exception as err:  # one failed run must not lose the others' rows
        log.exception("%s: %s failed", scenario.name, label)
        return Run(label, None, f"{err.__class__.__name__}: {err}")
    run = Run(label, result)
    log.info(
        "%s: %s -> %s, cost %s, %d iterations, %.1f s",
        scenario.name,
        label,
        result.status.value,
        _num(run.cost),
        result.iterations,
        result.wall_time_s,
    )
    return run


def run_mission(
    path: Path, micp_time_limit_s: float, dca_time_limit_s: float | None, out: Path
) -> MissionRuns:
    """Plan one mission three ways and write its figures and plans to ``out/<stem>/``."""
    scenario = load_scenario(path)
    latest = _run("DCA latest", with_cuts(scenario, CutPolicy.LATEST), "dca", dca_time_limit_s)
    accumulate = _run(
        "DCA accumulate", with_cuts(scenario, CutPolicy.ACCUMULATE), "dca", dca_time_limit_s
    )
    micp = _run("MICP", scenario, "micp", micp_time_limit_s)
    runs = MissionRuns(path.stem, scenario, latest, accumulate, micp)
    folder = out / path.stem
    for run, sub, name in (
        (latest, folder, "plan_dca_latest.json"),
        (accumulate, folder / "accumulate", "plan_dca_accumulate.json"),
        (micp, folder / "micp", "plan_micp.json"),
    ):
        if run.result is None:
            continue
        run.result.save(folder / name)
        if run.result.has_trajectories:
            try:
                files = plot_plan(run.result, sub)
                log.info("%s: %s figures -> %s", path.stem, run.label, ", ".join(map(str, files)))
            except Exception:
                log.exception("%s: figures of %s failed", path.stem, run.label)
    return runs


# -- table ---------------------------------------------------------------------------------------
def _num(x: float | None, fmt: str = ".2f") -> str:
    return DASH if x is None or not math.isfinite(x) else format(x, fmt)


def _gap(result: PlanResult | None) -> float | None:
    if result is None:
        return None
    info = result.solver_info
    return info.mip_gap if isinstance(info, MicpInfo) else None


def _bound(result: PlanResult | None) -> float | None:
    info = None if result is None else result.solver_info
    return info.dual_bound if isinstance(info, MicpInfo) else None


def _status(run: Run) -> str:
    return "error" if run.result is None else run.result.status.value


def _min_sep(run: Run) -> float | None:
    return None if run.result is None else run.result.min_separation_m


def _final_slack(run: Run) -> float | None:
    if run.result is None or not run.result.history:
        return None
    return run.result.history[-1].max_slack


def render(missions: Sequence[MissionRuns], micp_time_limit_s: float) -> str:
    """The Markdown report."""
    lines = [
        "# Table I reproduction: MICP vs. DCP",
        "",
        "Costs are the paper's objective f0 (eq. 6: force + step-weighted distance to goal),",
        "recomputed from each plan's trajectories. MICP uses the cubic (L = 2) polyhedral",
        f"collision approximation with a {micp_time_limit_s:g} s time limit; {DASH} = no plan.",
        "Both solve the paper's problem: separation at the plan points only, no planning margin",
        "(`intersample: off`, `margin_m: 0`), i.e. exactly what the MICP constrains, and the DCA",
        "runs the paper's algorithm (`schedule: paper`, `initial: straight`).",
        "",
        "## DCA (cuts `latest`) vs. MICP, on the paper's problem",
        "",
        "| mission | vehicles | MICP cost | DCP cost | Δ (MICP − DCP) | MICP status | MICP gap "
        "| MICP bound | DCA status | DCA min sep. [m] | DCA iterations | DCA time [s] "
        "| MICP time [s] |",
        "|---|---:|---:|---:|---:|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for m in missions:
        dcp, micp = m.latest.cost, m.micp.cost
        delta = None if dcp is None or micp is None else micp - dcp
        gap = _gap(m.micp.result)
        lr, mr = m.latest.result, m.micp.result
        lines.append(
            f"| {m.stem} | {m.scenario.n_vehicles} | {_num(micp)} | {_num(dcp)} | {_num(delta)} "
            f"| {_status(m.micp)} | {DASH if gap is None else f'{100 * gap:.2f} %'} "
            f"| {_num(_bound(mr))} | {_status(m.latest)} | {_num(_min_sep(m.latest), '.3f')} "
            f"| {DASH if lr is None else lr.iterations} "
            f"| {_num(None if lr is None else lr.wall_time_s, '.1f')} "
            f"| {_num(None if mr is None else mr.wall_time_s, '.1f')} |"
        )
    lines += [
        "",
        "## DCA with cuts `accumulate` (the paper's growing set O)",
        "",
        "| mission | vehicles | status | max final slack [m] | min sep. [m] | objective "
        "| Δ vs. latest | iterations | time [s] |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for m in missions:
        ar = m.accumulate.result
        acc, lat = m.accumulate.cost, m.latest.cost
        diff = None if acc is None or lat is None else acc - lat
        lines.append(
            f"| {m.stem} | {m.scenario.n_vehicles} | {_status(m.accumulate)} "
            f"| {_num(_final_slack(m.accumulate), '.2e')} | {_num(_min_sep(m.accumulate), '.3f')} "
            f"| {_num(acc)} | {_num(diff, '+.2f')} "
            f"| {DASH if ar is None else ar.iterations} "
            f"| {_num(None if ar is None else ar.wall_time_s, '.1f')} |"
        )
    errors = [(m.stem, r) for m in missions for r in (m.latest, m.accumulate, m.micp) if r.error]
    if errors:
        lines += ["", "Errors:", ""]
        lines += [f"- {stem}, {r.label}: {r.error}" for stem, r in errors]
    lines += [
        "",
        "Min sep. is the smallest pairwise distance over the plan points (d = "
        f"{missions[0].scenario.separation_m:g} m) when there is a plan."
        if missions
        else "",
        "",
        "## Comparison with the paper",
        "",
        _comparison(missions),
        "",
    ]
    return "\n".join(lines)


def _comparison(missions: Sequence[MissionRuns]) -> str:
    below, compared, notes = 0, 0, []
    for m in missions:
        dcp, micp = m.latest.cost, m.micp.cost
        if dcp is not None and micp is not None:
            compared += 1
            below += dcp < micp
        paper = PAPER.get(m.scenario.n_vehicles)
        lr = m.latest.result
        if paper is not None and lr is not None:
            notes.append(f"{m.scenario.n_vehicles} vehicles: {lr.iterations} vs. {paper[2]}")
    paper_rows = ", ".join(
        f"{n}: {a:.2f} vs. {b:.2f} (Δ {a - b:.2f})" for n, (a, b, _) in PAPER.items()
    )
    text = f"The paper reports the DCP cost below the MICP cost in every row ({paper_rows}); "
    if compared:
        text += f"here DCP is below MICP in {below} of the {compared} mission(s) with both plans"
        text += "." if compared == len(missions) else f" ({len(missions)} run)."
    else:
        text += (
            "here no mission has both costs (no MICP incumbent in the time limit, or DCA failed), "
            "so the sign of Δ cannot be checked; MICP bound is a lower bound on the MICP cost."
        )
    text += (
        " The expected reason for DCP < MICP is the paper's: the DCA works with the exact sphere "
        "of radius d, while the cubic approximation keeps pairs farther apart than needed."
    )
    if notes:
        text += (
            " DCA iterations to convergence, ours vs. the paper's: " + "; ".join(notes) + "."
            " Iteration counts depend on τ₀, μ, τ̄ and ε, which the paper does not state in full."
        )
    text += (
        " Absolute costs are not comparable with the paper's: it gives no start or goal "
        "positions, bounds or weights, so our missions only match its vehicle counts, d = 5 "
        "and K = 30; only the sign of Δ and the relative size of the gap can be compared."
    )
    return text


# -- command line --------------------------------------------------------------------------------
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-limit", type=float, default=300.0, help="MICP time limit [s]")
    ap.add_argument(
        "--dca-time-limit", type=float, default=None, help="DCA time limit [s] (default none)"
    )
    ap.add_argument("--missions", type=Path, nargs="+", default=None, help="mission files")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--quick", action="store_true", help="paper_5 only, 30 s MICP limit")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns the exit code (0 when the report was written)."""
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    missions = args.missions or list(DEFAULT_MISSIONS)
    limit = args.time_limit
    if args.quick:
        missions = args.missions or [DEFAULT_MISSIONS[0]]
        missions = missions[:1]
        limit = min(limit, 30.0)
    out: Path = args.out
    runs = [run_mission(Path(p), limit, args.dca_time_limit, out) for p in missions]
    report = out / "paper_table.md"
    write_text_atomic(report, render(runs, limit))
    log.info("wrote %s", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
