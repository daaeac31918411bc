"""Seeded fault injection for the simulated MAVLink vehicles (:mod:`sim.mavlink_swarm`).

Faults are configured per vehicle, keyed by MAVLink system id (``MAV_SYS_ID`` = instance + 1):

* ``drop_in`` / ``drop_out``: probability in [0, 1] that one incoming (client → vehicle) or
  outgoing (vehicle → client) UDP datagram is silently discarded;
* ``delay_in_s`` / ``delay_out_s``: a fixed delay [s of simulator time] added to every datagram
  in that direction that is not dropped (order is kept);
* ``kill_at_s``: simulator time [s] after which the vehicle is dead: it sends nothing, ignores
  everything it receives and gets no more thrust (it freezes where it is).

Every vehicle draws from its own generator seeded with ``(seed, sysid)``, so a vehicle's drop
pattern does not depend on how much traffic the other vehicles see.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sim.errors import SimError


class FaultConfigError(SimError):
    """A fault option is out of range.

    Attributes:
        field: the option, e.g. ``per_vehicle[2].drop_out``.
        reason: why, without the field name.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


@dataclass(frozen=True)
class VehicleFaults:
    """The faults of one vehicle (all off by default)."""

    drop_in: float = 0.0
    drop_out: float = 0.0
    delay_in_s: float = 0.0
    delay_out_s: float = 0.0
    kill_at_s: float | None = None

    def validate(self, where: str) -> None:
        for name in ("drop_in", "drop_out"):
            value = float(getattr(self, name))
            if not (0.0 <= value <= 1.0):
                raise FaultConfigError(f"{where}.{name}", f"{value!r} must be in [0, 1]")
        for name in ("delay_in_s", "delay_out_s"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise FaultConfigError(f"{where}.{name}", f"{value!r} must be finite and >= 0")
        if self.kill_at_s is not None:
            value = float(self.kill_at_s)
            if not (math.isfinite(value) and value >= 0.0):
                raise FaultConfigError(f"{where}.kill_at_s", f"{value!r} must be finite and >= 0")


@dataclass(frozen=True)
class Faults:
    """Fault configuration of a swarm: a seed and the faults of some vehicles (by sysid)."""

    seed: int = 0
    per_vehicle: Mapping[int, VehicleFaults] = field(default_factory=dict)

    def validate(self, count: int) -> None:
        for sysid, vf in self.per_vehicle.items():
            if not (isinstance(sysid, int) and 1 <= sysid <= count):
                raise FaultConfigError(
                    f"per_vehicle[{sysid!r}]", f"system id must be an int in [1, {count}]"
                )
            if not isinstance(vf, VehicleFaults):
                raise FaultConfigError(f"per_vehicle[{sysid}]", "must be a VehicleFaults")
            vf.validate(f"per_vehicle[{sysid}]")

    def for_vehicle(self, sysid: int) -> VehicleFaults:
        return self.per_vehicle.get(sysid, VehicleFaults())


class DelayLine:
    """Datagrams held back until their due time (FIFO among equal due times)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, bytes, tuple[str, int] | None]] = []
        self._seq = 0

    def push(self, due_s: float, data: bytes, addr: tuple[str, int] | None) -> None:
        heapq.heappush(self._heap, (due_s, self._seq, data, addr))
        self._seq += 1

    def pop_due(self, now_s: float) -> list[tuple[bytes, tuple[str, int] | None]]:
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            _, _, data, addr = heapq.heappop(self._heap)
            out.append((data, addr))
        return out

    def __len__(self) -> int:
        return len(self._heap)


class VehicleFaultState:
    """Run-time fault state of one vehicle: its generator, delay lines and counters."""

    def __init__(self, faults: VehicleFaults, seed: int, sysid: int) -> None:
        self.faults = faults
        self._rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, sysid])
        self.delayed_in = DelayLine()
        self.delayed_out = DelayLine()
        self.dropped_in = 0
        self.dropped_out = 0

    def killed(self, now_s: float) -> bool:
        return self.faults.kill_at_s is not None and now_s >= self.faults.kill_at_s

    def drop_incoming(self) -> bool:
        """Draw whether the next incoming datagram is dropped (and count it)."""
        p = self.faults.drop_in
        if p > 0.0 and (p >= 1.0 or self._rng.random() < p):
            self.dropped_in += 1
            return True
        return False

    def drop_outgoing(self) -> bool:
        """Draw whether the next outgoing datagram is dropped (and count it)."""
        p = self.faults.drop_out
        if p > 0.0 and (p >= 1.0 or self._rng.random() < p):
            self.dropped_out += 1
            return True
        return False
