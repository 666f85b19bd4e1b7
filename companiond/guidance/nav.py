"""The navigation state guidance and control read (the daemon converts the EKF output to it).

Frames: NED about the mission's home (the NED origin), so ``-p_ned[2]`` is the height above
home [m]. Course ``chi`` is the direction of the ground velocity, heading ``psi`` the direction
of the body x axis; in wind they differ by the crab angle (the wind triangle, B&M ch. 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["NavState"]


def _vector3(value, name: str) -> np.ndarray:
    vector = np.array(value, dtype=float).reshape(-1)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"NavState.{name} must be 3 finite numbers, got {value!r}")
    return vector


@dataclass(frozen=True, slots=True)
class NavState:
    """Estimated state of the aircraft, as guidance and the outer loops see it.

    Attributes
    ----------
    p_ned : ndarray (3,)
        Position about home, NED [m].
    v_ned : ndarray (3,)
        Ground velocity, NED [m/s].
    airspeed : float
        True airspeed ``Va`` [m/s].
    course : float
        Course over ground ``chi`` [rad], from north, clockwise.
    heading : float
        Heading (yaw) ``psi`` [rad].
    roll, pitch : float
        Euler roll ``phi`` and pitch ``theta`` (3-2-1) [rad].
    wind_ned : ndarray (3,)
        Wind estimate, the velocity of the air over the ground, NED [m/s].
    time_s : float
        Time of the estimate on the vehicle's monotonic clock [s].
    """

    p_ned: np.ndarray
    v_ned: np.ndarray
    airspeed: float
    course: float
    heading: float
    roll: float
    pitch: float
    wind_ned: np.ndarray
    time_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_ned", _vector3(self.p_ned, "p_ned"))
        object.__setattr__(self, "v_ned", _vector3(self.v_ned, "v_ned"))
        object.__setattr__(self, "wind_ned", _vector3(self.wind_ned, "wind_ned"))
        for name in ("airspeed", "course", "heading", "roll", "pitch", "time_s"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"NavState.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def from_checked(cls, p_ned: tuple[float, float, float], v_ned: tuple[float, float, float],
                     airspeed: float, course: float, heading: float, roll: float, pitch: float,
                     wind_ned: tuple[float, float, float], time_s: float) -> NavState:
        """A state from Python floats the caller has already checked to be finite.

        The control cycle's fast path (:func:`companiond.onboard.nav_from_cycle_estimate`):
        the same object the validating constructor builds, without its dozen numpy calls
        (about 20 us a cycle, several times that on a cold cache). Passing a non-finite or
        non-float value here is a bug in the caller; nothing checks it.
        """
        nav = object.__new__(cls)
        put = object.__setattr__
        put(nav, "p_ned", np.array(p_ned))
        put(nav, "v_ned", np.array(v_ned))
        put(nav, "airspeed", airspeed)
        put(nav, "course", course)
        put(nav, "heading", heading)
        put(nav, "roll", roll)
        put(nav, "pitch", pitch)
        put(nav, "wind_ned", np.array(wind_ned))
        put(nav, "time_s", time_s)
        return nav

    @property
    def ground_speed(self) -> float:
        """Horizontal ground speed ``Vg`` [m/s]."""
        return math.hypot(self.v_ned[0], self.v_ned[1])

    @property
    def altitude(self) -> float:
        """Height above home ``h = -p_d`` [m]."""
        return -float(self.p_ned[2])

    @classmethod
    def from_air_relative(
        cls,
        p_ned,
        airspeed: float,
        heading: float,
        wind_ned,
        *,
        flight_path_angle: float = 0.0,
        roll: float = 0.0,
        pitch: float = 0.0,
        time_s: float = 0.0,
    ) -> NavState:
        """Build a state from the air-relative motion and the wind (the wind triangle).

        ``v_ned = Va [cos psi cos gamma_a, sin psi cos gamma_a, -sin gamma_a] + wind_ned``
        (the wind triangle of B&M ch. 2, zero sideslip), and the course is that of ``v_ned``.
        """
        wind = _vector3(wind_ned, "wind_ned")
        cg = math.cos(flight_path_angle)
        v_air = airspeed * np.array(
            [math.cos(heading) * cg, math.sin(heading) * cg, -math.sin(flight_path_angle)]
        )
        v_ned = v_air + wind
        course = math.atan2(v_ned[1], v_ned[0])
        return cls(p_ned, v_ned, airspeed, course, heading, roll, pitch, wind, time_s)
