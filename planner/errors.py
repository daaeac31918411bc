"""Errors raised by the planning layer, and the root of every package's input errors.

Every error the planner raises on purpose derives from :class:`PlannerError`, so callers (the CLI)
can turn them into one clear line without catching unrelated bugs. The ones that mean "the
input is unusable" also derive from :class:`InputError`, the family every package (``sim``,
``mavlink_bridge``, ``dcaswarm``) extends: it is the only thing the CLI reports as bad input
(exit code 2); every other deliberate error is a job that failed (exit code 1).
"""

from __future__ import annotations


class InputError(Exception):
    """An input (scenario, option, origin, key file, replay input, a record read back) is
    unusable; raised before anything is done with it. The family of every package's input
    errors (each also derives from its package's base)."""


class PlannerError(Exception):
    """Base class of every deliberate planner error."""


class ScenarioError(PlannerError, InputError):
    """A scenario document is malformed or physically impossible.

    Attributes:
        field: dotted/indexed path of the offending field, e.g. ``vehicles[3].goal_m``; empty when
            the problem is with the document as a whole.
        reason: what is wrong with it, without the path.
        source: file the document came from, if any.
    """

    def __init__(self, field: str, reason: str, source: str | None = None) -> None:
        self.field = field
        self.reason = reason
        self.source = source
        super().__init__(self._line())

    def _line(self) -> str:
        parts = [p for p in (self.source, self.field) if p]
        parts.append(self.reason)
        return ": ".join(parts)

    def with_source(self, source: str) -> ScenarioError:
        """The same error, naming the file it came from."""
        return ScenarioError(self.field, self.reason, source)


class DocumentError(PlannerError, InputError):
    """A file (or text) is not a readable document: missing, not YAML/JSON, a duplicate key,
    nested too deeply, an unconvertible number.

    Attributes:
        source: the file (empty when the text came from elsewhere).
        reason: what is wrong with it.
    """

    def __init__(self, source: str, reason: str) -> None:
        self.source = source
        self.reason = reason
        super().__init__(f"{source}: {reason}" if source else reason)


class OptionError(PlannerError, InputError):
    """An unknown or invalid planner option (method, solver setting)."""

    def __init__(self, option: str, reason: str) -> None:
        self.option = option
        self.reason = reason
        super().__init__(f"{option}: {reason}")


class WorkLimitError(OptionError):
    """Sampling or validating a plan would take more work than :mod:`planner.limits` allows.

    Attributes:
        option: the option that sets the work (``rate_hz``, ``physics_hz``, ...).
        reason: the estimate and the limit, in words.
        estimate: the :class:`planner.limits.WorkEstimate`, when one was computed.
    """

    def __init__(self, option: str, reason: str, estimate: object | None = None) -> None:
        super().__init__(option, reason)
        self.estimate = estimate


class PlanFileError(PlannerError, InputError):
    """A ``plan.json`` file is missing, unreadable or not a dcaswarm plan.

    Attributes:
        path: the file.
        reason: what is wrong with it.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class SolverError(PlannerError):
    """A convex or mixed-integer solve failed in a way that produced no usable iterate.

    Attributes:
        solver: solver name (``CLARABEL``, ``SCIP``).
        status: the solver's own status string.
        iteration: DCA iteration (1-based) in which it happened, or None.
    """

    def __init__(self, solver: str, status: str, iteration: int | None = None) -> None:
        self.solver = solver
        self.status = status
        self.iteration = iteration
        super().__init__(self._line())

    def _where(self) -> str:
        return f" in iteration {self.iteration}" if self.iteration is not None else ""

    def _line(self) -> str:
        return f"{self.solver} returned {self.status}{self._where()}"

    def at_iteration(self, iteration: int) -> SolverError:
        """The same error (same class and attributes), naming the DCA iteration."""
        again = type(self).__new__(type(self))
        again.__dict__.update(self.__dict__)
        again.iteration = iteration
        Exception.__init__(again, again._line())
        return again


class SubproblemTooLargeError(SolverError):
    """A DCA subproblem needs more collision cut rows than :mod:`planner.limits` allows.

    Attributes:
        rows: the cut rows it would have.
        limit: :data:`planner.limits.MAX_CUT_ROWS`.
    """

    def __init__(self, solver: str, rows: int, limit: int, iteration: int | None = None) -> None:
        self.rows = rows
        self.limit = limit
        super().__init__(solver, "too many cut rows", iteration)

    def _line(self) -> str:
        return (
            f"a subproblem{self._where()} needs {self.rows:,} collision cut rows, above the "
            f"limit {self.limit:,} (planner.limits.MAX_CUT_ROWS): the swarm is too dense to "
            f"plan on this machine"
        )
