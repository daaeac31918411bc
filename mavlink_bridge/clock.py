"""The time source of every MAVLink session: the streaming scheduler and the mission uploads.

Protocol timing (setpoint rates, the heartbeat-loss rule, ACK and mission-item resends,
discovery and transfer timeouts) is computed from :meth:`Clock.monotonic` only, and every wait
for a datagram goes through :meth:`Clock.wait`. In flight that is :class:`SystemClock`; a test
injects a virtual clock whose ``wait`` advances its time (and the simulated vehicles with it),
so the same timing rules are checked deterministically, without real seconds passing.
"""

from __future__ import annotations

import select
import time
from collections.abc import Sequence
from typing import Protocol

#: Longest sleep [s] of :meth:`SystemClock.wait` when no link has a file descriptor to wait on
#: (such links are polled at this interval).
POLL_INTERVAL_S = 0.001


class Clock(Protocol):
    """A monotonic time source and a way to wait for datagrams on it."""

    def monotonic(self) -> float:
        """Seconds on a monotonic clock (arbitrary origin)."""
        ...

    def wait(self, fds: Sequence[int], timeout_s: float) -> None:
        """Return once one of ``fds`` is readable or ``timeout_s`` [s] has passed (it may
        return earlier; callers re-check their deadlines)."""
        ...


class SystemClock:
    """The real clock: ``time.monotonic`` and ``select``."""

    def monotonic(self) -> float:
        """``time.monotonic()`` [s]."""
        return time.monotonic()

    def wait(self, fds: Sequence[int], timeout_s: float) -> None:
        """``select`` on ``fds`` for up to ``timeout_s``; without fds a short sleep."""
        if timeout_s <= 0:
            return
        if fds:
            select.select(list(fds), [], [], timeout_s)
        else:
            time.sleep(min(timeout_s, POLL_INTERVAL_S))


#: The clock used when a caller passes none.
SYSTEM_CLOCK = SystemClock()

__all__ = ["POLL_INTERVAL_S", "SYSTEM_CLOCK", "Clock", "SystemClock"]
