"""Monte Carlo validation on the engine: the runs as Ray tasks, and the worst run's command.

:func:`engine_mapper` turns a :class:`dcaswarm.engine.Engine` into the mapper
:func:`sim.monte_carlo.monte_carlo` executes its runs with (the plan, streams and options go into
Ray's object store once; a run whose task failed stops the validation as an engine failure).
:func:`reproduce_command` is the ``dcaswarm validate`` command line that replays one run alone.
"""

from __future__ import annotations

import shlex
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dcaswarm.disturbance_options import flags
from dcaswarm.engine import Engine
from sim.errors import PhysicsBackendError
from sim.monte_carlo import Mapper, RunSummary

if TYPE_CHECKING:
    from dcaswarm.pipeline import ValidateOptions


class MonteCarloRunError(PhysicsBackendError):
    """A Monte Carlo run's task failed on the engine (its exception, or its worker died).

    Attributes:
        run: the run index.
    """

    def __init__(self, run: int, reason: str) -> None:
        self.run = run
        super().__init__(f"monte carlo run {run}", reason)


def engine_mapper(engine: Engine) -> Mapper:
    """The mapper running each Monte Carlo run as a task of ``engine``."""

    def mapper(
        fn: Callable[..., RunSummary], items: Sequence[int], *shared: Any
    ) -> Iterator[tuple[int, RunSummary]]:
        refs = [engine.put(value) for value in shared]
        for outcome in engine.map(fn, items, *refs):
            if not outcome.ok or outcome.value is None:
                raise MonteCarloRunError(items[outcome.index], outcome.error or "no result")
            yield outcome.index, outcome.value

    return mapper


def reproduce_command(out_dir: Path, options: ValidateOptions, seed: int) -> str:
    """``dcaswarm validate OUT ...`` replaying the run with disturbance seed ``seed`` alone
    (same mode, rate, physics rate, gravity and disturbance model; no ``--monte-carlo``)."""
    args = ["dcaswarm", "validate", str(out_dir), "--mode", options.mode.value]
    args += ["--rate", f"{options.rate_hz:g}", "--physics-hz", f"{options.physics_hz:g}"]
    if options.gravity:
        args.append("--gravity")
    args += [*flags(options.disturbances), "--seed", str(seed)]
    return shlex.join(args)
