"""Identify an airframe's coefficients from a healthy flight: the steps in their order.

``identify_flight(flight, template) -> Identified``: samples outside one steady wind left
out (:func:`~companiond.identify.equation_error.steady_wind_mask`), equation error
(:mod:`companiond.identify.equation_error`), asymmetric control throws where the servo map
is the airframe's, the axial force (propeller and drag polar), then output error on windows
(:mod:`companiond.identify.output_error`), as SIDPAC does (Klein & Morelli, *Aircraft System
Identification*, ch. 5-6 and 11). Pure numpy/scipy on a Flight; the recording is read by
companiond.diagnose.read.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from companiond.identify.coefficients import MAX_REL_SIGMA, apply_changes
from companiond.identify.data import Flight, RecordingUnusable
from companiond.identify.equation_error import (
    ASYM_COST_GAIN,
    AXIAL_MISFIT,
    AXIAL_TERMS,
    axial_fit,
    equation_error,
    remap_deflections,
    slow_rate_hz,
    steady_wind_mask,
    throw_asymmetry,
    with_throw_asymmetry,
)
from companiond.identify.output_error import refine_by_output_error
from companiond.identify.result import Identified
from companiond.identify.wind import steady_wind_ned
from companiond.identify.windows import cut_windows, nominal_params, param_index
from companiond.model.airframe import Airframe

__all__ = ["identify_flight"]


def window_cost(flight: Flight, airframe: Airframe, max_windows: int = 40) -> float:
    """Mean weighted residual of the windowed simulations (diagnose's own measure) of
    ``airframe`` on ``flight``, in the data's wind (the autopilot's estimate or the triangle)."""
    windows = cut_windows(flight, airframe, max_windows=max_windows)
    P = nominal_params(airframe)
    P[param_index("wind_n"):param_index("wind_n") + 3] = steady_wind_ned(flight)
    r = windows.residuals(P[None])
    return float(np.mean(r**2))



def identify_flight(flight: Flight, template: Airframe, source: str = "",
                    refine: bool = True) -> Identified:
    """Identify ``template``'s aerodynamic coefficients from ``flight``.

    Parameters
    ----------
    flight : a healthy flight (companiond.diagnose.read.load_flight), with accelerometer data.
    template : airframe whose mass, inertia, geometry, propulsion and servo map are taken as
        known; its coefficients start the fit and stay where the flight does not resolve them.
    source : name of the recording for the comments.
    refine : refine on windowed simulations (output error) after the equation error.

    Raises
    ------
    RecordingUnusable : too few airborne samples with accelerations.
    """
    template_in = template
    steady, excluded_s = steady_wind_mask(flight)
    if excluded_s > 0.0:
        flight = dataclasses.replace(flight, airborne=flight.airborne & steady)
    values, sigma, r2, held, n, fc, sig = equation_error(flight, template)
    asym, asym_notes = {}, {}
    if slow_rate_hz(flight) >= 8.0 and flight.arrays.input_hold \
            and flight.extra.get("servo_map") is template.servos:
        # the servo map is the airframe's (not the log's SERVOn_* parameters, which a diagnosis
        # would read again instead of the identified endpoints): asymmetric throws can be
        # written into it
        asym, asym_notes = throw_asymmetry(sig, template.aero, held)
    if asym:
        # taken only when the flown windows agree: the remapped equation-error airframe must
        # simulate the flight better than the symmetric one (a |delta| slope can also stand
        # in for a nonlinearity the regression lacks)
        t_a = with_throw_asymmetry(template, asym)
        f_a = dataclasses.replace(flight, arrays=dataclasses.replace(
            flight.arrays, delta_cmd=remap_deflections(flight.arrays.delta_cmd, asym)))
        ee_a = equation_error(f_a, t_a)
        try:
            cost_0 = window_cost(flight, dataclasses.replace(template, aero=dataclasses.replace(
                template.aero, **values)))
            cost_a = window_cost(f_a, dataclasses.replace(t_a, aero=dataclasses.replace(
                t_a.aero, **ee_a[0])))
        except RecordingUnusable:  # no window to check it on: not taken
            cost_0 = cost_a = math.inf
        if cost_a < ASYM_COST_GAIN * cost_0:
            template, flight = t_a, f_a
            values, sigma, r2, held, n, fc, sig = ee_a
            for k in asym:
                asym_notes[k] += f" (windows {cost_0:.4g} -> {cost_a:.4g} x noise)"
        else:
            for k in asym:
                asym_notes[k] = asym_notes[k].replace(", taken", ", not taken: the windows do not "
                                                      f"confirm it ({cost_0:.4g} -> {cost_a:.4g} x noise)")
            asym = {}
    A = template.aero
    airframe = dataclasses.replace(template, aero=dataclasses.replace(A, **values),
                                   name=f"{template.name}-identified")
    method = {"equation_error": f"filtered least squares, {fc:.1f} Hz zero-phase Butterworth; "
                                "Morelli-Klein coloured-residual covariance",
              "output_error": "not run"}
    if excluded_s > 0.0:
        method["excluded_not_steady_wind_s"] = round(excluded_s, 1)
    if asym_notes:
        method["throw_asymmetry"] = asym_notes
    if slow_rate_hz(flight) >= 8.0:
        ax_vals, ax_sig, ax_info = axial_fit(sig, template, airframe)
    else:
        # a slow log (ALFA: attitude 2.6 Hz, servos 4 Hz) keeps the template's propeller, as
        # its output error keeps what equation error did not resolve (measured: the axial fit
        # on the July ALFA flight took the October flight from 75x to 134x the noise)
        ax_vals, ax_sig, ax_info = {}, {}, {"axial_fit": "not run (streams slower than 8 Hz)"}
    if ax_vals and ax_info["axial_fit_rms_N"][0] < AXIAL_MISFIT * template.mass.mass * \
            template.environment.gravity:
        # the template's propeller and polar already explain the axial force: keep them
        ax_info["axial_fit"] = (f"not needed (template's axial misfit {ax_info['axial_fit_rms_N'][0]:.3g} N "
                                f"is under {AXIAL_MISFIT:.0%} of the weight)")
        ax_vals = {}
    method.update(ax_info)
    if ax_vals:
        # a term the axial force does not determine keeps the template's value: an estimate
        # whose uncertainty exceeds MAX_REL_SIGMA of it is not written
        resolved = {k: v for k, v in ax_vals.items()
                    if np.isfinite(ax_sig[k]) and ax_sig[k] <= MAX_REL_SIGMA * max(abs(v), 1e-3)}
        for k, v in ax_vals.items():
            if k not in resolved:
                held[k] = (f"not resolved by the flight: {v:+.4g} +- {ax_sig[k]:.2g} (axial-force "
                           "equation); the template's value is kept")
        ax_vals = resolved
        airframe = apply_changes(airframe, ax_vals)
        for k, v in ax_vals.items():
            values[k], sigma[k] = v, ax_sig[k]
    if refine and values:
        airframe, values, sigma, info = refine_by_output_error(
            flight, template, airframe, values, sigma, held, axial=bool(ax_vals),
            rel_base={k: v for k, v in ax_vals.items() if k in ("propulsion.thrust_gain",
                                                                 "propulsion.speed_gain")})
        method.update(info)
        for k in ("propulsion.thrust_gain", "propulsion.speed_gain"):
            # the output error's propeller gains are relative to the axial fit's: compose them
            if k in values and k in ax_vals:
                values[k] *= ax_vals[k]
                sigma[k] *= ax_vals[k]
                lo, hi = next((lo, hi) for n_, lo, hi in AXIAL_TERMS if n_ == k)
                if min(abs(ax_vals[k] - lo), abs(ax_vals[k] - hi)) < 1e-6 * max(abs(ax_vals[k]), 1.0):
                    # on its physical bound the curvature is no uncertainty: reported as such
                    held[k] = (f"not resolved by the flight: {values.pop(k):+.4g} at its bound "
                               f"[{lo:g}, {hi:g}] (axial-force equation); the value is written")
                    sigma.pop(k)
    for k in values:
        held.pop(k, None)
    for surface, (a, sd, _) in asym.items():
        values[f"servos.{surface}.asymmetry"], sigma[f"servos.{surface}.asymmetry"] = a, sd
    if "identified_window_cost" not in method:
        # no output error to compare them on its windows (with its wind and pitot gain): the
        # identified airframe's own fit against the template's on diagnose's windows, in the
        # data's wind
        try:
            method["template_window_cost"] = round(window_cost(flight, template_in), 4)
            method["identified_window_cost"] = round(window_cost(flight, airframe), 4)
        except RecordingUnusable:  # no window to compare on
            pass
    return Identified(airframe, values, sigma, r2, n, source or Path(flight.path).name, held, method)
