"""Vehicle endpoints: connection URLs for MAVSDK and for pymavlink, and the CLI's ``ID=URL``.

MAVSDK connection URLs (4.x syntax) — :func:`normalize_connection_url`, used by
:mod:`mavlink_bridge.upload`:

* ``udpin://HOST:PORT`` — listen on HOST:PORT (``0.0.0.0`` for every interface; an empty host
  is taken as ``0.0.0.0``, which 4.x itself rejects). PX4 SITL's default offboard link sends to
  UDP 14540+i, so ``uav1=udpin://0.0.0.0:14540`` is the usual form.
* ``udpout://HOST:PORT`` — send to a vehicle listening there (HOST must not be ``0.0.0.0``).
* ``udp://`` (MAVSDK ≤ 1.x, deprecated in 4.x) is translated the way the installed 4.x
  interprets it: ``udp://:P`` / ``udp://0.0.0.0:P`` → ``udpin://0.0.0.0:P``, ``udp://HOST:P`` →
  ``udpout://HOST:P`` (1.x bound HOST instead; 4.x sends to it). ``tcp://H:P`` (1.x, a client)
  → ``tcpout://H:P``. ``tcpin://``, ``tcpout://``, ``serial://``, ``serial_flowcontrol://`` pass
  through unchanged.

pymavlink connection strings — :func:`pymavlink_url` and :func:`open_connection`, used by
:mod:`mavlink_bridge.stream` and :mod:`mavlink_bridge.mission_upload_signed`: the same MAVSDK
URLs, or pymavlink's own ``udpin:H:P`` form, in pymavlink's syntax.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from mavlink_bridge.errors import EndpointError

log = logging.getLogger(__name__)

_PASS_THROUGH = ("tcpin", "tcpout", "serial", "serial_flowcontrol")
_URL = re.compile(r"^(?P<scheme>[a-z_]+)://(?P<rest>.*)$")
_HOST_PORT = re.compile(r"^(?P<host>\[[^\]]*\]|[^:]*):(?P<port>\d{1,5})$")
_PYMAVLINK_URL = re.compile(r"^(?P<scheme>[a-z]+)(?P<sep>://|:)(?P<host>[^:/]*):(?P<port>\d+)$")


# -- MAVSDK -------------------------------------------------------------------------------------
def normalize_connection_url(url: str, vehicle_id: str = "") -> str:
    """``url`` in the installed MAVSDK 4.x syntax (see the module docstring).

    Raises:
        EndpointError: malformed, or an unsupported scheme.
    """
    text = str(url).strip()
    m = _URL.match(text)
    if not m:
        raise EndpointError(vehicle_id, text, "expected SCHEME://HOST:PORT, e.g. udpin://0.0.0.0:14540")
    scheme, rest = m["scheme"], m["rest"]
    if scheme in _PASS_THROUGH:
        return text
    if scheme not in ("udpin", "udpout", "udp", "tcp"):
        raise EndpointError(vehicle_id, text, f"unsupported scheme {scheme!r}")
    hp = _HOST_PORT.match(rest)
    if not hp:
        raise EndpointError(vehicle_id, text, "expected HOST:PORT after the scheme")
    host, port = hp["host"], int(hp["port"])
    if not 1 <= port <= 65535:
        raise EndpointError(vehicle_id, text, f"port {port} outside 1–65535")
    listen_any = host in ("", "0.0.0.0")
    if scheme == "udp":
        scheme = "udpin" if listen_any else "udpout"
        log.info("%s: legacy %s translated to %s://%s:%d", vehicle_id, text, scheme,
                 "0.0.0.0" if listen_any else host, port)
    elif scheme == "tcp":
        scheme = "tcpout"
    if scheme == "udpin" and host == "":
        host = "0.0.0.0"
    if scheme in ("udpout", "tcpout") and listen_any:
        raise EndpointError(vehicle_id, text, f"{scheme} needs the vehicle's address, not {host!r}")
    return f"{scheme}://{host}:{port}"


def parse_endpoint_arg(arg: str) -> tuple[str, str]:
    """``"uav1=udpin://0.0.0.0:14540"`` → ``("uav1", "udpin://0.0.0.0:14540")`` (normalized).

    Raises:
        EndpointError: no ``ID=URL`` form, or a bad URL.
    """
    vid, sep, url = str(arg).partition("=")
    vid = vid.strip()
    if not sep or not vid:
        raise EndpointError("", str(arg), "expected VEHICLE_ID=URL, e.g. uav1=udpin://0.0.0.0:14540")
    return vid, normalize_connection_url(url, vid)


def parse_endpoints(args: Iterable[str]) -> dict[str, str]:
    """CLI ``ID=URL`` arguments → ``{id: url}``.

    Raises:
        EndpointError: a malformed argument, or a vehicle given twice.
    """
    out: dict[str, str] = {}
    for arg in args:
        vid, url = parse_endpoint_arg(arg)
        if vid in out:
            raise EndpointError(vid, arg, "vehicle given more than once")
        out[vid] = url
    return out


# -- pymavlink ----------------------------------------------------------------------------------
def pymavlink_url(endpoint: str, vehicle_id: str = "") -> str:
    """``udpin://H:P`` (MAVSDK style) or ``udpin:H:P`` (pymavlink style) → pymavlink's form.

    MAVSDK ``udp://`` listens for an empty/``0.0.0.0`` host (``udpin``) and sends otherwise
    (``udpout``), as MAVSDK 4.x; ``tcp://``/``tcpout://`` → ``tcp:``; ``tcpin`` listens.
    """
    text = str(endpoint).strip()
    m = _PYMAVLINK_URL.match(text)
    if not m or not 1 <= int(m["port"]) <= 65535:
        raise EndpointError(vehicle_id, text, "expected SCHEME://HOST:PORT or SCHEME:HOST:PORT")
    scheme, host, port = m["scheme"], m["host"], m["port"]
    if scheme == "udp":  # pymavlink's udp:H:P listens; MAVSDK's udp:// only without a host
        scheme = "udpin" if m["sep"] == ":" or host in ("", "0.0.0.0") else "udpout"
    scheme = "tcp" if scheme == "tcpout" else scheme
    if scheme not in ("udpin", "udpout", "tcp", "tcpin"):
        raise EndpointError(vehicle_id, text, f"unsupported scheme {scheme!r}")
    if scheme in ("udpin", "tcpin") and host == "":
        host = "0.0.0.0"
    if scheme in ("udpout", "tcp") and host in ("", "0.0.0.0"):
        raise EndpointError(vehicle_id, text, f"{scheme} needs the vehicle's address")
    return f"{scheme}:{host}:{port}"


def open_connection(
    vehicle_id: str, endpoint: str, component: int, signing_key: bytes | None = None
) -> Any:
    """A pymavlink connection (system 255) speaking MAVLink 2 whatever mavutil's global dialect.

    With ``signing_key`` (32 bytes) outgoing messages are signed (``mavfile.setup_signing``) and
    unsigned incoming ones rejected.
    """
    url = pymavlink_url(endpoint, vehicle_id)
    try:
        conn = mavutil.mavlink_connection(url, source_system=255, source_component=component)
    except OSError as err:
        raise EndpointError(vehicle_id, endpoint, str(err)) from None
    conn.mav = mav2.MAVLink(conn, srcSystem=255, srcComponent=component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True)
    return conn
