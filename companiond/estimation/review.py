"""Run the estimator over a whole recording's samples and compare it with the autopilot.

The autopilot's own estimates in a log (ATTITUDE, WIND, GLOBAL_POSITION_INT: ArduPilot
EKF3's) are evidence, never truth (contracts/recording.md): the comparison reports the
differences, it does not score them. Pure: samples in, arrays and numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companiond.core.frames import (
    R_ned_b_from_euler,
    euler_from_quaternion,
    ned_from_geodetic,
    wrap_pi,
)
from companiond.core.samples import Attitude, GlobalPosition, GpsFix, Imu, Magnetometer, Wind
from companiond.estimation import ekf
from companiond.estimation.estimator import (
    EstimatorState,
    Health,
    estimate,
    initial_state,
    mag_heading,
    step,
)
from companiond.estimation.params import EkfParams

__all__ = [
    "CSV_COLUMNS", "ReplayResult", "compare_with_autopilot", "declination_from_log",
    "gps_delay_from_samples", "imu_delay_from_samples", "replay_samples", "wind_from_direction",
]

#: Delays :func:`gps_delay_from_samples` tries [s], and the horizontal acceleration the
#: flight must show for the answer to mean anything (RMS over the GPS fixes) [m/s^2].
GPS_DELAY_GRID_S = np.round(np.arange(0.0, 0.41, 0.01), 2)
GPS_DELAY_MIN_EXCITATION_M_S2 = 0.3
#: IMU delays tried by :func:`imu_delay_from_samples` [s], and the body-rate RMS below which
#: a flight cannot tell them apart [rad/s].
IMU_DELAY_GRID_S = np.round(np.arange(0.0, 0.0405, 0.001), 3)
IMU_DELAY_MIN_EXCITATION_RAD_S = 0.02
#: Fixes spanned by one mean acceleration: over ~1 s (5 Hz GPS) the manoeuvres' slow
#: accelerations dominate, not turbulence's fast ones, whose phase a receiver's own
#: velocity filter shifts (ArduPlane SITL in SIM_WIND_TURB 2: two or three fixes apart
#: measured 0.16 s, four to eight 0.06 s; the filter's attitude is best at 0.06-0.09 s)
GPS_DELAY_WINDOW_FIXES = 5

#: Columns of the estimates CSV (``companiond replay``), SI units and radians.
CSV_COLUMNS = (
    ("time_s", "s"), ("lat", "deg"), ("lon", "deg"), ("alt", "m"), ("vn", "m/s"),
    ("ve", "m/s"), ("vd", "m/s"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad"),
    ("bgx", "rad/s"), ("bgy", "rad/s"), ("bgz", "rad/s"), ("wind_n", "m/s"),
    ("wind_e", "m/s"), ("airspeed", "m/s"), ("health", "-"),
)


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """Estimates at every IMU step after initialisation, and the autopilot's own."""

    time_s: np.ndarray  # (K,)
    x: np.ndarray  # (K, 22) nominal states
    P_diag: np.ndarray  # (K, 21)
    health: tuple  # (K,) Health
    final: EstimatorState
    autopilot_attitude: np.ndarray  # (A, 4) time, phi, theta, psi
    autopilot_wind: np.ndarray  # (W, 3) time, wind_n, wind_e
    autopilot_position: np.ndarray  # (G, 7) time, lat, lon, alt, vn, ve, vd
    raw: tuple  # samples the estimator does not use but were asked for (SIMSTATE ...)
    origins: tuple = ()  # (K,) NED origin (lat_deg, lon_deg, alt_m) of each estimate
    nis_mean: dict = field(default_factory=dict)  # sensor -> mean NIS of its tested samples

    def rows(self):
        """CSV rows (``CSV_COLUMNS``): geodetic position from the final NED origin."""
        for k in range(len(self.time_s)):
            x = self.x[k]
            view = EstimatorState(
                x=x, P=np.diag(self.P_diag[k]), time_s=float(self.time_s[k]),
                health=self.health[k], reason="", counts={}, ref_lat_deg=self.origins[k][0],
                ref_lon_deg=self.origins[k][1], ref_alt_m=self.origins[k][2])
            e = estimate(view)
            yield (float(self.time_s[k]), e.lat_deg, e.lon_deg, e.alt_m, x[3], x[4], x[5],
                   e.phi, e.theta, e.psi, x[10], x[11], x[12], x[16], x[17],
                   e.airspeed_m_s, self.health[k].value)


def imu_delay_from_samples(samples) -> float | None:
    """How old the IMU's readings are at their time stamp [s] (``EkfParams.imu_delay_s``),
    measured on the recording; None when it cannot be told (too few samples, no autopilot
    attitude, a flight without rotation).

    The body rates implied by the autopilot's attitude (ATTITUDE's Euler angles,
    differentiated: ``p = phi' - psi' sin theta``, ``q = theta' cos phi + psi' sin phi cos
    theta``, ``r = psi' cos phi cos theta - theta' sin phi``) are compared with the densest IMU
    stream's gyro shifted by each delay of :data:`IMU_DELAY_GRID_S`; the delay with the
    smallest RMS difference. ArduPilot's EKF3 integrates the unfiltered delta angles, so its
    attitude is true of its stamp, while SCALED_IMU reports the low-pass-filtered gyro
    (INS_GYRO_FILTER): on real ArduPlane SITL 10-12 ms, the SIMSTATE truth's rates agreeing.
    """
    imu_by_source: dict[str, list] = {}
    att = []
    for s in samples:
        if isinstance(s, Imu):
            imu_by_source.setdefault(s.source, []).append((s.time_s, *s.gyro_b))
        elif isinstance(s, Attitude):
            att.append((s.time_s, s.phi, s.theta, s.psi))
    imu = max(imu_by_source.values(), key=len, default=[])
    if len(imu) < 100 or len(att) < 100:
        return None
    gyro = np.array(imu)
    a = np.array(att)
    a = a[np.argsort(a[:, 0], kind="stable")]
    a = a[np.concatenate([[True], np.diff(a[:, 0]) > 0])]
    t, phi, theta, psi = a[:, 0], a[:, 1], a[:, 2], np.unwrap(a[:, 3])
    dphi, dtheta, dpsi = (np.gradient(v, t) for v in (phi, theta, psi))
    rates = np.column_stack([dphi - dpsi * np.sin(theta),
                             dtheta * np.cos(phi) + dpsi * np.sin(phi) * np.cos(theta),
                             dpsi * np.cos(phi) * np.cos(theta) - dtheta * np.sin(phi)])
    inside = (t > gyro[0, 0]) & (t + IMU_DELAY_GRID_S[-1] < gyro[-1, 0])
    if np.count_nonzero(inside) < 100:
        return None
    t, rates = t[inside], rates[inside]
    if float(np.sqrt(np.mean(rates**2))) < IMU_DELAY_MIN_EXCITATION_RAD_S:
        return None
    costs = [float(np.mean([(np.interp(t + d, gyro[:, 0], gyro[:, 1 + k]) - rates[:, k]) ** 2
                            for k in range(3)]))
             for d in IMU_DELAY_GRID_S]
    return float(IMU_DELAY_GRID_S[int(np.argmin(costs))])


def gps_delay_from_samples(samples) -> float | None:
    """How old the GPS velocity is at its time stamp [s] (``EkfParams.gps_delay_s``),
    measured on the recording itself; None when it cannot be told (too few fixes, no
    IMU or attitude, a flight without horizontal accelerations).

    The GPS velocity's change between the fixes either side of fix ``k`` is the mean
    acceleration over that interval, ``(v_k+1 - v_k-1) / (t_k+1 - t_k-1)``; the IMU's
    specific force rotated into NED by the autopilot's attitude, plus gravity, gives the
    same mean acceleration over the same interval shifted back by the delay. The delay
    is the shift (on :data:`GPS_DELAY_GRID_S`) that makes the two agree best (least
    squares, horizontal axes). A wrong delay is not noise to the filter: in the
    accelerations of a flight it is a steady misfit that the filter explains with a tilt
    (0.1 s too long: about -0.5 deg of pitch on ArduPlane SITL, whose GPS is 0.1 s old,
    SIM_GPS1_LAG_MS).
    """
    imu_by_source: dict[str, list] = {}
    att, fixes = [], []
    for s in samples:
        if isinstance(s, Imu):
            imu_by_source.setdefault(s.source, []).append((s.time_s, *s.accel_b))
        elif isinstance(s, Attitude):
            att.append((s.time_s, s.phi, s.theta, s.psi))
        elif (isinstance(s, GpsFix) and s.fix_type >= 3 and s.ground_speed_m_s is not None
              and s.course_rad is not None):
            fixes.append((s.time_s, s.ground_speed_m_s * math.cos(s.course_rad),
                          s.ground_speed_m_s * math.sin(s.course_rad)))
    # the densest IMU stream (a log may carry RAW_IMU at 1 Hz beside SCALED_IMU at 50)
    imu = max(imu_by_source.values(), key=len, default=[])
    if len(imu) < 100 or len(att) < 100 or len(fixes) < 20:
        return None
    imu_a, att_a, gps = np.array(imu), np.array(att), np.array(fixes)
    order = np.argsort(att_a[:, 0], kind="stable")
    att_a = att_a[order]
    t_imu = imu_a[:, 0]
    angles = [np.interp(t_imu, att_a[:, 0], np.unwrap(att_a[:, k])) for k in (1, 2, 3)]
    R = R_ned_b_from_euler(*angles)
    a_ne = np.einsum("nij,nj->ni", R, imu_a[:, 1:4])[:, :2]  # gravity has no NE part
    # running integral of the IMU's NE acceleration: means over any interval by difference
    dt = np.diff(t_imu, prepend=t_imu[0])
    cum = np.cumsum(a_ne * dt[:, None], axis=0)
    n = GPS_DELAY_WINDOW_FIXES
    t_prev, t_next = gps[:-n, 0], gps[n:, 0]
    span = t_next - t_prev
    ok = (span > 1e-3) & (span < 2.0 * n * float(np.median(np.diff(gps[:, 0]))))  # no gaps
    a_gps = ((gps[n:, 1:3] - gps[:-n, 1:3]) / np.where(ok, span, 1.0)[:, None])[ok]
    t_prev, t_next, span = t_prev[ok], t_next[ok], span[ok]
    inside = (t_prev - GPS_DELAY_GRID_S[-1] > t_imu[0]) & (t_next < t_imu[-1])
    if np.count_nonzero(inside) < 20:
        return None
    a_gps, t_prev, t_next, span = a_gps[inside], t_prev[inside], t_next[inside], span[inside]
    if float(np.sqrt(np.mean(a_gps**2))) < GPS_DELAY_MIN_EXCITATION_M_S2:
        return None
    best, best_cost = None, math.inf
    for delay in GPS_DELAY_GRID_S:
        c0 = np.column_stack([np.interp(t_prev - delay, t_imu, cum[:, k]) for k in (0, 1)])
        c1 = np.column_stack([np.interp(t_next - delay, t_imu, cum[:, k]) for k in (0, 1)])
        cost = float(np.mean(((c1 - c0) / span[:, None] - a_gps) ** 2))
        if cost < best_cost:
            best, best_cost = float(delay), cost
    return best


def replay_samples(samples, params: EkfParams | None = None,
                   raw_types: tuple[type, ...] = ()) -> ReplayResult:
    """Step the estimator over ``samples`` (any iterable, in recording order)."""
    params = params or EkfParams()
    state = initial_state()
    t_list, x_list, p_list, h_list, refs = [], [], [], [], []
    att, wind, pos, raw = [], [], [], []
    nis_sum: dict[str, float] = {}
    nis_n: dict[str, int] = {}
    for s in samples:
        state = step(state, s, params)
        inn = state.innovation
        if inn is not None and math.isfinite(inn.nis):
            nis_sum[inn.sensor] = nis_sum.get(inn.sensor, 0.0) + inn.nis
            nis_n[inn.sensor] = nis_n.get(inn.sensor, 0) + 1
        if isinstance(s, Imu):
            if state.x is not None and s.source == state.imu_source and (
                    not t_list or state.time_s > t_list[-1]):
                t_list.append(state.time_s)
                x_list.append(state.x)
                p_list.append(np.diagonal(state.P))
                h_list.append(state.health)
                refs.append((state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m))
        elif isinstance(s, Attitude):
            att.append((s.time_s, s.phi, s.theta, s.psi))
        elif isinstance(s, Wind):
            wind.append((s.time_s, s.wind_ned[0], s.wind_ned[1]))
        elif isinstance(s, GlobalPosition):
            pos.append((s.time_s, s.lat_deg, s.lon_deg, s.alt_m, *s.v_ned))
        elif raw_types and isinstance(s, raw_types):
            raw.append(s)
    result = ReplayResult(
        time_s=np.array(t_list), x=np.array(x_list).reshape(-1, ekf.DIM_STATE),
        P_diag=np.array(p_list).reshape(-1, ekf.DIM_ERROR), health=tuple(h_list), final=state,
        autopilot_attitude=np.array(att).reshape(-1, 4),
        autopilot_wind=np.array(wind).reshape(-1, 3),
        autopilot_position=np.array(pos).reshape(-1, 7), raw=tuple(raw), origins=tuple(refs),
        nis_mean={k: nis_sum[k] / nis_n[k] for k in sorted(nis_sum)},
    )
    return result


def _at(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the estimate at or just before each ``t``, and which ``t`` are covered."""
    i = np.searchsorted(times, t, side="right") - 1
    ok = (i >= 0) & (t <= times[-1] + 0.1) if len(times) else np.zeros(len(t), bool)
    return np.clip(i, 0, max(len(times) - 1, 0)), ok


def compare_with_autopilot(result: ReplayResult, settle_s: float = 10.0) -> dict:
    """Differences between our estimates and the autopilot's, after ``settle_s`` [s].

    Returns a dict of plain numbers (degrees and m/s for reading): RMS and mean attitude
    differences, mean winds side by side, velocity and horizontal position differences,
    the time share of each health, and the rejection counters.
    """
    out: dict = {"estimates": len(result.time_s)}
    counts = dict(result.final.counts)
    out["counts"] = counts
    if len(result.time_s) == 0:
        out["health"] = {result.final.health.value: 1.0}
        out["reason"] = result.final.reason
        return out
    t0 = result.time_s[0] + settle_s
    dt = np.diff(result.time_s, append=result.time_s[-1])
    out["duration_s"] = float(result.time_s[-1] - result.time_s[0])
    out["health"] = {h.value: float(np.sum(dt[[x is h for x in result.health]]))
                     / max(out["duration_s"], 1e-9) for h in Health}
    out["reason"] = result.final.reason
    phi, theta, psi = euler_from_quaternion(result.x[:, 6:10])
    ours = np.column_stack([phi, theta, psi])
    A = result.autopilot_attitude
    if len(A):
        sel = A[:, 0] >= t0
        i, ok = _at(result.time_s, A[sel, 0])
        if ok.any():
            d = wrap_pi(ours[i[ok]] - A[sel][ok, 1:4])
            out["attitude_rms_deg"] = np.degrees(np.sqrt(np.mean(d**2, axis=0))).round(3).tolist()
            out["attitude_mean_deg"] = np.degrees(np.mean(d, axis=0)).round(3).tolist()
    W = result.autopilot_wind
    in_air = (result.time_s >= t0) & (np.hypot(result.x[:, 3], result.x[:, 4]) > 8.0)
    if in_air.any():
        out["wind_ne_mean"] = result.x[in_air, 16:18].mean(axis=0).round(3).tolist()
        out["airspeed_scale"] = round(float(result.x[in_air, 18].mean()), 4)
    if len(W) and in_air.any():
        t_air = result.time_s[in_air]
        sel = (W[:, 0] >= t_air[0]) & (W[:, 0] <= t_air[-1])
        if sel.any():
            out["autopilot_wind_ne_mean"] = W[sel, 1:3].mean(axis=0).round(3).tolist()
            i, ok = _at(result.time_s, W[sel, 0])
            d = result.x[i[ok], 16:18] - W[sel][ok, 1:3]
            out["wind_rms_diff_m_s"] = round(float(np.sqrt(np.mean(np.sum(d**2, axis=1)))), 3)
    G = result.autopilot_position
    G = G[np.isfinite(G[:, 1]) & (G[:, 1] != 0.0)] if len(G) else G
    if len(G):
        sel = G[:, 0] >= t0
        i, ok = _at(result.time_s, G[sel, 0])
        if ok.any():
            Gs = G[sel][ok]
            ref = result.origins[-1]
            p_ap = ned_from_geodetic(Gs[:, 1], Gs[:, 2], Gs[:, 3], *ref)
            dp = result.x[i[ok], 0:3] - p_ap
            dv = result.x[i[ok], 3:6] - Gs[:, 4:7]
            dv = dv[np.isfinite(dv).all(axis=1)]  # a log's velocity may start later
            if len(dv):
                out["velocity_rms_diff_m_s"] = np.sqrt(np.mean(dv**2, axis=0)).round(3).tolist()
            out["horizontal_position_rms_diff_m"] = round(
                float(np.sqrt(np.mean(np.sum(dp[:, :2] ** 2, axis=1)))), 3)
            out["altitude_rms_diff_m"] = round(float(np.sqrt(np.mean(dp[:, 2] ** 2))), 3)
    return out


def wind_from_direction(wind_ne) -> tuple[float, float]:
    """Speed [m/s] and the direction it blows *from* [deg, 0..360) of a wind vector."""
    n, e = float(wind_ne[0]), float(wind_ne[1])
    return math.hypot(n, e), math.degrees(math.atan2(-e, -n)) % 360.0


def declination_from_log(samples, min_pairs: int = 50) -> tuple[float, float, str] | None:
    """Magnetic declination [rad] the autopilot flew with, read from its own estimates.

    The autopilot's yaw (ATTITUDE) against the compass heading tilt-compensated with the
    autopilot's roll and pitch (:func:`~companiond.estimation.estimator.mag_heading`,
    declination 0): their circular mean difference is the declination the autopilot
    applies (ArduPilot: COMPASS_DEC, or the one COMPASS_AUTODEC looked up). Evidence, not
    truth: a compass error the autopilot has learnt is in it too.

    Returns
    -------
    (declination_rad, spread_rad, compass_source), or None with too few pairs.
    """

    att: list[tuple[float, float, float, float]] = []
    mags: dict[str, list] = {}
    for s in samples:
        if isinstance(s, Attitude):
            att.append((s.time_s, s.phi, s.theta, s.psi))
        elif isinstance(s, Magnetometer):
            mags.setdefault(s.source, []).append(s)
    if not att or not mags:
        return None
    source = max(mags, key=lambda k: len(mags[k]))
    A = np.array(att)
    order = np.argsort(A[:, 0], kind="stable")
    A = A[order]
    d = []
    for m in mags[source]:
        k = int(np.searchsorted(A[:, 0], m.time_s))
        k = min(max(k, 0), len(A) - 1)
        if k > 0 and abs(A[k - 1, 0] - m.time_s) < abs(A[k, 0] - m.time_s):
            k -= 1
        if abs(A[k, 0] - m.time_s) > 0.05:
            continue
        d.append(A[k, 3] - mag_heading(m.mag_b, A[k, 1], A[k, 2], 0.0))
    if len(d) < min_pairs:
        return None
    z = np.exp(1j * np.asarray(d))
    mean = float(np.angle(z.mean()))
    spread = float(np.sqrt(-2.0 * np.log(max(abs(z.mean()), 1e-12))))  # circular std
    return mean, spread, source
