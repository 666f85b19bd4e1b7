"""The onboard navigation estimator: ``step(state, sample, params) -> state``.

Theory of operation
-------------------
A pure state machine over typed telemetry (:mod:`companiond.core.samples`), usable by the daemon, by
replay and by tests without asyncio. Each sample goes through the same three stages:

1. **Admission**: non-finite fields, out-of-range IMU values, single-sample IMU spikes,
   duplicate time stamps and time stamps going backwards are rejected and counted under
   ``"<sensor>:<reason>"`` in :attr:`EstimatorState.counts`. An IMU time stamp going back by
   more than ``reboot_backwards_s`` is a vehicle reboot: the filter re-initialises.
2. **Fusion** (:mod:`companiond.estimation.ekf`): IMU samples predict (``dt`` from their
   time stamps, sub-stepped across gaps; the accelerometer's step from the last accepted
   sample is the specific force's uncertainty between the samples); GPS position and
   velocity update against the nominal state at the fix's time of validity
   (``time_s - gps_delay_s``), read from a short delayed-state history, with their noise
   grown by the horizontal acceleration (EKF3's manoeuvre scaling: a timing error is a
   velocity error in a turn); baro, airspeed (only in flight, never from a dead pitot),
   the compass (tilt-compensated heading, with ``mag_declination_rad``), the autopilot's
   heading (only while no compass heading was accepted in the last two compass periods: it is the
   autopilot's fusion of that same compass) and a zero-sideslip pseudo-measurement update
   at their time.
   Every update is NIS-gated; rejected updates are counted as ``"<sensor>:nis"``.
3. **Health**: FAILED on divergence (non-finite state, a velocity or tilt uncertainty
   beyond its limit, GPS rejected again right after a reset), then the filter
   re-initialises from the next valid samples; DEGRADED while GPS is lost
   (dead-reckoning on airspeed, wind and sideslip with growing covariance), while the IMU
   is silent, or while the pitot is dead; OK otherwise. GPS rejected continuously for
   ``gps_reset_after_s`` while fixes keep coming resets position and velocity to it
   (EKF3 does the same); the reset is counted.

Initialisation waits for an IMU source and a 3-D GPS fix. Attitude comes from the
autopilot's ATTITUDE when one is recent (the real flights start in the air), otherwise
from the accelerometer (roll, pitch) and the autopilot's heading, the compass (with a known
declination) or the GPS course (yaw).
The NED origin is the first fix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from types import MappingProxyType

import numpy as np

from companiond.core.frames import (
    euler_from_quaternion,
    geodetic_from_ned,
    ned_from_geodetic,
    quaternion_from_euler,
)
from companiond.core.samples import (
    Attitude,
    GlobalPosition,
    GpsFix,
    Imu,
    LinkEvent,
    Magnetometer,
    Pressure,
    VfrHud,
)
from companiond.estimation import ekf
from companiond.estimation.params import EkfParams, chi2_gate
from companiond.model.atmosphere import isa_altitude_m

__all__ = [
    "EstimatorState",
    "Health",
    "NavEstimate",
    "baro_altitude",
    "estimate",
    "initial_state",
    "mag_heading",
    "step",
]

_IMU_PREFERENCE = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
_MIN_IMU_FOR_INIT = 5
#: An IMU source slower than this cannot carry the attitude through a manoeuvre, and the
#: filter keeps the source it started on: ArduPlane sends SCALED_IMU2/3 at 1 Hz on every
#: link by default, and a companion's 25 Hz SCALED_IMU arrives only once its stream
#: request is acknowledged (ALFA's IMU is 10 Hz) [Hz].
_MIN_IMU_RATE_HZ = 5.0
_MAX_SUBSTEPS = 100
_HISTORY_COLUMNS = 7  # t, p_ned(3), v_ned(3)


class Health(StrEnum):
    """What the estimate may be used for."""

    INITIALISING = "INITIALISING"  # no estimate yet
    OK = "OK"
    DEGRADED = "DEGRADED"  # usable with care (GPS lost, pitot dead, IMU silent)
    FAILED = "FAILED"  # diverged; re-initialising


@dataclass(frozen=True, slots=True)
class _Pending:
    """What initialisation needs, gathered before the filter starts."""

    imu_counts: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    imu_last: Mapping[str, tuple] = field(default_factory=lambda: MappingProxyType({}))
    imu_first_s: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    attitude: tuple | None = None  # (time_s, phi, theta, psi)
    heading: tuple | None = None  # (time_s, psi)


@dataclass(frozen=True, slots=True)
class EstimatorState:
    """The whole estimator, frozen: every :func:`step` returns a new one.

    ``x`` (22,) and ``P`` (21, 21) are the EKF's nominal state and error covariance
    (:mod:`companiond.estimation.ekf`), None before initialisation.
    """

    x: np.ndarray | None
    P: np.ndarray | None
    time_s: float  # vehicle time of x (the last IMU sample) [s]; NaN before init
    health: Health
    reason: str
    counts: Mapping[str, int]  # "<sensor>:accepted" / "<sensor>:<rejection reason>"
    ref_lat_deg: float = math.nan  # NED origin
    ref_lon_deg: float = math.nan
    ref_alt_m: float = math.nan
    baro_ref_m: float = math.nan  # ISA pressure altitude of the NED origin [m]
    imu_source: str | None = None
    last_imu: tuple | None = None  # (time_s, accel_b, gyro_b) of the last accepted IMU
    spike_streak: int = 0
    last_time: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    history: np.ndarray | None = None  # (K, 7): t, p_ned, v_ned after each predict
    gps_ok_s: float = math.nan  # last accepted GPS position [s]
    gps_reject_since_s: float = math.nan
    gps_reset_s: float = -math.inf  # last reset to GPS [s]
    pitot_bad_since_s: float = math.nan
    pitot_dead: bool = False
    #: running mean of the corrected pitot reading ``z / k_as`` over
    #: ``params.airspeed_ref_time_s`` [m/s]: where the pitot scale's Jacobian is taken
    #: (ekf.update_airspeed); NaN until the first accepted reading
    airspeed_ref_m_s: float = math.nan
    airspeed_ref_s: float = math.nan  # time of the reading airspeed_ref_m_s last took in [s]
    heading_fused_s: float = -math.inf
    mag_fused_s: float = -math.inf  # last accepted compass heading [s]
    mag_tested_s: float = -math.inf  # last compass heading tested against the gate [s]
    sideslip_fused_s: float = -math.inf
    last_sample_s: float = math.nan  # newest vehicle time seen on any sensor [s]
    pending: _Pending = field(default_factory=_Pending)
    innovation: ekf.Innovation | None = None  # produced by the last step, if any

    @property
    def initialised(self) -> bool:
        return self.x is not None


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """The estimator's output, in SI units and NED (NaN fields before initialisation).

    The fields are what a control cycle reads, computed in scalar ``math`` from the EKF's
    state vector by :func:`estimate` (on 3-vectors one numpy call costs more than the
    arithmetic, and the daemon's cycle waits on this). The properties (latitude and
    longitude, biases, variances, gust) are computed from ``state`` when read: the bus and
    the logs want them ten times a second, the cycle never.
    """

    time_s: float
    health: Health
    reason: str
    p_ned: np.ndarray  # (3,) from the EKF's NED origin [m]
    v_ned: np.ndarray  # (3,) [m/s]
    alt_m: float  # height above the WGS-84 ellipsoid (as the GPS reports it) [m]
    phi: float  # roll [rad]
    theta: float  # pitch [rad]
    psi: float  # yaw [rad]
    wind_ne: np.ndarray  # (2,) steady wind: the slow part of the air mass's velocity [m/s]
    airspeed_m_s: float  # true airspeed |v_ned - wind - gust| [m/s]
    airspeed_scale: float  # pitot reading over true airspeed [-]
    state: EstimatorState = field(repr=False, compare=False)  # what the properties read

    @property
    def lat_deg(self) -> float:
        return self._geodetic()[0]

    @property
    def lon_deg(self) -> float:
        return self._geodetic()[1]

    def _geodetic(self) -> tuple[float, float]:
        s = self.state
        if s.x is None:
            return math.nan, math.nan
        lat, lon, _ = geodetic_from_ned(s.x[0:3], s.ref_lat_deg, s.ref_lon_deg, s.ref_alt_m)
        return lat, lon

    def _slice(self, index, size: int) -> np.ndarray:
        x = self.state.x
        return np.full(size, math.nan) if x is None else x[index].copy()

    @property
    def gyro_bias_b(self) -> np.ndarray:
        """(3,) gyro bias, body [rad/s]."""
        return self._slice(ekf.BG_, 3)

    @property
    def accel_bias_b(self) -> np.ndarray:
        """(3,) accelerometer bias, body [m/s^2]."""
        return self._slice(ekf.BA_, 3)

    @property
    def baro_bias_m(self) -> float:
        """Baro down-position offset [m]."""
        return math.nan if self.state.x is None else float(self.state.x[ekf.B_])

    @property
    def P_diag(self) -> np.ndarray:
        """(ekf.DIM_ERROR,) error-state variances (ekf.ERROR_NAMES)."""
        P = self.state.P
        return np.full(ekf.DIM_ERROR, math.nan) if P is None else np.diagonal(P).copy()

    @property
    def gust_b(self) -> np.ndarray:
        """(2,) the gust state: longitudinal and lateral gust along body x and y [m/s]."""
        return self._slice(ekf.G_, 2)

    @property
    def gust_ne(self) -> np.ndarray:
        """(2,) turbulence, horizontal NED: the local air mass moves at ``wind_ne +
        gust_ne`` over ground [m/s] (the NED image of :attr:`gust_b`)."""
        x = self.state.x
        return np.full(2, math.nan) if x is None else ekf.gust_ned(x)[:2].copy()


def initial_state() -> EstimatorState:
    """An estimator that has seen nothing yet."""
    return EstimatorState(
        x=None, P=None, time_s=math.nan, health=Health.INITIALISING,
        reason="waiting for IMU and a 3-D GPS fix", counts=MappingProxyType({}),
    )


def baro_altitude(pressure_pa: float) -> float:
    """ISA pressure altitude [m] of a static pressure [Pa] (ISO 2533, troposphere)."""
    return isa_altitude_m(float(pressure_pa))


# ----------------------------------------------------------------------------- helpers


def _count(state: EstimatorState, key: str, **changes) -> EstimatorState:
    counts = dict(state.counts)
    counts[key] = counts.get(key, 0) + 1
    return replace(state, counts=counts, **changes)


def _finite(*values) -> bool:
    for v in values:
        if v is None:
            continue
        if isinstance(v, float | int):
            if not math.isfinite(v):
                return False
        elif not np.isfinite(v).all():
            return False
    return True


def _time_check(state: EstimatorState, sensor: str, t: float) -> str | None:
    """Rejection reason for a time stamp (duplicate / backwards), or None."""
    if not math.isfinite(t):
        return "nonfinite"
    last = state.last_time.get(sensor)
    if last is not None:
        if t == last:
            return "duplicate"
        if t < last:
            return "time_backwards"
    return None


def _with_time(state: EstimatorState, sensor: str, t: float) -> Mapping[str, float]:
    last = dict(state.last_time)
    last[sensor] = t
    return last


def _history_lookup(history: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Nominal position and velocity at time ``t`` from the history (linear interpolation,
    clamped to the buffer's ends)."""
    times = history[:, 0]
    if t <= times[0]:
        row = history[0]
    elif t >= times[-1]:
        row = history[-1]
    else:
        i = int(np.searchsorted(times, t))
        t0, t1 = times[i - 1], times[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        row = history[i - 1] + w * (history[i] - history[i - 1])
    return row[1:4], row[4:7]


def _cap_variance(P: np.ndarray, index: int, max_var: float) -> np.ndarray:
    """Scale row and column ``index`` so ``P[index, index] <= max_var`` (D P D, stays PD)."""
    if P[index, index] <= max_var:
        return P
    s = math.sqrt(max_var / P[index, index])
    P = P.copy()
    P[index, :] *= s
    P[:, index] *= s
    return P


def _level(accel_b) -> tuple[float, float]:
    """Roll and pitch [rad] from a specific force [m/s^2] taken at rest (it is -g in body
    axes: levelling, Groves 2013 sec. 5.6)."""
    return (math.atan2(-accel_b[1], -accel_b[2]),
            math.atan2(accel_b[0], math.hypot(accel_b[1], accel_b[2])))


def _in_flight(state: EstimatorState, params: EkfParams) -> bool:
    v = state.x[3:5]
    return math.hypot(v[0], v[1]) >= params.min_flight_speed_m_s


# ------------------------------------------------------------------------ initialise


def _initialise(state: EstimatorState, fix: GpsFix, params: EkfParams) -> EstimatorState:
    pending = state.pending
    counts = pending.imu_counts

    def fast_enough(source: str) -> bool:
        span_s = pending.imu_last[source][0] - pending.imu_first_s[source]
        return counts[source] - 1 >= _MIN_IMU_RATE_HZ * span_s

    if params.imu_source is not None:
        source = params.imu_source if params.imu_source in counts else None
    else:
        ranked = sorted(
            (s for s in counts if fast_enough(s)),
            key=lambda s: (-counts[s], _IMU_PREFERENCE.index(s) if s in _IMU_PREFERENCE else 99),
        )
        source = ranked[0] if ranked else None
        if source is None and counts:
            return replace(state, reason=f"waiting for an IMU stream of {_MIN_IMU_RATE_HZ:g} Hz "
                                         f"or more (have {', '.join(sorted(counts))})")
    if source is None or counts[source] < _MIN_IMU_FOR_INIT:
        return replace(state, reason="waiting for IMU samples")
    t_imu, accel, _ = pending.imu_last[source]

    v_ned = np.zeros(3)
    course_ok = fix.ground_speed_m_s is not None and fix.course_rad is not None
    if course_ok:
        v_ned[:2] = fix.ground_speed_m_s * np.array([math.cos(fix.course_rad),
                                                     math.sin(fix.course_rad)])
    att = pending.attitude
    if att is not None and abs(att[0] - t_imu) < 1.0:
        phi, theta, psi = att[1], att[2], att[3]
        tilt_sigma, yaw_sigma = params.init_tilt_sigma_attitude, params.init_heading_sigma
        how = "ATTITUDE"
    else:
        phi, theta = _level(accel)
        tilt_sigma = params.init_tilt_sigma
        hdg = pending.heading
        if hdg is not None and abs(hdg[0] - t_imu) < 2.0:
            psi, yaw_sigma, how = hdg[1], params.init_heading_sigma, "accelerometer+heading"
        elif course_ok and fix.ground_speed_m_s >= params.min_flight_speed_m_s:
            psi, yaw_sigma, how = fix.course_rad, params.init_heading_sigma * 2, "accelerometer+course"
        else:
            psi, yaw_sigma, how = 0.0, params.init_heading_sigma_unknown, "accelerometer"

    x = np.zeros(ekf.DIM_STATE)
    x[3:6] = v_ned
    x[6:10] = quaternion_from_euler(phi, theta, psi)
    x[18] = 1.0
    sig = np.empty(ekf.DIM_ERROR)
    sig[0:3] = params.init_position_sigma
    sig[3:6] = params.init_velocity_sigma
    sig[6:8] = tilt_sigma
    sig[8] = yaw_sigma
    sig[9:12] = params.init_gyro_bias_sigma
    sig[12:15] = params.init_accel_bias_sigma
    sig[15:17] = params.init_wind_sigma
    sig[17] = params.init_airspeed_scale_sigma
    sig[18] = params.init_baro_bias_sigma
    sig[19:21] = params.gust_sigma
    sig[21:23] = params.gps_drift_sigma_ne  # GPS drift: stationary, zero mean
    sig[23] = params.gps_drift_sigma_d
    P = np.diag(sig**2)
    n_hist = max(2, math.ceil(params.history_s * 500))  # enough rows for 500 Hz
    history = np.empty((n_hist, _HISTORY_COLUMNS))
    history[:] = np.concatenate([[t_imu], x[0:3], x[3:6]])
    history[:, 0] = t_imu - np.arange(n_hist)[::-1] * 1e-6
    new = replace(
        state, x=x, P=P, time_s=t_imu, health=Health.OK, reason=f"initialised from {how}",
        ref_lat_deg=fix.lat_deg, ref_lon_deg=fix.lon_deg, ref_alt_m=fix.alt_m,
        baro_ref_m=math.nan, imu_source=source, last_imu=pending.imu_last[source],
        spike_streak=0, history=history, gps_ok_s=fix.time_s, gps_reject_since_s=math.nan,
        pitot_bad_since_s=math.nan, pitot_dead=False, pending=_Pending(),
    )
    return _count(new, "init")


def _restart(state: EstimatorState, health: Health, reason: str, key: str) -> EstimatorState:
    """Back to uninitialised (reboot, divergence), keeping the counters."""
    fresh = initial_state()
    fresh = replace(fresh, health=health, reason=reason, counts=state.counts)
    return _count(fresh, key)


def _pending_step(state: EstimatorState, sample, params: EkfParams) -> EstimatorState:
    p = state.pending
    if isinstance(sample, Imu):
        if not _finite(sample.time_s, sample.accel_b, sample.gyro_b):
            return _count(state, "imu:nonfinite")
        counts = dict(p.imu_counts)
        counts[sample.source] = counts.get(sample.source, 0) + 1
        last = dict(p.imu_last)
        last[sample.source] = (sample.time_s, np.asarray(sample.accel_b, float),
                               np.asarray(sample.gyro_b, float))
        first = p.imu_first_s
        if sample.source not in first:
            first = MappingProxyType({**first, sample.source: float(sample.time_s)})
        return replace(state, pending=replace(p, imu_counts=counts, imu_last=last,
                                              imu_first_s=first))
    if isinstance(sample, Attitude):
        if _finite(sample.time_s, sample.phi, sample.theta, sample.psi):
            return replace(state, pending=replace(
                p, attitude=(sample.time_s, sample.phi, sample.theta, sample.psi)))
        return state
    if isinstance(sample, GlobalPosition):
        if sample.heading_rad is not None and _finite(sample.time_s, sample.heading_rad):
            return replace(state, pending=replace(p, heading=(sample.time_s, sample.heading_rad)))
        return state
    if isinstance(sample, Magnetometer):
        # a compass heading, levelled with the accelerometer, when there is nothing better
        if (not params.use_magnetometer or params.mag_declination_rad is None
                or (p.heading is not None and abs(p.heading[0] - sample.time_s) < 2.0)
                or not p.imu_last or not _finite(sample.time_s, sample.mag_b)):
            return state
        _, accel, _ = max(p.imu_last.values(), key=lambda v: v[0])
        phi, theta = _level(accel)
        psi = mag_heading(sample.mag_b, phi, theta, params.mag_declination_rad)
        return replace(state, pending=replace(p, heading=(sample.time_s, psi)))
    if isinstance(sample, GpsFix):
        if sample.fix_type < 3:
            return _count(state, "gps:no_fix")
        if not _finite(sample.time_s, sample.lat_deg, sample.lon_deg, sample.alt_m):
            return _count(state, "gps:nonfinite")
        if not (-90.0 <= sample.lat_deg <= 90.0 and -180.0 <= sample.lon_deg <= 180.0):
            return _count(state, "gps:out_of_range")
        return _initialise(state, sample, params)
    return state


# ----------------------------------------------------------------------------- step


def step(state: EstimatorState, sample, params: EkfParams) -> EstimatorState:
    """Advance the estimator by one telemetry sample (any :mod:`companiond.core.samples` type).

    Samples of types the estimator does not use pass through unchanged.
    """
    t = getattr(sample, "time_s", math.nan)
    newer = (isinstance(t, float | int) and math.isfinite(t)
             and (math.isnan(state.last_sample_s) or t > state.last_sample_s))
    if newer:
        state = replace(state, last_sample_s=float(t), innovation=None)
    elif state.innovation is not None:
        state = replace(state, innovation=None)
    kind = type(sample)
    if kind is LinkEvent:
        return _link_event(state, sample)
    if kind is Imu and params.imu_delay_s:
        # a filtered IMU describes the motion imu_delay_s before its stamp: the filter runs
        # on the instant the reading is true of (EKF3 integrates unfiltered delta angles)
        sample = replace(sample, time_s=sample.time_s - params.imu_delay_s)
    if state.x is None:
        return _pending_step(state, sample, params)
    fuse = _FUSION.get(kind)
    if fuse is None:
        return state  # Attitude only seeds initialisation (_pending_step); pending is reset then
    state = fuse(state, sample, params)
    if state.x is None:
        return state
    return _health(state, params)


def _link_event(state: EstimatorState, event: LinkEvent) -> EstimatorState:
    """The link's reboot report re-initialises the filter, like an IMU clock jump.

    hal.links reports the reboot before it delivers the first sample of the new boot, so
    the samples that follow initialise a fresh filter. A report arriving while the filter
    is already waiting after its own reboot detection is the same reboot: counted, no-op.
    """
    if event.kind != "reboot":
        return state
    if state.x is None and state.reason.startswith("vehicle reboot"):
        return _count(state, "reboot:already_detected")
    detail = f" ({event.detail})" if event.detail else ""
    return _restart(state, Health.INITIALISING,
                    f"vehicle reboot reported by the link{detail}; re-initialising", "reboot")


def _imu_step(state: EstimatorState, sample: Imu, params: EkfParams) -> EstimatorState:
    if sample.source != state.imu_source:
        return state  # a second IMU: one source drives the filter
    accel = np.asarray(sample.accel_b, float)
    gyro = np.asarray(sample.gyro_b, float)
    t = sample.time_s
    if not _finite(t, accel, gyro):
        return _count(state, "imu:nonfinite")
    dt = t - state.time_s
    if dt == 0.0:
        return _count(state, "imu:duplicate")
    if dt < 0.0:
        if -dt > params.reboot_backwards_s:
            fresh = _restart(state, Health.INITIALISING,
                             f"vehicle reboot (IMU time went back {-dt:.1f} s); re-initialising",
                             "reboot")
            return _pending_step(fresh, sample, params)
        return _count(state, "imu:time_backwards")
    if np.max(np.abs(gyro)) > params.max_gyro_rad_s or np.max(np.abs(accel)) > params.max_accel_m_s2:
        return _count(state, "imu:out_of_range")
    last = state.last_imu
    spike_streak = 0
    if last is not None:
        jump_g = np.max(np.abs(gyro - last[2]))
        jump_a = np.max(np.abs(accel - last[1]))
        if jump_g > params.gyro_spike_rad_s or jump_a > params.accel_spike_m_s2:
            if state.spike_streak + 1 < params.spike_accept_after:
                return _count(state, "imu:spike", spike_streak=state.spike_streak + 1)
            spike_streak = 0  # persistent: a real step in the motion
    if dt > 10.0 * params.imu_timeout_s:
        fresh = _restart(state, Health.INITIALISING,
                         f"IMU silent for {dt:.1f} s; re-initialising", "imu:gap_reinit")
        return _pending_step(fresh, sample, params)

    x, P = state.x, state.P
    n_sub = 1 if dt <= params.max_imu_dt_s else min(_MAX_SUBSTEPS, math.ceil(dt / params.max_imu_dt_s))
    h = dt / n_sub
    if n_sub == 1 and last is not None:
        # The samples are instantaneous: the trapezoid over the interval is second order.
        accel_mid, gyro_mid = 0.5 * (accel + last[1]), 0.5 * (gyro + last[2])
    else:
        accel_mid, gyro_mid = accel, gyro
    accel_step = None if last is None else accel - last[1]
    for _ in range(n_sub):
        x, P = ekf.predict(x, P, accel_mid, gyro_mid, h, params, accel_step_b=accel_step,
                           step_dt=dt)
    max_wind_var = params.max_wind_sigma**2
    P = _cap_variance(_cap_variance(P, 15, max_wind_var), 16, max_wind_var)
    history = np.empty_like(state.history)
    history[:-1] = state.history[1:]
    history[-1, 0] = t
    history[-1, 1:4] = x[0:3]
    history[-1, 4:7] = x[3:6]
    counts = dict(state.counts)
    counts["imu:accepted"] = counts.get("imu:accepted", 0) + 1
    if n_sub > 1 and dt > params.imu_timeout_s:
        counts["imu:gap"] = counts.get("imu:gap", 0) + 1
    state = replace(state, x=x, P=P, time_s=t, last_imu=(t, accel, gyro),
                    spike_streak=spike_streak, history=history, counts=counts)
    if (params.fuse_sideslip and t - state.sideslip_fused_s >= 1.0 / params.sideslip_max_rate_hz
            and _in_flight(state, params)):
        x, P, inn = ekf.update_sideslip(x, P, params.sideslip_noise,
                                        chi2_gate(params.sideslip_gate, 1))
        state = replace(state, x=x, P=P, sideslip_fused_s=t, innovation=inn)
        state = _count(state, "sideslip:accepted" if inn.accepted else "sideslip:nis")
    return state


def _gps_step(state: EstimatorState, fix: GpsFix, params: EkfParams) -> EstimatorState:
    if fix.fix_type < 3:
        return _count(state, "gps:no_fix")
    if not _finite(fix.time_s, fix.lat_deg, fix.lon_deg, fix.alt_m):
        return _count(state, "gps:nonfinite")
    if not (-90.0 <= fix.lat_deg <= 90.0 and -180.0 <= fix.lon_deg <= 180.0):
        return _count(state, "gps:out_of_range")
    reason = _time_check(state, "gps", fix.time_s)
    if reason is not None:
        return _count(state, f"gps:{reason}")
    if state.time_s - fix.time_s > params.max_gps_age_s:
        return _count(state, "gps:stale", last_time=_with_time(state, "gps", fix.time_s))
    state = replace(state, last_time=_with_time(state, "gps", fix.time_s))
    z = ned_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m,
                          state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m)
    p_then, v_then = _history_lookup(state.history, fix.time_s - params.gps_delay_s)
    a_h = _horizontal_accel(state)
    white_ne, white_d = _gps_white_sigmas(fix, params)
    sigma_ne = math.hypot(white_ne, params.gps_position_accel_scale_s2 * a_h)
    x, P, inn = ekf.update_gps_position(state.x, state.P, z, sigma_ne, white_d,
                                        chi2_gate(params.gps_position_gate, 3), p_then)
    v_meas = None
    if (fix.ground_speed_m_s is not None and fix.course_rad is not None
            and _finite(fix.ground_speed_m_s, fix.course_rad)):
        v_meas = fix.ground_speed_m_s * np.array([math.cos(fix.course_rad),
                                                  math.sin(fix.course_rad)])
    if inn.accepted:
        state = _count(replace(state, x=x, P=P, innovation=inn, gps_ok_s=fix.time_s,
                               gps_reject_since_s=math.nan), "gps_position:accepted")
    else:
        since = state.gps_reject_since_s
        if math.isnan(since):
            since = fix.time_s
        state = _count(replace(state, innovation=inn, gps_reject_since_s=since),
                       "gps_position:nis")
        if fix.time_s - since >= params.gps_reset_after_s:
            return _gps_reset(state, fix, z, v_meas, params)
        return state
    if v_meas is not None:
        sigma_v = math.hypot(max(params.gps_velocity_noise, fix.vel_acc_m_s or 0.0),
                             params.gps_velocity_accel_scale_s * a_h)
        x, P, inn_v = ekf.update_gps_velocity(state.x, state.P, v_meas, sigma_v,
                                              chi2_gate(params.gps_velocity_gate, 2), v_then)
        state = _count(replace(state, x=x, P=P),
                       "gps_velocity:accepted" if inn_v.accepted else "gps_velocity:nis")
    return state


def _gps_white_sigmas(fix: GpsFix, params: EkfParams) -> tuple[float, float]:
    """The white part of a fix's position error [m] (horizontal per axis, vertical): the
    receiver's total accuracy (``h_acc``, ``v_acc``, floored by ``gps_position_noise``,
    ``gps_altitude_noise``) less the drift the GPS-drift states carry, at least the white
    floors (params.py)."""
    total_ne = max(params.gps_position_noise, fix.h_acc_m or 0.0)
    total_d = max(params.gps_altitude_noise, fix.v_acc_m or 0.0)
    ne = math.sqrt(max(total_ne**2 - params.gps_drift_sigma_ne**2, 0.0))
    d = math.sqrt(max(total_d**2 - params.gps_drift_sigma_d**2, 0.0))
    return max(ne, params.gps_position_white_noise), max(d, params.gps_altitude_white_noise)


def _horizontal_accel(state: EstimatorState) -> float:
    """Magnitude of the horizontal acceleration [m/s^2] at the last IMU sample: the
    horizontal part of ``R (f - b_a)`` (gravity is vertical)."""
    if state.last_imu is None:
        return 0.0
    f_ned = ekf._R_ned_b(state.x[6:10]) @ (state.last_imu[1] - state.x[13:16])
    return math.hypot(f_ned[0], f_ned[1])


def _gps_reset(state, fix, z, v_meas, params) -> EstimatorState:
    """Position (and horizontal velocity) reset to GPS after persistent rejection."""
    if fix.time_s - state.gps_reset_s < 2.0 * params.gps_reset_after_s:
        return _restart(state, Health.FAILED,
                        "diverged: GPS rejected again right after a reset; re-initialising",
                        "failed:gps_after_reset")
    x = state.x.copy()
    # The fix is gps_delay_s old; carry it to now with the current velocity.
    x[0:3] = z + x[3:6] * params.gps_delay_s
    if v_meas is not None:
        x[3:5] = v_meas
    x[22:25] = 0.0  # the GPS drift: back to its zero mean, the fix's error is all in it
    P = state.P.copy()
    P[0:6, :] = 0.0
    P[:, 0:6] = 0.0
    P[21:24, :] = 0.0
    P[:, 21:24] = 0.0
    # z = p + b + n with p := z, b := 0: the position error is -(b + n), the drift's b;
    # their sum is known to the white n
    white_ne, white_d = _gps_white_sigmas(fix, params)
    drift_var = np.array([params.gps_drift_sigma_ne, params.gps_drift_sigma_ne,
                          params.gps_drift_sigma_d]) ** 2
    i, j = np.arange(3), np.arange(21, 24)
    P[i, i] = drift_var + np.array([white_ne, white_ne, white_d]) ** 2
    P[j, j] = drift_var
    P[i, j] = P[j, i] = -drift_var
    P[3, 3] = P[4, 4] = max(params.gps_velocity_noise, 1.0) ** 2
    P[5, 5] = state.P[5, 5]
    history = state.history.copy()
    history[:, 1:4] = x[0:3]
    history[:, 4:7] = x[3:6]
    return _count(replace(state, x=x, P=P, history=history, gps_ok_s=fix.time_s,
                          gps_reject_since_s=math.nan, gps_reset_s=fix.time_s,
                          baro_ref_m=math.nan), "gps:reset")


def _baro_step(state: EstimatorState, sample: Pressure, params: EkfParams) -> EstimatorState:
    if not _finite(sample.time_s, sample.pressure_pa):
        return _count(state, "baro:nonfinite")
    if not 1.0e3 < sample.pressure_pa < 1.2e5:
        return _count(state, "baro:out_of_range")
    reason = _time_check(state, "baro", sample.time_s)
    if reason is not None:
        return _count(state, f"baro:{reason}")
    state = replace(state, last_time=_with_time(state, "baro", sample.time_s))
    h = baro_altitude(sample.pressure_pa)
    if math.isnan(state.baro_ref_m):
        # First reading after (re)initialisation: it defines the baro datum.
        # Its offset is as uncertain as the down position was then.
        P = state.P.copy()
        x = state.x.copy()
        x[19] = 0.0
        P[18, :] = 0.0
        P[:, 18] = 0.0
        P[18, 18] = state.P[2, 2] + params.init_baro_bias_sigma**2
        return _count(replace(state, x=x, P=P, baro_ref_m=h + state.x[2]), "baro:datum")
    p_d = -(h - state.baro_ref_m)
    x, P, inn = ekf.update_baro(state.x, state.P, p_d, params.baro_noise,
                                chi2_gate(params.baro_gate, 1))
    return _count(replace(state, x=x, P=P, innovation=inn),
                  "baro:accepted" if inn.accepted else "baro:nis")


def _airspeed_step(state: EstimatorState, sample: VfrHud, params: EkfParams) -> EstimatorState:
    if not params.fuse_airspeed:
        return state
    if not _finite(sample.time_s, sample.airspeed_m_s):
        return _count(state, "airspeed:nonfinite")
    reason = _time_check(state, "airspeed", sample.time_s)
    if reason is not None:
        return _count(state, f"airspeed:{reason}")
    state = replace(state, last_time=_with_time(state, "airspeed", sample.time_s))
    if not _in_flight(state, params):
        return _count(state, "airspeed:on_ground")
    if sample.airspeed_m_s < params.pitot_dead_below_m_s:
        since = state.pitot_bad_since_s
        if math.isnan(since):
            since = sample.time_s
        dead = state.pitot_dead or sample.time_s - since >= params.pitot_dead_after_s
        return _count(replace(state, pitot_bad_since_s=since, pitot_dead=dead), "airspeed:dead")
    x, P, inn = ekf.update_airspeed(state.x, state.P, sample.airspeed_m_s, params.airspeed_noise,
                                    chi2_gate(params.airspeed_gate, 1), state.airspeed_ref_m_s)
    if inn.accepted:
        # the slow mean of the true airspeed (ekf.update_airspeed): an exponential mean of
        # the corrected reading with the time constant airspeed_ref_time_s
        corrected = sample.airspeed_m_s / float(x[18])
        ref, last = state.airspeed_ref_m_s, state.airspeed_ref_s
        if not math.isfinite(ref):
            ref = corrected
        elif sample.time_s > last:
            ref += (corrected - ref) * -math.expm1(-(sample.time_s - last)
                                                   / params.airspeed_ref_time_s)
        return _count(replace(state, x=x, P=P, innovation=inn, pitot_dead=False,
                              pitot_bad_since_s=math.nan, airspeed_ref_m_s=ref,
                              airspeed_ref_s=sample.time_s), "airspeed:accepted")
    return _count(replace(state, innovation=inn), "airspeed:nis")


def _heading_step(state: EstimatorState, sample: GlobalPosition, params: EkfParams) -> EstimatorState:
    if not params.use_autopilot_heading or sample.heading_rad is None:
        return state
    if sample.time_s - state.mag_fused_s < 2.0 / params.mag_max_rate_hz:
        return state  # the compass is fused directly: the autopilot's yaw is that compass
    if not _finite(sample.time_s, sample.heading_rad):
        return _count(state, "heading:nonfinite")
    reason = _time_check(state, "heading", sample.time_s)
    if reason is not None:
        return _count(state, f"heading:{reason}")
    if sample.time_s - state.heading_fused_s < 1.0 / params.heading_max_rate_hz:
        return replace(state, last_time=_with_time(state, "heading", sample.time_s))
    x, P, inn = ekf.update_heading(state.x, state.P, sample.heading_rad, params.heading_noise,
                                   chi2_gate(params.heading_gate, 1))
    state = replace(state, x=x, P=P, innovation=inn, heading_fused_s=sample.time_s,
                    last_time=_with_time(state, "heading", sample.time_s))
    return _count(state, "heading:accepted" if inn.accepted else "heading:nis")


def mag_heading(mag_b, phi: float, theta: float, declination_rad: float) -> float:
    """True heading [rad] of a body-frame compass reading, tilt-compensated.

    The field is levelled with roll and pitch (``m_h = R_y(theta) R_x(phi) m_b``, the
    body->NED rotation without its yaw); magnetic north is then ``atan2(-m_h,y, m_h,x)``
    from the nose, and the declination (east positive) turns it into true heading.
    Works for any units of ``mag_b``.
    """
    mx, my, mz = float(mag_b[0]), float(mag_b[1]), float(mag_b[2])
    cp, sp = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    hy = my * cp - mz * sp
    hx = mx * ct + (my * sp + mz * cp) * st
    psi = math.atan2(-hy, hx) + declination_rad
    return (psi + math.pi) % (2.0 * math.pi) - math.pi


def _mag_step(state: EstimatorState, sample: Magnetometer, params: EkfParams) -> EstimatorState:
    if not params.use_magnetometer:
        return state
    wanted = params.mag_source or (state.imu_source if sample.source == state.imu_source
                                   else "MAG")
    if sample.source != wanted:
        return state  # one compass source: the IMU message's own, or DataFlash MAG
    if params.mag_declination_rad is None:
        return _count(state, "mag:no_declination")
    if 0.0 < sample.time_s - state.mag_tested_s < 1.0 / params.mag_max_rate_hz:
        return state  # rate-limited: not examined
    m = np.asarray(sample.mag_b, float)
    if not _finite(sample.time_s, m):
        return _count(state, "mag:nonfinite")
    norm = float(np.linalg.norm(m))
    lo, hi = params.mag_field_range_t
    if not lo <= norm <= hi:
        return _count(state, "mag:out_of_range")
    reason = _time_check(state, "mag", sample.time_s)
    if reason is not None:
        return _count(state, f"mag:{reason}")
    state = replace(state, last_time=_with_time(state, "mag", sample.time_s))
    phi, theta, _ = euler_from_quaternion(state.x[6:10])
    psi = mag_heading(m, float(phi), float(theta), params.mag_declination_rad)
    x, P, inn = ekf.update_heading(state.x, state.P, psi, params.mag_heading_noise,
                                   chi2_gate(params.mag_gate, 1))
    inn = replace(inn, sensor="mag")
    if inn.accepted:
        return _count(replace(state, x=x, P=P, innovation=inn, mag_fused_s=sample.time_s,
                              mag_tested_s=sample.time_s), "mag:accepted")
    return _count(replace(state, innovation=inn, mag_tested_s=sample.time_s), "mag:nis")


#: The fusion step of each sample type the filter uses once it is initialised.
_FUSION = {Imu: _imu_step, GpsFix: _gps_step, Pressure: _baro_step, VfrHud: _airspeed_step,
           GlobalPosition: _heading_step, Magnetometer: _mag_step}


def _health(state: EstimatorState, params: EkfParams) -> EstimatorState:
    x, P = state.x, state.P
    d = np.diagonal(P)
    if not (math.isfinite(x.sum() + d.sum()) and d.min() > 0.0):
        return _restart(state, Health.FAILED, "diverged: non-finite state or covariance; "
                        "re-initialising", "failed:numeric")
    if max(d[3], d[4], d[5]) > params.max_velocity_sigma**2:
        return _restart(state, Health.FAILED, "diverged: velocity uncertainty beyond "
                        f"{params.max_velocity_sigma:g} m/s; re-initialising", "failed:velocity")
    if max(d[6], d[7]) > params.max_tilt_sigma**2:
        return _restart(state, Health.FAILED, "diverged: tilt uncertainty beyond "
                        f"{math.degrees(params.max_tilt_sigma):.0f} deg; re-initialising",
                        "failed:tilt")
    now = state.last_sample_s if math.isfinite(state.last_sample_s) else state.time_s
    health, reason = Health.OK, ""
    gps_age = now - state.gps_ok_s
    if now - state.time_s > params.imu_timeout_s:
        health, reason = Health.DEGRADED, f"no IMU for {now - state.time_s:.1f} s"
    elif gps_age > params.gps_timeout_s:
        aid = ("airspeed, wind and sideslip" if params.fuse_airspeed and not state.pitot_dead
               else "wind and sideslip (no airspeed)")
        health, reason = Health.DEGRADED, f"GPS lost {gps_age:.1f} s: dead-reckoning on {aid}"
    elif state.pitot_dead:
        health, reason = Health.DEGRADED, "pitot dead (reads ~0 in flight): airspeed not fused"
    if health is state.health and reason == state.reason:
        return state
    return replace(state, health=health, reason=reason)


# ------------------------------------------------------------------------- estimate


def estimate(state: EstimatorState) -> NavEstimate:
    """The navigation solution of a state (NaN fields before initialisation).

    Euler angles: 3-2-1 from the scalar-first quaternion (B&M eq. B.2, as
    :func:`~companiond.core.frames.euler_from_quaternion`). Airspeed: ``|v_ned - [w_n,
    w_e, 0] - R [u_g, v_g, 0]|`` (:func:`companiond.estimation.ekf.air_velocity_ned`, with
    the first two columns of ``R`` of B&M eq. B.6).
    """
    x = state.x
    if x is None:
        nan = math.nan
        return NavEstimate(state.time_s, state.health, state.reason, np.full(3, nan),
                           np.full(3, nan), nan, nan, nan, nan, np.full(2, nan), nan, nan, state)
    values = x.tolist()
    n, e, d = values[ekf.P_]
    vn, ve, vd = values[ekf.V_]
    e0, e1, e2, e3 = values[ekf.Q_]
    wn, we = values[ekf.W_]
    gu, gv = values[ekf.G_]
    phi = math.atan2(2.0 * (e0 * e1 + e2 * e3), e0 * e0 + e3 * e3 - e1 * e1 - e2 * e2)
    theta = math.asin(min(max(2.0 * (e0 * e2 - e1 * e3), -1.0), 1.0))
    psi = math.atan2(2.0 * (e0 * e3 + e1 * e2), e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3)
    # the gust's NED image R [u_g, v_g, 0]: R's first two columns
    gn = (e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3) * gu + 2.0 * (e1 * e2 - e3 * e0) * gv
    ge = 2.0 * (e1 * e2 + e3 * e0) * gu + (e0 * e0 - e1 * e1 + e2 * e2 - e3 * e3) * gv
    gd = 2.0 * (e1 * e3 - e2 * e0) * gu + 2.0 * (e2 * e3 + e1 * e0) * gv
    un, ue, ud = vn - gn - wn, ve - ge - we, vd - gd
    p_ned = np.array((n, e, d))
    _, _, alt = geodetic_from_ned(p_ned, state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m)
    return NavEstimate(state.time_s, state.health, state.reason, p_ned,
                       np.array((vn, ve, vd)), alt, phi, theta, psi, np.array((wn, we)),
                       math.sqrt(un * un + ue * ue + ud * ud), values[ekf.K_], state)
