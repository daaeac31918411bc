"""The ``dcaswarm`` command line.

Exit codes: 0 success, 1 the job ran but its result fails (no collision-free plan, a failed
check), 2 bad input (one line on stderr naming the file and field, no traceback).
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from mavlink_bridge.errors import BridgeError
from planner.errors import PlannerError
from sim.errors import SimError

#: Library errors that mean "bad input": reported in one line with exit code 2.
USER_ERRORS: tuple[type[Exception], ...] = (PlannerError, SimError, BridgeError)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Plan, validate and deliver collision-free multi-UAV missions (penalty DCA).",
)
console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def fail_bad_input(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr and return the exit to raise (code 2)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(EXIT_BAD_INPUT)


def user_errors(func: F) -> F:
    """Turn deliberate library errors into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except USER_ERRORS as err:
            raise fail_bad_input(str(err)) from None

    return wrapper  # type: ignore[return-value]


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _register() -> None:
    from dcaswarm import (  # noqa: F401  (register commands)
        commands_deliver,
        commands_fly,
        commands_plan,
        commands_validate,
    )


def main() -> None:
    """Console-script entry point."""
    _register()
    app()


def default_out_dir(scenario_name: str) -> Path:
    """``out/<scenario name>/``, the default output folder."""
    return Path("out") / scenario_name
