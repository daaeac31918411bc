"""Run independent real-time test bodies at the same time (one thread each).

The real-time tests (flights, uploads over loopback UDP) spend nearly all their time waiting
for the next tick, datagram or timeout, so running the independent ones together takes about
as long as the longest one instead of the sum. A module fixture starts them all; each test
then takes its own body's outcome with ``jobs[name]``, which re-raises the body's exception
(an ``AssertionError`` keeps pytest's rewritten message) in that test only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any


class Concurrent:
    """``Concurrent({name: body})`` runs every body at once and waits for all of them.

    ``at_most``: run no more than this many at a time (in the given order), for bodies heavy
    enough that all of them at once would starve each other on a small machine.
    """

    def __init__(self, bodies: Mapping[str, Callable[[], Any]], at_most: int | None = None) -> None:
        self._elapsed: dict[str, float] = {}
        self._futures: dict[str, Future] = {}
        workers = max(1, min(len(bodies), at_most or len(bodies)))
        with ThreadPoolExecutor(workers, thread_name_prefix="test-job") as pool:
            for name, body in bodies.items():
                self._futures[name] = pool.submit(self._timed, name, body)

    def _timed(self, name: str, body: Callable[[], Any]) -> Any:
        t0 = time.monotonic()
        try:
            return body()
        finally:
            self._elapsed[name] = time.monotonic() - t0

    def __getitem__(self, name: str) -> Any:
        """What body ``name`` returned; what it raised is raised here."""
        return self._futures[name].result()

    def elapsed_s(self, name: str) -> float:
        """How long body ``name`` ran [s]."""
        return self._elapsed[name]
