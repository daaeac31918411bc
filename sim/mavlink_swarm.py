"""N simulated PX4-like vehicles in one pybullet world, each a MAVLink 2 endpoint on UDP.

Port layout (like PX4 SITL instance ``i``, ``ROMFS/.../px4-rc.mavlink``)
    Vehicle ``i`` (0-based) is ``MAV_SYS_ID = i + 1``, component 1, bound to
    ``127.0.0.1:(base_port + 40 + i)`` (PX4: ``udp_offboard_port_local = 14580 + i``) and
    sending to ``127.0.0.1:(base_port + i)`` (PX4: ``udp_offboard_port_remote = 14540 + i``),
    which is where MAVSDK/MAVROS/pymavlink listen (``udpin``). Like PX4 it then replies to the
    address that last sent to it.

Loop
    One background thread steps the pybullet world (:class:`sim.world.World`, no gravity: the
    thrust is the net force) at ``physics_hz`` in real time × ``speed_factor`` and, every step,
    drains every vehicle's non-blocking socket, lets each vehicle handle what arrived, send its
    due telemetry and compute its force. All vehicle times (``time_boot_ms``, timeouts, fault
    times) are simulator time ``step / physics_hz``. If the host falls more than 0.25 s behind,
    the loop drops the backlog instead of racing (simulator time then lags wall time).

Signing key file
    ``signing_key`` is either the 32 key bytes or the path of a file holding the key as 64 hex
    characters (surrounding whitespace ignored) or as exactly 32 raw bytes.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

import numpy as np
import pymap3d
from numpy.typing import ArrayLike

from mavlink_bridge.errors import BridgeError
from mavlink_bridge.signing import KEY_BYTES, load_signing_key_file
from sim.controller import ControllerGains
from sim.errors import SwarmConfigError, SwarmLoopError
from sim.faults import Faults, VehicleFaultState
from sim.mavlink_vehicle import Vehicle, VehicleConfig
from sim.telemetry import DEFAULT_RATES_HZ
from sim.world import World

log = logging.getLogger(__name__)

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL default home (Zurich)
SOURCE_PORT_OFFSET = 40
"""Vehicle i is bound to base + offset + i (PX4 SITL: 14580 + i for 14540 + i). Above 40
vehicles the offset grows to the count, so no vehicle binds another's client port."""
DEFAULT_SPACING_M = 5.0
SPHERE_RADIUS_M = 0.25
MAX_DATAGRAMS_PER_STEP = 256
MAX_LAG_S = 0.25
JOIN_TIMEOUT_S = 5.0


def source_offset(count: int) -> int:
    """Port offset of the vehicles' own sockets: PX4 SITL's 40, or ``count`` above 40."""
    return max(SOURCE_PORT_OFFSET, count)


def load_signing_key(key: bytes | str | os.PathLike[str]) -> bytes:
    """The 32-byte secret key: given directly, or read from a file (64 hex chars or 32 bytes,
    :func:`mavlink_bridge.signing.load_signing_key_file`)."""
    if isinstance(key, bytes | bytearray):
        if len(key) != KEY_BYTES:
            raise SwarmConfigError("signing_key", f"{len(key)} bytes, need {KEY_BYTES}")
        return bytes(key)
    try:
        return load_signing_key_file(key)
    except BridgeError as err:
        raise SwarmConfigError("signing_key", str(err)) from None


def _as_points(value: ArrayLike, count: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (count, 3) or not np.all(np.isfinite(arr)):
        raise SwarmConfigError(
            name, f"need {count} finite ENU points (shape ({count}, 3)), got shape {arr.shape}"
        )
    return arr


def _per_vehicle(value: ArrayLike, count: int, name: str) -> np.ndarray:
    arr = (
        np.broadcast_to(np.asarray(value, dtype=float), (count,)).copy()
        if np.ndim(value) == 0
        else np.asarray(value, dtype=float)
    )
    if arr.shape != (count,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise SwarmConfigError(name, f"need a positive number or {count} positive numbers")
    return arr


def _check_swarm(count: int, base_port: int, speed_factor: float, physics_hz: float) -> None:
    """Refuse a vehicle count, port range, speed factor or physics rate out of range."""
    if not (isinstance(count, int) and 1 <= count <= 250):
        raise SwarmConfigError("count", f"{count!r} must be an int in [1, 250]")
    if not (
        isinstance(base_port, int)
        and 1024 <= base_port
        and base_port + source_offset(count) + count <= 65535
    ):
        raise SwarmConfigError("base_port", f"{base_port!r} leaves no room for {count} vehicles")
    if not (np.isfinite(speed_factor) and 0.01 <= speed_factor <= 100):
        raise SwarmConfigError("speed_factor", f"{speed_factor!r} must be in [0.01, 100]")
    if not (np.isfinite(physics_hz) and 10 <= physics_hz <= 10_000):
        raise SwarmConfigError("physics_hz", f"{physics_hz!r} must be in [10, 10000]")


class SimSwarm:
    """The simulated swarm: ``with SimSwarm(2, base_port=16540) as swarm: ...``.

    Args:
        count: number of vehicles (system ids 1..count).
        base_port: the clients' first UDP port (vehicle i sends to ``base_port + i``; it is
            bound to ``base_port + 40 + i``).
        speed_factor: simulator seconds per wall-clock second.
        starts_enu: (count, 3) start positions [m, world ENU]; default a row along east,
            5 m apart, at z = 0. The start altitude is the vehicle's ground.
        origins_enu: (count, 3) local (EKF) origins [m, world ENU]; default the starts.
        home: geodetic (lat°, lon°, alt m AMSL) of the world origin, from which each
            vehicle's home (the geodetic position of its local origin) is derived; or a
            sequence of ``count`` such tuples, one per vehicle, used as is.
        mass_kg, max_force_n, max_speed_m_s: per-vehicle limits (scalar or one per vehicle).
        faults: :class:`sim.faults.Faults`, or None.
        signing_key: 32 key bytes or a key file path (see module doc), or None.
        physics_hz: physics rate [Hz].
        gains: position-loop gains (default :class:`ControllerGains`).
        rates_hz: telemetry rates by MAVLink message id overriding ``DEFAULT_RATES_HZ``.
        firmware: "px4" or "ardupilot": every vehicle's parameters, heartbeat autopilot and
            AUTO.MISSION model (:class:`sim.mavlink_vehicle.VehicleConfig`).
    """

    def __init__(
        self,
        count: int,
        base_port: int = 14540,
        speed_factor: float = 1.0,
        starts_enu: ArrayLike | None = None,
        origins_enu: ArrayLike | None = None,
        home: ArrayLike = DEFAULT_HOME,
        mass_kg: ArrayLike = 1.0,
        max_force_n: ArrayLike = 2.0,
        max_speed_m_s: ArrayLike = 5.0,
        faults: Faults | None = None,
        signing_key: bytes | str | os.PathLike[str] | None = None,
        physics_hz: float = 240.0,
        gains: ControllerGains | None = None,
        rates_hz: dict[int, float] | None = None,
        firmware: str = "px4",
    ) -> None:
        _check_swarm(count, base_port, speed_factor, physics_hz)
        if firmware not in ("px4", "ardupilot"):
            raise SwarmConfigError("firmware", f"{firmware!r} is not px4 or ardupilot")
        self.firmware = firmware
        self.count, self.base_port = count, base_port
        self.speed_factor, self.physics_hz = float(speed_factor), float(physics_hz)
        if starts_enu is None:
            starts_enu = [[DEFAULT_SPACING_M * i, 0.0, 0.0] for i in range(count)]
        self.starts = _as_points(starts_enu, count, "starts_enu")
        self.origins = (
            self.starts.copy()
            if origins_enu is None
            else _as_points(origins_enu, count, "origins_enu")
        )
        masses = _per_vehicle(mass_kg, count, "mass_kg")
        configs = self._configs(home, masses, max_force_n, max_speed_m_s, rates_hz)
        self.faults = faults or Faults()
        self.faults.validate(count)
        key = None if signing_key is None else load_signing_key(signing_key)
        gains = gains or ControllerGains()
        self._fault_state = [
            VehicleFaultState(self.faults.for_vehicle(i + 1), self.faults.seed, i + 1)
            for i in range(count)
        ]
        self._remote = [("127.0.0.1", base_port + i) for i in range(count)]
        self._socks: list[socket.socket] = []
        self._send_errors = [0] * count
        self.vehicles = [Vehicle(cfg, self._sender(i), gains, key) for i, cfg in enumerate(configs)]
        self._masses = masses
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._world: World | None = None
        self._step = 0
        self._pos = self.starts.copy()
        self._vel = np.zeros((count, 3))
        self._sim_t = 0.0

    def _configs(
        self,
        home: ArrayLike,
        masses: np.ndarray,
        max_force_n: ArrayLike,
        max_speed_m_s: ArrayLike,
        rates_hz: dict[int, float] | None,
    ) -> list[VehicleConfig]:
        """Every vehicle's configuration (system id i + 1, its start, origin and home)."""
        homes = self._homes(home)
        forces = _per_vehicle(max_force_n, self.count, "max_force_n")
        speeds = _per_vehicle(max_speed_m_s, self.count, "max_speed_m_s")
        rates = {**DEFAULT_RATES_HZ, **(rates_hz or {})}
        return [
            VehicleConfig(
                i + 1,
                self.starts[i].copy(),
                self.origins[i].copy(),
                homes[i],
                float(masses[i]),
                float(forces[i]),
                float(speeds[i]),
                dict(rates),
                firmware=self.firmware,
                step_s=1.0 / self.physics_hz,
            )
            for i in range(self.count)
        ]

    def _homes(self, home: ArrayLike) -> list[tuple[float, float, float]]:
        arr = np.asarray(home, dtype=float)
        if arr.shape == (3,):
            out = []
            for o in self.origins:
                lat, lon, alt = pymap3d.enu2geodetic(o[0], o[1], o[2], *arr.tolist())
                out.append((float(lat), float(lon), float(alt)))
            return out
        if arr.shape == (self.count, 3) and np.all(np.isfinite(arr)):
            return [(float(h[0]), float(h[1]), float(h[2])) for h in arr]
        raise SwarmConfigError("home", f"need (lat, lon, alt) or {self.count} of them")

    # ---------------------------------------------------------------- life
    def start(self) -> SimSwarm:
        if self._thread is not None:
            raise SwarmConfigError("start", "already started")
        try:
            for i in range(self.count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks.append(s)
                s.setblocking(False)
                s.bind(("127.0.0.1", self.base_port + source_offset(self.count) + i))
        except OSError as err:
            self._close_sockets()
            port = self.base_port + source_offset(self.count) + len(self._socks) - 1
            raise SwarmConfigError("base_port", f"cannot bind 127.0.0.1:{port}: {err}") from err
        self._world = World(
            self._masses,
            SPHERE_RADIUS_M,
            self.starts,
            np.zeros((self.count, 3)),
            self.physics_hz,
            gravity=False,
        )
        self._thread = threading.Thread(target=self._run, name="sim-swarm", daemon=True)
        self._thread.start()
        log.info(
            "simulated swarm of %d vehicles started (ports %d.., sending to %d..)",
            self.count,
            self.base_port + source_offset(self.count),
            self.base_port,
        )
        return self

    def stop(self) -> None:
        """Stop the loop, join the thread, close sockets and pybullet (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)
            if self._thread.is_alive():  # pragma: no cover - a step never takes seconds
                log.error("simulator thread did not stop within %.0f s", JOIN_TIMEOUT_S)
            self._thread = None
        self._close_sockets()
        if self._world is not None:
            self._world.close()
            self._world = None
        if self._error is not None:
            err, self._error = self._error, None
            raise SwarmLoopError(f"simulator loop failed: {err}") from err

    def _close_sockets(self) -> None:
        for s in self._socks:
            s.close()
        self._socks = []

    def __enter__(self) -> SimSwarm:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ I/O
    def _sender(self, i: int) -> Callable[[bytes], None]:
        def send(data: bytes) -> None:
            fs = self._fault_state[i]
            if fs.killed(self._sim_t) or fs.drop_outgoing():
                return
            if fs.faults.delay_out_s > 0:
                fs.delayed_out.push(self._sim_t + fs.faults.delay_out_s, data, None)
            else:
                self._sendto(i, data)

        return send

    def _sendto(self, i: int, data: bytes) -> None:
        if not self._socks:
            return
        try:
            self._socks[i].sendto(data, self._remote[i])
        except OSError as err:  # e.g. buffer full; UDP is lossy anyway
            self._send_errors[i] += 1
            if self._send_errors[i] == 1:
                log.warning("vehicle %d: send to %s failed: %s", i + 1, self._remote[i], err)

    def _service_io(self, now_s: float) -> None:
        for i, (s, v, fs) in enumerate(
            zip(self._socks, self.vehicles, self._fault_state, strict=True)
        ):
            dead = fs.killed(now_s)
            for _ in range(MAX_DATAGRAMS_PER_STEP):
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if dead or fs.drop_incoming():
                    continue
                if fs.faults.delay_in_s > 0:
                    fs.delayed_in.push(now_s + fs.faults.delay_in_s, data, addr)
                else:
                    self._deliver(i, v, data, addr, now_s)
            for data, addr in fs.delayed_in.pop_due(now_s):
                if not dead:
                    self._deliver(i, v, data, addr, now_s)
            for data, _ in fs.delayed_out.pop_due(now_s):
                if not dead:
                    self._sendto(i, data)

    def _deliver(
        self, i: int, v: Vehicle, data: bytes, addr: tuple[str, int] | None, now_s: float
    ) -> None:
        if addr is not None:  # received datagrams always have one (DelayLine's type allows None)
            self._remote[i] = (addr[0], addr[1])
        v.handle_datagram(data, now_s)

    # ----------------------------------------------------------------- loop
    def _run(self) -> None:
        try:
            wall0 = time.monotonic()
            step0 = 0
            period = 1.0 / (self.physics_hz * self.speed_factor)
            while not self._stop.is_set():
                with self._lock:
                    self._iterate()
                target = wall0 + (self._step - step0) * period
                lag = target - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
                elif lag < -MAX_LAG_S:
                    wall0, step0 = time.monotonic(), self._step
        except BaseException as err:  # noqa: BLE001 - reported by stop()
            log.exception("simulator loop failed")
            self._error = err

    def _iterate(self) -> None:
        world = self._world
        if world is None:  # only if stop() closed it while the loop still ran
            raise RuntimeError("the simulated world is closed")
        now = self._step / self.physics_hz
        self._sim_t = now
        pos, vel = world.state()
        self._service_io(now)
        forces = np.zeros((self.count, 3))
        pb, cid = world.pb, world.cid
        for i, v in enumerate(self.vehicles):
            fs = self._fault_state[i]
            if fs.killed(now):
                if np.any(vel[i]):
                    pb.resetBaseVelocity(world.bodies[i], [0, 0, 0], [0, 0, 0], physicsClientId=cid)
                continue
            was_armed = v.armed
            v.tick(now, pos[i], vel[i])
            if not v.armed:
                if was_armed or np.any(vel[i]):
                    pb.resetBaseVelocity(world.bodies[i], [0, 0, 0], [0, 0, 0], physicsClientId=cid)
                continue
            forces[i] = v.force(now)
        world.step(forces, pos)
        self._step += 1
        self._pos, self._vel = pos, vel

    # ------------------------------------------------------------ snapshots
    def sim_time_s(self) -> float:
        return self._sim_t

    def positions_enu(self) -> np.ndarray:
        """(count, 3) positions [m, world ENU] at the latest physics step."""
        with self._lock:
            return np.array(self._pos, copy=True)

    def move_vehicle(self, index: int, position_enu: ArrayLike) -> None:
        """Put vehicle ``index`` (0-based) at ``position_enu`` [m, world ENU], at rest, before
        the next physics step (a test's teleport: e.g. into a fence zone)."""
        target = np.asarray(position_enu, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise SwarmConfigError("position_enu", "need 3 finite numbers")
        with self._lock:
            if self._world is None:
                raise SwarmConfigError("move_vehicle", "the swarm is not running")
            pos, _ = self._world.state()
            pos[index] = target
            self._world.place(pos)
            body = self._world.bodies[index]
            self._world.pb.resetBaseVelocity(
                body, [0, 0, 0], [0, 0, 0], physicsClientId=self._world.cid
            )
            self._pos = pos

    def stats(self) -> list[dict]:
        """Per vehicle: mode, armed, counters, fault counters, position."""
        with self._lock:
            out = []
            for i, v in enumerate(self.vehicles):
                fs = self._fault_state[i]
                d = v.stats()
                d.update(
                    datagrams_dropped_in=fs.dropped_in,
                    datagrams_dropped_out=fs.dropped_out,
                    killed=fs.killed(self._sim_t),
                    send_errors=self._send_errors[i],
                    remote=f"{self._remote[i][0]}:{self._remote[i][1]}",
                    position_enu=[float(x) for x in self._pos[i]],
                )
                out.append(d)
            return out


def run_swarm_until_interrupted(
    count: int,
    base_port: int = 14540,
    speed_factor: float = 1.0,
    duration_s: float | None = None,
    status_every_s: float = 10.0,
    **kwargs: Any,
) -> list[dict]:
    """Run a :class:`SimSwarm` until SIGINT/SIGTERM or ``duration_s`` (wall) and return its
    final :meth:`SimSwarm.stats`. Signal handlers are installed only from the main thread and
    restored afterwards. ``kwargs`` go to :class:`SimSwarm`."""
    done = threading.Event()
    previous: dict[signal.Signals, Callable[[int, FrameType | None], Any] | int | None] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: done.set())
    swarm = SimSwarm(count, base_port=base_port, speed_factor=speed_factor, **kwargs)
    try:
        swarm.start()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_status = time.monotonic() + status_every_s
        while not done.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            if not swarm.running:
                break
            if now >= next_status:
                next_status = now + status_every_s
                for s in swarm.stats():
                    log.info(
                        "vehicle %d: %s armed=%s setpoints=%d",
                        s["sysid"],
                        s["mode"],
                        s["armed"],
                        s["setpoints_received"],
                    )
            wait = 0.5 if t_end is None else max(0.0, min(0.5, t_end - now))
            done.wait(wait)
        return swarm.stats()
    finally:
        swarm.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


__all__: Sequence[str] = (
    "SimSwarm",
    "SwarmConfigError",
    "SwarmLoopError",
    "load_signing_key",
    "run_swarm_until_interrupted",
    "DEFAULT_HOME",
)
