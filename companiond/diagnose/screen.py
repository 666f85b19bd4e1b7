"""Stage 3, screen: every catalog effect, from the start and from every window on, at once.

Theory of operation
-------------------
At the current model the Jacobian of the windows' residuals with respect to every catalog
parameter and every sensor offset is taken by finite differences in one batch (one extra
candidate per parameter). The sensor offsets are profiled out (each effect's Jacobian and
the residual projected off their directions), and per window ``w`` the normal equations
``A_w = J_w^T J_w``, ``g_w = J_w^T r_w`` give, for each effect, the Gauss-Newton step over
any run of windows: all of them (present from the start) or the windows from ``s`` on (it
starts at window ``s``: a change point). Each is scored by the decision rule's statistic
(rule.py) on the linearised fit, ``T^2 = g^T V^-1 g`` with the window-pooled score variance,
and its p-value against its share of the false-alarm probability says whether the rule would
claim it. The entries it would claim are ranked by the cost reduction they are expected to
give (far beyond their level, p-values say how many windows saw an effect, not which one
explains the recording: select.py weighs the fitted ones the same way), the others by
p-value over level.

One-parameter effects are also flown on a coarse grid over their plausible range, and the
wind at the recording's own wind evidence, over the whole flight and after the change point
of that evidence (large effects are far outside the linearisation), on every second window;
their cost reductions are scored with the flight's own ratio of cost reduction to statistic.

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from companiond.diagnose.catalog import CatalogEntry
from companiond.diagnose.fit import Model
from companiond.diagnose.rule import Rule, score_variance
from companiond.identify.wind import wind_evidence, wind_series
from companiond.identify.windows import SENSOR_BIAS_COLUMNS, Windows, param_index

__all__ = ["GRID_POINTS", "Screened", "screen"]

#: Points of the coarse grid over a one-parameter effect's plausible range.
GRID_POINTS = 7
#: The grid flies every GRID_STRIDE-th window: each grid point is a large departure whose
#: cost change is many times the noise, so a subset measures it as well as all windows.
GRID_STRIDE = 2
_NUISANCE_STEP = 1e-3


@dataclass(frozen=True, slots=True)
class Screened:
    """One catalog effect as the screening sees it.

    Attributes
    ----------
    entry : the catalog entry.
    p_value : the rule's p-value of its linearised fit (best of from the start and from a
        window on).
    onset_index : the window it starts at, or None (from the start).
    x0 : starting values for the fit (nominal plus the Gauss-Newton or grid step).
    x0_start : starting values of the from-the-start fit (the same when ``onset_index`` is None).
    p_start : the p-value from the start.
    gain : the cost reduction the chosen hypothesis is expected to give (its quadratic model
        at the step held to the plausible range, or the grid point's flown reduction).
    """

    entry: CatalogEntry
    p_value: float
    onset_index: int | None
    x0: np.ndarray
    x0_start: np.ndarray
    p_start: float
    gain: float = 0.0

    def ratio(self, rule: Rule) -> float:
        """p-value over its level: below 1 the linearised fit would be claimed."""
        return self.p_value / rule.level(self.onset_index is not None)


def _f_pvalue(t2: float, p: int, W: float) -> float:
    dof2 = max(W - p, 1)
    F = t2 * dof2 / (p * max(W - 1, 1))
    return float(stats.f.sf(max(F, 0.0), p, dof2))


def _t2(A: np.ndarray, V: np.ndarray, delta: np.ndarray, negligible: np.ndarray, reg: float) -> float:
    """The rule's statistic of a linearised step ``delta``: beyond the negligible departure,
    with the information ``A`` and score variance ``V`` (``Cov = A^-1 V A^-1``)."""
    d = np.sign(delta) * np.maximum(np.abs(delta) - negligible, 0.0)
    Ad = A @ d
    return float(Ad @ np.linalg.solve(V + reg * np.eye(d.size), Ad))


def screen(windows: Windows, catalog: tuple[CatalogEntry, ...], model: Model, exclude: set[str],
           rule: Rule) -> tuple[Screened, ...]:
    """The catalog entries not in ``exclude``, ranked by p-value over level (best first)."""
    entries = [e for e in catalog if e.key not in exclude]
    if not entries:
        return ()
    cols = sorted({p.column for e in entries for p in e.params})
    steps = {p.column: p.step for e in entries for p in e.params}
    slots = model.slot_map  # the entries' columns, not in it, are on from the start
    base = model.theta
    rows = [base]
    for c in cols:
        th = base.copy()
        th[param_index(c)] += steps[c]
        rows.append(th)
    for c in SENSOR_BIAS_COLUMNS:
        th = base.copy()
        th[param_index(c)] += _NUISANCE_STEP
        rows.append(th)
    r = windows.residuals(np.array(rows), onset_slot=slots)
    W = r.shape[1]
    r0 = r[0].reshape(W, -1)
    jac = {c: (r[1 + i].reshape(W, -1) - r0) / steps[c] for i, c in enumerate(cols)}
    Jn = np.stack([(r[1 + len(cols) + i].reshape(W, -1) - r0) / _NUISANCE_STEP
                   for i in range(len(SENSOR_BIAS_COLUMNS))], axis=-1)  # (W, L, 5)
    An = np.einsum("wki,wkj->ij", Jn, Jn)
    An_inv = np.linalg.pinv(An)

    def profiled(X):  # (W, L, q) off the sensor offsets' directions
        return X - np.einsum("wki,iq->wkq", Jn, An_inv @ np.einsum("wki,wkq->iq", Jn, X))

    r0p = profiled(r0[..., None])[..., 0]
    follows = windows.follows
    out: list[Screened] = []
    kappa = []  # cost reduction per unit of statistic, per entry (the flight's noise scale)
    for e in entries:
        Jw = profiled(np.stack([jac[c] for c in e.columns()], axis=-1))  # (W, L, p)
        p = Jw.shape[-1]
        A_w = np.einsum("wki,wkj->wij", Jw, Jw)
        g_w = np.einsum("wki,wk->wi", Jw, r0p)
        A, g = A_w.sum(0), g_w.sum(0)
        reg = 1e-9 * np.trace(A) / p + 1e-300
        delta = -np.linalg.solve(A + reg * np.eye(p), g)
        gain = float(-g @ delta)
        resid_alt = r0p + np.einsum("wki,i->wk", Jw, delta)
        M = np.einsum("wki,vk->wvi", Jw, resid_alt)
        K_w = np.einsum("wvi,wvj->wij", M, M) / W  # per window: its share of the score variance
        V, W_eff = score_variance(Jw, resid_alt, follows)  # with the correlation between windows
        # the onsets' variances are their windows' shares, inflated as the whole flight's is
        K_w = K_w * (np.trace(V) / max(float(np.trace(K_w.sum(0))), 1e-300))
        neg = np.array([q.negligible for q in e.params])
        t2 = _t2(A, V, delta, neg, reg)
        p_start = _f_pvalue(t2, p, W_eff)
        t2_raw = float(g @ np.linalg.solve(V + reg * np.eye(p), g))
        if t2_raw > 0 and gain > 0:
            kappa.append(gain / t2_raw)
        x_nom = np.array([base[param_index(c)] for c in e.columns()])
        lo = np.array([q.plausible_lo for q in e.params])
        hi = np.array([q.plausible_hi for q in e.params])
        gain_start = _quadratic_gain(A, g, _held(delta, x_nom, lo, hi))
        best = (p_start / rule.level(False), p_start, None, x_nom + delta, gain_start)
        if W >= 4:
            A_c = np.cumsum(A_w[::-1], axis=0)[::-1]
            g_c = np.cumsum(g_w[::-1], axis=0)[::-1]
            K_c = np.cumsum(K_w[::-1], axis=0)[::-1]
            for s in range(1, W - 2):
                ds = -np.linalg.solve(A_c[s] + reg * np.eye(p), g_c[s])
                ps = _f_pvalue(_t2(A_c[s], K_c[s], ds, neg, reg), p, W_eff)
                if ps / rule.level(True) < best[0]:
                    best = (ps / rule.level(True), ps, s, x_nom + ds,
                            _quadratic_gain(A_c[s], g_c[s], _held(ds, x_nom, lo, hi)))
        out.append(Screened(e, best[1], best[2], best[3], x_nom + delta, p_start, best[4]))
    return tuple(sorted(_grid(windows, out, model, slots, r0, W, kappa, rule), key=lambda s: _rank(s, rule)))


def _rank(s: Screened, rule: Rule) -> tuple:
    """The order in which the screened entries are fitted: those the rule would claim first,
    the one expected to explain the most first (as select.py weighs the fitted ones: far
    beyond their level, the p-values of effects say how many windows saw them, not which
    explains the recording); then the others by p-value over level."""
    claimable = s.ratio(rule) < 1.0
    return (not claimable, -s.gain if claimable else s.ratio(rule))


def _held(step: np.ndarray, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``step`` from ``x`` held to the plausible range ``[lo, hi]``."""
    return np.clip(x + step, lo, hi) - x


def _quadratic_gain(A: np.ndarray, g: np.ndarray, step: np.ndarray) -> float:
    """Cost reduction of the quadratic model ``|r + J d|^2`` at the step ``d``."""
    return float(-(2.0 * g @ step + step @ A @ step))


def _grid(windows: Windows, screened: list[Screened], model: Model, slots, r0: np.ndarray, W: int,
          kappa: list[float], rule: Rule) -> list[Screened]:
    """The one-parameter entries flown on a coarse grid of their plausible range, and the wind
    at the recording's own wind evidence (a large wind is far outside the linearisation too):
    where such a point (from the start, or from a window on) scores better than the
    linearisation, it replaces it."""
    if not kappa:
        return screened
    k = float(np.median(kappa))
    base = model.theta
    grid_rows, keys = [], []
    for i, s in enumerate(screened):
        cols = s.entry.columns()
        points = []
        if len(s.entry.params) == 1:
            prm = s.entry.params[0]
            points = [np.array([v]) for v in np.linspace(prm.plausible_lo, prm.plausible_hi, GRID_POINTS)]
        elif s.entry.effect == "wind":
            lo = [p.plausible_lo for p in s.entry.params]
            hi = [p.plausible_hi for p in s.entry.params]
            points = [np.clip(w, lo, hi) for w in _wind_points(windows)]
        x_base = np.array([base[param_index(c)] for c in cols])
        steps = np.array([p.step for p in s.entry.params])
        for x in points:
            if np.all(np.abs(x - x_base) < 0.5 * steps):
                continue
            th = base.copy()
            th[[param_index(c) for c in cols]] = x
            grid_rows.append(th)
            keys.append((i, x))
    if not grid_rows:
        return screened
    sub = np.arange(0, W, GRID_STRIDE if W >= 4 * GRID_STRIDE else 1)
    Ws = sub.size
    rg = windows.residuals(np.array(grid_rows), windows.starts[sub], slots)
    cw0 = np.sum(r0**2, axis=1)[sub]
    cw = np.sum(rg.reshape(len(grid_rows), Ws, -1) ** 2, axis=2)
    scale = W / Ws
    out = list(screened)
    for gi, (i, x) in enumerate(keys):
        s = out[i]
        d = (cw0 - cw[gi]) * scale
        x_base = np.array([base[param_index(c)] for c in s.entry.columns()])
        dv = float(np.linalg.norm(x - x_base))
        neg = float(np.linalg.norm([p.negligible for p in s.entry.params]))
        beyond = max(dv - neg, 0.0) / max(dv, 1e-300)  # the statistic beyond negligible
        p = len(s.entry.params)
        for gain, s_idx in ((float(d.sum()), None), *_best_tail(d, sub)):
            if gain <= 0:
                continue
            pv = _f_pvalue(gain / k * beyond**2, p, W)
            onset = s_idx is not None
            if pv / rule.level(onset) < s.ratio(rule):
                s = Screened(s.entry, pv, s_idx, x, s.x0_start if onset else x,
                             s.p_start if onset else pv, gain)
        out[i] = s
    return out


def _wind_points(windows: Windows) -> list[np.ndarray]:
    """Horizontal winds the recording's own evidence (identify.wind) points at: over the
    whole flight, and after the change point of the windows' own wind evidence (the split of
    the per-window medians into two runs that leaves the least scatter), where a wind
    changes part-way."""
    flight = windows.flight
    ev = wind_evidence(flight)
    if ev is None:
        return []
    points = [np.asarray(ev.wind_ned[:2], float)]
    series = wind_series(flight)
    W = windows.starts.size
    if series is None or W < 6:
        return points
    w = series[0][:, :2]
    n = windows.n_steps
    per = []
    for s in windows.starts:
        seg = w[s : s + n + 1]
        seg = seg[np.all(np.isfinite(seg), axis=1) & flight.airborne[s : s + n + 1]]
        per.append(np.median(seg, axis=0) if seg.size else np.full(2, np.nan))
    per = np.array(per)
    ok = np.all(np.isfinite(per), axis=1)
    if np.count_nonzero(ok) < 6:
        return points
    v = per[ok]
    sse = [float(np.sum((v[:j] - v[:j].mean(0)) ** 2) + np.sum((v[j:] - v[j:].mean(0)) ** 2))
           for j in range(3, v.shape[0] - 2)]
    j = 3 + int(np.argmin(sse))
    points.append(np.median(v[j:], axis=0))
    return points


def _best_tail(d: np.ndarray, sub: np.ndarray) -> list[tuple[float, int]]:
    """The best "from window s on" cost reduction of per-window reductions ``d`` on ``sub``."""
    if d.size < 4:
        return []
    tail = np.cumsum(d[::-1])[::-1]
    j = int(np.argmax(tail[1 : d.size - 2])) + 1
    return [(float(tail[j]), int(sub[j]))] if math.isfinite(tail[j]) else []
