"""Seeded disturbances of a simulated replay: wind, force noise, setpoint latency and drops.

All are off by default. Every random draw comes from ``numpy.random.default_rng(seed)`` in a
fixed order (dropped setpoints first, then the force noise of every physics step), so the same
disturbances and seed give bit-for-bit the same replay.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from sim.errors import ReplayInputError


@dataclass(frozen=True)
class Disturbances:
    """What the world does to the swarm beyond the plan. Off by default."""

    wind_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant wind force on every vehicle, ENU [N]."""
    force_noise_std_n: float = 0.0
    """Std of a Gaussian force drawn fresh on every physics step, per axis and vehicle [N]."""
    latency_s: float = 0.0
    """Delay from a setpoint's sample time until the vehicle receives it [s]."""
    drop_probability: float = 0.0
    """Probability that a setpoint sample is lost (the previous one stays in force); the first
    sample (the start state) is never lost."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng`` for the noise and the drops."""

    def __post_init__(self) -> None:
        wind = tuple(float(w) for w in self.wind_n)
        if len(wind) != 3 or not all(math.isfinite(w) for w in wind):
            raise ReplayInputError("disturbances.wind_n", "must be 3 finite numbers [N]")
        object.__setattr__(self, "wind_n", wind)
        checks = (
            ("force_noise_std_n", self.force_noise_std_n, math.inf),
            ("latency_s", self.latency_s, math.inf),
            ("drop_probability", self.drop_probability, 1.0),
        )
        for name, value, top in checks:
            if not (math.isfinite(float(value)) and 0.0 <= float(value) <= top):
                limit = "in [0, 1]" if top == 1.0 else "finite and ≥ 0"
                raise ReplayInputError(f"disturbances.{name}", f"{value!r} must be {limit}")
        if self.drop_probability >= 1.0:
            raise ReplayInputError("disturbances.drop_probability", "must be below 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ReplayInputError("disturbances.seed", f"{self.seed!r} is not an integer")
        if self.seed < 0:
            raise ReplayInputError("disturbances.seed", "must be ≥ 0")

    @property
    def active(self) -> bool:
        """True when anything is switched on."""
        return (
            any(w != 0.0 for w in self.wind_n)
            or self.force_noise_std_n > 0.0
            or self.latency_s > 0.0
            or self.drop_probability > 0.0
        )

    def with_seed(self, seed: int) -> Disturbances:
        """The same disturbances with another seed."""
        return replace(self, seed=int(seed))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        doc = asdict(self)
        doc["wind_n"] = list(self.wind_n)
        doc["seed"] = int(self.seed)
        return doc


@dataclass(frozen=True)
class DisturbanceDraws:
    """The random part of one disturbed replay, drawn once before the physics loop."""

    received: np.ndarray
    """(N, M) bool: setpoint sample m reached vehicle i."""
    noise_n: np.ndarray | None
    """(N, S, 3) force noise of each physics step [N], or None without noise."""


def draw(dist: Disturbances, n_vehicles: int, n_samples: int, n_steps: int) -> DisturbanceDraws:
    """Draw the drops of ``n_samples`` setpoints and the noise of ``n_steps`` physics steps."""
    rng = np.random.default_rng(int(dist.seed))
    received = np.ones((n_vehicles, n_samples), dtype=bool)
    if dist.drop_probability > 0.0:
        received = rng.random((n_vehicles, n_samples)) >= dist.drop_probability
        received[:, 0] = True
    noise = None
    if dist.force_noise_std_n > 0.0:
        noise = rng.normal(0.0, dist.force_noise_std_n, size=(n_vehicles, n_steps, 3))
    return DisturbanceDraws(received=received, noise_n=noise)
