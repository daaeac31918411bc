"""Simulated PX4 vehicles on a virtual clock, for protocol-timing tests without real seconds.

:class:`VirtualSwarm` is a :class:`mavlink_bridge.clock.Clock`: the streamer or uploader under
test reads its time from :meth:`monotonic` and waits through :meth:`wait`, and each wait
advances the virtual time instead of sleeping — to the caller's deadline or to the next 10 ms
vehicle tick, whichever comes first (trio's ``autojump_clock`` in spirit). At each tick every
vehicle — the real :class:`sim.mavlink_vehicle.Vehicle` (modes, PX4 offboard rules, command
ACKs, mission server, telemetry timers) on a point-mass model — reads the datagrams sent to it,
moves, and sends what is due. Datagrams travel over real UDP sockets on 127.0.0.1, so the caller
uses its real pymavlink connections and datagram filter; loopback delivery is immediate, so
the run is deterministic: the same calls give the same times, to the microsecond.

Faults are scheduled on the virtual time (:meth:`silence`, :meth:`mute_telemetry`,
:meth:`drop`), and every datagram is recorded with its virtual time (:attr:`received`,
:attr:`sent`) for the assertions.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as m2

from mavlink_bridge.frames import VehicleOrigin
from sim.controller import ControllerGains
from sim.mavlink_vehicle import Vehicle, VehicleConfig

#: Virtual tick of the vehicles [s] (they read, move and send once per tick).
TICK_S = 0.01
HOME = (47.397742, 8.545594, 488.0)


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free on 127.0.0.1 right now."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass
class VirtualVehicle:
    """One vehicle of the swarm: its socket, model state and fault switches."""

    vehicle: Vehicle
    sock: socket.socket
    peer: tuple[str, int]
    """The streamer's (or uploader's) listening address."""
    silent_from_s: float = math.inf
    """From this virtual time on the vehicle sends nothing at all."""
    telemetry_muted_from_s: float = math.inf
    """From this virtual time on it sends no LOCAL_POSITION_NED (heartbeats go on)."""
    drop: Callable[[object], bool] | None = None
    """Incoming messages for which this returns True are lost on the way."""
    received: list[tuple[float, object]] = field(default_factory=list)
    """Every message it received, with the virtual time."""
    sent: list[tuple[float, object]] = field(default_factory=list)
    """Every message it sent, with the virtual time."""


class VirtualSwarm:
    """N simulated PX4 vehicles and the virtual time (see the module docstring)."""

    def __init__(
        self,
        starts_enu: Sequence[Sequence[float]],
        ports: Sequence[int],
        signing_key: bytes | None = None,
    ) -> None:
        self.t = 1000.0
        self.mark_s = self.t
        """A virtual time the test marks (e.g. the stream clock's origin) [s]."""
        self._ticks = 0
        self._t_origin = self.t
        self._uplink = m2.MAVLink(None, srcSystem=255, srcComponent=190)  # parses what they get
        self._downlink = m2.MAVLink(None, srcSystem=255, srcComponent=190)  # what they send
        for parser in (self._uplink, self._downlink):
            parser.robust_parsing = True
        self.vehicles: list[VirtualVehicle] = []
        for i, (start, port) in enumerate(zip(starts_enu, ports, strict=True)):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            start_arr = np.asarray(start, dtype=float)
            cfg = VehicleConfig(
                i + 1, start_arr.copy(), start_arr.copy(), HOME, 1.0, 5.0, 5.0, step_s=TICK_S
            )
            vehicle = Vehicle(cfg, self._sender(i), ControllerGains(), signing_key)
            self.vehicles.append(VirtualVehicle(vehicle, sock, ("127.0.0.1", int(port))))

    # -- the Clock protocol ------------------------------------------------------------------
    def monotonic(self) -> float:
        """The virtual time [s]."""
        return self.t

    def wait(self, fds: Sequence[int], timeout_s: float) -> None:
        """Advance to the caller's deadline or the next vehicle tick (then run it)."""
        target = self.t + max(0.0, timeout_s)
        next_tick = self._t_origin + (self._ticks + 1) * TICK_S
        if target < next_tick - 1e-12:
            self.t = target
            return
        self._ticks += 1
        self.t = next_tick
        self._step()

    # -- faults ------------------------------------------------------------------------------
    def silence(self, index: int, at_s: float) -> None:
        """Vehicle ``index`` sends nothing from virtual time ``at_s`` on."""
        self.vehicles[index].silent_from_s = at_s

    def mute_telemetry(self, index: int, at_s: float) -> None:
        """Vehicle ``index`` stops LOCAL_POSITION_NED from ``at_s`` on (heartbeats go on)."""
        self.vehicles[index].telemetry_muted_from_s = at_s

    # -- helpers -----------------------------------------------------------------------------
    def origins(self, ids: Sequence[str]) -> dict[str, VehicleOrigin]:
        """Each vehicle's EKF origin (its ground start) as the streamer's origin map."""
        return {
            vid: VehicleOrigin.from_enu_offset(vv.vehicle.cfg.origin_enu)
            for vid, vv in zip(ids, self.vehicles, strict=True)
        }

    def endpoints(self, ids: Sequence[str]) -> dict[str, str]:
        """``udpin://127.0.0.1:PORT@SYSID`` per vehicle id."""
        return {
            vid: f"udpin://{vv.peer[0]}:{vv.peer[1]}@{vv.vehicle.sysid}"
            for vid, vv in zip(ids, self.vehicles, strict=True)
        }

    def close(self) -> None:
        for vv in self.vehicles:
            vv.sock.close()

    # -- internals ---------------------------------------------------------------------------
    def _sender(self, index: int) -> Callable[[bytes], None]:
        """Vehicle ``index``'s way out (it sends only once the swarm is built)."""

        def send(data: bytes) -> None:
            vv = self.vehicles[index]
            if self.t >= vv.silent_from_s:
                return
            msgs = self._downlink.parse_buffer(data) or []
            if self.t >= vv.telemetry_muted_from_s and any(
                m.get_type() == "LOCAL_POSITION_NED" for m in msgs
            ):
                return
            vv.sent.extend((self.t, m) for m in msgs)
            try:
                vv.sock.sendto(data, vv.peer)
            except OSError:  # nobody listening yet (ECONNREFUSED from an earlier send)
                pass

        return send

    def _step(self) -> None:
        for vv in self.vehicles:
            self._receive(vv)
            v = vv.vehicle
            acc = v.force(self.t) / v.cfg.mass_kg
            vel = v.vel + acc * TICK_S
            pos = v.pos + vel * TICK_S
            v.tick(self.t, pos, vel)

    def _receive(self, vv: VirtualVehicle) -> None:
        while True:
            try:
                data = vv.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            msgs = self._uplink.parse_buffer(data) or []
            if vv.drop is not None and any(vv.drop(m) for m in msgs):
                continue
            vv.received.extend((self.t, m) for m in msgs)
            vv.vehicle.handle_datagram(data, self.t)
