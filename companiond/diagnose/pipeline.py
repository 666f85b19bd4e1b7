"""``diagnose``: recording + airframe -> the ``companiond.diagnose/1`` document.

Steps (issue 8): read and align (flight.py), window and simulate (model.py), locate the
mismatch per channel and window against the noise floor and correlate it with what the
aircraft was doing, explain with catalog effects (explain.py), check the result for
structural mismatch and plausibility against the data's own evidence (issue 10), and
write the document (contracts/diagnose.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companiond.diagnose.explain import (
    Candidate,
    Decision,
    Explanation,
    Problem,
    _fit_candidate,
    _half_fits,
    build_problem,
    explain,
    fit_metrics,
    param_names_of,
)
from companiond.diagnose.flight import Flight, load_flight
from companiond.diagnose.model import OUTPUT_CHANNELS, nominal_params
from companiond.model.airframe import Airframe

__all__ = ["AIRCRAFT_EFFECTS", "SCHEMA", "Diagnosis", "diagnose_flight", "diagnose_recording"]

SCHEMA = "companiond.diagnose/1"
#: Window RMS above this many noise levels marks a mismatch window (a correct model stays
#: near 1-2.5 on every channel of the generator's healthy flights).
MISMATCH_RATIO = 4.0
#: Remaining cost above this multiple of the sample count: the model itself is wrong.
STRUCTURAL_RATIO = 6.0
#: windows of the data-compatibility check (15 s each, spread over the flight): ~1 s each
SENSOR_CHECK_WINDOWS = 6
_UNITS = {"p": "rad/s", "q": "rad/s", "r": "rad/s", "phi": "rad", "theta": "rad", "Va": "m/s",
          "vn": "m/s", "ve": "m/s", "vd": "m/s"}
_LONG = {"p": "roll rate", "q": "pitch rate", "r": "yaw rate", "phi": "bank", "theta": "pitch",
         "Va": "airspeed", "vn": "north velocity", "ve": "east velocity", "vd": "vertical velocity"}


@dataclass
class Diagnosis:
    document: dict
    flight: Flight
    problem: Problem
    explanation: Explanation
    baseline_params: np.ndarray
    final_params: np.ndarray

    def summary(self) -> str:
        return summary_text(self.document)


def _regressors(flight: Flight, problem: Problem) -> dict[str, np.ndarray]:
    a = flight.arrays
    idx = problem.starts[:, None] + np.arange(1, problem.n_steps + 1)[None, :]
    speed = a.Va if flight.pitot_ok else np.linalg.norm(a.v_ned, axis=1)
    d = a.delta_cmd
    change = np.zeros(a.time_s.size)
    big = np.zeros(a.time_s.size, bool)
    big[1:] = np.any(np.abs(np.diff(d[:, :3], axis=0)) > 0.02, axis=1)
    last = -1e9
    for k in range(a.time_s.size):
        if big[k]:
            last = a.time_s[k]
        change[k] = a.time_s[k] - last
    regs = {"elevator": d[:, 0], "aileron": d[:, 1], "rudder": d[:, 2], "throttle": d[:, 3],
            "airspeed": speed, "bank": np.abs(a.euler[:, 0]), "time since a command change": change}
    return {k: v[idx] for k, v in regs.items()}


def _locate(problem: Problem, params: np.ndarray) -> list[dict]:
    """Mismatch windows per channel: RMS residual above MISMATCH_RATIO noise levels."""
    r = problem.residuals(params[None])[0]  # (W, n, m) weighted
    W = r.shape[0]
    rms = np.sqrt(np.mean(r**2, axis=1))  # (W, m)
    excess = np.maximum(np.sum(r**2, axis=1) - problem.n_steps * 2.0, 0.0)  # beyond ~noise
    total_excess = float(excess.sum()) or 1.0
    regs = _regressors(problem.flight, problem)
    out = []
    t_w = problem.window_times
    ws = problem.window_s
    for j, ch in enumerate(problem.channels):
        bad = rms[:, j] > MISMATCH_RATIO
        w = 0
        while w < W:
            if not bad[w]:
                w += 1
                continue
            w1 = w
            while w1 + 1 < W and bad[w1 + 1] and abs(t_w[w1 + 1] - t_w[w1] - ws) < 1e-6:
                w1 += 1
            sel = slice(w, w1 + 1)
            share = float(excess[sel, j].sum() / total_excess)
            res = r[sel, :, j].ravel()
            corr = {}
            for name, x in regs.items():
                xv = x[sel].ravel()
                if np.std(xv) > 1e-9 and np.std(res) > 0:
                    # residual vs regressor increment: what changes with it
                    corr[name] = float(np.corrcoef(res, xv - xv.mean())[0, 1])
            top = sorted(corr.items(), key=lambda kv: -abs(kv[1]))[:2]
            note = (f"{_LONG[ch]} residual {rms[sel, j].mean():.1f}x its noise level"
                    + ("; follows " + ", ".join(f"{k} (r = {v:+.2f})" for k, v in top if abs(v) > 0.3)
                       if any(abs(v) > 0.3 for _, v in top) else "; not correlated with the inputs"))
            out.append({"channel": ch, "t_start_s": round(float(t_w[w]), 2),
                        "t_end_s": round(float(t_w[w1] + ws), 2), "share": round(share, 3), "note": note})
            w = w1 + 1
    out.sort(key=lambda m: -m["share"])
    return out[:20]


def _sentence(cand: Candidate, flight: Flight) -> str:
    e = cand.entries[0]
    vals = {p.json_name: v for p, v in zip(e.params, cand.values, strict=False)}
    sig = {p.json_name: s for p, s in zip(e.params, cand.sigma, strict=False)}
    when = f" from t = {cand.onset_s:.1f} s on" if cand.onset_s is not None else ""
    t = e.target
    if e.effect == "wind":
        w = np.hypot(vals["wn"], vals["we"])
        frm = (np.degrees(np.arctan2(-vals["we"], -vals["wn"])) + 360) % 360
        held = cand.held.get("wd")
        vertical = f" (vertical {vals['wd']:+.1f} m/s)" if held is None else ""
        text = (f"A steady wind of {w:.1f} m/s from {frm:.0f} deg{vertical} makes the "
                f"recorded ground velocity and attitude consistent with the airframe's aerodynamics{when}; "
                "the nominal model flies in still air.")
        if held is not None:
            text += (f" Its vertical component is held at 0 (the free fit's {held['fitted']:+.2f} m/s is "
                     f"not claimed: {held['reason']}).")
        return text
    if e.effect == "actuator_lag":
        return (f"The {t} deflects as if through a first-order lag of {1000 * vals['tau_s']:.0f} ms "
                f"(+-{1000 * sig['tau_s']:.0f} ms){when}: the aircraft's response trails the {t} "
                "commands by more than an ideal servo would.")
    if e.effect == "actuator_delay":
        return (f"The {t} acts {1000 * vals['delay_s']:.0f} ms (+-{1000 * sig['delay_s']:.0f} ms) after its "
                f"command{when}: a transport delay between servo output and surface.")
    if e.effect == "control_effectiveness":
        if vals["gain"] >= 0.7:
            cause = "; its throw or derivative is off."
        elif cand.onset_s is not None:
            cause = ": consistent with a surface damaged, stuck or disconnected at that time."
        else:  # present from the first sample: nothing says it changed in flight
            cause = ("; present from the start of the recording, so a wrong throw, servo setting or "
                     "derivative in the airframe file is as likely as damage.")
        return (f"The {t} is {100 * vals['gain']:.0f} % (+-{100 * sig['gain']:.1f} %) as effective as the "
                f"airframe file says{when}" + cause)
    if e.effect == "control_offset":
        return (f"The {t} zero sits {np.degrees(vals['offset_rad']):+.2f} deg from the servo trim{when}: "
                "the trim the autopilot holds is not the surface's neutral.")
    if e.effect == "moment_bias":
        return (f"A constant {t} moment coefficient of {vals['delta_C']:+.4f} is missing from the "
                f"model{when} "
                "(CG shift, warp or incidence).")
    if e.effect == "damping_error":
        return (f"The {t} damping derivative is off by {vals['delta_C']:+.3f}{when}: the recorded {t} rate "
                "decays " + ("faster" if vals["delta_C"] < 0 else "slower") + " than the model's.")
    if e.effect == "drag_error":
        return (f"The aircraft has {vals['delta_C_D_p']:+.4f} more parasitic drag coefficient than "
                f"modelled{when}.")
    if e.effect == "thrust_scale":
        return (f"The propeller gives {100 * vals['gain']:.0f} % (+-{100 * sig['gain']:.1f} %) of the "
                "modelled "
                f"thrust{when}" + (": the motor has failed or is not driven." if vals["gain"] < 0.2 else "."))
    if e.effect == "mass_error":
        return f"The aircraft flies as if it weighed {vals['mass_kg']:.2f} kg{when}."
    if e.effect == "airspeed_sensor_scale":
        return (f"The airspeed sensor reads {vals['gain']:.3f} x the true airspeed "
                f"(+-{sig['gain']:.3f}){when}: " + (
                    "a change in the pitot-static reading (blockage, water or a leak)."
                    if cand.onset_s is not None else "a calibration (ARSPD_RATIO) error."))
    if e.effect == "sensor_delay":
        return (f"The attitude and rate streams lag the motion by {1000 * vals['delay_s']:.0f} ms{when}.")
    return e.effect


def _finding(dec: Decision, fit_before: float, fit_after: float, flight: Flight) -> dict:
    cand = dec.candidate
    e = cand.entries[0]
    params = {}
    unc = {}
    for _key, name, v, s in param_names_of(cand):
        params[name] = round(v, 5)
        unc[name] = round(s, 5) if np.isfinite(s) else None
    for name in cand.held:  # held at nominal (0) for want of evidence: in the document as 0
        params[name] = 0.0
        unc[name] = None
    expl = _sentence(cand, flight)
    agree = [r for r in dec.reasons if r.startswith("agrees with")]
    if dec.significant and agree:
        expl += " It " + agree[0] + "."
    if not dec.significant:
        expl = "Not claimed: " + "; ".join(dec.reasons) + ". " + expl
    out = {"effect": e.effect, "target": e.target, "params": params,
           "t_start_s": None if cand.onset_s is None else round(float(cand.onset_s), 2),
           "significant": bool(dec.significant), "score_before": round(fit_before, 4),
           "score_after": round(fit_after, 4), "explanation": expl, "uncertainty": unc}
    if cand.onset_s is not None and cand.onset_sigma_s is not None:
        out["t_start_uncertainty_s"] = round(float(cand.onset_sigma_s), 2)
    if cand.held:
        out["held"] = {k: dict(v) for k, v in cand.held.items()}
    return out


def _wind_evidence(flight: Flight) -> tuple[np.ndarray | None, str]:
    """Wind from the data alone: the autopilot's estimate, else the wind triangle."""
    if flight.wind_autopilot is not None:
        w = flight.wind_autopilot[flight.airborne]
        w = w[np.all(np.isfinite(w), axis=1)]
        if w.size:
            return np.median(w, axis=0), "the autopilot's WIND estimate"
    if flight.pitot_ok:
        a = flight.arrays
        m = flight.airborne & np.isfinite(a.Va)
        _phi, th, psi = a.euler[m].T
        d = np.column_stack([np.cos(th) * np.cos(psi), np.cos(th) * np.sin(psi), -np.sin(th)])
        w = a.v_ned[m] - a.Va[m, None] * d
        w = np.median(w, axis=0)
        w[2] = 0.0  # the body axis is not the velocity vector: the vertical part is alpha, not wind
        return w, "the wind triangle (ground velocity minus airspeed along the heading)"
    return None, ""


def _check_evidence(dec: Decision, flight: Flight) -> bool:
    """Issue 10: a fitted value must agree with the data's own evidence.

    Returns True when independent evidence confirms the value (a wind that matches the
    autopilot's WIND estimate or the wind triangle).
    """
    e = dec.candidate.entries[0]
    if e.effect != "wind" or not dec.significant:
        return False
    w_fit = dec.candidate.values[:2]
    w_ev, source = _wind_evidence(flight)
    if w_ev is None:
        return False
    diff = float(np.hypot(*(w_fit - w_ev[:2])))
    if diff > max(2.0, 0.35 * float(np.hypot(*w_ev[:2]))):
        dec.significant = False
        dec.reasons.append(f"disagrees with {source} ({np.hypot(*w_ev[:2]):.1f} m/s) by {diff:.1f} m/s")
        return False
    dec.reasons.append(f"agrees with {source} within {diff:.1f} m/s")
    return True


def _regime_consistency(problem: Problem, dec: Decision, base: np.ndarray) -> None:
    """Under structural mismatch: a real effect has one plausible value in every regime.

    Refitted on each half of the windows split by mean airspeed, by throttle and by bank (the
    regimes the structural finding reports), the halves must agree and each must lie within
    the effect's plausibility bounds.
    """
    cand = dec.candidate
    a = problem.flight.arrays
    speed = a.Va if problem.flight.pitot_ok else np.linalg.norm(a.v_ned, axis=1)
    splits = (("airspeed", speed), ("throttle", a.delta_cmd[:, 3]), ("bank", np.abs(a.euler[:, 0])))
    for name, x in splits:
        split = _half_fits(problem, base, cand, x)
        if split is None:
            continue
        fits = split[0]
        for i, p in enumerate(cand.entries[0].params):
            v1, v2 = fits[0].values[i], fits[1].values[i]
            s = float(np.hypot(fits[0].sigma[i], fits[1].sigma[i]))
            outside = [v for v in (v1, v2) if not p.plausible_lo <= v <= p.plausible_hi]
            if abs(v1 - v2) > max(3 * s, 0.3 * abs(cand.values[i] - p.nominal) + p.floor) or outside:
                dec.significant = False
                dec.reasons.append(
                    f"{p.json_name} is {v1:.3g} at low and {v2:.3g} at high {name}"
                    + (f" (outside [{p.plausible_lo:.3g}, {p.plausible_hi:.3g}])" if outside else "")
                    + ": it soaks up a structural error instead of describing one physical effect")
                return


def _evidence_checks(problem: Problem, dec: Decision, base: np.ndarray, flight: Flight,
                     structural: bool) -> None:
    """The data's own evidence on a claim (:func:`_check_evidence`) and, under structural
    mismatch when that evidence does not confirm it, its regime consistency. Mutates ``dec``."""
    confirmed = _check_evidence(dec, flight)
    if structural and not confirmed:
        _regime_consistency(problem, dec, base)


def _structural_finding(problem: Problem, params: np.ndarray, score: float, fit: dict) -> dict | None:
    r = problem.residuals(params[None])[0]
    n = r.size
    ratio = float(np.sum(r**2) / n)
    if ratio < STRUCTURAL_RATIO:
        return None
    per = np.mean(r**2, axis=(0, 1))
    worst = [problem.channels[j] for j in np.argsort(-per)[:3] if per[j] > STRUCTURAL_RATIO]
    a = problem.flight.arrays
    speed = a.Va if problem.flight.pitot_ok else np.linalg.norm(a.v_ned, axis=1)
    w_cost = np.sum(r**2, axis=(1, 2))
    v_w = np.array([np.nanmean(speed[s : s + problem.n_steps]) for s in problem.starts])
    bank_w = np.array([np.nanmean(np.abs(a.euler[s : s + problem.n_steps, 0])) for s in problem.starts])
    thr_w = np.array([np.nanmean(a.delta_cmd[s : s + problem.n_steps, 3]) for s in problem.starts])
    regimes = []
    for name, x, unit, scale in (("airspeed", v_w, "m/s", 1.0), ("bank", bank_w, "deg", 57.2958),
                                 ("throttle", thr_w, "%", 100.0)):
        if np.std(x) < 1e-6:
            continue
        med = np.median(x)
        lo_c, hi_c = w_cost[x <= med].mean(), w_cost[x > med].mean() if np.any(x > med) else 0.0
        if max(lo_c, hi_c) > 1.5 * min(lo_c, hi_c):
            side = "above" if hi_c > lo_c else "below"
            factor = max(lo_c, hi_c) / max(min(lo_c, hi_c), 1e-9)
            regimes.append(f"worse {side} {name} {med * scale:.0f} {unit} ({factor:.1f}x)")
    formulas = _sparse_residual_terms(problem)
    chans = ", ".join(f"{_LONG[c]} (R^2 {fit[c]['r2']:.2f})" for c in worst) or "several channels"
    text = (f"Structural mismatch: after the catalog search the model still misses {chans}; the residual is "
            f"{ratio:.0f}x the noise level" + (", " + "; ".join(regimes) if regimes else "")
            + ". No catalog effect (or pair) within plausible bounds repairs it: the airframe's coefficients "
              "do not describe this aircraft and need identifying (companiond identify, or diagnose "
              "--identify-from a healthy flight)."
            + (" Sparse regression of the equation-error residual coefficients: " + "; ".join(formulas) + "."
               if formulas else ""))
    return {"effect": "other", "target": "airframe", "params": {"residual_to_noise": round(ratio, 1),
                                                               "channels": worst,
                                                               "residual_terms": formulas},
            "t_start_s": None, "significant": True, "score_before": round(score, 4),
            "score_after": round(score, 4), "explanation": text}


_LIBRARY = ("1", "alpha", "beta", "qh", "ph", "rh", "de", "da", "dr", "alpha^2", "alpha*de")


def _sparse_residual_terms(problem: Problem, max_terms: int = 3) -> list[str]:
    """Stepwise regression of the equation-error residuals on a library of candidate terms.

    Residual = coefficient reconstructed from the measured accelerations and angular
    accelerations minus the airframe's model of it (identify.equation_error_data); terms enter
    while each adds at least 5 % of R^2 (forward selection, SIDPAC's stepwise idea).
    """
    from companiond.diagnose.identify import _EQUATIONS, equation_error_data

    try:
        d = equation_error_data(problem.flight, problem.airframe)  # empty without accelerometers
    except (ValueError, np.linalg.LinAlgError):  # a segment too short to filter, a singular fit
        return []
    if d["1"].size < 100:
        return []
    d = dict(d)
    d["alpha^2"] = d["alpha"] ** 2
    d["alpha*de"] = d["alpha"] * d["de"]
    A = problem.airframe.aero
    out = []
    for y_name, terms in _EQUATIONS.items():
        model = sum(float(getattr(A, c)) * d[r] for c, r in terms)
        y = d[y_name] - model
        ok = np.isfinite(y)
        y = y[ok]
        lib = {k: d[k][ok] for k in _LIBRARY}
        chosen: list[str] = []
        r2_prev = 0.0
        sst = float(np.sum((y - y.mean()) ** 2)) or 1e-12
        for _ in range(max_terms):
            best = None
            for k, x in lib.items():
                if k in chosen or (k != "1" and np.std(x) < 1e-6):
                    continue
                X = np.column_stack([lib[c] for c in [*chosen, k]])
                th, *_ = np.linalg.lstsq(X, y, rcond=None)
                r2 = 1.0 - float(np.sum((y - X @ th) ** 2)) / sst if "1" in [*chosen, k] else \
                    1.0 - float(np.sum((y - X @ th) ** 2)) / (float(y @ y) or 1e-12)
                if best is None or r2 > best[0]:
                    best = (r2, k, th)
            if best is None or best[0] - r2_prev < 0.05:
                break
            r2_prev, k, th = best
            chosen.append(k)
        if chosen:
            X = np.column_stack([lib[c] for c in chosen])
            th, *_ = np.linalg.lstsq(X, y, rcond=None)
            body = " ".join(f"{v:+.3g}" + ("" if c == "1" else f" {c}")
                            for c, v in zip(chosen, th, strict=True))
            out.append(f"delta {y_name} = {body} (R^2 {r2_prev:.2f})")
    return out


#: Effects that describe the aircraft itself (its surfaces, servos, mass, aerodynamics,
#: propulsion). Wind is the day's weather and the sensor effects the day's calibration:
#: an identification fits those as nuisances and does not write them into the airframe.
AIRCRAFT_EFFECTS = ("actuator_lag", "actuator_delay", "control_effectiveness", "control_offset",
                     "moment_bias", "damping_error", "drag_error", "thrust_scale", "mass_error")


def _reference_check(decisions: list[Decision], reference: str | Path | Flight, airframe: Airframe,
                     progress=None) -> list[str]:
    """A claim the healthy reference flight also needs, or one present from the first sample
    that the reference does not show, is not a failure of this flight.

    ``reference`` is a healthy recording of the same aircraft (the one the airframe was
    identified from, ``--identify-from``). Every claimed aircraft effect (see
    :data:`AIRCRAFT_EFFECTS`) is refitted on the reference's windows with the same airframe,
    from the claimed value, and weighed there by the same decision rule (explain._decide):

    - the reference needs it too (significant there, on the same side of nominal): it
      describes the airframe model or the aircraft's set-up, not this flight: not claimed;
    - the reference does not need it and it is present from the first sample (no onset):
      the two recordings differ from take-off on, which a set-up change between them (servo
      throw or trim, payload, a re-rigged surface) explains as well as damage: the
      identification does not transfer, which is a note, not a damage claim;
    - with an onset inside this flight it stays a claim (the aircraft changed in flight).

    Returns notes for the document. Mutates the decisions' ``significant`` and ``reasons``.
    """
    from companiond.diagnose.explain import _decide, _effective_tau
    from companiond.diagnose.flight import RecordingUnusable

    todo = [d for d in decisions if d.significant and d.candidate.entries[0].effect in AIRCRAFT_EFFECTS]
    if not todo:
        return []
    name = Path(reference.path if isinstance(reference, Flight) else str(reference)).name
    if progress:
        progress(f"checking {len(todo)} claim(s) against the healthy reference flight {name}")
    try:
        ref_flight = reference if isinstance(reference, Flight) else load_flight(reference, airframe)
        ref = build_problem(ref_flight, airframe, max_windows=30)
    except RecordingUnusable as exc:
        return [f"healthy reference flight not usable for the claims' check: {exc}"]
    nominal = nominal_params(airframe)
    r0 = ref.residuals(nominal[None])[0]
    J0 = float(np.sum(r0**2))
    n_eff = r0.size / max(_effective_tau(r0), 1.0)
    notes = []
    for dec in todo:
        cand = dec.candidate
        fit = _fit_candidate(ref, nominal, cand.entries, cand.values, None, max_nfev=6)
        there = _decide(ref, fit, J0, float(r0.size), n_eff)
        same_side = all(np.sign(a - p.nominal) == np.sign(b - p.nominal)
                        for p, a, b in zip(cand.entries[0].params, cand.values, fit.values, strict=False))
        vals = ", ".join(f"{nm}={v:.3g}" for _k, nm, v, _s in param_names_of(fit))
        key = f"{cand.entries[0].effect} ({cand.entries[0].target})" if cand.entries[0].target else \
            cand.entries[0].effect
        if there.significant and same_side:
            dec.significant = False
            dec.reasons.append(f"the healthy reference flight {name} needs it too ({vals} there): it "
                               "describes the airframe model or the aircraft's set-up, not a failure "
                               "of this flight")
            notes.append(f"{key} is found on the healthy reference flight {name} as well: a property "
                         "of the airframe model, not a finding of this flight")
        elif cand.onset_s is None:
            dec.significant = False
            dec.reasons.append(f"present from the first sample and not on the healthy reference flight "
                               f"{name} ({vals} there): a set-up difference between the two recordings "
                               "(servo throw or trim, payload, rigging) explains it as well as damage "
                               "or another change to the aircraft; the identification does not "
                               "transfer to this recording")
            notes.append(f"the airframe identified from {name} does not transfer to this recording: "
                         f"{key} differs from the first sample on (not a damage finding)")
    return notes


def _redecide_after_refusals(problem: Problem, accepted: list[Decision], nominal: np.ndarray,
                             noise_cost: float, flight: Flight, structural: bool) -> None:
    """The stepwise search fitted every effect on top of the ones accepted before it; when a
    later check refused one of those, the effects after it are refitted on the claims that
    remain and weighed again by the same decision rule (else a value that only made sense
    beside the refused effect would be claimed). Mutates the decisions."""
    from companiond.diagnose.explain import _cross_validates, _decide, _effective_tau

    base = nominal.copy()
    refused: list[str] = []
    for dec in accepted:
        if not dec.significant:
            refused.append(dec.candidate.entries[0].key)
            continue
        if refused:
            cand = dec.candidate
            r_base = problem.residuals(base[None])[0]
            n_eff = r_base.size / max(_effective_tau(r_base), 1.0)
            refit = _fit_candidate(problem, base, cand.entries, cand.values, cand.onset_s)
            refit.held = cand.held
            dec2 = _decide(problem, refit, float(np.sum(r_base**2)), noise_cost, n_eff)
            if dec2.significant:
                _cross_validates(problem, base, refit, dec2)
            if dec2.significant:
                _evidence_checks(problem, dec2, base, flight, structural)
            why = f"refitted without {', '.join(refused)} (refused)"
            dec.candidate, dec.cost_before, dec.p_value, dec.delta_bic = (
                refit, dec2.cost_before, dec2.p_value, dec2.delta_bic)
            dec.significant = dec2.significant
            dec.reasons = [f"{why}: {r}" for r in dec2.reasons] if not dec2.significant else [
                why, *dec2.reasons]
            if not dec.significant:
                refused.append(cand.entries[0].key)
                continue
        base = dec.candidate.apply(base)


def diagnose_flight(flight: Flight, airframe: Airframe, airframe_name: str, progress=None,
                    max_effects: int = 2, max_windows: int | None = 60,
                    reference: str | Path | Flight | None = None) -> Diagnosis:
    """Diagnose an already-loaded flight (see :func:`diagnose_recording`)."""
    problem = build_problem(flight, airframe, max_windows=max_windows)
    nominal = nominal_params(airframe)
    if progress:
        progress(f"{problem.starts.size} windows of {problem.window_s:.1f} s, channels "
                 + " ".join(problem.channels))
    fit0, score0, raw0 = fit_metrics(problem, nominal)
    mismatch = _locate(problem, nominal)
    ex = explain(problem, max_effects=max_effects, progress=progress)
    structural_pre = float(ex.final_cost / ex.n_samples) >= STRUCTURAL_RATIO
    findings = []
    theta = nominal.copy()
    score_prev = score0
    accepted = [d for d in ex.decisions if d.significant]
    for dec in accepted:
        _evidence_checks(problem, dec, theta, flight, structural_pre)
    reference_notes = ([] if reference is None else
                       _reference_check(accepted, reference, airframe, progress))
    _redecide_after_refusals(problem, accepted, nominal, ex.n_samples, flight, structural_pre)
    theta = nominal.copy()

    def cost(th):
        return float(np.sum(problem.residuals(th[None]) ** 2))

    order: dict[int, float] = {}  # id(finding) -> cost it explains (the document's order)
    cost_prev = cost(theta)
    for dec in ex.decisions:
        if dec.significant:
            theta_after = dec.candidate.apply(theta)
            _, score_after, _ = fit_metrics(problem, theta_after)
            findings.append(_finding(dec, score_prev, score_after, flight))
            cost_after = cost(theta_after)
            order[id(findings[-1])] = cost_prev - cost_after
            cost_prev = cost_after
            theta = theta_after
            score_prev = score_after
        else:
            _, sa, _ = fit_metrics(problem, dec.candidate.apply(theta))
            findings.append(_finding(dec, score_prev, sa, flight))
    fit1, score1, raw1 = fit_metrics(problem, theta)
    structural = _structural_finding(problem, theta, score1, fit1)
    if structural is not None:
        findings.insert(0, structural)
        # what is left above the noise is the part of the mismatch the structural finding explains
        order[id(structural)] = cost_prev - ex.n_samples
    for note in flight.notes:
        if "pitot" in note:
            findings.append({"effect": "other", "target": "airspeed sensor", "params": {},
                             "t_start_s": None, "significant": True, "score_before": round(score1, 4),
                             "score_after": round(score1, 4),
                             "explanation": f"The {note.split(':')[0]}; the airspeed channel is left out of "
                                            "the comparison and airspeed is rebuilt from ground velocity."})
    sig = [f for f in findings if f["significant"]]
    rest = [f for f in findings if not f["significant"]]
    sig.sort(key=lambda f: -order.get(id(f), -1.0))  # data-quality notes last
    compat = sensor_check(flight, catalog_findings=findings, progress=progress)
    sig += [f for f in compat.findings if f["significant"]]
    rest += [f for f in compat.findings if not f["significant"]]
    doc = {
        "schema": SCHEMA,
        "recording": Path(flight.path).name,
        "airframe": airframe_name,
        "duration_s": round(flight.duration_s, 2),
        "baseline": {"fit": fit0, "score": round(score0, 4)},
        "mismatch": mismatch,
        "findings": sig + rest,
        "final": {"fit": fit1, "score": round(score1, 4)},
        "notes": list(flight.notes) + reference_notes,
        "sensors": compat.document(),
        "method": {
            "windows": int(problem.starts.size), "window_s": round(problem.window_s, 2),
            "rate_hz": round(1.0 / flight.arrays.dt, 2), "channels": list(problem.channels),
            "score": "mean over channels of max(R^2, 0) of windowed output-error simulations",
            "cost_to_noise_before": round(ex.baseline_cost / ex.n_samples, 2),
            # of the claimed model (a finding the checks above refused is not in it)
            "cost_to_noise_after": round(cost(theta) / ex.n_samples, 2),
            "model_evaluations": int(problem.evals),
            # the IMU stream's time skew against the attitude stream, measured from the data
            # (flight.imu_attitude_skew) and removed when resolved
            "imu_skew": _imu_skew_summary(flight),
            # the residual in physical units beside the noise it is measured against: a
            # nearly noise-free recording (SITL) makes "x noise" large for small errors
            "units": {c: _UNITS[c] for c in problem.channels},
            "noise_estimated": {c: _round_sig(flight.noise.get(c, float("nan"))) for c in problem.channels},
            "noise_used": {c: _round_sig(float(s)) for c, s in zip(problem.channels, problem.scale,
                                                                  strict=True)},
            "residual_rms_before": _rms_by_channel(problem, raw0),
            "residual_rms_after": _rms_by_channel(problem, raw1),
        },
    }
    return Diagnosis(doc, flight, problem, ex, nominal, theta)


def sensor_check(flight: Flight, catalog_findings=(), progress=None):
    """The data-compatibility check (compatibility.py) on the flight's own sensor streams.

    Sensor errors the dynamics cannot see (accelerometer and gyro biases, alpha/beta vane
    errors, the pitot's scale) from the kinematics alone, on the part of the recording being
    diagnosed. An ``airspeed_sensor_scale`` the catalog search already weighed is not
    reported twice: the catalog's finding, fitted on the dynamics, stands.
    """
    from companiond.diagnose.compatibility import (
        CompatibilityConfig,
        CompatibilityResult,
        compatibility_findings,
    )

    signals = flight.extra.get("signals")
    if signals is None:  # a flight built from arrays (tests, the generator): nothing to check
        return CompatibilityResult(findings=[], skipped="no sensor streams with this flight")
    if progress:
        progress("data compatibility: sensor biases and air-data errors from the kinematics")
    t_range = flight.extra.get("t_range_s")
    span = None
    if t_range is not None:  # the document's time base starts at the first message
        t0 = float(flight.extra.get("t0_s", 0.0))
        span = (t_range[0] + t0, t_range[1] + t0)
    # the airspeed stream's own filter, when the flight measured one, is the check's too
    config = CompatibilityConfig(airspeed_lag_s=flight.arrays.airspeed_lag_s)
    result = compatibility_findings(signals, config=config, span_s=span,
                                    max_windows=SENSOR_CHECK_WINDOWS)
    weighed = {f["effect"] for f in catalog_findings}
    if "airspeed_sensor_scale" in weighed:
        result = dataclasses.replace(result, findings=[
            f for f in result.findings if f["effect"] != "airspeed_sensor_scale"])
    return result


def _round_sig(v: float, digits: int = 3) -> float | None:
    if not np.isfinite(v):
        return None
    return float(f"{v:.{digits}g}")


def _rms_by_channel(problem: Problem, raw: np.ndarray) -> dict[str, float | None]:
    """RMS of the windowed residual per compared channel [the channel's SI unit]."""
    out = {}
    for c in problem.channels:
        e = raw[..., OUTPUT_CHANNELS.index(c)]
        e = e[np.isfinite(e)]
        out[c] = _round_sig(float(np.sqrt(np.mean(e**2)))) if e.size else None
    return out


def _imu_skew_summary(flight: Flight) -> dict | None:
    skew = (flight.extra or {}).get("imu_skew")
    if skew is None:
        return None
    return {"skew_s": _round_sig(float(skew.skew_s)), "sigma_s": _round_sig(float(skew.sigma_s)),
            "applied": bool(skew.resolved), "reason": skew.reason}


def diagnose_recording(path: str | Path, airframe: Airframe, airframe_name: str | None = None,
                       progress=None, max_effects: int = 2,
                       reference: str | Path | None = None) -> Diagnosis:
    """Read ``path``, diagnose it against ``airframe``; raises RecordingUnusable.

    ``reference``: a healthy recording of the same aircraft (``--identify-from``'s); claims
    it needs too, or that it lacks while present from this recording's first sample, are
    notes, not failures (:func:`_reference_check`).
    """
    flight = load_flight(path, airframe)
    return diagnose_flight(flight, airframe, airframe_name or airframe.name, progress, max_effects,
                           reference=reference)


def summary_text(doc: dict) -> str:
    lines = [f"diagnose {doc['recording']} against {doc['airframe']} ({doc['duration_s']:.0f} s)"]
    lines.append(f"fit score {doc['baseline']['score']:.3f} -> {doc['final']['score']:.3f}")
    for note in doc.get("notes", []):
        lines.append(f"note: {note}")
    if doc["mismatch"]:
        lines.append("mismatch:")
        for m in doc["mismatch"][:6]:
            lines.append(f"  {m['channel']:>5} {m['t_start_s']:7.1f}-{m['t_end_s']:7.1f} s  "
                         f"share {m['share']:.2f}  {m['note']}")
    sig = [f for f in doc["findings"] if f["significant"]]
    if sig:
        lines.append("findings:")
        for f in sig:
            lines.append(f"  * {f['effect']}" + (f" ({f['target']})" if f["target"] else "") + ": "
                         + f["explanation"])
    else:
        lines.append("no significant finding: the model explains the recording to its noise level")
    lines.append("fit per channel (R^2 before -> after; RMS residual after, and the noise it is "
                 "weighed against):")
    m = doc.get("method", {})
    rms, noise, units = m.get("residual_rms_after", {}), m.get("noise_used", {}), m.get("units", {})
    for ch, v in doc["final"]["fit"].items():
        b = doc["baseline"]["fit"][ch]["r2"]
        extra = ""
        if rms.get(ch) is not None and noise.get(ch) is not None:
            extra = f"   rms {rms[ch]:.3g} {units.get(ch, '')} (noise {noise[ch]:.3g})"
        lines.append(f"  {ch:>5}: {b:7.3f} -> {v['r2']:7.3f}{extra}")
    return "\n".join(lines)

