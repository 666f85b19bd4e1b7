"""``diagnose``: recording + airframe -> the ``companiond.diagnose/1`` document.

The block diagram (contracts/diagnose.md), one stage per module, each returning immutable
results the next stage reads and no stage revising another's verdicts:

    read and align     read.load_flight            -> Flight
    window             identify.cut_windows        -> Windows; sensor offsets fitted
    locate             locate.locate               -> where the nominal model misses
    stochastic effects turbulence.turbulence       -> gusts reconstructed, weighed
    for each step:
      screen           screen.screen               -> every catalog effect, linearised
      fit + select     select.decide_step          -> the best fitted, weighed by the rule
      check            checks.run_checks           -> (inside the step, before it enters)
    model terms        terms.model_terms           -> terms the family lacks, same rule
    structure          structural.structural       -> what the catalog and the terms leave
    report             report.*                    -> the document

:func:`diagnose_flight` is that diagram. The decision rule (rule.py) is set by the
per-recording false-alarm probability of :class:`Settings`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import stats

from companiond.diagnose.catalog import catalog_for
from companiond.diagnose.checks import Context
from companiond.diagnose.compatibility import CompatibilityConfig, CompatibilityResult, compatibility_findings
from companiond.diagnose.fit import Model, fit_nuisance, nominal_model
from companiond.diagnose.locate import locate
from companiond.diagnose.read import load_flight
from companiond.diagnose.report import (
    SCHEMA,
    catalog_finding,
    model_term_finding,
    rms_by_channel,
    round_sig,
    structural_finding,
    summary_text,
    turbulence_finding,
)
from companiond.diagnose.rule import Rule
from companiond.diagnose.screen import screen
from companiond.diagnose.select import Decision, decide_step
from companiond.diagnose.structural import structural
from companiond.diagnose.terms import Terms, model_terms, reweigh, with_proposals
from companiond.diagnose.turbulence import turbulence
from companiond.identify.data import Flight
from companiond.identify.fit import identify_flight
from companiond.identify.result import Identified
from companiond.identify.windows import SENSOR_BIAS_COLUMNS, Windows, cut_windows, fit_metrics, param_index
from companiond.model.airframe import Airframe

__all__ = ["SCHEMA", "Diagnosis", "Settings", "diagnose_flight", "diagnose_recording", "identify_recording"]

#: Windows of the data-compatibility check (15 s each, spread over the flight).
SENSOR_CHECK_WINDOWS = 6
_UNITS = {"p": "rad/s", "q": "rad/s", "r": "rad/s", "phi": "rad", "theta": "rad", "Va": "m/s",
          "vn": "m/s", "ve": "m/s", "vd": "m/s"}
#: A regime (airspeed, bank, throttle half) is named in the structural finding when its
#: windows' mean cost is this many times the other half's.
_REGIME_RATIO = 1.5


@dataclass(frozen=True, slots=True)
class Settings:
    """How the diagnosis is run.

    Attributes
    ----------
    false_alarm : probability of any claim on a recording the nominal model explains.
    max_effects : catalog effects combined (steps of the stepwise search).
    max_windows : windows compared (an evenly spread subset of a longer recording).
    """

    false_alarm: float = 0.01
    max_effects: int = 2
    max_windows: int | None = 60


@dataclass(frozen=True)
class Diagnosis:
    """The document and what it was computed from (for the figures)."""

    document: dict
    flight: Flight
    windows: Windows
    baseline: Model
    final: Model

    def summary(self) -> str:
        return summary_text(self.document)


def _cost(windows: Windows, model: Model) -> float:
    return float(np.sum(windows.residuals(model.theta[None], onset_slot=model.slot_map) ** 2))


def _score(windows: Windows, model: Model) -> float:
    return fit_metrics(windows, model.theta, model.slot_map)[1]


def _rule(catalog, windows: Windows, settings: Settings) -> Rule:
    """The hypotheses the search can try: every entry from the start, the vertical wind,
    turbulence, the model-term search (its share split among its candidates, terms.py) and
    the structure alternative; every entry and turbulence from every window start the
    screening may choose."""
    onsets = max(windows.starts.size - 3, 1)
    return Rule(settings.false_alarm, from_start=len(catalog) + 4, with_onset=(len(catalog) + 1) * onsets)


def diagnose_flight(flight: Flight, airframe: Airframe, airframe_name: str, settings: Settings = Settings(),
                    reference: Flight | None = None, progress=None) -> Diagnosis:
    """Diagnose an already-loaded flight (module docstring); ``reference``: a healthy flight
    of the same aircraft (the one the airframe was identified from)."""
    say = progress or (lambda _text: None)
    windows = cut_windows(flight, airframe, max_windows=settings.max_windows)
    catalog = catalog_for(airframe, float(np.nanmean(flight.speed[flight.airborne])))
    if not flight.pitot_ok:
        catalog = tuple(c for c in catalog if c.effect != "airspeed_sensor_scale")
    rule = _rule(catalog, windows, settings)
    say(f"{windows.starts.size} windows of {windows.window_s:.1f} s, channels " + " ".join(windows.channels)
        + f"; false-alarm probability {settings.false_alarm:g} per recording")
    nominal = nominal_model(airframe)
    model = nominal  # the sensor offsets are profiled out of every fit, fitted with the claims
    ref_windows = ref_model = None
    if reference is not None:
        ref_windows = cut_windows(reference, airframe, max_windows=30)
        ref_model = nominal
    fit0, score0, raw0 = fit_metrics(windows, nominal.theta)
    mismatch = locate(windows, windows.residuals(nominal.theta[None])[0])
    costs = [("baseline", _cost(windows, model), score0)]

    say("turbulence: gusts reconstructed from the recording")
    turb = turbulence(windows, airframe, model, rule)
    if turb is not None and turb.claimed:
        windows = turb.windows
        model = model.with_candidate(turb.candidate)
        costs.append(("turbulence", _cost(windows, model), _score(windows, model)))

    after_turbulence, costs_before_catalog = model, list(costs)
    model, decisions, costs = _catalog_steps(windows, catalog, model, rule, ref_windows, ref_model, settings,
                                             costs, say)

    say("model terms: stepwise regression on what the catalog leaves")
    t_terms = time.perf_counter()
    terms = model_terms(windows, model, rule, say)
    if terms.accepted:
        # a catalog effect may have stood in for a term (a pitch damping for alpha-dot): the
        # catalog is searched again with every proposal in the airframe, and each proposal
        # weighed again against the others on that model
        say("model terms claimed: the catalog searched again with the proposed terms")
        with_terms = replace(windows, airframe=with_proposals(windows.airframe, terms))
        ref_with = None if ref_windows is None else replace(ref_windows, airframe=with_terms.airframe)
        model, decisions, costs = _catalog_steps(with_terms, catalog, after_turbulence, rule, ref_with,
                                                 ref_model, settings, list(costs_before_catalog), say)
        terms = reweigh(windows, model, terms, say)
    # the stage's cost goes to the progress lines, not the document: a document depends
    # only on the recording, the airframe and the settings (the fleet caches it by them)
    say(f"model terms: {time.perf_counter() - t_terms:.1f} s")
    term_costs = []
    before = (_cost(windows, model), _score(windows, model)) if terms.accepted else None
    for claim in terms.accepted:  # the final model without and with each term, in the order accepted
        windows = replace(windows, airframe=claim.applied(windows.airframe))
        after = (_cost(windows, model), _score(windows, model))
        term_costs.append((claim, *before, *after))
        before = after
    if ref_windows is not None and terms.accepted:
        ref_windows = replace(ref_windows, airframe=windows.airframe)
    say("structure: what the catalog and the model terms leave")
    st = structural(windows, model, rule, ref_windows, ref_model)
    model = fit_nuisance(windows, model)  # the offsets with every claim in place, for the fit reported
    fit1, score1, raw1 = fit_metrics(windows, model.theta, model.slot_map)
    findings = _findings(windows, model, turb, decisions, costs, st, fit1, score1, flight, terms, term_costs)
    compat = sensor_check(flight, rule, catalog_findings=findings, progress=say)
    findings = ([f for f in findings if f["significant"]] + [f for f in compat.findings if f["significant"]]
                + [f for f in findings if not f["significant"]]
                + [f for f in compat.findings if not f["significant"]])
    n_samples = float(windows.starts.size * windows.n_steps * len(windows.channels))
    doc = {
        "schema": SCHEMA,
        "recording": Path(flight.path).name,
        "airframe": airframe_name,
        "duration_s": round(flight.duration_s, 2),
        "decision_rule": rule.document(),
        "baseline": {"fit": fit0, "score": round(score0, 4)},
        "mismatch": [m.document() for m in mismatch],
        "findings": findings,
        "final": {"fit": fit1, "score": round(score1, 4)},
        "notes": list(flight.notes),
        "sensors": compat.document(),
        "method": {
            "windows": int(windows.starts.size), "window_s": round(windows.window_s, 2),
            "rate_hz": round(1.0 / flight.arrays.dt, 2), "channels": list(windows.channels),
            "score": "mean over channels of max(R^2, 0) of windowed output-error simulations",
            "cost_to_noise_before": round(_cost(windows, nominal) / n_samples, 2),
            "cost_to_noise_after": round(_cost(windows, model) / n_samples, 2),
            "sensor_offsets": {c: round_sig(float(model.theta[param_index(c)])) for c in SENSOR_BIAS_COLUMNS},
            "model_evaluations": int(windows.evals),
            "imu_skew": _imu_skew_summary(flight),
            "units": {c: _UNITS[c] for c in windows.channels},
            "noise_estimated": {c: round_sig(flight.noise.get(c, float("nan"))) for c in windows.channels},
            "noise_used": {c: round_sig(float(s))
                           for c, s in zip(windows.channels, windows.scale, strict=True)},
            "residual_rms_before": rms_by_channel(windows, raw0),
            "residual_rms_after": rms_by_channel(windows, raw1),
        },
    }
    doc["method"]["model_terms"] = {"candidates": terms.candidates, "skipped": terms.skipped,
                                    "level_per_candidate": round_sig(terms.level),
                                    "not_weighed": list(terms.screened)}
    return Diagnosis(doc, flight, windows, nominal, model)


def _catalog_steps(windows: Windows, catalog, model: Model, rule: Rule, ref_windows, ref_model,
                   settings: Settings, costs: list, say) -> tuple[Model, list[Decision], list]:
    """The stepwise catalog search on top of ``model``: the model with the claims, every
    decision, and ``costs`` with each claim's cost and score appended."""
    decisions: list[Decision] = []
    exclude: set[str] = set()
    for step in range(settings.max_effects):
        say(f"screening the catalog (step {step + 1})")
        ctx = Context(windows, model, rule, ref_windows, ref_model)
        result = decide_step(windows, catalog, model, screen(windows, catalog, model, exclude, rule), rule,
                             ctx, say)
        claimed = result.claimed
        decisions += result.decisions
        if claimed is None:
            break
        # the offsets stay profiled out of every fit: fitted into the model now they would take up
        # what the next step is to explain
        model = model.with_candidate(claimed.candidate)
        exclude.add(claimed.candidate.entries[0].key)
        costs.append((id(claimed), _cost(windows, model), _score(windows, model)))
    return model, decisions, costs


def _findings(windows, model, turb, decisions, costs, st, fit1, score1, flight, terms: Terms,
              term_costs) -> list[dict]:
    """The document's findings: the claims in the order of how much of the mismatch each
    explains, then the candidates weighed and not claimed."""
    order: list[tuple[float, dict]] = []
    prev_cost, prev_score = costs[0][1], costs[0][2]
    by_key = {k: (c, s) for k, c, s in costs[1:]}
    claimed = []
    if turb is not None:
        if turb.claimed:
            c, s = by_key["turbulence"]
            order.append((prev_cost - c, turbulence_finding(turb, prev_score, s)))
            prev_cost, prev_score = c, s
        else:
            claimed.append(turbulence_finding(turb, prev_score, prev_score))
    rest = []
    for d in decisions:
        if id(d) in by_key:
            c, s = by_key[id(d)]
            order.append((prev_cost - c, catalog_finding(d, prev_score, s)))
            prev_cost, prev_score = c, s
        else:
            rest.append(catalog_finding(d, prev_score, prev_score))
    for claim, c0, s0, c, s in term_costs:
        order.append((c0 - c, model_term_finding(claim, s0, s)))
        prev_cost, prev_score = c, s
    rest += [model_term_finding(c, prev_score, prev_score) for c in terms.claims if not c.claimed]
    n = float(windows.starts.size * windows.n_steps * len(windows.channels))
    ratio = prev_cost / n
    r = windows.residuals(model.theta[None], onset_slot=model.slot_map)[0]
    per = np.mean(r**2, axis=(0, 1))
    worst = [windows.channels[j] for j in np.argsort(-per)[:3]]
    sf = structural_finding(st, ratio, worst, fit1, _regimes(windows, r), score1)
    if st.claimed:
        order.append((prev_cost - n, sf))
    else:
        rest.append(sf)
    fault = flight.extra.get("pitot_fault")
    if fault:
        order.append((-1.0, {"effect": "other", "target": "airspeed sensor", "params": {}, "t_start_s": None,
                             "significant": True, "score_before": round(score1, 4),
                             "score_after": round(score1, 4),
                             "explanation": f"The {fault}; the airspeed channel is left out of the "
                                            "comparison and airspeed is rebuilt from ground velocity."}))
    order.sort(key=lambda x: -x[0])
    return [f for _, f in order] + claimed + rest


def _regimes(windows: Windows, r: np.ndarray) -> list[str]:
    """Where the remaining misfit is worse: halves of the windows by airspeed, bank, throttle."""
    a = windows.flight.arrays
    n = windows.n_steps
    w_cost = np.sum(r**2, axis=(1, 2))
    out = []
    for name, x, unit, scale in (("airspeed", windows.flight.speed, "m/s", 1.0),
                                 ("bank", np.abs(a.euler[:, 0]), "deg", 57.2958),
                                 ("throttle", a.delta_cmd[:, 3], "%", 100.0)):
        with np.errstate(all="ignore"):
            xw = np.array([np.nanmean(x[s : s + n]) for s in windows.starts])
        if not np.all(np.isfinite(xw)) or np.std(xw) < 1e-6:
            continue
        med = np.median(xw)
        hi = xw > med
        if not hi.any() or hi.all():
            continue
        lo_c, hi_c = w_cost[~hi].mean(), w_cost[hi].mean()
        if max(lo_c, hi_c) > _REGIME_RATIO * min(lo_c, hi_c):
            side = "above" if hi_c > lo_c else "below"
            out.append(f"worse {side} {name} {med * scale:.0f} {unit} "
                       f"({max(lo_c, hi_c) / max(min(lo_c, hi_c), 1e-9):.1f}x)")
    return out


def sensor_check(flight: Flight, rule: Rule, catalog_findings=(), progress=None) -> CompatibilityResult:
    """The data-compatibility check (compatibility.py) on the flight's own sensor streams, its
    claims held to the rule's level. An ``airspeed_sensor_scale`` the catalog search already
    weighed is not reported twice: the catalog's finding, fitted on the dynamics, stands."""
    signals = flight.extra.get("signals")
    if signals is None:  # a flight built from arrays: nothing to check
        return CompatibilityResult(findings=[], skipped="no sensor streams with this flight")
    if progress:
        progress("data compatibility: sensor biases and air-data errors from the kinematics")
    t_range = flight.extra.get("t_range_s")
    span = None
    if t_range is not None:  # the document's time base starts at the first message
        t0 = float(flight.extra.get("t0_s", 0.0))
        span = (t_range[0] + t0, t_range[1] + t0)
    z = float(stats.norm.isf(0.5 * rule.level(False)))
    config = CompatibilityConfig(airspeed_lag_s=flight.arrays.airspeed_lag_s, significance_sigma=z)
    result = compatibility_findings(signals, config=config, span_s=span, max_windows=SENSOR_CHECK_WINDOWS)
    weighed = {f["effect"] for f in catalog_findings}
    if "airspeed_sensor_scale" in weighed:
        result = replace(result, findings=[f for f in result.findings
                                           if f["effect"] != "airspeed_sensor_scale"])
    return result


def _imu_skew_summary(flight: Flight) -> dict | None:
    skew = (flight.extra or {}).get("imu_skew")
    if skew is None:
        return None
    return {"skew_s": round_sig(float(skew.skew_s)), "sigma_s": round_sig(float(skew.sigma_s)),
            "applied": bool(skew.resolved), "reason": skew.reason}


def diagnose_recording(path: str | Path, airframe: Airframe, airframe_name: str | None = None,
                       settings: Settings = Settings(), reference: str | Path | None = None,
                       progress=None) -> Diagnosis:
    """Read ``path`` and diagnose it against ``airframe``; raises RecordingUnusable.

    ``reference``: a healthy recording of the same aircraft (``--identify-from``'s): a claim
    it needs too describes the airframe model, not this flight (checks.py).
    """
    flight = load_flight(path, airframe)
    ref = None if reference is None else load_flight(reference, airframe)
    return diagnose_flight(flight, airframe, airframe_name or airframe.name, settings, ref, progress)


def identify_recording(path: str | Path, template: Airframe, progress=None) -> Identified:
    """Read ``path`` (``FILE@START:END`` for a part) and identify ``template``'s coefficients."""
    flight = load_flight(path, template)
    if progress:
        progress(f"equation error on {int(flight.airborne.sum())} airborne samples")
    return identify_flight(flight, template, Path(str(path)).name)

