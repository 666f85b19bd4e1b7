"""Fleet diagnosis on Dask with real worker processes, on a small generated fleet.

Three Aerosondes x three 20 s flights by the sim bridge and a Cessna on JSBSim: uav01's
aileron loses 5 % a flight, uav02 gains parasitic drag after its first flight, uav03 and the
Cessna only have their manufacturing scatter (the proof's 8 x 12 at 2 % a flight is
benchmarks/bench_fleet.py; this is the same pipeline at a size the suite can afford: a
trend is two flights outside the scatter up to the last, so three flights are the fewest
that show one leaving it). One extra file is not a recording at all.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from free_port import free_port

from companiond.fleet import diagnose_fleet, diagnose_one, expand_recordings
from companiond.fleet.run import largest_first, recording_key
from companiond.model.airframe import airframe_to_toml, load_airframe
from sim_bridge.fleet import fly_fleet, plan_fleet

pytest.importorskip("distributed")

COMPANIOND = [sys.executable, "-m", "companiond"]
DASK = str(Path(sys.executable).with_name("dask"))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fleet")
    # three Aerosondes on the sim bridge and a Cessna on JSBSim (uav04, its airframe beside it)
    plan = plan_fleet(4, 3, servo=1, drag=2, servo_loss=0.05, drag_rise=0.02, drag_after=1,
                      jsbsim=1)
    fly_fleet(plan, out, duration_s=20.0, processes=2)
    (out / "uav03" / "uav03_2026-03-09_f05.tlog").write_bytes(b"not a telemetry log\n" * 50)
    return out


@pytest.fixture(scope="module")
def report(fleet, tmp_path_factory) -> tuple[Path, dict, str]:
    out = tmp_path_factory.mktemp("report")
    proc = subprocess.run([*COMPANIOND, "diagnose", str(fleet), "--fleet-report", str(out),
                           "--workers", "2"], capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads((out / "fleet.json").read_text()), proc.stdout + proc.stderr


def test_the_trends_name_the_weakening_servo_and_the_drag_rise_and_no_healthy_vehicle(report):
    out, doc, text = report
    print("\n" + text)
    named = {(o["vehicle"], o["parameter"]): o for o in doc["outliers"]}
    assert {("uav01", "aileron_effectiveness"), ("uav02", "parasitic_drag")} <= set(named), named
    # Known limit: the emulated ArduPlane mixes the aileron into the rudder, and on 20 s
    # flights the diagnosis's unclaimed rudder-effectiveness candidate follows the weakening
    # aileron; nothing else on uav01 and nothing on the other vehicles is named.
    assert set(named) - {("uav01", "aileron_effectiveness"), ("uav02", "parasitic_drag"),
                         ("uav01", "rudder_effectiveness")} == set(), named
    assert named[("uav02", "parasitic_drag")]["leaves_scatter_at_flight"] == 2
    servo = named[("uav01", "aileron_effectiveness")]
    assert servo["leaves_scatter_at_flight"] == 2  # 0.95 of nominal, then 0.90
    assert servo["slope_per_flight"] == pytest.approx(-0.05, abs=0.01)
    # grouped by vehicle and date, the failing file reported with its reason, not stopping
    assert [f["date"] for f in doc["vehicles"]["uav02"]["flights"]] == [
        "2026-03-02", "2026-03-03", "2026-03-04"]
    assert doc["recordings"] == 13 and doc["diagnosed"] == 12
    # the Cessna is diagnosed against its own airframe and compared with its own type only
    assert doc["vehicles"]["uav04"]["aircraft"] == "c172p"
    assert {v["aircraft"] for k, v in doc["vehicles"].items() if k != "uav04"} == {"aerosonde"}
    assert doc["parameters"]["aileron_effectiveness"]["aircraft"]["c172p"]["vehicles"] == ["uav04"]
    [bad] = doc["failed"]
    assert bad["recording"] == "uav03_2026-03-09_f05.tlog" and bad["reason"]
    assert "\n" not in bad["reason"] and "Traceback" not in text
    page = (out / "fleet.html").read_text()
    assert page.count("<img") >= 2 and "data:image/png;base64," in page and "uav01" in page


def test_a_rerun_diagnoses_only_what_is_new(report, fleet):
    out, doc, _ = report
    proc = subprocess.run([*COMPANIOND, "diagnose", str(fleet), "--fleet-report", str(out),
                           "--workers", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "13 of 13 recordings from the cache" in proc.stderr
    assert json.loads((out / "fleet.json").read_text()) == doc


def test_a_vehicle_with_its_own_airframe_gets_the_document_diagnose_gives_that_file_alone(
        report, fleet, tmp_path):
    out, _, _ = report
    cessna = sorted((fleet / "uav04").glob("*.tlog"))[0]
    alone = tmp_path / "alone.json"
    proc = subprocess.run([*COMPANIOND, "diagnose", str(cessna), "--airframe",
                           str(fleet / "uav04" / "airframe.toml"), "--json", str(alone),
                           "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    key = recording_key(cessna, airframe_to_toml(load_airframe(fleet / "uav04" / "airframe.toml")),
                        2)
    cached = json.loads((out / "cache" / f"{key}.json").read_text())["document"]
    assert json.loads(alone.read_text()) == cached


def test_the_largest_recordings_go_first_and_a_vanished_one_last(tmp_path):
    sizes = {"small": 10, "large": 3000, "medium": 200}
    todo = {}
    for name, size in sizes.items():
        (tmp_path / f"{name}.tlog").write_bytes(b"x" * size)
        todo[name] = tmp_path / f"{name}.tlog"
    todo["gone"] = tmp_path / "gone.tlog"  # never written: its own task reports it
    assert [key for key, _ in largest_first(todo)] == ["large", "medium", "small", "gone"]


def test_without_dask_or_with_a_bad_input_one_line_and_exit_2(tmp_path):
    proc = subprocess.run([*COMPANIOND, "diagnose", str(tmp_path / "nothing"), "--fleet-report",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "no such file" in proc.stderr
    proc = subprocess.run([*COMPANIOND, "diagnose", "a.tlog", "b.tlog"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "--fleet-report" in proc.stderr
    # the missing extra, with Dask hidden from a child interpreter
    code = ("import sys; sys.modules['distributed'] = None\n"
            "from companiond.cli import main; sys.exit(main(sys.argv[1:]))")
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "x.tlog").write_bytes(b"x")
    proc = subprocess.run([sys.executable, "-c", code, "diagnose", str(tmp_path / "r"),
                           "--fleet-report", str(tmp_path / "out")], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "pip install 'companiond[fleet]'" in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1



def test_a_dask_cluster_losing_a_worker_still_diagnoses_each_recording_once(fleet, report,
                                                                           tmp_path):
    out, doc, _ = report
    paths = [p for p in expand_recordings([str(fleet)]) if "f05" not in p.name]
    # a healthy flight and the last two with findings: the slow ones outlast the kill
    chosen = [p for p in paths if p.name.startswith(("uav03_2026-03-02", "uav01_2026-03-04",
                                                     "uav02_2026-03-04"))]
    assert len(chosen) == 3
    port = free_port()
    procs = []
    try:
        procs.append(subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port",
                                       str(port), "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for _ in range(2):
            procs.append(subprocess.Popen([DASK, "worker", f"tcp://127.0.0.1:{port}",
                                           "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard"], start_new_session=True,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client  # the test's own look at the cluster

        with Client(f"tcp://127.0.0.1:{port}", timeout=60) as watcher:
            watcher.wait_for_workers(2, timeout=60)  # both workers up before the run
        lines: list[str] = []
        killed = threading.Event()

        def progress(text: str) -> None:
            lines.append(text)
            if not killed.is_set():  # the first recording is back: one worker dies now
                os.killpg(procs[1].pid, signal.SIGKILL)
                killed.set()

        result = diagnose_fleet(chosen, "aerosonde", scheduler=f"tcp://127.0.0.1:{port}",
                                progress=progress)
        assert killed.is_set() and procs[1].wait(5) is not None
        assert result.stats["workers_seen"] == 2
        assert [r.path for r in result.results] == [str(p) for p in chosen]
        assert all(r.ok for r in result.results), [r.reason for r in result.results]
        assert len(lines) == len(chosen)  # each recording reported once
        # identical to the LocalCluster run and to diagnose on the file alone, in-process
        by_name = {f["recording"]: f for v in doc["vehicles"].values() for f in v["flights"]}
        for r in result.results:
            name = Path(r.path).name
            assert r.document["recording"] == name
            cached = json.loads((out / "cache" / f"{r.key}.json").read_text())["document"]
            assert json.dumps(r.document) == json.dumps(cached), name
            assert by_name[name]["score_after"] == r.document["final"]["score"]
        alone = diagnose_one(str(chosen[0]), "aerosonde")
        assert json.dumps(alone["document"]) == json.dumps(result.results[0].document)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
