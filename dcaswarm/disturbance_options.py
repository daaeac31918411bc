"""The disturbance options of ``dcaswarm validate`` and their inverse, in one place.

:func:`disturbances` builds :class:`sim.disturbances.Disturbances` from the flags (refusing
out-of-range values naming the flag), and :func:`flags` gives the flags back for a model, so
the command that replays a Monte Carlo run alone carries exactly the same disturbances.
"""

from __future__ import annotations

from typing import Annotated

import typer

from dcaswarm.inputs import check_number
from sim.disturbances import Disturbances

#: Longest ``--latency`` accepted [s]; a setpoint later than this flies nothing that was planned.
MAX_LATENCY_S = 10.0
#: Largest gust / force-noise standard deviation accepted [N].
MAX_FORCE_STD_N = 1e6
#: Largest position-estimate error standard deviation accepted [m].
MAX_POSITION_STD_M = 1e3
#: Longest correlation time accepted [s].
MAX_TAU_S = 1e4

WindOpt = Annotated[
    tuple[float, float, float],
    typer.Option("--wind", help="Constant wind force X Y Z, ENU [N]. [default: 0 0 0]"),
]
NoiseOpt = Annotated[float, typer.Option("--noise", help="Force noise std per axis [N].")]
LatencyOpt = Annotated[float, typer.Option("--latency", help="Setpoint latency [s].")]
DropOpt = Annotated[float, typer.Option("--drop", help="Probability a setpoint is lost.")]
GustOpt = Annotated[
    tuple[float, float] | None,
    typer.Option(
        "--gust",
        help="Wind gusts on top of --wind: STD [N] per axis, correlation time TAU [s] "
        "(Gauss-Markov, each vehicle its own). [default: off]",
    ),
]
PositionNoiseOpt = Annotated[
    tuple[float, float] | None,
    typer.Option(
        "--position-noise",
        help="Position-estimate error the controller steers by: STD [m], correlation time "
        "TAU [s]. [default: off]",
    ),
]
MassDispersionOpt = Annotated[
    float,
    typer.Option("--mass-dispersion", help="Each vehicle's true mass within ± this fraction."),
]
ThrustDispersionOpt = Annotated[
    float,
    typer.Option(
        "--thrust-dispersion", help="Each vehicle's true force limit within ± this fraction."
    ),
]


def disturbances(
    wind: tuple[float, float, float],
    noise: float,
    latency: float,
    drop: float,
    seed: int,
    gust: tuple[float, float] | None = None,
    position_noise: tuple[float, float] | None = None,
    mass_dispersion: float = 0.0,
    thrust_dispersion: float = 0.0,
) -> Disturbances:
    """The disturbance model of the flags (InputError naming a flag out of range)."""
    check_number("--latency", latency, 0.0, MAX_LATENCY_S, low_inclusive=True)
    check_number("--noise", noise, 0.0, MAX_FORCE_STD_N, low_inclusive=True)
    check_number("--drop", drop, 0.0, 0.999999, low_inclusive=True)
    check_number("--mass-dispersion", mass_dispersion, 0.0, 0.99, low_inclusive=True)
    check_number("--thrust-dispersion", thrust_dispersion, 0.0, 0.99, low_inclusive=True)
    gust_std, gust_tau = gust or (0.0, 2.0)
    pos_std, pos_tau = position_noise or (0.0, 1.0)
    check_number("--gust", gust_std, 0.0, MAX_FORCE_STD_N, low_inclusive=True)
    check_number("--gust", gust_tau, 0.0, MAX_TAU_S)
    check_number("--position-noise", pos_std, 0.0, MAX_POSITION_STD_M, low_inclusive=True)
    check_number("--position-noise", pos_tau, 0.0, MAX_TAU_S)
    return Disturbances(
        wind_n=wind,
        force_noise_std_n=noise,
        latency_s=latency,
        drop_probability=drop,
        seed=seed,
        gust_std_n=gust_std,
        gust_tau_s=gust_tau,
        position_noise_std_m=pos_std,
        position_noise_tau_s=pos_tau,
        mass_dispersion=mass_dispersion,
        thrust_dispersion=thrust_dispersion,
    )


def flags(d: Disturbances) -> list[str]:
    """The ``validate`` flags giving ``d`` (what is off is left out; the seed too)."""
    out: list[str] = []
    if any(w != 0.0 for w in d.wind_n):
        out += ["--wind", *(f"{w:g}" for w in d.wind_n)]
    for flag, value in (
        ("--noise", d.force_noise_std_n),
        ("--latency", d.latency_s),
        ("--drop", d.drop_probability),
        ("--mass-dispersion", d.mass_dispersion),
        ("--thrust-dispersion", d.thrust_dispersion),
    ):
        if value > 0.0:
            out += [flag, f"{value:g}"]
    if d.gust_std_n > 0.0:
        out += ["--gust", f"{d.gust_std_n:g}", f"{d.gust_tau_s:g}"]
    if d.position_noise_std_m > 0.0:
        out += ["--position-noise", f"{d.position_noise_std_m:g}", f"{d.position_noise_tau_s:g}"]
    return out
