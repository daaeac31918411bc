"""Errors raised by the simulation layer.

Every error ``sim`` raises on purpose derives from :class:`SimError`, so callers (the CLI, the
send gate) can turn them into one clear line without catching unrelated bugs. Subclasses keep
their cause as attributes, never only in the message.
"""

from __future__ import annotations

from pathlib import Path

from planner.errors import InputError


class SimError(Exception):
    """Base class of every deliberate simulation error."""


class _FieldError(SimError):
    """An error about one named input: ``str(err)`` is ``field: reason``."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class ReplayInputError(_FieldError, InputError):
    """The plan, the setpoint streams or a replay option cannot be simulated as given.

    Attributes:
        field: what is wrong, e.g. ``physics_hz``, ``streams[2].vehicle_id``,
            ``disturbances.latency_s``.
        reason: why, without the field name.
    """


class UnflyablePlanError(_FieldError, InputError):
    """The plan is not one planning stands behind (status ``infeasible`` / ``solver_error``, or
    not collision-free at its plan points), so it is not validated.

    Attributes:
        path: the ``plan.json`` (or the output folder) the plan belongs to.
        status: the plan's status.
        field: ``status``.
        reason: why it cannot be validated, without the field name.
    """

    def __init__(self, path: str, status: str) -> None:
        self.path = path
        self.status = status
        super().__init__(
            "status",
            f"the plan is {status} and not flyable; only a collision-free solved plan is validated",
        )
        SimError.__init__(self, f"{path}: status: {self.reason}")


class SwarmConfigError(_FieldError, InputError):
    """A SimSwarm option cannot be used (bad value, port in use, unreadable key file).

    Attributes:
        field: the option, e.g. ``starts_enu``, ``base_port``.
        reason: why, without the field name.
    """


class SwarmLoopError(SimError):
    """The simulator thread died; ``__cause__`` holds the exception."""


class PhysicsBackendError(SimError):
    """pybullet failed (could not connect, create a body, or step).

    Attributes:
        operation: the pybullet operation that failed, e.g. ``connect``.
        reason: pybullet's own message.
    """

    def __init__(self, operation: str, reason: str) -> None:
        self.operation = operation
        self.reason = reason
        super().__init__(f"pybullet {operation} failed: {reason}")


class ValidationEngineError(RuntimeError):
    """The physics engine failed during validation: not bad input, the job could not run.

    Deliberately *not* a :class:`SimError` (those mean bad input, exit code 2).

    For the stream validation ``OUT/validation.json`` then records ``passed: false``,
    ``status: engine_error`` and the reason, so no stage downstream will send anything; for the
    mission-mode validation of ``export`` nothing is written. The CLI reports it in one line
    with exit code 1.

    Attributes:
        path: the validation record concerned.
        operation: the engine operation that failed (``connect``, ``step``…; ``pybullet`` when
            pybullet raised directly).
        reason: the engine's message.
    """

    def __init__(self, path: Path | str, operation: str, reason: str) -> None:
        self.path = path
        self.operation = operation
        self.reason = reason
        super().__init__(
            " ".join(
                f"{path}: physics engine failed during validation ({operation}: {reason})".split()
            )
        )
