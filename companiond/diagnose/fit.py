"""Stage 4, fit: catalog effects fitted to the windows, one candidate at a time, with onsets.

Theory of operation
-------------------
A *model* is the nominal airframe plus the effects accepted so far plus the recording's own
sensor offsets (attitude and rate offsets, identify.windows.SENSOR_BIAS_COLUMNS: nuisance
parameters every model carries, so that a calibration error of a few mrad is not read as a
moment bias or an elevator offset). A *candidate* is the
model plus one catalog effect, fitted by bounded least squares (``scipy.optimize.
least_squares``, Jacobian by batched forward differences) within the effect's plausibility
bounds (catalog.py), optionally from an onset time on. Each accepted effect keeps its own
onset (its own onset column of the window model).

The sensor offsets are profiled out of every fit (variable projection: the residuals and
the Jacobian projected off the offsets' directions), so an effect is fitted and weighed on
what the offsets cannot explain. What the decision rule needs comes with every candidate
(rule.WindowEvidence): the per-window projected Jacobian and residual at the fitted values.

Onsets: the change point over window starts, then a 0.1 s grid around the best, keeping
the centre of the interval of onsets the cost cannot tell apart (an actuator effect is
invisible while its surface does not move); a window simulated from its recorded state
depends on the onset only when the onset falls inside it or its actuator warm-up, so each
onset costs only those windows. A lag and a transport delay of one actuator are compared by
the global minimum of each one's cost over the same windows (to first order in the
parameter their responses are the same, so only the data can choose).

Several candidates are fitted side by side in lockstep (:class:`_Lockstep`): a simulation
call costs nearly the same for a few rows as for a dozen, so fitting several costs about as
much as fitting one. Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import optimize

from companiond.diagnose.catalog import CatalogEntry, Param
from companiond.diagnose.rule import WindowEvidence, window_covariance
from companiond.identify.windows import (
    ONSET_COLUMNS,
    OUTPUT_CHANNELS,
    SENSOR_BIAS_COLUMNS,
    Windows,
    follows_of,
    nominal_params,
    param_index,
    simulate_windows,
    warmup_steps,
)
from companiond.model.airframe import Airframe

__all__ = ["NUISANCE_BOUND", "Candidate", "Model", "fit_candidate", "fit_many", "fit_nuisance",
           "lag_or_delay", "nominal_model", "onset_estimate", "refine_onset", "specific_force_misfit"]

#: Bounds of the sensor offsets [rad for the attitude, rad/s for the rates]: an EKF's attitude
#: is off by a few mrad and its bias-corrected rates by a mrad/s or two; anything larger is
#: not calibration.
NUISANCE_BOUND = 0.005
_NUISANCE_STEP = 1e-3
#: Iterations of the bounded least squares of a candidate (function evaluations).
FIT_NFEV = 8
#: Onset grid of the refinement [s].
ONSET_STEP_S = 0.1
#: Fractions of the starting step tried before a fit (the step itself, then halvings).
_BACKTRACK = (1.0, 0.5, 0.25, 0.125)


@dataclass(frozen=True, slots=True)
class Candidate:
    """A catalog effect (or several, jointly) fitted on top of a model.

    Attributes
    ----------
    entries : the catalog entries fitted.
    values : fitted values of the entries' parameters, concatenated.
    onset_s : time the effect starts [s from the first message], or None (from the start).
    cost : the weighted cost of the model with it.
    sigma : 1-sigma uncertainties of ``values`` (the decision rule's window covariance).
    onset_sigma_s : uncertainty of the onset [s], with an onset.
    slot : the onset column it starts at.
    evidence : what the decision rule weighs it by.
    beyond_bound : parameters the fit left on a plausibility bound while the cost still falls
        beyond it, as ``"name=value (bound b)"``.
    held : parameters held at nominal for want of their own evidence: json name ->
        ``{"fitted", "sigma", "reason"}`` (a wind's vertical part).
    cost_before : the cost of the model without it, on the same windows.
    """

    entries: tuple[CatalogEntry, ...]
    values: np.ndarray
    onset_s: float | None
    cost: float
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    onset_sigma_s: float | None = None
    slot: int = 0
    evidence: WindowEvidence | None = None
    beyond_bound: tuple[str, ...] = ()
    held: Mapping = field(default_factory=dict)
    cost_before: float = math.inf

    @property
    def params(self) -> tuple[Param, ...]:
        return tuple(p for e in self.entries for p in e.params)

    @property
    def columns(self) -> list[str]:
        return [p.column for p in self.params]

    @property
    def key(self) -> str:
        return "+".join(e.key for e in self.entries)

    def named(self) -> list[tuple[str, str, float, float]]:
        """``(entry key, json name, value, sigma)`` of every parameter."""
        out, i = [], 0
        for e in self.entries:
            for p in e.params:
                s = float(self.sigma[i]) if self.sigma.size > i else math.nan
                out.append((e.key, p.json_name, float(self.values[i]), s))
                i += 1
        return out


@dataclass(frozen=True, slots=True)
class Model:
    """The parameter vector the windows are flown with, and which onset column each column
    starts at (``slots``: column -> slot of ONSET_COLUMNS)."""

    theta: np.ndarray
    slots: tuple[tuple[str, int], ...] = ()
    effects: tuple[Candidate, ...] = ()

    @property
    def slot_map(self) -> dict[str, int]:
        return dict(self.slots)

    @property
    def next_slot(self) -> int:
        used = {s for _, s in self.slots}
        return next((i for i in range(len(ONSET_COLUMNS)) if i not in used), len(ONSET_COLUMNS) - 1)

    def row(self, columns, values, onset_s: float | None, slot: int) -> np.ndarray:
        """The model's vector with ``columns`` set to ``values`` starting at ``onset_s``."""
        th = self.theta.copy()
        th[[param_index(c) for c in columns]] = values
        if onset_s is not None:
            th[param_index(ONSET_COLUMNS[slot])] = onset_s
        return th

    def slots_with(self, columns, onset_s: float | None, slot: int) -> dict[str, int]:
        out = self.slot_map
        if onset_s is not None:
            out.update({c: slot for c in _grouped(columns)})
        return out

    def with_candidate(self, cand: Candidate) -> Model:
        slots = self.slots_with(cand.columns, cand.onset_s, cand.slot)
        return Model(self.row(cand.columns, cand.values, cand.onset_s, cand.slot),
                     tuple(sorted(slots.items())), (*self.effects, cand))

    def with_theta(self, theta: np.ndarray) -> Model:
        return replace(self, theta=theta)


def _grouped(columns) -> list[str]:
    """Columns that start together: a wind's three components are one effect."""
    cols = list(columns)
    if any(c.startswith("wind_") for c in cols):
        cols += [c for c in ("wind_n", "wind_e", "wind_d") if c not in cols]
    return cols


def nominal_model(airframe: Airframe) -> Model:
    return Model(nominal_params(airframe))


# --- sensor offsets ------------------------------------------------------------------------


def _nuisance_rows(model: Model, theta: np.ndarray) -> np.ndarray:
    rows = [theta]
    for c in SENSOR_BIAS_COLUMNS:
        th = theta.copy()
        th[param_index(c)] += _NUISANCE_STEP
        rows.append(th)
    return np.array(rows)


def fit_nuisance(windows: Windows, model: Model, max_nfev: int = 6) -> Model:
    """The model with its sensor offsets refitted (bounded least squares, the effects held)."""
    idx = [param_index(c) for c in SENSOR_BIAS_COLUMNS]
    slots = model.slot_map

    def both(x):
        th = model.theta.copy()
        th[idx] = x
        r = windows.residuals(_nuisance_rows(model, th), onset_slot=slots)
        f0 = r[0].ravel()
        J = np.stack([(r[1 + i].ravel() - f0) / _NUISANCE_STEP for i in range(len(idx))], axis=1)
        return f0, J

    cache: dict = {}

    def fun(x):
        key = tuple(np.round(x, 12))
        if key not in cache:
            cache.clear()
            cache[key] = both(x)
        return cache[key]

    x0 = np.clip(model.theta[idx], -NUISANCE_BOUND, NUISANCE_BOUND)
    res = optimize.least_squares(lambda x: fun(x)[0], x0, jac=lambda x: fun(x)[1],
                                 bounds=(-NUISANCE_BOUND, NUISANCE_BOUND), x_scale=_NUISANCE_STEP,
                                 max_nfev=max_nfev, method="trf", xtol=1e-3, ftol=1e-4)
    th = model.theta.copy()
    th[idx] = res.x
    return model.with_theta(th)


# --- one candidate ---------------------------------------------------------------------------


def fit_candidate(windows: Windows, model: Model, entries: tuple[CatalogEntry, ...], x0: np.ndarray,
                  onset_s: float | None, starts: np.ndarray | None = None, max_nfev: int = FIT_NFEV,
                  resid=None, slot: int | None = None, evidence: bool = True) -> Candidate:
    """Bounded least squares of ``entries``' parameters on top of ``model`` from ``x0``, the
    sensor offsets profiled out.

    The offsets act on the windows almost linearly (an attitude or rate offset moves the
    initial state and the compared output by itself), so they are profiled by variable
    projection: their Jacobian is taken once, at the starting values, and every residual is
    projected off its columns (what the offsets explain is not the effect's to explain).

    ``starts``: fit on these windows only. ``resid(rows, starts, slots)`` flies the candidate
    rows (default the windows' residuals; :func:`fit_many` batches several fits). With
    ``evidence`` the result carries the decision rule's window evidence and uncertainties.
    """
    resid = windows.residuals if resid is None else resid
    params = [p for e in entries for p in e.params]
    cols = [p.column for p in params]
    lo = np.array([p.plausible_lo for p in params])
    hi = np.array([p.plausible_hi for p in params])
    steps = np.array([p.step for p in params])
    slot = model.next_slot if slot is None else slot
    slots = model.slots_with(cols, onset_s, slot)
    x0 = np.clip(np.asarray(x0, float), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    cache: dict = {}

    def theta_of(x):
        return model.row(cols, x, onset_s, slot)

    # A linearised step can overshoot into a region the model flies far worse than without the
    # effect (a roll damping past zero: the windows diverge): start from the best of the step
    # and its halvings towards the model's own values; the offsets' Jacobian at the model's
    # values, all in one batch.
    x_model = np.clip(model.theta[[param_index(c) for c in cols]], lo, hi)
    trials = [np.clip(x_model + f * (x0 - x_model), lo, hi) for f in _BACKTRACK]
    th_model = model.row(cols, x_model, None, slot)
    first = resid(np.concatenate([_nuisance_rows(model, th_model), [theta_of(x) for x in trials]]),
                  starts, slots)
    n_nu = len(SENSOR_BIAS_COLUMNS)
    r_model = first[0].ravel()
    Jn = np.stack([(first[1 + i].ravel() - r_model) / _NUISANCE_STEP for i in range(n_nu)], axis=1)
    Q, _ = np.linalg.qr(Jn)

    def project(v):  # off the offsets' directions
        return v - Q @ (Q.T @ v)

    rm = project(r_model)
    cost_before = float(rm @ rm)
    trial_costs = [float(project(first[1 + n_nu + i].ravel()) @ project(first[1 + n_nu + i].ravel()))
                   for i in range(len(trials))]
    x0 = np.clip(trials[int(np.argmin(trial_costs))], lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

    def both(x):
        key = tuple(np.round(x, 12))
        if key in cache:
            return cache[key]
        rows = [theta_of(x)]
        h = np.where(hi - x > steps, steps, -steps)
        for i in range(x.size):
            xi = x.copy()
            xi[i] += h[i]
            rows.append(theta_of(xi))
        r = resid(np.array(rows), starts, slots)
        f0 = project(r[0].ravel())
        J = np.stack([(project(r[1 + i].ravel()) - f0) / h[i] for i in range(x.size)], axis=1)
        cache.clear()
        cache[key] = (f0, J, r.shape[1:])
        return cache[key]

    res = optimize.least_squares(lambda x: both(x)[0], x0, jac=lambda x: both(x)[1],
                                 bounds=(lo, hi), x_scale=steps * 10, max_nfev=max_nfev,
                                 method="trf", xtol=1e-4, ftol=1e-5)
    x = res.x.copy()
    f0, J, shape = both(x)
    cost = float(f0 @ f0)
    # A value left on a plausibility bound while the cost still falls beyond it: the data ask
    # for more than this effect can physically be (checks.py weighs it).
    beyond = []
    for i, p in enumerate(params):
        for bound, out in ((p.plausible_lo, -1.0), (p.plausible_hi, 1.0)):
            if abs(x[i] - bound) > p.step:
                continue
            x_out = x.copy()
            x_out[i] = bound + out * p.step
            r_out = project(resid(np.array([theta_of(x_out)]), starts, slots)[0].ravel())
            if float(r_out @ r_out) < cost:
                beyond.append(f"{p.json_name}={x[i]:.4g} (bound {bound:.4g})")
    cand = Candidate(entries, x, onset_s, cost, np.full(x.size, math.nan), slot=slot,
                     beyond_bound=tuple(beyond), cost_before=cost_before)
    if not evidence:
        return cand
    nominal = np.array([q.nominal for q in params])
    follows = follows_of(windows.flight, windows.starts if starts is None else starts)
    W = shape[0]
    ev = WindowEvidence(jac=J.reshape(W, -1, x.size), resid=f0.reshape(W, -1), delta=x - nominal,
                        follows=follows, negligible=np.array([q.negligible for q in params]))
    sigma = np.sqrt(np.maximum(np.diag(window_covariance(ev)), 0.0))
    return replace(cand, sigma=sigma, evidence=ev)


# --- the accelerometers at the recorded states ------------------------------------------------

#: The recorded states the accelerometers are compared at: every this many samples of every
#: window (a force changes at the sample it acts; the samples between add only their noise).
FORCE_STRIDE = 5
_ACCEL_CHANNELS = ("ax", "ay", "az")


def specific_force_misfit(windows: Windows, model: Model, cands: list[Candidate]) -> np.ndarray | None:
    """``(len(cands),)`` how badly the model with each candidate predicts the accelerometers at
    the recorded states, or None when the recording has no accelerometers.

    At a recorded state the specific force is the model's forces over its mass, with no
    integration in between: a mass, thrust or drag error, or a wind (through the angle of
    attack and sideslip it changes), shows there at once, while a moment (a moment bias, a
    surface offset) changes no force until it has turned the aircraft. The windows'
    integrated outputs see both alike, the accelerometers tell them apart. Each axis's
    residual has its own mean taken out (the accelerometer's bias), and the misfit is the
    mean over the axes of the log of the residual sum of squares (a Gaussian likelihood per
    axis with its own unknown variance)."""
    a = windows.flight.arrays
    if not np.any(np.isfinite(a.accel_b)) or not cands:
        return None
    starts = (windows.starts[:, None] + np.arange(0, windows.n_steps, FORCE_STRIDE)[None, :]).ravel()
    rows, slot_maps = [], []
    for c in cands:
        m = model.with_candidate(c)
        rows.append(m.theta)
        slot_maps.append(m.slot_map)
    ia = [OUTPUT_CHANNELS.index(c) for c in _ACCEL_CHANNELS]
    out = np.empty(len(cands))
    with np.errstate(all="ignore"):
        for i, (row, slots) in enumerate(zip(rows, slot_maps, strict=True)):
            pred, meas = simulate_windows(a, starts, 1, windows.airframe, row[None], windows.substeps,
                                          with_accel=True, onset_slot=slots)
            e = pred[0, :, 0][:, ia] - meas[0, :, 0][:, ia]
            e = e[np.all(np.isfinite(e), axis=1)]
            if e.shape[0] < 10:
                return None
            e = e - e.mean(axis=0)
            out[i] = float(np.mean(np.log(np.maximum(np.sum(e**2, axis=0), 1e-300))))
    return out


# --- several in lockstep ---------------------------------------------------------------------


class _Lockstep:
    """Residuals for fits run side by side: each round, the candidate rows every running fit
    asks for are flown as one batch (rows of different onset slots are flown per slot map).
    Every row is simulated on its own, so each fit sees exactly the residuals it would alone."""

    def __init__(self, windows: Windows, n: int) -> None:
        self.windows = windows
        self.cv = threading.Condition()
        self.active = set(range(n))
        self.pending: dict[int, tuple] = {}
        self.out: dict[int, object] = {}

    def call(self, slot: int, rows: np.ndarray, starts=None, slots=None) -> np.ndarray:
        with self.cv:
            self.pending[slot] = (rows, starts, slots)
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
        groups: dict = {}
        for k, (_, starts, slots) in self.pending.items():
            key = (None if starts is None else np.asarray(starts).tobytes(),
                   tuple(sorted((slots or {}).items())))
            groups.setdefault(key, []).append(k)
        for ks in groups.values():
            _, starts, slots = self.pending[ks[0]]
            try:
                r = self.windows.residuals(np.concatenate([self.pending[k][0] for k in ks]), starts, slots)
            except BaseException as exc:  # handed to every waiting fit, which raises it
                r = exc
            i = 0
            for k in ks:
                m = len(self.pending[k][0])
                self.out[k] = r if isinstance(r, BaseException) else r[i : i + m]
                i += m
        self.pending.clear()
        self.cv.notify_all()


def fit_many(windows: Windows, model: Model, jobs: list[tuple], max_nfev: int = FIT_NFEV) -> list[Candidate]:
    """:func:`fit_candidate` of every ``(entries, x0, onset_s)`` in ``jobs`` in lockstep; the
    results are those of fitting each alone."""
    if len(jobs) <= 1:
        return [fit_candidate(windows, model, *job, max_nfev=max_nfev) for job in jobs]
    batch = _Lockstep(windows, len(jobs))
    results: list[Candidate | None] = [None] * len(jobs)
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            def resid(rows, starts, slots, i=i):
                return batch.call(i, rows, starts, slots)

            results[i] = fit_candidate(windows, model, *jobs[i], max_nfev=max_nfev, resid=resid)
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


# --- onsets ----------------------------------------------------------------------------------


def _cost(r: np.ndarray) -> np.ndarray:
    return np.sum(r.reshape(r.shape[0], -1) ** 2, axis=1)


def _per_window_costs(windows: Windows, model: Model, cand: Candidate) -> np.ndarray:
    """``(2, W)`` per-window costs of the model with ``cand`` never on and on from the start."""
    col = ONSET_COLUMNS[cand.slot]
    th = model.row(cand.columns, cand.values, None, cand.slot)
    never, always = th.copy(), th.copy()
    never[param_index(col)], always[param_index(col)] = 1e12, -np.inf
    slots = model.slots_with(cand.columns, 0.0, cand.slot)
    return np.sum(windows.residuals(np.array([never, always]), onset_slot=slots) ** 2, axis=(2, 3))


def _onset_costs(windows: Windows, model: Model, cand: Candidate, onsets: np.ndarray,
                 cw: np.ndarray) -> np.ndarray:
    """Cost of the model with ``cand`` started at each of ``onsets`` [s], flying only the
    windows the onset changes (a window that ends before it flies the model without the
    effect, one whose actuator warm-up starts after it flies it from the start)."""
    t_w, ws, dt = windows.window_times, windows.window_s, windows.flight.arrays.dt
    h = dt / windows.substeps
    th = model.row(cand.columns, cand.values, None, cand.slot)
    tau = max(th[param_index(f"tau_{c}")] for c in "eart")
    delay = max(th[param_index(f"delay_{c}")] for c in "eart")
    pre = warmup_steps(max(tau, 0.0), max(delay, 0.0), h) * h
    lo, hi = float(np.min(onsets)), float(np.max(onsets))
    near = (t_w - pre - 2 * dt < hi) & (t_w + ws + 2 * dt > lo)
    before = ~near & (t_w + ws <= lo)
    after = ~near & ~before
    costs = np.full(onsets.size, float(cw[0, before].sum() + cw[1, after].sum()))
    if np.any(near):
        col = param_index(ONSET_COLUMNS[cand.slot])
        rows = []
        for tg in onsets:
            r = th.copy()
            r[col] = tg
            rows.append(r)
        slots = model.slots_with(cand.columns, 0.0, cand.slot)
        costs += _cost(windows.residuals(np.array(rows), windows.starts[near], slots))
    return costs


def onset_estimate(windows: Windows, model: Model, cand: Candidate) -> tuple[float, float]:
    """Onset [s] of ``cand`` and its uncertainty [s]: the change point over window starts (at
    least three windows after it), then a 0.1 s grid around the best; the centre of the
    interval of onsets whose cost stays within the noise-scaled unit of the minimum, a quarter
    of its width the uncertainty."""
    W = windows.starts.size
    cw = _per_window_costs(windows, model, cand)
    split = np.concatenate([[0.0], np.cumsum(cw[0])])[1 : W - 2] + np.cumsum(cw[1][::-1])[::-1][1 : W - 2]
    t_guess = float(windows.window_times[1 + int(np.argmin(split))])
    w = windows.window_s
    grid = np.arange(t_guess - w, t_guess + w + 1e-9, ONSET_STEP_S)
    grid = grid[(grid > windows.flight.time_s[0]) & (grid < windows.flight.time_s[-1])]
    costs = _onset_costs(windows, model, cand, grid, cw)
    i = int(np.argmin(costs))
    s2 = costs[i] / max(W * windows.n_steps * len(windows.channels), 1)
    within = costs <= costs[i] + 40.0 * s2
    j0, j1 = i, i
    while j0 > 0 and within[j0 - 1]:
        j0 -= 1
    while j1 < grid.size - 1 and within[j1 + 1]:
        j1 += 1
    t_best = float(0.5 * (grid[j0] + grid[j1]))
    spread = float((grid[j1] - grid[j0]) / 4.0) if j1 > j0 else 0.5 * ONSET_STEP_S
    return t_best, max(spread, 0.5 * ONSET_STEP_S)


def refine_onset(windows: Windows, model: Model, cand: Candidate) -> Candidate:
    """:func:`onset_estimate`, then the effect refitted at that onset."""
    t_best, sigma = onset_estimate(windows, model, cand)
    refit = fit_candidate(windows, model, cand.entries, cand.values, t_best, slot=cand.slot)
    return replace(refit, onset_sigma_s=sigma)


# --- lag or delay ----------------------------------------------------------------------------

#: Effects that differ only in the form of one actuator's dynamics: to first order in the
#: parameter their responses are the same (1 / (1 + tau s) and e^(-T s) both start as
#: 1 - tau s), so the screening's linearised gains cannot rank them.
_DYNAMIC_SIBLING = {"actuator_lag": "actuator_delay", "actuator_delay": "actuator_lag"}
_PROFILE_POINTS = 21


def _profile(windows: Windows, model: Model, entry: CatalogEntry, onset_s, slot, hi: float
             ) -> tuple[float, float]:
    """Global minimum of the cost over a one-parameter entry on ``[0, hi]``: a batched grid,
    then a parabola through the best point and its neighbours. Returns (value, cost). A
    delay's cost is only piecewise smooth (the commands are interpolated between samples), so
    a local fit from the screening's step can stop short; the grid sees the whole curve."""
    prm = entry.params[0]
    grid = np.linspace(0.0, hi, _PROFILE_POINTS)
    rows = np.array([model.row([prm.column], [v], onset_s, slot) for v in grid])
    costs = _cost(windows.residuals(rows, onset_slot=model.slots_with([prm.column], onset_s, slot)))
    i = int(np.argmin(costs))
    v = float(grid[i])
    if 0 < i < grid.size - 1:
        c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
        curv = c0 - 2 * c1 + c2
        if curv > 0:
            v = float(grid[i] + 0.5 * (c0 - c2) / curv * (grid[1] - grid[0]))
    return v, float(costs[i])


def lag_or_delay(windows: Windows, model: Model, cand: Candidate, catalog) -> Candidate:
    """Of a lag and a transport delay on the candidate's channel, the one the data fit best.

    Both have one parameter and are fitted to the same windows with the same onset, so the
    likelihood ratio of the two non-nested models is their cost ratio: the lower minimum
    wins. A lag and a delay of equal size differ where the commands change fast: the lag
    attenuates and its phase saturates at -90 deg, the delay keeps the amplitude and its phase
    grows without bound."""
    entry = cand.entries[0]
    if len(cand.entries) != 1 or entry.effect not in _DYNAMIC_SIBLING:
        return cand
    sibling = next((e for e in catalog
                    if e.effect == _DYNAMIC_SIBLING[entry.effect] and e.target == entry.target), None)
    if sibling is None:
        return cand
    hi = float(np.clip(3.0 * abs(cand.values[0]), 0.05, entry.params[0].plausible_hi))
    best = None
    for e in (entry, sibling):
        v, c = _profile(windows, model, e, cand.onset_s, cand.slot, hi)
        if best is None or c < best[2]:
            best = (e, v, c)
    e, v, c = best
    if e is entry and cand.cost <= c:
        return cand
    refit = fit_candidate(windows, model, (e,), np.array([v]), cand.onset_s, slot=cand.slot)
    if refit.cost >= cand.cost:
        return cand
    if refit.onset_s is not None:
        refit = replace(refit, onset_sigma_s=onset_estimate(windows, model, refit)[1])
    return refit
