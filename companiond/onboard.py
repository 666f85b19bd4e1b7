"""One control cycle of the onboard stack, as the block diagram reads (pure).

::

    nav -> path manager -> path follower -> outer loops -> attitude setpoint

The daemon, ``replay`` and the closed-loop proofs all call :func:`guidance_step`, so the
chain that flies the aircraft is the chain that is tested. The estimator runs per sample
ahead of it (:func:`companiond.estimation.step`); :func:`nav_from_estimate` is the seam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companiond.control.autopilot import ControllerInputs, ControllerState
from companiond.control.autopilot import step as controller_step
from companiond.control.gains import ControlGains
from companiond.control.setpoints import AttitudeSetpoint
from companiond.guidance.follower import GuidanceCommand, GuidanceGains, follow
from companiond.guidance.manager import ManagerState, MissionPlan, cross_track_error, manage
from companiond.guidance.mission import Home
from companiond.guidance.nav import NavState
from companiond.model.frames import ned_from_geodetic

__all__ = ["GuidanceOutput", "StackState", "guidance_step", "nav_from_estimate"]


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


def nav_from_estimate(estimate, home: Home, measured_airspeed_m_s: float | None = None,
                      p_ned: np.ndarray | None = None) -> NavState | None:
    """The guidance view of an EKF estimate, in the mission's NED frame (about ``home``).

    Parameters
    ----------
    measured_airspeed_m_s : the latest pitot reading [m/s], when the pitot is alive. The
        outer loops fly it divided by the EKF's pitot scale: unlike the estimate
        ``|v_ned - wind - gust|``, it sees the gusts as the pitot does. None uses the
        estimate (a dead or missing pitot).
    p_ned : ``ned_from_geodetic`` of the estimate about ``home`` [m], when the caller has
        it already (the daemon's gates need the same conversion each cycle); its down
        component is replaced by the height below. None computes it.

    Returns None while the estimate is not usable (not initialised, or not finite). Height
    is ``alt - home alt`` as ArduPilot means height above home (not the ellipsoid's local
    vertical, which drifts from it by ~2 m at 5 km).
    """
    values = (estimate.lat_deg, estimate.lon_deg, estimate.alt_m, estimate.phi, estimate.theta,
              estimate.psi, estimate.airspeed_m_s)
    if not all(math.isfinite(v) for v in values) or not np.all(np.isfinite(estimate.v_ned)):
        return None
    if p_ned is None:
        p_ned = ned_from_geodetic(estimate.lat_deg, estimate.lon_deg, estimate.alt_m,
                                  home.lat_deg, home.lon_deg, home.alt_amsl_m)
    else:
        p_ned = np.array(p_ned, float)  # a copy: the caller's stays as it was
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
