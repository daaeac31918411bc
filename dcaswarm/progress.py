"""Live progress of DCA iterations: one updating line on a terminal, plain lines otherwise."""

from __future__ import annotations

from types import TracebackType

from rich.console import Console
from rich.live import Live
from rich.text import Text

from planner import IterationRecord


def format_record(rec: IterationRecord) -> str:
    """One line describing an iteration."""
    delta = "—" if rec.delta is None else f"{rec.delta:+.3e}"
    cuts = f"cuts {rec.cuts}" if rec.groups is None else f"planes {rec.cuts}"
    line = (
        f"iter {rec.iteration:4d}  τ {rec.tau:9.3g}  f0 {rec.objective:12.4f}  "
        f"max slack {rec.max_slack:9.2e}  δ {delta}  {cuts}  "
        f"solve {rec.solve_time_s:.3f} s"
    )
    if rec.groups is not None and rec.slowest_group_s is not None:
        line += f"  groups {rec.groups}  slowest group {rec.slowest_group_s:.3f} s"
    return line


class IterationPrinter:
    """Context manager whose :meth:`update` shows each iteration as it completes."""

    def __init__(self, console: Console, enabled: bool = True) -> None:
        self.console = console
        self.enabled = enabled
        self._live: Live | None = None

    def __enter__(self) -> IterationPrinter:
        if self.enabled and self.console.is_terminal:
            self._live = Live(Text("planning…"), console=self.console, transient=False)
            self._live.__enter__()
        return self

    def update(self, rec: IterationRecord) -> None:
        """Show ``rec``."""
        if not self.enabled:
            return
        line = format_record(rec)
        if self._live is not None:
            self._live.update(Text(line))
        else:
            self.console.print(line, highlight=False, soft_wrap=True)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._live is not None:
            self._live.__exit__(exc_type, exc, tb)
