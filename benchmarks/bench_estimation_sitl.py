"""Our EKF against ArduPilot's EKF3 on real ArduPlane firmware, with SITL's truth.

Flies (or reads) real-firmware SITL flights and replays each through the estimator:
attitude RMS against SIMSTATE (ours and EKF3's ATTITUDE, after the first 60 s of the log)
and the steady-wind error against the simulated wind (SIM_WIND_SPD / SIM_WIND_DIR), ours
and EKF3's WIND. Ours runs with the GPS delay and the IMU delay measured on the recording
(``estimation.review.gps_delay_from_samples``, ``imu_delay_from_samples``: SCALED_IMU is
ArduPilot's low-pass-filtered IMU, 10-12 ms behind the motion); "no IMU delay" is the same
filter with the IMU taken as true of its stamp, to show what the IMU delay is worth.

The flights (``--record``, ~30 s of wall time each at speedup 10) are those of the table in
benchmarks/RESULTS.md: TAKEOFF to 100 m, five GUIDED legs (DO_REPOSITION and
GUIDED_CHANGE_SPEED 18-26 m/s) with bursts of SET_ATTITUDE_TARGET roll doublets, pitch
3-2-1-1 and throttle steps, in calm air, in 7 m/s from 240 deg, and in 5 m/s from 120 deg
with SIM_WIND_TURB 2; the shared flight ../shared/data/sitl/arduplane-guided-wind4 (4 m/s
from 30 deg) is replayed too.

Run: ``python benchmarks/bench_estimation_sitl.py [--record] [DIR]`` (DIR default
/tmp/companiond-sitl-flights; --record flies the flights into it with tests/sitl.py's
fixture and the SITL binary of $COMPANIOND_SITL or ../shared/sitl/arduplane).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the SITL fixture (tests/sitl.py), the shared/ lookup

from conftest import _find_shared  # noqa: E402

from companiond.core.frames import euler_from_quaternion, wrap_pi  # noqa: E402
from companiond.core.samples import RawMessage  # noqa: E402
from companiond.estimation import EkfParams  # noqa: E402
from companiond.estimation.review import (  # noqa: E402
    gps_delay_from_samples,
    imu_delay_from_samples,
    replay_samples,
)
from hal.recording import iter_samples  # noqa: E402

FLIGHTS = {
    "calm": {"SIM_WIND_SPD": 0.0, "SIM_SERVO_SPEED": 0.0},
    "wind7": {"SIM_WIND_SPD": 7.0, "SIM_WIND_DIR": 240.0, "SIM_SERVO_SPEED": 0.0},
    "turbulence": {"SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 120.0, "SIM_WIND_TURB": 2.0,
                   "SIM_SERVO_SPEED": 0.0},
}
#: flights of ../shared/data/sitl replayed beside the recorded ones, with their SIM_WIND_*
SHARED_FLIGHTS = {"arduplane-guided-wind4": {"SIM_WIND_SPD": 4.0, "SIM_WIND_DIR": 30.0}}
SETTLE_S = 60.0  # after the takeoff and the first turns [s of log]
STREAMS = (("ATTITUDE", 50), ("SCALED_IMU", 50), ("SERVO_OUTPUT_RAW", 50),
           ("GLOBAL_POSITION_INT", 25), ("SIMSTATE", 25), ("VFR_HUD", 10),
           ("SCALED_PRESSURE", 10), ("WIND", 10), ("NAV_CONTROLLER_OUTPUT", 10), ("AHRS2", 10),
           ("GPS_RAW_INT", 5), ("RAW_IMU", 1), ("SYS_STATUS", 1))


def record(path: Path, params: dict, onset: dict | None = None, onset_leg: int = 2) -> None:
    """Fly one flight with the fixture and write it as a tlog (+ its SIM_* as JSON).

    ``onset``: parameters set in flight at the start of GUIDED leg ``onset_leg`` (an effect
    with an onset, e.g. SIM_ENGINE_MUL); their vehicle time is written into the JSON."""
    import sitl  # the test fixture, only to record (it starts the SITL binary)

    from hal.commands import AttitudeTarget, change_speed, encode_attitude_target, reposition

    binary = sitl.find_sitl()
    if binary is None:
        raise SystemExit(sitl.missing_reason())
    lat0, lon0 = sitl.HOME[0], sitl.HOME[1]

    def latlon(n: float, e: float) -> tuple[float, float]:
        return lat0 + n / 111319.49, lon0 + e / (111319.49 * math.cos(math.radians(lat0)))

    with tempfile.TemporaryDirectory() as work, \
            sitl.Sitl(binary, Path(work), speedup=10, params=params) as proc:
        gcs = proc.vehicle()
        gcs.conn.setup_logfile(str(path), mode="wb")
        for kind, hz in STREAMS:
            gcs.set_rate(kind, hz)
        gcs.mav.param_request_list_send(1, 1)
        gcs.run_for(8.0)
        gcs.takeoff(100.0, timeout_s=80.0)
        gcs.guided()
        legs = [(0, 700, 22), (600, 700, 18), (600, -100, 26), (-100, -200, 20), (0, 400, 24)]
        onset_s = None
        for i, (n, e, speed) in enumerate(legs):
            if onset and i == onset_leg:
                onset_s = gcs.boot_s
                for name, value in onset.items():
                    gcs.set_param(name, value)
            gcs.command(reposition(*latlon(n, e), 100.0, switch_to_guided=False, relative=True))
            gcs.command(change_speed(speed))
            gcs.run_for(18.0)
            if i % 2:
                gcs.run_for(10.0)
                continue
            t0 = gcs.boot_s

            def burst(m, t0=t0) -> None:  # roll doublet, pitch 3-2-1-1, throttle steps
                if m.get_type() != "ATTITUDE":
                    return
                t = gcs.boot_s - t0
                roll = 0.35 if t < 2 else (-0.35 if t < 4 else 0.0)
                pitch = next((v for a, b, v in ((4, 7, 0.1), (7, 9, -0.1), (9, 10, 0.1),
                                                (10, 11, -0.1)) if a <= t < b), 0.0)
                thrust = 0.5 if t < 6 else (0.8 if t < 9 else 0.35)
                gcs.send(encode_attitude_target(AttitudeTarget(roll, pitch, thrust), 1, 1,
                                                int(gcs.boot_s * 1000)))

            gcs.observers.append(burst)
            gcs.run_for(12.0)
            gcs.observers.remove(burst)
            gcs.run_for(8.0)
        gcs.close()
    meta = {"params": params}
    if onset:
        meta.update(onset=onset, onset_boot_s=onset_s)
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")


def simulated_wind_ne(params: dict) -> np.ndarray:
    """SITL's wind [m/s, NE] from SIM_WIND_SPD and SIM_WIND_DIR (where it blows from)."""
    speed, frm = params.get("SIM_WIND_SPD", 0.0), math.radians(params.get("SIM_WIND_DIR", 0.0))
    return -speed * np.array([math.cos(frm), math.sin(frm)])


def _euler_at(t: np.ndarray, series_t: np.ndarray, euler: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw interpolated at times ``t`` (yaw unwrapped first)."""
    unwrapped = np.column_stack([euler[:, 0], euler[:, 1], np.unwrap(euler[:, 2])])
    return np.column_stack([np.interp(t, series_t, unwrapped[:, k]) for k in range(3)])


def score(samples, params: EkfParams, wind_ne: np.ndarray) -> dict:
    """Attitude and wind errors of ours and EKF3's against SITL's truth.

    Both estimates are interpolated to the truth's instants (SIMSTATE, read at its place in
    the log: its true rates agree with EKF3's attitude at 0 ms and with SCALED_IMU's gyro 10-12
    ms later, the IMU's low-pass filter). Taken at the neighbouring samples instead (ours at
    the IMU sample before each SIMSTATE, EKF3's at the ATTITUDE after it), ours would be
    scored up to 20 ms behind EKF3: roll rate x 20 ms, tenths of a degree in doublets."""
    r = replay_samples(samples, params)
    raw = [s for s in samples if isinstance(s, RawMessage)]
    truth = np.array([(s.time_s, s.fields["roll"], s.fields["pitch"], s.fields["yaw"])
                      for s in raw if s.type == "SIMSTATE"])
    ekf3 = np.array([(s.time_s, s.fields["roll"], s.fields["pitch"], s.fields["yaw"])
                     for s in raw if s.type == "ATTITUDE"])
    wind = np.array([(s.time_s, s.fields["direction"], s.fields["speed"])
                     for s in raw if s.type == "WIND"])
    t0 = r.time_s[0] + SETTLE_S
    tr = truth[(truth[:, 0] > t0) & (truth[:, 0] <= min(r.time_s[-1], ekf3[-1, 0]))]
    euler = np.column_stack(euler_from_quaternion(r.x[:, 6:10]))
    ours = np.degrees(wrap_pi(_euler_at(tr[:, 0], r.time_s, euler) - tr[:, 1:4]))
    theirs = np.degrees(wrap_pi(_euler_at(tr[:, 0], ekf3[:, 0], ekf3[:, 1:4]) - tr[:, 1:4]))
    in_air = (r.time_s > t0) & (np.hypot(r.x[:, 3], r.x[:, 4]) > 8.0)
    w = wind[wind[:, 0] > t0]
    w3 = -w[:, 2:3] * np.column_stack([np.cos(np.radians(w[:, 1])), np.sin(np.radians(w[:, 1]))])

    def rms(a):
        return float(np.sqrt(np.mean(np.square(a))))

    return {"ours_axes": np.sqrt(np.mean(ours**2, axis=0)), "ours": rms(ours),
            "ours_pitch_mean": float(ours[:, 1].mean()),
            "ekf3_axes": np.sqrt(np.mean(theirs**2, axis=0)), "ekf3": rms(theirs),
            "ekf3_pitch_mean": float(theirs[:, 1].mean()),
            "wind": rms(np.linalg.norm(r.x[in_air, 16:18] - wind_ne, axis=1)),
            "ekf3_wind": rms(np.linalg.norm(w3 - wind_ne, axis=1))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", nargs="?", default="/tmp/companiond-sitl-flights")
    ap.add_argument("--record", action="store_true", help="fly the flights into DIR first")
    args = ap.parse_args()
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    flights = []
    for name, params in FLIGHTS.items():
        path = folder / f"{name}.tlog"
        if args.record or not path.exists():
            record(path, params)
        flights.append((name, path, params))
    try:
        shared = _find_shared()
    except FileNotFoundError:
        shared = None  # no shared/ folder: the recorded flights only
    for name, params in SHARED_FLIGHTS.items():
        path = None if shared is None else shared / "data" / "sitl" / name / "flight.tlog"
        if path is not None and path.exists():
            flights.append((name, path, params))
    print("| flight | GPS / IMU delay measured | attitude RMS deg: no IMU delay / ours / EKF3 | "
          "(roll, pitch, yaw) ours; EKF3 | pitch mean deg: no IMU delay / ours / EKF3 | "
          "steady-wind RMS error m/s: no IMU delay / ours / EKF3 |")
    print("|---|---|---|---|---|---|")
    worse = []
    for name, path, params in flights:
        samples = list(iter_samples(path, raw=("SIMSTATE", "ATTITUDE", "WIND")))
        delay = gps_delay_from_samples(samples)
        delay = 0.2 if delay is None else delay
        imu_delay = imu_delay_from_samples(samples) or 0.0
        wind = simulated_wind_ne(params)
        fixed = score(samples, EkfParams(gps_delay_s=delay), wind)
        ours = score(samples, EkfParams(gps_delay_s=delay, imu_delay_s=imu_delay), wind)
        print(f"| {name} | {delay:.2f} / {imu_delay:.3f} s | {fixed['ours']:.2f} / "
              f"{ours['ours']:.2f} / {ours['ekf3']:.2f} | "
              f"{np.round(ours['ours_axes'], 2).tolist()}; "
              f"{np.round(ours['ekf3_axes'], 2).tolist()} | {fixed['ours_pitch_mean']:+.2f} / "
              f"{ours['ours_pitch_mean']:+.2f} / {ours['ekf3_pitch_mean']:+.2f} | "
              f"{fixed['wind']:.2f} / {ours['wind']:.2f} / {ours['ekf3_wind']:.2f} |", flush=True)
        if ours["ours"] > ours["ekf3"] or ours["wind"] > ours["ekf3_wind"]:
            worse.append(name)
    print(f"\nours worse than EKF3 on: {worse or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
