"""Output error: the airframe's coefficients refined on windowed simulations of the flight.

Theory of operation
-------------------
**2. Output error on windows.** The equation-error estimates (or the template) start a Gauss-Newton
(``least_squares``) fit on the windowed simulations ``diagnose`` scores
(model.simulate_windows: the model core's batch integrator, each candidate an aircraft with
its own coefficients), each window started from the reconstructed state
(:func:`reconstructed_state`; a raw initial sample's noise would act over the whole
window). Free: every coefficient the flight excites, those equation error could not resolve
or separate included (the simulated responses weigh the fast transients the regression
cannot, and a term held at a wrong template value would bias the others), the drag polar (``C_D_p``,
Oswald ``e``) and the propeller (a thrust scale on ``C_T0..C_T2`` and ``V_max``);
nuisance: a horizontal steady wind and the airspeed sensor's scale (neither is written).
The fit starts from the equation error's estimates, or from the template when that flies the
windows better: errors in the regressors can leave the equation error further from the data
than the prior (ArduPlane SITL with its exact template: the reconstructed angle of attack is
5-8 mrad RMS off, from EKF3's attitude and velocity and the WIND estimate, on an airframe
that makes 0.4 m/s^2 of normal acceleration per mrad; equation error gave C_L_alpha 0.4
against 6.9, its windows cost 309x the noise against the template's 41x, and the output
error started there stopped at C_L_alpha 5.2, C_m_q -40, C_L_q 17 on a flat valley; started
from the template, 6.4, -30, not resolved).
Mixed estimation (Klein & Morelli 5.6): the template is a prior of one value's size, its
weight scaled to the residual's level. Output-error uncertainties are sandwich bounds with a
Newey-West estimate of the score covariance within each window (the residuals are
correlated in time and across channels within a window, nearly independent between
windows). A coefficient whose posterior
standard deviation stays above ``MAX_REL_SIGMA`` of its size or above half the prior's is
reported as not identified. The step is kept only when it lowers the output-error cost.

Pure numpy/scipy on a :class:`~companiond.identify.data.Flight`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize

from companiond.identify.coefficients import MAX_REL_SIGMA, SIGN, apply_changes, scale_of, value_of
from companiond.identify.data import Flight
from companiond.identify.equation_error import EQUATIONS, reconstructed_state, slow_rate_hz
from companiond.identify.wind import steady_wind_ned
from companiond.identify.windows import (
    cut_windows,
    effective_tau,
    nominal_params,
    param_index,
    simulate_windows,
)
from companiond.model.airframe import Airframe

__all__ = ["OE_MAX_NFEV", "refine_by_output_error"]

#: Coefficients outside the moment/force equations that output error may also refine
#: (drag polar and propeller), with the prior standard deviation of each relative to the
#: template (mixed estimation; Klein & Morelli 5.6): a different airframe's template is a
#: weak prior, so these are wide.
_OE_EXTRA = (("C_D_p", 0.05), ("geometry.e", 0.5), ("propulsion.thrust_gain", 0.5),
             ("propulsion.speed_gain", 0.5), ("propulsion.V_max", 0.3))
#: Prior standard deviation of an equation coefficient [fraction of max(|template|, floor)].
_PRIOR_REL = 1.0
#: Output-error iterations (function evaluations of least_squares).
OE_MAX_NFEV = 15


def _oe_residuals(problem, airframe: Airframe, names: list[str], X: np.ndarray, nuisance: np.ndarray,
                  starts=None) -> np.ndarray:
    """Weighted window residuals ``(C, W, n, m)`` of ``C`` coefficient vectors ``X`` and
    nuisance vectors ``[wind_n, wind_e, wind_d, pitot_gain]``."""
    starts = problem.starts if starts is None else starts
    C, W = X.shape[0], starts.size
    changes = {k: np.repeat(X[:, i], W) for i, k in enumerate(names)}
    af = apply_changes(airframe, changes) if names else airframe
    P = np.repeat(nominal_params(airframe)[None], C, axis=0)
    P[:, param_index("wind_n"):param_index("wind_n") + 3] = nuisance[:, :3]
    P[:, param_index("pitot_gain")] = nuisance[:, 3]
    with np.errstate(all="ignore"):
        pred, meas = simulate_windows(problem.flight.arrays, starts, problem.n_steps, af, P,
                                      problem.substeps)
    ci = problem.ch_idx
    e = (pred[:, :, 1:, ci] - meas[:, :, 1:, ci]) / problem.scale
    e = np.where(np.isfinite(pred[:, :, 1:, ci]), e, 1e4)
    e = np.where(np.isfinite(meas[:, :, 1:, ci]), e, 0.0)
    return np.clip(e, -1e4, 1e4)


def _oe_covariance(Jm: np.ndarray, f0: np.ndarray, W: int, n: int, m: int,
                   prior_info: np.ndarray | None = None) -> np.ndarray:
    """Output-error parameter variances, robust to coloured and cross-correlated residuals.

    The residuals of one window are correlated in time (Morelli & Klein's coloured
    residuals) and across channels (a bank error is the integral of a roll-rate error); the
    windows restart from the recorded state and are nearly independent of each other. With
    the score series of each window ``g_i = sum_channels J_i e_i`` (time step ``i``), the
    sandwich ``Cov = M^-1 S M^-1``, ``S = sum_w sum_|k|<n (1 - |k|/n) sum_i g_i g_{i-k}^T``
    (Newey-West within each window, Bartlett weights: positive semi-definite, and of full
    rank even when a short flight has fewer windows than parameters, unlike a plain
    cluster-robust sum), ``M = J^T J`` plus the prior's information under mixed estimation.
    Never below the white-residual bound.
    """
    p = Jm.shape[1]
    Jr = Jm.reshape(W, n, m, p)
    fr = f0.reshape(W, n, m)
    M = Jm.T @ Jm
    if prior_info is not None:
        M = M + np.diag(prior_info)
    Minv = np.linalg.pinv(M)
    g = np.einsum("wicp,wic->wip", Jr, fr)  # (W, n, p) score series
    S = np.einsum("wip,wiq->pq", g, g)
    for k in range(1, n):
        Mk = np.einsum("wip,wiq->pq", g[:, k:], g[:, : n - k])
        S += (1.0 - k / n) * (Mk + Mk.T)
    if prior_info is not None:
        S = S + np.diag(prior_info)
    cov = Minv @ S @ Minv
    s2 = float(f0 @ f0) / max(f0.size - p, 1)
    return np.maximum(np.diag(cov), np.diag(Minv) * min(s2, 1.0))


def refine_by_output_error(flight: Flight, template: Airframe, airframe: Airframe, values: dict, sigma: dict,
                  held: dict, max_windows: int = 40, max_nfev: int | None = None, axial: bool = False,
                  rel_base: dict | None = None):
    """Refine the coefficients on windowed simulations (mixed estimation, template prior).

    Free: the equation coefficients the flight excites (resolved by equation error or not), the drag
    polar and propeller terms of ``_OE_EXTRA``; nuisance: a horizontal steady wind and the
    airspeed sensor's scale. Each window starts from the reconstructed state
    (:func:`reconstructed_state`). The prior is the template with standard deviation
    ``_PRIOR_REL`` of each value's size, its weight scaled to the residual's actual level
    (cost per sample times its correlation time) so that a structural misfit does not drown
    it. A coefficient counts as identified when its posterior standard deviation is under
    ``MAX_REL_SIGMA`` of its size and under half the prior's; otherwise it is reported in
    ``held`` (its fitted value, pulled towards the template, stays in the airframe).
    """
    rel_base = rel_base or {}
    init = reconstructed_state(flight, airframe)
    if init is not None:
        flight = dataclasses.replace(flight, arrays=dataclasses.replace(flight.arrays, init_state=init))
    problem = cut_windows(flight, airframe, max_windows=max_windows)
    # what the flight does not excite at all stays held; what the equation error could not
    # resolve or separate (collinear in the closed loop) is tried again with the prior: the
    # simulated responses weigh the fast transients the filtered regression cannot, and a
    # term held at a wrong template value would bias every other estimate
    stay = {k for k, why in held.items() if why.startswith("not excited")}
    extra = [k for k, _ in _OE_EXTRA]
    if not axial:  # the thrust's fall with airspeed is freed only where the axial force asked
        extra.remove("propulsion.speed_gain")
    if slow_rate_hz(flight) < 8.0:
        # a slow log (ALFA: attitude at 2.6 Hz) cannot carry thirty free terms: only what the
        # equation error resolved is refined (measured: freeing the rest fits the flight
        # better and predicts another day's flight worse)
        stay = set(held)
        extra = []
    names = [c for eq in EQUATIONS.values() for c, _ in eq if c not in stay]
    names += extra
    x_t = np.array([value_of(template, k) for k in names])
    x0 = np.array([value_of(airframe, k) for k in names])
    rel_extra = dict(_OE_EXTRA)
    # drag polar and propeller: the prior is the template's polar and the axial-force
    # equation's propeller when it ran (the synthetic gains are relative to the airframe)
    prior_sd = np.array([rel_extra[k] * max(abs(x_t[i]), 1e-3) if k in rel_extra
                         else _PRIOR_REL * scale_of(k, x_t[i], x_t[i]) for i, k in enumerate(names)])
    w0 = steady_wind_ned(flight)
    use_pitot = "Va" in problem.channels
    nu0 = np.concatenate([w0, [1.0]])
    nc = len(names)
    x0 = np.concatenate([x0, nu0])
    xs = np.concatenate([0.05 * prior_sd, [0.3, 0.3, 0.1, 0.01]])
    free = np.ones(x0.size, bool)
    # a steady vertical wind over a whole flight is not physical (contracts: |wd| <= 2 m/s
    # and rarely more than a few tenths): as a free nuisance it would soak up lift and
    # thrust errors, so identification keeps it at zero
    x0[nc + 2] = 0.0
    free[nc + 2] = False
    if not use_pitot:
        free[nc + 3] = False

    def rows_of(x):
        return x[:, :nc], x[:, nc:]

    # prior weight from the residual level at the start (structural misfit inflates the
    # data's apparent information; the prior must keep its say)
    r_start = _oe_residuals(problem, airframe, names, x0[None, :nc], x0[None, nc:])[0]
    # the equation error's estimates start the fit unless the template flies the windows
    # better: errors in the regressors (an angle of attack a few mrad off, slowly, from the
    # wind and attitude estimates: ArduPlane SITL's exact template gave C_L_alpha 0.4 against
    # 6.9) can leave them further from the data than the prior, and a Gauss-Newton fit of a
    # few iterations does not climb back along the flat valleys of C_L_alpha, C_m_q, C_L_q
    r_tpl = _oe_residuals(problem, airframe, names, x_t[None], x0[None, nc:])[0]
    c_ee, c_tpl = float(np.mean(r_start**2)), float(np.mean(r_tpl**2))
    info_start = "equation error"
    if c_tpl < c_ee:
        x0[:nc] = x_t
        r_start = r_tpl
        info_start = f"template (windows {c_tpl:.4g} x noise against the equation error's {c_ee:.4g})"
    s2 = max(float(np.mean(r_start**2)), 1.0)
    tau = effective_tau(r_start)
    prior_w = 1.0 / (prior_sd * math.sqrt(s2 * tau))

    def bound_of(j: int) -> tuple[float, float]:
        """Physical bounds of column ``j`` of the full vector."""
        if j == nc + 3:
            return 0.5, 1.5
        if j >= nc:
            return -np.inf, np.inf
        k = names[j]
        if k == "geometry.e":  # an Oswald factor is a fraction, physically
            return 0.2, 3.0
        if k in ("propulsion.V_max", "propulsion.thrust_gain"):
            return 0.05 * x_t[j], 20.0 * x_t[j]
        if k == "propulsion.speed_gain":
            return 0.0, 3.0
        if k == "C_D_p" and axial:
            # a parasitic drag is a drag: where the template's propeller could not explain the
            # axial force, thrust and drag would otherwise trade without limit (SITL: C_D_p
            # -0.53 against a negative thrust)
            return 0.0, 1.0
        return -np.inf, np.inf

    def run(free: np.ndarray, x_start: np.ndarray, nfev: int):
        """One Gauss-Newton fit of the ``free`` columns from ``x_start``; (x, f0, Jm, shape,
        cost at the start, columns fitted)."""
        cache: dict = {}
        fidx = np.flatnonzero(free)

        def full(xf):
            x = x_start.copy()
            x[fidx] = xf
            return x

        def both(xf):
            key = tuple(np.round(xf, 12))
            if key in cache:
                return cache[key]
            x = full(xf)
            h = 0.5 * xs[fidx]
            rows = np.repeat(x[None], fidx.size + 1, axis=0)
            for i, j in enumerate(fidx):
                rows[1 + i, j] += h[i]
            r = _oe_residuals(problem, airframe, names, *rows_of(rows))
            f0 = r[0].ravel()
            Jm = np.stack([(r[1 + i].ravel() - f0) / h[i] for i in range(fidx.size)], axis=1)
            pr = np.zeros(fidx.size)
            Jp = np.zeros((fidx.size, fidx.size))
            for i, j in enumerate(fidx):
                if j < nc:
                    pr[i] = (x[j] - x_t[j]) * prior_w[j]
                    Jp[i, i] = prior_w[j]
            cache.clear()
            cache[key] = (np.concatenate([f0, pr]), np.vstack([Jm, Jp]), r.shape[1:], f0, Jm)
            return cache[key]

        lo = np.array([bound_of(j)[0] for j in fidx])
        hi = np.array([bound_of(j)[1] for j in fidx])
        x_init = np.clip(x_start[fidx], lo + 1e-9, hi - 1e-9)
        f_start = both(x_init)[3]
        res = optimize.least_squares(lambda x: both(x)[0], x_init, jac=lambda x: both(x)[1],
                                     bounds=(lo, hi), x_scale=xs[fidx] * 4, max_nfev=nfev,
                                     method="trf", xtol=1e-4, ftol=1e-5)
        _, _, shape, f0, Jm = both(res.x)
        return full(res.x), f0, Jm, shape, float(f_start @ f_start), fidx

    def classify(x_best, f0, Jm, shape, fidx):
        W, n, m = shape
        prior_info = np.array([prior_w[j] ** 2 if j < nc else 0.0 for j in fidx])
        sd_f = np.sqrt(np.maximum(_oe_covariance(Jm, f0, W, n, m, prior_info), 0.0))
        ok, weak, wrong = {}, {}, {}
        for i, j in enumerate(fidx):
            if j >= nc:
                continue
            k, v = names[j], float(x_best[j])
            sign = SIGN.get(k)
            if sign is not None and np.sign(v) != sign:
                wrong[j] = f"output error gave {v:+.3g}, the wrong sign: template value kept"
            elif sd_f[i] > MAX_REL_SIGMA * scale_of(k, x_t[j], v) or sd_f[i] > 0.5 * prior_sd[j] \
                    or min(abs(v - b) for b in bound_of(j)) < 1e-6 * max(abs(v), 1.0):
                # on a physical bound the local curvature is no uncertainty: not identified
                weak[j] = (v, float(sd_f[i]))
            else:
                ok[j] = (v, float(sd_f[i]))
        return ok, weak, wrong

    nfev = max_nfev or OE_MAX_NFEV
    x_best, f0, Jm, shape, cost0, fidx = run(free, x0, nfev)
    cost1 = float(f0 @ f0)
    info = {"output_error_start": info_start, "output_error_cost_before": round(cost0 / f0.size, 2),
            "output_error_cost_after": round(cost1 / f0.size, 2), "windows": int(problem.starts.size)}
    # the written airframe's own fit against the template's on these windows (wind and pitot
    # gain as the fit started): what the identification must not make worse
    info["template_window_cost"] = round(c_tpl, 4)
    if not cost1 < 0.98 * cost0:
        info["output_error"] = "not accepted (no improvement over equation error)"
        info["identified_window_cost"] = round(c_ee, 4)
        return airframe, values, sigma, info
    ok, weak, wrong = classify(x_best, f0, Jm, shape, fidx)
    # A term of the wrong physical sign, or one the flight does not resolve (its coloured-
    # residual sigma above MAX_REL_SIGMA of its value), goes back to the template's value,
    # fixed, and the rest is refitted without it: an undetermined coefficient is never written
    # as an estimate (with a template of another mass or size the refit moves the resolved
    # terms to take up what the held ones cannot).
    def held_weak(j, v, sd):
        f = rel_base.get(names[j], 1.0)  # synthetic gains: relative to the template's propeller
        return (f"not resolved by the flight: {v * f:+.4g} +- {sd * f:.2g} (template {x_t[j]:+.4g}); "
                "the template's value is kept")

    far = {**wrong, **{j: held_weak(j, v, sd) for j, (v, sd) in weak.items()}}
    if far:
        free2 = free.copy()
        x2 = x_best.copy()
        for j in far:
            free2[j] = False
            x2[j] = x_t[j]
        x_best, f0, Jm, shape, _, fidx = run(free2, x2, max(4, nfev // 2))
        info["output_error_cost_after"] = round(float(f0 @ f0) / f0.size, 2)
        ok, weak2, wrong2 = classify(x_best, f0, Jm, shape, fidx)
        for j, why in far.items():
            held[names[j]] = why
        # a second wrong sign or unresolved term: template value, no third pass
        for j, why in {**wrong2, **{j: held_weak(j, v, sd) for j, (v, sd) in weak2.items()}}.items():
            x_best[j] = x_t[j]
            held[names[j]] = why
    new_vals = {names[j]: v for j, (v, _) in ok.items()}
    new_sig = {names[j]: sd for j, (_, sd) in ok.items()}
    for k in new_vals:
        held.pop(k, None)
    info["output_error"] = "accepted"
    r_final = _oe_residuals(problem, airframe, names, x_best[None, :nc], x_best[None, nc:])[0]
    # the template with the nuisances fitted with the identified airframe, or with those it
    # started from, whichever fits it better: each airframe with nuisances of its own
    r_template = _oe_residuals(problem, airframe, names, x_t[None], x_best[None, nc:])[0]
    info["template_window_cost"] = round(min(float(np.mean(r_template**2)), c_tpl), 4)
    info["identified_window_cost"] = round(float(np.mean(r_final**2)), 4)
    info["wind_ned"] = [round(float(v), 2) for v in x_best[nc:nc + 3]]
    if use_pitot:
        info["airspeed_sensor_gain"] = round(float(x_best[nc + 3]), 4)
    # every fitted value goes into the airframe (the prior-dominated ones too: the fit is joint)
    af = apply_changes(airframe, {k: float(x_best[j]) for j, k in enumerate(names)})
    return af, new_vals, new_sig, info
