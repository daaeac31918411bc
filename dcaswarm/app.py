"""The ``dcaswarm`` Typer application and what its commands share.

The commands live in ``dcaswarm/commands_*.py`` and register themselves on :data:`app`;
:mod:`dcaswarm.cli` imports them all, so ``dcaswarm.cli.app`` is the complete command line.

Exit codes: 0 success; 1 the job ran but its result fails (no collision-free plan, a failed
check) or something it depends on failed (solver, physics engine, link, vehicle, disk); 2 bad
input (:class:`planner.errors.InputError`: one line on stderr naming the file and field, no
traceback).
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

from dcaswarm.errors import DcaswarmError
from mavlink_bridge.errors import BridgeError
from planner.errors import InputError, PlannerError
from sim.errors import SimError, ValidationEngineError

# click's exceptions, from wherever this typer takes click (vendored in typer ≥ 0.26).
_click_errors = sys.modules[typer.BadParameter.__module__]
ClickException: type[Exception] = _click_errors.ClickException
#: click < 8.2 has no NoArgsIsHelpError (it printed help itself); then nothing matches it.
NoArgsIsHelpError: type[Exception] | tuple[()] = getattr(_click_errors, "NoArgsIsHelpError", ())

#: The input-error family of every package: reported in one line with exit code 2.
USER_ERRORS: tuple[type[Exception], ...] = (InputError,)
#: Every other deliberate error — a job that ran and failed (a solver, the physics engine, a
#: link, a vehicle, the disk): one line, exit code 1.
JOB_ERRORS: tuple[type[Exception], ...] = (
    DcaswarmError,
    PlannerError,
    SimError,
    BridgeError,
    ValidationEngineError,
)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    # Help text is plain: units such as "[s]" would otherwise be read as rich markup
    # (strike-through) and vanish from --help.
    rich_markup_mode=None,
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
    """Turn deliberate library errors into one line on stderr: exit code 2 for bad input,
    1 for a job that failed (:data:`JOB_ERRORS`)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except USER_ERRORS as err:  # first: input errors also derive from their package's base
            raise fail_bad_input(str(err)) from None
        except JOB_ERRORS as err:
            err_console.print(
                f"[bold red]error:[/] {escape(str(err))}", highlight=False, soft_wrap=True
            )
            raise typer.Exit(EXIT_FAILED) from None

    return wrapper  # type: ignore[return-value]


def version() -> str:
    """The installed package's version (``pyproject.toml``)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("dcaswarm")
    except PackageNotFoundError:  # pragma: no cover - run from a tree that is not installed
        return "unknown (not installed)"


def _print_version(value: bool) -> None:
    if value:
        console.print(f"dcaswarm {version()}", highlight=False)
        raise typer.Exit(0)


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
    show_version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", callback=_print_version, is_eager=True
        ),
    ] = False,
) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def default_out_dir(scenario_name: str) -> Path:
    """``out/<scenario name>/``, the default output folder."""
    return Path("out") / scenario_name
