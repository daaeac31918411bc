"""A lossy UDP relay for tests and fault injection.

::

    client (e.g. a vehicle, udpout) ──▶ listen_host:listen_port ┐
                                                                 │ UdpRelay (background thread)
    server (e.g. the uploader, udpin) ◀── ephemeral 127.0.0.1 ◀──┘

The relay binds a fixed *client-side* port; every datagram arriving there is forwarded (from an
ephemeral socket of its own) to the fixed *server-side* address. Datagrams the server sends back
to that ephemeral socket are forwarded to the client that spoke last. Each direction drops a
seeded fraction of datagrams (independent ``random.Random`` streams, so a given seed drops the
same datagram indices) and can delay them by a fixed time plus uniform jitter. Counters of
forwarded/dropped datagrams are kept per direction; loss can be changed while running.

One client at a time: replies always go to the most recent client address. The loop wakes at
least every :data:`POLL_S` seconds, so :meth:`UdpRelay.stop` returns promptly.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from enum import Enum

log = logging.getLogger(__name__)

#: Longest the relay thread sleeps between checks of its stop flag [s].
POLL_S = 0.05
#: Largest datagram handled [bytes].
MAX_DATAGRAM = 65535
#: Receive buffer asked for on both sockets (the kernel may cap it) [bytes].
RCVBUF_BYTES = 1 << 20


class Direction(str, Enum):
    """Which way a datagram travels through the relay."""

    #: From the client (the peer sending to the listen port) to the server address.
    TO_SERVER = "to_server"
    #: From the server back to the client.
    TO_CLIENT = "to_client"


@dataclass(frozen=True)
class DirectionStats:
    """Datagram counters of one direction."""

    forwarded: int
    dropped: int

    @property
    def total(self) -> int:
        """Datagrams seen (forwarded + dropped)."""
        return self.forwarded + self.dropped


@dataclass(frozen=True)
class RelayStats:
    """Counters of both directions, plus server datagrams with no client to go to."""

    to_server: DirectionStats
    to_client: DirectionStats
    unroutable: int


def _check_fraction(name: str, value: float) -> float:
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


class UdpRelay:
    """Relay UDP between ``listen_host:listen_port`` (client side) and ``target`` (server side).

    Args:
        listen_port: the client-side port bound (0 picks a free one, see :attr:`listen_address`).
        target: ``(host, port)`` the client's datagrams are forwarded to.
        listen_host: interface bound for the client side (default loopback).
        drop_to_server / drop_to_client: fraction of datagrams dropped in each direction.
        delay_s / jitter_s: every forwarded datagram is held ``delay_s + U(0, jitter_s)`` [s].
        seed: seeds the drop (and jitter) decisions; direction streams are independent.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(
        self,
        listen_port: int,
        target: tuple[str, int],
        *,
        listen_host: str = "127.0.0.1",
        drop_to_server: float = 0.0,
        drop_to_client: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        if delay_s < 0 or jitter_s < 0:
            raise ValueError("delay_s and jitter_s must be ≥ 0")
        self.target = (str(target[0]), int(target[1]))
        self._drop = {
            Direction.TO_SERVER: _check_fraction("drop_to_server", drop_to_server),
            Direction.TO_CLIENT: _check_fraction("drop_to_client", drop_to_client),
        }
        self.delay_s = float(delay_s)
        self.jitter_s = float(jitter_s)
        self._rng = {
            Direction.TO_SERVER: random.Random(f"{seed}:to_server"),
            Direction.TO_CLIENT: random.Random(f"{seed}:to_client"),
        }
        self._forwarded = dict.fromkeys(Direction, 0)
        self._dropped = dict.fromkeys(Direction, 0)
        self._unroutable = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client_addr: tuple[str, int] | None = None
        self._queue: list[tuple[float, int, Direction, bytes]] = []
        self._tiebreak = itertools.count()

        self._client_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._server_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._client_sock.bind((listen_host, int(listen_port)))
            loopback = self.target[0].startswith("127.") or self.target[0] == "localhost"
            self._server_sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))
        except OSError:
            self._client_sock.close()
            self._server_sock.close()
            raise
        for sock in (self._client_sock, self._server_sock):
            sock.setblocking(False)
            try:  # room for bursts while the relay thread waits for the GIL
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            except OSError:
                pass

    # -- configuration ---------------------------------------------------------------------------
    @property
    def listen_address(self) -> tuple[str, int]:
        """The bound client-side ``(host, port)``."""
        host, port = self._client_sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def listen_port(self) -> int:
        """The bound client-side port."""
        return self.listen_address[1]

    def set_loss(self, to_server: float | None = None, to_client: float | None = None) -> None:
        """Change the drop fractions (None keeps a direction's current value); thread-safe."""
        with self._lock:
            if to_server is not None:
                self._drop[Direction.TO_SERVER] = _check_fraction("to_server", to_server)
            if to_client is not None:
                self._drop[Direction.TO_CLIENT] = _check_fraction("to_client", to_client)

    def loss(self, direction: Direction) -> float:
        """The current drop fraction of ``direction``."""
        with self._lock:
            return self._drop[Direction(direction)]

    @property
    def stats(self) -> RelayStats:
        """A snapshot of the counters."""
        with self._lock:
            return RelayStats(
                to_server=DirectionStats(
                    self._forwarded[Direction.TO_SERVER], self._dropped[Direction.TO_SERVER]
                ),
                to_client=DirectionStats(
                    self._forwarded[Direction.TO_CLIENT], self._dropped[Direction.TO_CLIENT]
                ),
                unroutable=self._unroutable,
            )

    # -- life cycle ------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """Whether the relay thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> UdpRelay:
        """Start the relay thread (once)."""
        if self._thread is not None:
            raise RuntimeError("relay already started")
        self._thread = threading.Thread(
            target=self._run, name=f"udp-relay:{self.listen_port}->{self.target[1]}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (waiting at most ``timeout_s``) and close the sockets. Idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("udp relay thread did not stop within %.1f s", timeout_s)
        self._client_sock.close()
        self._server_sock.close()

    def __enter__(self) -> UdpRelay:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop --------------------------------------------------------------------------------
    def _admit(self, direction: Direction, data: bytes, now: float) -> None:
        with self._lock:
            drop = self._rng[direction].random() < self._drop[direction]
            if drop:
                self._dropped[direction] += 1
                return
            hold = self.delay_s
            if self.jitter_s > 0:
                hold += self._rng[direction].uniform(0.0, self.jitter_s)
        if hold <= 0:
            self._send(direction, data)
        else:
            heapq.heappush(self._queue, (now + hold, next(self._tiebreak), direction, data))

    def _send(self, direction: Direction, data: bytes) -> None:
        try:
            if direction is Direction.TO_SERVER:
                self._server_sock.sendto(data, self.target)
            else:
                if self._client_addr is None:
                    with self._lock:
                        self._unroutable += 1
                    return
                self._client_sock.sendto(data, self._client_addr)
        except OSError as exc:  # e.g. ECONNREFUSED reported for an earlier datagram
            log.debug("udp relay: send %s failed: %s", direction.value, exc)
            with self._lock:
                self._dropped[direction] += 1
            return
        with self._lock:
            self._forwarded[direction] += 1

    def _drain(self, sock: socket.socket, direction: Direction, now: float) -> None:
        for _ in range(256):  # bounded burst per wake-up
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP port unreachable from a previous send
                log.debug("udp relay: receive %s: %s", direction.value, exc)
                continue
            if direction is Direction.TO_SERVER:
                self._client_addr = (str(addr[0]), int(addr[1]))
            elif self._client_addr is None:
                with self._lock:
                    self._unroutable += 1
                continue
            self._admit(direction, data, now)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        try:
            sel.register(self._client_sock, selectors.EVENT_READ, Direction.TO_SERVER)
            sel.register(self._server_sock, selectors.EVENT_READ, Direction.TO_CLIENT)
            while not self._stop.is_set():
                now = time.monotonic()
                while self._queue and self._queue[0][0] <= now:
                    _, _, direction, data = heapq.heappop(self._queue)
                    self._send(direction, data)
                wait = POLL_S
                if self._queue:
                    wait = max(0.0, min(wait, self._queue[0][0] - now))
                for key, _ in sel.select(wait):
                    self._drain(key.fileobj, key.data, time.monotonic())  # type: ignore[arg-type]
        except OSError as exc:
            if not self._stop.is_set():
                log.error("udp relay stopped on error: %s", exc)
        finally:
            sel.close()
