"""Continuous-time trajectories between plan points, setpoint streams, and their hash.

Continuous model, per vehicle, on step k (``t = t_k + σ``, ``0 ≤ σ ≤ ΔT``, ``t_k = k·ΔT``):

* ``zoh``: exact double-integrator motion under the step's constant force ``f_k``:
  ``p(t) = p_k + σ v_k + σ²/(2m) f_k``, ``v(t) = v_k + σ/m f_k``, ``a(t) = f_k/m``.
  It passes exactly through every plan point.
* ``euler``: what the paper's eq. (5) implies: ``p_{k+1} = p_k + ΔT v_k`` is a straight segment
  flown at the constant velocity ``v_k``, so ``p(t) = p_k + σ v_k``, ``v(t) = v_k``,
  ``a(t) = 0``; the force acts as an impulse ``ΔT f_k/m`` at the end of the step (a velocity
  jump at each plan point). This is the model the plan's own constraints describe; real
  physics under a held force differs from it (see the pybullet ``forces`` replay).

Arrays: ``(N, M, 3)`` positions [m] / velocities [m/s] / accelerations [m/s²], ENU.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from planner.dynamics import pair_indices
from planner.errors import OptionError
from planner.plan import PlanResult
from planner.scenario import Discretization

#: Setpoint rates accepted by :meth:`SwarmTrajectory.sample` [Hz].
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 400.0
DEFAULT_RATE_HZ = 20.0
#: Sub-samples per step used to bracket the continuous closest approach before refining it.
BRACKET_SAMPLES = 32


@dataclass(frozen=True)
class SetpointStream:
    """What one vehicle is told to do, sample by sample, in the plan's ENU frame."""

    vehicle_id: str
    """Vehicle id from the scenario."""
    rate_hz: float
    """Nominal sample rate [Hz]."""
    t_s: np.ndarray
    """(M,) sample times from 0 to (K−1)·ΔT inclusive [s]."""
    position_m: np.ndarray
    """(M, 3) position setpoints, ENU [m]."""
    velocity_m_s: np.ndarray
    """(M, 3) velocity setpoints, ENU [m/s]."""
    acceleration_m_s2: np.ndarray
    """(M, 3) acceleration feed-forward, ENU [m/s²]."""


def sample_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """(M,) times ``0, 1/rate, …`` up to and including ``duration_s`` [s]."""
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise OptionError(
            "rate_hz", f"{rate_hz:g} Hz outside {MIN_RATE_HZ:g}–{MAX_RATE_HZ:g} Hz"
        )
    n = int(np.floor(duration_s * rate_hz + 1e-9))
    t = np.arange(n + 1) / rate_hz
    if duration_s - t[-1] > 1e-9:
        t = np.append(t, duration_s)
    t[-1] = min(t[-1], duration_s)
    return t


class SwarmTrajectory:
    """The continuous-time trajectories of every vehicle of a plan."""

    def __init__(
        self,
        ids: list[str],
        dt_s: float,
        discretization: Discretization,
        positions_m: np.ndarray,
        velocities_m_s: np.ndarray,
        forces_n: np.ndarray,
        masses_kg: np.ndarray,
    ) -> None:
        """Args are the plan's ``(N, K, 3)`` states, ``(N,)`` masses and step length."""
        self.ids = list(ids)
        self.dt_s = float(dt_s)
        self.discretization = discretization
        self.p = np.asarray(positions_m, dtype=float)
        self.v = np.asarray(velocities_m_s, dtype=float)
        acc = np.asarray(forces_n, dtype=float) / np.asarray(masses_kg, dtype=float)[:, None, None]
        self.a = acc if discretization is Discretization.ZOH else np.zeros_like(acc)
        self.steps = self.p.shape[1]

    @classmethod
    def from_plan(cls, plan: PlanResult) -> SwarmTrajectory:
        """The continuous trajectories of ``plan`` (which must have trajectories)."""
        sc = plan.scenario
        return cls(
            sc.ids,
            sc.horizon.dt_s,
            sc.discretization,
            plan.positions_m,
            plan.velocities_m_s,
            plan.forces_n,
            sc.mass_kg,
        )

    @property
    def duration_s(self) -> float:
        """(K − 1)·ΔT [s]."""
        return (self.steps - 1) * self.dt_s

    def state_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at times ``t_s`` (M,) in [0, duration].

        Returns:
            Three ``(N, M, 3)`` arrays. At a plan point the state of the step that starts there
            is returned (the last point belongs to the last step's end).
        """
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        k = np.minimum(np.floor(t / self.dt_s + 1e-12).astype(int), self.steps - 2)
        sigma = (t - k * self.dt_s)[None, :, None]
        p0, v0, a0 = self.p[:, k], self.v[:, k], self.a[:, k]
        pos = p0 + sigma * v0 + 0.5 * sigma**2 * a0
        vel = v0 + sigma * a0
        acc = a0.copy()
        end = t >= self.duration_s
        if np.any(end):  # the final point: exactly the plan's goal state, at rest force
            pos[:, end] = self.p[:, -1:, :]
            vel[:, end] = self.v[:, -1:, :]
            acc[:, end] = 0.0
        return pos, vel, acc

    def sample(self, rate_hz: float = DEFAULT_RATE_HZ) -> tuple[SetpointStream, ...]:
        """Per-vehicle setpoint streams at ``rate_hz`` (1–400 Hz), t = 0 … (K−1)·ΔT."""
        t = sample_times(self.duration_s, rate_hz)
        pos, vel, acc = self.state_at(t)
        return tuple(
            SetpointStream(
                vehicle_id=vid,
                rate_hz=float(rate_hz),
                t_s=t,
                position_m=pos[i],
                velocity_m_s=vel[i],
                acceleration_m_s2=acc[i],
            )
            for i, vid in enumerate(self.ids)
        )

    def step_coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p_k, v_k, a_k/2)``, each ``(N, K−1, 3)``: position on step k is p + σv + σ²·a/2."""
        return self.p[:, :-1], self.v[:, :-1], 0.5 * self.a[:, :-1]


@dataclass(frozen=True)
class IntervalApproach:
    """Closest approach of each pair on each step, over continuous time."""

    i: np.ndarray
    """(Q,) first vehicle index."""
    j: np.ndarray
    """(Q,) second vehicle index, ``j > i``."""
    k: np.ndarray
    """(Q,) step index 0..K−2 (the step from plan point k to k+1)."""
    sigma_s: np.ndarray
    """(Q,) time into the step of the closest approach [s]."""
    distance_m: np.ndarray
    """(Q,) the closest distance [m]."""


def interval_closest_approach(
    traj: SwarmTrajectory,
    pairs: tuple[np.ndarray, np.ndarray] | None = None,
    chunk_pairs: int = 2048,
) -> IntervalApproach:
    """Exact minimum distance of every pair on every step of the continuous trajectories.

    On a step the separation ``Δ(σ) = Δp + σ Δv + σ² Δa/2`` is a polynomial, so
    ``‖Δ(σ)‖²`` is a quartic; it is bracketed on ``BRACKET_SAMPLES`` sub-samples and the
    bracket refined by Newton steps on its derivative, which gives the true minimum to
    ~1e-12 m — safe for setpoints sampled at any rate.
    """
    n = traj.p.shape[0]
    pi, pj = pair_indices(n) if pairs is None else pairs
    p, v, h = traj.step_coefficients()
    steps = p.shape[1]
    dt = traj.dt_s
    grid = np.linspace(0.0, dt, BRACKET_SAMPLES + 1)
    out_sigma, out_dist = [], []
    for start in range(0, len(pi), chunk_pairs):
        ii, jj = pi[start : start + chunk_pairs], pj[start : start + chunk_pairs]
        dp, dv, dh = p[ii] - p[jj], v[ii] - v[jj], h[ii] - h[jj]  # (Q, K-1, 3)
        g = grid[None, None, :, None]
        dist = np.linalg.norm(dp[..., None, :] + g * dv[..., None, :] + g**2 * dh[..., None, :],
                              axis=-1)
        best = np.argmin(dist, axis=-1)
        sigma = grid[best]
        # Newton refinement of d/dσ ‖Δ‖² = 0 inside the bracket [σ−h, σ+h].
        lo = np.maximum(sigma - dt / BRACKET_SAMPLES, 0.0)
        hi = np.minimum(sigma + dt / BRACKET_SAMPLES, dt)
        for _ in range(8):
            s = sigma[..., None]
            delta = dp + s * dv + s**2 * dh
            ddelta = dv + 2 * s * dh
            grad = 2 * np.sum(delta * ddelta, axis=-1)
            hess = 2 * np.sum(ddelta * ddelta + delta * 2 * dh, axis=-1)
            step = np.where(hess > 1e-15, grad / np.where(hess > 1e-15, hess, 1.0), 0.0)
            sigma = np.clip(sigma - step, lo, hi)
        s = sigma[..., None]
        refined = np.linalg.norm(dp + s * dv + s**2 * dh, axis=-1)
        grid_best = np.take_along_axis(dist, best[..., None], axis=-1)[..., 0]
        use_grid = grid_best < refined
        sigma = np.where(use_grid, grid[best], sigma)
        out_sigma.append(sigma.reshape(-1))
        out_dist.append(np.minimum(refined, grid_best).reshape(-1))
    ks = np.arange(steps)
    return IntervalApproach(
        i=np.repeat(pi, steps),
        j=np.repeat(pj, steps),
        k=np.tile(ks, len(pi)),
        sigma_s=np.concatenate(out_sigma) if out_sigma else np.zeros(0),
        distance_m=np.concatenate(out_dist) if out_dist else np.zeros(0),
    )


def continuous_min_separation(traj: SwarmTrajectory) -> tuple[float, tuple[int, int] | None, float]:
    """Smallest distance between any two vehicles over continuous time.

    Returns:
        ``(distance [m], (i, j) or None, time [s])``; ``inf`` for a single vehicle.
    """
    if traj.p.shape[0] < 2:
        return float("inf"), None, 0.0
    ap = interval_closest_approach(traj)
    q = int(np.argmin(ap.distance_m))
    return (
        float(ap.distance_m[q]),
        (int(ap.i[q]), int(ap.j[q])),
        float(ap.k[q] * traj.dt_s + ap.sigma_s[q]),
    )


def stream_sha256(streams: tuple[SetpointStream, ...] | list[SetpointStream]) -> str:
    """SHA-256 of the exact setpoint streams (ids, rates and every sample as float64).

    The send gate compares this with the ``stream_sha256`` of a passed validation, so any
    change to what would be sent (a sample, the rate, the vehicle set or order) changes it.
    """
    h = hashlib.sha256()
    h.update(b"dcaswarm-stream/1\n")
    for s in streams:
        h.update(f"{s.vehicle_id}\n{s.rate_hz!r}\n{len(s.t_s)}\n".encode())
        for arr in (s.t_s, s.position_m, s.velocity_m_s, s.acceleration_m_s2):
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    return h.hexdigest()
