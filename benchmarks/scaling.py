"""Scaling benchmark: dcaswarm's penalty DCA against a naive DCA and cvxgrp's dccp.

For each congested scenario (:mod:`scenarios`: ``circle_swap`` and ``random_box``) and swarm
size this runs, each in its own subprocess (peak memory = that process's max RSS, or for
dcaswarm runs since 2026-12-20 the planning run's PSS over the process and its workers,
:mod:`memory`; wall-time cap, 8 GiB address-space limit, one BLAS thread):

* ``dcaswarm``        — default backend (Clarabel, lazy pairs), paper model;
* ``dcaswarm_cvxpy``  — ``backend: cvxpy, pairs: all``, paper model (N ≤ 15);
* ``naive``           — :mod:`naive_dca` (cvxpy problem rebuilt every iteration, all pairs);
* ``dccp``            — cvxgrp's ``dccp`` on ``‖p_i − p_j‖ ≥ d`` for all pairs and steps;
* ``dcaswarm_safe``   — dcaswarm's default model (zoh, intersample on: continuous-time safe)
  with ``coupling: joint`` (one SOCP over the swarm, the paper's subproblem);
* ``dcaswarm_split``  — the same model with ``coupling: split`` (group SOCPs joined by
  separating planes, two worker processes), also on the harder families
  (:data:`scenarios.HARD_FAMILIES`) and at 64 and 200 UAVs; each plan is then replayed in
  pybullet (``validate``, track mode) and the verdict recorded.

"Paper model" = forward Euler, separation at plan points only, no margin (comparable across
the first four methods). Naive and dccp run only up to 25 UAVs. Results go to
``benchmarks/results/scaling.{json,md,png}``.

Usage::

    python benchmarks/scaling.py [--quick] [--sizes 5 10 ...] [--families circle_swap ...]
                                 [--methods dcaswarm naive ...] [--out benchmarks/results]
                                 [--report-only]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import os
import platform
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
for _p in (str(REPO), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import scenarios  # noqa: E402
from memory import PssSampler  # noqa: E402
from split_report import split_section  # noqa: E402

from planner.scenario import PlannerOptions  # noqa: E402

log = logging.getLogger("scaling")

DEFAULT_OUT = HERE / "results"
ALL_SIZES = (5, 10, 15, 25, 50, 64, 100, 200)
METHODS = ("dcaswarm", "dcaswarm_cvxpy", "naive", "dccp", "dcaswarm_safe", "dcaswarm_split")
#: Sizes only the split mode runs at (the others' rows stop at 100 and skip 64).
SPLIT_ONLY_SIZES = (64, 200)
#: Largest N of the joint mode on the harder families (budget).
HARD_JOINT_MAX_N = 25
LABELS = {
    "dcaswarm": "dcaswarm (Clarabel, lazy pairs), paper model",
    "dcaswarm_cvxpy": "dcaswarm cvxpy backend, all pairs, paper model",
    "naive": "naive DCA (cvxpy rebuilt every iteration)",
    "dccp": "dccp (cvxgrp)",
    "dcaswarm_safe": "dcaswarm joint (continuous-safe)",
    "dcaswarm_split": "dcaswarm split (continuous-safe)",
}
SHORT = {
    "dcaswarm": "dcaswarm",
    "dcaswarm_cvxpy": "dcaswarm cvxpy",
    "naive": "naive",
    "dccp": "dccp",
    "dcaswarm_safe": "dcaswarm joint (continuous-safe)",
    "dcaswarm_split": "dcaswarm split (continuous-safe)",
}
#: Largest N each method runs at (larger sizes are reported as "not run: budget").
MAX_N = {
    "dcaswarm": 100,
    "dcaswarm_safe": 100,
    "dcaswarm_split": 10**9,
    "dcaswarm_cvxpy": 15,
    "naive": 25,
    "dccp": 25,
}
#: Wall-time cap per run [s].
CAP_S = {
    "dcaswarm": 300.0,
    "dcaswarm_safe": 300.0,
    "dcaswarm_split": 600.0,
    "dcaswarm_cvxpy": 300.0,
    "naive": 300.0,
    "dccp": 300.0,
}
#: Address-space limit of every worker [bytes] (the machine is shared; dccp OOMs at 25 UAVs).
MEMORY_LIMIT_B = 8 * 1024**3
#: ε of the stopping rule in every scaling scenario (the planner default; the paper's value).
EPSILON = PlannerOptions().epsilon
#: Extra time a worker gets past its cap to finish the iteration in flight and report.
GRACE_S = 60.0
#: Extra time a split run gets for its pybullet validation (200 vehicles: minutes).
VALIDATION_GRACE_S = 900.0
SEPARATION_TOL_M = 1e-6
PAPER_METHODS = ("dcaswarm", "dcaswarm_cvxpy", "naive", "dccp")
ALL_FAMILIES = scenarios.FAMILIES + scenarios.HARD_FAMILIES


# --------------------------------------------------------------------------------------------
# Worker side: one method on one scenario
# --------------------------------------------------------------------------------------------


def _scenario_for(family: str, n: int, method: str):
    from planner import scenario_from_dict

    model = "default" if method in ("dcaswarm_safe", "dcaswarm_split") else "paper"
    doc = scenarios.make(family, n, model=model)
    if method == "dcaswarm_cvxpy":
        doc["planner"] = {**doc["planner"], "backend": "cvxpy", "pairs": "all"}
    if method == "dcaswarm_safe":
        doc["planner"] = {**doc["planner"], "coupling": "joint"}
    if method == "dcaswarm_split":
        doc["planner"] = {**doc["planner"], "coupling": "split", "workers": SPLIT_WORKERS}
    return scenario_from_dict(doc)


#: Worker processes of the split rows (the machine's two cores).
SPLIT_WORKERS = 2


def _validate_split(res) -> dict[str, Any]:
    """Replay a split plan in pybullet (track mode, 20 Hz setpoints) and return the verdict."""
    from planner.trajectory import SwarmTrajectory
    from sim.validate import validate

    t0 = time.perf_counter()
    report = validate(res, SwarmTrajectory.from_plan(res).sample(20.0))
    return {
        "validation_passed": report.passed,
        "validation_failed": list(report.failed_checks),
        "validation_s": time.perf_counter() - t0,
    }


def _run_dcaswarm(sc, cap_s: float, validate: bool = False) -> dict[str, Any]:
    from planner import plan

    with PssSampler() as pss:
        res = plan(sc, time_limit_s=cap_s)
    info = res.solver_info.to_dict()
    obj = res.objective
    extra = _validate_split(res) if validate and res.trajectories else {}
    return {
        **extra,
        "coupling": info.get("coupling"),
        "workers": info.get("workers"),
        "status": res.status.value,
        "iterations": res.iterations,
        "wall_time_s": res.wall_time_s,
        "objective": None if obj is None else obj.total,
        "min_separation_m": res.min_separation_m,
        "min_separation_continuous_m": res.min_separation_continuous_m,
        "max_cut_rows": info.get("max_cut_rows"),
        "pair_steps": info.get("pair_steps"),
        "resolves": info.get("resolves"),
        "max_slack_m": info.get("max_slack_m", 0.0),
        "reason": info.get("reason"),
        "plan_peak_pss_mib": pss.peak_mib,
    }


def _run_naive(sc, cap_s: float) -> dict[str, Any]:
    from naive_dca import solve_naive

    return solve_naive(sc, time_limit_s=cap_s).to_dict()


def _run_dccp(sc) -> dict[str, Any]:
    import cvxpy as cp
    import numpy as np
    from dccp.problem import DCCP, DCCPSettings
    from naive_dca import fill_separations

    from planner.convex import build_convex_model
    from planner.cuts import straight_line_state
    from planner.dca import SLACK_TOL_M, initial_guess
    from planner.dynamics import objective_terms, pair_indices

    t0 = time.perf_counter()
    n, k = sc.n_vehicles, sc.horizon.steps
    model = build_convex_model(sc)
    pi, pj = pair_indices(n)
    steps = np.arange(k)
    rows_i = (pi[:, None] * k + steps[None, :]).ravel()
    rows_j = (pj[:, None] * k + steps[None, :]).ravel()
    # One vectorised DCCP constraint ‖p_ik − p_jk‖ ≥ d for every pair and plan point (faster
    # for dccp than one scalar constraint per pair-step: 0.9 s vs 14.6 s at 5 UAVs).
    sep = cp.norm(model.P[rows_i] - model.P[rows_j], 2, axis=1) >= sc.separation_m
    prob = cp.Problem(cp.Minimize(model.f0), [*model.constraints, sep])
    # Same straight-line initial point as the naive DCA (dcaswarm's `initial: straight`).
    p0 = initial_guess(sc)
    v0, f0 = straight_line_state(p0, sc.horizon.dt_s)
    model.P.value, model.V.value, model.F.value = (x.reshape(-1, 3) for x in (p0, v0, f0))
    settings = DCCPSettings(max_iter=200, tau_ini=1.0, mu=1.5, tau_max=1e4, ep=1e-3)
    solver = DCCP(prob, settings=settings, solver=cp.CLARABEL)
    solver()
    wall = time.perf_counter() - t0
    out: dict[str, Any] = {
        "iterations": solver.iter.k,
        "wall_time_s": wall,
        "pair_steps": len(rows_i),
        "dccp_status": prob.status,
    }
    var = solver.iter.prob.var_dict
    if var["p"].value is None:
        out["status"] = "solver_error"
        return out
    p, v, f = (np.asarray(var[name].value).reshape(n, k, 3) for name in ("p", "v", "f"))
    f = f.copy()
    f[:, -1] = 0.0
    slack = solver.iter.slack
    out["max_slack_m"] = float(slack)
    out["objective"] = objective_terms(sc, p, f).total
    fill_separations(out, sc, p, v, f)
    if prob.status == cp.OPTIMAL:
        feasible = out.get("min_separation_m", math.inf) >= sc.separation_m - SLACK_TOL_M
        out["status"] = "converged" if feasible else "infeasible"
    else:
        out["status"] = "max_iterations"
    return out


def worker(spec_json: str) -> int:
    """Run one job described by ``spec_json`` and write its result JSON to ``spec["out"]``."""
    spec = json.loads(spec_json)
    family, n, method = spec["family"], spec["n"], spec["method"]
    logging.getLogger().setLevel(logging.WARNING)
    result: dict[str, Any]
    try:
        sc = _scenario_for(family, n, method)
        if method in ("dcaswarm", "dcaswarm_safe", "dcaswarm_cvxpy", "dcaswarm_split"):
            result = _run_dcaswarm(sc, spec["cap_s"], validate=method == "dcaswarm_split")
        elif method == "naive":
            result = _run_naive(sc, spec["cap_s"])
        elif method == "dccp":
            result = _run_dccp(sc)
        else:
            raise ValueError(f"unknown method {method!r}")
    except MemoryError:
        result = {"status": "memory_limit", "reason": "MemoryError under the address-space cap"}
    except Exception as err:  # noqa: BLE001 - a benchmark records failures, it does not stop
        result = {"status": "error", "reason": f"{type(err).__name__}: {err}"[:500]}
    for key, val in list(result.items()):
        if isinstance(val, float) and not math.isfinite(val):
            result[key] = None
    # Worker processes of the split mode are children of this one: their peak adds up.
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    result["peak_mem_total_mib"] = (own + (result.get("workers") or 0) * kids) / 1024.0
    Path(spec["out"]).write_text(json.dumps(result), encoding="utf-8")
    return 0


# --------------------------------------------------------------------------------------------
# Parent side: scheduling, subprocesses, limits
# --------------------------------------------------------------------------------------------


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_B, MEMORY_LIMIT_B))


def run_job(family: str, n: int, method: str) -> dict[str, Any]:
    """Run one job in a subprocess; returns the worker's result plus process measurements."""
    cap = CAP_S[method]
    hard = cap + (0.0 if method == "dccp" else GRACE_S)
    if method == "dcaswarm_split":
        hard += VALIDATION_GRACE_S  # the pybullet replay after the plan
    with tempfile.TemporaryDirectory(prefix="scaling_") as tmp:
        out = Path(tmp) / "result.json"
        spec = {"family": family, "n": n, "method": method, "cap_s": cap, "out": str(out)}
        env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
            "PYTHONWARNINGS": "ignore",
        }
        t0 = time.perf_counter()
        proc = subprocess.Popen(  # noqa: S603 - our own script
            [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)],
            cwd=str(REPO),
            env=env,
            preexec_fn=_limit_memory,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        killed = False
        while True:
            pid, wstatus, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > hard:
                proc.kill()
                killed = True
                pid, wstatus, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.2)
        proc.returncode = os.waitstatus_to_exitcode(wstatus)
        stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        if proc.stderr:
            proc.stderr.close()
        elapsed = time.perf_counter() - t0
        rec: dict[str, Any] = {}
        if out.exists():
            rec = json.loads(out.read_text(encoding="utf-8"))
        elif killed:
            rec = {
                "status": "time_limit",
                "reason": f"killed at the {hard:.0f} s cap",
                "wall_time_s": None,
            }
        else:
            code = proc.returncode
            peak = usage.ru_maxrss / 1024.0
            why = "likely the 8 GiB memory limit" if peak > 0.7 * MEMORY_LIMIT_B / 1024**2 else ""
            rec = {
                "status": "memory_limit" if why else "crashed",
                "reason": f"exit {code} {why}; " + stderr.strip()[-300:],
            }
    rec.update(
        {
            "family": family,
            "n": n,
            "method": method,
            "label": LABELS[method],
            "cap_s": cap,
            "process_wall_s": elapsed,
            "peak_mem_mib": usage.ru_maxrss / 1024.0,  # ru_maxrss is KiB on Linux
        }
    )
    return rec


def plan_jobs(families: list[str], sizes: list[int], methods: list[str]) -> list[tuple]:
    """Jobs in run order: cheap ones first, naive/dccp at 25 UAVs last."""
    jobs = [(f, n, m) for n in sorted(sizes) for f in families for m in methods if _runs(f, n, m)]
    return sorted(jobs, key=lambda j: (j[1] >= 25 and j[2] in ("naive", "dccp"), j[1]))


def _runs(family: str, n: int, method: str) -> bool:
    """Whether ``method`` runs on ``family`` at ``n`` UAVs (the rest: budget or not planned)."""
    if family in scenarios.HARD_FAMILIES:
        if method == "dcaswarm_safe":
            return n <= HARD_JOINT_MAX_N
        return method == "dcaswarm_split"
    if n in SPLIT_ONLY_SIZES and method != "dcaswarm_split":
        return False
    return n <= MAX_N[method]


def skipped_jobs(families: list[str], sizes: list[int], methods: list[str]) -> list[dict]:
    """Placeholder records for method/size combinations not run for budget reasons."""
    return [
        {"family": f, "n": n, "method": m, "label": LABELS[m], "status": "not run: budget"}
        for n in sizes
        for f in families
        for m in methods
        if not _runs(f, n, m) and n > MAX_N[m]
    ]


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def _fmt(x: Any, spec: str = ".3g", dash: str = "—") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return dash
    return format(x, spec)


def _converged(r: dict | None) -> bool:
    return bool(r) and r.get("status") == "converged" and r.get("objective") is not None


def _index(runs: list[dict]) -> dict[tuple, dict]:
    return {(r["family"], r["n"], r["method"]): r for r in runs}


def _ratio(runs: dict, fam: str, n: int, other: str, base: str = "dcaswarm") -> float | None:
    a, b = runs.get((fam, n, other)), runs.get((fam, n, base))
    if not a or not b or not a.get("wall_time_s") or not b.get("wall_time_s"):
        return None
    return a["wall_time_s"] / b["wall_time_s"]


def _best_reference(runs: dict, fam: str, n: int) -> tuple[float | None, str | None]:
    best, who = None, None
    for m in ("naive", "dccp"):
        r = runs.get((fam, n, m))
        if _converged(r) and (best is None or r["objective"] < best):
            best, who = r["objective"], m
    return best, who


def _gap(runs: dict, fam: str, n: int, method: str = "dcaswarm") -> float | None:
    best, _ = _best_reference(runs, fam, n)
    r = runs.get((fam, n, method))
    if best is None or not _converged(r):
        return None
    return 100.0 * (r["objective"] - best) / best


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import cvxpy

    try:
        import dccp

        dccp_version = getattr(dccp, "__version__", None)
        if dccp_version is None:
            from dccp._version import __version__ as dccp_version
    except ImportError:
        dccp_version = None
    try:
        import clarabel

        clarabel_version = clarabel.__version__
    except (ImportError, AttributeError):
        clarabel_version = None
    return {
        "cores": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cvxpy": cvxpy.__version__,
        "clarabel": clarabel_version,
        "dccp": dccp_version,
    }


def _status_cell(r: dict) -> str:
    s = r.get("status", "?")
    if s == "time_limit":
        return f"time limit ({r.get('cap_s', 0):.0f} s)"
    return s


def _time_cell(r: dict) -> str:
    t = r.get("wall_time_s")
    if t is None and r.get("status") == "time_limit":
        return f"> {r.get('cap_s', 0):.0f}"
    return _fmt(t, ".2f")


def write_markdown(doc: dict[str, Any], path: Path) -> None:
    """The human-readable report of ``doc`` (the raw JSON)."""
    runs = doc["runs"]
    idx = _index(runs)
    families = [f for f in ALL_FAMILIES if any(r["family"] == f for r in runs)]
    sizes = sorted({r["n"] for r in runs})
    mach = doc["machine"]
    lines = [
        "# Scaling benchmark: dcaswarm vs. naive DCA vs. dccp",
        "",
        f"Generated {doc['date']} by `benchmarks/scaling.py`"
        f"{' --quick' if doc.get('quick') else ''}.",
        f"Machine: {mach['cores']} cores ({mach['cpu']}), shared with other work; "
        f"Python {mach['python']}, cvxpy {mach['cvxpy']}, Clarabel {mach['clarabel']}, "
        f"dccp {mach['dccp']}; {mach['platform']}.",
        *_other_machines(runs, mach["cpu"]),
        "",
        "Each run is a separate subprocess (one BLAS thread, 8 GiB address-space cap); peak "
        "memory is that process's max RSS (it includes ~100–200 MiB of Python/cvxpy imports), "
        "or, in rows measured with it (so far the 200-UAV split rows), the planning run's "
        "proportional set size summed over the process and its workers (`benchmarks/memory.py`). "
        "Time is the method's own wall time (problem building + all solves), not process "
        "start-up. Caps: 300 s per run (dcaswarm stops after the iteration that passes it). "
        "Naive and "
        "dccp are not run above 25 UAVs, the cvxpy backend not above 15 (budget).",
        "",
        "**Paper model** (rows dcaswarm, dcaswarm cvxpy, naive, dccp): forward-Euler dynamics, "
        "separation d = 5 m at the K plan points only, no margin; m = 1 kg, v_max = 5 m/s, "
        "F_max = 2 N, ρ^f = 1, a = 0.01; τ0 = 1, μ = 1.5, τ_max = 1e4, ε = 1e-3. naive and "
        "dccp ramp τ every iteration from the straight-line initial point (the paper); the "
        "dcaswarm rows use dcaswarm's defaults `schedule: adaptive` (τ_max once the slack is "
        "zero, extrapolated tail) and `initial: repulsion` (warm start), so they may reach "
        "another local optimum. dccp uses its own stopping rule (|Δcost| ≤ ep, slack ≤ "
        "1e-3). **dcaswarm default (continuous-safe)**: zero-order hold and intersample cuts, "
        "a different (safer) problem, so its objective is not compared.",
        "",
        "Objectives are recomputed from each method's trajectories with "
        "`planner.dynamics.objective_terms`. *Min sep.* is the continuous-time minimum "
        "distance (`planner.trajectory.continuous_min_separation`) under each row's own "
        "dynamics model; paper-model plans only guarantee d at plan points, so values < 5 m "
        "there are expected. *Cut rows* = the largest number of pair-steps dcaswarm kept in a "
        "subproblem vs. all pair-steps.",
        "",
    ]
    for fam in families:
        lines += [f"## {fam}", ""]
        fam_sizes = [n for n in sizes if any(r["family"] == fam and r["n"] == n for r in runs)]
        info = {r["n"]: r.get("scenario") for r in runs if r["family"] == fam and r.get("scenario")}
        if info:
            lines += [
                "| N | K | ΔT [s] | box half-width [m] | straight-line conflicts |",
                "|---:|---:|---:|---:|---:|",
            ]
            for n in fam_sizes:
                s = info.get(n)
                if s:
                    lines.append(
                        f"| {n} | {s['steps']} | {s['dt_s']:g} | {s['half_width_m']:.1f}"
                        f" | {s['conflicts']} |"
                    )
            lines.append("")
        lines += [
            "| N | method | status | time [s] | iters | objective | gap vs best ref [%] "
            "| min sep. [m] | peak mem [MiB] | cut rows / pair-steps |",
            "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for n in fam_sizes:
            for m in METHODS:
                r = idx.get((fam, n, m))
                if r is None:
                    continue
                if r["status"] == "not run: budget":
                    lines.append(f"| {n} | {SHORT[m]} | not run: budget | | | | | | | |")
                    continue
                gap = _gap(idx, fam, n, m) if m in ("dcaswarm", "dcaswarm_cvxpy") else None
                cuts = ""
                if r.get("max_cut_rows") is not None and r.get("pair_steps"):
                    cuts = f"{r['max_cut_rows']} / {r['pair_steps']}"
                elif r.get("pair_steps"):
                    cuts = f"{r['pair_steps']} / {r['pair_steps']}"
                lines.append(
                    f"| {n} | {SHORT[m]} | {_status_cell(r)} | {_time_cell(r)} | "
                    f"{_fmt(r.get('iterations'), 'd')} | {_fmt(r.get('objective'), '.2f')} | "
                    f"{_fmt(gap, '+.3f', '')} | {_fmt(r.get('min_separation_continuous_m'), '.3f')}"
                    f" | {_fmt(_peak(r), '.0f')} | {cuts} |"
                )
        lines += [
            "",
            f"Time ratios ({fam}, same run; > 1 means dcaswarm is faster):",
            "",
            "| N | naive / dcaswarm | dccp / dcaswarm | cvxpy backend / dcaswarm "
            "| best reference | objective gap [%] |",
            "|---:|---:|---:|---:|---|---:|",
        ]
        for n in fam_sizes:
            if n > 25:
                continue
            rn, rd, rc = (_ratio(idx, fam, n, m) for m in ("naive", "dccp", "dcaswarm_cvxpy"))
            _, who = _best_reference(idx, fam, n)
            lines.append(
                f"| {n} | {_ratio_cell(idx, fam, n, 'naive', rn)} | "
                f"{_ratio_cell(idx, fam, n, 'dccp', rd)} | {_fmt(rc, '.1f')} | "
                f"{who or '—'} | {_fmt(_gap(idx, fam, n), '+.3f')} |"
            )
        lines.append("")
    lines += split_section(idx, families, _peak)
    lines += (
        ["## Targets", ""]
        + _targets(idx, families)
        + [
            "",
            "Times on this shared machine vary by up to a third between runs of the same plan. "
            "Why the missed targets are missed, with per-iteration traces: README, *Performance*.",
            "",
        ]
    )
    odd = doc.get("notes") or []
    if odd:
        lines += ["## Notes", ""] + [f"- {x}" for x in odd] + [""]
    path.write_text("\n".join(lines), encoding="utf-8")


def _other_machines(runs: list[dict], cpu: str) -> list[str]:
    """A line per later run on another CPU (``--append``), naming the rows it re-measured."""
    later: dict[tuple[str, str], list[str]] = {}
    for r in runs:
        if r.get("cpu") not in (None, cpu):
            label = f"{r['family']} {r['n']} {SHORT[r['method']]}"
            later.setdefault((r["run_date"], r["cpu"]), []).append(label)
    return [
        f"Re-measured {date} on another machine ({other}), times not comparable with the "
        f"other rows': {', '.join(labels)}."
        for (date, other), labels in sorted(later.items())
    ]


def _peak(r: dict) -> float | None:
    """Peak memory [MiB]: the planning run's PSS with its worker processes where sampled
    (:mod:`memory`), else the process's max RSS plus its workers' (an upper bound)."""
    return r.get("plan_peak_pss_mib") or r.get("peak_mem_total_mib") or r.get("peak_mem_mib")


def _ratio_cell(idx: dict, fam: str, n: int, method: str, ratio: float | None) -> str:
    r = idx.get((fam, n, method))
    if r is None:
        return "—"
    if r["status"] == "time_limit":
        base = idx.get((fam, n, "dcaswarm"))
        if base and base.get("wall_time_s"):
            return f"> {r['cap_s'] / base['wall_time_s']:.1f} (time limit)"
        return "time limit"
    if r["status"] in ("memory_limit", "crashed", "error", "solver_error"):
        return r["status"]
    cell = _fmt(ratio, ".1f")
    return cell if r["status"] == "converged" else f"{cell} ({r['status']})"


def _targets(idx: dict, families: list[str]) -> list[str]:
    out: list[str] = []

    def met(ok: bool | None) -> str:
        return "n/a" if ok is None else ("**met**" if ok else "**not met**")

    # 1. speed at 15 UAVs
    for fam in families:
        base = idx.get((fam, 15, "dcaswarm"))
        if not base:
            continue
        for other, want in (("naive", 50.0), ("dccp", 20.0)):
            r = idx.get((fam, 15, other))
            if not r or not base.get("wall_time_s"):
                out.append(f"- 15 UAVs, {fam}: ≥ {want:.0f}× faster than {other}: n/a (not run)")
                continue
            t_other = r.get("wall_time_s") or r.get("cap_s")
            ratio = t_other / base["wall_time_s"]
            lower = "" if r.get("wall_time_s") else "at least "
            out.append(
                f"- 15 UAVs, {fam}: ≥ {want:.0f}× faster than {other}: {met(ratio >= want)} — "
                f"{lower}{ratio:.1f}× ({t_other:.1f} s vs {base['wall_time_s']:.2f} s"
                f"{'' if r['status'] == 'converged' else ', ' + other + ' ' + r['status']})"
            )
    # 2. 100 UAVs
    for fam in families:
        for m in ("dcaswarm_safe", "dcaswarm"):
            r = idx.get((fam, 100, m))
            if not r:
                continue
            sep = r.get("min_separation_continuous_m")
            safe = sep is not None and sep >= 5.0 - SEPARATION_TOL_M
            conv = r.get("status") == "converged"
            t = r.get("wall_time_s")
            mem = r.get("peak_mem_mib")
            ok = conv and safe and t is not None and t < 60.0 and mem is not None and mem < 2048
            tag = (
                ""
                if m == "dcaswarm_safe"
                else " (paper model, for information: not safe between plan points by design)"
            )
            its = r.get("iterations")
            per = f" ({t / its:.1f} s per iteration)" if t and its else ""
            out.append(
                f"- 100 UAVs K=40, {fam}, {SHORT[m]}{tag}: converged, continuous-safe, < 60 s, "
                f"< 2 GiB: {met(ok) if m == 'dcaswarm_safe' else '—'} — status {r['status']}, "
                f"min sep. {_fmt(sep, '.3f')} m, {_fmt(t, '.1f')} s, "
                f"{_fmt(mem, '.0f')} MiB, {_fmt(its, 'd')} iterations{per}"
            )
    # 3. objective gap
    gaps = [(fam, n, _gap(idx, fam, n)) for fam in families for n in (5, 10, 15, 25)]
    gaps = [g for g in gaps if g[2] is not None]
    if gaps:
        worst = max(gaps, key=lambda g: g[2])
        listing = ", ".join(f"{f} N={n}: {g:+.3f} %" for f, n, g in gaps)
        out.append(
            f"- objective ≤ 1 % above the better of naive/dccp: {met(worst[2] <= 1.0)} — "
            f"worst {worst[2]:+.3f} % ({worst[0]} N={worst[1]}); {listing}"
        )
    else:
        out.append("- objective ≤ 1 % above the better of naive/dccp: n/a (no comparison)")
    # 4. iterations
    its = [
        (fam, n, m, r.get("iterations"), r.get("objective"))
        for (fam, n, m), r in idx.items()
        if m in ("dcaswarm", "dcaswarm_safe") and r.get("iterations") is not None
    ]
    if its:
        worst = max(its, key=lambda x: x[3])
        # The stopping rule's ε is absolute: say what it is relative to each row's objective.
        over = [
            f"{f} N={n} {SHORT[m]}: {i}"
            + (f" (ε = {EPSILON / obj:.1e} of its objective)" if obj else "")
            for f, n, m, i, obj in its
            if i > 40
        ]
        out.append(
            f"- iterations ≤ 40 (dcaswarm, both models): {met(not over)} — max "
            f"{worst[3]} ({worst[0]} N={worst[1]} {SHORT[worst[2]]})"
            + (f"; over 40: {', '.join(over)}" if over else "")
        )
    return out


def write_plot(doc: dict[str, Any], path: Path) -> None:
    """Time vs N (log y), one line per method, one panel per family."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in doc["runs"] if r.get("status") != "not run: budget"]
    families = [f for f in ALL_FAMILIES if any(r["family"] == f for r in runs)]
    fig, axes = plt.subplots(1, len(families), figsize=(6.0 * len(families), 4.5), squeeze=False)
    for ax, fam in zip(axes[0], families, strict=True):
        for m in METHODS:
            rs = sorted(
                (r for r in runs if r["family"] == fam and r["method"] == m), key=lambda r: r["n"]
            )
            pts = [(r["n"], r.get("wall_time_s") or r.get("cap_s"), r["status"]) for r in rs]
            pts = [p for p in pts if p[1]]
            if not pts:
                continue
            line = ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=SHORT[m])
            bad = [p for p in pts if p[2] != "converged"]
            if bad:
                ax.plot(
                    [p[0] for p in bad],
                    [p[1] for p in bad],
                    "x",
                    ms=11,
                    mew=2,
                    color=line[0].get_color(),
                )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("UAVs N")
        ax.set_ylabel("wall time [s]")
        ax.set_title(f"{fam} (x = not converged / capped)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _scenario_info(family: str, n: int) -> dict[str, Any]:
    doc = scenarios.make(family, n)
    return {
        "steps": doc["horizon"]["steps"],
        "dt_s": doc["horizon"]["dt_s"],
        "half_width_m": doc["bounds_m"]["max"][0],
        "conflicts": scenarios.conflicts_of(doc),
    }


def _notes(runs: list[dict]) -> list[str]:
    notes = []
    for r in runs:
        if r.get("status") not in ("converged", "not run: budget"):
            notes.append(
                f"{r['family']} N={r['n']} {SHORT[r['method']]}: {r['status']}"
                + (f" — {r['reason']}" if r.get("reason") else "")
            )
    return notes


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="sizes 5 and 10, circle_swap only")
    ap.add_argument("--sizes", type=int, nargs="+", help=f"swarm sizes (default {ALL_SIZES})")
    ap.add_argument("--families", nargs="+", choices=ALL_FAMILIES)
    ap.add_argument("--methods", nargs="+", choices=METHODS)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite scaling.md/.png from an existing scaling.json",
    )
    ap.add_argument(
        "--append",
        action="store_true",
        help="merge these runs into the existing scaling.json (same family, N and method replaced)",
    )
    ap.add_argument("--cap", type=float, help="wall-time cap per run [s] for every method")
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.worker)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    json_path, md_path, png_path = (args.out / f"scaling.{x}" for x in ("json", "md", "png"))
    if args.cap is not None:
        CAP_S.update(dict.fromkeys(CAP_S, args.cap))
    if args.report_only:
        doc = json.loads(json_path.read_text(encoding="utf-8"))
    else:
        sizes = args.sizes or ([5, 10] if args.quick else list(ALL_SIZES))
        families = args.families or (["circle_swap"] if args.quick else list(scenarios.FAMILIES))
        methods = args.methods or list(METHODS)
        doc = {
            "date": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            "machine": _machine(),
            "quick": args.quick,
            "sizes": sizes,
            "families": families,
            "methods": methods,
            "runs": skipped_jobs(families, sizes, methods),
        }
        new_date, cpu = doc["date"], doc["machine"]["cpu"]
        if args.append and json_path.exists():
            old = json.loads(json_path.read_text(encoding="utf-8"))
            new_keys = {(f, n, m) for f in families for n in sizes for m in methods}
            kept = [r for r in old["runs"] if (r["family"], r["n"], r["method"]) not in new_keys]
            doc = {
                **old,
                "runs": kept + doc["runs"],
                "appended": [*old.get("appended", []), doc["date"]],
            }
        info = {(f, n): _scenario_info(f, n) for f in families for n in sizes}
        jobs = plan_jobs(families, sizes, methods)
        t_start = time.perf_counter()
        for q, (fam, n, m) in enumerate(jobs, 1):
            log.info("[%d/%d] %s N=%d %s ...", q, len(jobs), fam, n, m)
            rec = run_job(fam, n, m)
            rec["scenario"] = info[(fam, n)]
            rec["run_date"], rec["cpu"] = new_date, cpu
            log.info(
                "    %s in %s s, %s it, objective %s, %.0f MiB",
                rec.get("status"),
                _fmt(rec.get("wall_time_s"), ".2f"),
                rec.get("iterations"),
                _fmt(rec.get("objective"), ".3f"),
                rec.get("peak_mem_mib", 0.0),
            )
            doc["runs"].append(rec)
            doc["elapsed_s"] = time.perf_counter() - t_start
            json_path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        order = {m: q for q, m in enumerate(METHODS)}
        doc["runs"].sort(key=lambda r: (r["family"], r["n"], order[r["method"]]))
    doc["notes"] = _notes(doc["runs"])
    json_path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    write_markdown(doc, md_path)
    write_plot(doc, png_path)
    print(md_path)
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.exit(main())
