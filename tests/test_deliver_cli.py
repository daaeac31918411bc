"""dcaswarm run/export/upload through the real CLI: files, gates, mission-mode refusal, upload."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from pymavlink import mavwp
from test_missions_export import check_plan_structure, compare_plan_files
from test_pipeline import dcaswarm
from test_upload import AutopilotPeer, free_ports

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden"
CSV_HEADER = "t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,an_m_s2,ae_m_s2,ad_m_s2"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> Path:
    """``dcaswarm run missions/demo_3.yaml``: plan, validate, export (PX4)."""
    out = tmp_path_factory.mktemp("demo_run") / "demo"
    proc = dcaswarm("run", "missions/demo_3.yaml", "-o", str(out), cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_run_exports_all_three_formats_with_manifest(demo_run: Path) -> None:
    manifest = json.loads((demo_run / "manifest.json").read_text())
    ids = ["uav1", "uav2", "uav3"]
    assert [v["id"] for v in manifest["vehicles"]] == ids
    expected = {f"missions/{v}.plan" for v in ids} | {f"missions/{v}.waypoints" for v in ids}
    expected |= {f"setpoints/{v}.csv" for v in ids}
    assert set(manifest["files"]) == expected
    for rel, entry in manifest["files"].items():  # every file is what the manifest says
        assert hashlib.sha256((demo_run / rel).read_bytes()).hexdigest() == entry["sha256"]
    validation = json.loads((demo_run / "validation.json").read_text())
    assert manifest["validation"]["stream_sha256"] == validation["stream_sha256"]
    assert manifest["mission_validation"]["passed"] is True
    mission_val = json.loads((demo_run / "mission_validation.json").read_text())
    assert mission_val["mode"] == "mission" and mission_val["passed"] is True
    assert mission_val["min_separation_m"] >= 5.0


def test_demo_plan_file_matches_golden_and_qgc_structure(demo_run: Path) -> None:
    for vid in ("uav1", "uav2", "uav3"):
        doc = json.loads((demo_run / "missions" / f"{vid}.plan").read_text())
        check_plan_structure(doc)
        assert doc["mission"]["firmwareType"] == 12 and doc["groundStation"] == "dcaswarm"
    # Numbers within 1e-6: the plan comes from an interior-point solve on this machine type.
    compare_plan_files(demo_run / "missions" / "uav1.plan", GOLDEN / "demo_3_uav1.plan", tol=1e-6)


def test_waypoints_and_csv_are_readable(demo_run: Path) -> None:
    loader = mavwp.MAVWPLoader()
    loader.load(str(demo_run / "missions" / "uav2.waypoints"))
    plan_doc = json.loads((demo_run / "missions" / "uav2.plan").read_text())
    # WPL row 0 is home; the rest are the .plan items in order.
    commands = [loader.wp(i).command for i in range(1, loader.count())]
    assert commands == [it["command"] for it in plan_doc["mission"]["items"]]
    lines = (demo_run / "setpoints" / "uav2.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER
    plan = json.loads((demo_run / "plan.json").read_text())
    duration = (plan["scenario"]["horizon"]["steps"] - 1) * plan["dt_s"]
    assert len(lines) - 1 == int(round(duration * 20.0)) + 1
    first = [float(x) for x in lines[1].split(",")]
    start = plan["vehicles"][1]["position_m"][0]
    assert first[1:4] == pytest.approx([start[1], start[0], -start[2]], abs=1e-9)  # NED


def test_export_ardupilot_and_gate_refusals(demo_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(demo_run, out)
    proc = dcaswarm("export", str(out), "--autopilot", "ardupilot", "--formats", "plan")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "missions" / "uav1.plan").read_text())
    assert doc["mission"]["firmwareType"] == 3
    # A validation that is not for these streams: refused, one line, exit 2.
    val = json.loads((out / "validation.json").read_text())
    val["stream_sha256"] = "0" * 64
    (out / "validation.json").write_text(json.dumps(val))
    before = (out / "manifest.json").read_bytes()
    proc = dcaswarm("export", str(out))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
    assert (out / "manifest.json").read_bytes() == before
    (out / "validation.json").unlink()
    proc = dcaswarm("export", str(out))
    assert proc.returncode == 2 and "validate" in proc.stderr
    proc = dcaswarm("export", str(demo_run), "--formats", "plan,kml")
    assert proc.returncode == 2 and "kml" in proc.stderr


def test_coarse_waypoints_cut_corners_and_are_refused(demo_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "coarse"
    shutil.copytree(demo_run, out)
    shutil.rmtree(out / "missions")
    proc = dcaswarm("export", str(out), "--waypoint-every", "9")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "separation" in proc.stderr and "--max-deviation" in proc.stderr
    assert " at t = " in proc.stderr  # names the pair and the time
    assert not (out / "missions").exists()  # no mission file is exported as validated
    assert json.loads((out / "mission_validation.json").read_text())["passed"] is False


def test_upload_to_mavsdk_autopilots(demo_run: Path) -> None:
    ports = free_ports(3)
    peers = [AutopilotPeer(i + 1, f"udpout://127.0.0.1:{port}") for i, port in enumerate(ports)]
    try:
        args = [f"--vehicle=uav{i + 1}=udpin://127.0.0.1:{port}" for i, port in enumerate(ports)]
        proc = dcaswarm("upload", str(demo_run), *args, "--timeout", "30")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        report = json.loads((demo_run / "upload.json").read_text())
        assert all(v["ok"] for v in report["vehicles"].values())
        for i, peer in enumerate(peers):
            received = peer.last_mission()
            doc = json.loads((demo_run / "missions" / f"uav{i + 1}.plan").read_text())
            assert [it.command for it in received] == [
                it["command"] for it in doc["mission"]["items"]
            ]
    finally:
        for peer in peers:
            peer.close()


def test_upload_to_missing_vehicle_fails_naming_it(demo_run: Path) -> None:
    (port,) = free_ports(1)
    proc = dcaswarm("upload", str(demo_run), f"--vehicle=uav2=udpin://127.0.0.1:{port}",
                    "--timeout", "2")
    assert proc.returncode == 1
    assert "uav2" in proc.stdout
