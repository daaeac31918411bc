"""Input limits: how large and how extreme a scenario may be, and the work it asks for.

Every limit here is checked before any solve, sample or replay, and each refusal names the
field (or option) and the number that was too large, so a scenario that this machine could
not plan or validate in reasonable time and memory never gets as far as a traceback, an
out-of-memory kill or a run that ignores ``--time-limit``.

The size limits were chosen from measurements on the shared 2-core development machine
(see the measurements in the docstrings): the largest benchmark scenario (100 UAVs, K = 40,
198,000 pair-steps) plans in 76–300 s, and every shipped mission and benchmark is far inside
them. The magnitude limits are an order above anything a multirotor swarm flies, and small
enough that no product of them (objective terms, reach, force gains) overflows a float.

:class:`Deadline` carries a wall-time limit through the phases of planning.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from planner.errors import ScenarioError, WorkLimitError

if TYPE_CHECKING:
    from planner.scenario import Scenario

# -- sizes -------------------------------------------------------------------------------------

#: Most vehicles in one scenario. The README's largest benchmark has 100 (76–300 s to plan);
#: setting up 200 (warm start plus the first pair screen, K = 40) takes seconds and < 1 GiB.
MAX_VEHICLES = 200
#: Most plan points K per vehicle (the benchmarks use 30–40; 1000 steps of 1 s is 16 minutes).
MAX_STEPS = 1_000
#: Most plan points over the swarm, N·K (each is 11 solver variables and 3 cones): twice the
#: largest benchmark (100 UAVs × K = 40 = 4,000, which takes 76–300 s to plan). Measured at
#: 100 UAVs × K = 200 (20,000): the first subproblem took 10 s, and the second, with the
#: 192,729 cut rows the lazy check found, 60 s and 3.6 GiB for one interior-point iteration.
MAX_PLAN_POINTS = 8_000
#: Most pair-steps N(N−1)/2·K, the rows the collision screen examines every iteration: the
#: largest benchmark (200 UAVs, K = 40: 796,000 by this count). With MAX_VEHICLES and
#: MAX_PLAN_POINTS as they are it cannot be exceeded; it stays as the guard for the screen's
#: arrays (vectorised over these rows, tens of MiB at this size) if either is raised.
MAX_PAIR_STEPS = 800_000
#: Most worker processes a split-coupling plan may ask for (``planner.workers``).
MAX_PLANNER_WORKERS = 256
#: Most collision cut rows in one DCA subproblem (the lazy screen's rows plus those its check
#: adds); a plan that needs more ends with status ``solver_error``. About 5× the largest
#: benchmark subproblem (19,000 rows, the 100-UAV continuous-safe swap, ~79 s per iteration).
#: Measured per interior-point iteration: 54,110 rows (40 UAVs, all pairs) 0.6 s, 0.4 GiB;
#: 108,229 rows (57 UAVs) 3.3 s, 0.8 GiB; 192,729 dense rows (100 UAVs) 60 s, 3.6 GiB.
MAX_CUT_ROWS = 100_000
#: Longest plan, (K − 1)·ΔT [s]: an hour, above any multirotor's endurance.
MAX_DURATION_S = 3_600.0
#: Shortest plan step ΔT [s] (the force gains ΔT²/2m must stay far from underflow).
MIN_DT_S = 1e-3
#: Longest scenario name and vehicle id [characters]; both become file and folder names.
MAX_NAME_LENGTH = 64
#: Most DCA iterations a scenario may ask for (the benchmarks need ≤ 50).
MAX_ITERATIONS = 10_000

#: Longest planning time limit [s] (11.6 days): beyond it the limit means nothing, and the
#: solver process's wait and SCIP's clock need moderate finite values.
MAX_TIME_LIMIT_S = 1e6
#: Finest MICP polyhedral level L: 2^L·(2^(L−1) − 1) + 2 facets, 6 / 26 / 114 / 482 binaries
#: per pair-step for L = 2..5.
MAX_MICP_LEVELS = 5
#: Most MICP binaries, pairs × (K − 2) × facets. The cube MICP of paper_15 has 17,640 and SCIP
#: finds no incumbent in 300 s; the model is built in Python first (minutes at 10⁶).
MAX_MICP_BINARIES = 200_000

# -- magnitudes --------------------------------------------------------------------------------

#: Largest |coordinate| of any position, bound or EKF origin [m]: 100 km, an order above any
#: field a multirotor swarm flies in.
MAX_COORDINATE_M = 1e5
#: Home altitude range, AMSL [m] (the Dead Sea shore is at −430 m, and 10 km is above any
#: multirotor's ceiling).
MIN_HOME_ALT_M = -500.0
MAX_HOME_ALT_M = 10_000.0
#: Largest separation d and planning margin [m].
MAX_SEPARATION_M = 1e4
#: Largest speed limit [m/s] (multirotors fly below 100 m/s). Boundary velocities are bounded
#: by the speed limit itself.
MAX_SPEED_LIMIT_M_S = 1e3
#: Vehicle mass range [kg]: 1 g to 10 t.
MIN_MASS_KG = 1e-3
MAX_MASS_KG = 1e4
#: Largest force limit [N].
MAX_FORCE_LIMIT_N = 1e6
#: Largest objective weight (ρ^f and a).
MAX_WEIGHT = 1e6
#: Largest penalty weight τ0 and τ_max.
MAX_TAU = 1e9
#: Largest penalty growth factor μ.
MAX_MU = 1e3
#: Largest stopping tolerance ε (any positive ε is accepted; a tiny one only costs iterations,
#: which ``max_iterations`` caps).
MAX_EPSILON = 1e9

# -- work after planning ----------------------------------------------------------------------

#: Most setpoint samples over the swarm, N × M with M = duration × rate + 1 per vehicle. Each
#: sample is 9 float64 (position, velocity, acceleration): 4 M samples are ~290 MB of streams
#: and about three times that while sampling. The largest benchmark (100 UAVs, 52.65 s) at the
#: highest rate, 400 Hz, is 2.1 M.
MAX_STREAM_SAMPLES = 4_000_000
#: Most vehicle physics steps in one validation replay, N × duration × physics_hz (the
#: pipeline checks each Monte Carlo run alone: a run keeps only its summary once done).
#: Measured here (``track`` mode, 240 Hz): validation runs at 45,000–83,000 vehicle-steps/s
#: (3 vehicles × 570 s: 0.41 M in 9.1 s; 15 vehicles × 29 s: 0.10 M in 1.3 s) and holds
#: ~260 bytes per vehicle-step, so 4 M is ~1 GB and 1–1.5 minutes per replay. The 100-UAV
#: benchmark at 240 Hz is 0.94 M.
MAX_PHYSICS_VEHICLE_STEPS = 4_000_000


def check_scenario_size(n_vehicles: int, steps: int, dt_s: float) -> None:
    """Refuse a swarm or horizon whose planning work is above the limits.

    Args:
        n_vehicles: N (already at most :data:`MAX_VEHICLES`).
        steps: K (already at most :data:`MAX_STEPS`).
        dt_s: ΔT [s].

    Raises:
        ScenarioError: naming ``horizon.dt_s``, ``horizon.steps`` or ``vehicles`` with the
            computed amount and the limit.
    """
    check_minimum("horizon.dt_s", dt_s, MIN_DT_S, "s")
    duration = (steps - 1) * dt_s
    if duration > MAX_DURATION_S:
        raise ScenarioError(
            "horizon.dt_s",
            f"plan duration (steps − 1)·dt_s = {duration:.6g} s is above the limit "
            f"{MAX_DURATION_S:g} s",
        )
    points = n_vehicles * steps
    if points > MAX_PLAN_POINTS:
        raise ScenarioError(
            "horizon.steps",
            f"{n_vehicles} vehicles × {steps} steps = {points:,} plan points, above the limit "
            f"{MAX_PLAN_POINTS:,}",
        )
    pair_steps = n_vehicles * (n_vehicles - 1) // 2 * steps
    if pair_steps > MAX_PAIR_STEPS:
        raise ScenarioError(
            "vehicles",
            f"{n_vehicles} vehicles × {steps} steps = {pair_steps:,} pair-steps "
            f"(N(N−1)/2·K), above the limit {MAX_PAIR_STEPS:,}",
        )


def micp_facets(levels: int) -> int:
    """Facets (binaries per pair-step) of the level-``levels`` polyhedral approximation."""
    return 2**levels * (2 ** (levels - 1) - 1) + 2


def check_micp_size(n_vehicles: int, steps: int, levels: int) -> int:
    """The MICP's binary count, refused above :data:`MAX_MICP_BINARIES`.

    Raises:
        WorkLimitError: naming ``method`` with the count and the limit.
    """
    pairs = n_vehicles * (n_vehicles - 1) // 2
    binaries = pairs * max(steps - 2, 0) * micp_facets(levels)
    if binaries > MAX_MICP_BINARIES:
        raise WorkLimitError(
            "method",
            f"micp: {pairs:,} pairs × {max(steps - 2, 0)} steps × {micp_facets(levels)} facets = "
            f"{binaries:,} binaries, above the limit {MAX_MICP_BINARIES:,}",
        )
    return binaries


def check_minimum(field: str, value: float | None, minimum: float, unit: str) -> None:
    """Refuse a positive quantity below its smallest sane value (None: not given, fine).

    Raises:
        ScenarioError: naming ``field``.
    """
    if value is not None and value < minimum:
        raise ScenarioError(field, f"{value:g} {unit} is below the smallest accepted {minimum:g}")


@dataclass(frozen=True)
class WorkEstimate:
    """What sampling and validating a plan of a scenario would cost."""

    vehicles: int
    """N."""
    duration_s: float
    """(K − 1)·ΔT [s]."""
    samples_per_vehicle: int
    """M, setpoint samples per vehicle at the rate (t = 0 … duration inclusive)."""
    stream_samples: int
    """N × M, samples over the swarm."""
    physics_steps: int
    """Physics steps of one replay, ⌈(duration + settle) × physics_hz⌉."""
    physics_vehicle_steps: int
    """N × physics_steps × replays, the replay's work and memory driver."""

    @property
    def stream_bytes(self) -> int:
        """Memory of the sampled streams [bytes]: time plus 9 float64 per sample."""
        return 8 * (self.samples_per_vehicle + 9 * self.stream_samples)


def estimate_work(
    scenario: Scenario,
    rate_hz: float,
    physics_hz: float,
    *,
    replays: int = 1,
    settle_s: float = 0.0,
) -> WorkEstimate:
    """Estimate sampling and validation work for ``scenario``; refuse it above the limits.

    Args:
        scenario: a validated scenario (its size is within :func:`check_scenario_size`).
        rate_hz: setpoint rate [Hz].
        physics_hz: replay physics rate [Hz].
        replays: how many replays (Monte-Carlo runs) will be flown.
        settle_s: extra replay time after the streams end [s].

    Returns:
        The estimate, when within :data:`MAX_STREAM_SAMPLES` and
        :data:`MAX_PHYSICS_VEHICLE_STEPS`.

    Raises:
        WorkLimitError: a non-finite or non-positive rate, or work above a limit; the message
            gives the estimate and the limit, and ``.estimate`` holds it.
    """
    for option, value, low in (
        ("rate_hz", rate_hz, 0.0),
        ("physics_hz", physics_hz, 0.0),
        ("replays", replays, 0.0),
        ("settle_s", settle_s, None),
    ):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (ok and math.isfinite(value) and (value >= 0 if low is None else value > low)):
            bound = "≥ 0" if low is None else "> 0"
            raise WorkLimitError(option, f"must be a finite number {bound}, got {value!r}")
    n = scenario.n_vehicles
    duration = scenario.horizon.duration_s
    whole = math.floor(duration * rate_hz + 1e-9)  # as planner.trajectory.sample_times
    per_vehicle = whole + 1 + (duration - whole / rate_hz > 1e-9)
    steps = math.ceil((duration + settle_s) * physics_hz - 1e-9)
    est = WorkEstimate(
        vehicles=n,
        duration_s=duration,
        samples_per_vehicle=per_vehicle,
        stream_samples=n * per_vehicle,
        physics_steps=steps,
        physics_vehicle_steps=n * steps * int(replays),
    )
    if est.stream_samples > MAX_STREAM_SAMPLES:
        raise WorkLimitError(
            "rate_hz",
            f"{n} vehicles × {per_vehicle:,} samples ({duration:g} s at {rate_hz:g} Hz) = "
            f"{est.stream_samples:,} setpoint samples, above the limit {MAX_STREAM_SAMPLES:,}",
            est,
        )
    if est.physics_vehicle_steps > MAX_PHYSICS_VEHICLE_STEPS:
        raise WorkLimitError(
            "physics_hz",
            f"{n} vehicles × {steps:,} physics steps ({duration + settle_s:g} s at "
            f"{physics_hz:g} Hz) × {replays} replays = {est.physics_vehicle_steps:,} "
            f"vehicle-steps, above the limit {MAX_PHYSICS_VEHICLE_STEPS:,}",
            est,
        )
    return est


class Deadline:
    """A wall-time limit shared by every phase of one planning run (monotonic clock).

    ``Deadline(None)`` never expires, so callers need no special case.
    """

    def __init__(self, limit_s: float | None, start_s: float | None = None) -> None:
        """Args: ``limit_s`` seconds from ``start_s`` (default now, ``time.perf_counter``)."""
        self.limit_s = limit_s
        """The limit [s], or None for none."""
        self.start_s = time.perf_counter() if start_s is None else start_s
        """When the clock started (``time.perf_counter`` seconds)."""

    def remaining_s(self) -> float:
        """Seconds left (``inf`` without a limit; ≤ 0 once expired)."""
        if self.limit_s is None:
            return math.inf
        return self.limit_s - (time.perf_counter() - self.start_s)

    def expired(self) -> bool:
        """True once the limit has passed."""
        return self.remaining_s() <= 0.0

    def solver_limit_s(self) -> float | None:
        """The time a solver may still take [s] (None without a limit, > 0 otherwise)."""
        if self.limit_s is None:
            return None
        return max(self.remaining_s(), 1e-3)
