"""``dcaswarm view``: OUT/view.html, a self-contained interactive 3-D viewer of an output folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dcaswarm.app import app, console, user_errors
from dcaswarm.inputs import check_output_folder_arg
from dcaswarm.viewer import ReplayChoice, gather, save_view, write_view
from mavlink_bridge.errors import BridgeError
from planner.errors import PlannerError
from sim.errors import SimError

ReplaysOpt = Annotated[
    ReplayChoice,
    typer.Option(
        "--replays",
        help="Fly the replays OUT records (validation.json, mission_validation.json) again "
        "to show them: auto (when small enough), all, none.",
    ),
]


@app.command("view")
@user_errors
def view_command(
    out: Annotated[Path, typer.Argument(help="Output folder holding plan.json.")],
    replays: ReplaysOpt = ReplayChoice.AUTO,
) -> None:
    """Write OUT/view.html: the plan (and the replays OUT records) in 3-D with a time slider,
    the closest pair at each instant and the closest-pair distance over time. One file that
    opens offline in any browser (plotly embedded)."""
    check_output_folder_arg(out, "view")
    data = gather(out, replays)
    for note in data.notes:
        console.print(f"  {note}", highlight=False, markup=False)
    path = save_view(data, out)
    size_mb = path.stat().st_size / 1e6
    console.print(f"viewer {path} ({size_mb:.1f} MB)", highlight=False, markup=False)


NoViewOpt = Annotated[
    bool, typer.Option("--no-view", help="Do not write OUT/view.html (the 3-D viewer).")
]


def view_after(out_dir: Path, enabled: bool = True) -> Path | None:
    """What ``run``, ``fly`` and ``batch`` do last: write ``OUT/view.html`` for what OUT holds
    and print its path. A viewer that cannot be written is a warning, never the job's result."""
    if not enabled or not (Path(out_dir) / "plan.json").is_file():
        return None
    try:
        path = write_view(out_dir)
    except (PlannerError, SimError, BridgeError, OSError, ValueError) as err:
        console.print(f"[yellow]viewer not written: {err}[/]", highlight=False)
        return None
    console.print(f"viewer {path}", highlight=False, markup=False)
    return path
