"""The split-coupling section of the scaling report: joint vs. split, growth fit, targets.

Reads the runs of :mod:`scaling` (``dcaswarm_safe`` = joint coupling, ``dcaswarm_split`` =
split coupling, both on dcaswarm's continuous-safe default model) and writes Markdown lines:
a side-by-side table per family, the fit ``time ∝ N^α`` over N = 25…200 per family, and the
targets of the split mode judged on this run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

JOINT, SPLIT = "dcaswarm_safe", "dcaswarm_split"
SEPARATION_M = 5.0
SEPARATION_TOL_M = 1e-6
#: Quality target: split objective within this many per cent of the joint mode (N ≤ 50).
QUALITY_PCT = 3.0
#: Time targets [s] per N (K = 40 from 64 UAVs on), and the memory target at 200 [MiB].
TIME_TARGETS_S = {64: 20.0, 100: 60.0, 200: 300.0}
MEMORY_TARGET_MIB = 2048.0
#: Largest acceptable growth exponent α.
ALPHA_TARGET = 1.5
FIT_RANGE = (25, 200)


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, spec)


def _ok(r: dict | None) -> bool:
    return bool(r) and r.get("status") == "converged" and r.get("objective") is not None


def _safe(r: dict) -> bool:
    sep = r.get("min_separation_continuous_m")
    return sep is not None and sep >= SEPARATION_M - SEPARATION_TOL_M


def gap_pct(idx: dict, fam: str, n: int) -> float | None:
    """Split objective above the joint one [%], where both converged."""
    j, s = idx.get((fam, n, JOINT)), idx.get((fam, n, SPLIT))
    if not (_ok(j) and _ok(s)):
        return None
    return 100.0 * (s["objective"] - j["objective"]) / j["objective"]


def growth_exponent(idx: dict, fam: str) -> tuple[float | None, list[int]]:
    """Least-squares α of ``log t = α log N + c`` over the converged split rows in range."""
    pts = [
        (n, r["wall_time_s"])
        for (f, n, m), r in idx.items()
        if f == fam and m == SPLIT and FIT_RANGE[0] <= n <= FIT_RANGE[1] and _ok(r)
    ]
    pts.sort()
    if len(pts) < 2:
        return None, [n for n, _ in pts]
    x = np.log([n for n, _ in pts])
    y = np.log([t for _, t in pts])
    alpha = float(np.polyfit(x, y, 1)[0])
    return alpha, [n for n, _ in pts]


def split_section(
    idx: dict, families: list[str], peak: Callable[[dict], float | None]
) -> list[str]:
    """Markdown lines: per-family joint/split table, exponent fits and the split targets."""
    if not any(m == SPLIT for (_, _, m) in idx):
        return []
    lines = [
        "## Split coupling vs. joint coupling (continuous-safe default model)",
        "",
        "Same scenarios, same run. *Joint*: `coupling: joint` (one SOCP per DCA iteration). "
        "*Split*: `coupling: split` (group SOCPs of ≤ 8, then ≤ 16 vehicles, joined by "
        "separating planes; 2 worker processes). *Gap* = split objective above joint. "
        "*Validate*: the split plan replayed in pybullet (track mode, 20 Hz). Peak memory: "
        "the planning run's proportional set size (PSS) with its worker processes, sampled "
        "every 0.2 s while it plans (shared pages counted once; validation excluded), where "
        "recorded; rows without it show the max RSS of the job plus workers × the largest "
        "worker's, an upper bound.",
        "",
    ]
    for fam in families:
        rows = sorted({n for (f, n, m) in idx if f == fam and m == SPLIT})
        if not rows:
            continue
        lines += [
            f"### {fam}",
            "",
            "| N | joint status | joint [s] | split status | split [s] | iters | speed-up "
            "| gap [%] | min sep. [m] | validate | peak mem [MiB] |",
            "|---:|---|---:|---|---:|---:|---:|---:|---:|---|---:|",
        ]
        for n in rows:
            j, s = idx.get((fam, n, JOINT)), idx[(fam, n, SPLIT)]
            jt, st = (j or {}).get("wall_time_s"), s.get("wall_time_s")
            speed = jt / st if jt and st and _ok(j) else None
            valid = s.get("validation_passed")
            verdict = "—" if valid is None else ("passed" if valid else "FAILED")
            lines.append(
                f"| {n} | {(j or {}).get('status', 'not run')} | {_fmt(jt, '.2f')} | "
                f"{s.get('status')} | {_fmt(st, '.2f')} | {s.get('iterations', '—')} | "
                f"{_fmt(speed, '.1f')} | {_fmt(gap_pct(idx, fam, n), '+.2f')} | "
                f"{_fmt(s.get('min_separation_continuous_m'), '.4f')} | {verdict} | "
                f"{_fmt(peak(s), '.0f')} |"
            )
        alpha, ns = growth_exponent(idx, fam)
        lines += [
            "",
            f"Growth fit (split, N = {', '.join(map(str, ns)) or '—'}): time ∝ N^α with "
            f"α = {_fmt(alpha, '.2f')}.",
            "",
        ]
    lines += ["### Split-mode targets", ""] + split_targets(idx, families, peak) + [""]
    return lines


def _met(ok: bool | None) -> str:
    return "n/a" if ok is None else ("**met**" if ok else "**not met**")


def split_targets(
    idx: dict, families: list[str], peak: Callable[[dict], float | None]
) -> list[str]:
    """One line per target of the split mode, judged on this run."""
    out: list[str] = []
    base = [f for f in ("circle_swap", "random_box") if f in families]
    for n, limit in TIME_TARGETS_S.items():
        for fam in base:
            r = idx.get((fam, n, SPLIT))
            if r is None:
                continue
            t = r.get("wall_time_s")
            ok = _ok(r) and _safe(r) and t is not None and t < limit
            out.append(
                f"- {n} UAVs K=40, {fam}: converged, continuous-safe, < {limit:.0f} s: "
                f"{_met(ok)} — {r.get('status')}, {_fmt(t, '.1f')} s, min sep. "
                f"{_fmt(r.get('min_separation_continuous_m'), '.4f')} m"
            )
    at200 = [idx[k] for k in idx if k[1] == 200 and k[2] == SPLIT]
    if at200:
        worst = max((peak(r) or 0.0) for r in at200)
        out.append(
            f"- peak memory < 2 GiB at 200 UAVs: {_met(worst < MEMORY_TARGET_MIB)} — worst "
            f"{worst:.0f} MiB"
        )
    for fam in families:
        alpha, ns = growth_exponent(idx, fam)
        if alpha is not None:
            out.append(
                f"- growth α ≤ {ALPHA_TARGET} ({fam}, N = {ns[0]}…{ns[-1]}): "
                f"{_met(alpha <= ALPHA_TARGET)} — α = {alpha:.2f}"
            )
    gaps = [
        (f, n, g)
        for (f, n, m) in idx
        if m == SPLIT and n <= 50 and (g := gap_pct(idx, f, n)) is not None
    ]
    if gaps:
        worst_gap = max(gaps, key=lambda g: g[2])
        listing = ", ".join(f"{f} N={n}: {g:+.2f} %" for f, n, g in sorted(gaps))
        out.append(
            f"- objective within {QUALITY_PCT:.0f} % of joint (N ≤ 50, both converged): "
            f"{_met(worst_gap[2] <= QUALITY_PCT)} — worst {worst_gap[2]:+.2f} % "
            f"({worst_gap[0]} N={worst_gap[1]}); {listing}"
        )
    split_rows = [r for (f, n, m), r in idx.items() if m == SPLIT]
    bad = [
        f"{r['family']} N={r['n']} ({r.get('status')})"
        for r in split_rows
        if not (_ok(r) and _safe(r) and r.get("validation_passed"))
    ]
    out.append(
        f"- every split plan converged, continuous minimum ≥ d, passes validate: "
        f"{_met(not bad)} — {len(split_rows) - len(bad)} of {len(split_rows)}"
        + (f"; not: {', '.join(bad)}" if bad else "")
    )
    return out
