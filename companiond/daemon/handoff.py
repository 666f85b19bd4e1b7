"""The handoff: where ArduPlane flies when the companion's attitude setpoints stop.

Theory of operation
-------------------
In the attitude tier ArduPlane holds each SET_ATTITUDE_TARGET for GUIDED_TIMEOUT (3 s by
default) after the last one, then GUIDED goes back to its own navigation: L1 flies straight
at the *guided point* and loiters about it, at the guided point's altitude, TECS holding
the DO_CHANGE_SPEED airspeed (docs/arduplane.md, ArduPlane/mode_guided.cpp). Left alone,
the guided point is where GUIDED was entered, which after a few minutes of the companion's
mission is somewhere behind the aircraft: the reversion is a hard turn back to it (58 deg
of bank at full throttle, measured on the real firmware). Whatever ends the companion's
commands (a crash, ``kill -9``, a stand-down, a lost link) ends them without warning, so the
point must be right at every moment, before it is needed.

The rule, measured on the firmware (docs/arduplane.md, "The handoff, measured"):

1. While engaged in the attitude tier, every :attr:`HandoffParams.period_s` the guided
   point is moved (DO_REPOSITION, param2 = 0: stay in GUIDED, no mode change) to
   ``P = F + D u(chi_F)``: ``F`` and ``chi_F`` are the position and course the aircraft
   reaches at the end of GUIDED_TIMEOUT if it holds the last command (a coordinated turn at
   the commanded bank, the air-relative circle drifting with the wind), ``u`` the unit
   vector of that course and ``D`` the ground distance it covers in
   :attr:`HandoffParams.ahead_s`; at the commanded altitude.
2. DO_CHANGE_SPEED carries the airspeed the aircraft flies by its own pitot (VFR_HUD,
   smoothed over :attr:`HandoffParams.airspeed_tau_s`) whenever it moves by
   :attr:`HandoffParams.airspeed_step_m_s`, so that TECS takes over with no speed error:
   it then holds the speed and height it finds instead of trading one for the other (a
   0.9 m/s difference between the commanded airspeed and ArduPlane's reading gave a
   25-point throttle step and a 3.5 m dive, measured).
3. At a stand-down with the vehicle still in GUIDED (an operator's disengage, a health
   stand-down, SIGTERM) the daemon sends one last point from the last setpoint it sent,
   so the point is exact rather than up to ``period_s`` old. After a mode change nothing
   is sent (the pilot's mode owns the aircraft), nor over a lost link.

The reversion is then a continuation: the held command for GUIDED_TIMEOUT, a roll-out onto
the straight line to ``P`` (L1 heads straight for a new guided point), at the commanded
altitude and the airspeed flown. ``P`` is reached ``ahead_s`` seconds after the timeout, and there
ArduPlane captures its own loiter (WP_LOITER_RAD) as after any "fly to here": whoever takes
over has that long.

Pure: numbers in, a point out; the daemon sends it (off the control cycle's path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companiond.core.constants import GRAVITY
from companiond.core.frames import geodetic_from_ned
from companiond.core.navigation import NavState
from companiond.core.setpoints import GuidanceCommand
from companiond.stack import Home

__all__ = ["GuidedPoint", "HandoffOrder", "HandoffParams", "handoff_point", "hold_end",
           "smoothed_airspeed", "speed_due"]

#: Below this heading rate the held turn is a straight line (a 100 km circle at 22 m/s) [rad/s].
_STRAIGHT_RATE_RAD_S = 2.0e-4
#: Slowest air-relative speed the turn's radius is computed with [m/s].
_MIN_SPEED_M_S = 1.0


@dataclass(frozen=True, slots=True)
class HandoffParams:
    """The handoff rule's numbers.

    Attributes
    ----------
    hold_s : float
        How long ArduPlane holds the last setpoint (its GUIDED_TIMEOUT) [s].
    ahead_s : float
        How far beyond the end of the hold the guided point lies, in flight time [s];
        0 turns the rule off (ArduPlane keeps its own guided point).
    period_s : float
        How often the guided point is moved while engaged [s, vehicle time].
    airspeed_step_m_s : float
        An airspeed change at least this large is sent again [m/s].
    airspeed_tau_s : float
        Time constant of the airspeed reading's smoothing [s]: a gust moves the reading a
        metre a second for a moment, and each DO_CHANGE_SPEED is a STATUSTEXT on the
        pilot's ground station ("Set airspeed").
    """

    hold_s: float = 3.0
    ahead_s: float = 30.0
    period_s: float = 0.5
    airspeed_step_m_s: float = 0.3
    airspeed_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("hold_s", "ahead_s", "period_s", "airspeed_step_m_s", "airspeed_tau_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HandoffParams.{name} must be finite and >= 0, got {value!r}")
        if self.period_s <= 0.0:
            raise ValueError(f"HandoffParams.period_s must be > 0, got {self.period_s!r}")

    @property
    def enabled(self) -> bool:
        return self.ahead_s > 0.0


@dataclass(frozen=True, slots=True)
class GuidedPoint:
    """Where ArduPlane's GUIDED is to fly: DO_REPOSITION's point (MAV_FRAME_GLOBAL)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float  # [m]
    north_m: float  # the same point about the mission's home [m]
    east_m: float
    course_rad: float  # the course the aircraft has at the end of the hold [rad]

    @property
    def finite(self) -> bool:
        """Every number finite (a NaN in the estimate gives a NaN point: never sent)."""
        return all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.alt_amsl_m,
                                              self.north_m, self.east_m, self.course_rad))


@dataclass(frozen=True, slots=True)
class HandoffOrder:
    """What the daemon sends for one handoff: the point, the airspeed, of which engagement;
    ``final`` for the one sent at a stand-down (sent even though no longer engaged)."""

    engagement: int
    point: GuidedPoint
    airspeed_m_s: float  # [m/s]
    final: bool = False


def hold_end(p_ne, v_ne, wind_ne, roll_rad: float, airspeed_m_s: float, hold_s: float
             ) -> tuple[float, float, float, float]:
    """Where a coordinated turn at ``roll_rad`` held for ``hold_s`` ends, in wind.

    The air-relative velocity turns at ``psi_dot = g tan(phi) / Va`` (B&M eq. 9.10, the
    coordinated turn) on a circle of radius ``Va_h / psi_dot`` (``Va_h`` its horizontal
    part), and the circle drifts with the wind: ``p(T) = p + Va_h / psi_dot (sin psi_T -
    sin psi, cos psi - cos psi_T) + w T``.

    Parameters
    ----------
    p_ne, v_ne, wind_ne : position [m], ground velocity [m/s] and wind [m/s], north/east.
    roll_rad : the bank held [rad]; airspeed_m_s : ``Va`` [m/s]; hold_s : ``T`` [s].

    Returns
    -------
    ``(north_m, east_m, course_rad, ground_speed_m_s)`` at the end of the hold.
    """
    wn, we = float(wind_ne[0]), float(wind_ne[1])
    an, ae = float(v_ne[0]) - wn, float(v_ne[1]) - we  # air-relative velocity
    va_h = max(math.hypot(an, ae), _MIN_SPEED_M_S)
    psi = math.atan2(ae, an)
    rate = GRAVITY * math.tan(roll_rad) / max(airspeed_m_s, _MIN_SPEED_M_S)
    if abs(rate) < _STRAIGHT_RATE_RAD_S:
        psi_t = psi
        dn, de = va_h * hold_s * math.cos(psi), va_h * hold_s * math.sin(psi)
    else:
        psi_t = psi + rate * hold_s
        r = va_h / rate  # signed radius: negative for a left turn
        dn = r * (math.sin(psi_t) - math.sin(psi))
        de = r * (math.cos(psi) - math.cos(psi_t))
    gn, ge = va_h * math.cos(psi_t) + wn, va_h * math.sin(psi_t) + we  # ground velocity at T
    return (float(p_ne[0]) + dn + wn * hold_s, float(p_ne[1]) + de + we * hold_s,
            math.atan2(ge, gn), math.hypot(gn, ge))


def handoff_point(nav: NavState, roll_rad: float, command: GuidanceCommand, home: Home,
                  params: HandoffParams) -> GuidedPoint:
    """The guided point of the rule (module docstring) for this cycle.

    Parameters
    ----------
    nav : the cycle's navigation state (position about ``home``, ground velocity, wind).
    roll_rad : the bank of the setpoint just sent [rad] (what ArduPlane will hold).
    command : the cycle's guidance command: its altitude (height above ``home``) [m] is the
        point's, its airspeed [m/s] the turn's.
    home : the mission's home (the frame of ``nav.p_ned``).
    """
    north, east, course, ground_speed = hold_end(
        nav.p_ned, nav.v_ned, nav.wind_ned, roll_rad, command.airspeed_m_s, params.hold_s)
    distance = ground_speed * params.ahead_s
    pn, pe = north + distance * math.cos(course), east + distance * math.sin(course)
    alt_amsl = home.alt_amsl_m + command.altitude_m
    lat, lon, _ = geodetic_from_ned((pn, pe, 0.0), home.lat_deg, home.lon_deg, home.alt_amsl_m)
    return GuidedPoint(lat, lon, alt_amsl, pn, pe, course)


def smoothed_airspeed(previous_m_s: float | None, reading_m_s: float, dt_s: float,
                      params: HandoffParams) -> float:
    """The airspeed reading through a first-order low-pass (``airspeed_tau_s``) over a step
    of ``dt_s``; the reading itself to start with."""
    if previous_m_s is None or params.airspeed_tau_s <= 0.0:
        return float(reading_m_s)
    alpha = min(max(dt_s, 0.0) / params.airspeed_tau_s, 1.0)
    return float(previous_m_s + alpha * (reading_m_s - previous_m_s))


def speed_due(sent_m_s: float | None, wanted_m_s: float, params: HandoffParams) -> bool:
    """Whether DO_CHANGE_SPEED must carry ``wanted_m_s`` (none sent yet in this GUIDED
    session, or the commanded airspeed moved by a step)."""
    return sent_m_s is None or abs(wanted_m_s - sent_m_s) >= params.airspeed_step_m_s
