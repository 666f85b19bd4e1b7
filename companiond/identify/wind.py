"""The data's own wind: the autopilot's estimate, else the wind triangle.

Both are evidence, never truth (recording.md): the identification starts its air-relative
velocities from it, and the diagnosis checks a fitted wind against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companiond.identify.data import Flight

__all__ = ["WindEvidence", "local_wind_ned", "steady_wind_ned", "wind_evidence", "wind_series",
           "wind_triangle"]


@dataclass(frozen=True, slots=True)
class WindEvidence:
    """A steady wind read from the recording itself."""

    wind_ned: np.ndarray  # (3,) [m/s, NED], the air mass's velocity over ground
    source: str  # which evidence: "the autopilot's WIND estimate" or the wind triangle


def wind_triangle(flight: Flight) -> np.ndarray | None:
    """``(K, 3)`` the horizontal wind at every sample: ground velocity minus the measured
    airspeed along the heading [m/s, NED]; NaN where the airspeed is missing; None without a
    working pitot. The vertical part is 0: without an alpha vane the body axis is not the
    velocity vector, and the difference is the angle of attack, not wind."""
    if not flight.pitot_ok:
        return None
    a = flight.arrays
    _phi, th, psi = a.euler.T
    d = np.column_stack([np.cos(th) * np.cos(psi), np.cos(th) * np.sin(psi), np.zeros_like(th)])
    w = a.v_ned - a.Va[:, None] * d
    w[:, 2] = 0.0
    w[~np.isfinite(a.Va)] = np.nan
    return w


def wind_series(flight: Flight) -> tuple[np.ndarray, str] | None:
    """``(K, 3)`` the recording's own wind at every sample and its source: the autopilot's
    WIND estimate where the recording has one, else the wind triangle; NaN where neither
    says; None when the recording has neither."""
    if flight.wind_autopilot is not None and np.any(np.all(np.isfinite(flight.wind_autopilot), axis=1)):
        return np.asarray(flight.wind_autopilot, float), "the autopilot's WIND estimate"
    tri = wind_triangle(flight)
    if tri is None:
        return None
    return tri, "the wind triangle (ground velocity minus airspeed along the heading)"


def local_wind_ned(flight: Flight, span_s: float) -> np.ndarray:
    """``(K, 3)`` the recording's own wind (:func:`wind_series`) as the running median over
    ``span_s`` of the airborne samples: a wind that changes part-way is followed from the
    change on (a median over a span follows a step once more than half of it lies past the
    step), while gusts shorter than the span and the triangle's heading-dependent errors
    (sideslip, the pitot's calibration) of a turning flight are averaged out. Where a span
    holds no evidence, :func:`steady_wind_ned`."""
    steady = steady_wind_ned(flight)
    K = flight.arrays.time_s.size
    series = wind_series(flight)
    if series is None:
        return np.tile(steady, (K, 1))
    w, _source = series
    t = flight.arrays.time_s
    ok = flight.airborne & np.all(np.isfinite(w), axis=1)
    if not ok.any():
        return np.tile(steady, (K, 1))
    step = max(0.1 * span_s, flight.arrays.dt)
    centres = np.arange(t[0], t[-1] + step, step)
    half = 0.5 * span_s
    lo = np.searchsorted(t, centres - half)
    hi = np.searchsorted(t, centres + half)
    med = np.full((centres.size, 3), np.nan)
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        sel = ok[a:b]
        if np.count_nonzero(sel) > 10:
            med[i] = np.median(w[a:b][sel], axis=0)
    have = np.all(np.isfinite(med), axis=1)
    if not have.any():
        return np.tile(steady, (K, 1))
    out = np.column_stack([np.interp(t, centres[have], med[have, j]) for j in range(3)])
    out[:, 2] = steady[2]
    return out


def wind_evidence(flight: Flight, select: np.ndarray | None = None) -> WindEvidence | None:
    """The recording's own steady wind over the airborne samples (and ``select``, a ``(K,)``
    mask, when given): the median of the autopilot's WIND estimate, else of the wind
    triangle (:func:`wind_triangle`); None when the recording has neither."""
    use = flight.airborne if select is None else flight.airborne & select
    if flight.wind_autopilot is not None:
        w = flight.wind_autopilot[use]
        w = w[np.all(np.isfinite(w), axis=1)]
        if w.size:
            return WindEvidence(np.median(w, axis=0), "the autopilot's WIND estimate")
    tri = wind_triangle(flight)
    if tri is not None:
        w = tri[use]
        w = w[np.all(np.isfinite(w), axis=1)]
        if w.size:
            return WindEvidence(np.median(w, axis=0),
                                "the wind triangle (ground velocity minus airspeed along the heading)")
    return None


def steady_wind_ned(flight: Flight) -> np.ndarray:
    """``(3,)`` :func:`wind_evidence`'s wind, or still air when the recording has none [m/s]."""
    ev = wind_evidence(flight)
    return np.zeros(3) if ev is None else np.asarray(ev.wind_ned, float)
