"""The download-back check: do the mission items an autopilot returns equal the ones sent?

Compares ``seq, frame, command, autocontinue, param1..4, x, y, z`` (``current`` is not
compared: autopilots rewrite it); floats at float32 precision (what MISSION_ITEM_INT carries),
NaN equal to NaN. ArduPilot reports its *actual* home as seq 0 on download, not the uploaded
one, so callers may compare only seq and command of item 0 (``skip_home``). Used by
:mod:`mavlink_bridge.upload` (MAVSDK) and :mod:`mavlink_bridge.mission_upload_signed`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavlink_bridge.errors import MissionMismatchError

#: Fields compared on the download-back check, in the order they are reported.
COMPARED_FIELDS = (
    "seq",
    "frame",
    "command",
    "autocontinue",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
)
_FLOAT_FIELDS = frozenset({"param1", "param2", "param3", "param4", "z"})
_HOME_FIELDS = ("seq", "command")


@dataclass(frozen=True)
class ItemMismatch:
    """The first difference between two item lists."""

    seq: int
    field: str
    """A field of :data:`COMPARED_FIELDS`, or ``count``."""
    sent: Any
    received: Any

    def error(self, vehicle_id: str) -> MissionMismatchError:
        """This difference as the error reported for ``vehicle_id``."""
        return MissionMismatchError(vehicle_id, self.seq, self.field, self.sent, self.received)


def _same(name: str, a: Any, b: Any) -> bool:
    if name in _FLOAT_FIELDS:
        fa, fb = np.float32(float(a)), np.float32(float(b))
        return bool((math.isnan(fa) and math.isnan(fb)) or fa == fb)
    return int(a) == int(b)


def first_mismatch(
    sent: Sequence[Any], received: Sequence[Any], skip_home: bool = False
) -> ItemMismatch | None:
    """The first difference between ``sent`` and ``received`` items, or None when they match.

    Items are anything with the MISSION_ITEM_INT attributes (this package's
    :class:`~mavlink_bridge.missions.MissionItem`, MAVSDK's ``MissionItem``). Fields are
    compared in :data:`COMPARED_FIELDS` order; floats at float32 precision with NaN == NaN.
    ``skip_home``: only seq and command of item 0 are compared (ArduPilot's home). A different
    number of items is reported (after the common items) as field ``count``, at the first seq
    only one list has.
    """
    for k, (a, b) in enumerate(zip(sent, received, strict=False)):
        names = _HOME_FIELDS if (skip_home and k == 0) else COMPARED_FIELDS
        for name in names:
            va, vb = getattr(a, name), getattr(b, name)
            if not _same(name, va, vb):
                return ItemMismatch(int(getattr(a, "seq", k)), name, va, vb)
    if len(sent) != len(received):
        return ItemMismatch(min(len(sent), len(received)), "count", len(sent), len(received))
    return None


def verified_prefix(mismatch: ItemMismatch | None, n: int) -> int:
    """How many leading items of ``n`` sent ones the download-back matched."""
    return n if mismatch is None else min(n, mismatch.seq)
