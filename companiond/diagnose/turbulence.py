"""The stochastic effect: turbulence, from gusts reconstructed out of the recording itself.

Theory of operation
-------------------
Gusts are random: a windowed simulation of the nominal model cannot reproduce them, and
fitting deterministic effects to their traces finds effects that are not there (a window
started from a gust-disturbed state is predicted best by a model with more damping than the
aircraft has). So the gusts are reconstructed from the recording and flown as a measured
input of the windows (the dynamics' ``gust_b``), and turbulence is the claim that this input
explains the windows, by the decision rule (rule.py):

- **along the body x axis, from the pitot** (independent of the aerodynamic model): the
  kinematic air velocity ``R^T (v_ned - w)`` along x minus the measured airspeed. The steady
  wind, the pitot's scale and offset are taken out by a local regression in sliding stretches
  of :data:`LOCAL_S` (on the heading's direction cosines, the kinematic airspeed and a
  constant), so a wind that changes part-way or a pitot that drifts is not taken for gusts;
  the air velocity of every component is taken against the recording's own wind followed
  over the same stretches (identify.wind.local_wind_ned), so that a wind switched on
  part-way is left to the catalog's wind with an onset;
- **along body y and z, from the side force and the lift** (the accelerometers against the
  airframe's own coefficients at the kinematic sideslip and angle of attack): ``beta_air -
  beta_kin = -v_g / Va``, ``alpha_air - alpha_kin = -w_g / Va``, their means taken out (a
  constant is a trim error); the slow part stays, it is what moves the flight path.

The three components are flown with one fitted scale and the rule weighs it; the pitot's
reconstruction is low-passed at :data:`GUST_BAND_HZ` (the gusts' energy lies far below it,
the pitot's noise is broadband), the accelerometers' ones keep the equation error's band,
since the angular rates respond to gusts up to the short period. A lift or side-force error
of the airframe reconstructs as a "gust" that explains the windows too, so the evidence
check ``gusts_in_the_air`` (checks.py) asks that the pitot, which no aerodynamic model
error can fool, sees the longitudinal gusts at least as strongly as Dryden turbulence has
them beside the vertical ones. When claimed, the gusts are flown for the rest of the
diagnosis, so that the catalog is searched on top of the turbulence; an onset is kept when
it pays (select.py). The finding
reports the intensities of the reconstructed gusts, their white noise taken out (the
longitudinal one from one regression on the steady wind over the whole flight, which keeps
the gusts' slow part): ``sigma``
is the longitudinal intensity ``sigma_u`` (the component the pitot measures), ``sigma_w``
the vertical one (the project's plant specifies its turbulence by ``sigma_w``, MIL-F-8785C
relating the two by the height above ground, docs/effects.md).

Without a working pitot and accelerometers the recording cannot show turbulence and the test
is not made. Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import butter, sosfiltfilt

from companiond.core.frames import R_ned_b_from_euler
from companiond.diagnose.catalog import CatalogEntry, Param
from companiond.diagnose.checks import Context, Verdict, run_checks
from companiond.diagnose.fit import Candidate, Model, fit_candidate, refine_onset
from companiond.diagnose.rule import Rule, Test, wald
from companiond.diagnose.select import with_onset_if_it_pays
from companiond.identify.data import Flight
from companiond.identify.equation_error import equation_error_data
from companiond.identify.wind import local_wind_ned, steady_wind_ned
from companiond.identify.windows import Windows, first_order_lag
from companiond.model.airframe import Airframe

__all__ = ["LOCAL_S", "TURBULENCE", "Gusts", "Turbulence", "reconstruct_gusts", "turbulence"]

#: Length of the stretches of the local regression that separates gusts from the steady wind
#: and the pitot's calibration [s]: a turning flight sees every heading in it; gusts of the
#: Dryden length scales at UAV speeds (L_u / Va of a few seconds) pass.
LOCAL_S = 40.0
#: The pitot's reconstructed gust is low-passed here [Hz]: Dryden gusts at UAV speeds have
#: their energy below Va / L (~0.1 rad/s); the pitot's noise is broadband.
GUST_BAND_HZ = 1.0
#: The catalog's turbulence as a fit entry: the scale of the reconstructed gusts flown.
TURBULENCE = CatalogEntry("turbulence", None, (
    Param("gust_scale", "gust_scale", 0.05, 0.0, 1.5, "-", 0.0, negligible=0.25),),
    "the reconstructed gusts are flown with a scale between 0 (none) and 1.5 (the reconstruction "
    "can only have lost intensity to its filtering, not gained much); flown at a quarter of their "
    "size or less they are the reconstruction's noise, not air")


@dataclass(frozen=True, slots=True)
class Gusts:
    """Gusts reconstructed from a recording.

    Attributes
    ----------
    gust_b : ``(K, 3)`` [m/s, body axes], 0 where not reconstructed.
    sigma_u, sigma_v, sigma_w : RMS intensity of each component over the airborne samples,
        the reconstruction's white noise taken out [m/s]; None where not reconstructed.
    """

    gust_b: np.ndarray
    sigma_u: float | None
    sigma_v: float | None
    sigma_w: float | None


@dataclass(frozen=True, slots=True)
class Turbulence:
    """The turbulence hypothesis weighed: the pitot gust's test and, claimed or not, the
    candidate flown with all components."""

    gusts: Gusts
    test: Test
    candidate: Candidate
    windows: Windows  # the windows with the gusts as input
    outcomes: tuple = ()  # the evidence checks' (checks.py)

    @property
    def claimed(self) -> bool:
        return self.test.rejects and all(o.verdict is Verdict.PASS for o in self.outcomes)


def _noise(y: np.ndarray) -> float:
    """White-noise standard deviation from third differences (robust)."""
    y = y[np.isfinite(y)]
    if y.size < 10:
        return 0.0
    d3 = np.diff(y, 3)
    return float(1.4826 * np.median(np.abs(d3 - np.median(d3))) / math.sqrt(20.0))


def _low_pass(g: np.ndarray, dt: float) -> np.ndarray:
    """``g`` low-passed at :data:`GUST_BAND_HZ` (zero phase) over each finite stretch."""
    out = np.full(g.size, np.nan)
    fc = min(GUST_BAND_HZ, 0.4 / dt)
    sos = butter(2, fc * 2.0 * dt, output="sos")
    ok = np.isfinite(g)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a > 20:
            out[a:b] = sosfiltfilt(sos, g[a:b])
    return out


def _local_residual(y: np.ndarray, X: np.ndarray, ok: np.ndarray, n: int) -> np.ndarray:
    """``y`` minus its least-squares fit on ``X``, fitted in overlapping stretches of ``n``
    samples (each sample takes the stretch centred nearest to it); NaN outside ``ok``."""
    out = np.full(y.size, np.nan)
    idx = np.flatnonzero(ok)
    if idx.size < X.shape[1] + 10:
        return out
    half = n // 2
    centres = np.arange(idx[0] + half // 2, idx[-1] + 1, max(half // 2, 1))
    best = np.full(y.size, np.inf)
    for c in centres:
        sel = ok.copy()
        sel[: max(c - half, 0)] = False
        sel[c + half:] = False
        if np.count_nonzero(sel) < max(X.shape[1] * 20, n // 4):
            continue
        coef, *_ = np.linalg.lstsq(X[sel], y[sel], rcond=None)
        dist = np.abs(np.arange(y.size) - c)
        take = sel & (dist < best)
        out[take] = (y - X @ coef)[take]
        best[take] = dist[take]
    return out


def reconstruct_gusts(flight: Flight, airframe: Airframe) -> Gusts | None:
    """The gusts of ``flight`` (module docstring); None without a pitot or accelerometers."""
    a = flight.arrays
    if not flight.pitot_ok or not np.any(np.isfinite(a.accel_b[flight.airborne])):
        return None
    dt = a.dt
    n = max(round(LOCAL_S / dt), 20)
    # the recording's own wind followed over the stretches: a wind that changes part-way is
    # the catalog's (a wind with an onset), not a gust
    wind = local_wind_ned(flight, LOCAL_S)
    R = R_ned_b_from_euler(*a.euler.T)
    v_air = np.einsum("kji,kj->ki", R, a.v_ned - wind)
    u_kin = _pitot_filtered(v_air[:, 0], a)
    Va_kin = np.linalg.norm(v_air, axis=1)
    ok = flight.airborne & np.isfinite(a.Va) & np.isfinite(u_kin)
    X = np.column_stack([R[:, 0, 0], R[:, 1, 0], Va_kin, np.ones(a.time_s.size)])  # x-axis direction in NED
    y = u_kin - np.nan_to_num(a.Va)
    gx = _local_residual(y, X, ok, n)
    gust = np.zeros((a.time_s.size, 3))
    # the intensity from one regression over the whole flight on the steady wind: the local
    # regression and the wind followed over the stretches also take out the gusts slower than
    # them (the flown input needs that, the intensity not); and without the kinematic
    # airspeed, which moves with the gusts it would take out
    v_steady = np.einsum("kji,kj->ki", R, a.v_ned - steady_wind_ned(flight)[None, :])
    u_steady = _pitot_filtered(v_steady[:, 0], a)
    y_steady = u_steady - np.nan_to_num(a.Va)
    Xg = X[:, [0, 1, 3]]
    coef, *_ = np.linalg.lstsq(Xg[ok], y_steady[ok], rcond=None)
    sig = {"u": _intensity(np.where(ok, y_steady - Xg @ coef, np.nan), ok)}
    gust[:, 0] = np.nan_to_num(_low_pass(gx, dt))
    try:
        d = equation_error_data(flight, airframe, wind)
    except (ValueError, np.linalg.LinAlgError):  # a segment too short to filter
        d = None
    if d is not None and d["t"].size > 100:
        A = airframe.aero
        Va = d["Va"]
        C_L = A.C_L_0 + A.C_L_alpha * d["alpha"] + A.C_L_q * d["qh"] + A.C_L_delta_e * d["de"]
        C_Y = (A.C_Y_0 + A.C_Y_beta * d["beta"] + A.C_Y_p * d["ph"] + A.C_Y_r * d["rh"]
               + A.C_Y_delta_a * d["da"] + A.C_Y_delta_r * d["dr"])
        k = np.clip(np.round((d["t"] - a.time_s[0]) / dt).astype(int), 0, a.time_s.size - 1)
        for j, (meas, model, slope) in ((1, (d["C_Y"], C_Y, A.C_Y_beta)), (2, (d["C_L"], C_L, A.C_L_alpha))):
            if abs(float(slope)) < 1e-6:
                continue
            g = np.full(a.time_s.size, np.nan)
            g[k] = -(meas - model) / float(slope) * Va
            have = np.isfinite(g)
            g[have] -= float(np.mean(g[have]))  # a constant is a trim error (or a steady vertical wind)
            sig["vw"[j - 1]] = _intensity(g, np.isfinite(g))
            gust[:, j] = np.nan_to_num(g)  # already low-passed with the equation error's signals
    return Gusts(gust, sig.get("u"), sig.get("v"), sig.get("w"))


def _pitot_filtered(u: np.ndarray, a) -> np.ndarray:
    """``u`` as the pitot reports it: through the recording's own airspeed filter."""
    return first_order_lag(u, a.dt, a.airspeed_lag_s) if a.airspeed_lag_s > 0.0 else u


def _intensity(g: np.ndarray, ok: np.ndarray) -> float | None:
    y = g[ok & np.isfinite(g)]
    if y.size < 100:
        return None
    return float(math.sqrt(max(float(np.var(y)) - _noise(y) ** 2, 0.0)))


def _flown(windows: Windows, gust_b: np.ndarray, without: str | None = None) -> Windows:
    """``windows`` flying ``gust_b``, compared on every channel but ``without``."""
    f = windows.flight
    out = replace(windows, flight=replace(f, arrays=replace(f.arrays, gust_b=gust_b)))
    if without in out.channels:
        keep = [i for i, c in enumerate(out.channels) if c != without]
        out = replace(out, channels=tuple(out.channels[i] for i in keep), scale=out.scale[keep])
    return out


def turbulence(windows: Windows, airframe: Airframe, model: Model, rule: Rule) -> Turbulence | None:
    """Weigh turbulence on ``windows`` (module docstring); None when it cannot be seen."""
    gusts = reconstruct_gusts(windows.flight, airframe)
    if gusts is None:
        return None
    flown = _flown(windows, gusts.gust_b)
    start = fit_candidate(flown, model, (TURBULENCE,), np.array([1.0]), None, max_nfev=4)
    test = wald(start.evidence, rule.level(False), explains=start.cost < start.cost_before)
    outcomes = run_checks(start, Context(flown, model, rule, gusts=gusts)) if test.rejects else ()
    refused = [o for o in outcomes if o.verdict is Verdict.REFUSE]
    cand = start
    if test.rejects and not refused and flown.starts.size >= 4:
        late = refine_onset(flown, model, replace(start, onset_s=float(flown.window_times[1]),
                                                  slot=model.next_slot))
        cand = with_onset_if_it_pays(start, late, rule)
    return Turbulence(gusts, test, cand, flown, outcomes)
