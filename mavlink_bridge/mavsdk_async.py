"""Bounded waits on MAVSDK 4.x's blocking and callback (``*_async``) calls, and its log.

The callback forms are awaited through an asyncio future set from MAVSDK's thread
(:func:`resolver`); blocking calls run in a daemon thread (:func:`in_daemon_thread`), not the
default executor, where a call cannot be abandoned on timeout (``asyncio.run`` would then wait
for the thread at exit). A timed-out wait is abandoned and late callbacks are ignored.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from mavlink_bridge.missions import MissionItem

log = logging.getLogger(__name__)


def _settle(fut: asyncio.Future[Any], value: Any) -> None:
    if not fut.done():
        fut.set_result(value)


def resolver(loop: asyncio.AbstractEventLoop, fut: asyncio.Future[Any]) -> Callable[[Any], None]:
    """A thread-safe setter for ``fut``, harmless once the wait is over or the loop closed."""

    def resolve(value: Any) -> None:
        try:
            loop.call_soon_threadsafe(_settle, fut, value)
        except RuntimeError:  # loop closed: the wait was abandoned long ago
            pass

    return resolve


async def in_daemon_thread(fn: Callable[[], Any], timeout_s: float, what: str) -> bool:
    """Run a blocking MAVSDK call in a daemon thread, waiting at most ``timeout_s``.

    A daemon thread (not the default executor) so that a call that never returns cannot hold
    the event loop's shutdown or the process exit. Returns whether it finished in time.
    """
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[Any] = loop.create_future()
    resolve = resolver(loop, fut)

    def run() -> None:
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - reported, never raised into MAVSDK
            log.debug("%s raised %r", what, exc)
        resolve(True)

    threading.Thread(target=run, name=f"mavsdk:{what}", daemon=True).start()
    try:
        await asyncio.wait_for(fut, timeout_s)
        return True
    except asyncio.TimeoutError:
        log.warning("%s did not return within %.1f s; abandoned", what, timeout_s)
        return False


_route_lock = threading.Lock()
_routed = False


def route_mavsdk_log(logger_name: str = "mavsdk") -> None:
    """Send MAVSDK's C++ log lines to the Python logger ``logger_name`` (process-wide, once).

    Without this MAVSDK prints to stdout. MAVSDK's subscription is global: this replaces any
    other ``mavsdk.log_subscribe`` callback.
    """
    global _routed
    with _route_lock:
        if _routed:
            return
        from mavsdk import LogLevel, log_subscribe

        target = logging.getLogger(logger_name)
        levels = {
            LogLevel.DEBUG: logging.DEBUG,
            LogLevel.INFO: logging.INFO,
            LogLevel.WARN: logging.WARNING,
            LogLevel.ERROR: logging.ERROR,
        }

        def forward(level: Any, message: str, file: str | None, line: int) -> bool:
            where = f" ({file}:{line})" if file else ""
            target.log(levels.get(level, logging.INFO), "%s%s", message, where)
            return True

        log_subscribe(forward)
        _routed = True


def raw_mission_items(items: Sequence[MissionItem], mission_type: int = 0) -> list[Any]:
    """MAVSDK ``mission_raw`` items of MISSION_ITEM_INT ``items`` (``mission_type`` 0 mission,
    1 fence)."""
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return [
        RawItem(
            seq=int(it.seq),
            frame=int(it.frame),
            command=int(it.command),
            current=int(it.current),
            autocontinue=int(it.autocontinue),
            param1=float(it.param1),
            param2=float(it.param2),
            param3=float(it.param3),
            param4=float(it.param4),
            x=int(it.x),
            y=int(it.y),
            z=float(it.z),
            mission_type=mission_type,
        )
        for it in items
    ]
