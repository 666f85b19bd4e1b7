"""The EKF on synthetic flights with known truth (companiond.estimation.synthetic).

The aerosonde flies companiond.model.dynamics under a small pilot through turns and
S-turns, in winds of 0-10 m/s, with and without turbulence (first-order Gauss-Markov gusts
in body axes with the Dryden model's sigmas, B&M sec. 4.4: "light" 1.06/0.7 m/s,
"moderate" 2.12/1.4 m/s). Sensors carry seeded noise, constant biases and 0.2 s of GPS
latency. The errors are printed (``pytest -n 0 -s``) and bounded here.

CI tests the steady winds of 8 m/s (the target case) and 10 m/s (with a 0.95
pitot scale); calm and 5 m/s are flown in the same batch (so every case keeps the seeds
its bounds were set on) and checked by benchmarks/bench_estimation_sweep.py, with the
same bounds, printed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from companiond.core.frames import (
    R_ned_b_from_euler,
    R_ned_b_from_quaternion,
    euler_from_quaternion,
    geodetic_from_ned,
    ned_from_geodetic,
    wrap_pi,
)
from companiond.core.samples import Imu
from companiond.estimation import EkfParams, Health, initial_state, step
from companiond.estimation.synthetic import FlightCase, fly, matched_params

DURATION_S = 120.0
SETTLE_S = 30.0  # the wind and the biases converge in the first turns
LIGHT = (1.06, 1.06, 0.7)
MODERATE = (2.12, 2.12, 1.4)


def _wind_from(speed, from_deg):
    d = math.radians(from_deg)
    return (-speed * math.cos(d), -speed * math.sin(d), 0.0)


CASES = {
    "calm": FlightCase(),
    "wind5": FlightCase(wind_ned=_wind_from(5.0, 270.0)),  # flown (same seeds), not tested
    "wind8": FlightCase(wind_ned=_wind_from(8.0, 30.0)),
    "wind10": FlightCase(wind_ned=_wind_from(10.0, 135.0), airspeed_scale=0.95),
    "wind8_light": FlightCase(wind_ned=_wind_from(8.0, 30.0), gust_sigma_b=LIGHT),
    "wind8_moderate": FlightCase(wind_ned=_wind_from(8.0, 30.0), gust_sigma_b=MODERATE),
    "outage": FlightCase(wind_ned=_wind_from(8.0, 30.0), gps_outage_s=(60.0, 90.0)),
    "dead_pitot": FlightCase(wind_ned=_wind_from(6.0, 200.0), pitot_dead=True),
}


@pytest.fixture(scope="module")
def flights():
    rng = np.random.default_rng(20260512)
    flown = fly(list(CASES.values()), DURATION_S, rng)
    return dict(zip(CASES, flown, strict=True))


def _run(flight, params):
    """Estimator over a flight; per IMU step: time, x, P."""
    state = initial_state()
    T, X, P, H = [], [], [], []
    for s in flight.samples:
        state = step(state, s, params)
        if isinstance(s, Imu) and state.x is not None:
            T.append(s.time_s)
            X.append(state.x)
            P.append(state.P)
            H.append(state.health)
    origin = (state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m)
    return np.array(T), np.array(X), np.array(P), H, state, origin


def _errors(flight, T, X, origin):
    k = np.searchsorted(flight.t, T)
    p_true = ned_from_geodetic(*geodetic_from_ned(flight.p_ned[k], *flight.ref), *origin)
    R_true = R_ned_b_from_euler(*flight.euler[k].T)
    R_est = R_ned_b_from_quaternion(X[:, 6:10])
    dth = Rotation.from_matrix(np.einsum("kij,klj->kil", R_true, R_est)).as_rotvec()
    phi, theta, psi = euler_from_quaternion(X[:, 6:10])
    d_euler = wrap_pi(np.column_stack([phi, theta, psi]) - flight.euler[k])
    return {
        "p": p_true - X[:, 0:3], "v": flight.v_ned[k] - X[:, 3:6], "th": dth,
        "euler": d_euler, "wind_steady": X[:, 16:18] - np.asarray(flight.case.wind_ned[:2]),
        # the air mass the aircraft is in: steady wind + gust, against steady + gust
        "wind_total": X[:, 16:18] + _gust_ne(R_est, X) - flight.wind_ned[k, :2],
    }


def _gust_ne(R_est, X):
    """Horizontal NED image of the filter's body-axis gust state ``R [u_g, v_g, 0]``."""
    return (R_est[:, :2, 0] * X[:, 20:21] + R_est[:, :2, 1] * X[:, 21:22])


def _rms(a, axis=0):
    return np.sqrt(np.mean(np.asarray(a) ** 2, axis=axis))


def _report(name, T, e):
    sel = T[0] + SETTLE_S <= T
    att = np.degrees(_rms(e["euler"][sel]))
    vel = _rms(e["v"][sel])
    pos = _rms(e["p"][sel])
    ws = float(_rms(np.linalg.norm(e["wind_steady"][sel], axis=1)))
    wt = float(_rms(np.linalg.norm(e["wind_total"][sel], axis=1)))
    print(f"\n{name:15s} attitude RMS deg {np.round(att, 3)}  velocity RMS m/s {np.round(vel, 3)}"
          f"  position RMS m {np.round(pos, 2)}  wind RMS m/s vs steady {ws:.3f}, vs total {wt:.3f}")
    return att, vel, pos, ws, wt


@pytest.mark.parametrize("name", ["wind8", "wind10"])
def test_steady_winds_meet_the_targets(flights, name):
    f = flights[name]
    T, X, _, H, state, origin = _run(f, EkfParams())
    att, vel, pos, ws, _ = _report(name, T, _errors(f, T, X, origin))
    assert np.all(att < 0.5), att  # target: attitude RMS < 0.5 deg
    assert ws < 0.5  # target: wind error < 0.5 m/s
    assert np.all(vel < 0.3)
    assert np.all(pos[:2] < 1.5) and pos[2] < 3.0
    assert all(h is Health.OK for h in H[10:])
    if name == "wind10":  # the pitot reads 0.95 x true airspeed; the filter finds it
        assert abs(state.x[18] - 0.95) < 0.02
        # the slow mean airspeed the scale's Jacobian is taken at: the corrected reading's,
        # i.e. the true airspeed the pilot holds (25 m/s), not the pitot's 0.95 x 25
        assert abs(state.airspeed_ref_m_s - 25.0) < 1.0, state.airspeed_ref_m_s


def _air_mass_bound(flight):
    """Steady-wind error [m/s] of the causal running mean of the *true* air mass: what a
    filter that tracked the air mass perfectly and averaged all of it would give."""
    g = flight.wind_ned[:, :2] - np.asarray(flight.case.wind_ned[:2])
    running = np.cumsum(g, axis=0) / np.arange(1, len(g) + 1)[:, None]
    sel = flight.t >= flight.t[0] + SETTLE_S
    return float(_rms(np.linalg.norm(running[sel], axis=1)))


def test_light_turbulence_meets_the_targets(flights):
    """Dryden "light" (1.06 m/s), default tuning (body-axis gust, EKF3 noise densities):
    attitude 0.08/0.09/0.18 deg, wind 0.59 m/s against the steady wind, 0.70 against the air
    mass. For comparison, one wind state for the local air mass: 0.20/0.23/0.43, 1.46 and
    1.01; a NED gust state with the IMU noise read as densities: 0.13/0.16/0.33, 0.82 and
    0.97."""
    f = flights["wind8_light"]
    T, X, _, _, _, origin = _run(f, EkfParams())
    att, _, _, ws, wt = _report("wind8_light", T, _errors(f, T, X, origin))
    assert np.all(att < 0.5), att
    assert wt < 1.2  # against the air mass the aircraft is in (steady + gust)
    assert ws < 1.0  # against the steady wind (the gusts are 1.4 m/s RMS horizontally)


@pytest.mark.parametrize("preset", ["default", "moderate"])
def test_moderate_turbulence_is_bounded(flights, preset):
    """Dryden "moderate" (2.12 m/s): the target case. Attitude meets the target with
    the defaults and the Dryden-moderate preset (``gust_sigma=2.12``); the steady wind
    cannot in 120 s (docs/estimation.md, "Wind in turbulence").

    The gusts are 2.9 m/s RMS horizontally and correlated over L / Va = 8 s; what the
    sensors see is the air mass. Even its true value, averaged causally from takeoff,
    misses the steady wind by 1.2 m/s RMS on this flight (0.75 m/s for the whole-flight
    mean): < 0.5 m/s needs several minutes of flight (benchmarks/
    bench_estimation_turbulence.py: 0.41 m/s mean over the second half of 600 s flights).
    Default / preset (body-axis gust, EKF3's noise densities): attitude 0.08/0.10/0.31 and
    0.07/0.09/0.26 deg, wind 1.08 / 1.26 m/s against the steady wind and 1.11 / 1.13 against
    the air mass. For comparison, one wind state: 0.23/0.41/1.25 deg, 2.36 and 1.36 m/s; a
    NED gust state with the IMU noise read as densities: 0.16/0.27/0.91 and 0.12/0.19/0.66
    deg, 1.51 / 1.57 and 1.32 / 1.49 m/s.
    """
    f = flights["wind8_moderate"]
    params = EkfParams() if preset == "default" else EkfParams(gust_sigma=2.12)
    T, X, _, _, _, origin = _run(f, params)
    att, vel, _, ws, wt = _report(f"wind8_moderate {preset}", T, _errors(f, T, X, origin))
    bound = _air_mass_bound(f)
    print(f"steady-wind error of the running mean of the true air mass: {bound:.2f} m/s")
    assert bound > 1.0  # the target is out of reach on this flight (see above)
    assert np.all(att < 0.5), att  # the target (NED gust: yaw 0.91 / 0.66)
    assert np.all(vel < 0.2)
    assert ws < 1.6  # the single-wind-state filter: 2.36
    assert ws < 1.5 * bound
    assert wt < 1.4  # NED gust state: 1.32 / 1.49


TURBULENT_SEED = 20261213


@pytest.fixture(scope="module")
def turbulent_flights():
    """Three more Dryden-moderate flights in 8 m/s (other realisations, other wind
    directions), so the turbulence bounds do not rest on one lucky seed."""
    cases = [FlightCase(wind_ned=_wind_from(8.0, 75.0 + 120.0 * i), gust_sigma_b=MODERATE)
             for i in range(3)]
    return fly(cases, DURATION_S, np.random.default_rng(TURBULENT_SEED))


def test_moderate_turbulence_meets_the_attitude_target_on_several_flights(turbulent_flights):
    """The attitude target (< 0.5 deg per axis) in 8 m/s + Dryden moderate, default
    tuning, on every flight. Measured on 5 other flights (benchmarks/
    bench_estimation_turbulence.py): max 0.10 / 0.16 / 0.34 deg, air mass 0.98-1.20 m/s,
    pitot scale 0.97-1.01; here 0.09 / 0.15 / 0.26 deg, 0.92-1.35 m/s, 0.967-1.041. With a
    NED gust state and the IMU noise read as densities: max 0.25 / 0.52 / 0.89 deg, air mass
    1.14-1.87 m/s, scale 0.99-1.06."""
    att_all, air, steady, scale_err = [], [], [], []
    for i, f in enumerate(turbulent_flights):
        T, X, _, _, _, origin = _run(f, EkfParams())
        att, vel, _, ws, wt = _report(f"moderate #{i}", T, _errors(f, T, X, origin))
        att_all.append(att)
        air.append(wt)
        steady.append(ws)
        assert np.all(att < 0.5), (i, att)
        assert np.all(vel < 0.2), (i, vel)
        assert wt < 1.5, (i, wt)  # against the local air mass
        scale_err.append(abs(X[-1, 18] - 1.0))
        # a 120 s flight's mean longitudinal gust (+-0.8 m/s) looks like a pitot scale of
        # 1 +- 0.03; a filter that takes gusts for a scale drifts further (NED gust: 1.06)
        assert scale_err[-1] < 0.06, (i, X[-1, 18])
    att_all = np.array(att_all)
    assert att_all[:, 2].mean() < 0.4, att_all
    assert np.mean(air) < 1.3, air
    assert np.mean(steady) < 1.4, steady  # 120 s: bounded by the gusts' own mean
    assert np.mean(scale_err) < 0.04, scale_err


def _nees(flight, params):
    """9-dof NEES (position, velocity, attitude) after the settling time, the share of it
    inside the two-sided 95% chi-square interval, and each component's mean normalised
    squared error ``e_i^2 / P_ii`` (1 when consistent)."""
    T, X, P, _, _, origin = _run(flight, params)
    e = _errors(flight, T, X, origin)
    sel = T[0] + SETTLE_S <= T
    err = np.concatenate([e["p"], e["v"], e["th"]], axis=1)[sel]
    Pb = P[sel][:, :9, :9]
    nees = np.einsum("ki,ki->k", err, np.linalg.solve(Pb, err[..., None])[..., 0])
    lo, hi = chi2.ppf(0.025, 9), chi2.ppf(0.975, 9)
    inside = float(np.mean((nees >= lo) & (nees <= hi)))
    z2 = np.mean(err**2 / np.diagonal(Pb, axis1=1, axis2=2), axis=0)
    return nees, inside, z2


@pytest.mark.parametrize("name", ["wind8", "wind8_moderate"])
def test_nees_inside_its_95_percent_bounds(flights, name):
    """NEES of position, velocity and attitude (9 dof) with the noise the flight really has
    (``synthetic.matched_params``): inside the two-sided 95% chi-square interval at least
    90% of the time.

    Steady 8 m/s: 96.7% inside, mean 7.4. Moderate turbulence: 92.0%, mean 7.5. Without
    the process noise of the specific force between samples (``accel_step_noise_scale``,
    ekf docstring): 72.9%, mean 14.8, the down velocity's normalised squared error 5.8
    (every other component 0.5-1.5); a tuning with gyro and accelerometer noise 2x and GPS
    noise grown in turns hides part of it and makes the attitude conservative: 86.7%, mean
    10.1, down velocity 3.5. Without a gust state 41%, mean 50.
    """
    nees, inside, z2 = _nees(flights[name], matched_params(flights[name].case))
    print(f"\n{name} NEES (9 dof): mean {nees.mean():.2f} (expect 9), inside "
          f"{inside * 100:.1f}%; e^2/P per component {np.round(z2, 2)}")
    assert inside >= 0.90
    assert 0.5 * 9 < nees.mean() < 1.5 * 9
    assert np.all(z2 < 2.0), z2  # no component overconfident (down velocity 5.8 without the step noise)


def test_nees_in_moderate_turbulence_on_several_flights(turbulent_flights):
    """The consistency target on three more Dryden-moderate flights (other realisations and
    wind directions): 95.7 / 96.4 / 90.9% inside (without the specific-force term 66.9 /
    75.7 / 82.6%, down velocity e^2/P 5.6 / 4.3 / 3.1). The vertical gust is the
    turbulence's effect on the vertical channel: the down velocity stays consistent."""
    shares = []
    for i, f in enumerate(turbulent_flights):
        nees, inside, z2 = _nees(f, matched_params(f.case))
        print(f"\nmoderate #{i} NEES mean {nees.mean():.2f}, inside {inside * 100:.1f}%; "
              f"e^2/P {np.round(z2, 2)}")
        shares.append(inside)
        assert inside >= 0.85, (i, inside)
        assert 0.5 < z2[5] < 2.0, (i, z2)  # down velocity
        assert np.all(z2 < 2.0), (i, z2)
    assert np.mean(shares) >= 0.90, shares


def test_gps_outage_dead_reckons_and_recovers(flights):
    f = flights["outage"]
    T, X, P, H, _, origin = _run(f, EkfParams())
    e = _errors(f, T, X, origin)
    t_rel = T - f.t[0]
    before = (t_rel > 50) & (t_rel < 60)
    during = (t_rel >= 60) & (t_rel < 90)
    end = np.argmin(np.abs(t_rel - 89.9))
    after = t_rel > 100
    horiz = np.linalg.norm(e["p"][:, :2], axis=1)
    sigma = np.sqrt(P[:, 0, 0] + P[:, 1, 1])
    print(f"\nGPS outage 30 s: horizontal error {horiz[before].mean():.2f} m before, "
          f"{horiz[end]:.1f} m at the end (1-sigma {sigma[end]:.1f} m), "
          f"{horiz[after].mean():.2f} m 10 s after; velocity error at the end "
          f"{np.linalg.norm(e['v'][end]):.2f} m/s")
    assert sigma[end] > 3.0 * sigma[before].mean()  # covariance grows while dead-reckoning
    assert horiz[end] < 60.0  # airspeed + wind dead-reckoning, not free inertial drift
    assert horiz[end] < 3.0 * sigma[end]  # and the filter knows how wrong it is
    assert all(H[i] is Health.DEGRADED for i in np.flatnonzero(during & (t_rel > 63)))
    assert H[-1] is Health.OK
    assert horiz[after].mean() < 2.0
    assert np.all(np.degrees(_rms(e["euler"][during])) < 1.0)


def test_dead_pitot_is_detected_and_wind_comes_from_sideslip(flights):
    f = flights["dead_pitot"]
    T, X, _, H, state, origin = _run(f, EkfParams())
    att, _, _, ws, _ = _report("dead_pitot", T, _errors(f, T, X, origin))
    assert state.pitot_dead
    assert state.counts.get("airspeed:accepted", 0) == 0
    assert state.counts["airspeed:dead"] > 100
    assert H[-1] is Health.DEGRADED
    assert np.all(att < 1.0)
    assert ws < 1.0  # GPS velocity, attitude and zero sideslip alone
