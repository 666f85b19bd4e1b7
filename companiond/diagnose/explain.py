"""Locate the mismatch and explain it with catalog effects (issue 8, steps 2-4).

Theory of operation
-------------------
*Output error on windows.* The recording is cut into windows of a few seconds inside the
airborne segments; each is simulated from its recorded initial state with the recorded
commands (companiond.diagnose.model.simulate_windows), and compared with the recording on
the fit channels. Residuals are weighted by each channel's noise level, estimated from the
data (third differences), so the cost ``J = sum (e / s_c)^2`` is close to the number of
samples when the model is right.

*Screening.* At the current model the Jacobian of the residuals with respect to every catalog
parameter is taken by finite differences in one batch (one extra candidate per parameter).
From it, per window ``w``, the normal equations ``A_w = J_w^T J_w`` and ``g_w = J_w^T r_w``
give, for each catalog effect, the cost reduction of a Gauss-Newton step over *any* run of
windows: all of them (the effect is there from the start) or windows ``w >= s`` (the effect
starts at window ``s``). The best ``s`` is a change-point estimate of the onset.

*Refinement.* The best few candidates are fitted with ``scipy.optimize.least_squares``
(Jacobian by batched finite differences); an onset is then refined on a 0.1 s grid around
the change point (the centre of the interval of onsets the data cannot tell apart). A lag
or a transport delay is compared with the other form on the same channel by the global
minimum of each one's cost over the same windows (their linearised screening gains are
nearly identical, so only the data can choose). The Cramer-Rao bound ``s^2 (J^T J)^-1``,
inflated by the residuals' correlation time, gives the uncertainty.

*Selection* (stepwise, as SIDPAC's): the candidate with the largest significant reduction
enters if an F-test on the effective number of independent samples rejects "no effect" at
p < 1e-4, BIC decreases, the reduction is at least ``MIN_GAIN`` of the cost above the noise,
and every parameter lies within its plausibility bounds (catalog.py); then the search
repeats with that effect in the model, for a second effect, and the pair is refitted jointly.

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from companiond.diagnose.catalog import CatalogEntry, catalog_for
from companiond.diagnose.flight import Flight
from companiond.diagnose.model import (
    OUTPUT_CHANNELS,
    PARAM_NAMES,
    nominal_params,
    param_index,
    simulate_windows,
)
from companiond.model.airframe import Airframe

__all__ = ["FIT_CHANNELS", "Candidate", "Problem", "build_problem", "explain", "fit_metrics"]

#: Channels compared (contracts/diagnose.md: at least p q r phi theta Va, plus velocities).
FIT_CHANNELS = ("p", "q", "r", "phi", "theta", "Va", "vn", "ve", "vd")
#: Lowest weight scale per channel [SI]: a perfect sensor still has quantisation.
_SCALE_FLOOR = {"p": 0.003, "q": 0.003, "r": 0.003, "phi": 0.002, "theta": 0.002, "psi": 0.002,
                "Va": 0.1, "vn": 0.05, "ve": 0.05, "vd": 0.05}
WINDOW_S = 3.0
_DIVERGED = 1e4  # weighted residual given to a sample whose simulation diverged
P_VALUE = 1e-4
MIN_GAIN = 0.05  # the effect must remove at least 5 % of the cost above the noise level
MIN_REL = 0.01  # ... and at least 1 % of the whole cost


def _progress(cb, text):
    if cb is not None:
        cb(text)


@dataclass
class Problem:
    """A recording and an airframe, windowed for output-error fits."""

    flight: Flight
    airframe: Airframe
    starts: np.ndarray  # (W,) window start indices
    n_steps: int
    substeps: int
    channels: tuple[str, ...]
    scale: np.ndarray  # (m,) weight scale per channel
    catalog: tuple[CatalogEntry, ...]
    evals: int = 0

    @property
    def ch_idx(self) -> list[int]:
        return [OUTPUT_CHANNELS.index(c) for c in self.channels]

    def simulate(self, params: np.ndarray, starts: np.ndarray | None = None):
        starts = self.starts if starts is None else starts
        self.evals += int(np.atleast_2d(params).shape[0])
        return simulate_windows(self.flight.arrays, starts, self.n_steps, self.airframe, params,
                                self.substeps)

    def residuals(self, params: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
        """Weighted residuals ``(C, W, n_steps, m)`` (the initial sample, fixed, left out)."""
        with np.errstate(all="ignore"):
            pred, meas = self.simulate(params, starts)
            ci = self.ch_idx
            e = (pred[:, :, 1:, ci] - meas[:, :, 1:, ci]) / self.scale
            # a diverged candidate is a bad fit, not a missing sample
            e = np.where(np.isfinite(pred[:, :, 1:, ci]), e, _DIVERGED)
            e = np.where(np.isfinite(meas[:, :, 1:, ci]), e, 0.0)
            return np.clip(e, -_DIVERGED, _DIVERGED)

    @property
    def window_times(self) -> np.ndarray:
        return self.flight.time_s[self.starts]

    @property
    def window_s(self) -> float:
        return self.n_steps * self.flight.arrays.dt


def build_problem(flight: Flight, airframe: Airframe, window_s: float = WINDOW_S,
                  max_windows: int | None = None) -> Problem:
    """Cut the airborne segments into windows and fix channel weights."""
    dt = flight.arrays.dt
    n = max(5, round(window_s / dt))
    air = flight.airborne
    starts = []
    k = 0
    K = air.size
    while k + n < K:
        if np.all(air[k : k + n + 1]):
            starts.append(k)
            k += n
        else:
            k += 1
    if not starts:
        from companiond.diagnose.flight import RecordingUnusable

        raise RecordingUnusable(f"{flight.path}: no airborne stretch of {window_s:.0f} s to compare")
    starts = np.asarray(starts)
    if max_windows and starts.size > max_windows:
        pick = np.linspace(0, starts.size - 1, max_windows).round().astype(int)
        starts = starts[np.unique(pick)]
    channels = tuple(c for c in FIT_CHANNELS if c in flight.channels)
    scale = np.array([max(flight.noise.get(c, 0.0) or 0.0, _SCALE_FLOOR[c]) for c in channels])
    substeps = max(1, math.ceil(dt / 0.02 - 1e-9))
    meas = flight.arrays.measured()
    speed = meas[air, OUTPUT_CHANNELS.index("Va")] if flight.pitot_ok else np.linalg.norm(
        flight.arrays.v_ned[air], axis=1)
    catalog = catalog_for(airframe, float(np.nanmean(speed)))
    if not flight.pitot_ok:
        catalog = tuple(c for c in catalog if c.effect != "airspeed_sensor_scale")
    problem = Problem(flight, airframe, starts, n, substeps, channels, scale, catalog)
    if not flight.arrays.input_hold:
        # A servo log slower than the autopilot's loop does not say what the command did
        # between its samples. Two equally valid reconstructions (interpolated and held)
        # give two simulations; their difference is the input uncertainty, which joins the
        # sensor noise in each channel's weight.
        import dataclasses

        nominal = nominal_params(airframe)[None]
        with np.errstate(all="ignore"):
            a, _ = problem.simulate(nominal)
            held = dataclasses.replace(problem, flight=dataclasses.replace(
                flight, arrays=dataclasses.replace(flight.arrays, input_hold=True)))
            b, _ = held.simulate(nominal)
        ci = problem.ch_idx
        d = np.nan_to_num(a[0, :, 1:, ci] - b[0, :, 1:, ci])
        extra = np.sqrt(np.mean(d.reshape(-1, len(ci)) ** 2, axis=0))
        problem.scale = np.sqrt(scale**2 + (3.0 * extra) ** 2)  # 3x: both are guesses of one unknown
    return problem


# --- fit quality ------------------------------------------------------------------------


def fit_metrics(problem: Problem, params: np.ndarray) -> tuple[dict, float, np.ndarray]:
    """Per-channel R^2, NRMSE and Theil's U of one model; the score; raw residuals.

    ``score`` is the mean over channels of ``max(R^2, 0)``, R^2 = 1 - SSE/SST over the
    compared window samples (SST about the recorded mean), so 1 is a perfect fit.
    """
    with np.errstate(all="ignore"):
        pred, meas = problem.simulate(np.atleast_2d(params))
    fit = {}
    r2s = []
    raw = pred[0, :, 1:, :] - meas[0, :, 1:, :]
    for c in problem.channels:
        j = OUTPUT_CHANNELS.index(c)
        y = meas[0, :, 1:, j].ravel()
        yh = pred[0, :, 1:, j].ravel()
        ok = np.isfinite(y) & np.isfinite(yh)
        y, yh = y[ok], yh[ok]
        e = yh - y
        sst = float(np.sum((y - y.mean()) ** 2)) or 1e-12
        r2 = 1.0 - float(np.sum(e**2)) / sst
        nrmse = float(np.sqrt(np.mean(e**2)) / (np.std(y) or 1e-12))
        theil = float(np.sqrt(np.mean(e**2)) / (np.sqrt(np.mean(y**2)) + np.sqrt(np.mean(yh**2)) or 1e-12))
        fit[c] = {"r2": round(r2, 4), "nrmse": round(nrmse, 4), "theil": round(theil, 4)}
        r2s.append(max(r2, 0.0))
    return fit, float(np.mean(r2s)), raw


# --- candidates ---------------------------------------------------------------------------


@dataclass
class Candidate:
    """A fitted catalog effect (or several, for a joint model)."""

    entries: tuple[CatalogEntry, ...]
    values: np.ndarray  # fitted values of the entries' parameters, concatenated
    onset_s: float | None
    cost: float
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    onset_sigma_s: float | None = None

    @property
    def columns(self) -> list[str]:
        return [p.column for e in self.entries for p in e.params]

    def apply(self, base: np.ndarray) -> np.ndarray:
        theta = base.copy()
        for col, v in zip(self.columns, self.values, strict=True):
            theta[param_index(col)] = v
        if self.onset_s is not None:
            theta[param_index("onset")] = self.onset_s
        return theta

    def plausible(self) -> list[str]:
        """Names of parameters outside their plausibility bounds (empty: all plausible)."""
        bad = []
        i = 0
        for e in self.entries:
            for p in e.params:
                v = self.values[i]
                if not p.plausible_lo <= v <= p.plausible_hi:
                    bad.append(f"{e.key}.{p.json_name}={v:.4g} outside [{p.plausible_lo:.4g}, "
                               f"{p.plausible_hi:.4g}]")
                i += 1
        return bad

    def below_resolution(self, sample_interval_s: float) -> list[str]:
        """Time parameters (lags, delays) shorter than half the recording's sample interval.

        A log samples the command and the response only every ``sample_interval_s``; where
        the command went between two samples is a guess (held or interpolated), and a time
        shift under half an interval is as well explained by that guess as by physics.
        """
        short = []
        i = 0
        for e in self.entries:
            for p in e.params:
                if p.unit == "s" and abs(self.values[i] - p.nominal) < 0.5 * sample_interval_s:
                    short.append(f"{p.json_name} {self.values[i] * 1e3:.0f} ms")
                i += 1
        return short

    def below_floor(self) -> bool:
        """True when every parameter is closer to nominal than its detectability floor."""
        i = 0
        for e in self.entries:
            for p in e.params:
                if abs(self.values[i] - p.nominal) >= p.floor:
                    return False
                i += 1
        return True


def _cost(r: np.ndarray) -> np.ndarray:
    return np.sum(r.reshape(r.shape[0], -1) ** 2, axis=1)


def _effective_tau(r: np.ndarray) -> float:
    """Integrated autocorrelation time [samples] of residuals ``(W, n, m)`` (>= 1)."""
    taus = []
    for j in range(r.shape[2]):
        x = r[:, :, j]
        x = x - x.mean(axis=1, keepdims=True)
        v = np.mean(x * x)
        if v <= 0:
            continue
        tau = 1.0
        for lag in range(1, min(r.shape[1] - 1, 200)):
            rho = np.mean(x[:, lag:] * x[:, :-lag]) / v
            if rho < 0.05:
                break
            tau += 2.0 * rho
        taus.append(tau)
    return float(np.median(taus)) if taus else 1.0


def screen(problem: Problem, base: np.ndarray, exclude: set[str], progress=None):
    """Linearised reduction of every catalog effect, from the start and with an onset.

    Returns a list of ``(gain, entry, onset_window_index or None, delta)`` sorted by gain.
    """
    cols = sorted({p.column for e in problem.catalog for p in e.params})
    steps = {p.column: p.step for e in problem.catalog for p in e.params}
    rows = [base]
    for c in cols:
        th = base.copy()
        th[param_index(c)] += steps[c]
        rows.append(th)
    r = problem.residuals(np.array(rows))  # (1 + P, W, n, m)
    r0 = r[0]
    W = r0.shape[0]
    Jac = {c: (r[1 + i] - r0) / steps[c] for i, c in enumerate(cols)}
    out = []
    starts_only = []
    for entry in problem.catalog:
        if entry.key in exclude:
            continue
        ec = entry.columns()
        Jw = np.stack([Jac[c].reshape(W, -1) for c in ec], axis=-1)  # (W, nm, p)
        A_w = np.einsum("wki,wkj->wij", Jw, Jw)
        g_w = np.einsum("wki,wk->wi", Jw, r0.reshape(W, -1))
        best = None
        # from the start
        A = A_w.sum(0)
        g = g_w.sum(0)
        gain, delta = _gn_gain(A, g)
        best = (gain, entry, None, delta)
        # with an onset at window s (at least two windows after it and one before)
        if W >= 4:
            A_c = np.cumsum(A_w[::-1], axis=0)[::-1]
            g_c = np.cumsum(g_w[::-1], axis=0)[::-1]
            for s in range(1, W - 2):
                gs, ds = _gn_gain(A_c[s], g_c[s])
                if gs > best[0] * 1.02 + 1e-9:
                    best = (gs, entry, s, ds)
        out.append(best)
        starts_only.append((gain, entry, None, delta))
    # non-linear check of the one-parameter effects on a coarse grid (large mismatches are
    # far outside the Gauss-Newton step's validity)
    grid_rows, grid_keys = [], []
    for entry in problem.catalog:
        if entry.key in exclude or len(entry.params) != 1:
            continue
        prm = entry.params[0]
        v0 = base[param_index(prm.column)]
        for v in np.linspace(prm.plausible_lo, prm.plausible_hi, 7):
            if abs(v - v0) < prm.floor:
                continue
            th = base.copy()
            th[param_index(prm.column)] = v
            grid_rows.append(th)
            grid_keys.append((entry, v - v0))
    if grid_rows:
        rg = problem.residuals(np.array(grid_rows))
        cw0 = np.sum(r0.reshape(W, -1) ** 2, axis=1)
        cw = np.sum(rg.reshape(len(grid_rows), W, -1) ** 2, axis=2)  # (G, W)
        best_by_key: dict = {}
        for gi, (entry, dv) in enumerate(grid_keys):
            d = cw0 - cw[gi]
            g_start = float(d.sum())
            tail = np.cumsum(d[::-1])[::-1]
            s_best = int(np.argmax(tail[1 : W - 2])) + 1 if W >= 4 else 0
            g_onset = float(tail[s_best]) if W >= 4 else -np.inf
            for g, s_idx in ((g_start, None), (g_onset, s_best if W >= 4 else None)):
                if entry.key not in best_by_key or g > best_by_key[entry.key][0]:
                    best_by_key[entry.key] = (g, entry, s_idx, np.array([dv]))
            if g_start > 0:
                j = next(i for i, x in enumerate(starts_only) if x[1].key == entry.key)
                if g_start > starts_only[j][0]:
                    starts_only[j] = (g_start, entry, None, np.array([dv]))
        for i, (g, entry, _s, _d) in enumerate(out):
            gb = best_by_key.get(entry.key)
            if gb is not None and gb[0] > g:
                out[i] = gb
    out.sort(key=lambda x: -x[0])
    return out, r0, starts_only


def _gn_gain(A, g):
    try:
        reg = 1e-9 * np.trace(A) / max(A.shape[0], 1) + 1e-12
        delta = -np.linalg.solve(A + reg * np.eye(A.shape[0]), g)
    except np.linalg.LinAlgError:
        return 0.0, np.zeros_like(g)
    return float(-g @ delta), delta


def _fit_candidate(problem: Problem, base: np.ndarray, entries: tuple[CatalogEntry, ...],
                   x0: np.ndarray, onset_s: float | None, starts: np.ndarray | None = None,
                   max_nfev: int = 8) -> Candidate:
    params = [p for e in entries for p in e.params]
    lo = np.array([p.fit_lo for p in params])
    hi = np.array([p.fit_hi for p in params])
    steps = np.array([p.step for p in params])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    idx = [param_index(p.column) for p in params]
    cache: dict = {}

    def theta_of(x):
        th = base.copy()
        th[idx] = x
        if onset_s is not None:
            th[param_index("onset")] = onset_s
        return th

    def both(x):
        key = tuple(np.round(x, 12))
        if key in cache:
            return cache[key]
        rows = [theta_of(x)]
        h = np.empty_like(x)
        for i in range(x.size):
            hi_room = hi[i] - x[i]
            h[i] = steps[i] if hi_room > steps[i] else -steps[i]
            xi = x.copy()
            xi[i] += h[i]
            rows.append(theta_of(xi))
        r = problem.residuals(np.array(rows), starts)
        f0 = r[0].ravel()
        J = np.stack([(r[1 + i].ravel() - f0) / h[i] for i in range(x.size)], axis=1)
        cache.clear()
        cache[key] = (f0, J)
        return f0, J

    res = optimize.least_squares(lambda x: both(x)[0], x0, jac=lambda x: both(x)[1],
                                 bounds=(lo, hi), x_scale=steps * 10, max_nfev=max_nfev,
                                 method="trf", xtol=1e-4, ftol=1e-5)
    f0, J = both(res.x)
    cost = float(f0 @ f0)
    return Candidate(entries=entries, values=res.x.copy(), onset_s=onset_s, cost=cost,
                     sigma=_cramer_rao(J, f0, problem, starts))


def _cramer_rao(J, f0, problem, starts=None) -> np.ndarray:
    n = f0.size
    p = J.shape[1]
    s2 = float(f0 @ f0) / max(n - p, 1)
    W = (problem.starts if starts is None else starts).size
    tau = _effective_tau(f0.reshape(W, problem.n_steps, -1))
    try:
        cov = np.linalg.pinv(J.T @ J) * s2 * tau
    except np.linalg.LinAlgError:
        return np.full(p, np.nan)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _refine_onset(problem: Problem, base: np.ndarray, cand: Candidate, t_guess: float) -> Candidate:
    """Onset: coarse grid on the window starts, then 0.1 s around the best, then a refit."""
    w = problem.window_s
    coarse = problem.window_times[1:-2]  # at least three windows after the onset
    rows = [Candidate(cand.entries, cand.values, float(tg), 0.0).apply(base) for tg in coarse]
    costs = _cost(problem.residuals(np.array(rows)))
    t_guess = float(coarse[int(np.argmin(costs))])
    grid = np.arange(t_guess - w, t_guess + w + 1e-9, 0.1)
    grid = grid[(grid > problem.flight.time_s[0]) & (grid < problem.flight.time_s[-1])]
    rows = []
    for tg in grid:
        c = Candidate(cand.entries, cand.values, float(tg), 0.0)
        rows.append(c.apply(base))
    costs = _cost(problem.residuals(np.array(rows)))
    i = int(np.argmin(costs))
    # The onset's profile cost is flat where the data cannot see the effect (an actuator
    # effect is invisible while its surface does not move): every onset in the interval
    # around the minimum whose cost stays within the noise-scaled unit explains the data
    # equally well. Its centre is the estimate, a quarter of its width the uncertainty;
    # for a sharp minimum that is the minimum itself.
    s2 = costs[i] / max(problem.starts.size * problem.n_steps * len(problem.channels), 1)
    within = costs <= costs[i] + 4.0 * s2 * 10
    j0, j1 = i, i
    while j0 > 0 and within[j0 - 1]:
        j0 -= 1
    while j1 < grid.size - 1 and within[j1 + 1]:
        j1 += 1
    t_best = float(0.5 * (grid[j0] + grid[j1]))
    spread = float((grid[j1] - grid[j0]) / 4.0) if j1 > j0 else 0.05
    refit = _fit_candidate(problem, base, cand.entries, cand.values, t_best)
    refit.onset_sigma_s = max(spread, 0.05)
    return refit


#: Effects that differ only in the form of one actuator's dynamics. To first order in the
#: parameter their responses are the same (1 / (1 + tau s) and e^(-T s) both start as
#: 1 - tau s), so the screening's linearised gains cannot rank them: the data must.
_DYNAMIC_SIBLING = {"actuator_lag": "actuator_delay", "actuator_delay": "actuator_lag"}
_PROFILE_POINTS = 21


def _profile(problem: Problem, base: np.ndarray, entry: CatalogEntry, onset_s: float | None,
             hi: float) -> tuple[float, float]:
    """Global minimum of the cost over a one-parameter entry on ``[0, hi]``: a batched grid,
    then a parabola through the best point and its neighbours. Returns (value, cost).

    A transport delay's cost is only piecewise smooth in the delay (the commands are
    interpolated between samples), so a local fit from the screening's step can stop short;
    the grid sees the whole curve.
    """
    prm = entry.params[0]
    grid = np.linspace(0.0, hi, _PROFILE_POINTS)
    rows = []
    for v in grid:
        th = base.copy()
        th[param_index(prm.column)] = v
        if onset_s is not None:
            th[param_index("onset")] = onset_s
        rows.append(th)
    costs = _cost(problem.residuals(np.array(rows)))
    i = int(np.argmin(costs))
    v = float(grid[i])
    if 0 < i < grid.size - 1:
        c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
        curv = c0 - 2 * c1 + c2
        if curv > 0:
            v = float(grid[i] + 0.5 * (c0 - c2) / curv * (grid[1] - grid[0]))
    return v, float(costs[i])


def _lag_or_delay(problem: Problem, base: np.ndarray, cand: Candidate) -> Candidate:
    """Of a lag and a transport delay on the candidate's channel, the one the data fit best.

    Both have one parameter and are fitted to the same windows with the same onset, so the
    likelihood ratio of the two non-nested models is their cost ratio (an F-test or BIC
    would add the same penalty to both): the lower minimum wins. Each minimum is found by
    :func:`_profile` over the whole plausible range near the estimate, then refined by the
    local fit. A lag and a delay of equal size differ where the commands change fast: the
    lag attenuates (|G| = 1 / sqrt(1 + w^2 tau^2)) and its phase saturates at -90 deg, the
    delay keeps the amplitude and its phase grows without bound (-w T).
    """
    entry = cand.entries[0]
    if len(cand.entries) != 1 or entry.effect not in _DYNAMIC_SIBLING:
        return cand
    sibling = next((e for e in problem.catalog
                    if e.effect == _DYNAMIC_SIBLING[entry.effect] and e.target == entry.target), None)
    if sibling is None:
        return cand
    hi = float(np.clip(3.0 * abs(cand.values[0]), 0.05, entry.params[0].plausible_hi))
    best = None
    for e in (entry, sibling):
        v, c = _profile(problem, base, e, cand.onset_s, hi)
        if best is None or c < best[2]:
            best = (e, v, c)
    e, v, c = best
    if e is entry and cand.cost <= c:
        return cand
    refit = _fit_candidate(problem, base, (e,), np.array([v]), cand.onset_s)
    if e is entry:
        return refit if refit.cost < cand.cost else cand
    refit.onset_sigma_s = cand.onset_sigma_s
    return refit if refit.cost < cand.cost else cand


@dataclass
class Decision:
    candidate: Candidate
    cost_before: float
    significant: bool
    reasons: list[str]
    p_value: float
    delta_bic: float


def _decide(problem: Problem, cand: Candidate, cost_before: float, noise_cost: float,
            n_eff: float) -> Decision:
    p = cand.values.size + (1 if cand.onset_s is not None else 0)
    J0, J1 = cost_before, cand.cost
    reasons = []
    if J1 >= J0:
        return Decision(cand, J0, False, ["no reduction"], 1.0, 0.0)
    dof = max(n_eff - p, 1.0)
    F = ((J0 - J1) / p) / (J1 / dof)
    pval = float(stats.f.sf(F, p, dof))
    n = n_eff
    delta_bic = n * math.log(J1 / J0) + p * math.log(n)
    excess = max(J0 - noise_cost, 1e-9)
    gain = (J0 - J1) / excess
    if pval > P_VALUE:
        reasons.append(f"F-test p = {pval:.2g}")
    if delta_bic > 0:
        reasons.append(f"BIC rises by {delta_bic:.1f}")
    if gain < MIN_GAIN or (J0 - J1) / J0 < MIN_REL:
        reasons.append(f"explains only {100 * (J0 - J1) / J0:.1f} % of the cost")
    if cand.below_floor():
        reasons.append("too small to matter (below the detectability floor)")
    interval = problem.flight.arrays.dt if problem.flight.arrays.input_hold else max(
        problem.flight.arrays.dt, 1.0 / max(problem.flight.extra.get("servo_rate_hz", 25.0), 1e-3))
    short = cand.below_resolution(interval)
    if short:
        reasons.append(f"{', '.join(short)}: under half the recording's {interval * 1e3:.0f} ms "
                       "sample interval, not resolvable")
    bad = cand.plausible()
    if bad:
        reasons.append("implausible: " + "; ".join(bad))
    return Decision(cand, J0, not reasons, reasons, pval, delta_bic)


@dataclass
class Explanation:
    base: np.ndarray  # final parameter vector
    decisions: list[Decision]  # accepted (significant) effects in order, then the best rejected
    baseline_cost: float
    final_cost: float
    noise_cost: float
    tau: float
    n_samples: int
    screening: list  # (gain, key, onset) of the last screen, for the report
    evals: int = 0


def explain(problem: Problem, max_effects: int = 2, top_k: int = 3, progress=None,
            base: np.ndarray | None = None) -> Explanation:
    """Stepwise search of the catalog for the effects that explain the mismatch."""
    nominal = nominal_params(problem.airframe) if base is None else base.copy()
    r_nom = problem.residuals(nominal[None])[0]
    cost0 = float(np.sum(r_nom**2))
    n = r_nom.size
    tau0 = _effective_tau(r_nom)
    noise_cost = float(n)  # each weighted residual has unit variance at the noise level
    accepted: list[Candidate] = []
    decisions: list[Decision] = []
    base_theta = nominal.copy()
    cost_now = cost0
    rejected_best: Decision | None = None
    screening_summary = []
    for step in range(max_effects):
        _progress(progress, f"screening the catalog (step {step + 1})")
        exclude = {e.key for c in accepted for e in c.entries}
        ranked, r_base, ranked_start = screen(problem, base_theta, exclude)
        tau = max(_effective_tau(r_base), 1.0)
        n_eff = n / tau
        screening_summary = [(round(g, 1), e.key, s) for g, e, s, _ in ranked[:8]]
        fitted: list[tuple[Decision, Candidate]] = []
        for rank, (gain, entry, s_idx, delta) in enumerate(ranked[:top_k]):
            # a screened reduction far below the selection threshold will not pass it after a fit
            if gain <= 0 or (rank > 0 and gain < 0.25 * MIN_REL * cost_now):
                continue
            x0 = np.array([base_theta[param_index(c)] for c in entry.columns()]) + delta
            _progress(progress, f"fitting {entry.key}")
            onset = None if s_idx is None else float(problem.window_times[s_idx])
            cand = _fit_candidate(problem, base_theta, (entry,), x0, onset)
            if onset is not None:
                x0s = np.array([base_theta[param_index(c)] for c in entry.columns()]) + next(
                    d for g, e, s, d in ranked_start if e.key == entry.key)
                from_start = _fit_candidate(problem, base_theta, (entry,), x0s, None)
                cand = _refine_onset(problem, base_theta, cand, onset)
                # the onset is a parameter too: keep it only if it pays for itself
                early = cand.onset_s is None or cand.onset_s < problem.window_times[0] + 2 * problem.window_s
                if early or (from_start.cost - cand.cost) / max(cand.cost, 1e-12) < 0.03:
                    cand = from_start
            dec = _decide(problem, cand, cost_now, noise_cost, n_eff)
            fitted.append((dec, cand))
        if not fitted:
            break
        fitted.sort(key=lambda dc: dc[1].cost)
        good = [dc for dc in fitted if dc[0].significant]
        if not good:
            rejected_best = fitted[0][0]
            break
        good = [dc for dc in good if _cross_validates(problem, base_theta, dc[1], dc[0])]
        if not good:
            rejected_best = fitted[0][0]
            break
        dec, cand = good[0]
        form = _lag_or_delay(problem, base_theta, cand)
        if form is not cand:
            dec2 = _decide(problem, form, cost_now, noise_cost, n_eff)
            if dec2.significant and _cross_validates(problem, base_theta, form, dec2):
                dec, cand = dec2, form
        if cand.onset_s is None and problem.starts.size >= 4:
            # an effect found from the start may still have begun part-way (a failure)
            _progress(progress, f"onset of {cand.entries[0].key}")
            late = _refine_onset(problem, base_theta, cand, float(problem.window_times[1]))
            not_early = late.onset_s >= problem.window_times[0] + 2 * problem.window_s
            if not_early and (cand.cost - late.cost) / max(late.cost, 1e-12) > 0.02 and \
                    n_eff * math.log(cand.cost / late.cost) > 2 * math.log(n_eff):
                dec2 = _decide(problem, late, cost_now, noise_cost, n_eff)
                if dec2.significant:
                    dec, cand = dec2, late
        accepted.append(cand)
        decisions.append(dec)
        base_theta = cand.apply(base_theta)
        cost_now = cand.cost
    # joint refit of all accepted effects (their values influence each other)
    if len(accepted) > 1:
        _progress(progress, "joint refit")
        entries = tuple(e for c in accepted for e in c.entries)
        x0 = np.concatenate([c.values for c in accepted])
        onsets = [c.onset_s for c in accepted if c.onset_s is not None]
        if len(onsets) <= 1:
            joint = _fit_candidate(problem, nominal, entries, x0, onsets[0] if onsets else None)
            if joint.cost <= cost_now * 1.001 and not joint.plausible():
                i = 0
                for c in accepted:
                    k = c.values.size
                    c.values = joint.values[i : i + k]
                    c.sigma = joint.sigma[i : i + k]
                    i += k
                base_theta = nominal.copy()
                for c in accepted:
                    base_theta = c.apply(base_theta)
                cost_now = joint.cost
    if rejected_best is not None:
        decisions.append(rejected_best)
    return Explanation(base=base_theta, decisions=decisions, baseline_cost=cost0, final_cost=cost_now,
                       noise_cost=noise_cost, tau=tau0, n_samples=n, screening=screening_summary,
                       evals=problem.evals)


def _cross_validates(problem: Problem, base: np.ndarray, cand: Candidate, dec: Decision) -> bool:
    """Fit on one half of the windows, score on the other (and back): a real effect predicts.

    A candidate that only soaks up noise or closed-loop coincidences in a few windows does
    not reduce the cost of windows it was not fitted on.
    """
    W = problem.starts.size
    if W < 4:
        return True
    halves = (problem.starts[0::2], problem.starts[1::2])
    ok = True
    for a, b in ((0, 1), (1, 0)):
        fit = _fit_candidate(problem, base, cand.entries, cand.values, cand.onset_s, starts=halves[a],
                             max_nfev=5)
        rows = np.array([base, fit.apply(base), cand.apply(base)])
        c = _cost(problem.residuals(rows, halves[b]))
        held_out, in_sample = c[0] - c[1], c[0] - c[2]
        if not (held_out > 0 and held_out >= 0.3 * in_sample):
            ok = False
    if not ok:
        dec.significant = False
        dec.reasons.append("does not predict the windows it was not fitted on")
    return ok


def param_names_of(cand: Candidate) -> list[tuple[str, str, float, float]]:
    """``(entry key, json name, value, sigma)`` of every parameter of ``cand``."""
    out = []
    i = 0
    for e in cand.entries:
        for p in e.params:
            s = float(cand.sigma[i]) if cand.sigma.size > i else float("nan")
            out.append((e.key, p.json_name, float(cand.values[i]), s))
            i += 1
    return out


_ = PARAM_NAMES
