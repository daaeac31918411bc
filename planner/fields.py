"""Field types shared by the document schemas: strict, finite, bounded numbers and names.

Each alias is a literal ``Annotated[...]`` (not built by a function) so that type checkers can
use it as a type; pydantic reads the same constraints. Units are in the field docstrings of the
models that use them.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from planner import limits


def _three_numbers(value: Any) -> Any:
    if isinstance(value, (list, tuple)) and len(value) != 3:
        raise ValueError(f"must be a list of 3 numbers, got {len(value)}")
    if not isinstance(value, (list, tuple)):
        raise ValueError("must be a list of 3 numbers")
    return value


def _not_a_path(value: str) -> str:
    # Names and ids become folder and file names: "." and ".." would leave out/<name>/.
    if value.strip(".") == "":
        raise ValueError(f"{value!r} is not a name (it is a path component)")
    return value


# Strict, finite floats in a range.
Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PositiveReal = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0)]
Coordinate = Annotated[
    float,
    Field(
        strict=True, allow_inf_nan=False, ge=-limits.MAX_COORDINATE_M, le=limits.MAX_COORDINATE_M
    ),
]
Vec3 = Annotated[tuple[Real, Real, Real], BeforeValidator(_three_numbers)]
Position3 = Annotated[tuple[Coordinate, Coordinate, Coordinate], BeforeValidator(_three_numbers)]
Name = Annotated[
    str,
    Field(
        strict=True, min_length=1, max_length=limits.MAX_NAME_LENGTH, pattern=r"^[A-Za-z0-9_.-]+$"
    ),
    AfterValidator(_not_a_path),
]
# Mass is also ≥ MIN_MASS_KG, see _check_physics.
Mass = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_MASS_KG)]
SpeedLimit = Annotated[
    float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_SPEED_LIMIT_M_S)
]
ForceLimit = Annotated[
    float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_FORCE_LIMIT_N)
]
Weight = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=limits.MAX_WEIGHT)]
Tau = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_TAU)]
Duration = Annotated[
    float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_DURATION_S)
]
HomeAltitude = Annotated[
    float,
    Field(strict=True, allow_inf_nan=False, ge=limits.MIN_HOME_ALT_M, le=limits.MAX_HOME_ALT_M),
]
Growth = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=1.0, le=limits.MAX_MU)]
Tolerance = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_EPSILON)]
RelativeTolerance = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=1.0)]
Workers = Annotated[int, Field(strict=True, ge=1, le=limits.MAX_PLANNER_WORKERS)]
Clearance = Annotated[
    float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=limits.MAX_SEPARATION_M)
]
Separation = Annotated[
    float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=limits.MAX_SEPARATION_M)
]


class StrictModel(BaseModel):
    """A frozen model that refuses unknown keys (every document schema)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
