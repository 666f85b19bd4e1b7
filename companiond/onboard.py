"""One control cycle of the onboard stack, as the block diagram reads (pure).

::

    nav -> path manager -> path follower -> outer loops -> attitude setpoint

The daemon, ``replay`` and the closed-loop proofs all call :func:`guidance_step`, so the
chain that flies the aircraft is the chain that is tested. The estimator runs per sample
ahead of it (:func:`companiond.estimation.step`); :func:`nav_from_estimate` is the seam.

The control cycle's fast path
-----------------------------
Issue 7 asks for p99 under 2 ms from an ATTITUDE's arrival to its setpoint's ``sendto``
on a board whose second core runs other work, where a cycle's CPU time is 3-5 times its
hot figure (cold caches, a busy sibling core). What a cycle does must be small: its
per-cycle vector math is on 3-vectors, where one numpy call costs more than the whole
arithmetic in scalar Python, and :func:`~companiond.estimation.estimate` builds the
whole :class:`~companiond.estimation.NavEstimate` (a geodetic round trip, covariance
diagonal, biases) of which a cycle reads a dozen numbers. So the cycle reads those from
the EKF's state vector directly (:func:`cycle_estimate`, the same formulas as
``estimate`` in scalar ``math``), moves the position into the mission's frame with the
exact affine map between the two NED frames (:func:`frame_change`, built once per pair
of origins) and builds its :class:`NavState` from checked floats
(:func:`nav_from_cycle_estimate`). The tests hold each to the general function it
replaces (to 1e-9 and better).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from companiond.control.autopilot import ControllerInputs, ControllerState
from companiond.control.autopilot import step as controller_step
from companiond.control.gains import ControlGains
from companiond.control.setpoints import AttitudeSetpoint
from companiond.estimation import ekf
from companiond.estimation.estimator import EstimatorState, Health
from companiond.guidance.follower import GuidanceCommand, GuidanceGains, follow
from companiond.guidance.manager import ManagerState, MissionPlan, cross_track_error, manage
from companiond.guidance.mission import Home
from companiond.guidance.nav import NavState
from companiond.model.constants import WGS84_A, WGS84_F
from companiond.model.frames import geodetic_from_ned, ned_from_geodetic

__all__ = ["CycleEstimate", "GuidanceOutput", "NavFrame", "StackState", "cycle_estimate",
           "frame_change", "guidance_step", "nav_frame", "nav_from_cycle_estimate",
           "nav_from_estimate"]


@dataclass(frozen=True, slots=True)
class StackState:
    """What the guidance chain remembers between cycles."""

    manager: ManagerState
    controller: ControllerState = field(default_factory=ControllerState)


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    """One cycle's result: the setpoint and why (for logs, the bus and scoring)."""

    setpoint: AttitudeSetpoint
    command: GuidanceCommand
    path: object  # guidance.paths.Line or Orbit
    cross_track_m: float  # to the path being flown, from the estimate [m]


def nav_from_estimate(estimate, home: Home, measured_airspeed_m_s: float | None = None
                      ) -> NavState | None:
    """The guidance view of an EKF estimate, in the mission's NED frame (about ``home``).

    Parameters
    ----------
    measured_airspeed_m_s : the latest pitot reading [m/s], when the pitot is alive. The
        outer loops fly it divided by the EKF's pitot scale: unlike the estimate
        ``|v_ned - wind - gust|``, it sees the gusts as the pitot does. None uses the
        estimate (a dead or missing pitot).

    Returns None while the estimate is not usable (not initialised, or not finite). Height
    is ``alt - home alt`` as ArduPilot means height above home (not the ellipsoid's local
    vertical, which drifts from it by ~2 m at 5 km).
    """
    values = (estimate.lat_deg, estimate.lon_deg, estimate.alt_m, estimate.phi, estimate.theta,
              estimate.psi, estimate.airspeed_m_s)
    if not all(math.isfinite(v) for v in values) or not np.all(np.isfinite(estimate.v_ned)):
        return None
    p_ned = ned_from_geodetic(estimate.lat_deg, estimate.lon_deg, estimate.alt_m,
                              home.lat_deg, home.lon_deg, home.alt_amsl_m)
    p_ned[2] = -(estimate.alt_m - home.alt_amsl_m)
    airspeed = float(estimate.airspeed_m_s)
    scale = float(estimate.airspeed_scale)
    if (measured_airspeed_m_s is not None and math.isfinite(measured_airspeed_m_s)
            and math.isfinite(scale) and 0.5 <= scale <= 1.5):
        airspeed = measured_airspeed_m_s / scale
    v_ned = np.asarray(estimate.v_ned, float)
    wind = np.asarray(estimate.wind_ne, float)
    return NavState(
        p_ned=p_ned, v_ned=v_ned, airspeed=airspeed,
        course=math.atan2(v_ned[1], v_ned[0]), heading=float(estimate.psi),
        roll=float(estimate.phi), pitch=float(estimate.theta),
        wind_ned=np.array([wind[0], wind[1], 0.0]), time_s=float(estimate.time_s),
    )


def guidance_step(state: StackState, nav: NavState, plan: MissionPlan,
                  guidance_gains: GuidanceGains, control_gains: ControlGains, dt_s: float
                  ) -> tuple[StackState, GuidanceOutput]:
    """Manager, follower and outer loops for one cycle of ``dt_s`` seconds."""
    manager, path = manage(state.manager, nav.p_ned, plan, nav.time_s)
    command = follow(path, nav, guidance_gains)
    controller, setpoint = controller_step(state.controller, ControllerInputs(command, nav),
                                           control_gains, dt_s)
    output = GuidanceOutput(setpoint, command, path, cross_track_error(path, nav.p_ned))
    return StackState(manager, controller), output


# ------------------------------------------------------------- the cycle's fast path

#: The EKF state vector's parts a cycle reads (:mod:`companiond.estimation.ekf`'s layout).
_P, _V, _Q, _W, _K, _G = ekf.P_, ekf.V_, ekf.Q_, ekf.W_, ekf.K_, ekf.G_
_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared of WGS-84
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class CycleEstimate:
    """The fields of :class:`~companiond.estimation.NavEstimate` a control cycle reads,
    as Python floats and tuples (same names, units and values; NaN before initialisation).

    Made by :func:`cycle_estimate`; ``p_ned`` is about the EKF's origin, as in
    ``NavEstimate``.
    """

    time_s: float
    health: Health
    reason: str
    p_ned: tuple[float, float, float]  # from the EKF's NED origin [m]
    v_ned: tuple[float, float, float]  # [m/s]
    alt_m: float  # AMSL [m]
    phi: float  # roll [rad]
    theta: float  # pitch [rad]
    psi: float  # yaw [rad]
    wind_ne: tuple[float, float]  # steady wind [m/s]
    airspeed_m_s: float  # true airspeed |v_ned - wind - gust| [m/s]
    airspeed_scale: float  # pitot reading over true airspeed [-]


@lru_cache(maxsize=8)
def _ecef_map(ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float
              ) -> tuple[float, ...]:
    """``(x0, y0, z0, sl, cl, so, co)``: the ECEF origin [m] of a NED frame and the sines
    and cosines of its latitude and longitude (the first half of
    :func:`~companiond.model.frames.geodetic_from_ned`, once per origin)."""
    lat0, lon0 = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    N0 = WGS84_A / math.sqrt(1.0 - _E2 * sl * sl)
    return ((N0 + ref_alt_m) * cl * co, (N0 + ref_alt_m) * cl * so,
            (N0 * (1.0 - _E2) + ref_alt_m) * sl, sl, cl, so, co)


def _geodetic_altitude(n: float, e: float, d: float, ref: tuple[float, ...]) -> float:
    """Height above the ellipsoid [m] of the NED point ``(n, e, d)`` about ``ref``
    (:func:`_ecef_map`): :func:`~companiond.model.frames.geodetic_from_ned`'s altitude,
    the same iteration (five rounds on the latitude) in scalar ``math``."""
    x0, y0, z0, sl, cl, so, co = ref
    x = x0 - sl * co * n - so * e - cl * co * d
    y = y0 - sl * so * n + co * e - cl * so * d
    z = z0 + cl * n - sl * d
    rho = math.hypot(x, y)
    lat = math.atan2(z, rho * (1.0 - _E2))
    for _ in range(5):
        s = math.sin(lat)
        N = WGS84_A / math.sqrt(1.0 - _E2 * s * s)
        alt = rho / math.cos(lat) - N
        lat = math.atan2(z, rho * (1.0 - _E2 * N / (N + alt)))
    s = math.sin(lat)
    return rho / math.cos(lat) - WGS84_A / math.sqrt(1.0 - _E2 * s * s)


def cycle_estimate(state: EstimatorState) -> CycleEstimate:
    """What a control cycle reads of ``state``: :func:`~companiond.estimation.estimate`'s
    formulas on the EKF's state vector, in scalar ``math`` (no latitude and longitude, no
    biases or covariance). ~15 times cheaper than ``estimate``.

    Euler angles: 3-2-1 from the scalar-first quaternion (B&M eq. B.2, as
    :func:`~companiond.model.frames.euler_from_quaternion`). Airspeed: ``|v_ned - [w_n,
    w_e, 0] - R [u_g, v_g, 0]|`` (:func:`companiond.estimation.ekf.air_velocity_ned`, with
    the first two columns of ``R`` of B&M eq. B.6).
    """
    x = state.x
    if x is None:
        nan = math.nan
        return CycleEstimate(state.time_s, state.health, state.reason, _NAN3, _NAN3, nan, nan,
                             nan, nan, (nan, nan), nan, nan)
    values = x.tolist()
    n, e, d = values[_P]
    vn, ve, vd = values[_V]
    e0, e1, e2, e3 = values[_Q]
    wn, we = values[_W]
    gu, gv = values[_G]
    phi = math.atan2(2.0 * (e0 * e1 + e2 * e3), e0 * e0 + e3 * e3 - e1 * e1 - e2 * e2)
    theta = math.asin(min(max(2.0 * (e0 * e2 - e1 * e3), -1.0), 1.0))
    psi = math.atan2(2.0 * (e0 * e3 + e1 * e2), e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3)
    # the gust's NED image R [u_g, v_g, 0]: R's first two columns
    gn = (e0 * e0 + e1 * e1 - e2 * e2 - e3 * e3) * gu + 2.0 * (e1 * e2 - e3 * e0) * gv
    ge = 2.0 * (e1 * e2 + e3 * e0) * gu + (e0 * e0 - e1 * e1 + e2 * e2 - e3 * e3) * gv
    gd = 2.0 * (e1 * e3 - e2 * e0) * gu + 2.0 * (e2 * e3 + e1 * e0) * gv
    un, ue, ud = vn - gn - wn, ve - ge - we, vd - gd
    alt = _geodetic_altitude(n, e, d, _ecef_map(state.ref_lat_deg, state.ref_lon_deg,
                                                state.ref_alt_m))
    return CycleEstimate(state.time_s, state.health, state.reason, (n, e, d), (vn, ve, vd), alt,
                         phi, theta, psi, (wn, we), math.sqrt(un * un + ue * ue + ud * ud),
                         values[_K])


def frame_change(ref: tuple[float, float, float], home: Home) -> tuple[np.ndarray, np.ndarray]:
    """The map ``p_home = A @ p_ref + b`` [m] between the NED frames about two points.

    Both frames are affine maps of ECEF, so the map between them is affine and exact (no
    flat-earth approximation); it is read off :func:`ned_from_geodetic` of
    :func:`geodetic_from_ned` at four points (those conversions' own accuracy, well under
    a millimetre), once per pair of origins. The control cycle then moves the EKF's
    position into the mission's frame with a 3 x 3 product instead of a geodetic round trip.

    Parameters
    ----------
    ref : (lat [deg], lon [deg], alt [m]) of the origin of ``p_ref`` (the EKF's).
    home : the origin of ``p_home``.
    """
    step = 1000.0  # [m]: conditioning of the differences
    basis = np.array([[0.0, 0.0, 0.0], [step, 0.0, 0.0], [0.0, step, 0.0], [0.0, 0.0, step]])
    lat, lon, alt = geodetic_from_ned(basis, *ref)
    q = ned_from_geodetic(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_amsl_m)
    return ((q[1:] - q[0]) / step).T.copy(), q[0].copy()


@dataclass(frozen=True, slots=True)
class NavFrame:
    """The mission's NED frame (about ``home``) seen from the EKF's (about ``ref``): the
    exact affine map :func:`frame_change` as Python floats, for scalar use each cycle.
    Build it with :func:`nav_frame`."""

    ref: tuple[float, float, float]  # the EKF's origin (lat [deg], lon [deg], alt [m])
    home: Home
    A: tuple[tuple[float, float, float], ...]  # rows of A [-]
    b: tuple[float, float, float]  # [m]

    def about_home(self, p_ned: tuple[float, float, float]) -> tuple[float, float, float]:
        """``A p + b``: a position about the EKF's origin, about ``home`` [m, NED]."""
        n, e, d = p_ned
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self.A
        b0, b1, b2 = self.b
        return (a00 * n + a01 * e + a02 * d + b0, a10 * n + a11 * e + a12 * d + b1,
                a20 * n + a21 * e + a22 * d + b2)


def nav_frame(ref: tuple[float, float, float], home: Home) -> NavFrame:
    """The :class:`NavFrame` of the EKF's origin ``ref`` and ``home`` (numpy, once)."""
    A, b = frame_change(ref, home)
    return NavFrame(tuple(float(v) for v in ref), home, tuple(tuple(row) for row in A.tolist()),
                    tuple(b.tolist()))


def nav_from_cycle_estimate(estimate: CycleEstimate, frame: NavFrame,
                            measured_airspeed_m_s: float | None = None) -> NavState | None:
    """:func:`nav_from_estimate` of a :class:`CycleEstimate` in ``frame.home``'s NED frame,
    in scalar math: the same state (the position through ``frame`` rather than through
    latitude and longitude; they agree to well under a millimetre).

    Returns None while the estimate is not usable, and also when its wind or time is not
    finite (which :class:`NavState` would refuse with a ValueError).
    """
    vn, ve, vd = estimate.v_ned
    wn, we = estimate.wind_ne
    airspeed = estimate.airspeed_m_s
    # one sum is finite only if every term is (a NaN or an infinity makes it NaN or inf)
    if not math.isfinite(estimate.alt_m + estimate.phi + estimate.theta + estimate.psi
                         + airspeed + vn + ve + vd + wn + we + estimate.time_s
                         + sum(estimate.p_ned)):
        return None
    n, e, _ = frame.about_home(estimate.p_ned)
    scale = estimate.airspeed_scale
    if (measured_airspeed_m_s is not None and math.isfinite(measured_airspeed_m_s)
            and math.isfinite(scale) and 0.5 <= scale <= 1.5):
        airspeed = measured_airspeed_m_s / scale
    return NavState.from_checked(
        (n, e, -(estimate.alt_m - frame.home.alt_amsl_m)), (vn, ve, vd), airspeed,
        math.atan2(ve, vn), estimate.psi, estimate.phi, estimate.theta, (wn, we, 0.0),
        estimate.time_s)
