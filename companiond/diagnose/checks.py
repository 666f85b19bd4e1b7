"""Stage 6, check: the evidence checks every claim must pass, in one ordered table.

A candidate the decision rule accepts (rule.py) is weighed against the data's other
evidence before it enters the model, by the checks of :data:`CHECKS` in their order; the
first that refuses it decides, and the candidate never enters (nothing is fitted on top of a
refused effect, so no later verdict depends on it). Each check says what it tests, why, and
returns an :class:`Outcome` (its verdict and the sentence the document carries). Where a
check is itself a test (a claim the healthy reference flight needs too) it is the decision
rule's test at the rule's level; a check that refuses on a difference beyond doubt (a value
that differs between two halves of the flight) refuses a real effect with at most the rule's
per-recording probability (:func:`refusal_z`): a refusal only ever removes a claim.

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats

from companiond.diagnose.catalog import CatalogEntry
from companiond.diagnose.fit import Candidate, Model, fit_candidate
from companiond.diagnose.rule import Rule, wald
from companiond.identify.data import Flight
from companiond.identify.wind import wind_evidence
from companiond.identify.windows import Windows

__all__ = ["AIRCRAFT_EFFECTS", "CHECKS", "Check", "Context", "Outcome", "Verdict", "refusal_z", "run_checks"]

#: Effects that describe the aircraft itself (its surfaces, servos, mass, aerodynamics,
#: propulsion). Wind is the day's weather and the sensor effects the day's calibration.
AIRCRAFT_EFFECTS = ("actuator_lag", "actuator_delay", "control_effectiveness", "control_offset",
                    "moment_bias", "damping_error", "drag_error", "thrust_scale", "mass_error")
#: A fitted wind and the wind triangle agree within this [m/s] ... (the triangle takes the
#: body axis for the air velocity and the pitot as calibrated: 3 deg of sideslip and a 5 %
#: pitot error at 25 m/s make 1.3-2 m/s between them)
WIND_AGREE_M_S = 2.0
#: ... or within this fraction of the wind (a scale error grows with the wind's size).
WIND_AGREE_REL = 0.35
#: The signals whose halves a claim must agree on (window means, split at the median): a
#: model error of the airframe grows with airspeed or throttle, a physical effect does not.
SPLITS = ("airspeed", "throttle")
#: Two halves' values of one physical effect differ by less than this fraction of its size:
#: a stand-in for a model error moves by a sizeable factor between regimes (JSBSim's J3Cub
#: against the Aerosonde: an elevator offset of -0.136 rad at low and -0.094 at high
#: throttle, its propwash), while the estimate of a real effect is only nudged by what the
#: model family lacks (an independent simulator's roll damping: 0.388 and 0.393).
ONE_VALUE_MARGIN = 0.25


class Verdict(enum.Enum):
    PASS = "pass"
    REFUSE = "refuse"


@dataclass(frozen=True, slots=True)
class Outcome:
    check: str
    verdict: Verdict
    reason: str

    def document(self) -> dict:
        return {"check": self.check, "verdict": self.verdict.value, "reason": self.reason}


@dataclass(frozen=True)
class Context:
    """What the checks weigh a candidate against.

    Attributes
    ----------
    windows : the recording's windows; model : the model the candidate was fitted on;
    rule : the decision rule; reference : the windows of a healthy reference flight of the
    same aircraft (``--identify-from``), flown with the same airframe, or None;
    gusts : the gusts reconstructed from the recording (turbulence.Gusts), for turbulence.
    """

    windows: Windows
    model: Model
    rule: Rule
    reference: Windows | None = None
    reference_model: Model | None = None
    gusts: object | None = None  # turbulence.Gusts: the gusts reconstructed, for turbulence


@dataclass(frozen=True, slots=True)
class Check:
    """One evidence check: its name, what it tests, why, and the function returning its verdict."""

    name: str
    tests: str
    why: str
    run: Callable[[Candidate, Context], Outcome]


def _pass(name: str, reason: str = "") -> Outcome:
    return Outcome(name, Verdict.PASS, reason)


def _refuse(name: str, reason: str) -> Outcome:
    return Outcome(name, Verdict.REFUSE, reason)


def _sample_interval(flight: Flight) -> float:
    a = flight.arrays
    if a.input_hold:
        return a.dt
    return max(a.dt, 1.0 / max(float(flight.extra.get("servo_rate_hz", 25.0)), 1e-3))


def check_resolution(cand: Candidate, ctx: Context) -> Outcome:
    interval = _sample_interval(ctx.windows.flight)
    short = [f"{p.json_name} {1e3 * v:.1f} ms" for p, v in zip(cand.params, cand.values, strict=True)
             if p.unit == "s" and abs(v - p.nominal) < 0.5 * interval]
    if short:
        return _refuse("resolution", f"{', '.join(short)} is under half the recording's "
                                     f"{1e3 * interval:.0f} ms sample interval: the log's own timing")
    return _pass("resolution")


def check_bound(cand: Candidate, ctx: Context) -> Outcome:
    if cand.beyond_bound:
        return _refuse("bound", "the fit sits on its plausibility bound and the data pull beyond it ("
                       + "; ".join(cand.beyond_bound) + "): no physical value of this effect explains "
                       "the mismatch")
    return _pass("bound")


def check_wind_evidence(cand: Candidate, ctx: Context) -> Outcome:
    if cand.entries[0].effect != "wind":
        return _pass("wind_evidence")
    flight = ctx.windows.flight
    after = None if cand.onset_s is None else flight.time_s >= cand.onset_s
    ev = wind_evidence(flight, after)
    if ev is None:
        return _pass("wind_evidence", "no wind evidence in the recording")
    fitted = np.asarray(cand.values[:2], float)
    diff = float(np.hypot(*(fitted - ev.wind_ned[:2])))
    size = float(np.hypot(*ev.wind_ned[:2]))
    span = "" if cand.onset_s is None else f" after {cand.onset_s:.1f} s"
    if diff > max(WIND_AGREE_M_S, WIND_AGREE_REL * size):
        return _refuse("wind_evidence",
                       f"disagrees with {ev.source}{span} ({size:.1f} m/s) by {diff:.1f} m/s")
    return _pass("wind_evidence", f"agrees with {ev.source}{span} within {diff:.1f} m/s")


def _window_means(windows: Windows, x: np.ndarray) -> np.ndarray:
    n = windows.n_steps
    with np.errstate(all="ignore"):
        return np.array([np.nanmean(x[s : s + n + 1]) for s in windows.starts])


def _split_signal(windows: Windows, name: str) -> np.ndarray:
    a = windows.flight.arrays
    if name == "airspeed":
        return windows.flight.speed
    if name == "throttle":
        return a.delta_cmd[:, 3]
    raise KeyError(name)


def half_fits(windows: Windows, model: Model, cand: Candidate, x: np.ndarray
              ) -> tuple[Candidate, Candidate, float, float] | None:
    """``cand`` refitted on each half of the windows split at the median of ``x``'s window
    means: (lower half's fit, upper's, their mean ``x``); None when ``x`` does not vary or a
    half has fewer than 3 windows."""
    x_w = _window_means(windows, x)
    ok = np.isfinite(x_w)
    if not ok.any() or float(np.ptp(x_w[ok])) < 1e-6:
        return None
    med = float(np.median(x_w[ok]))
    lo, hi = ok & (x_w <= med), ok & (x_w > med)
    if min(np.count_nonzero(lo), np.count_nonzero(hi)) < 3:
        return None
    fits = [fit_candidate(windows, model, cand.entries, cand.values, cand.onset_s,
                          starts=windows.starts[h], max_nfev=6, slot=cand.slot) for h in (lo, hi)]
    return fits[0], fits[1], float(np.mean(x_w[lo])), float(np.mean(x_w[hi]))


def _critical_z(level: float) -> float:
    """Two-sided normal critical value of a test at ``level``."""
    return float(stats.norm.isf(0.5 * level))


def refusal_z(rule: Rule, tests: int) -> float:
    """Critical value of a check that refuses when one of its ``tests`` differences is beyond
    doubt. A refusal only removes a claim, so the check cannot raise the false-alarm
    probability the rule holds the claims to; what it risks is refusing a real effect, and
    that is held to the same probability per recording, shared over the check's tests."""
    return _critical_z(rule.false_alarm / max(tests, 1))


def check_one_value(cand: Candidate, ctx: Context) -> Outcome:
    """The candidate's value on each half of the windows (by airspeed, by throttle) agrees:
    refused when the halves differ by more than :data:`ONE_VALUE_MARGIN` of the effect's size,
    beyond doubt (:func:`refusal_z`: the test of the difference against that margin, at the
    rule's probability of refusing a real effect, shared over the splits and parameters)."""
    z_crit = refusal_z(ctx.rule, len(SPLITS) * len(cand.params))
    for name in SPLITS:
        split = half_fits(ctx.windows, ctx.model, cand, _split_signal(ctx.windows, name))
        if split is None:
            continue
        f_lo, f_hi, x_lo, x_hi = split
        for i, p in enumerate(cand.params):
            v1, v2 = float(f_lo.values[i]), float(f_hi.values[i])
            s = math.hypot(float(f_lo.sigma[i]), float(f_hi.sigma[i]))
            margin = ONE_VALUE_MARGIN * abs(float(cand.values[i]) - p.nominal)
            if math.isfinite(s) and s > 0 and abs(v1 - v2) - margin > z_crit * s:
                unit = "m/s" if name == "airspeed" else "%"
                scale = 1.0 if name == "airspeed" else 100.0
                return _refuse("one_value", f"{p.json_name} is {v1:.4g} +- {f_lo.sigma[i]:.2g} at the lower "
                               f"and {v2:.4g} +- {f_hi.sigma[i]:.2g} at the higher {name} (window means "
                               f"{x_lo * scale:.0f} and {x_hi * scale:.0f} {unit}): one physical effect "
                               "has one value; this one stands in for a model error that changes with "
                               f"the {name}")
    return _pass("one_value")


def check_reference(cand: Candidate, ctx: Context) -> Outcome:
    """A claim the healthy reference flight needs too describes the airframe model."""
    if ctx.reference is None or cand.entries[0].effect not in AIRCRAFT_EFFECTS:
        return _pass("reference")
    model = ctx.reference_model
    there = fit_candidate(ctx.reference, model, cand.entries, cand.values, None, max_nfev=6,
                          slot=model.next_slot)
    test = wald(there.evidence, ctx.rule.level(False), explains=there.cost < there.cost_before)
    nominal = np.array([p.nominal for p in cand.params])
    same_side = bool(np.all(np.sign(there.values - nominal) == np.sign(cand.values - nominal)))
    vals = ", ".join(f"{nm}={v:.3g}" for _k, nm, v, _s in there.named())
    if test.rejects and same_side:
        return _refuse("reference", f"the healthy reference flight needs it too ({vals} there, p = "
                                    f"{test.p_value:.2g}): it describes the airframe model or the "
                                    "aircraft's set-up, not a change on this flight")
    return _pass("reference", f"the healthy reference flight does not need it ({vals} there, "
                              f"p = {test.p_value:.2g})")


def check_vertical_informative(cand: Candidate, ctx: Context) -> Outcome:
    """A vertical wind is told from a lift or thrust error only where airspeed or throttle vary.

    A lift error looks like a vertical wind proportional to the airspeed (an alpha offset
    times Va), a thrust error like one that changes with the throttle; the halves of the
    windows by airspeed and by throttle must be able to see such a difference."""
    names = [p.json_name for p in cand.params]
    if "wd" not in names:
        return _pass("vertical_informative")
    i = names.index("wd")
    z_crit = _critical_z(ctx.rule.level(False))
    wd = float(cand.values[i])
    for name in SPLITS:
        split = half_fits(ctx.windows, ctx.model, cand, _split_signal(ctx.windows, name))
        if split is None:
            continue
        f_lo, f_hi, x_lo, x_hi = split
        s = math.hypot(float(f_lo.sigma[i]), float(f_hi.sigma[i]))
        predicted = abs(wd) * abs(x_hi - x_lo) / max(0.5 * abs(x_hi + x_lo), 1e-9)
        if math.isfinite(s) and predicted > z_crit * s:
            return _pass("vertical_informative", f"the {name} halves could have told a proportional "
                                                 f"error ({predicted:.2f} m/s apart) and agree")
    return _refuse("vertical_informative", "the flight's airspeed and throttle vary too little to tell a "
                   "vertical wind from a lift or thrust model error (an updraft raises the angle of attack "
                   "as a lift error does, and lowers the power needed as a thrust error does)")


#: Dryden turbulence has its longitudinal intensity at least its vertical one (MIL-F-8785C:
#: sigma_u / sigma_w = 1 at altitude, up to 1.6 near the ground); the reconstructions' own
#: errors allow for half of that.
GUST_RATIO = 0.5


def check_gusts_in_the_air(cand: Candidate, ctx: Context) -> Outcome:
    """Turbulence: the pitot sees the longitudinal gusts as the aerodynamics see the vertical."""
    if cand.entries[0].effect != "turbulence" or ctx.gusts is None:
        return _pass("gusts_in_the_air")
    su, sw = ctx.gusts.sigma_u, ctx.gusts.sigma_w
    if su is None or sw is None or su >= GUST_RATIO * sw:
        return _pass("gusts_in_the_air")
    return _refuse("gusts_in_the_air", f"the pitot sees longitudinal gusts of {su:.2f} m/s RMS beside "
                   f"vertical ones of {sw:.2f} m/s from the lift: air moving that way would show in both; a "
                   "lift error of the airframe reconstructs as such a vertical gust")


#: The evidence checks, in the order they are run (cheap ones first).
CHECKS: tuple[Check, ...] = (
    Check("gusts_in_the_air", "turbulence: the pitot's longitudinal gusts are at least half as strong as "
          "the vertical ones the lift shows",
          "Dryden turbulence has sigma_u >= sigma_w; gusts that only the aerodynamic model sees are that "
          "model's errors (a lift error reconstructs as a vertical gust that explains the lift)",
          check_gusts_in_the_air),
    Check("resolution", "a time parameter (lag, delay, stream offset) is at least half the log's "
          "sample interval",
          "the log samples commands and responses once per interval; where in it a sample was taken "
          "is unknown to half an interval, so a shorter time is the log's timing, not the aircraft's",
          check_resolution),
    Check("bound", "the fit does not sit on a plausibility bound while the data pull beyond it",
          "the bounds are the physics of the effect; data that ask for more than physics allows are "
          "explained by something else, and the bounded value would be an innocent-looking "
          "stand-in", check_bound),
    Check("wind_evidence", "a fitted wind agrees with the recording's own wind evidence (the "
          "autopilot's WIND estimate, else the wind triangle) over the same part of the flight",
          "the wind triangle measures the horizontal wind directly from the pitot and the ground "
          "velocity; a fitted wind it contradicts stands in for another error of the model",
          check_wind_evidence),
    Check("reference", "with a healthy reference flight: the reference does not need the same "
          "aircraft effect", "what the healthy flight needs too is a property of the airframe model "
          "(the identification did not capture it), not a change of this flight", check_reference),
    Check("one_value", "refitted on each half of the windows split by airspeed and by throttle, the "
          "values agree within a quarter of the effect's size (the test of their difference against "
          "that margin, refusing a real effect with at most the rule's probability per recording)",
          "a physical effect has one value at every airspeed and throttle; a model error of the "
          "airframe changes with them, and a catalog effect fitted to it takes a different value "
          "in each regime", check_one_value),
    Check("vertical_informative", "a wind's vertical part: the flight varies airspeed or throttle "
          "enough that a lift or thrust error would have shown as a different vertical wind in its "
          "halves", "in windowed simulations a steady vertical wind and a lift or thrust error are "
          "nearly the same thing; only its sameness across regimes makes it a property of the air",
          check_vertical_informative),
)


def run_checks(cand: Candidate, ctx: Context, checks: tuple[Check, ...] = CHECKS) -> tuple[Outcome, ...]:
    """The outcomes of ``checks`` on ``cand`` in order, up to and including the first refusal."""
    out = []
    for check in checks:
        o = check.run(cand, ctx)
        out.append(o)
        if o.verdict is Verdict.REFUSE:
            break
    return tuple(out)


def entry_of(catalog: tuple[CatalogEntry, ...], effect: str, target: str | None) -> CatalogEntry:
    return next(e for e in catalog if e.effect == effect and e.target == target)
