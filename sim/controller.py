"""The autopilot model used by the ``track`` replay: held setpoints and a PD position loop.

Setpoint hold
    A vehicle acts on the latest setpoint sample it has *received*: sample ``m`` (time ``t_m``)
    arrives at ``t_m + latency``; a dropped sample never arrives, so the one before stays in
    force. The held sample carries a position, velocity and acceleration; the controller follows
    the sample's own constant-acceleration motion from the moment it was received,
    ``p_ref = p_m + τ v_m + τ²/2 a_m`` with ``τ`` the time since receipt (capped at
    ``max_extrapolation_s``; then the reference stops moving ahead), like an autopilot that uses
    the velocity and acceleration fields of a trajectory setpoint as feed-forward. Without
    latency or drops this reproduces a zoh plan exactly between samples, so the only tracking
    error left is physics, not sampling. ``extrapolate=False`` gives a pure zero-order hold.

Position loop (per vehicle, vectorised over the swarm)
    ``f = m·(a_ref + kp (p_ref − p) + kd (v_ref − v))`` plus ``m g`` on +z when gravity is on;
    the vector is scaled down to ``‖f‖ ≤ max_force_n`` (so with gravity the lateral authority
    shrinks). ``kp = ω²``, ``kd = 2ζω``: a critically damped loop with natural frequency ω.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors import ReplayInputError

#: Standard gravity [m/s²] used when a replay runs with gravity on.
GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the PD position loop and the setpoint-hold model.

    The default ω = 2.5 rad/s (ζ = 1) is chosen from the default vehicle limits (2 N on 1 kg,
    so 2 m/s² authority): a 0.1 m error asks for ω²·0.1 ≈ 0.6 m/s² (a third of the authority)
    and the loop settles in about 2 s, slow enough never to saturate on a feasible plan's small
    errors yet stiff enough to keep wind and noise to centimetres.
    """

    natural_frequency_rad_s: float = 2.5
    """ω [rad/s]."""
    damping: float = 1.0
    """ζ (1 = critically damped)."""
    extrapolate: bool = True
    """Follow the held sample's motion (True) or hold its position and velocity fixed (False)."""
    max_extrapolation_s: float = 0.5
    """Longest time a held sample is extrapolated [s] (a stale stream stops moving ahead)."""

    def __post_init__(self) -> None:
        for name in ("natural_frequency_rad_s", "damping", "max_extrapolation_s"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ReplayInputError(f"gains.{name}", f"{value!r} must be finite and > 0")

    @property
    def kp(self) -> float:
        """Position gain ω² [1/s²]."""
        return self.natural_frequency_rad_s**2

    @property
    def kd(self) -> float:
        """Velocity gain 2ζω [1/s]."""
        return 2.0 * self.damping * self.natural_frequency_rad_s


def held_samples(
    t_steps: np.ndarray, t_samples: np.ndarray, received: np.ndarray, latency_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Which sample each vehicle holds at each controller time, and since when.

    Args:
        t_steps: (S,) controller times [s].
        t_samples: (M,) sample times of the stream [s].
        received: (N, M) bool, sample m reached vehicle i (sample 0 always does).
        latency_s: delay from sample time to receipt [s].

    Returns:
        ``(index (N, S) int, age_s (N, S))``: the held sample and the time since it was received
        (0 before the first sample arrives: the vehicle holds its start state).
    """
    raw = np.searchsorted(t_samples, t_steps - latency_s + 1e-9, side="right") - 1
    raw = np.clip(raw, 0, len(t_samples) - 1)
    m = np.arange(len(t_samples))
    last = np.maximum.accumulate(np.where(received, m[None, :], 0), axis=1)  # (N, M)
    index = last[:, raw]
    age = np.maximum(t_steps[None, :] - (t_samples[index] + latency_s), 0.0)
    return index, age


def references(
    pos: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    index: np.ndarray,
    age_s: np.ndarray,
    gains: ControllerGains,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controller's reference at each controller time from the held samples.

    Args:
        pos, vel, acc: (N, M, 3) setpoint samples.
        index, age_s: (N, S) from :func:`held_samples`.

    Returns:
        ``(p_ref, v_ref, a_ref)``, each (N, S, 3).
    """
    rows = np.arange(pos.shape[0])[:, None]
    p0, v0, a0 = pos[rows, index], vel[rows, index], acc[rows, index]
    if not gains.extrapolate:
        return p0, v0, a0
    tau = np.minimum(age_s, gains.max_extrapolation_s)[..., None]
    moving = (age_s <= gains.max_extrapolation_s)[..., None]
    p_ref = p0 + tau * v0 + 0.5 * tau**2 * a0
    v_ref = np.where(moving, v0 + tau * a0, 0.0)
    a_ref = np.where(moving, a0, 0.0)
    return p_ref, v_ref, a_ref


def saturate(force: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale each (…, 3) force vector down to its (…,) limit norm; shorter ones are unchanged."""
    norm = np.linalg.norm(force, axis=-1)
    scale = np.where(norm > limit, limit / np.where(norm > 0.0, norm, 1.0), 1.0)
    return force * scale[..., None]


def demanded_force(
    mass_kg: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    p_ref: np.ndarray,
    v_ref: np.ndarray,
    a_ref: np.ndarray,
    gains: ControllerGains,
    hover_n: np.ndarray,
) -> np.ndarray:
    """Unsaturated PD + feed-forward force (N, 3) [N] for states ``p``, ``v`` (N, 3).

    ``hover_n`` (N, 3) is the thrust that cancels gravity (zero without gravity).
    """
    acc = a_ref + gains.kp * (p_ref - p) + gains.kd * (v_ref - v)
    return mass_kg[:, None] * acc + hover_n
