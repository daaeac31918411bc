"""Stop signals against the real simulated swarm (issue 12, items 3 and 4).

``dcaswarm stream`` runs in a subprocess (the signal goes to it, as from systemd, a terminal
closing, or Ctrl-C), the simulated PX4-like swarm (:class:`sim.mavlink_swarm.SimSwarm`) runs
in this process, so the test can see each vehicle's own state. The signal is sent once every
vehicle is armed in OFFBOARD and streaming — read from the vehicles, not guessed from a delay:
once every vehicle has left its start along its plan. Afterwards every vehicle must be holding
because the streamer commanded it: each counted one more command than the arm and OFFBOARD
ones, and ``flight.json`` records
the hold command ACCEPTED by every vehicle and the signal that stopped the flight. (The
simulator's own offboard-loss failsafe would also end in HOLD, but without that command.)
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from dcaswarm.flight import sim_layout
from dcaswarm.pipeline import ValidateOptions, validate_plan
from planner import load_scenario, plan
from sim.mavlink_swarm import SimSwarm

ROOT = Path(__file__).resolve().parents[1]
#: Clear of PX4 SITL's 14540 and the other tests' blocks.
PORTS = {"SIGTERM": 19740, "SIGHUP": 19790, "double SIGINT": 19840}
HOLD = "MAV_CMD_DO_SET_MODE(AUTO.LOITER)"


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """demo_3 planned and validated (19 s of streaming)."""
    out = tmp_path_factory.mktemp("signals") / "out"
    result = plan(load_scenario(ROOT / "missions" / "demo_3.yaml"))
    result.save(out)
    assert validate_plan(result, out, ValidateOptions(figures=False)).passed
    return out


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _streaming(swarm: SimSwarm, starts_enu: list[list[float]]) -> bool:
    """Every vehicle armed in OFFBOARD and on its way: more than 0.5 m (horizontally) from its
    start, which only the stream phase does (the start phase climbs straight up to it)."""
    return all(
        s["armed"] and s["mode"] == "OFFBOARD" and math.dist(s["position_enu"][:2], start[:2]) > 0.5
        for s, start in zip(swarm.stats(), starts_enu, strict=True)
    )


@pytest.mark.parametrize("how", list(PORTS))
def test_stop_signal_holds_every_vehicle(demo: Path, tmp_path: Path, how: str) -> None:
    out = tmp_path / "out"
    out.mkdir()
    for name in ("plan.json", "validation.json"):
        (out / name).write_bytes((demo / name).read_bytes())
    port = PORTS[how]
    layout = sim_layout(load_scenario(ROOT / "missions" / "demo_3.yaml"), port)
    origins = tmp_path / "origins.yaml"
    origins.write_text(yaml.safe_dump(layout.origins))
    vehicles = [f"--vehicle={vid}={url}" for vid, url in layout.endpoints.items()]
    starts = load_scenario(ROOT / "missions" / "demo_3.yaml").starts_m.tolist()
    with SimSwarm(3, base_port=port, **layout.swarm_kwargs()) as swarm:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dcaswarm",
                "stream",
                str(out),
                *vehicles,
                "--origins",
                str(origins),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            _wait(lambda: _streaming(swarm, starts), 60.0, "every vehicle streaming")
            if how == "double SIGINT":  # back to back: the later ones arrive before the hold
                for sig in (signal.SIGINT, signal.SIGINT, signal.SIGTERM):  # is confirmed
                    os.kill(proc.pid, sig)
            else:
                os.kill(proc.pid, getattr(signal, how))
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        stats = swarm.stats()
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stdout + stderr
    assert all(s["mode"] == "AUTO.LOITER" and s["armed"] for s in stats), stats
    assert all(s["commands"] >= 3 for s in stats), stats  # arm, OFFBOARD, then the hold
    flight = json.loads((out / "flight.json").read_text())
    assert flight["aborted"] is True and flight["completed"] is False
    first = "SIGINT" if how == "double SIGINT" else how
    assert flight["abort_reason"]["reason"] == "interrupted"
    assert first in flight["abort_reason"]["detail"]
    assert flight["signals_received"][0] == first
    if how == "double SIGINT":  # two SIGINTs pending at once may be delivered as one
        assert "SIGTERM" in flight["signals_received"][1:]
    for vid, v in flight["vehicles"].items():
        holds = [c for c in v["commands"] if c["command"] == HOLD]
        assert holds and holds[-1]["result"] == "ACCEPTED", (vid, v["commands"])
