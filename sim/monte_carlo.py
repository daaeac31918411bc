"""Monte Carlo validation: many seeded disturbed replays of one plan, and their statistics.

Run r replays the plan with the disturbance model's seed set to ``seed + r``
(:func:`replay_run`), so every run depends on its index alone: the runs may be executed in any
order, in any number of processes or machines (a *mapper*, e.g. ``dcaswarm.engine``'s Ray
engine), and give the same results as one after another here. Each run returns a compact
:class:`RunSummary`; the worst run (smallest separation margin, the lowest index on ties) is
then replayed once more in this process to give the full report (with its trajectories, for
the figures), which gains the ``monte_carlo`` section (:class:`MonteCarloStats`) and the
``monte_carlo`` check (passes only if every run passed).

Statistics: runs, failures per check, the failure probability's point estimate and its
one-sided Clopper–Pearson upper confidence bound (95 % by default: "0 of 1000 failed:
p_fail ≤ 0.30 % at 95 %"), quantiles (min, 5 %, 50 %, 95 %, max; linear interpolation) of the
minimum separation, the tracking error and the force ratio, and the worst run with its seed.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from planner.plan import PlanResult
from planner.trajectory import SetpointStream
from sim.checks import Check, CheckUnit
from sim.errors import ReplayInputError
from sim.replay import ReplayOptions
from sim.validate import ValidationReport, _num, validate

log = logging.getLogger(__name__)

#: Confidence of the failure probability's upper bound.
CONFIDENCE = 0.95
#: Quantiles reported for each metric (name → fraction).
QUANTILES = {"min": 0.0, "p05": 0.05, "p50": 0.5, "p95": 0.95, "max": 1.0}
#: Metrics whose quantiles are reported (RunSummary fields).
METRICS = ("min_separation_m", "max_tracking_error_m", "max_force_ratio")


@dataclass(frozen=True)
class RunSummary:
    """What one disturbed replay is remembered by."""

    run: int
    """Run index r."""
    seed: int
    """Its disturbance seed (``seed + r``)."""
    passed: bool
    """Every check passed."""
    min_separation_m: float | None
    """Closest approach [m] (None with one vehicle)."""
    separation_margin_m: float | None
    """Closest approach − d [m]."""
    max_force_ratio: float | None
    """Largest force / limit."""
    max_speed_ratio: float | None
    """Largest speed / limit."""
    max_tracking_error_m: float | None
    """Largest distance from the plan's position at the same time [m]."""
    max_goal_error_m: float | None
    """Largest final distance from the goal [m]."""
    obstacle_margin_m: float | None
    """Smallest obstacle clearance − required clearance [m] (None without obstacles)."""
    failed_checks: tuple[str, ...]
    """Names of the checks that failed."""

    @classmethod
    def of(cls, run: int, seed: int, rep: ValidationReport) -> RunSummary:
        """The summary of run ``run`` (seed ``seed``) from its report."""
        obs = rep.obstacle_clearance
        margin = (
            None
            if rep.min_separation_m is None
            else rep.min_separation_m - rep.required_separation_m
        )
        return cls(
            run=run,
            seed=seed,
            passed=bool(rep.passed),
            min_separation_m=_num(rep.min_separation_m),
            separation_margin_m=_num(margin),
            max_force_ratio=_num(rep.max_force_ratio),
            max_speed_ratio=_num(rep.max_speed_ratio),
            max_tracking_error_m=_num(rep.max_tracking_error_m),
            max_goal_error_m=_num(rep.max_goal_error_m),
            obstacle_margin_m=None if obs is None else obs["min_margin_m"],
            failed_checks=tuple(rep.failed_checks),
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``monte_carlo.per_run[r]`` entry."""
        doc = asdict(self)
        doc["failed_checks"] = list(self.failed_checks)
        return doc


@dataclass(frozen=True)
class MetricQuantiles:
    """Quantiles of one metric over the runs that have it."""

    min: float
    p05: float
    p50: float
    p95: float
    max: float

    @classmethod
    def of(cls, values: Sequence[float]) -> MetricQuantiles | None:
        """The quantiles of ``values`` (None when empty)."""
        if not values:
            return None
        arr = np.asarray(values, dtype=float)
        q = {k: float(np.quantile(arr, f)) for k, f in QUANTILES.items()}
        return cls(**q)


def clopper_pearson_upper(failures: int, runs: int, confidence: float = CONFIDENCE) -> float:
    """One-sided Clopper–Pearson upper bound on a failure probability after ``failures`` of
    ``runs`` (``beta.ppf(confidence, k + 1, n − k)``; 1 when every run failed)."""
    from scipy.stats import beta

    if not 0 <= failures <= runs or runs < 1:
        raise ReplayInputError("failures", f"{failures} of {runs} runs")
    if failures == runs:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, runs - failures))


@dataclass(frozen=True)
class MonteCarloStats:
    """The statistics of a Monte Carlo validation (see the module docstring)."""

    runs: int
    """Replays run."""
    seed: int
    """Seed of run 0 (run r used ``seed + r``)."""
    failed_runs: int
    """Replays that failed any check."""
    failures_by_check: dict[str, int]
    """Check name → runs in which it failed."""
    p_fail: float
    """Point estimate failed_runs / runs."""
    p_fail_upper: float
    """One-sided Clopper–Pearson upper bound on the failure probability at ``confidence``."""
    confidence: float
    """Confidence of ``p_fail_upper``."""
    quantiles: dict[str, MetricQuantiles | None]
    """Metric → its quantiles over the runs (None if no run has it)."""
    worst_run: int
    """Index of the worst run (smallest separation margin)."""
    worst_seed: int
    """Its seed: ``validate --seed`` with it alone replays exactly that run."""

    @classmethod
    def of(cls, summaries: Sequence[RunSummary], seed: int) -> MonteCarloStats:
        """The statistics of ``summaries`` (one per run, in run order)."""
        runs = len(summaries)
        failed = sum(not s.passed for s in summaries)
        by_check = Counter(name for s in summaries for name in s.failed_checks)
        worst = min(summaries, key=_badness)
        quantiles = {
            m: MetricQuantiles.of([v for s in summaries if (v := getattr(s, m)) is not None])
            for m in METRICS
        }
        return cls(
            runs=runs,
            seed=seed,
            failed_runs=failed,
            failures_by_check=dict(sorted(by_check.items())),
            p_fail=failed / runs,
            p_fail_upper=clopper_pearson_upper(failed, runs),
            confidence=CONFIDENCE,
            quantiles=quantiles,
            worst_run=worst.run,
            worst_seed=worst.seed,
        )

    def to_dict(self) -> dict[str, Any]:
        """The statistics part of ``validation.json``'s ``monte_carlo`` section."""
        return {
            "failed_runs": self.failed_runs,
            "failures_by_check": dict(self.failures_by_check),
            "p_fail": self.p_fail,
            "p_fail_upper": self.p_fail_upper,
            "confidence": self.confidence,
            "quantiles": {k: None if q is None else asdict(q) for k, q in self.quantiles.items()},
            "worst_seed": self.worst_seed,
        }


def _badness(s: RunSummary) -> tuple[float, int]:
    """Sort key of the worst run: smallest separation margin, then lowest index."""
    margin = s.separation_margin_m
    return (math.inf if margin is None else margin, s.run)


def replay_run(
    run: int, plan: PlanResult, streams: Sequence[SetpointStream], options: ReplayOptions, seed: int
) -> RunSummary:
    """Run ``run`` of a Monte Carlo validation: one replay with seed ``seed + run``."""
    rep = validate(
        plan, streams, options.with_disturbances(options.disturbances.with_seed(seed + run))
    )
    return RunSummary.of(run, seed + run, rep)


class Mapper(Protocol):
    """Runs ``fn(item, *shared)`` for every item; yields (index, value) as each finishes."""

    def __call__(
        self, fn: Callable[..., RunSummary], items: Sequence[int], *shared: Any
    ) -> Iterable[tuple[int, RunSummary]]: ...


def serial(
    fn: Callable[..., RunSummary], items: Sequence[int], *shared: Any
) -> Iterable[tuple[int, RunSummary]]:
    """The in-process mapper: one run after another."""
    for index, item in enumerate(items):
        yield index, fn(item, *shared)


def monte_carlo(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    runs: int = 10,
    seed: int = 0,
    options: ReplayOptions | None = None,
    mapper: Mapper = serial,
    progress: Callable[[RunSummary], None] | None = None,
) -> ValidationReport:
    """``runs`` disturbed validations (run r uses seed ``seed + r``); the worst one, annotated
    with the ``monte_carlo`` section and check (see the module docstring).

    Args:
        options: the replay; ``options.disturbances`` is the model every run draws from.
        mapper: how the runs are executed (default: here, in order).
        progress: called with each run's summary as it finishes.

    Raises:
        ReplayInputError: ``runs`` < 1 or a negative ``seed``.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ReplayInputError("runs", f"{runs!r} must be an integer ≥ 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ReplayInputError("seed", f"{seed!r} must be an integer ≥ 0")
    opts = options or ReplayOptions()
    found: dict[int, RunSummary] = {}
    for index, summary in mapper(replay_run, list(range(runs)), plan, streams, opts, seed):
        found[index] = summary
        if progress is not None:
            progress(summary)
    summaries = [found[r] for r in range(runs)]
    return annotate(plan, streams, opts, summaries, seed)


def annotate(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    options: ReplayOptions,
    summaries: Sequence[RunSummary],
    seed: int,
) -> ValidationReport:
    """Replay the worst of ``summaries`` here for its full report and annotate it."""
    stats = MonteCarloStats.of(summaries, seed)
    worst = validate(
        plan, streams, options.with_disturbances(options.disturbances.with_seed(stats.worst_seed))
    )
    again = RunSummary.of(stats.worst_run, stats.worst_seed, worst)
    if again != summaries[stats.worst_run]:
        log.warning("the worst run replayed here differs from its first replay: %s", again)
    worst.monte_carlo = {
        "runs": stats.runs,
        "seed": seed,
        "passed_runs": stats.runs - stats.failed_runs,
        "worst_run": stats.worst_run,
        **stats.to_dict(),
        "per_run": [s.to_dict() for s in summaries],
    }
    worst.checks = [
        *worst.checks,
        Check.of(
            "monte_carlo",
            stats.failed_runs == 0,
            stats.failed_runs,
            0,
            CheckUnit.COUNT,
            upper=True,
            runs=stats.runs,
        ),
    ]
    worst.passed = stats.failed_runs == 0
    return worst
