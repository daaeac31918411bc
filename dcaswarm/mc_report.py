"""What ``dcaswarm validate --monte-carlo`` shows: a live progress bar and the statistics.

On a terminal the progress is a bar (runs done / failed / elapsed / ETA); piped, one plain line
every 10 % of the runs, so CI logs show it without control characters.
"""

from __future__ import annotations

import time
from types import TracebackType

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from sim.monte_carlo import METRICS, RunSummary
from sim.validate import ValidationReport


class MonteCarloProgress:
    """Progress of ``runs`` Monte Carlo runs (a context manager; :meth:`update` per run)."""

    def __init__(self, console: Console, runs: int) -> None:
        self.console, self.runs = console, runs
        self.done = self.failed = 0
        self._start = time.perf_counter()
        self._next_line = 0.1
        self._bar: Progress | None = None
        self._task: TaskID | None = None

    def __enter__(self) -> MonteCarloProgress:
        if self.console.is_terminal:
            self._bar = Progress(
                TextColumn("monte carlo"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=True,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task("runs", total=self.runs, failed=0)
        else:
            self.console.print(f"monte carlo: {self.runs} runs")
        return self

    def update(self, summary: RunSummary) -> None:
        """One run finished."""
        self.done += 1
        self.failed += not summary.passed
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, completed=self.done, failed=self.failed)
        elif self.done >= self._next_line * self.runs or self.done == self.runs:
            elapsed = time.perf_counter() - self._start
            eta = elapsed / self.done * (self.runs - self.done)
            self.console.print(
                f"monte carlo: {self.done}/{self.runs} runs, {self.failed} failed, "
                f"{elapsed:.0f} s elapsed, ETA {eta:.0f} s"
            )
            while self._next_line * self.runs <= self.done:
                self._next_line += 0.1

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._bar is not None:
            self._bar.__exit__(exc_type, exc, tb)


def print_monte_carlo(console: Console, report: ValidationReport) -> None:
    """The statistics of a Monte Carlo validation (see :mod:`sim.monte_carlo`)."""
    mc = report.monte_carlo
    if mc is None:
        return
    upper, conf = 100.0 * mc["p_fail_upper"], 100.0 * mc["confidence"]
    console.print(
        f"monte carlo: {mc['failed_runs']} of {mc['runs']} failed: p_fail ≤ {upper:.2f} % at "
        f"{conf:.0f} % (Clopper–Pearson)"
    )
    if mc["failures_by_check"]:
        parts = ", ".join(f"{k} {v}" for k, v in mc["failures_by_check"].items())
        console.print(f"failures per check: {parts}")
    table = Table(title="over the runs")
    for col in ("metric", "min", "p05", "p50", "p95", "max"):
        table.add_column(col)
    for metric in METRICS:
        q = mc["quantiles"].get(metric)
        if q is not None:
            table.add_row(metric, *(f"{q[k]:.4g}" for k in ("min", "p05", "p50", "p95", "max")))
    console.print(table)
    engine = mc.get("engine", {})
    nodes = engine.get("nodes")
    where = f" on {len(nodes)} Ray node(s)" if nodes else ""
    console.print(f"worst run {mc['worst_run']} (seed {mc['worst_seed']}){where}; alone:")
    console.print(f"  {mc.get('reproduce', '')}", soft_wrap=True)
