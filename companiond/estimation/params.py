"""Tuning of the navigation EKF: one frozen, validated parameter block (STYLE rule 16).

Noise densities are continuous-time (per square-root second); measurement noises are one
standard deviation per sample. Gates are chi-square tail probabilities of the normalised
innovation squared (NIS): a sample whose NIS exceeds the ``gate`` quantile of the
chi-square distribution with the measurement's degrees of freedom is rejected.

Default values are those of a small fixed-wing UAV with a MEMS IMU and a u-blox class GPS,
in the ranges of ArduPilot EKF3's defaults (libraries/AP_NavEKF3/AP_NavEKF3.cpp: EK3_GYRO_P_NSE
0.015 rad/s, EK3_ACC_P_NSE 0.35 m/s^2, EK3_WIND_P_NSE 0.2 m/s^2, EK3_GPS_DELAY 220 ms, EK3_EAS_NSE
1.4 m/s), retuned on the synthetic flights of tests/test_estimation_synthetic.py.

EKF3's IMU process noises are 1-sigma *rates per prediction step*, not densities: its
covariance prediction adds ``(dt * EK3_GYRO_P_NSE)^2`` of angle per step of
``EKF_TARGET_DT`` = 12 ms (AP_NavEKF3_core.h), so their densities are
``0.015 sqrt(0.012)`` = 0.0016 rad/s/sqrt(Hz) and ``0.35 sqrt(0.012)`` = 0.038
m/s^2/sqrt(Hz), the defaults here; the same for the wind, EK3_WIND_P_NSE 0.2 ->
0.022 m/s^2/sqrt(Hz). (Read as densities, 0.005, 0.35 and 0.2 would be 3x, 9x and 9x too
much process noise, which hides the heading information of the turns, GPS velocity against
the rotated specific force, and leaves yaw to the wind triangle, which lateral gusts
corrupt: docs/estimation.md, "Turbulence".)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

from companiond.core.constants import GRAVITY

__all__ = ["EkfParams", "EkfParamsError", "chi2_gate", "chi2_sf"]


class EkfParamsError(ValueError):
    """A parameter of the EKF that cannot be used; the message names it."""


@dataclass(frozen=True, slots=True)
class EkfParams:
    """Noise densities, gates, delays and health limits of the EKF (SI units, radians)."""

    # --- process noise (continuous-time densities) ---
    gyro_noise: float = 0.0016  # gyro white noise [rad/s/sqrt(Hz)] -> attitude RW (EKF3's)
    accel_noise: float = 0.038  # accelerometer white noise [m/s^2/sqrt(Hz)] -> velocity RW
    gyro_bias_walk: float = 1e-4  # gyro bias random walk [rad/s^2/sqrt(Hz)]
    accel_bias_walk: float = 2e-3  # accelerometer bias random walk [m/s^3/sqrt(Hz)]
    #: the specific force between IMU samples: velocity noise ``c df^2 dt^2`` per body axis
    #: from the accelerometer's step ``df`` over the interval; 1/12 is a rough (Dryden-gust
    #: driven) force's Brownian bridge (ekf docstring); 0: off [-]
    accel_step_noise_scale: float = 1.0 / 12.0
    # steady horizontal wind random walk [m/s^2/sqrt(Hz)]; its density grows by
    # (1 + wind_walk_height_rate_scale x |v_d|) while climbing or descending (EKF3's
    # EK3_WIND_PSCALE, at its largest value; docs/estimation.md, "real firmware")
    wind_walk: float = 0.05
    wind_walk_height_rate_scale: float = 1.0  # [s/m]
    # turbulence: a first-order Gauss-Markov gust along body x and y next to the steady wind
    # (ekf docstring); MIL-F-8785C low altitude: sigma_u = sigma_v, L_u = L_v
    gust_sigma: float = 1.5  # gust std per axis [m/s] (Dryden light 1.06, moderate 2.12)
    gust_length_m: float = 200.0  # Dryden length scale L_u = L_v; time constant L / Va [m]
    airspeed_scale_walk: float = 1e-4  # pitot scale random walk [1/s/sqrt(Hz)]
    #: time constant of the running mean airspeed at which the pitot scale's Jacobian is
    #: taken, long against the gusts' L / Va (ekf.update_airspeed) [s]
    airspeed_ref_time_s: float = 60.0
    baro_bias_walk: float = 0.02  # baro offset random walk [m/s/sqrt(Hz)]
    position_walk: float = 0.01  # position random walk [m/s/sqrt(Hz)] (numerical floor)

    # --- initial standard deviations ---
    init_position_sigma: float = 3.0  # [m]
    init_velocity_sigma: float = 1.0  # [m/s]
    init_tilt_sigma: float = math.radians(5.0)  # roll/pitch from the accelerometer [rad]
    init_tilt_sigma_attitude: float = math.radians(2.0)  # from the autopilot's ATTITUDE [rad]
    init_heading_sigma: float = math.radians(10.0)  # with a heading source [rad]
    init_heading_sigma_unknown: float = math.radians(90.0)  # no heading source [rad]
    init_gyro_bias_sigma: float = 0.01  # [rad/s]
    init_accel_bias_sigma: float = 0.2  # [m/s^2]
    init_wind_sigma: float = 5.0  # [m/s]
    init_airspeed_scale_sigma: float = 0.05  # [-]
    init_baro_bias_sigma: float = 0.5  # beyond the position's own at the datum [m]

    # --- measurement noise (1 sigma) ---
    gps_position_noise: float = 1.0  # horizontal, floor under the receiver's h_acc [m]
    gps_altitude_noise: float = 2.0  # vertical, floor under v_acc [m]
    # GPS position error = a slow drift (first-order Gauss-Markov states, the ekf docstring)
    # + white noise. The per-fix total above (or h_acc / v_acc) is split: the drift's sigma
    # is a state, the rest, sqrt(total^2 - drift^2) but at least the white floor, is fused
    # as white. Defaults: the u-blox M8 class model of sim_bridge/sensors.py (0.5 m / 1.0 m,
    # 60 s) scaled to the totals above (half their variance correlated); a white-noise GPS:
    # a tiny sigma (1e-3 m; 0 would be a singular covariance)
    gps_drift_sigma_ne: float = 0.7  # stationary std of the horizontal drift per axis [m]
    gps_drift_sigma_d: float = 1.4  # stationary std of the vertical drift [m]
    gps_drift_time_s: float = 60.0  # Gauss-Markov correlation time of the drift [s]
    gps_position_white_noise: float = 0.3  # horizontal white part per fix, floor [m]
    gps_altitude_white_noise: float = 0.5  # vertical white part per fix, floor [m]
    gps_velocity_noise: float = 0.3  # per horizontal axis, floor under vel_acc [m/s]
    # GPS noise grown by the manoeuvre acceleration |a_h|: sigma = hypot(noise, scale |a_h|)
    # (EKF3's gpsNEVelVarAccScale / gpsPosVarAccScale, 0.05): a GPS-to-IMU time error dt
    # makes a velocity error a_h dt in a turn, which a tight filter takes for a heading
    # error (SITL, 56 deg banks: yaw 0.69 -> 0.92 deg without it at the EKF3 IMU noises)
    gps_velocity_accel_scale_s: float = 0.05  # [s]
    gps_position_accel_scale_s2: float = 0.05  # [s^2]
    baro_noise: float = 1.0  # [m]
    airspeed_noise: float = 1.0  # [m/s]
    heading_noise: float = math.radians(5.0)  # [rad]
    mag_heading_noise: float = math.radians(5.0)  # tilt-compensated compass heading [rad]
    sideslip_noise: float = 1.5  # lateral air velocity in body axes [m/s]

    # --- latency and rates ---
    gps_delay_s: float = 0.2  # GPS measurement age at its time stamp [s] (EK3_GPS_DELAY)
    # IMU sample age at its time stamp [s]: ArduPilot's SCALED_IMU is the output of its
    # gyro and accelerometer low-pass filters (INS_GYRO_FILTER / INS_ACCEL_FILTER, 20 Hz,
    # second order: a group delay of sqrt(2) / (2 pi 20 Hz) = 11 ms; measured 10-12 ms on real
    # firmware); measure it with estimation.review.imu_delay_from_samples
    imu_delay_s: float = 0.0
    history_s: float = 1.0  # length of the delayed-state buffer [s]
    heading_max_rate_hz: float = 2.0  # heading fusions per second at most (it is correlated)
    mag_max_rate_hz: float = 1.0  # compass heading fusions per second at most (its errors
    # are slow, heading-dependent: faster fusion made SITL yaw worse, 1 Hz best)
    sideslip_max_rate_hz: float = 10.0  # synthetic sideslip fusions per second at most

    # --- innovation gates (chi-square tail probabilities) ---
    gps_position_gate: float = 0.9999
    gps_velocity_gate: float = 0.9999
    baro_gate: float = 0.9999
    airspeed_gate: float = 0.9999
    heading_gate: float = 0.9999
    mag_gate: float = 0.9999
    sideslip_gate: float = 0.9999

    # --- sample plausibility ---
    max_gyro_rad_s: float = 35.0  # beyond any MEMS range (2000 deg/s) [rad/s]
    max_accel_m_s2: float = 16.0 * GRAVITY  # [m/s^2]
    gyro_spike_rad_s: float = 3.0  # jump between consecutive IMU samples [rad/s]
    accel_spike_m_s2: float = 60.0  # jump between consecutive IMU samples [m/s^2]
    spike_accept_after: int = 3  # consecutive "spikes" that are a real step, accepted
    max_imu_dt_s: float = 0.12  # longer IMU intervals are integrated in sub-steps [s]
    imu_timeout_s: float = 1.0  # longer without IMU: DEGRADED [s]
    reboot_backwards_s: float = 2.0  # IMU time going back further: vehicle reboot [s]
    max_gps_age_s: float = 1.5  # GPS stamped older than this behind the IMU is stale [s]
    gps_jump_limit_m: float = 1000.0  # beyond the gate anyway; never a reset target [m]

    # --- air data ---
    fuse_airspeed: bool = True
    fuse_sideslip: bool = True  # zero-sideslip pseudo-measurement (makes wind observable)
    min_flight_speed_m_s: float = 8.0  # below: on the ground, no air-data fusion [m/s]
    pitot_dead_below_m_s: float = 3.0  # a reading below this in flight is a dead pitot [m/s]
    pitot_dead_after_s: float = 3.0  # continuous dead readings before declaring it dead [s]

    # --- health ---
    gps_timeout_s: float = 2.0  # without an accepted GPS position: DEGRADED [s]
    gps_reset_after_s: float = 5.0  # GPS rejected that long while present: reset to it [s]
    max_velocity_sigma: float = 30.0  # beyond: FAILED [m/s]
    max_tilt_sigma: float = math.radians(30.0)  # beyond: FAILED [rad]
    max_wind_sigma: float = 10.0  # wind variance is capped here (unobservable on ground) [m/s]

    # --- sources and constants ---
    imu_source: str | None = None  # e.g. "SCALED_IMU"; None: the most frequent one
    use_autopilot_heading: bool = True  # fuse GLOBAL_POSITION_INT.hdg as a heading
    use_magnetometer: bool = True  # fuse the compass heading (needs mag_declination_rad)
    #: magnetic declination, east of true north positive [rad] (ArduPilot COMPASS_DEC);
    #: None: unknown, the compass is not fused (counted "mag:no_declination")
    mag_declination_rad: float | None = None
    mag_source: str | None = None  # e.g. "SCALED_IMU"; None: the IMU source's, else "MAG"
    mag_field_range_t: tuple[float, float] = (1.0e-5, 1.0e-4)  # plausible |B| [T]
    gravity: float = GRAVITY  # [m/s^2]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or value is None or isinstance(value, str):
                continue
            if f.name == "mag_field_range_t":
                lo, hi = value
                if not (0.0 < lo < hi and math.isfinite(hi)):
                    raise EkfParamsError(f"EkfParams.{f.name}: {value!r} must be 0 < low < high")
                continue
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise EkfParamsError(f"EkfParams.{f.name}: {value!r} is not a finite number")
            if f.name.endswith("_gate"):
                if not 0.5 < value < 1.0:
                    raise EkfParamsError(
                        f"EkfParams.{f.name}: {value} must be a probability in (0.5, 1)"
                    )
            elif f.name == "mag_declination_rad":
                if abs(value) > math.pi:
                    raise EkfParamsError(f"EkfParams.{f.name}: {value} must be within +/-pi")
            elif f.name in ("gps_delay_s", "imu_delay_s", "accel_step_noise_scale",
                            "gps_velocity_accel_scale_s", "gps_position_accel_scale_s2",
                            "wind_walk_height_rate_scale"):  # 0: off
                if value < 0.0:
                    raise EkfParamsError(f"EkfParams.{f.name}: {value} must be >= 0")
            elif value <= 0.0:
                raise EkfParamsError(f"EkfParams.{f.name}: {value} must be > 0")
        if self.imu_delay_s >= self.max_imu_dt_s:
            raise EkfParamsError(
                f"EkfParams.imu_delay_s ({self.imu_delay_s}) must be shorter than "
                f"max_imu_dt_s ({self.max_imu_dt_s})"
            )
        if self.gps_delay_s >= self.history_s:
            raise EkfParamsError(
                f"EkfParams.gps_delay_s ({self.gps_delay_s}) must be shorter than "
                f"history_s ({self.history_s})"
            )

    @classmethod
    def from_mapping(cls, table: dict) -> EkfParams:
        """Build from a TOML table; an unknown key is an error naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise EkfParamsError(f"unknown EKF parameter(s): {', '.join(unknown)}")
        return cls(**table)


def chi2_sf(x: float, dof: int) -> float:
    """Upper tail ``P(X > x)`` of chi-square with an integer ``dof`` (closed form).

    The regularised upper incomplete gamma ``Q(k/2, x/2)`` has a finite series for integer
    ``k`` (Abramowitz & Stegun 26.4.4-26.4.5): even ``k``,
    ``exp(-x/2) sum_{j<k/2} (x/2)^j / j!``; odd ``k``, ``erfc(sqrt(x/2)) +
    exp(-x/2) sum_{j=1}^{(k-1)/2} (x/2)^(j-1/2) / Gamma(j+1/2)``. Computed on the tail
    itself (no ``1 - P`` cancellation), so gates like 0.9999 keep full precision.
    """
    if x <= 0.0:
        return 1.0
    h = 0.5 * x
    e = math.exp(-h)
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for j in range(1, dof // 2):
            term *= h / j
            total += term
        return e * total
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(h) / math.gamma(1.5)  # (x/2)^(1/2) / Gamma(3/2)
    for j in range(1, (dof - 1) // 2 + 1):
        total += e * term
        term *= h / (j + 0.5)  # Gamma(j + 3/2) = (j + 1/2) Gamma(j + 1/2)
    return total


@lru_cache(maxsize=64)
def chi2_gate(probability: float, dof: int) -> float:
    """NIS threshold: the ``probability`` quantile of chi-square with ``dof`` degrees.

    Solved from :func:`chi2_sf` by bisection to machine precision (tested against
    ``scipy.stats.chi2.ppf``); pure ``math``, so importing the estimator does not load
    scipy.stats (~40 MB of resident memory for three numbers).
    """
    dof = int(dof)
    if dof < 1 or not 0.0 < probability < 1.0:
        raise EkfParamsError(f"chi2_gate: need dof >= 1 and 0 < probability < 1, got "
                             f"{dof}, {probability}")
    tail = 1.0 - probability
    lo, hi = 0.0, float(dof) + 10.0
    while chi2_sf(hi, dof) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_sf(mid, dof) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 4.0 * math.ulp(hi):
            break
    return 0.5 * (lo + hi)
