"""Benchmark: setpoint send jitter of ``mavlink_bridge.stream.stream_swarm`` with many vehicles.

Not a test. For each configuration (default: 100 vehicles at 50 Hz, 15 vehicles at 20 Hz) a
hand-made plan is flown (:func:`make_streams`: parallel lanes 10 m apart along east, each
vehicle flies 18 m north in 20 s — 1 s accelerating, cruise at 1 m/s, 1 s braking; ZOH, 1 kg,
ΔT = 1 s, through :class:`planner.trajectory.SwarmTrajectory`) against loopback vehicles that
run in a *separate process* (so that they do not share the streamer's GIL):

``--vehicles sinks`` (default)
    Minimal PX4-like pymavlink peers (:func:`serve_sinks`), all in one thread: HEARTBEAT
    (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, custom mode, armed flag) at 2 Hz; COMMAND_ACK for
    arm and DO_SET_MODE (OFFBOARD temporarily rejected until > 1 s of setpoints, like PX4);
    LOCAL_POSITION_NED at 20 Hz (staggered over the vehicles), standing at its lane start
    until setpoints arrive, then echoing the latest position / velocity setpoint (a perfect
    follower). Vehicle ``i`` (system id i + 1) sends from an ephemeral port to
    ``127.0.0.1:base + i``, where the streamer listens (``udpin://127.0.0.1:P@SYSID``).
``--vehicles sim``
    The real :class:`sim.mavlink_swarm.SimSwarm` (pybullet + controller), split into swarms of
    at most 40 vehicles: with more, its port layout collides (vehicle ``i`` binds
    ``base + 40 + i``, which is vehicle ``i + 40``'s client port ``base + (i + 40)``), so every
    group gets its own base port (system ids then restart at 1 in each group).

Measured: the streamer's per-message send jitter (actual − scheduled send time, p50/p99/max,
from the :class:`~mavlink_bridge.flight_log.FlightReport`; with N vehicles the k-th setpoint of
a tick is sent after the k−1 before it, so the spread over a tick is included), the achieved
tick rate, the streamer process's CPU (``resource.getrusage(RUSAGE_SELF)`` over the whole
``stream_swarm`` call, discovery to final hold) and the vehicle process's CPU (its own
``getrusage`` while serving). No validation gate is involved (``out_dir`` is not given).

Run from the repository root::

    python benchmarks/stream_jitter.py [--vehicles sinks|sim] [--out benchmarks/results/...]

Only 127.0.0.1 is used; ports from ``--base-port`` (default 24540) upward.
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
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

LANE_SPACING_M = 10.0
ALTITUDE_M = 2.0
DURATION_S = 20
SINK_HEARTBEAT_HZ = 2.0
SINK_TELEMETRY_HZ = 20.0
SIM_GROUP = 40  # SimSwarm's port layout holds at most 40 vehicles per base port
OFFBOARD, AUTO = 6, 4


# -- the plan -----------------------------------------------------------------------------------
def make_streams(n: int, rate_hz: float):
    """``n`` vehicles in lanes 10 m apart (east), each flying north for 20 s (see module doc)."""
    from planner.scenario import Discretization
    from planner.trajectory import SwarmTrajectory

    k = DURATION_S
    f = np.zeros((n, k + 1, 3))
    f[:, 0, 1], f[:, k - 1, 1] = 1.0, -1.0
    p, v = np.zeros((n, k + 1, 3)), np.zeros((n, k + 1, 3))
    p[:, 0, 0] = LANE_SPACING_M * np.arange(n)
    p[:, 0, 2] = ALTITUDE_M
    for j in range(k):
        p[:, j + 1] = p[:, j] + v[:, j] + 0.5 * f[:, j]
        v[:, j + 1] = v[:, j] + f[:, j]
    traj = SwarmTrajectory(
        [f"uav{i + 1}" for i in range(n)], 1.0, Discretization.ZOH, p, v, f, np.ones(n)
    )
    return traj.sample(rate_hz)


# -- vehicle process ------------------------------------------------------------------------------
class _Out:
    """pymavlink's output file: packed messages go to one UDP destination."""

    def __init__(self, sock: socket.socket, dest: tuple[str, int]) -> None:
        self.sock, self.dest = sock, dest

    def write(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.dest)
        except OSError:
            pass  # UDP is lossy anyway


@dataclass
class _Sink:
    sysid: int
    sock: socket.socket
    mav: object
    armed: bool = False
    main: int = AUTO
    sub: int = 3  # AUTO.LOITER
    sp_first: float = -1.0
    sp_last: float = -1.0
    pos: tuple = (0.0, 0.0, 0.0)
    vel: tuple = (0.0, 0.0, 0.0)
    setpoints: int = 0
    commands: int = 0
    telemetry: int = 0


def _sink_handle(s: _Sink, msg, now: float) -> None:
    kind = msg.get_type()
    if getattr(msg, "target_system", s.sysid) not in (0, s.sysid):
        return
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        if now - s.sp_last > 0.5:
            s.sp_first = now
        s.sp_last = now
        s.pos, s.vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        s.setpoints += 1
    elif kind == "COMMAND_LONG":
        s.commands += 1
        result = mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            s.armed = msg.param1 == 1.0
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if main == OFFBOARD and not (now - s.sp_last <= 0.5 and s.sp_last - s.sp_first > 1.0):
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            elif main not in (OFFBOARD, AUTO):
                result = mavlink.MAV_RESULT_DENIED
            else:
                s.main, s.sub = main, (0 if main == OFFBOARD else sub)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        s.mav.command_ack_send(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )


def serve_sinks(n: int, base_port: int, telemetry_hz: float = SINK_TELEMETRY_HZ) -> dict:
    """Serve ``n`` minimal PX4-like peers until stdin closes; returns counters and CPU."""
    sinks: list[_Sink] = []
    by_fd: dict[int, _Sink] = {}
    for i in range(n):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        mav = mavlink.MAVLink(
            _Out(sock, ("127.0.0.1", base_port + i)), srcSystem=i + 1, srcComponent=1
        )
        mav.robust_parsing = True
        east = LANE_SPACING_M * i  # standing at its lane start (local NED, origin = plan's)
        sinks.append(_Sink(i + 1, sock, mav, pos=(0.0, east, -ALTITUDE_M)))
        by_fd[sock.fileno()] = sinks[-1]
    poll = select.epoll()
    for fd in by_fd:
        poll.register(fd, select.EPOLLIN)
    stdin_fd = sys.stdin.fileno()
    poll.register(stdin_fd, select.EPOLLIN | select.EPOLLHUP)
    t0 = time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    hb_period, tel_period = 1.0 / SINK_HEARTBEAT_HZ, 1.0 / telemetry_hz
    # Staggered schedules: vehicle i is offset by i/n of a period (independent autopilots).
    next_hb = [t0 + hb_period * i / n for i in range(n)]
    next_tel = [t0 + tel_period * i / n for i in range(n)]
    running = True
    print("READY", flush=True)
    while running:
        now = time.monotonic()
        for i, s in enumerate(sinks):
            if now >= next_hb[i]:
                next_hb[i] += hb_period * max(1, int((now - next_hb[i]) / hb_period) + 1)
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0
                )
                s.mav.heartbeat_send(
                    mavlink.MAV_TYPE_QUADROTOR,
                    mavlink.MAV_AUTOPILOT_PX4,
                    base,
                    (s.main << 16) | (s.sub << 24),
                    mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY,
                )
            if now >= next_tel[i]:
                next_tel[i] += tel_period * max(1, int((now - next_tel[i]) / tel_period) + 1)
                # From the start (the streamer checks where each vehicle stands before arming);
                # then the latest setpoint (a perfect follower).
                s.mav.local_position_ned_send(int((now - t0) * 1000) & 0xFFFFFFFF, *s.pos, *s.vel)
                s.telemetry += 1
        wait = max(0.0, min(min(next_hb), min(next_tel)) - time.monotonic())
        for fd, _ev in poll.poll(wait):
            if fd == stdin_fd:
                running = False
                continue
            s = by_fd[fd]
            now = time.monotonic()
            while True:
                try:
                    data = s.sock.recv(65535)
                except (BlockingIOError, InterruptedError):
                    break
                for msg in s.mav.parse_buffer(data) or []:
                    if msg.get_type() != "BAD_DATA":
                        _sink_handle(s, msg, now)
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    wall = time.monotonic() - t0
    for s in sinks:
        s.sock.close()
    return {
        "kind": "sinks",
        "wall_s": wall,
        "cpu_s": _cpu(ru1) - _cpu(ru0),
        "setpoints": sum(s.setpoints for s in sinks),
        "commands": sum(s.commands for s in sinks),
        "telemetry": sum(s.telemetry for s in sinks),
    }


def serve_sim(n: int, base_port: int, rate_hz: float) -> dict:
    """Serve ``n`` SimSwarm vehicles (groups of 40, see module doc) until stdin closes."""
    from sim.mavlink_swarm import SimSwarm

    starts = [s.position_m[0] for s in make_streams(n, rate_hz)]
    swarms = []
    for g, lo in enumerate(range(0, n, SIM_GROUP)):
        hi = min(n, lo + SIM_GROUP)
        swarms.append(
            SimSwarm(
                hi - lo,
                base_port=base_port + 100 * g,
                starts_enu=np.array(starts[lo:hi]),
                origins_enu=np.zeros((hi - lo, 3)),
            )
        )
    t0 = time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        for sw in swarms:
            sw.start()
        print("READY", flush=True)
        sys.stdin.read()  # until EOF
    finally:
        wall = time.monotonic() - t0
        sim_t = min(sw.sim_time_s() for sw in swarms)
        stats = [s for sw in swarms for s in sw.stats()]
        for sw in swarms:
            sw.stop()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "kind": "sim",
        "wall_s": wall,
        "cpu_s": _cpu(ru1) - _cpu(ru0),
        "sim_time_s": sim_t,
        "groups": len(swarms),
        "setpoints": sum(s["setpoints_received"] for s in stats),
        "commands": sum(s["commands"] for s in stats),
        "telemetry": sum(s["messages_out"] for s in stats),
    }


def sim_endpoint(j: int, base_port: int) -> int:
    return base_port + 100 * (j // SIM_GROUP) + j % SIM_GROUP


def _cpu(ru) -> float:
    return ru.ru_utime + ru.ru_stime


# -- streamer side ------------------------------------------------------------------------------
def run_case(
    n: int, rate_hz: float, base_port: int, vehicles: str, telemetry_hz: float = SINK_TELEMETRY_HZ
) -> dict:
    from mavlink_bridge.stream import StreamOptions, stream_swarm

    streams = make_streams(n, rate_hz)
    if vehicles == "sim":
        ports = [sim_endpoint(j, base_port) for j in range(n)]
        sysids = [j % SIM_GROUP + 1 for j in range(n)]
        args = ["--serve-sim", str(n), str(base_port), str(rate_hz)]
    else:
        ports = [base_port + j for j in range(n)]
        sysids = [j + 1 for j in range(n)]
        args = ["--serve-sinks", str(n), str(base_port), str(telemetry_hz)]
    endpoints = {
        s.vehicle_id: f"udpin://127.0.0.1:{p}@{sysid}"
        for s, p, sysid in zip(streams, ports, sysids, strict=True)
    }
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        ready = child.stdout.readline().strip()
        if ready != "READY":
            raise RuntimeError(f"vehicle process did not start: {ready!r}")
        opts = StreamOptions(separation_m=5.0, discovery_timeout_s=20.0, start_timeout_s=30.0)
        load0 = os.getloadavg()[0]
        ru0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        report = stream_swarm(streams, endpoints, rate_hz=rate_hz, options=opts)
        wall, ru1 = time.monotonic() - t0, resource.getrusage(resource.RUSAGE_SELF)
    finally:
        try:
            out, _ = child.communicate(input="", timeout=30)
        except subprocess.TimeoutExpired:
            child.kill()
            out, _ = child.communicate(timeout=5)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    peer = json.loads(lines[-1]) if lines else {}
    stream_s = len(streams[0].t_s) / rate_hz
    return {
        "vehicles": n,
        "rate_hz": rate_hz,
        "backend": vehicles,
        "telemetry_hz": telemetry_hz if vehicles == "sinks" else 20.0,
        "completed": report.completed,
        "aborted": report.aborted,
        "abort": None
        if report.abort_reason is None
        else f"{report.abort_reason.vehicle} {report.abort_reason.reason}: "
        f"{report.abort_reason.detail}",
        "jitter_ms": report.send_jitter_ms,
        "achieved_hz": report.achieved_rate_hz,
        "setpoints_per_s": n * rate_hz,
        "stream_s": stream_s,
        "max_tracking_m": max(v.max_tracking_error_m for v in report.vehicles.values()),
        "wall_s": wall,
        "cpu_s": _cpu(ru1) - _cpu(ru0),
        "peer": peer,
        "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }


def _fmt(x, spec: str = ".2f") -> str:
    return "–" if x is None else format(x, spec)


def write_markdown(rows: list[dict], path: Path, command: str) -> None:
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    cpu_model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import pymavlink

    lines = [
        "# stream_swarm send jitter",
        "",
        f"- date: {now}",
        f"- machine: {platform.node() or '?'}, {platform.system()} {platform.release()}, "
        f"{os.cpu_count()} logical cores ({cpu_model or platform.machine()})",
        f"- python {platform.python_version()}, numpy {np.__version__}, "
        f"pymavlink {getattr(pymavlink, '__version__', '?')}",
        f"- command: `{command}` (each row's own command is in its JSON)",
        "- plan: N vehicles in lanes 10 m apart, 20 s north leg (18 m), hand-made ZOH plan "
        "through `SwarmTrajectory.sample(rate)`; `StreamOptions(separation_m=5)`, no `out_dir`",
        "- vehicles: a separate process on 127.0.0.1 (see `benchmarks/stream_jitter.py`); "
        "jitter = actual − scheduled send time of every streamed setpoint (all N per tick, in "
        "order); CPU = `getrusage` of each process over the run (streamer: the whole "
        "`stream_swarm` call incl. discovery, start hold and final hold command), as % of one "
        "core",
        "- the host is shared (other jobs ran concurrently: see the 1-min load average per row, "
        "2 cores); tail jitter (p99/max) is sensitive to that",
        "",
        "| vehicles | rate [Hz] | backend | telemetry [Hz] | setpoints/s | jitter p50 [ms] "
        "| p99 [ms] | max [ms] "
        "| achieved [Hz] | streamer CPU [%] | vehicles CPU [%] | max tracking [m] | load avg "
        "before/after | result |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        j, peer = r["jitter_ms"], r["peer"]
        peer_cpu = 100 * peer["cpu_s"] / peer["wall_s"] if peer.get("wall_s") else None
        result = "completed" if r["completed"] else f"ABORTED ({r['abort']})"
        lines.append(
            f"| {r['vehicles']} | {r['rate_hz']:g} | {r['backend']} "
            f"| {r.get('telemetry_hz', 20):g} "
            f"| {r['setpoints_per_s']:.0f} "
            f"| {_fmt(j.get('p50'))} | {_fmt(j.get('p99'))} | {_fmt(j.get('max'))} "
            f"| {_fmt(r['achieved_hz'], '.3f')} | {100 * r['cpu_s'] / r['wall_s']:.0f} "
            f"| {_fmt(peer_cpu, '.0f')} | {_fmt(r['max_tracking_m'], '.3f')} "
            f"| {'/'.join(map(str, r.get('loadavg_1min', [])))} | {result} |"
        )
    lines += ["", "Raw rows (JSON):", "", "```json"]
    lines += [json.dumps(r, sort_keys=True) for r in rows]
    lines += ["```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", choices=("sinks", "sim"), default="sinks")
    ap.add_argument(
        "--cases",
        default="100x50,15x20",
        help="comma-separated NxHZ configurations (default %(default)s)",
    )
    ap.add_argument("--base-port", type=int, default=24540)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/stream_jitter.md")
    ap.add_argument(
        "--append",
        action="store_true",
        help="add the rows to those of --out's JSON block instead of replacing them",
    )
    ap.add_argument(
        "--telemetry-hz",
        type=float,
        default=SINK_TELEMETRY_HZ,
        help="LOCAL_POSITION_NED rate of each sink (default %(default)s)",
    )
    ap.add_argument(
        "--serve-sinks", nargs=3, metavar=("N", "BASE", "TEL_HZ"), help=argparse.SUPPRESS
    )
    ap.add_argument("--serve-sim", nargs=3, metavar=("N", "BASE", "HZ"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve_sinks:
        n, base, tel = a.serve_sinks
        print(json.dumps(serve_sinks(int(n), int(base), float(tel))), flush=True)
        return 0
    if a.serve_sim:
        n, base, hz = a.serve_sim
        print(json.dumps(serve_sim(int(n), int(base), float(hz))), flush=True)
        return 0
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rows = []
    if a.append and a.out.exists():
        text = a.out.read_text()
        block = text.split("```json", 1)[1].split("```", 1)[0] if "```json" in text else ""
        rows = [json.loads(ln) for ln in block.splitlines() if ln.strip()]
    for case in a.cases.split(","):
        n, hz = case.lower().split("x")
        row = run_case(int(n), float(hz), a.base_port, a.vehicles, a.telemetry_hz)
        row["command"] = " ".join(
            ["python benchmarks/stream_jitter.py", *(argv if argv is not None else sys.argv[1:])]
        )
        print(json.dumps(row), flush=True)
        rows.append(row)
    cmd = "python benchmarks/stream_jitter.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    write_markdown(rows, a.out, cmd.strip())
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
