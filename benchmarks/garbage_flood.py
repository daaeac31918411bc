"""Benchmark: a real flight under a flood of random UDP datagrams on every vehicle's port.

Not a test. The same flight is flown without and then with the flood:
``stream_swarm`` streams the hand-made lane plan of ``benchmarks/stream_jitter.py``
(:func:`stream_jitter.make_streams`: N vehicles 10 m apart, 20 s north leg, ZOH) at 20 Hz into
N embedded simulated vehicles (:class:`sim.mavlink_swarm.SimSwarm`, pybullet, PX4-like; served
by ``stream_jitter.py --serve-sim`` in a separate process). With the flood, another process
(:func:`flood`) sends random datagrams of uniformly random length 0–65 507 bytes (the UDP
maximum) from one socket on 127.0.0.1 to every vehicle's port at ``--rate`` per port
(default 500/s), starting before discovery and ending after the flight, bounded in count
(``rate × --max-s`` per port) and time (``--max-s``).

A third flight repeats the flood with the datagram filter switched off (pymavlink's own
``recv_match`` reads the sockets, as before :mod:`mavlink_bridge.datagram_filter` existed), to
show what the filter buys. Measured per run: telemetry loss (gaps in the MAVLink ``seq`` of
everything received from the vehicles, as in ``flight.json``), whether the flight aborted, the
setpoint send jitter p50/p99/max, the datagrams the streamer dropped before parsing (garbage:
not whole MAVLink frames; foreign: another source address once the vehicle was pinned) and
what the flood actually sent. Run from the repository root::

    python benchmarks/garbage_flood.py [--vehicles 3] [--rate 500] [--out FILE.md]

Only 127.0.0.1 is used; ports from ``--base-port`` (default 25540) upward.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import select
import socket
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for p in (str(ROOT), str(HERE)):
    if p not in sys.path:
        sys.path.insert(0, p)

from stream_jitter import make_streams  # noqa: E402

UDP_MAX_PAYLOAD = 65507
RATE_HZ = 20.0


# -- the flood process --------------------------------------------------------------------------
def flood(ports: list[int], rate_hz: float, max_s: float, seed: int) -> dict:
    """Send random datagrams to ``ports`` at ``rate_hz`` each until stdin closes or ``max_s``."""
    rng = np.random.default_rng(seed)
    pool = rng.bytes(2 * UDP_MAX_PAYLOAD)  # random content: a fresh random window per datagram
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = failed = 0
    total = int(rate_hz * max_s)
    print("READY", flush=True)
    t0 = time.monotonic()
    for k in range(total):
        if time.monotonic() - t0 > max_s or _stdin_closed():
            break
        for port in ports:
            n = int(rng.integers(0, UDP_MAX_PAYLOAD + 1))
            off = int(rng.integers(0, UDP_MAX_PAYLOAD))
            try:
                sock.sendto(pool[off : off + n], ("127.0.0.1", port))
                sent += 1
            except OSError:
                failed += 1
        lag = t0 + (k + 1) / rate_hz - time.monotonic()
        if lag > 0:
            time.sleep(lag)
    wall = time.monotonic() - t0
    return {
        "sent": sent,
        "send_failed": failed,
        "wall_s": wall,
        "rate_per_port_hz": sent / max(wall, 1e-9) / len(ports),
    }


def _stdin_closed() -> bool:
    """The parent closed our stdin (end of the flight)."""
    fd = sys.stdin.fileno()
    if not select.select([fd], [], [], 0)[0]:
        return False
    try:
        return os.read(fd, 1) == b""
    except BlockingIOError:
        return False


def _start(args: list[str]) -> subprocess.Popen:
    child = subprocess.Popen(
        [sys.executable, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    ready = child.stdout.readline().strip()
    if ready != "READY":
        child.kill()
        raise RuntimeError(f"{args[0]} did not start: {ready!r}")
    return child


def _stop(child: subprocess.Popen) -> dict:
    try:
        out, _ = child.communicate(input="", timeout=60)
    except subprocess.TimeoutExpired:
        child.kill()
        out, _ = child.communicate(timeout=5)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


# -- one flight ---------------------------------------------------------------------------------
def run_case(
    n: int, base_port: int, rate: float, max_s: float, flooded: bool, screened: bool = True
) -> dict:
    """One flight; ``screened=False`` reads the sockets with pymavlink's own ``recv_match``
    (no datagram filter, as before it existed) for comparison."""
    from mavlink_bridge import datagram_filter
    from mavlink_bridge.errors import BridgeError
    from mavlink_bridge.stream import StreamOptions, stream_swarm

    streams = make_streams(n, RATE_HZ)
    ports = [base_port + i for i in range(n)]
    endpoints = {
        s.vehicle_id: f"udpin://127.0.0.1:{p}@{i + 1}"
        for i, (s, p) in enumerate(zip(streams, ports, strict=True))
    }
    sim = _start(
        [str(HERE / "stream_jitter.py"), "--serve-sim", str(n), str(base_port), str(RATE_HZ)]
    )
    flooder = None
    try:
        if flooded:
            flooder = _start(
                [
                    str(Path(__file__).resolve()),
                    "--serve-flood",
                    ",".join(map(str, ports)),
                    str(rate),
                    str(max_s),
                ]
            )
        opts = StreamOptions(separation_m=5.0, discovery_timeout_s=20.0, start_timeout_s=30.0)
        ru0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        original = datagram_filter.LinkReceiver.poll
        if not screened:
            datagram_filter.LinkReceiver.poll = datagram_filter.LinkReceiver.poll_unscreened
        try:
            report, error = stream_swarm(streams, endpoints, rate_hz=RATE_HZ, options=opts), None
        except BridgeError as err:
            report, error = None, err
        finally:
            datagram_filter.LinkReceiver.poll = original
        wall, ru1 = time.monotonic() - t0, resource.getrusage(resource.RUSAGE_SELF)
    finally:
        flood_stats = _stop(flooder) if flooder is not None else {}
        _stop(sim)
    cpu_s = ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime
    base = {
        "flood": flooded,
        "screened": screened,
        "vehicles": n,
        "flood_rate_per_port_hz": rate if flooded else 0,
        "wall_s": wall,
        "streamer_cpu_s": cpu_s,
        "flooder": flood_stats,
    }
    if report is None:
        return {
            **base,
            "completed": False,
            "aborted": True,
            "abort": f"refused: {error}",
            "telemetry_received": 0,
            "telemetry_lost": 0,
            "telemetry_loss_pct": None,
            "jitter_ms": {"p50": None, "p99": None, "max": None, "count": 0},
            "achieved_hz": None,
            "garbage_dropped": 0,
            "foreign_dropped": 0,
            "max_tracking_m": None,
        }
    logs = list(report.vehicles.values())
    lost, got = sum(v.seq_lost for v in logs), sum(v.seq_received for v in logs)
    reason = report.abort_reason
    return {
        **base,
        "completed": report.completed,
        "aborted": report.aborted,
        "abort": None if reason is None else f"{reason.vehicle} {reason.reason}: {reason.detail}",
        "telemetry_received": got,
        "telemetry_lost": lost,
        "telemetry_loss_pct": 100.0 * lost / (got + lost) if got + lost else 0.0,
        "jitter_ms": report.send_jitter_ms,
        "achieved_hz": report.achieved_rate_hz,
        "garbage_dropped": sum(v.garbage_datagrams for v in logs),
        "foreign_dropped": sum(v.foreign_datagrams for v in logs),
        "max_tracking_m": max(v.max_tracking_error_m for v in logs),
    }


# -- report -------------------------------------------------------------------------------------
def _f(x, spec: str = ".2f") -> str:
    return "–" if x is None else format(x, spec)


def write_markdown(rows: list[dict], path: Path, command: str) -> None:
    import pymavlink

    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    lines = [
        "# Garbage UDP flood during a flight",
        "",
        f"- date: {now}",
        f"- machine: {platform.system()} {platform.release()}, {os.cpu_count()} logical cores; "
        f"python {platform.python_version()}, pymavlink {getattr(pymavlink, '__version__', '?')}",
        f"- command: `{command}`",
        "- flight: `benchmarks/stream_jitter.py`'s lane plan (20 s north leg) at 20 Hz into "
        "SimSwarm vehicles in a separate process; `StreamOptions(separation_m=5)`",
        "- flood: a separate process, random datagrams of uniform length 0–65 507 B to every "
        "vehicle port, from before discovery to the end of the flight",
        "- dropped before parsing: *garbage* = not whole MAVLink frames (the flood before each "
        "vehicle was found), *foreign* = from another source address than the pinned vehicle's "
        "(the flood afterwards); loss = gaps in the MAVLink seq of the vehicles' messages",
        "- the host is shared (2 cores; other jobs may run): tail jitter is sensitive to that",
        "",
        "| datagram filter | flood [datagrams/s per port] | flood sent | completed | aborted "
        "| telemetry "
        "received | loss [%] | jitter p50 [ms] | p99 [ms] | max [ms] | garbage dropped | "
        "foreign dropped | max tracking [m] | streamer CPU [s] |",
        "|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        j = r["jitter_ms"]
        lines.append(
            f"| {'on' if r['screened'] else 'off (pymavlink recv_match)'} | "
            f"{r['flood_rate_per_port_hz']:g} | {r['flooder'].get('sent', 0)} | "
            f"{r['completed']} | {r['aborted']} | {r['telemetry_received']} | "
            f"{_f(r['telemetry_loss_pct'])} | {_f(j['p50'])} | {_f(j['p99'])} | {_f(j['max'])} | "
            f"{r['garbage_dropped']} | {r['foreign_dropped']} | {_f(r['max_tracking_m'], '.3f')} "
            f"| {r['streamer_cpu_s']:.1f} |"
        )
    notes = [f"- row {i + 1}: {r['abort']}" for i, r in enumerate(rows) if r["abort"]]
    lines += ["", *(["Aborts and refusals:", "", *notes, ""] if notes else [])]
    lines += ["Raw rows (JSON):", "", "```json"]
    lines += [json.dumps(r, sort_keys=True) for r in rows]
    lines += ["```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--serve-flood":
        ports = [int(p) for p in argv[1].split(",")]
        print(json.dumps(flood(ports, float(argv[2]), float(argv[3]), seed=12)), flush=True)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--rate", type=float, default=500.0, help="flood datagrams/s per port")
    ap.add_argument("--max-s", type=float, default=90.0, help="flood time bound [s]")
    ap.add_argument("--base-port", type=int, default=25540)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/garbage_flood.md")
    ap.add_argument(
        "--no-unscreened",
        action="store_true",
        help="skip the comparison flight with the datagram filter off",
    )
    a = ap.parse_args(argv)
    rows = []
    cases = [(False, True), (True, True)] + ([] if a.no_unscreened else [(True, False)])
    for flooded, screened in cases:
        rows.append(run_case(a.vehicles, a.base_port, a.rate, a.max_s, flooded, screened))
        print(json.dumps(rows[-1]), flush=True)
    command = "python benchmarks/garbage_flood.py " + " ".join(argv)
    write_markdown(rows, a.out, command.strip())
    return 0 if all(r["completed"] and not r["aborted"] for r in rows if r["screened"]) else 1


if __name__ == "__main__":
    sys.exit(main())
