"""End to end over real UDP on 127.0.0.1: validated plans streamed into the simulated swarm."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from concurrently import Concurrent
from test_pipeline import dcaswarm

from dcaswarm.delivery import validated_streams
from dcaswarm.flight import fly_plan, sim_layout
from dcaswarm.pipeline import ValidateOptions, validate_plan
from mavlink_bridge.errors import BridgeError, WrongStartPositionError, WrongSystemIdError
from planner import PlanResult, load_scenario, plan
from planner.trajectory import SwarmTrajectory
from sim.faults import Faults, VehicleFaults

ROOT = Path(__file__).resolve().parents[1]
#: Ports of these tests' simulated vehicles (clear of PX4 SITL's 14540 and other tests' ranges).
BASE_PORT = 18540
#: Each concurrent flight's first port: its clients use ``port + i``, its simulated vehicles
#: ``port + 40 + i`` (``sim.mavlink_swarm.source_offset``), so blocks 50 apart never overlap.
PORTS = {
    name: BASE_PORT + 50 * k
    for k, name in enumerate(("paper5", "cli", "killed", "lossy", "missing", "signing", "swapped"))
}
#: When the fault test's vehicle 2 dies [s of simulated time] (see :func:`flights`).
KILL_AT_S = 19.0


def with_margin(path: Path, tmp: Path, margin_m: float = 1.0) -> Path:
    """A copy of a mission with a planning margin: room for real tracking error in flight."""
    doc = yaml.safe_load(path.read_text())
    doc.setdefault("planner", {})["margin_m"] = margin_m
    out = tmp / path.name
    out.write_text(yaml.safe_dump(doc))
    return out


@pytest.fixture(scope="module")
def paper5(tmp_path_factory) -> Path:
    """paper_5 (with a 1 m margin) planned and validated; returns its output folder."""
    tmp = tmp_path_factory.mktemp("paper5")
    sc = load_scenario(with_margin(ROOT / "missions" / "paper_5.yaml", tmp))
    result = plan(sc)
    out = tmp / "out"
    result.save(out)
    assert validate_plan(result, out, ValidateOptions(figures=False)).passed
    return out


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    """The shorter demo_3 mission (1 m margin, 19 s) planned and validated, for the fault tests."""
    out = tmp_path_factory.mktemp("demo") / "out"
    result = plan(load_scenario(ROOT / "missions" / "demo_3.yaml"))
    result.save(out)
    assert validate_plan(result, out, ValidateOptions(figures=False)).passed
    return out


def fly(out: Path, port: int, **kw):
    result = PlanResult.load(out)
    streams = validated_streams(result, out)
    layout = sim_layout(result.scenario, port)
    return (
        fly_plan(
            result,
            streams,
            layout.endpoints,
            out,
            origins=layout.origins,
            simulate=True,
            base_port=port,
            **kw,
        ),
        result,
        streams,
    )


def _missing_vehicle(out: Path, port: int) -> BaseException | None:
    """fly_plan to a layout nobody listens on (no simulated swarm): what it raised."""
    result = PlanResult.load(out)
    streams = validated_streams(result, out)
    layout = sim_layout(result.scenario, port)
    try:
        fly_plan(result, streams, layout.endpoints, out, origins=layout.origins)
    except BridgeError as err:
        return err
    return None


def _swapped(out: Path, port: int) -> dict[str, Any]:
    """uav1 and uav2 swapped on a running simulated swarm: their ports only (each link then
    answers with the other's system id), then their whole endpoints (ids agree with the ports,
    but each vehicle stands below the other's start). Both must be refused before arming."""
    from sim.mavlink_swarm import SimSwarm

    result = PlanResult.load(out)
    streams = validated_streams(result, out)
    layout = sim_layout(result.scenario, port)
    eps = layout.endpoints
    ports_swapped = {
        **eps,
        "uav1": f"udpin://127.0.0.1:{port + 1}@1",
        "uav2": f"udpin://127.0.0.1:{port}@2",
    }
    labels_swapped = {**eps, "uav1": eps["uav2"], "uav2": eps["uav1"]}
    got: dict[str, Any] = {}
    with SimSwarm(result.scenario.n_vehicles, base_port=port, **layout.swarm_kwargs()) as swarm:
        for name, endpoints in (("ports", ports_swapped), ("labels", labels_swapped)):
            try:
                fly_plan(result, streams, endpoints, out, origins=layout.origins)
                got[name] = None
            except BridgeError as err:
                got[name] = err
        got["stats"] = swarm.stats()
    return got


def _unsigned_then_signed(out: Path, port: int) -> dict[str, Any]:
    """A signing swarm flown first without the key (refused), then with it."""
    key = os.urandom(32)
    result = PlanResult.load(out)
    streams = validated_streams(result, out)
    layout = sim_layout(result.scenario, port)
    from sim.mavlink_swarm import SimSwarm

    with SimSwarm(
        result.scenario.n_vehicles, base_port=port, signing_key=key, **layout.swarm_kwargs()
    ) as swarm:
        try:  # unsigned: arm / mode commands are never answered
            fly_plan(result, streams, layout.endpoints, out, origins=layout.origins)
            unsigned_error = None
        except BridgeError as err:
            unsigned_error = err
        stats_after_unsigned = swarm.stats()
        report = fly_plan(
            result, streams, layout.endpoints, out, origins=layout.origins, signing_key=key
        )
    return {
        "unsigned_error": unsigned_error,
        "stats_after_unsigned": stats_after_unsigned,
        "report": report,
    }


@pytest.fixture(scope="module")
def outs(paper5: Path, demo: Path, tmp_path_factory) -> dict[str, Path]:
    """Each flight's output folder: paper5's own, the CLI's new one, or a copy of demo's."""
    tmp = tmp_path_factory.mktemp("flights")
    copies = {
        name: Path(shutil.copytree(demo, tmp / name))
        for name in ("killed", "lossy", "missing", "signing", "swapped")
    }
    return {"paper5": paper5, "cli": tmp / "cli" / "demo", **copies}


@pytest.fixture(scope="module")
def flights(outs: dict[str, Path]) -> Concurrent:
    """Every real-time flight of this module, flown three at a time.

    Each flight has its own UDP ports and output folder (:func:`outs`), so they do not
    interfere; they spend their time waiting for setpoint ticks and physics steps (5–10 % of
    a core each), so flying them three at a time takes well under half the sum.
    ``flights[name]`` is what the flight returned (its error is raised there, in its test).
    """
    # The kill comes well after the vehicles' closest approach (stream t ≈ 5 s; the stream
    # starts 8–11 s into the simulation, after the climb) and before the stream ends (19 s):
    # killed at that approach (12 s did), the dead vehicle's frozen position could trip the
    # separation abort before the heartbeat one.
    killed = Faults(per_vehicle={2: VehicleFaults(kill_at_s=KILL_AT_S)})
    lossy = VehicleFaults(drop_in=0.2, drop_out=0.2)
    lossy_faults = Faults(seed=3, per_vehicle={i: lossy for i in range(1, 4)})
    # Three at a time, longest first (~40, 34, 32 s, then 31, 21, 10 s): all six at once
    # (five pybullet swarms at 240 Hz and the CLI's planning in one go) starved the paper_5
    # flight into tracking-error aborts on a loaded 2-core machine.
    return Concurrent(
        {
            "paper5": lambda: fly(outs["paper5"], PORTS["paper5"]),
            "signing": lambda: _unsigned_then_signed(outs["signing"], PORTS["signing"]),
            "cli": lambda: dcaswarm(
                "fly",
                "missions/demo_3.yaml",
                "-o",
                str(outs["cli"]),
                "--sim",
                "--sim-base-port",
                str(PORTS["cli"]),
                cwd=ROOT,
            ),
            "lossy": lambda: fly(
                outs["lossy"], PORTS["lossy"], sim_options={"faults": lossy_faults}
            ),
            "killed": lambda: fly(outs["killed"], PORTS["killed"], sim_options={"faults": killed}),
            "missing": lambda: _missing_vehicle(outs["missing"], PORTS["missing"]),
            "swapped": lambda: _swapped(outs["swapped"], PORTS["swapped"]),
        },
        at_most=3,
    )


def test_paper5_flies_end_to_end(flights, outs) -> None:
    report, result, streams = flights["paper5"]
    assert report.completed and not report.aborted
    doc = json.loads((outs["paper5"] / "flight.json").read_text())
    assert doc["format"] == "dcaswarm-flight/1" and doc["completed"] is True
    d = result.scenario.separation_m
    assert doc["min_separation"]["m"] >= d  # telemetry separation never below d
    assert doc["min_separation"]["source"] == "telemetry"
    for vid, v in report.vehicles.items():
        assert v.setpoints_sent == len(streams[0].t_s), vid
        assert v.telemetry_received > 100
        assert v.final_error_to_goal_m < 0.5, vid
        assert v.max_tracking_error_m < d / 4
        accepted = {c["command"] for c in v.commands if c["result"] == "ACCEPTED"}
        assert "MAV_CMD_COMPONENT_ARM_DISARM(arm)" in accepted, v.commands
        assert "MAV_CMD_DO_SET_MODE(OFFBOARD)" in accepted, v.commands
    assert doc["send_jitter_ms"]["p50"] is not None
    for vid, v in doc["vehicles"].items():  # each the expected system, found at its start
        assert v["system_id"] == v["expected_system_id"] == int(vid.removeprefix("uav")), vid
        assert v["identity"]["rule"] in ("at start", "below start"), v["identity"]
        assert v["identity"]["horizontal_distance_m"] <= v["identity"]["tolerance_m"]


def test_cli_fly_demo_on_simulated_vehicles(flights, outs) -> None:
    proc = flights["cli"]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = outs["cli"]
    doc = json.loads((out / "flight.json").read_text())
    assert doc["completed"] and not doc["aborted"]
    assert (out / "manifest.json").exists() and (out / "missions" / "uav1.plan").exists()
    # flight.json keeps each vehicle's telemetry track (plan frame, plan time, ≤ 10 Hz) ...
    track = doc["telemetry_track"]
    plan = PlanResult.load(out)
    truth = SwarmTrajectory.from_plan(plan)
    for i, vid in enumerate(plan.scenario.ids):
        rows = np.asarray(track["vehicles"][vid])
        assert len(rows) > 10 and np.all(np.diff(rows[:, 0]) >= track["period_s"] - 1e-6)
        ref = truth.state_at(rows[:, 0])[0][i]
        assert np.max(np.linalg.norm(rows[:, 1:] - ref, axis=1)) < plan.scenario.separation_m / 4
    # ... and fly writes the viewer last (after the flight), with the flown layer
    html = (out / "view.html").read_text()
    assert len(html) > 1_000_000 and '"key": "flight"' in html.replace('":"', '": "')
    assert f"viewer {out / 'view.html'}" in proc.stdout


def test_killed_vehicle_aborts_all_to_hold(flights, outs) -> None:
    report, _, _ = flights["killed"]
    assert report.aborted and report.abort_reason is not None
    assert report.abort_reason.vehicle == "uav2"
    assert "heartbeat" in report.abort_reason.reason
    # killed while streaming: the kill comes after the start, not during the climb
    assert report.stream_start_t_s is not None and report.stream_start_t_s < KILL_AT_S
    doc = json.loads((outs["killed"] / "flight.json").read_text())
    assert doc["abort_reason"]["vehicle"] == "uav2"
    # Every live vehicle was commanded to hold (PX4 AUTO.LOITER) after the abort.
    for vid, v in report.vehicles.items():
        if vid == "uav2":
            continue
        holds = [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE(AUTO.LOITER)"]
        # after the abort (how soon is tested on a virtual clock: test_stream_clock.py)
        assert holds and holds[0]["t_s"] >= report.abort_reason.t_s, (vid, v.commands)
        assert holds[0]["result"] == "ACCEPTED", (vid, v.commands)


def test_lossy_links_still_fly_and_loss_is_reported(flights) -> None:
    report, _, _ = flights["lossy"]
    assert report.completed and not report.aborted, report.abort_reason
    lost = sum(v.seq_lost for v in report.vehicles.values())
    seen = sum(v.seq_received for v in report.vehicles.values())
    assert 0.1 < lost / (lost + seen) < 0.3


def test_missing_vehicle_at_start_fails_naming_it(flights) -> None:
    err = flights["missing"]
    assert isinstance(err, BridgeError), err
    assert re.search("uav1", str(err))


def test_signing_unsigned_ignored_signed_flies(flights) -> None:
    got = flights["signing"]
    assert isinstance(got["unsigned_error"], BridgeError), got["unsigned_error"]
    stats = got["stats_after_unsigned"]
    assert all(s["rejected_unsigned"] > 0 for s in stats)
    assert not any(s["armed"] for s in stats)
    report = got["report"]
    assert report.completed and not report.aborted
    end = np.array([v.final_error_to_goal_m for v in report.vehicles.values()])
    assert np.all(end < 0.5)


def test_swapped_vehicles_refused_before_arming(flights) -> None:
    got = flights["swapped"]
    ports, labels = got["ports"], got["labels"]
    assert isinstance(ports, WrongSystemIdError), ports
    assert {ports.expected_system_id, ports.seen_system_id} == {1, 2}
    assert isinstance(labels, WrongStartPositionError), labels
    assert labels.vehicle_id in ("uav1", "uav2") and labels.distance_m > labels.tolerance_m
    assert "from its plan start" in str(labels)
    assert not any(s["armed"] for s in got["stats"])
    assert all(s["setpoints_received"] == 0 and s["commands"] == 0 for s in got["stats"])
