"""Seeded disturbances of a simulated replay: what the world and the vehicles do beyond the plan.

Every model is off by default (zero), and each is per vehicle and, where it has axes, per ENU
axis, independent of the others:

``wind_n``
    a constant force on every vehicle [N] (the mean wind).
``force_noise_std_n``
    a white Gaussian force drawn fresh on every physics step [N].
``gust_std_n``, ``gust_tau_s``
    wind gusts: a coloured force added to the mean wind, a first-order Gauss–Markov (discrete
    Ornstein–Uhlenbeck) process per vehicle and axis with stationary std σ = ``gust_std_n``
    and correlation time τ = ``gust_tau_s``, stepped exactly at the physics step h:
    ``x_0 = σ w_0`` (its stationary distribution), ``x_{k+1} = a x_k + sqrt(1 − a²) σ
    w_{k+1}``, ``a = exp(−h/τ)``, ``w`` standard normal; so ``E[x_k x_{k+j}] = σ² a^j`` =
    ``σ² exp(−j h/τ)`` exactly. ``x_k`` acts over physics step k. Each vehicle has its own
    process (no common gust front: conservative for separation).
``position_noise_std_m``, ``position_noise_tau_s``
    the position estimate a closed-loop controller sees is ``p + e``, with ``e`` the same
    Gauss–Markov process (std ``position_noise_std_m``, correlation time
    ``position_noise_tau_s``) sampled at every physics sample; the velocity estimate is exact.
    Physics and every check use the true position. Acts in ``track`` (the PD loop) and
    ``mission`` (the pilot's ``command(t, p)``), not in open-loop ``forces``.
``mass_dispersion``
    each vehicle's true mass is drawn once, uniform in ``m (1 ± δ)``: pybullet's body (and
    gravity, when on) use it; the controllers keep the nominal mass.
``thrust_dispersion``
    each vehicle's true force limit is drawn once, uniform in ``max_force (1 ± δ)``: the force
    it produces is saturated at that true limit (``forces`` mode: the plan's force is clipped
    at it; without thrust dispersion it is applied as planned). The ``max_force`` check still
    measures against the nominal limit the plan assumed.
``latency_s``, ``drop_probability``
    setpoint delay and loss (``track`` only; see :mod:`sim.controller`).

Draw order. One ``numpy.random.default_rng(seed)`` draws, in this order and only for the
models switched on (N vehicles, M setpoint samples, S physics steps):

1. drops: ``random((N, M))`` (sample 0 always arrives);
2. force noise: ``normal(0, σ, (N, S, 3))``;
3. true mass factors: ``uniform(1 − δ, 1 + δ, N)``;
4. true force-limit factors: ``uniform(1 − δ, 1 + δ, N)``;
5. gusts: ``standard_normal((N, S, 3))`` → the process above, one value per physics step;
6. position-estimate errors: ``standard_normal((N, S + 1, 3))``, one per physics sample.

So the same disturbances and seed give bit-for-bit the same replay, and with models 3–6 off a
seed draws exactly what it drew before they existed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from numbers import Real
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
    """Seed of ``numpy.random.default_rng`` for every random draw."""
    gust_std_n: float = 0.0
    """Stationary std of the gust force, per axis and vehicle [N] (0: no gusts)."""
    gust_tau_s: float = 2.0
    """Correlation time of the gusts [s]."""
    position_noise_std_m: float = 0.0
    """Stationary std of the controller's position-estimate error, per axis [m] (0: exact)."""
    position_noise_tau_s: float = 1.0
    """Correlation time of the position-estimate error [s]."""
    mass_dispersion: float = 0.0
    """Half-width δ of the true mass, uniform in ``m (1 ± δ)`` (a fraction, < 1)."""
    thrust_dispersion: float = 0.0
    """Half-width δ of the true force limit, uniform in ``max_force (1 ± δ)`` (a fraction, < 1)."""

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
        self._check_models()

    def _check_models(self) -> None:
        """Check the gust, position-noise and dispersion fields and store them as floats."""
        rules = (  # name, lowest allowed, lowest is allowed, below
            ("gust_std_n", 0.0, True, math.inf),
            ("gust_tau_s", 0.0, False, math.inf),
            ("position_noise_std_m", 0.0, True, math.inf),
            ("position_noise_tau_s", 0.0, False, math.inf),
            ("mass_dispersion", 0.0, True, 1.0),
            ("thrust_dispersion", 0.0, True, 1.0),
        )
        for name, low, low_ok, below in rules:
            value = getattr(self, name)
            ok = isinstance(value, Real) and not isinstance(value, bool)
            x = float(value) if ok else math.nan
            if not (math.isfinite(x) and (x >= low if low_ok else x > low) and x < below):
                need = "finite and " + ("≥ 0" if low_ok else "> 0")
                need += " and below 1" if below == 1.0 else ""
                raise ReplayInputError(f"disturbances.{name}", f"{value!r} must be {need}")
            object.__setattr__(self, name, x)

    @property
    def active(self) -> bool:
        """True when anything is switched on."""
        return (
            any(w != 0.0 for w in self.wind_n)
            or self.force_noise_std_n > 0.0
            or self.latency_s > 0.0
            or self.drop_probability > 0.0
            or self.gust_std_n > 0.0
            or self.position_noise_std_m > 0.0
            or self.mass_dispersion > 0.0
            or self.thrust_dispersion > 0.0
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
    mass_factor: np.ndarray | None = None
    """(N,) true mass / nominal mass, or None (nominal)."""
    thrust_factor: np.ndarray | None = None
    """(N,) true force limit / nominal limit, or None (nominal)."""
    gust_n: np.ndarray | None = None
    """(N, S, 3) gust force of each physics step [N], or None without gusts."""
    position_error_m: np.ndarray | None = None
    """(N, S+1, 3) position-estimate error at each physics sample [m], or None (exact)."""

    def true_mass_kg(self, nominal_kg: np.ndarray) -> np.ndarray:
        """(N,) each vehicle's true mass [kg] from its nominal mass."""
        nominal = np.asarray(nominal_kg, dtype=float)
        return nominal if self.mass_factor is None else nominal * self.mass_factor

    def true_max_force_n(self, nominal_n: np.ndarray) -> np.ndarray:
        """(N,) each vehicle's true force limit [N] from its nominal limit."""
        nominal = np.asarray(nominal_n, dtype=float)
        return nominal if self.thrust_factor is None else nominal * self.thrust_factor

    def add_forces(self, force_n: np.ndarray, step: int) -> np.ndarray:
        """(N, 3) ``force_n`` plus the force noise and the gusts of physics step ``step`` [N]
        (``force_n`` itself when both are off)."""
        if self.noise_n is not None:
            force_n = force_n + self.noise_n[:, step]
        if self.gust_n is not None:
            force_n = force_n + self.gust_n[:, step]
        return force_n

    def sensed(self, positions_m: np.ndarray, sample: int) -> np.ndarray:
        """(N, 3) the position estimate the controllers see at physics sample ``sample`` [m]
        (``positions_m`` itself without position noise)."""
        if self.position_error_m is None:
            return positions_m
        return positions_m + self.position_error_m[:, sample]


def gauss_markov(
    rng: np.random.Generator, std: float, tau_s: float, step_s: float, shape: tuple[int, int, int]
) -> np.ndarray:
    """(N, S, 3) stationary first-order Gauss–Markov samples (std ``std``, correlation time
    ``tau_s`` [s], sample spacing ``step_s`` [s]) along axis 1, from one
    ``standard_normal(shape)`` draw: ``x_0 = std·w_0``, ``x_{k+1} = a x_k + sqrt(1 − a²) std
    w_{k+1}`` with ``a = exp(−step_s/tau_s)``."""
    w = rng.standard_normal(shape)
    if shape[1] == 0:
        return w
    a = math.exp(-step_s / tau_s)
    b = math.sqrt(-math.expm1(-2.0 * step_s / tau_s))  # sqrt(1 − a²) without cancellation
    x = np.empty_like(w)
    x[:, 0] = w[:, 0]
    for k in range(1, shape[1]):
        x[:, k] = a * x[:, k - 1] + b * w[:, k]
    return std * x


def draw(
    dist: Disturbances,
    n_vehicles: int,
    n_samples: int,
    n_steps: int,
    step_s: float | None = None,
) -> DisturbanceDraws:
    """Draw the drops of ``n_samples`` setpoints, the force noise of ``n_steps`` physics steps
    and, after them, the new models' draws (module docstring's order).

    ``step_s`` is the physics step h [s], needed by the gusts and the position noise.

    Raises:
        ReplayInputError: gusts or position noise on without ``step_s`` (or ``step_s`` ≤ 0).
    """
    rng = np.random.default_rng(int(dist.seed))
    received = np.ones((n_vehicles, n_samples), dtype=bool)
    if dist.drop_probability > 0.0:
        received = rng.random((n_vehicles, n_samples)) >= dist.drop_probability
        received[:, 0] = True
    noise = None
    if dist.force_noise_std_n > 0.0:
        noise = rng.normal(0.0, dist.force_noise_std_n, size=(n_vehicles, n_steps, 3))
    mass = thrust = gust = position = None
    if dist.mass_dispersion > 0.0:
        mass = rng.uniform(1.0 - dist.mass_dispersion, 1.0 + dist.mass_dispersion, n_vehicles)
    if dist.thrust_dispersion > 0.0:
        d = dist.thrust_dispersion
        thrust = rng.uniform(1.0 - d, 1.0 + d, n_vehicles)
    if dist.gust_std_n > 0.0:
        h, shape = _step_s(step_s), (n_vehicles, n_steps, 3)
        gust = gauss_markov(rng, dist.gust_std_n, dist.gust_tau_s, h, shape)
    if dist.position_noise_std_m > 0.0:
        h, shape = _step_s(step_s), (n_vehicles, n_steps + 1, 3)
        std, tau = dist.position_noise_std_m, dist.position_noise_tau_s
        position = gauss_markov(rng, std, tau, h, shape)
    return DisturbanceDraws(received, noise, mass, thrust, gust, position)


def _step_s(step_s: float | None) -> float:
    """The physics step h [s] the Gauss–Markov processes are stepped at; refused unless > 0."""
    if step_s is None or not (math.isfinite(step_s) and step_s > 0.0):
        raise ReplayInputError("step_s", f"{step_s!r}: gusts and position noise need h > 0 [s]")
    return float(step_s)
