"""Errors of the command line and pipeline layer (``dcaswarm``).

:class:`DcaswarmError` is the base; an :class:`InputError` is a bad command-line input (the
command line's member of the input-error family :class:`planner.errors.InputError`: exit code
2, one line), a :class:`JobFailedError` a job that ran and failed (exit code 1, its result
written).
"""

from __future__ import annotations

from planner import errors as planner_errors


class DcaswarmError(Exception):
    """Base class of every deliberate error of the ``dcaswarm`` package."""


class InputError(DcaswarmError, planner_errors.InputError):
    """A command-line input is unusable; found before the command's first stage.

    Attributes:
        name: the option, argument or file at fault (e.g. ``--timeout``, ``-o``).
        reason: what is wrong with it.
    """

    def __init__(self, name: str, reason: str) -> None:
        self.name = name
        self.reason = reason
        super().__init__(f"{name}: {reason}")


class OutputLocationError(InputError):
    """An output folder (or a file in it) cannot be written.

    Attributes:
        path: the folder or file.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        super().__init__(path, reason)


class JobFailedError(DcaswarmError):
    """A stage ran and failed for a reason that is not the input's (exit code 1).

    Attributes:
        stage: which stage (``plan``, ``validate``, ``export``, ``stream``).
        reason: what happened.
    """

    def __init__(self, stage: str, reason: str) -> None:
        self.stage = stage
        self.reason = reason
        super().__init__(f"{stage} failed: {reason}")
