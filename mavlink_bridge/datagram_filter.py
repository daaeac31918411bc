"""Cheap screening of UDP datagrams before pymavlink's (pure-Python) parser sees them.

MAVLink over UDP puts whole frames in a datagram (PX4: one frame each; ArduPilot and routers
may pack several). :func:`screen_frames` walks the frames of a datagram using only their
headers and accepts it only when it is *exactly* a sequence of whole frames:

* MAVLink 2: magic ``0xFD``, header 10 bytes (magic, len, incompat_flags, compat_flags, seq,
  sysid, compid, msgid×3), payload ``len``, CRC 2, and a 13-byte signature when
  ``incompat_flags`` has ``MAVLINK_IFLAG_SIGNED`` (0x01); any other incompat bit is invalid.
* MAVLink 1: magic ``0xFE``, header 6 bytes (magic, len, seq, sysid, compid, msgid), payload
  ``len``, CRC 2.

Anything else (other magic, declared lengths that do not add up to the datagram's length,
more than :data:`MAX_FRAMES_PER_DATAGRAM` frames) is dropped uncounted by the parser: random
bytes pass with probability about 2/256 × (chance that the lengths add up), i.e. essentially
never. With signing required, a datagram with an unsigned MAVLink 2 frame (or any MAVLink 1
frame) is dropped too; the signatures themselves are still verified by pymavlink.

:class:`DatagramFilter` adds the link's identity: once the vehicle is found, only datagrams
from its source address (ip, port) whose frames all carry its system id pass.
:class:`LinkReceiver` reads a pymavlink UDP connection's socket itself (``recvfrom``, at most
``max_per_poll`` datagrams per call), screens, and feeds accepted datagrams to
``conn.mav.parse_buffer``; other links (TCP, serial) are read with ``recv_match``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from enum import Enum
from typing import Any

from pymavlink import mavutil

log = logging.getLogger(__name__)

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_V2 = 10
HEADER_V1 = 6
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
#: A datagram of more frames than this is not taken as telemetry (bounds the header walk).
MAX_FRAMES_PER_DATAGRAM = 64
#: Largest datagram accepted: that many frames of the largest size (280 bytes).
MAX_DATAGRAM_BYTES = MAX_FRAMES_PER_DATAGRAM * (HEADER_V2 + 255 + CRC_LEN + SIGNATURE_LEN)
#: Datagrams read from one socket per :meth:`LinkReceiver.poll`.
MAX_DATAGRAMS_PER_POLL = 256
UDP_MAX = 65535


class Verdict(str, Enum):
    """What :meth:`DatagramFilter.screen` decided about a datagram."""

    ACCEPT = "accept"
    NOT_MAVLINK = "not_mavlink"
    """Not exactly a sequence of whole MAVLink frames."""
    UNSIGNED = "unsigned"
    """Signing is required and a frame is not signed."""
    FOREIGN = "foreign"
    """Well-formed, but not from the pinned source address and system id."""


def screen_frames(data: bytes, require_signed: bool = False) -> Verdict | list[int]:
    """The system ids of the whole frames ``data`` consists of, or why it is refused."""
    n = len(data)
    if n > MAX_DATAGRAM_BYTES or n < HEADER_V1 + CRC_LEN:
        return Verdict.NOT_MAVLINK
    sysids: list[int] = []
    i = 0
    while i < n:
        if len(sysids) >= MAX_FRAMES_PER_DATAGRAM or n - i < HEADER_V1 + CRC_LEN:
            return Verdict.NOT_MAVLINK
        magic = data[i]
        if magic == MAGIC_V2:
            if n - i < HEADER_V2 + CRC_LEN:
                return Verdict.NOT_MAVLINK
            flags = data[i + 2]
            if flags & ~IFLAG_SIGNED:
                return Verdict.NOT_MAVLINK
            size = HEADER_V2 + data[i + 1] + CRC_LEN + (SIGNATURE_LEN if flags else 0)
            signed, sysid = bool(flags), data[i + 5]
        elif magic == MAGIC_V1:
            size, signed, sysid = HEADER_V1 + data[i + 1] + CRC_LEN, False, data[i + 3]
        else:
            return Verdict.NOT_MAVLINK
        i += size
        if i > n:
            return Verdict.NOT_MAVLINK
        if require_signed and not signed:
            return Verdict.UNSIGNED
        sysids.append(sysid)
    return sysids


@dataclass
class FilterCounts:
    """Datagrams seen on one link, by verdict (mutated by :class:`DatagramFilter`)."""

    accepted: int = 0
    """Passed to the MAVLink parser."""
    not_mavlink: int = 0
    """Dropped: not whole MAVLink frames (garbage)."""
    unsigned: int = 0
    """Dropped: unsigned while signing is required."""
    foreign: int = 0
    """Dropped: another source address or system id than the pinned vehicle's."""


class DatagramFilter:
    """Screening (:func:`screen_frames`) plus the pinned identity of one link."""

    def __init__(self, require_signed: bool = False) -> None:
        self.require_signed = require_signed
        self.source: tuple[str, int] | None = None
        """The vehicle's (ip, port) once pinned; None before (any source passes)."""
        self.system_id: int | None = None
        """The vehicle's system id once pinned."""
        self.counts = FilterCounts()

    def pin(self, source: tuple[str, int] | None, system_id: int) -> None:
        """From now on accept only ``source`` (when known) and ``system_id``."""
        self.source, self.system_id = source, int(system_id)

    def screen(self, data: bytes, source: tuple[str, int] | None) -> Verdict:
        """Decide about one datagram from ``source``; counts it."""
        c = self.counts
        if self.source is not None and source is not None and source != self.source:
            c.foreign += 1  # checked first: the cheapest test, and most floods fail it
            return Verdict.FOREIGN
        got = screen_frames(data, self.require_signed)
        if got is Verdict.NOT_MAVLINK:
            c.not_mavlink += 1
            return got
        if got is Verdict.UNSIGNED:
            c.unsigned += 1
            return got
        if self.system_id is not None and any(s != self.system_id for s in got):
            c.foreign += 1
            return Verdict.FOREIGN
        c.accepted += 1
        return Verdict.ACCEPT


class LinkReceiver:
    """Reads one pymavlink connection through a :class:`DatagramFilter` (see module doc)."""

    def __init__(
        self, conn: Any, require_signed: bool = False, max_per_poll: int = MAX_DATAGRAMS_PER_POLL
    ) -> None:
        self.conn = conn
        self.filter = DatagramFilter(require_signed)
        self.max_per_poll = max_per_poll
        self.udp = isinstance(conn, mavutil.mavudp)

    def pin(self, source: tuple[str, int] | None, system_id: int) -> None:
        """Pin the vehicle; a listening UDP link then sends to its address only."""
        self.filter.pin(source, system_id)
        if self.udp and source is not None and self.conn.udp_server:
            self.conn.clients = {source}
            self.conn.clients_last_alive = {source: time.time()}

    def poll(self) -> list[tuple[Any, tuple[str, int] | None]]:
        """Messages received since the last call, each with its source address (None off UDP)."""
        return self._poll_udp() if self.udp else self.poll_unscreened()

    def poll_unscreened(self) -> list[tuple[Any, tuple[str, int] | None]]:
        """pymavlink's own read path (every datagram parsed, no source address): used off UDP,
        where a stream carries no datagram boundaries to screen."""
        out: list[tuple[Any, tuple[str, int] | None]] = []
        for _ in range(self.max_per_poll):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            out.append((msg, None))
        return out

    def _poll_udp(self) -> list[tuple[Any, tuple[str, int] | None]]:
        sock, mav, out = self.conn.port, self.conn.mav, []
        for _ in range(self.max_per_poll):
            try:
                data, addr = sock.recvfrom(UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:  # e.g. ECONNREFUSED after a send to a closed port
                log.debug("recvfrom: %s", err)
                break
            if self.filter.screen(data, addr) is not Verdict.ACCEPT:
                continue
            if self.conn.udp_server and self.filter.source is None:
                self.conn.clients.add(addr)  # before the pin: answer who spoke MAVLink
                self.conn.clients_last_alive[addr] = time.time()
            for msg in mav.parse_buffer(data) or ():
                if msg.get_type() != "BAD_DATA":
                    out.append((msg, addr))
            if mav.buf_len():  # frames are whole: a remainder is junk, never a prefix
                mav.buf, mav.buf_index = bytearray(), 0
                mav.expected_length = HEADER_V1 + CRC_LEN
        return out


__all__ = ["DatagramFilter", "FilterCounts", "LinkReceiver", "Verdict", "screen_frames"]
