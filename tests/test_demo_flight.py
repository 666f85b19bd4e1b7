"""``companiond demo`` from the command line: a shortened flight of the README's first
command, its printed summary, its JSON document and its exit code. The demo's full flight
(the default scenario, 8 m/s wind) is scored against the guidance targets, with the
daemon's latency, mode events, lockstep and tlog, by tests/test_guidance_sim_proof.py
(its ``wind8`` case)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_demo_command_writes_the_json_summary(tmp_path):
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "companiond", "demo", "--out", str(tmp_path / "d"), "--duration",
         "25", "--speedup", "100", "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "cross-track" in proc.stdout and "cycle latency" in proc.stdout
    doc = json.loads(out.read_text())
    for key in ("per_leg", "cross_track_mean_m", "cross_track_max_m", "altitude_rms_m",
                "airspeed_rms_m_s", "wind_error_m_s", "latency_p50_ms", "latency_p99_ms",
                "events"):
        assert key in doc
    assert doc["crashed"] is False and doc["events"][1]["to"] == "engaged"
    leg = next(iter(doc["per_leg"].values()))
    assert {"cross_track_mean_m", "cross_track_max_m", "altitude_rms_m"} <= set(leg)
