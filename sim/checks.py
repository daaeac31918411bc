"""The form of a validation check (an element of ``validation.json``'s ``checks``).

Kept apart from :mod:`sim.validate` so that modules computing further checks (such as
:mod:`sim.obstacle_check`) can build them without importing the validation itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np


def json_number(x: Any) -> float | int | None:
    """A JSON-safe float (None for NaN/inf/None)."""
    if x is None:
        return None
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


class CheckUnit(str, Enum):
    """What a check's value, limit and margin count."""

    #: Metres.
    METRES = "m"
    #: A ratio to the vehicle's limit (1 = at the limit).
    RATIO = "ratio"
    #: A number of samples, queries or runs.
    COUNT = "count"


@dataclass(frozen=True)
class Check:
    """One check of a validation (an element of ``validation.json``'s ``checks``)."""

    name: str
    """``separation``, ``max_force``, ``max_speed``, ``geofence``, ``goal_error``,
    ``tracking_error``, ``pybullet_crosscheck``, ``obstacle_clearance``, ``obstacle_crosscheck``
    or ``monte_carlo``."""
    passed: bool
    """The check's verdict (always true for an informational check)."""
    value: float | int | None
    """The measured value, in :attr:`unit` (None where none exists, e.g. one vehicle)."""
    limit: float | int | None
    """What it is compared with, in :attr:`unit`."""
    margin: float | int | None
    """How far inside the limit the value is (negative: violated), in :attr:`unit`."""
    unit: CheckUnit
    """Unit of value, limit and margin."""
    informational: bool = False
    """Reported, not a pass condition (tracking error in forces and mission mode)."""
    details: Mapping[str, Any] = field(default_factory=dict)
    """Further facts of this check (``basis``, ``max_excursion_m``, ``queries``, …; JSON)."""

    @classmethod
    def of(
        cls,
        name: str,
        passed: bool,
        value: Any,
        limit: Any,
        unit: CheckUnit,
        *,
        upper: bool,
        informational: bool = False,
        **details: Any,
    ) -> Check:
        """``upper``: the value must stay below the limit (margin = limit − value)."""
        v, lim = json_number(value), json_number(limit)
        margin = None
        if v is not None and lim is not None:
            margin = lim - v if upper else v - lim
        return cls(name, bool(passed), v, lim, margin, unit, informational, dict(details))

    def with_changes(self, **changes: Any) -> Check:
        """A copy with fields replaced; ``details`` given here are merged into the old ones."""
        details = {**self.details, **changes.pop("details", {})}
        return replace(self, details=details, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: the fields, then the details."""
        return {
            "name": self.name,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "margin": self.margin,
            "unit": self.unit.value,
            "informational": self.informational,
            **self.details,
        }
