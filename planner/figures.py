"""Figures of a plan in the style of the paper's Section VI (Figs. 3–5), written as PNG files.

Headless: uses matplotlib's object API with the Agg canvas only (no pyplot, no global backend
switch, nothing shown). Every file is written atomically: rendered to a temp file in the target
folder, then renamed over the destination, so readers never see a half-written PNG.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)
from numpy.typing import ArrayLike

from planner.dynamics import pair_indices
from planner.obstacle_geometry import ConvexObstacle
from planner.plan import IterationRecord, PlanResult, write_bytes_atomic
from planner.scenario import Bounds
from planner.trajectory import SwarmTrajectory

#: Pairs drawn individually only below this count, or when they come within ``near_factor·d``.
_ALL_PAIRS_MAX = 15
#: Values ≤ this are drawn at this floor on the log axes of the convergence figure.
_LOG_FLOOR = 1e-9
_DPI = 120
#: Sides of the polygon a cylinder's footprint is drawn as (drawing only).
_DISK_SIDES = 48
#: Samples per plan step of the plan's obstacle clearance figure.
_CLEARANCE_SAMPLES_PER_STEP = 10
_OBSTACLE_COLOUR = "dimgrey"


def new_figure(width_in: float, height_in: float) -> Figure:
    """A figure on the Agg canvas (no pyplot, headless)."""
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | Path) -> Path:
    """Render ``fig`` as PNG to ``path`` atomically (temp file in the same folder + rename)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    write_bytes_atomic(Path(path), buf.getvalue())
    return Path(path)


def _check_positions(positions_m: np.ndarray, n_samples: int | None = None) -> np.ndarray:
    p = np.asarray(positions_m, dtype=float)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"positions_m must have shape (N, M, 3), got {p.shape}")
    if n_samples is not None and p.shape[1] != n_samples:
        raise ValueError(f"positions_m has {p.shape[1]} samples but times_s has {n_samples}")
    return p


def plot_pairwise_distance(
    times_s: np.ndarray,
    positions_m: np.ndarray,
    separation_m: float,
    path: str | Path,
    title: str = "Pairwise distance",
    ids: Sequence[str] | None = None,
    near_factor: float = 3.0,
) -> Path:
    """Distance of every vehicle pair over time (paper Fig. 3) with the separation limit.

    With more than 15 pairs only pairs that come within ``near_factor·separation_m`` are drawn
    (thin lines); the minimum over all pairs is always drawn as a bold envelope.

    Parameters
    ----------
    times_s : (M,) sample times [s].
    positions_m : (N, M, 3) positions at those times, ENU [m].
    separation_m : d, the required minimum distance [m] (dashed horizontal line).
    path : PNG file to write.
    title : figure title.
    ids : (N,) vehicle ids, used to label the pairs when few are drawn.
    near_factor : pairs closer than ``near_factor·d`` at some time are drawn when there are many.

    Returns
    -------
    Path of the PNG written.

    Raises
    ------
    ValueError
        Shapes disagree (``positions_m`` not ``(N, len(times_s), 3)``) or fewer than 2 vehicles.
    """
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"times_s must have shape (M,), got {t.shape}")
    p = _check_positions(positions_m, len(t))
    n = p.shape[0]
    if n < 2:
        raise ValueError("pairwise distance needs at least 2 vehicles")
    if ids is not None and len(ids) != n:
        raise ValueError(f"ids has {len(ids)} entries for {n} vehicles")
    ii, jj = pair_indices(n)
    dist = np.linalg.norm(p[ii] - p[jj], axis=2)  # (P, M)
    envelope = dist.min(axis=0)
    if len(ii) <= _ALL_PAIRS_MAX:
        shown = np.arange(len(ii))
    else:
        shown = np.flatnonzero(dist.min(axis=1) < near_factor * separation_m)

    fig = new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    pair_names = ids if ids is not None and len(shown) <= 10 else None
    label_pairs = pair_names is not None
    for q in shown:
        label = f"{pair_names[ii[q]]}–{pair_names[jj[q]]}" if pair_names is not None else None
        ax.plot(t, dist[q], lw=0.8, alpha=0.7, label=label)
    ax.plot(t, envelope, color="black", lw=2.2, label="minimum over all pairs")
    ax.axhline(separation_m, color="red", ls="--", lw=1.2, label=f"d = {separation_m:g} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance between vehicles [m]")
    if len(shown) < len(ii):
        title += f"\n({len(shown)} of {len(ii)} pairs come within {near_factor:g}·d; shown)"
    ax.set_title(title, fontsize=10)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=2 if label_pairs else 1)
    fig.tight_layout()
    return save_png(fig, path)


def _log_values(values: Sequence[float]) -> np.ndarray:
    return np.maximum(np.abs(np.asarray(values, dtype=float)), _LOG_FLOOR)


def plot_convergence(
    history: Sequence[IterationRecord], path: str | Path, epsilon: float | None = None
) -> Path:
    """DCA convergence (paper Fig. 4): max slack, |δ_m| and τ_m per iteration.

    Parameters
    ----------
    history : iteration records, in order (non-empty).
    path : PNG file to write.
    epsilon : ε of the stopping rule, drawn as a dashed line on the |δ| panel if given.

    Returns
    -------
    Path of the PNG written. Values ≤ 1e-9 are drawn at 1e-9 on the log axes.

    Raises
    ------
    ValueError
        Empty history.
    """
    if len(history) == 0:
        raise ValueError("convergence plot needs at least one iteration record")
    it = np.array([h.iteration for h in history], dtype=float)
    fig = new_figure(7.0, 7.0)
    ax_s, ax_d, ax_t = fig.subplots(3, 1, sharex=True)

    ax_s.semilogy(it, _log_values([h.max_slack for h in history]), "o-", ms=3)
    ax_s.set_ylabel("max slack s [m]")
    ax_s.text(
        0.99,
        0.95,
        "values ≤ 1e-9 drawn at 1e-9",
        transform=ax_s.transAxes,
        ha="right",
        va="top",
        fontsize=7,
        color="grey",
    )
    ax_s.set_title("Penalty DCA convergence", fontsize=10)

    with_delta = [(h.iteration, h.delta) for h in history if h.delta is not None]
    if with_delta:
        ax_d.semilogy(
            [w[0] for w in with_delta],
            _log_values([w[1] for w in with_delta]),
            "o-",
            ms=3,
            color="tab:orange",
        )
    if epsilon is not None:
        ax_d.axhline(epsilon, color="red", ls="--", lw=1.0, label=f"ε = {epsilon:g}")
        ax_d.legend(fontsize=8)
    ax_d.set_yscale("log")
    ax_d.set_ylabel("|δ_m| [cost]")

    ax_t.semilogy(it, [h.tau for h in history], "o-", ms=3, color="tab:green")
    ax_t.set_ylabel("penalty τ_m")
    ax_t.set_xlabel("DCA iteration")
    ax_t.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax_s, ax_d, ax_t):
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return save_png(fig, path)


def _bounds_arrays(bounds: Bounds | tuple[ArrayLike, ArrayLike]) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(bounds, Bounds):
        return np.asarray(bounds.min, dtype=float), np.asarray(bounds.max, dtype=float)
    lo, hi = bounds
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def _footprint(obstacle: ConvexObstacle) -> np.ndarray:
    """(V, 2) footprint outline to draw: the polygon, or a cylinder's disk as a fine polygon."""
    if obstacle.polygon_m is not None:
        return np.asarray(obstacle.polygon_m, dtype=float)
    assert obstacle.center_m is not None  # a cylinder: disk footprint
    angle = np.linspace(0.0, 2.0 * np.pi, _DISK_SIDES, endpoint=False)
    ring = np.column_stack([np.cos(angle), np.sin(angle)])
    return np.asarray(obstacle.center_m, dtype=float) + obstacle.radius_m * ring


def _draw_obstacles_3d(ax: Axes3D, obstacles: Sequence[ConvexObstacle]) -> None:
    """Each obstacle as a translucent prism: its sides, top and bottom."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for obstacle in obstacles:
        ring = _footprint(obstacle)
        z0, z1 = obstacle.z_min_m, obstacle.z_max_m
        nxt = np.roll(ring, -1, axis=0)
        sides = [
            [(a[0], a[1], z0), (b[0], b[1], z0), (b[0], b[1], z1), (a[0], a[1], z1)]
            for a, b in zip(ring, nxt, strict=True)
        ]
        caps = [[(x, y, z) for x, y in ring] for z in (z0, z1)]
        ax.add_collection3d(
            Poly3DCollection(
                sides + caps,
                facecolor=_OBSTACLE_COLOUR,
                edgecolor="black",
                linewidths=0.2,
                alpha=0.25,
            ),
            autolim=False,  # the axes limits are the geofence's
        )


def _draw_obstacles_top(ax: Any, obstacles: Sequence[ConvexObstacle]) -> None:
    """Each obstacle's footprint, filled, with its id."""
    for q, obstacle in enumerate(obstacles):
        ring = _footprint(obstacle)
        ax.fill(
            ring[:, 0],
            ring[:, 1],
            facecolor=_OBSTACLE_COLOUR,
            edgecolor="black",
            lw=0.6,
            alpha=0.35,
            zorder=1,
            label="obstacles" if q == 0 else None,
        )
        cx, cy = ring.mean(axis=0)
        ax.text(cx, cy, obstacle.id, fontsize=6, ha="center", va="center", zorder=4)


def plot_obstacle_clearance(
    times_s: np.ndarray,
    positions_m: np.ndarray,
    obstacles: Sequence[ConvexObstacle],
    path: str | Path,
    title: str = "Distance to obstacles",
    ids: Sequence[str] | None = None,
    near_factor: float = 3.0,
) -> Path:
    """Each obstacle's closest vehicle distance over time, with its clearance line.

    One line per obstacle (the minimum over the vehicles of
    :meth:`~planner.obstacle_geometry.ConvexObstacle.distance`), drawn for every obstacle when
    there are at most 10, else only for those some vehicle comes within ``near_factor`` times
    their clearance; each distinct clearance is a red dashed line (labelled with its obstacles
    when they differ). The title names the vehicle (``ids``, else its index), the
    obstacle and the time of least margin.

    Raises
    ------
    ValueError
        No obstacles, or shapes disagree (``positions_m`` not ``(N, len(times_s), 3)``).
    """
    t = np.asarray(times_s, dtype=float)
    p = _check_positions(positions_m, len(t))
    if not obstacles:
        raise ValueError("obstacle clearance figure needs at least one obstacle")
    dist = np.stack([o.distance(p) for o in obstacles])  # (O, N, M)
    clearance = np.array([o.clearance_m for o in obstacles])
    closest = dist.min(axis=1)  # (O, M)
    margin = dist - clearance[:, None, None]
    o_w, i_w, m_w = (int(x) for x in np.unravel_index(int(np.argmin(margin)), margin.shape))
    near = closest.min(axis=1) < near_factor * np.maximum(clearance, 1e-9)
    shown = np.arange(len(obstacles)) if len(obstacles) <= 10 else np.flatnonzero(near)

    fig = new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    for c, o in enumerate(shown.tolist()):
        colour = f"C{c % 10}"
        ax.plot(t, closest[o], lw=1.0, color=colour, label=obstacles[o].id)
    levels = np.unique(clearance[shown])
    for r in levels.tolist():
        names = [obstacles[o].id for o in shown.tolist() if clearance[o] == r]
        which = "" if len(levels) == 1 else f" ({', '.join(names[:4])}{', …' * (len(names) > 4)})"
        ax.axhline(r, color="red", ls="--", lw=1.1, label=f"clearance r = {r:g} m{which}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("closest vehicle to the obstacle [m]")
    title += (
        f"\nleast margin {float(margin[o_w, i_w, m_w]):.3f} m: "
        f"{ids[i_w] if ids is not None else f'vehicle {i_w}'} to "
        f"{obstacles[o_w].id} at t = {t[m_w]:.2f} s"
    )
    if len(shown) < len(obstacles):
        title += f" ({len(shown)} of {len(obstacles)} obstacles shown)"
    ax.set_title(title, fontsize=9)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=1 + len(shown) // 8)
    fig.tight_layout()
    return save_png(fig, path)


def plot_trajectories(
    positions_m: np.ndarray,
    ids: Sequence[str],
    bounds: Bounds | tuple[ArrayLike, ArrayLike],
    path_3d: str | Path,
    path_top: str | Path,
    starts_m: np.ndarray | None = None,
    goals_m: np.ndarray | None = None,
    obstacles: Sequence[ConvexObstacle] = (),
) -> tuple[Path, Path]:
    """Trajectories in a 3-D view and a top view (x east, y north), paper Fig. 5 style.

    Parameters
    ----------
    positions_m : (N, K, 3) positions, ENU [m].
    ids : (N,) vehicle ids for the legend.
    bounds : geofence as a :class:`~planner.scenario.Bounds` or ``(min (3,), max (3,))`` [m].
    path_3d, path_top : PNG files to write.
    starts_m, goals_m : (N, 3) start (circle) and goal (star) markers [m]; default: the first and
        last trajectory points.
    obstacles : static obstacles, drawn as grey prisms (3-D) and footprints (top view).

    Returns
    -------
    ``(path_3d, path_top)`` written.

    Raises
    ------
    ValueError
        Shapes disagree.
    """
    p = _check_positions(positions_m)
    n = p.shape[0]
    if len(ids) != n:
        raise ValueError(f"ids has {len(ids)} entries for {n} vehicles")
    starts = p[:, 0] if starts_m is None else np.asarray(starts_m, dtype=float)
    goals = p[:, -1] if goals_m is None else np.asarray(goals_m, dtype=float)
    if starts.shape != (n, 3) or goals.shape != (n, 3):
        raise ValueError(f"starts_m and goals_m must have shape ({n}, 3)")
    lo, hi = _bounds_arrays(bounds)
    colours = [f"C{i % 10}" if n <= 10 else _tab20(i) for i in range(n)]

    fig = new_figure(7.5, 6.0)
    ax = fig.add_subplot(projection="3d")
    _draw_obstacles_3d(ax, obstacles)
    for i in range(n):
        ax.plot(p[i, :, 0], p[i, :, 1], p[i, :, 2], color=colours[i], lw=1.2, label=ids[i])
    ax.scatter(*starts.T, marker="o", color=colours, s=18, depthshade=False)
    ax.scatter(*goals.T, marker="*", color=colours, s=50, depthshade=False)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title("Trajectories (o start, * goal)", fontsize=10)
    ax.legend(fontsize=6, loc="upper left", ncol=1 + n // 8)
    out_3d = save_png(fig, path_3d)

    fig = new_figure(6.5, 6.0)
    ax = fig.add_subplot()
    _draw_obstacles_top(ax, obstacles)
    for i in range(n):
        ax.plot(p[i, :, 0], p[i, :, 1], color=colours[i], lw=1.2, label=ids[i])
    ax.scatter(starts[:, 0], starts[:, 1], marker="o", color=colours, s=18, zorder=3)
    ax.scatter(goals[:, 0], goals[:, 1], marker="*", color=colours, s=50, zorder=3)
    ax.plot(
        [lo[0], hi[0], hi[0], lo[0], lo[0]],
        [lo[1], lo[1], hi[1], hi[1], lo[1]],
        color="grey",
        ls=":",
        lw=1.0,
    )
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Top view (o start, * goal)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, loc="best", ncol=1 + n // 8)
    fig.tight_layout()
    out_top = save_png(fig, path_top)
    return out_3d, out_top


def _tab20(i: int) -> tuple[float, float, float, float]:
    from matplotlib import colormaps

    return colormaps["tab20"](i % 20)


def plot_plan(result: PlanResult, out_dir: str | Path) -> list[Path]:
    """All figures of a plan: ``distance.png`` (if ≥ 2 vehicles), ``convergence.png`` (if there is
    a history), ``trajectories_3d.png`` and ``trajectories_top.png`` (with the obstacles) and,
    if the scenario has obstacles, ``obstacle_clearance.png`` in ``out_dir``.

    Times are ``k·dt_s`` for the plan points k = 0..K−1 (the first point at t = 0); the
    obstacle clearance figure samples the continuous trajectories 10 times per step.

    Returns
    -------
    The PNG files written, in the order above.

    Raises
    ------
    ValueError
        The plan has no trajectories (e.g. MICP ended without an incumbent).
    """
    if not result.has_trajectories:
        raise ValueError(
            f"cannot plot plan of {result.scenario.name!r}: it has no trajectories "
            f"(method {result.method.value}, status {result.status.value})"
        )
    out = Path(out_dir)
    sc = result.scenario
    p = result.positions_m
    times = np.arange(p.shape[1], dtype=float) * sc.horizon.dt_s
    label = f"{sc.name}, {result.method.value}"
    obstacles = sc.convex_obstacles()
    written: list[Path] = []
    if sc.n_vehicles >= 2:
        written.append(
            plot_pairwise_distance(
                times,
                p,
                sc.separation_m,
                out / "distance.png",
                title=f"Pairwise distance — {label}",
                ids=sc.ids,
            )
        )
    if result.history:
        written.append(
            plot_convergence(result.history, out / "convergence.png", sc.planner.epsilon)
        )
    written.extend(
        plot_trajectories(
            p,
            sc.ids,
            sc.bounds_m,
            out / "trajectories_3d.png",
            out / "trajectories_top.png",
            starts_m=sc.starts_m,
            goals_m=sc.goals_m,
            obstacles=obstacles,
        )
    )
    if obstacles:
        fine = np.linspace(0.0, times[-1], (len(times) - 1) * _CLEARANCE_SAMPLES_PER_STEP + 1)
        written.append(
            plot_obstacle_clearance(
                fine,
                SwarmTrajectory.from_plan(result).state_at(fine)[0],
                obstacles,
                out / "obstacle_clearance.png",
                title=f"Distance to obstacles — {label}",
                ids=sc.ids,
            )
        )
    return written
