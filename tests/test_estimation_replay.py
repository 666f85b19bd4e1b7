"""The estimator over real recordings: ArduPlane SITL against SIMSTATE truth (with and
without the compass), the ALFA flights against ArduPilot's own ATTITUDE and WIND
(evidence, not truth), and the ``companiond replay`` command on .tlog, DataFlash .bin,
ALFA folders and the UAV-ART CSVs (refused: no position). Recordings are read through
hal.replay.iter_samples, the samples a live link would deliver."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from companiond.cli import main
from companiond.core.frames import euler_from_quaternion, wrap_pi
from companiond.core.samples import Attitude, Imu, RawMessage
from companiond.estimation import EkfParams, Health, initial_state, step
from companiond.estimation.review import (
    compare_with_autopilot,
    declination_from_log,
    gps_delay_from_samples,
    imu_delay_from_samples,
    replay_samples,
    wind_from_direction,
)
from hal.recording import iter_samples

# PROVENANCE.md of arduplane-guided-wind4: SIM_WIND_SPD 4, SIM_WIND_DIR 30 (from), no
# turbulence; VFR_HUD.airspeed reads ~0.938 x true airspeed.
SITL_WIND_NE = (-4.0 * math.cos(math.radians(30.0)), -4.0 * math.sin(math.radians(30.0)))


@pytest.fixture(scope="module")
def sitl_samples(sitl_flight):
    return list(iter_samples(sitl_flight, raw=("SIMSTATE",)))


@pytest.fixture(scope="module")
def declination(sitl_samples):
    found = declination_from_log(sitl_samples)
    assert found is not None
    return found


@pytest.fixture(scope="module")
def sitl_gps_delay(sitl_samples):
    return gps_delay_from_samples(sitl_samples)


@pytest.fixture(scope="module")
def sitl(sitl_samples, declination, sitl_gps_delay):
    # The GPS delay as measured on the flight (SITL's GPS is SIM_GPS1_LAG_MS = 100 ms old).
    # The compass is fused with the declination ArduPlane flew with, as `companiond
    # replay` does by default; it supersedes the autopilot's heading.
    return replay_samples(sitl_samples, EkfParams(gps_delay_s=sitl_gps_delay,
                                                  mag_declination_rad=declination[0]),
                          raw_types=(RawMessage,))


def test_the_imu_delay_measured_on_the_flight_is_its_low_pass_filters(sitl_samples):
    # SCALED_IMU is the INS_GYRO_FILTER output (20 Hz, second order: 11.3 ms of group delay);
    # EKF3's attitude, from the unfiltered delta angles, is true of its stamp
    assert 0.008 <= imu_delay_from_samples(sitl_samples) <= 0.014


def _rolling(delay_s: float, amplitude_rad: float = 0.5):
    """ATTITUDE at 50 Hz rolling 0.5 rad at 0.7 Hz, and a gyro that reads its roll rate
    ``delay_s`` late."""
    t = np.arange(0.0, 20.0, 0.02)
    w = 2.0 * math.pi * 0.7
    out = []
    for ti in t:
        phi = amplitude_rad * math.sin(w * ti)
        p_late = amplitude_rad * w * math.cos(w * (ti - delay_s))
        out.append(Attitude(ti, ti, phi, 0.0, 0.0, np.zeros(3)))
        out.append(Imu(ti, ti, np.array([0.0, 0.0, -9.8]), np.array([p_late, 0.0, 0.0])))
    return out


def test_the_imu_delay_is_the_gyros_lag_behind_the_attitude():
    assert imu_delay_from_samples(_rolling(0.012)) == pytest.approx(0.012, abs=0.0011)
    assert imu_delay_from_samples(_rolling(0.0)) == pytest.approx(0.0, abs=0.0011)
    assert imu_delay_from_samples(_rolling(0.012, amplitude_rad=0.0)) is None  # no rotation
    assert imu_delay_from_samples(_rolling(0.012)[:50]) is None  # too short


def test_the_filter_takes_an_imu_sample_as_true_of_its_stamp_less_the_delay():
    state = initial_state()
    sample = Imu(10.0, 10.0, np.array([0.0, 0.0, -9.8]), np.zeros(3))
    late = step(state, sample, EkfParams(imu_delay_s=0.011))
    assert late.pending.imu_last["SCALED_IMU"][0] == pytest.approx(9.989)
    assert step(state, sample, EkfParams()).pending.imu_last["SCALED_IMU"][0] == 10.0


def test_the_gps_delay_measured_on_the_flight_is_sitls(sitl_gps_delay):
    # SIM_GPS1_LAG_MS 100 in the flight's parameters; the filter's pitch is unbiased at
    # 0.06-0.09 s (docs/estimation.md, "Real firmware")
    assert 0.05 <= sitl_gps_delay <= 0.12


def _truth(result):
    return np.array([(r.time_s, r.fields["roll"], r.fields["pitch"], r.fields["yaw"])
                     for r in result.raw if r.type == "SIMSTATE"])


def _attitude_rms_against(result, truth, settle_s=60.0, until_s=None):
    t0 = result.time_s[0] + settle_s  # after takeoff and the first turns
    t1 = result.time_s[-1] if until_s is None else min(result.time_s[-1], until_s)
    truth = truth[(truth[:, 0] > t0) & (truth[:, 0] <= t1)]
    i = np.searchsorted(result.time_s, truth[:, 0], side="right") - 1
    ours = np.column_stack(euler_from_quaternion(result.x[i, 6:10]))
    d = np.degrees(wrap_pi(ours - truth[:, 1:4]))
    return np.sqrt(np.mean(d**2, axis=0))


def _ekf3_rms_against(result, truth, settle_s=60.0):
    t0 = result.time_s[0] + settle_s
    ap = result.autopilot_attitude
    ap = ap[(ap[:, 0] > t0)]
    j = np.searchsorted(truth[:, 0], ap[:, 0]).clip(0, len(truth) - 1)
    return np.sqrt(np.mean(np.degrees(wrap_pi(ap[:, 1:4] - truth[j, 1:4])) ** 2, axis=0))


def test_sitl_attitude_against_simstate_truth(sitl):
    truth = _truth(sitl)
    assert len(truth) == 7013  # every SIMSTATE passed through (PROVENANCE)
    rms = _attitude_rms_against(sitl, truth)
    ekf3 = _ekf3_rms_against(sitl, truth)
    print(f"\nSITL attitude vs SIMSTATE RMS deg: ours {rms.round(2)}, EKF3 {ekf3.round(2)}")
    assert np.all(rms < 1.0)
    assert np.sqrt(np.mean(rms**2)) <= np.sqrt(np.mean(ekf3**2))  # no worse than EKF3
    assert all(h is Health.OK for h in sitl.health)


def test_sitl_compass_heading_helps_against_simstate_truth(sitl, sitl_samples, declination,
                                                           sitl_gps_delay):
    """The tilt-compensated compass heading (declination: ArduPlane's, read from its
    ATTITUDE against the compass) against no heading source at all: better yaw, no worse
    roll and pitch, and within 0.25 deg of EKF3's own yaw error."""
    dec, _spread, source = declination
    # SITL's field model at CMAC (-35.36, 149.17): declination about +12.5 deg
    assert source == "SCALED_IMU" and 11.0 < math.degrees(dec) < 14.5
    truth = _truth(sitl)
    # compared over 60-200 s of flight (the no-heading run stops there: test time)
    end = sitl.time_s[0] + 200.0
    base = replay_samples([s for s in sitl_samples if s.time_s <= end],
                          EkfParams(gps_delay_s=sitl_gps_delay, use_magnetometer=False,
                                    use_autopilot_heading=False))
    rms_none = _attitude_rms_against(base, truth, until_s=end)
    rms_mag = _attitude_rms_against(sitl, truth, until_s=end)
    rms_ekf3 = _ekf3_rms_against(sitl, truth)
    print(f"\nSITL attitude RMS deg vs SIMSTATE: no heading {rms_none.round(3)}, compass "
          f"{rms_mag.round(3)} (declination {math.degrees(dec):.1f} deg), EKF3 "
          f"{rms_ekf3.round(3)}")
    c = sitl.final.counts
    assert c["mag:accepted"] > 200 and c.get("mag:nis", 0) < 0.05 * c["mag:accepted"]
    assert c.get("heading:accepted", 0) < 5  # superseded by the compass (before its first)
    assert rms_mag[2] < rms_none[2]  # the compass helps yaw
    assert np.all(rms_mag[:2] < rms_none[:2] + 0.05)  # and does not hurt roll, pitch
    assert rms_mag[2] < rms_ekf3[2] + 0.25


def test_sitl_wind_against_the_simulated_wind(sitl):
    in_air = (sitl.time_s > sitl.time_s[0] + 60.0) & (np.hypot(sitl.x[:, 3], sitl.x[:, 4]) > 8)
    w = sitl.x[in_air, 16:18]
    err = np.linalg.norm(w - SITL_WIND_NE, axis=1)
    spd, frm = wind_from_direction(w.mean(axis=0))
    W = sitl.autopilot_wind
    W = W[W[:, 0] > sitl.time_s[0] + 60.0]
    err_ekf3 = np.linalg.norm(W[:, 1:3] - SITL_WIND_NE, axis=1)
    k = sitl.x[in_air, 18].mean()
    print(f"\nSITL wind: ours {spd:.2f} m/s from {frm:.0f} deg, RMS error {np.sqrt(np.mean(err**2)):.2f}"
          f" m/s; EKF3 RMS error {np.sqrt(np.mean(err_ekf3**2)):.2f} m/s; pitot scale {k:.3f}")
    assert abs(spd - 4.0) < 0.5 and abs(frm - 30.0) < 10.0
    assert np.sqrt(np.mean(err**2)) < 0.4
    assert np.sqrt(np.mean(err**2)) <= np.sqrt(np.mean(err_ekf3**2))  # no worse than EKF3
    assert abs(k - 0.938) < 0.02  # the SITL pitot quirk, found by the filter


#: In CI: a flight with a working pitot and one with the dead pitot of the 2018-09/10
#: flights. All eight: benchmarks/bench_estimation_replay.py (same assertions, printed).
ALFA_CI = ("alfa-no-failure-with-airspeed", "alfa-elevator-failure")


def _alfa_tlogs(real_data):
    return [next((real_data / name).glob("*.tlog")) for name in ALFA_CI]


@pytest.fixture(scope="module")
def alfa(real_data):
    out = {}
    for path in _alfa_tlogs(real_data):
        result = replay_samples(iter_samples(path), EkfParams())
        out[path.parent.name] = (result, compare_with_autopilot(result))
    return out


def test_alfa_flights_against_the_autopilot(alfa):
    assert set(alfa) == set(ALFA_CI)
    print()
    for name, (result, s) in alfa.items():
        ours = wind_from_direction(s["wind_ne_mean"])
        theirs = wind_from_direction(s["autopilot_wind_ne_mean"])
        dead = result.final.pitot_dead
        print(f"{name:28s} attitude RMS diff deg {s['attitude_rms_deg']}, wind ours "
              f"{ours[0]:.1f} m/s from {ours[1]:.0f}, EKF3 {theirs[0]:.1f} from {theirs[1]:.0f}, "
              f"pitot {'dead' if dead else 'ok'}, scale {s['airspeed_scale']:.3f}")
        assert Health.FAILED not in result.health
        assert s["estimates"] > 500
        assert max(s["attitude_rms_deg"]) < 4.0  # 10 Hz IMU against EKF3's 400 Hz
        diff = np.subtract(s["wind_ne_mean"], s["autopilot_wind_ne_mean"])
        assert np.linalg.norm(diff) < 1.5
        assert s["horizontal_position_rms_diff_m"] < 5.0


def test_alfa_dead_pitot_is_detected_and_never_fused(alfa):
    for name, (result, _) in alfa.items():
        counts = result.final.counts
        july = name in ("alfa-engine-failure", "alfa-no-failure-with-airspeed")
        if july:  # the July 2018 flights have a working pitot
            assert not result.final.pitot_dead and counts["airspeed:accepted"] > 100
        else:
            assert result.final.pitot_dead, name
            assert counts.get("airspeed:accepted", 0) == 0
            assert result.final.health is Health.DEGRADED
            assert "pitot" in result.final.reason


def test_replay_command_writes_csv_and_summary_and_finds_the_gps_delay(real_data, tmp_path,
                                                                         capsys):
    import json

    tlog = next((real_data / "alfa-no-failure-with-airspeed").glob("*.tlog"))
    assert main(["replay", str(tlog), "--out", str(tmp_path), "--gps-delay", "auto"]) == 0
    out = capsys.readouterr().out
    assert "attitude vs autopilot ATTITUDE" in out and "autopilot WIND" in out
    assert "auto; summed mean NIS" in out
    with open(tmp_path / "estimates.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:4] == ["time_s [s]", "lat [deg]", "lon [deg]", "alt [m]"]
    assert rows[0][-1] == "health" and "wind_n [m/s]" in rows[0]
    assert len(rows) > 700
    lat = float(rows[-1][1])
    assert 40.0 < lat < 41.0  # Pittsburgh
    summary = json.loads((tmp_path / "summary.json").read_text())
    scores = summary["gps_delay_scores"]
    assert set(scores) == {"0.0", "0.1", "0.2", "0.3"}
    chosen = summary["params"]["gps_delay_s"]
    assert scores[str(chosen)] == min(scores.values())


def test_replay_command_on_a_copter_dataflash_log(real_data, tmp_path, capsys):
    """A DataFlash .bin (ArduCopter 3.4, a loss of control at ~140 s): GPS, BARO, IMU and
    MAG carried through hal; the fixed-wing-only updates are switched off and said so."""
    import json

    path = real_data / "copter-loss-of-control" / "log_0036_mechanical_failure.bin"
    assert main(["replay", str(path), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "not a fixed-wing (MAV_TYPE 2)" in out and "compass MAG" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    c = summary["counts"]
    assert c["gps_position:accepted"] > 600 and c["baro:accepted"] > 1300
    assert c["mag:accepted"] > 100 and "sideslip:accepted" not in c
    assert "airspeed:accepted" not in c
    assert summary["health"]["OK"] > 0.95
    assert summary["horizontal_position_rms_diff_m"] < 3.0  # against the log's POS
    with open(tmp_path / "estimates.csv") as fh:
        rows = list(csv.reader(fh))[1:]
    t = np.array([float(r[0]) for r in rows])
    phi = np.array([float(r[7]) for r in rows])
    assert len(rows) > 3000
    # level-ish until the failure, then the roll the log's ATT shows (>90 deg)
    assert np.degrees(np.abs(phi[t < 130.0])).max() < 25.0
    assert np.degrees(np.abs(phi[t > 140.0])).max() > 60.0


def test_replay_command_on_an_alfa_folder_and_a_uavart_csv(real_data, tmp_path, capsys):
    folder = real_data / "alfa-engine-failure"
    assert main(["replay", str(folder), "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "autopilot WIND" in out and "attitude vs autopilot ATTITUDE" in out
    csv_path = real_data / "uavart-doublets" / "maneuvers" / "2022_05_07_11_13_57_ail_1.csv"
    assert main(["replay", str(csv_path), "--out", str(tmp_path / "u")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot estimate: no GPS fix" in err


def test_replay_command_bad_input_is_one_line(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "missing.tlog")]) == 2
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert main(["replay", str(empty), "--out", str(tmp_path / "o")]) == 2
    other = tmp_path / "flight.xyz"
    other.write_text("x")
    assert main(["replay", str(other)]) == 2
    assert main(["replay", str(empty), "--gps-delay", "soon"]) == 2
    assert main(["replay", str(empty), "--declination", "east"]) == 2
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(bytes(range(256)) * 40)
    assert main(["replay", str(garbage), "--out", str(tmp_path / "g"), "--quiet"]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line]
    assert len(lines) == 6 and all(line.startswith("companiond replay: error:") for line in lines)
