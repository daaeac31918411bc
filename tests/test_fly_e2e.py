"""End to end over real UDP on 127.0.0.1: validated plans streamed into the simulated swarm."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_pipeline import dcaswarm

from dcaswarm.delivery import validated_streams
from dcaswarm.flight import fly_plan, sim_layout
from dcaswarm.pipeline import ValidateOptions, validate_plan
from mavlink_bridge.errors import BridgeError
from planner import PlanResult, load_scenario, plan
from sim.faults import Faults, VehicleFaults

ROOT = Path(__file__).resolve().parents[1]
#: Ports of these tests' simulated vehicles (clear of PX4 SITL's 14540 and other tests' ranges).
BASE_PORT = 18540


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
    return fly_plan(result, streams, layout.endpoints, out, origins=layout.origins,
                    simulate=True, base_port=port, **kw), result, streams


def test_paper5_flies_end_to_end(paper5: Path) -> None:
    report, result, streams = fly(paper5, BASE_PORT)
    assert report.completed and not report.aborted
    doc = json.loads((paper5 / "flight.json").read_text())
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


def test_cli_fly_demo_on_simulated_vehicles(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = dcaswarm("fly", "missions/demo_3.yaml", "-o", str(out), "--sim",
                    "--sim-base-port", str(BASE_PORT + 20), cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    flight = json.loads((out / "flight.json").read_text())
    assert flight["completed"] and not flight["aborted"]
    assert (out / "manifest.json").exists() and (out / "missions" / "uav1.plan").exists()


def test_killed_vehicle_aborts_all_to_hold(demo: Path) -> None:
    # Killed after the swap (the frozen vehicle must not sit in another's path, or the
    # separation monitor rightly aborts first, naming that vehicle): demo_3's vehicles pass
    # each other in the first ~6 s of the stream and are > 20 m apart after 8 s.
    faults = Faults(per_vehicle={2: VehicleFaults(kill_at_s=17.0)})
    t0 = time.monotonic()
    report, _, _ = fly(demo, BASE_PORT + 40, sim_options={"faults": faults})
    assert report.aborted and report.abort_reason is not None
    assert report.abort_reason.vehicle == "uav2"
    assert "heartbeat" in report.abort_reason.reason
    doc = json.loads((demo / "flight.json").read_text())
    assert doc["abort_reason"]["vehicle"] == "uav2"
    # Every live vehicle was commanded to hold (PX4 AUTO.LOITER) after the abort.
    for vid, v in report.vehicles.items():
        if vid == "uav2":
            continue
        holds = [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE(AUTO.LOITER)"]
        assert holds and holds[0]["t_s"] - report.abort_reason.t_s < 2.0, (vid, v.commands)
    assert time.monotonic() - t0 < 120


def test_lossy_links_still_fly_and_loss_is_reported(demo: Path) -> None:
    lossy = VehicleFaults(drop_in=0.2, drop_out=0.2)
    faults = Faults(seed=3, per_vehicle={i: lossy for i in range(1, 4)})
    report, _, _ = fly(demo, BASE_PORT + 60, sim_options={"faults": faults})
    assert report.completed and not report.aborted, report.abort_reason
    lost = sum(v.seq_lost for v in report.vehicles.values())
    seen = sum(v.seq_received for v in report.vehicles.values())
    assert 0.1 < lost / (lost + seen) < 0.3


def test_missing_vehicle_at_start_fails_naming_it(demo: Path) -> None:
    result = PlanResult.load(demo)
    streams = validated_streams(result, demo)
    layout = sim_layout(result.scenario, BASE_PORT + 80)
    with pytest.raises(BridgeError, match="uav1"):
        fly_plan(result, streams, layout.endpoints, demo, origins=layout.origins)


def test_signing_unsigned_ignored_signed_flies(demo: Path, tmp_path: Path) -> None:
    key = os.urandom(32)
    result = PlanResult.load(demo)
    streams = validated_streams(result, demo)
    layout = sim_layout(result.scenario, BASE_PORT + 100)
    from sim.mavlink_swarm import SimSwarm

    with SimSwarm(result.scenario.n_vehicles, base_port=BASE_PORT + 100, signing_key=key,
                  **layout.swarm_kwargs()) as swarm:
        with pytest.raises(BridgeError):  # unsigned: arm / mode commands are never answered
            fly_plan(result, streams, layout.endpoints, demo, origins=layout.origins)
        assert all(s["rejected_unsigned"] > 0 for s in swarm.stats())
        assert not any(s["armed"] for s in swarm.stats())
        report = fly_plan(result, streams, layout.endpoints, demo, origins=layout.origins,
                          signing_key=key)
    assert report.completed and not report.aborted
    end = np.array([v.final_error_to_goal_m for v in report.vehicles.values()])
    assert np.all(end < 0.5)
