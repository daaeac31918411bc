"""Files of a validation: ``validation.json`` and the figures of the simulated run.

Figures go to ``OUT/figures/``: pairwise distance over time with the d line, speed ratio and
force ratio per vehicle, the simulated trajectories in 3-D and from the top (with the
obstacles), and, when the scenario has obstacles, each obstacle's closest vehicle distance over
time with its clearance line. Time series are subsampled to at most :data:`MAX_FIGURE_SAMPLES`
points (always keeping the worst step of each figure).
matplotlib is used headless (object API, Agg canvas) and imported only when drawing.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from planner.dynamics import closest_approach
from planner.plan import write_json_atomic
from sim.errors import ReplayInputError
from sim.obstacle_check import ObstacleMeasure
from sim.replay import SimRun
from sim.validate import ValidationReport, time_series

log = logging.getLogger(__name__)

MAX_FIGURE_SAMPLES = 2000
VALIDATION_FILE = "validation.json"


def write_report(report: ValidationReport, out_dir: str | Path) -> Path:
    """Write ``OUT/validation.json`` atomically; returns the file."""
    path = Path(out_dir) / VALIDATION_FILE
    write_json_atomic(path, report.to_dict())
    return path


def subsample(n_samples: int, keep: int | None = None) -> np.ndarray:
    """At most :data:`MAX_FIGURE_SAMPLES` sorted indices of ``n_samples``, including the ends and
    ``keep``."""
    idx = np.unique(np.linspace(0, n_samples - 1, min(n_samples, MAX_FIGURE_SAMPLES)).astype(int))
    if keep is not None and keep not in idx:
        if len(idx) >= MAX_FIGURE_SAMPLES:
            idx = np.delete(idx, int(np.argmin(np.abs(idx[1:-1] - keep))) + 1)
        idx = np.sort(np.append(idx, keep))
    return idx


def _ratio_figure(
    t: np.ndarray, ratio: np.ndarray, ids: list[str], ylabel: str, title: str, path: Path
) -> Path:
    from planner.figures import new_figure, save_png

    fig = new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    for i, vid in enumerate(ids):
        ax.plot(t, ratio[i], lw=0.9, label=vid)
    ax.axhline(1.0, color="red", ls="--", lw=1.2, label="limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, loc="upper right", ncol=1 + len(ids) // 8)
    fig.tight_layout()
    return save_png(fig, path)


def _obstacle_figure(run: SimRun, measure: ObstacleMeasure, path: Path) -> Path:
    """Closest vehicle distance to each obstacle over the physics samples (subsampled, keeping
    the sample of least margin)."""
    from planner.figures import plot_obstacle_clearance

    margin = measure.margin_m
    keep = int(measure.step.flat[int(np.argmin(margin))])
    idx = subsample(len(run.t_s), keep)
    return plot_obstacle_clearance(
        run.t_s[idx],
        run.positions_m[:, idx],
        measure.obstacles,
        path,
        title=f"Distance to obstacles, pybullet {run.mode.value} replay",
        ids=run.ids,
    )


def write_figures(source: ValidationReport | SimRun, out_dir: str | Path) -> list[Path]:
    """PNG figures of the simulated run in ``out_dir/figures/``; returns the files written.

    Args:
        source: a report that still carries its run (``report.run``), or a run.
    """
    from planner.figures import plot_pairwise_distance, plot_trajectories

    run = source.run if isinstance(source, ValidationReport) else source
    if run is None:
        raise ReplayInputError("report.run", "this report carries no simulated run")
    series = time_series(run)
    pos = series["positions_m"]
    n = pos.shape[0]
    worst = closest_approach(pos).sample if n >= 2 else None  # pairs in chunks
    idx = subsample(len(series["t_s"]), worst)
    t = series["t_s"][idx]
    out = Path(out_dir) / "figures"
    written: list[Path] = []
    mode = run.mode.value
    if n >= 2:
        written.append(
            plot_pairwise_distance(
                t,
                pos[:, idx],
                run.separation_m,
                out / "sim_pairwise_distance.png",
                title=f"Pairwise distance, pybullet {mode} replay",
                ids=run.ids,
            )
        )
    written.append(
        _ratio_figure(
            t,
            series["speed_ratio"][:, idx],
            run.ids,
            "speed / limit",
            f"Speed ratio, {mode} replay",
            out / "sim_speed_ratio.png",
        )
    )
    written.append(
        _ratio_figure(
            t,
            series["force_ratio"][:, idx],
            run.ids,
            "force / limit",
            f"Produced force ratio, {mode} replay",
            out / "sim_force_ratio.png",
        )
    )
    measure = run.obstacle_measure
    written.extend(
        plot_trajectories(
            pos[:, idx],
            run.ids,
            run.bounds_m,
            out / "sim_trajectories_3d.png",
            out / "sim_trajectories_top.png",
            obstacles=() if measure is None else measure.obstacles,
        )
    )
    if measure is not None:
        written.append(_obstacle_figure(run, measure, out / "sim_obstacle_clearance.png"))
    log.info("wrote %d simulation figures to %s", len(written), out)
    return written


def write_monte_carlo_figure(report: ValidationReport, out_dir: str | Path) -> Path:
    """``OUT/figures/monte_carlo_separation.png``: the histogram of every run's minimum
    separation with the d line (the worst run's pairwise distance is ``sim_pairwise_distance``).

    Raises:
        ReplayInputError: the report has no ``monte_carlo`` section.
    """
    from planner.figures import new_figure, save_png

    mc = report.monte_carlo
    if mc is None:
        raise ReplayInputError("report.monte_carlo", "not a Monte Carlo validation")
    seps = [r["min_separation_m"] for r in mc["per_run"] if r["min_separation_m"] is not None]
    d = report.required_separation_m
    fig = new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    if seps:
        ax.hist(seps, bins=min(40, max(5, len(seps) // 5)), color="tab:blue", alpha=0.8)
    ax.axvline(d, color="red", ls="--", lw=1.2, label=f"d = {d:g} m")
    ax.ticklabel_format(axis="x", useOffset=False)
    failed = mc["runs"] - mc["passed_runs"]
    ax.set_xlabel("minimum separation over the run [m]")
    ax.set_ylabel("runs")
    ax.set_title(f"Monte Carlo: {mc['runs']} runs, {failed} failed", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, Path(out_dir) / "figures" / "monte_carlo_separation.png")
