"""Stop signals during a flight: SIGINT, SIGTERM and SIGHUP all mean "stop and hold".

:class:`StopSignals` is a context manager installed around a flight by
:func:`mavlink_bridge.stream.stream_swarm`. Its handler never raises (an exception raised
asynchronously could land inside the hold commands); it only records the signal. The flight
loop calls :meth:`StopSignals.check` between scheduler steps, which raises
:class:`StopRequested` for the first signal while the flight is running. Once the hold (or the
planned end) has begun (:meth:`StopSignals.begin_hold`), further signals are recorded and
ignored, so the hold commands are confirmed and ``flight.json`` written whatever arrives.
The previous handlers are restored on exit.

Handlers can only be installed from the main thread; elsewhere the guard does nothing
(``installed`` is false) and a Ctrl-C arrives as the usual ``KeyboardInterrupt``.
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType
from typing import Any

log = logging.getLogger(__name__)

#: The signals that stop a flight (SIGHUP where the platform has it).
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None
)


class StopRequested(Exception):  # noqa: N818 - a request, raised to unwind the flight loop
    """A stop signal arrived while the flight was running.

    Attributes:
        signal_name: e.g. ``SIGTERM``.
    """

    def __init__(self, signal_name: str) -> None:
        self.signal_name = signal_name
        super().__init__(f"stopped by {signal_name}")


class StopSignals:
    """Turns stop signals into a stop request (see the module docstring)."""

    def __init__(self, signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> None:
        self.signals = signals
        self.received: list[str] = []
        """Names of every stop signal received, in order."""
        self.holding = False
        """True once the hold / end phase has begun: signals are then only recorded."""
        self.installed = False
        self._previous: dict[signal.Signals, Any] = {}
        self._raised = False

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            log.debug("not the main thread: stop signals keep their handlers")
            return self
        try:
            for sig in self.signals:
                self._previous[sig] = signal.signal(sig, self._handle)
        except (ValueError, OSError) as err:  # pragma: no cover - e.g. an embedded interpreter
            log.debug("stop signal handlers not installed: %s", err)
            self._restore()
            return self
        self.installed = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._restore()

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        self.installed = False

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        self.received.append(name)
        if self.holding or self._raised:
            log.warning("%s received while holding: ignored until the hold is confirmed", name)
        else:
            log.info("%s received: stopping the flight", name)

    @property
    def stop_signal(self) -> str | None:
        """The first signal received, if any."""
        return self.received[0] if self.received else None

    def check(self) -> None:
        """Raise :class:`StopRequested` once for the first signal, unless already holding."""
        if self.received and not self.holding and not self._raised:
            self._raised = True
            raise StopRequested(self.received[0])

    def begin_hold(self) -> None:
        """From now on signals are recorded and ignored."""
        self.holding = True
