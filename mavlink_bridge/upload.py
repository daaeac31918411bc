"""Upload missions to several vehicles at once with MAVSDK's ``mission_raw`` plugin, and verify.

For each vehicle: open its endpoint on a MAVSDK instance of its own (a ground station), wait for
an autopilot heartbeat (discovery), when given set its parameters and read each back
(:mod:`mavlink_bridge.param_upload`), upload the mission items exactly as given
(:class:`~mavlink_bridge.missions.MissionItem`, MISSION_ITEM_INT semantics — the same items as
the ``.plan``; for ArduPilot seq 0 is the home item), download the mission back and compare it
item by item; then, when given, the same for its geofence items (``upload_geofence_async`` /
``download_geofence_async``: the mission protocol with ``MAV_MISSION_TYPE_FENCE``, items from
:func:`mavlink_bridge.fence.fence_items`). Vehicles proceed concurrently (``asyncio.gather``);
every wait has a timeout, so a call returns within about ``timeout_s`` (+ a few seconds of
teardown) whatever the vehicles do.

This module does not apply the validation gate: it receives mission items, not setpoint streams.
Callers (the CLI) must call :func:`mavlink_bridge.gate.require_validated` first.

MAVSDK 4.x (the native ``mavsdk`` package, no ``mavsdk_server``) calls used:

* ``mavsdk.Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))``,
  ``Mavsdk.add_any_connection_with_handle(url)``, ``Mavsdk.first_autopilot_async(timeout, cb)``
  / ``cancel_first_autopilot``, ``System.autopilot_type()``, ``System.get_system_id()``,
  ``Mavsdk.destroy()``;
* ``mavsdk.plugins.mission_raw.MissionRaw(system)``: ``upload_mission_async(items, cb)``,
  ``download_mission_async(cb)``, ``upload_geofence_async(items, cb)``,
  ``download_geofence_async(cb)``, ``cancel_mission_upload()``, ``cancel_mission_download()``
  (MAVSDK has no fence-specific cancel; a timed-out fence transfer is simply abandoned);
  results are ``MissionRawResult`` codes.

The callback (``*_async``) forms are used rather than the ``mavsdk.asyncio`` wrappers: those run
the blocking C calls in the default executor, where a call cannot be abandoned on timeout
(``asyncio.run`` would then wait for the thread at exit). Here a timed-out wait is abandoned,
the transfer cancelled, and late callbacks are ignored.

Endpoints are MAVSDK connection URLs (4.x syntax), normalized by
:func:`mavlink_bridge.endpoints.normalize_connection_url`; the MAVSDK waits are
:mod:`mavlink_bridge.mavsdk_async`'s.

Verification is :func:`mavlink_bridge.mission_compare.first_mismatch` (float32 precision, NaN
equal to NaN, ``current`` not compared). ArduPilot reports its *actual* home as seq 0 on
download, not the uploaded one, so for :attr:`Autopilot.ARDUPILOT` only seq and command of
item 0 are compared unless ``strict_home=True``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from mavlink_bridge.autopilot_params import FirmwareParam
from mavlink_bridge.endpoints import (
    normalize_connection_url,
    parse_endpoint_arg,
    parse_endpoints,
)
from mavlink_bridge.errors import (
    AutopilotMismatchError,
    DiscoveryTimeoutError,
    EndpointError,
    FenceMismatchError,
    MissionProtocolError,
    UploadError,
    UploadTimeoutError,
)
from mavlink_bridge.fence import FENCE_MISSION_TYPE
from mavlink_bridge.mavsdk_async import (
    in_daemon_thread,
    raw_mission_items,
    resolver,
    route_mavsdk_log,
)
from mavlink_bridge.mission_compare import (
    COMPARED_FIELDS,
    ItemMismatch,
    first_mismatch,
    verified_prefix,
)
from mavlink_bridge.missions import Autopilot, Mission, MissionItem
from mavlink_bridge.param_upload import set_and_verify
from mavlink_bridge.upload_results import UploadResult, summarize

log = logging.getLogger(__name__)

__all__ = [  # the endpoint and comparison names are re-exported from their own modules
    "COMPARED_FIELDS",
    "DEFAULT_DISCOVERY_TIMEOUT_S",
    "DEFAULT_TIMEOUT_S",
    "DEFAULT_TRANSFER_TIMEOUT_S",
    "ItemMismatch",
    "UploadResult",
    "first_mismatch",
    "normalize_connection_url",
    "parse_endpoint_arg",
    "parse_endpoints",
    "route_mavsdk_log",
    "summarize",
    "upload_missions",
    "upload_missions_sync",
]

#: Default bound on everything one vehicle does (discovery, upload, download-back) [s].
DEFAULT_TIMEOUT_S = 60.0
#: Default bound on waiting for the vehicle's first autopilot heartbeat [s].
DEFAULT_DISCOVERY_TIMEOUT_S = 10.0
#: Default bound on one transfer attempt (MAVSDK gives up on its own after ~6 × 0.5 s per
#: unanswered message; a transfer is retried while the vehicle's time budget lasts) [s].
DEFAULT_TRANSFER_TIMEOUT_S = 20.0
#: Pause before retrying a transfer that ended with a transient result [s].
RETRY_BACKOFF_S = 0.5
#: Longest wait for MAVSDK to cancel a transfer or tear an instance down [s].
TEARDOWN_TIMEOUT_S = 5.0
#: Before a teardown, longest wait for the result callbacks of cancelled transfers [s]:
#: ``Mavsdk.destroy()`` while one of them is running inside MAVSDK crashed the process (SIGSEGV
#: in ``mission_raw``'s callback) when a transfer timed out.
CALLBACK_SETTLE_S = 3.0
#: Pause after the last callback returned, so MAVSDK's callback thread is out of it too [s].
CALLBACK_UNWIND_S = 0.05


# -- MAVSDK glue ---------------------------------------------------------------------------------
_TRANSIENT_NAMES = frozenset({"TIMEOUT", "BUSY", "NO_SYSTEM", "PROTOCOL_ERROR", "UNKNOWN"})
_TIMEOUT_NAMES = frozenset({"TIMEOUT", "NO_SYSTEM"})


class _Vehicle:
    """One vehicle's upload: a MAVSDK instance, its autopilot system and mission_raw plugin."""

    def __init__(
        self,
        vid: str,
        url: str,
        items: Sequence[MissionItem],
        autopilot: Autopilot,
        deadline: float,
        discovery_timeout_s: float,
        transfer_timeout_s: float,
        verify: bool,
        strict_home: bool,
        fence: Sequence[MissionItem] = (),
        params: Sequence[FirmwareParam] = (),
    ) -> None:
        self.vid, self.url, self.items, self.fence = vid, url, list(items), list(fence)
        self.params, self.params_verified = list(params), 0
        self.autopilot = autopilot
        self.deadline = deadline
        self.discovery_timeout_s = discovery_timeout_s
        self.transfer_timeout_s = transfer_timeout_s
        self.verify, self.strict_home = verify, strict_home
        self.mavsdk: Any = None
        self.plugin: Any = None
        self.system_id: int | None = None
        self.attempts = 0
        self.items_sent = 0
        self.items_verified = 0
        self.fence_sent = 0
        self.fence_verified = 0
        self._in_flight = 0
        """Transfers started whose result callback has not returned yet."""
        self._in_flight_lock = threading.Lock()

    def remaining(self) -> float:
        return self.deadline - time.monotonic()

    async def run(self) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.exceptions import MavsdkError

        if not self.items:
            raise UploadError(self.vid, "mission has no items")
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            self.mavsdk.add_any_connection_with_handle(self.url)
        except MavsdkError as exc:
            raise EndpointError(self.vid, self.url, f"cannot open ({exc})") from exc
        system = await self._discover()
        self.system_id = int(system.get_system_id())
        self._check_autopilot(system)
        if self.params:
            self.params_verified = await set_and_verify(
                self.vid, system, self.params, self.remaining
            )
        from mavsdk.plugins.mission_raw import MissionRaw

        self.plugin = MissionRaw(system)
        await self._transfer("upload")
        self.items_sent = len(self.items)
        log.info("%s: uploaded %d items to system %d", self.vid, self.items_sent, self.system_id)
        if self.verify:
            received = await self._transfer("download")
            skip_home = self.autopilot is Autopilot.ARDUPILOT and not self.strict_home
            mismatch = first_mismatch(self.items, received, skip_home=skip_home)
            self.items_verified = verified_prefix(mismatch, len(self.items))
            if mismatch is not None:
                raise mismatch.error(self.vid)
            log.info("%s: download-back matches all %d items", self.vid, self.items_verified)
        if self.fence:
            await self._upload_fence()

    async def _upload_fence(self) -> None:
        await self._transfer("fence upload")
        self.fence_sent = len(self.fence)
        log.info("%s: uploaded %d geofence items", self.vid, self.fence_sent)
        if not self.verify:
            return
        mismatch = first_mismatch(self.fence, await self._transfer("fence download"))
        self.fence_verified = verified_prefix(mismatch, len(self.fence))
        if mismatch is not None:
            m = mismatch
            raise FenceMismatchError(self.vid, m.seq, m.field, m.sent, m.received)
        log.info("%s: geofence download-back matches all %d items", self.vid, self.fence_sent)

    async def _discover(self) -> Any:
        timeout = min(self.discovery_timeout_s, max(0.0, self.remaining()))
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()
        handle = self.mavsdk.first_autopilot_async(timeout, resolver(loop, fut))
        try:
            system = await asyncio.wait_for(fut, timeout + 1.0)
        except asyncio.TimeoutError:
            system = None
        finally:
            self.mavsdk.cancel_first_autopilot(handle)
        if system is None:
            raise DiscoveryTimeoutError(self.vid, self.url, timeout)
        return system

    def _check_autopilot(self, system: Any) -> None:
        from mavsdk import Autopilot as MavsdkAutopilot

        found = MavsdkAutopilot(system.autopilot_type())
        known = {MavsdkAutopilot.PX4: Autopilot.PX4, MavsdkAutopilot.ARDUPILOT: Autopilot.ARDUPILOT}
        if found in known and known[found] is not self.autopilot:
            raise AutopilotMismatchError(self.vid, self.autopilot.value, known[found].value)
        if found not in known:
            log.warning(
                "%s: system %s reports autopilot %s; sending %s items as given",
                self.vid,
                self.system_id,
                found.name,
                self.autopilot.value,
            )

    def _start(self, stage: str, resolve: Callable[[Any], None]) -> None:
        with self._in_flight_lock:
            self._in_flight += 1

        def done(value: Any) -> None:
            try:
                resolve(value)
            finally:
                with self._in_flight_lock:
                    self._in_flight -= 1

        if stage == "upload":
            self.plugin.upload_mission_async(
                raw_mission_items(self.items), lambda result, _ud: done((result, None))
            )
        elif stage == "fence upload":
            self.plugin.upload_geofence_async(
                raw_mission_items(self.fence, FENCE_MISSION_TYPE),
                lambda result, _ud: done((result, None)),
            )
        elif stage == "fence download":
            self.plugin.download_geofence_async(lambda result, items, _ud: done((result, items)))
        else:
            self.plugin.download_mission_async(lambda result, items, _ud: done((result, items)))

    async def _settle_callbacks(self) -> None:
        """Wait (bounded) until no result callback can still be running inside MAVSDK."""
        deadline = time.monotonic() + CALLBACK_SETTLE_S
        while self._in_flight > 0 and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if self._in_flight > 0:
            log.debug(
                "%s: %d transfer callback(s) never came; tearing down anyway",
                self.vid,
                self._in_flight,
            )
        await asyncio.sleep(CALLBACK_UNWIND_S)

    async def _transfer(self, stage: str) -> Any:
        """One stage, retried on transient results until the vehicle's deadline."""
        from mavsdk.plugins.mission_raw import MissionRawResult

        started = time.monotonic()
        attempts = 0
        last = ""  # the last MAVSDK result name seen, kept across attempts that gave none
        while True:
            budget = min(self.transfer_timeout_s, self.remaining())
            if budget <= 0.05:
                break
            attempts += 1
            self.attempts += 1
            loop = asyncio.get_running_loop()
            fut: asyncio.Future[Any] = loop.create_future()
            self._start(stage, resolver(loop, fut))
            try:
                result, data = await asyncio.wait_for(fut, budget)
            except asyncio.TimeoutError:
                cancel = (
                    self.plugin.cancel_mission_upload
                    if stage.endswith("upload")
                    else self.plugin.cancel_mission_download
                )
                await in_daemon_thread(cancel, min(TEARDOWN_TIMEOUT_S, 1.0), f"{self.vid} cancel")
                log.warning(
                    "%s: %s attempt %d gave no result in %.1f s", self.vid, stage, attempts, budget
                )
                continue
            result = MissionRawResult(result)
            if result is MissionRawResult.SUCCESS:
                return data
            last = result.name
            if last not in _TRANSIENT_NAMES:
                raise MissionProtocolError(self.vid, stage, last)
            log.warning("%s: %s attempt %d ended %s; retrying", self.vid, stage, attempts, last)
            await asyncio.sleep(min(RETRY_BACKOFF_S, max(0.0, self.remaining())))
        elapsed = time.monotonic() - started
        if last and last not in _TIMEOUT_NAMES:
            raise MissionProtocolError(self.vid, stage, f"{last} (after {attempts} attempt(s))")
        raise UploadTimeoutError(self.vid, stage, elapsed, attempts, last)

    async def close(self) -> None:
        if self.mavsdk is not None:
            await self._settle_callbacks()
            mav, self.mavsdk, self.plugin = self.mavsdk, None, None
            await in_daemon_thread(mav.destroy, TEARDOWN_TIMEOUT_S, f"{self.vid} teardown")


async def _upload_one(vehicle: _Vehicle, total_s: float) -> UploadResult:
    t0 = time.monotonic()
    error: UploadError | None = None
    try:
        # Belt and braces: every wait inside is bounded already.
        await asyncio.wait_for(vehicle.run(), total_s + 2.0)
    except UploadError as exc:
        error = exc
    except asyncio.TimeoutError:
        error = UploadTimeoutError(vehicle.vid, "upload", time.monotonic() - t0, vehicle.attempts)
    except Exception as exc:  # noqa: BLE001 - one vehicle's bug must not sink the others
        log.exception("%s: unexpected error during upload", vehicle.vid)
        error = UploadError(vehicle.vid, f"unexpected {type(exc).__name__}: {exc}")
    finally:
        await vehicle.close()
    elapsed = time.monotonic() - t0
    if error is not None:
        log.error("%s", error)
    return UploadResult(
        vehicle_id=vehicle.vid,
        ok=error is None,
        items_sent=vehicle.items_sent,
        items_verified=vehicle.items_verified,
        error=None if error is None else str(error),
        elapsed_s=elapsed,
        system_id=vehicle.system_id,
        attempts=vehicle.attempts,
        exception=error,
        fence_items_sent=vehicle.fence_sent,
        fence_items_verified=vehicle.fence_verified,
        params_verified=vehicle.params_verified,
    )


def _items_of(mission: Mission | Sequence[MissionItem]) -> list[MissionItem]:
    return list(mission.items if isinstance(mission, Mission) else mission)


def _autopilot_of(autopilot: Any, vid: str, mission: Any) -> Autopilot:
    if isinstance(autopilot, Mapping):
        if vid in autopilot:
            return Autopilot(autopilot[vid])
        if isinstance(mission, Mission):
            return mission.autopilot
        raise UploadError(vid, "no autopilot given for this vehicle")
    return Autopilot(autopilot)


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    return v


async def upload_missions(
    missions: Mapping[str, Mission | Sequence[MissionItem]],
    endpoints: Mapping[str, str],
    autopilot: Autopilot | str | Mapping[str, Autopilot | str] = Autopilot.PX4,
    *,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    discovery_timeout_s: float = DEFAULT_DISCOVERY_TIMEOUT_S,
    transfer_timeout_s: float = DEFAULT_TRANSFER_TIMEOUT_S,
    verify: bool = True,
    strict_home: bool = False,
    route_log: bool = True,
    fences: Mapping[str, Sequence[MissionItem]] | None = None,
    params: Mapping[str, Sequence[FirmwareParam]] | None = None,
) -> dict[str, UploadResult]:
    """Upload every vehicle's mission concurrently and verify it by downloading it back.

    Args:
        missions: ``{vehicle_id: items}`` (a :class:`~mavlink_bridge.missions.Mission` or its
            ``items``), exactly the MISSION_ITEM_INT list to send (ArduPilot: seq 0 = home).
        endpoints: ``{vehicle_id: MAVSDK connection URL}``; see :func:`normalize_connection_url`.
        autopilot: what the items are for, one for all or ``{vehicle_id: autopilot}`` (a
            ``Mission`` not named there uses its own). A vehicle whose heartbeat reports the
            other flight stack is refused; a generic/unknown autopilot gets a warning.
        timeout_s: bound on each vehicle's discovery + upload + download-back; the vehicles
            run concurrently, so the call returns within about ``timeout_s`` + teardown.
        discovery_timeout_s: bound on waiting for the first autopilot heartbeat.
        transfer_timeout_s: bound on one transfer attempt (retried on transient results).
        verify: download the mission back and compare it.
        strict_home: also compare ArduPilot's seq 0 beyond seq and command.
        route_log: route MAVSDK's own log lines into Python logging (:func:`route_mavsdk_log`).
        fences: ``{vehicle_id: fence items}`` (:func:`mavlink_bridge.fence.fence_items`) to
            upload (and verify) after each vehicle's mission; vehicles not named get none.
        params: ``{vehicle_id: parameters}`` to set and read back before each mission.

    Returns:
        ``{vehicle_id: UploadResult}`` in the order of ``missions``. Per-vehicle failures are
        results (``ok`` False, ``error`` naming the vehicle), never exceptions.

    Raises:
        EndpointError: a vehicle without an endpoint, a malformed or duplicated endpoint.
        ValueError: a non-positive timeout.
    """
    timeout_s = _check_positive("timeout_s", timeout_s)
    discovery_timeout_s = _check_positive("discovery_timeout_s", discovery_timeout_s)
    transfer_timeout_s = _check_positive("transfer_timeout_s", transfer_timeout_s)
    urls: dict[str, str] = {}
    seen: dict[str, str] = {}
    for vid in missions:
        if vid not in endpoints:
            raise EndpointError(vid, "", "no endpoint given for this vehicle")
        url = normalize_connection_url(endpoints[vid], vid)
        if url in seen:
            raise EndpointError(vid, url, f"already used by {seen[url]}")
        seen[url] = vid
        urls[vid] = url
    extra = sorted(set(endpoints) - set(missions))
    if extra:
        log.warning("endpoints without a mission ignored: %s", ", ".join(extra))
    if route_log:
        route_mavsdk_log()

    deadline = time.monotonic() + timeout_s
    vehicles: list[_Vehicle] = []
    early: dict[str, UploadResult] = {}
    for vid, mission in missions.items():
        try:
            ap = _autopilot_of(autopilot, vid, mission)
        except (UploadError, ValueError) as exc:
            err = exc if isinstance(exc, UploadError) else UploadError(vid, str(exc))
            early[vid] = UploadResult(vid, False, 0, 0, str(err), 0.0, exception=err)
            continue
        vehicles.append(
            _Vehicle(
                vid,
                urls[vid],
                _items_of(mission),
                ap,
                deadline,
                discovery_timeout_s,
                transfer_timeout_s,
                verify,
                strict_home,
                (fences or {}).get(vid, ()),
                (params or {}).get(vid, ()),
            )
        )
    done = await asyncio.gather(*(_upload_one(v, timeout_s) for v in vehicles))
    by_id = {r.vehicle_id: r for r in done} | early
    return {vid: by_id[vid] for vid in missions}


def upload_missions_sync(
    missions: Mapping[str, Mission | Sequence[MissionItem]],
    endpoints: Mapping[str, str],
    autopilot: Autopilot | str | Mapping[str, Autopilot | str] = Autopilot.PX4,
    **kwargs: Any,
) -> dict[str, UploadResult]:
    """:func:`upload_missions` for synchronous callers (the CLI); same arguments and results.

    Runs its own event loop; called from inside a running loop, it runs in a helper thread.
    """
    coro_args = (missions, endpoints, autopilot)
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return asyncio.run(upload_missions(*coro_args, **kwargs))
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["result"] = asyncio.run(upload_missions(*coro_args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="upload-missions", daemon=True)
    worker.start()
    worker.join()
    if "error" in box:
        raise box["error"]
    return box["result"]
