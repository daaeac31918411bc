"""Set a vehicle's parameters with MAVSDK's ``param`` plugin and read each one back.

Used by :mod:`mavlink_bridge.upload` (``dcaswarm upload --set-params``) on the system it has
discovered, before the mission: for each :class:`~mavlink_bridge.autopilot_params.FirmwareParam`
``Param.set_param_int`` (integer types) or ``Param.set_param_float`` (REAL32), then
``get_param_int`` / ``get_param_float`` and a comparison (integers exactly, floats at float32
precision, as PARAM_VALUE carries them). MAVSDK 4.x's param calls are blocking only; each runs
in a daemon thread bounded by :data:`PARAM_CALL_TIMEOUT_S` and the vehicle's deadline
(:func:`mavlink_bridge.mavsdk_async.in_daemon_thread`), so a silent vehicle cannot hold the
upload. Inside, MAVSDK resends PARAM_SET / PARAM_REQUEST_READ on its own timeout.

MAVSDK encodes values as the parameter protocol requires per firmware (from the heartbeat's
autopilot): PX4 bytewise (an INT32's bits in the float field), ArduPilot by C cast, and for
ArduPilot integers it first reads the parameter to learn its width (INT8/16/32). A set that the
vehicle answers with another value (a clamp) or not at all (an unknown name: PX4 and ArduPilot
stay silent) ends in a MAVSDK error; the read-back then says which: the
:class:`~mavlink_bridge.errors.ParamRefusedError` names the parameter, what was sent and what
the vehicle holds (None when it reported nothing).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mavlink_bridge.autopilot_params import FirmwareParam
from mavlink_bridge.errors import ParamRefusedError
from mavlink_bridge.mavsdk_async import in_daemon_thread

log = logging.getLogger(__name__)

#: Longest wait for one MAVSDK param call (it gives up on its own after a few resends) [s].
PARAM_CALL_TIMEOUT_S = 10.0


class _Outcome:
    """What a blocking call returned or raised (filled in by the daemon thread)."""

    def __init__(self) -> None:
        self.value: Any = None
        self.error: str = ""
        self.done = False


async def _call(fn: Callable[[], Any], timeout_s: float, what: str) -> _Outcome:
    """Run a blocking MAVSDK param call, bounded; its value or the error's result name."""
    out = _Outcome()

    def run() -> None:
        try:
            out.value = fn()
        except Exception as exc:  # noqa: BLE001 - MAVSDK's ParamError, reported by name
            result = getattr(exc, "result", None)
            out.error = getattr(result, "name", None) or f"{type(exc).__name__}: {exc}"
        out.done = True

    finished = await in_daemon_thread(run, max(0.05, timeout_s), what)
    if not finished or not out.done:
        out.error = out.error or f"no result within {timeout_s:.1f} s"
    return out


def same_value(param: FirmwareParam, received: float) -> bool:
    """Whether ``received`` is what ``param`` sets (integers exact, floats at float32)."""
    if param.type.is_integer:
        return int(round(received)) == int(round(param.value))
    return bool(np.float32(received) == np.float32(param.value))


async def set_and_verify(
    vehicle_id: str,
    system: Any,
    params: Sequence[FirmwareParam],
    remaining: Callable[[], float],
) -> int:
    """Set every parameter of ``params`` on ``system`` and read each back.

    Args:
        remaining: seconds left of the vehicle's time budget (bounds every call).

    Returns:
        How many parameters were set and verified (all of them).

    Raises:
        ParamRefusedError: the first parameter the vehicle did not take, or the budget ran out.
    """
    from mavsdk.plugins.param import Param

    plugin = Param(system)
    for n, p in enumerate(params):
        await _set_one(vehicle_id, plugin, p, remaining)
        log.debug(
            "%s: %s = %s verified (%d/%d)", vehicle_id, p.name, p.value_text(), n + 1, len(params)
        )
    log.info("%s: %d parameters set and read back", vehicle_id, len(params))
    return len(params)


async def _set_one(
    vehicle_id: str, plugin: Any, p: FirmwareParam, remaining: Callable[[], float]
) -> None:
    budget = min(PARAM_CALL_TIMEOUT_S, remaining())
    if budget <= 0.05:
        raise ParamRefusedError(vehicle_id, p.name, p.value, None, "time budget used up")
    if p.type.is_integer:
        set_fn, get_fn = plugin.set_param_int, plugin.get_param_int
        value: Any = int(round(p.value))
    else:
        set_fn, get_fn = plugin.set_param_float, plugin.get_param_float
        value = float(p.value)
    set_out = await _call(lambda: set_fn(p.name, value), budget, f"{vehicle_id} set {p.name}")
    budget = min(PARAM_CALL_TIMEOUT_S, remaining())
    got = await _call(lambda: get_fn(p.name), max(budget, 0.05), f"{vehicle_id} get {p.name}")
    if got.error:
        detail = "; ".join(
            x for x in (set_out.error and f"set {set_out.error}", f"read-back {got.error}") if x
        )
        raise ParamRefusedError(vehicle_id, p.name, p.value, None, detail)
    received = float(got.value)
    if not same_value(p, received):
        raise ParamRefusedError(
            vehicle_id, p.name, p.value, received, set_out.error and f"set {set_out.error}"
        )
    if set_out.error:
        log.warning("%s: %s set ended %s but reads back as sent", vehicle_id, p.name, set_out.error)
