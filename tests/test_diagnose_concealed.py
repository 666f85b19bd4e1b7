"""diagnose on concealed-effect recordings (issue 8, "Proof on concealed effects").

Each recording is a sim-bridge tlog flown closed loop (companiond.diagnose.generate: the
bridge's ArduPlane emulation holds the attitude, a ground station on a loopback socket
flies GUIDED with test inputs) with a fixed seed; the answers go to a truth.json sidecar
that the diagnosis never opens (each recording is diagnosed as a copy in a folder without
its sidecar). Two airframes (the benchmark flies three), an effect near the noise floor,
one starting mid-flight and two flights without any effect. The diagnoses run two at a time (the machine's two
cores).
"""

from __future__ import annotations

import json
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from companiond.diagnose import ConcealedEffect as E
from companiond.diagnose import fly, write_recording

AIRFRAMES = Path(__file__).resolve().parents[1] / "companiond" / "diagnose" / "airframes"
TRAINER = str(AIRFRAMES / "trainer.toml")

#: name -> (airframe, concealed effects, seed)
CASES = {
    "elevator_lag": ("aerosonde", [E("actuator_lag", "elevator", {"tau_s": 0.09})], 10),
    "wind": ("aerosonde", [E("wind", None, {"wn": 4.0, "we": -3.0, "wd": 0.0})], 11),
    "aileron_failure_midflight": (
        "aerosonde", [E("control_effectiveness", "aileron", {"gain": 0.6}, onset_s=12.0)], 12),
    "pitot_scale": (TRAINER, [E("airspeed_sensor_scale", None, {"gain": 0.9})], 13),
    # near the noise floor: a 35 ms elevator transport delay behind the pitch loop
    "weak_elevator_delay": (TRAINER, [E("actuator_delay", "elevator", {"delay_s": 0.035})], 14),
}
CLEAN = {"none_aerosonde": ("aerosonde", [], 20), "none_trainer": (TRAINER, [], 21)}
DURATION_S = 24.0


def _diagnose(args):
    path, airframe = args
    from companiond.diagnose import diagnose_recording
    from companiond.model.airframe import load_airframe

    # one effect per step is enough here; pairs are exercised by benchmarks/bench_diagnose.py
    return diagnose_recording(path, load_airframe(airframe), Path(airframe).stem, max_effects=1).document


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("concealed")
    return {name: write_recording(fly(af, effects, duration_s=DURATION_S, seed=seed),
                                  root / f"{name}.tlog")
            for name, (af, effects, seed) in {**CASES, **CLEAN}.items()}


@pytest.fixture(scope="module")
def diagnoses(recordings, tmp_path_factory):
    blind = tmp_path_factory.mktemp("blind")
    jobs = []
    for name, path in recordings.items():
        copy = blind / path.name  # no truth.json beside it: the tool cannot have read one
        shutil.copy(path, copy)
        jobs.append((str(copy), {**CASES, **CLEAN}[name][0]))
    with ProcessPoolExecutor(max_workers=2) as pool:
        docs = list(pool.map(_diagnose, jobs))
    return dict(zip(recordings, docs, strict=True))


def _truth(path):
    return json.loads(path.with_suffix(".truth.json").read_text())


def test_recordings_are_bridge_tlogs_flown_closed_loop(recordings):
    from hal.recording import read_recording

    rec = read_recording(recordings["elevator_lag"])
    assert rec.kind == "tlog" and rec.fixed_wing
    assert [m for _, _, m in rec.modes][-1] == "GUIDED"  # the ground station's mode change
    assert rec.counts["SERVO_OUTPUT_RAW"] >= 0.95 * 50 * DURATION_S  # 50 Hz streams granted
    assert "SERVO1_FUNCTION" in rec.params  # the ground station fetched the parameters
    assert rec.other_systems.get("255/190", 0) > 20 * DURATION_S  # the GUIDED setpoints, logged
    for path in recordings.values():
        assert not _truth(path)["crashed"]


@pytest.mark.parametrize("name", list(CASES))
def test_true_effect_is_the_top_significant_finding(name, recordings, diagnoses):
    doc = diagnoses[name]
    truth = _truth(recordings[name])["effects"][0]
    sig = [f for f in doc["findings"] if f["significant"]]
    assert sig, f"{name}: no significant finding: {doc['findings']}"
    top = sig[0]
    assert (top["effect"], top["target"]) == (truth["effect"], truth["target"]), doc["findings"]
    for key, value in truth["params"].items():
        if abs(value) > 0.5 or truth["effect"] != "wind":
            assert top["params"][key] == pytest.approx(value, rel=0.25), key
        else:  # a small wind component is judged against the wind's size
            assert abs(top["params"][key] - value) < 0.25 * 5.0, key
    if truth["onset_s"] is not None:
        assert top["t_start_s"] is not None
        assert abs(top["t_start_s"] - truth["onset_s"]) < 2.0
        assert f"from t = {top['t_start_s']:.1f} s" in top["explanation"]  # the sentence says when
    else:
        assert top["t_start_s"] is None
    assert doc["final"]["score"] > doc["baseline"]["score"]
    assert doc["method"]["cost_to_noise_after"] < doc["method"]["cost_to_noise_before"]


@pytest.mark.parametrize("name", list(CLEAN))
def test_no_significant_finding_without_an_effect(name, diagnoses):
    doc = diagnoses[name]
    assert not [f for f in doc["findings"] if f["significant"]], doc["findings"]


def test_document_follows_the_contract(diagnoses):
    doc = diagnoses["elevator_lag"]
    assert doc["schema"] == "companiond.diagnose/1"
    for key in ("recording", "airframe", "duration_s", "baseline", "mismatch", "findings", "final"):
        assert key in doc
    for part in ("baseline", "final"):
        assert 0.0 <= doc[part]["score"] <= 1.0
        for ch in ("p", "q", "r", "phi", "theta", "Va", "vd"):
            assert set(doc[part]["fit"][ch]) >= {"r2", "nrmse"}
    for f in doc["findings"]:
        assert set(f) >= {"effect", "target", "params", "t_start_s", "significant", "score_before",
                          "score_after", "explanation"}
    for m in doc["mismatch"]:
        assert set(m) >= {"channel", "t_start_s", "t_end_s", "share", "note"}
        assert 0.0 <= m["t_start_s"] < m["t_end_s"] <= doc["duration_s"] + 3.0
    # the mismatch of an elevator lag is in pitch
    assert doc["mismatch"][0]["channel"] in ("q", "theta")
    # the data-compatibility check ran on the sensors' own streams (compatibility.py)
    assert "skipped" not in doc["sensors"], doc["sensors"]


def test_sensor_check_never_contradicts_the_pitot_scale(diagnoses):
    # The catalog's dynamic fit claims it. The kinematic check needs heading changes to tell a
    # pitot scale from a wind: on these 24 s it either recovers it or holds it and says why
    # (measured 2026-12-12: held, correlation with the wind +0.998); the SITL flight's 0.938
    # is recovered from its 5 minutes (tests/test_diagnose_compatibility.py).
    doc = diagnoses["pitot_scale"]
    sensors = doc["sensors"]
    if "K_Va" in sensors["held"]:
        assert "wind" in sensors["held"]["K_Va"]
    else:
        assert sensors["estimates"]["K_Va"] == pytest.approx(0.9, abs=0.02), sensors
    pitot = [f for f in doc["findings"] if f["effect"] == "airspeed_sensor_scale"]
    assert len(pitot) == 1 and pitot[0]["params"]["gain"] == pytest.approx(0.9, rel=0.25)


def test_the_bridge_stamps_outputs_like_the_firmware():
    # ArduPlane sends SERVO_OUTPUT_RAW in the loop that computed it, stamped with that loop's
    # time, beside the ATTITUDE of the same loop: a logged servo value acts from its stamp on
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sim_bridge.bridge import SimBridge
    from sim_bridge.scenario import load_scenario

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    mav = mavlink.MAVLink(None)
    seen = []
    with SimBridge(load_scenario("default")) as bridge:
        bridge.add_udp(gcs.getsockname())
        for _ in range(60):  # 1.2 s of 50 Hz ticks; SERVO_OUTPUT_RAW at its default 4 Hz
            tick_s = bridge.time_s
            bridge.step()
            msgs = []
            while True:
                try:
                    msgs += mav.parse_buffer(gcs.recv(65535)) or []
                except BlockingIOError:
                    break
            by_type = {m.get_type(): m for m in msgs}
            servo = by_type.get("SERVO_OUTPUT_RAW")
            if servo is not None:
                pwm = bridge.outputs.servo_pwm  # what this tick's flight controller wrote
                assert servo.time_usec == round(tick_s * 1e6)
                assert [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw] == \
                    [pwm[1], pwm[2], pwm[3], pwm[4]]
                assert by_type["ATTITUDE"].time_boot_ms == round(tick_s * 1e3)
                seen.append(tick_s)
    gcs.close()
    assert len(seen) >= 4 and seen[0] == 0.0
