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

The one-parameter effects are also evaluated on a coarse grid over their plausible range
(large effects are far outside the linearisation), on every second window.

*Refinement.* The best few candidates are fitted with ``scipy.optimize.least_squares``
(Jacobian by batched finite differences; several candidates' fits run in lockstep, their
candidate rows flown as one batch per iteration); a screened candidate far below the
selection threshold or below the first candidate's fitted reduction is not fitted. An
onset is then refined on a 0.1 s grid around the change point (the centre of the interval
of onsets the data cannot tell apart); since every window is simulated on its own, a
cost as a function of the onset needs only the windows around it flown once per onset. A lag
or a transport delay is compared with the other form on the same channel by the global
minimum of each one's cost over the same windows (their linearised screening gains are
nearly identical, so only the data can choose). The Cramer-Rao bound ``s^2 (J^T J)^-1``,
inflated by the residuals' correlation time, gives the uncertainty.

*Selection* (stepwise, as SIDPAC's): the candidate with the largest significant reduction
enters if an F-test on the effective number of independent samples rejects "no effect" at
p < 1e-4, BIC decreases, the reduction is at least ``MIN_GAIN`` of the cost above the noise,
and every parameter lies within its plausibility bounds (catalog.py); then the search
repeats with that effect in the model, for a second effect, and the pair is refitted jointly.
A steady wind's vertical component is held at 0 unless it has evidence of its own (it is
otherwise indistinguishable from a lift or thrust error: :func:`_vertical_wind`).

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace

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
    warmup_steps,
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
#: Aircraft (candidates x windows) flown per batch; measured on the 5-minute benchmark
#: recording: 1500 integrates ~1/3 faster per aircraft than batches of 10 000.
BATCH_AIRCRAFT = 1500
#: The screening's coarse grid flies every GRID_STRIDE-th window (see screen()).
GRID_STRIDE = 2
#: A screened gain below this fraction of the selection threshold or of a reduction already
#: fitted is not fitted (see explain()).
_SCREEN_TOLERANCE = 0.25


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
    #: the last few single-model simulations on all windows (the report asks for the same
    #: models' fits, costs and residuals several times); not copied by dataclasses.replace
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def ch_idx(self) -> list[int]:
        return [OUTPUT_CHANNELS.index(c) for c in self.channels]

    def simulate(self, params: np.ndarray, starts: np.ndarray | None = None):
        params = np.atleast_2d(np.asarray(params, float))
        key = params.tobytes() if starts is None and params.shape[0] == 1 else None
        if key is not None and key in self._memo:
            return self._memo[key]
        starts = self.starts if starts is None else starts
        self.evals += int(params.shape[0])
        out = simulate_windows(self.flight.arrays, starts, self.n_steps, self.airframe, params,
                               self.substeps)
        if key is not None:
            for a in out:
                a.flags.writeable = False
            if len(self._memo) >= 4:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = out
        return out

    def residuals(self, params: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
        """Weighted residuals ``(C, W, n_steps, m)`` (the initial sample, fixed, left out).

        The candidates are flown in batches of about :data:`BATCH_AIRCRAFT` aircraft
        (candidates x windows): a batch that fits the processor's caches integrates faster
        per aircraft than one huge batch, and its temporaries are reused instead of being
        mapped and unmapped at every step. Every window is simulated on its own, so the
        split does not change the result.
        """
        params = np.atleast_2d(np.asarray(params, float))
        W = (self.starts if starts is None else np.asarray(starts)).size
        C = params.shape[0]
        ci = self.ch_idx
        out = np.empty((C, W, self.n_steps, len(ci)))
        per = max(1, BATCH_AIRCRAFT // max(W, 1))
        inv_scale = 1.0 / self.scale
        with np.errstate(all="ignore"):
            for c0 in range(0, C, per):
                pred, meas = self.simulate(params[c0 : c0 + per], starts)
                p = pred[:, :, 1:][..., ci]
                m = meas[:, :, 1:][..., ci]
                e = out[c0 : c0 + per]
                np.subtract(p, m, out=e)
                e *= inv_scale
                # a diverged candidate is a bad fit, not a missing sample
                bad = ~np.isfinite(p)
                if bad.any():
                    e[bad] = _DIVERGED
                missing = ~np.isfinite(m)
                if missing.any():
                    e[missing] = 0.0
                np.clip(e, -_DIVERGED, _DIVERGED, out=e)
        return out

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
    #: parameters held at their nominal value for want of evidence of their own:
    #: json name -> {"fitted": value the free fit gave, "sigma": its 1-sigma, "reason": why held}
    held: dict = field(default_factory=dict)
    #: parameters the fit left on a plausibility bound while the cost still falls beyond it
    past_bound: tuple[str, ...] = ()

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
        return bad + list(self.past_bound)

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
    # Non-linear check of the one-parameter effects on a coarse grid over their plausible
    # range (large mismatches are far outside the Gauss-Newton step's validity). Every grid
    # point is a large departure whose cost change is many times the noise, so every
    # GRID_STRIDE-th window measures it as well as all of them: the per-window changes are
    # summed over that subset and scaled to the whole set (a change point on the subset is
    # one of its windows; the fit's onset refinement then searches all of them).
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
        sub = np.arange(0, W, GRID_STRIDE if W >= 4 * GRID_STRIDE else 1)  # windows flown
        Ws = sub.size
        rg = problem.residuals(np.array(grid_rows), problem.starts[sub])
        cw0 = np.sum(r0.reshape(W, -1) ** 2, axis=1)[sub]
        cw = np.sum(rg.reshape(len(grid_rows), Ws, -1) ** 2, axis=2)  # (G, Ws)
        scale = W / Ws
        best_by_key: dict = {}
        for gi, (entry, dv) in enumerate(grid_keys):
            d = (cw0 - cw[gi]) * scale
            g_start = float(d.sum())
            tail = np.cumsum(d[::-1])[::-1]
            s_best = int(np.argmax(tail[1 : Ws - 2])) + 1 if Ws >= 4 else 0
            g_onset = float(tail[s_best]) if Ws >= 4 else -np.inf
            s_full = int(sub[s_best]) if Ws >= 4 else None
            for g, s_idx in ((g_start, None), (g_onset, s_full)):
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
                   max_nfev: int = 8, resid=None) -> Candidate:
    """Least-squares fit of ``entries``' parameters from ``x0`` (Jacobian by batched forward
    differences). ``resid(rows, starts)`` flies the candidate rows (default: the problem's
    residuals; :func:`_fit_many` passes one that batches several fits together)."""
    resid = problem.residuals if resid is None else resid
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
        r = resid(np.array(rows), starts)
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
    # A value left on a plausibility bound (a screening grid end, or a fit that could not
    # move) is no estimate when the cost still falls beyond the bound: the estimator was
    # pushed past it, which must be seen and refused, not clipped into an innocent value.
    past = []
    for i, p in enumerate(params):
        for bound, out in ((p.plausible_lo, -1.0), (p.plausible_hi, 1.0)):
            room = (bound - lo[i]) if out < 0 else (hi[i] - bound)
            if room <= 0 or abs(res.x[i] - bound) > p.step:
                continue
            x_out = res.x.copy()
            x_out[i] = bound + out * min(p.step, room)
            r_out = resid(np.array([theta_of(x_out)]), starts)[0].ravel()
            if float(r_out @ r_out) < cost:
                past.append(f"{'.'.join(e.key for e in entries)}.{p.json_name}={res.x[i]:.4g} sits on its "
                            f"plausibility bound {bound:.4g} and the fit improves beyond it")
    return Candidate(entries=entries, values=res.x.copy(), onset_s=onset_s, cost=cost,
                     sigma=_cramer_rao(J, f0, problem, starts), past_bound=tuple(past))


class _Lockstep:
    """Residuals for fits run side by side: each round, the candidate rows every running fit
    asks for are flown as one batch.

    A simulation call costs nearly the same for a few rows as for a dozen (its time goes to
    the per-step work of the integrator, not to the aircraft count), so fitting several
    candidates in lockstep costs about as much as fitting one. Every row is simulated on its
    own (model.simulate_windows), so each fit sees exactly the residuals it would alone.
    """

    def __init__(self, problem: Problem, n: int) -> None:
        self.problem = problem
        self.cv = threading.Condition()
        self.active = set(range(n))
        self.pending: dict[int, np.ndarray] = {}
        self.out: dict[int, object] = {}

    def call(self, slot: int, rows: np.ndarray, starts=None) -> np.ndarray:
        with self.cv:
            self.pending[slot] = rows
            self._run_if_all_waiting()
            self.cv.wait_for(lambda: slot in self.out)
            r = self.out.pop(slot)
        if isinstance(r, BaseException):
            raise r
        return r

    def leave(self, slot: int) -> None:
        with self.cv:
            self.active.discard(slot)
            self._run_if_all_waiting()

    def _run_if_all_waiting(self) -> None:
        if not self.pending or not set(self.pending) >= self.active:
            return
        slots = sorted(self.pending)
        try:
            r = self.problem.residuals(np.concatenate([self.pending[k] for k in slots]))
        except BaseException as exc:  # handed to every waiting fit, which raises it
            r = exc
        i = 0
        for k in slots:
            m = len(self.pending[k])
            self.out[k] = r if isinstance(r, BaseException) else r[i : i + m]
            i += m
        self.pending.clear()
        self.cv.notify_all()


def _fit_many(problem: Problem, jobs: list[tuple], max_nfev: int = 8) -> list[Candidate]:
    """:func:`_fit_candidate` of every ``(base, entries, x0, onset_s)`` in ``jobs``, in lockstep
    (:class:`_Lockstep`); the results are those of fitting each alone."""
    if len(jobs) <= 1:
        return [_fit_candidate(problem, *job, max_nfev=max_nfev) for job in jobs]
    batch = _Lockstep(problem, len(jobs))
    results: list[Candidate | None] = [None] * len(jobs)
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            results[i] = _fit_candidate(problem, *jobs[i], max_nfev=max_nfev,
                                        resid=lambda rows, starts, i=i: batch.call(i, rows, starts))
        except BaseException as exc:
            errors.append(exc)
        finally:
            batch.leave(i)

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return results  # type: ignore[return-value]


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


def _per_window_costs(problem: Problem, th: np.ndarray) -> np.ndarray:
    """``(2, W)`` per-window costs of ``th`` without its effect and with it from the start."""
    i_on = param_index("onset")
    never, always = th.copy(), th.copy()
    never[i_on], always[i_on] = 1e12, -np.inf
    return np.sum(problem.residuals(np.array([never, always])) ** 2, axis=(2, 3))


def _onset_costs(problem: Problem, th: np.ndarray, onsets: np.ndarray, cw: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cost of ``th`` started at each of ``onsets`` [s], flying only the windows it changes.

    Every window is simulated on its own from its recorded initial state, so the cost of a
    model is the sum of per-window costs. With an onset ``t``, a window that ends before
    ``t`` flies the model without the effect, and one whose actuator warm-up starts after
    ``t`` flies it as if the effect were there from the start; only the windows around
    ``t`` differ. Those two whole-flight rows are flown once and only the few windows near
    the onsets once per onset.

    Parameters
    ----------
    th : the model's parameter vector (its onset column is replaced).
    onsets : ``(G,)`` onset times [s].
    cw : :func:`_per_window_costs` of the same ``th``, or None (computed here).

    Returns
    -------
    costs : ``(G,)`` total cost at each onset (equal to flying every window).
    per_window : ``(2, W)`` per-window costs without the effect and with it from the start.
    """
    i_on = param_index("onset")
    if cw is None:
        cw = _per_window_costs(problem, th)
    t_w, ws, dt = problem.window_times, problem.window_s, problem.flight.arrays.dt
    h = dt / problem.substeps
    tau = max(th[param_index(f"tau_{c}")] for c in "eart")
    delay = max(th[param_index(f"delay_{c}")] for c in "eart")
    pre = warmup_steps(max(tau, 0.0), max(delay, 0.0), h) * h
    lo, hi = float(np.min(onsets)), float(np.max(onsets))
    near = (t_w - pre - 2 * dt < hi) & (t_w + ws + 2 * dt > lo)
    before = ~near & (t_w + ws <= lo)  # the window ends before the effect starts
    after = ~near & ~before  # the effect starts before the window's warm-up
    costs = np.full(onsets.size, float(cw[0, before].sum() + cw[1, after].sum()))
    if np.any(near):
        rows = []
        for tg in onsets:
            r = th.copy()
            r[i_on] = tg
            rows.append(r)
        costs += _cost(problem.residuals(np.array(rows), problem.starts[near]))
    return costs, cw


def _onset_estimate(problem: Problem, base: np.ndarray, cand: Candidate) -> tuple[float, float]:
    """Onset [s] and its uncertainty [s]: the change point on the window starts, then a 0.1 s
    grid around the best."""
    w = problem.window_s
    W = problem.starts.size
    # the change point over window starts (at least three windows after the onset): the
    # windows before it without the effect, those from it on with it
    th = cand.apply(base)
    cw = _per_window_costs(problem, th)
    split = np.concatenate([[0.0], np.cumsum(cw[0])])[1 : W - 2] + np.cumsum(cw[1][::-1])[::-1][1 : W - 2]
    t_guess = float(problem.window_times[1 + int(np.argmin(split))])
    grid = np.arange(t_guess - w, t_guess + w + 1e-9, 0.1)
    grid = grid[(grid > problem.flight.time_s[0]) & (grid < problem.flight.time_s[-1])]
    costs, _ = _onset_costs(problem, th, grid, cw)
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
    return t_best, max(spread, 0.05)


def _refine_onset(problem: Problem, base: np.ndarray, cand: Candidate) -> Candidate:
    """:func:`_onset_estimate`, then the effect refitted at that onset."""
    t_best, sigma = _onset_estimate(problem, base, cand)
    refit = _fit_candidate(problem, base, cand.entries, cand.values, t_best)
    refit.onset_sigma_s = sigma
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
    if refit.cost >= cand.cost:
        return cand
    if refit.onset_s is not None:
        # The onset stays where it was estimated, but its uncertainty is a property of the
        # model now fitted at it (the width of the interval of onsets its cost cannot tell
        # apart), whichever form won: re-measured on the refitted model's own profile.
        refit.onset_sigma_s = _onset_estimate(problem, base, refit)[1]
    return refit


#: A vertical wind is refitted on each half of the windows split by these window means; a
#: lift error looks like a vertical wind proportional to the airspeed (an alpha offset
#: times Va), a thrust error like one that changes with the throttle (excess power / weight).
_VERTICAL_SPLITS = ("airspeed", "throttle", "heading")
#: Smallest disagreement between two halves' vertical winds that is called one [m/s].
_VERTICAL_TOL_M_S = 0.1
#: An autopilot wind whose vertical part never exceeds this is not an estimate of it [m/s]:
#: ArduPilot's EKF2 and EKF3 send WIND.speed_z = 0 (NavEKF3_core::getWind: wind.z = 0,
#: "currently don't estimate this").
_AUTOPILOT_NO_VERTICAL_M_S = 0.05


def _window_means(problem: Problem, x: np.ndarray) -> np.ndarray:
    n = problem.n_steps
    with np.errstate(all="ignore"):
        return np.array([np.nanmean(x[s : s + n + 1]) for s in problem.starts])


def _half_fits(problem: Problem, base: np.ndarray, cand: Candidate, x: np.ndarray
               ) -> tuple[list[Candidate], float, float] | None:
    """``cand`` refitted on each half of the windows split at the median of the signal ``x``
    (its window means): the two fits (lower half first) and the halves' mean ``x``; None when
    ``x`` does not vary or a half has fewer than 3 windows."""
    x_w = _window_means(problem, x)
    ok = np.isfinite(x_w)
    if not ok.any() or float(np.ptp(x_w[ok])) < 1e-6:
        return None
    med = float(np.median(x_w[ok]))
    lo, hi = ok & (x_w <= med), ok & (x_w > med)
    if min(np.count_nonzero(lo), np.count_nonzero(hi)) < 3:
        return None
    fits = [_fit_candidate(problem, base, cand.entries, cand.values, cand.onset_s,
                           starts=problem.starts[h], max_nfev=6) for h in (lo, hi)]
    return fits, float(np.mean(x_w[lo])), float(np.mean(x_w[hi]))


def _vertical_wind(problem: Problem, base: np.ndarray, cand: Candidate, n_eff: float) -> Candidate:
    """The steady wind with its vertical component held at 0 unless the data evidence it.

    In the windowed simulations a steady vertical wind ``wd`` and an error of the lift or of
    the thrust are nearly the same thing: an updraft raises the air-relative angle of attack
    by ``-wd / Va`` (more lift) and the air-relative climb rate by ``wd`` (less power needed),
    so a fit that may move ``wd`` soaks up a lift or thrust model error (on the ArduPlane SITL
    flight identified from its first half, -0.64 m/s with truth 0). What tells them apart is
    that a vertical wind is a property of the air mass: the same ``wd`` at every airspeed,
    throttle and heading. A lift error (an alpha offset ``delta_alpha``) looks like a vertical
    wind of ``Va delta_alpha`` (or, for a lift-slope error, one growing with alpha, i.e. at low
    airspeed); a thrust or drag error like one of ``delta_T Va / (m g)``, changing with the
    throttle. The vertical component is kept only when

    - it departs from 0 by more than its detectability floor,
    - it is significant on its own: an F-test of the wind with ``wd`` free against the wind
      with ``wd = 0`` rejects at p < :data:`P_VALUE` and it removes at least
      :data:`MIN_REL` of the cost the horizontal wind leaves,
    - refitted on each half of the windows split by airspeed, by throttle and by heading
      (along the horizontal wind: upwind against downwind), the halves agree within
      ``max(3 sigma, 0.1 m/s)``, and at least one of the airspeed or throttle splits could
      have seen a proportional (lift or thrust) error: the difference such an error predicts,
      ``wd (x_hi - x_lo) / x_mid``, is at least twice that tolerance (or, failing that, the
      autopilot's estimate below confirms it),
    - it agrees with the autopilot's own vertical wind estimate where the recording has one
      (``max(0.3 m/s, 35 %)``); a WIND message whose vertical part is identically zero is not
      an estimate (EKF2/EKF3 do not estimate it) and is neither evidence for nor against.
      An agreeing estimate stands in for an informative split (a flight flown at one
      airspeed and throttle cannot tell the two apart by itself).

    Otherwise the horizontal wind is refitted with ``wd = 0`` and the candidate records the
    fitted value and the reason in ``held["wd"]``. Returns ``cand`` itself when ``wd`` stays.
    """
    entry = cand.entries[0]
    names = [p.json_name for p in entry.params]
    if "wd" not in names:
        return cand
    i_wd = names.index("wd")
    prm = entry.params[i_wd]
    wd = float(cand.values[i_wd])
    sig = float(cand.sigma[i_wd]) if cand.sigma.size > i_wd else float("nan")
    horizontal = replace(entry, params=tuple(p for p in entry.params if p.json_name != "wd"))
    keep = [i for i in range(len(names)) if i != i_wd]
    held = _fit_candidate(problem, base, (horizontal,), cand.values[keep], cand.onset_s)
    held.onset_sigma_s = cand.onset_sigma_s
    reasons: list[str] = []
    if abs(wd - prm.nominal) < prm.floor:
        reasons.append(f"below its {prm.floor:.1f} m/s detectability floor")
    else:
        J0, J1 = held.cost, cand.cost
        dof = max(n_eff - cand.values.size, 1.0)
        F = max(J0 - J1, 0.0) / max(J1 / dof, 1e-300)
        pval = float(stats.f.sf(F, 1, dof))
        rel = (J0 - J1) / max(J0, 1e-300)
        if pval > P_VALUE or rel < MIN_REL:
            reasons.append(f"it removes only {100 * rel:.1f} % of the cost the horizontal wind leaves "
                           f"(F-test p = {pval:.2g})")
        agrees, disagreement = _autopilot_vertical(problem.flight, wd)
        reasons += disagreement
        if not reasons:
            inconsistent, informative = _vertical_regimes(problem, base, cand, i_wd)
            reasons += inconsistent
            if not reasons and not informative and not agrees:
                reasons.append("the flight's airspeed and throttle vary too little to tell a vertical "
                               "wind from a lift or thrust model error, and the recording has no "
                               "vertical wind estimate of the autopilot's to confirm it")
    if not reasons:
        return cand
    held.held = {"wd": {"fitted": round(wd, 4), "sigma": round(sig, 4) if math.isfinite(sig) else None,
                        "reason": "; ".join(reasons)}}
    return held


def _autopilot_vertical(flight: Flight, wd: float) -> tuple[bool, list[str]]:
    """``wd`` against the autopilot's vertical wind estimate: (agrees, [disagreement]).

    Both are empty/False when the recording has no such estimate: no WIND, or a WIND whose
    vertical part is identically zero (EKF2/EKF3 do not estimate it).
    """
    if flight.wind_autopilot is None:
        return False, []
    w = flight.wind_autopilot[flight.airborne, 2]
    w = w[np.isfinite(w)]
    if not w.size or float(np.max(np.abs(w))) < _AUTOPILOT_NO_VERTICAL_M_S:
        return False, []
    ref = float(np.median(w))
    if abs(wd - ref) > max(0.3, 0.35 * abs(ref)):
        return False, [f"the autopilot's WIND estimate has a vertical wind of {ref:+.2f} m/s"]
    return True, []


def _vertical_regimes(problem: Problem, base: np.ndarray, cand: Candidate, i_wd: int
                      ) -> tuple[list[str], list[str]]:
    """Whether the fitted vertical wind is one air-mass velocity.

    See :func:`_vertical_wind`: the wind is refitted on each half of the windows per split.
    Returns (reasons it is not: empty when every split agrees, the splits that could have
    seen a lift or thrust error).
    """
    a = problem.flight.arrays
    speed = a.Va if problem.flight.pitot_ok else np.linalg.norm(a.v_ned, axis=1)
    value = dict(zip((p.json_name for p in cand.entries[0].params), cand.values, strict=True))
    wn, we = float(value["wn"]), float(value["we"])
    w_dir = math.atan2(we, wn) if math.hypot(wn, we) > 0.5 else 0.0
    x_of = {
        "airspeed": (speed, "m/s", 1.0),
        "throttle": (a.delta_cmd[:, 3], "%", 100.0),
        # +1 flying downwind, -1 upwind (north against south without a horizontal wind)
        "heading": (np.cos(a.euler[:, 2] - w_dir), "", 1.0),
    }
    informative = []
    reasons = []
    for name in _VERTICAL_SPLITS:
        x, unit, scale = x_of[name]
        split = _half_fits(problem, base, cand, x)
        if split is None:
            continue
        fits, x_lo, x_hi = split
        v_lo, v_hi = (float(f.values[i_wd]) for f in fits)
        s = float(np.hypot(*(f.sigma[i_wd] if f.sigma.size > i_wd else np.nan for f in fits)))
        tol = max(3.0 * s, _VERTICAL_TOL_M_S) if math.isfinite(s) else math.inf
        if abs(v_hi - v_lo) > tol:
            label = {"airspeed": "slower and the faster", "throttle": "lower- and the higher-throttle",
                     "heading": "upwind and the downwind"}[name]
            where = (f" (mean {name} {x_lo * scale:.0f} and {x_hi * scale:.0f} {unit})"
                     if name != "heading" else "")
            reasons.append(f"refitted on the {label} half of the windows it is {v_lo:+.2f} and "
                           f"{v_hi:+.2f} m/s{where}: an air-mass velocity is the same in every "
                           "regime, a lift or thrust model error is not")
            break
        if name != "heading":
            x_mid = 0.5 * (x_lo + x_hi)
            predicted = abs(float(cand.values[i_wd])) * abs(x_hi - x_lo) / max(abs(x_mid), 1e-9)
            if predicted >= 2.0 * tol:
                informative.append(name)
    return reasons, informative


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
        fitted = _fit_ranked(problem, base_theta, ranked[:top_k], ranked_start, cost_now, progress)
        fitted = [(_decide(problem, cand, cost_now, noise_cost, n_eff), cand) for cand in fitted]
        if not fitted:
            break
        fitted.sort(key=lambda dc: dc[1].cost)
        good = [dc for dc in fitted if dc[0].significant]
        if not good:
            rejected_best = fitted[0][0]
            break
        # the lowest-cost candidate that predicts the windows it was not fitted on (the
        # others, if any, are not looked at: only the first that passes enters)
        chosen = next((dc for dc in good if _cross_validates(problem, base_theta, dc[1], dc[0])), None)
        if chosen is None:
            rejected_best = fitted[0][0]
            break
        dec, cand = chosen
        form = _lag_or_delay(problem, base_theta, cand)
        if form is not cand:
            dec2 = _decide(problem, form, cost_now, noise_cost, n_eff)
            if dec2.significant and _cross_validates(problem, base_theta, form, dec2):
                dec, cand = dec2, form
        if cand.onset_s is None and problem.starts.size >= 4:
            # an effect found from the start may still have begun part-way (a failure)
            _progress(progress, f"onset of {cand.entries[0].key}")
            late = _refine_onset(problem, base_theta, cand)
            not_early = late.onset_s >= problem.window_times[0] + 2 * problem.window_s
            if not_early and (cand.cost - late.cost) / max(late.cost, 1e-12) > 0.02 and \
                    n_eff * math.log(cand.cost / late.cost) > 2 * math.log(n_eff):
                dec2 = _decide(problem, late, cost_now, noise_cost, n_eff)
                if dec2.significant:
                    dec, cand = dec2, late
        if cand.entries[0].effect == "wind" and len(cand.entries) == 1:
            _progress(progress, "vertical wind: its own evidence")
            held = _vertical_wind(problem, base_theta, cand, n_eff)
            if held is not cand:
                dec2 = _decide(problem, held, cost_now, noise_cost, n_eff)
                if not dec2.significant:  # the wind was its vertical part: nothing left to claim
                    rejected_best = dec2
                    break
                dec, cand = dec2, held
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


def _fit_ranked(problem: Problem, base: np.ndarray, ranked: list, ranked_start: list, cost_now: float,
                progress=None) -> list[Candidate]:
    """Fit the best-ranked screened candidates (in lockstep, :func:`_fit_many`).

    A candidate whose screening found an onset is fitted both from that onset and from the
    start; its onset is then refined (:func:`_onset_estimate`) and the effect refitted there;
    the onset is kept only if it pays for itself. A screened reduction far below the
    selection threshold will not pass it after a fit, and one far below the first-ranked
    candidate's fitted reduction will not be selected (the lowest fitted cost is): those are
    not fitted. "Far" is :data:`_SCREEN_TOLERANCE` (the one-parameter effects' gains include
    costs evaluated on a grid over their plausible range, not only linearised ones).
    """
    todo = []
    for rank, (gain, entry, s_idx, delta) in enumerate(ranked):
        if gain <= 0 or (rank > 0 and gain < _SCREEN_TOLERANCE * MIN_REL * cost_now):
            continue
        x_base = np.array([base[param_index(c)] for c in entry.columns()])
        onset = None if s_idx is None else float(problem.window_times[s_idx])
        x0s = None
        if onset is not None:
            x0s = x_base + next(d for g, e, s, d in ranked_start if e.key == entry.key)
        x0 = x_base + delta
        todo.append((gain, entry, x0, onset, x0s))

    def fit(items):
        jobs = []
        for _g, entry, x0, onset, x0s in items:
            jobs.append((base, (entry,), x0, onset))
            if onset is not None:
                jobs.append((base, (entry,), x0s, None))
        if items:
            _progress(progress, "fitting " + ", ".join(it[1].key for it in items))
        done = iter(_fit_many(problem, jobs))
        return [(next(done), next(done) if it[3] is not None else None) for it in items]

    first = fit(todo[:1])
    best_drop = max([cost_now - c.cost for pair in first for c in pair if c is not None], default=0.0)
    rest = [it for it in todo[1:] if it[0] >= _SCREEN_TOLERANCE * best_drop]
    pairs = first + fit(rest)
    # onsets: estimated one by one, refitted in lockstep
    late = [i for i, (_c, fs) in enumerate(pairs) if fs is not None]
    estimates = [_onset_estimate(problem, base, pairs[i][0]) for i in late]
    refits = _fit_many(problem, [(base, pairs[i][0].entries, pairs[i][0].values, t)
                                 for i, (t, _s) in zip(late, estimates, strict=True)])
    out = []
    for i, (cand, from_start) in enumerate(pairs):
        if from_start is not None:
            k = late.index(i)
            cand = refits[k]
            cand.onset_sigma_s = estimates[k][1]
            # the onset is a parameter too: keep it only if it pays for itself
            early = cand.onset_s is None or cand.onset_s < problem.window_times[0] + 2 * problem.window_s
            if early or (from_start.cost - cand.cost) / max(cand.cost, 1e-12) < 0.03:
                cand = from_start
        out.append(cand)
    return out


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
