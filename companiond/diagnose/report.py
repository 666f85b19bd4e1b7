"""Stage 7, report: the ``companiond.diagnose/1`` document and its one-screen summary.

Every finding carries the contract's keys (effect, target, params, t_start_s, significant,
score_before, score_after, explanation) and, beside them, the decision rule's ``test`` (its
name, statistic, degrees of freedom, p-value and the level it was held to), the evidence
checks' outcomes (``checks``), the uncertainties, and parameters held at nominal (``held``).
The top of the document says the per-recording false-alarm probability the rule was set to
(``decision_rule``). Pure; no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from companiond.diagnose.checks import Verdict
from companiond.diagnose.fit import Candidate
from companiond.diagnose.locate import CHANNEL_NAMES
from companiond.diagnose.select import Decision
from companiond.diagnose.structural import Structural
from companiond.diagnose.terms import TermClaim
from companiond.diagnose.turbulence import Turbulence
from companiond.identify.data import OUTPUT_CHANNELS

__all__ = ["SCHEMA", "catalog_finding", "model_term_finding", "rms_by_channel", "round_sig", "sentence",
           "structural_finding",
           "summary_text", "turbulence_finding"]

SCHEMA = "companiond.diagnose/1"


def _r(v: float, digits: int = 5) -> float | None:
    return round(float(v), digits) if v is not None and math.isfinite(v) else None


def sentence(cand: Candidate) -> str:
    """One sentence a flight-test engineer would accept for a fitted catalog effect."""
    e = cand.entries[0]
    vals = {p.json_name: v for p, v in zip(e.params, cand.values, strict=False)}
    sig = {p.json_name: s for p, s in zip(e.params, cand.sigma, strict=False)}
    when = f" from t = {cand.onset_s:.1f} s on" if cand.onset_s is not None else ""
    t = e.target
    if e.effect == "wind":
        w = math.hypot(vals["wn"], vals["we"])
        frm = (math.degrees(math.atan2(-vals["we"], -vals["wn"])) + 360) % 360
        held = cand.held.get("wd")
        vertical = f" (vertical {vals['wd']:+.2f} m/s)" if "wd" in vals else ""
        text = (f"A steady wind of {w:.1f} m/s from {frm:.0f} deg{vertical}{when} makes the recorded "
                "ground velocity and attitude consistent with the airframe's aerodynamics; the nominal "
                "model flies in still air.")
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
        return (f"The {t} zero sits {math.degrees(vals['offset_rad']):+.2f} deg from the servo trim{when}: "
                "the trim the autopilot holds is not the surface's neutral.")
    if e.effect == "moment_bias":
        return (f"A constant {t} moment coefficient of {vals['delta_C']:+.4f} is missing from the "
                f"model{when} (CG shift, warp or incidence).")
    if e.effect == "damping_error":
        return (f"The {t} damping derivative is off by {vals['delta_C']:+.3f}{when}: the recorded {t} rate "
                "decays " + ("faster" if vals["delta_C"] < 0 else "slower") + " than the model's.")
    if e.effect == "drag_error":
        return (f"The aircraft has {vals['delta_C_D_p']:+.4f} more parasitic drag coefficient than "
                f"modelled{when}.")
    if e.effect == "thrust_scale":
        return (f"The propeller gives {100 * vals['gain']:.0f} % (+-{100 * sig['gain']:.1f} %) of the "
                f"modelled thrust{when}"
                + (": the motor has failed or is not driven." if vals["gain"] < 0.2 else "."))
    if e.effect == "mass_error":
        return f"The aircraft flies as if it weighed {vals['mass_kg']:.2f} kg{when}."
    if e.effect == "airspeed_sensor_scale":
        return (f"The airspeed sensor reads {vals['gain']:.3f} x the true airspeed "
                f"(+-{sig['gain']:.3f}){when}: " + (
                    "a change in the pitot-static reading (blockage, water or a leak)."
                    if cand.onset_s is not None else "a calibration (ARSPD_RATIO) error."))
    if e.effect == "sensor_delay":
        return f"The attitude and rate streams lag the motion by {1000 * vals['delay_s']:.0f} ms{when}."
    return e.effect


def catalog_finding(decision: Decision, score_before: float, score_after: float) -> dict:
    """The document entry of a weighed catalog candidate."""
    cand = decision.candidate
    e = cand.entries[0]
    params, unc = {}, {}
    for _key, name, v, s in cand.named():
        params[name] = _r(v)
        unc[name] = _r(s)
    for name in cand.held:  # held at nominal for want of evidence: in the document as 0
        params[name] = 0.0
        unc[name] = None
    text = sentence(cand)
    agree = [o.reason for o in decision.outcomes if o.check == "wind_evidence" and o.reason]
    if decision.claimed and agree:
        text += " It " + agree[0] + "."
    if not decision.claimed:
        text = "Not claimed: " + "; ".join(decision.reasons) + ". " + text
    out = {"effect": e.effect, "target": e.target, "params": params,
           "t_start_s": None if cand.onset_s is None else round(float(cand.onset_s), 2),
           "significant": decision.claimed, "score_before": round(score_before, 4),
           "score_after": round(score_after, 4), "explanation": text, "uncertainty": unc,
           "test": decision.test.document(), "checks": [o.document() for o in decision.outcomes]}
    if cand.onset_s is not None and cand.onset_sigma_s is not None:
        out["t_start_uncertainty_s"] = round(float(cand.onset_sigma_s), 2)
    if cand.held:
        out["held"] = {k: dict(v) for k, v in cand.held.items()}
    return out


def turbulence_finding(turb: Turbulence, score_before: float, score_after: float) -> dict:
    g, cand = turb.gusts, turb.candidate
    when = f" from t = {cand.onset_s:.1f} s on" if cand.onset_s is not None else ""
    parts = [f"{n} {v:.2f} m/s" for n, v in (("longitudinal", g.sigma_u), ("lateral", g.sigma_v),
                                             ("vertical", g.sigma_w)) if v is not None]
    text = (f"Turbulence{when}: gusts reconstructed from the recording (the pitot against the "
            f"kinematic airspeed, the side force and the lift against the airframe's coefficients) have "
            f"RMS intensities {', '.join(parts)}, and flown as an input they explain the windows the "
            "nominal model misses (scale {:.2f}).".format(float(cand.values[0])))
    if not turb.claimed:
        why = [o.reason for o in turb.outcomes if o.verdict is Verdict.REFUSE] or [
            f"the test does not reject \"no turbulence\" (p = {turb.test.p_value:.2g}, level "
            f"{turb.test.level:.2g})"]
        text = f"Not claimed: {why[0]}. " + text
    out = {"effect": "turbulence", "target": None,
           "params": {"sigma": _r(g.sigma_u, 4), "sigma_u": _r(g.sigma_u, 4), "sigma_v": _r(g.sigma_v, 4),
                      "sigma_w": _r(g.sigma_w, 4), "gust_scale": _r(float(cand.values[0]), 4)},
           "t_start_s": None if cand.onset_s is None else round(float(cand.onset_s), 2),
           "significant": turb.claimed, "score_before": round(score_before, 4),
           "score_after": round(score_after, 4), "explanation": text,
           "uncertainty": {"gust_scale": _r(float(cand.sigma[0]), 4)}, "test": turb.test.document(),
           "checks": [o.document() for o in turb.outcomes]}
    if cand.onset_s is not None and cand.onset_sigma_s is not None:
        out["t_start_uncertainty_s"] = round(float(cand.onset_sigma_s), 2)
    return out


def model_term_finding(claim: TermClaim, score_before: float, score_after: float) -> dict:
    """The document entry of a weighed model term (terms.py): contracts/diagnose.md's
    ``model_term`` with the term in the vocabulary of dynamics.md's extra terms."""
    ee = claim.equation_error
    if claim.term is not None:
        params = {"regressors": claim.term.powers, "value": _r(float(claim.term.value))}
        what = f"{claim.coefficient} += {float(claim.term.value):+.4g} * {claim.term.label}"
        unc = {"value": _r(ee.get("sigma", float("nan"))), "gain": _r(claim.gain_sigma)}
    else:
        params = {"alpha_rad": [_r(a) for a in claim.table.alpha_rad],
                  "values": [_r(v) for v in claim.table.values]}
        what = (f"{claim.coefficient} += a table in alpha over {np.degrees(claim.table.alpha_rad[0]):.1f}.."
                f"{np.degrees(claim.table.alpha_rad[-1]):.1f} deg")
        unc = {"gain": _r(claim.gain_sigma)}
    text = (f"A term the airframe lacks: {what}. The equation error on the reconstructed "
            f"{claim.coefficient} leaves {ee['rms_before']:.3g} RMS with the model family alone and "
            f"{ee['rms_after']:.3g} with the terms its stepwise regression chose; flown on the windows, "
            f"the estimate scaled by {claim.gain:.2f} (+- {claim.gain_sigma:.2f}) lowers the cost "
            f"{claim.cost_before:.4g} -> {claim.cost_after:.4g} (the value given is the equation "
            "error's).")
    if not claim.claimed:
        text = (f"Not claimed: the test does not reject \"the term is negligible\" (p = "
                f"{claim.test.p_value:.2g}, level {claim.test.level:.2g}). " + text)
    return {"effect": "model_term", "target": claim.coefficient, "params": params, "t_start_s": None,
            "significant": claim.claimed, "score_before": round(score_before, 4),
            "score_after": round(score_after, 4), "explanation": text, "uncertainty": unc,
            "family_change": {k: _r(v) for k, v in claim.family_change.items()},
            "equation_error": {k: _r(v) for k, v in ee.items()},
            "test": claim.test.document()}


def structural_finding(st: Structural, residual_to_noise: float, worst: list[str], fit: dict,
                       regimes: list[str], score: float) -> dict:
    cand = st.candidate
    incr = {name: {"value": _r(v), "sigma": _r(s)} for _k, name, v, s in cand.named()}
    big = sorted(((abs(v["value"] / v["sigma"]) if v["sigma"] else 0.0, k) for k, v in incr.items()
                  if v["value"] is not None), reverse=True)[:3]
    chans = ", ".join(f"{CHANNEL_NAMES[c]} (R^2 {fit[c]['r2']:.2f})" for c in worst) or "several channels"
    text = (f"Structural mismatch: after the catalog search and the model terms the model still misses "
            f"{chans}; the residual is {residual_to_noise:.0f}x the noise level"
            + (", " + "; ".join(regimes) if regimes else "")
            + ". Increments of the airframe's own coefficients explain part of it ("
            + ", ".join(f"{k} {incr[k]['value']:+.3g} +- {incr[k]['sigma']:.2g}" for _z, k in big)
            + "): the airframe's coefficients do not describe this aircraft and need identifying "
              "(companiond identify, or diagnose --identify-from a healthy flight).")
    if st.residual_terms:
        text += " Stepwise regression of the equation-error residual coefficients: " + "; ".join(
            st.residual_terms) + "."
    if not st.claimed:
        if st.on_reference is not None and st.on_reference.rejects:
            text = ("Not claimed: the healthy reference flight needs the same increments (p = "
                    f"{st.on_reference.p_value:.2g}): the identified model's known limit, not a finding "
                    "of this flight. " + text)
        else:
            text = (f"Not claimed: the test does not reject \"the model's structure is right\" (p = "
                    f"{st.test.p_value:.2g}, level {st.test.level:.2g}). " + text)
    return {"effect": "other", "target": "airframe",
            "params": {"residual_to_noise": round(residual_to_noise, 1), "channels": worst,
                       "increments": incr, "residual_terms": list(st.residual_terms)},
            "t_start_s": None, "significant": st.claimed, "score_before": round(score, 4),
            "score_after": round(score, 4), "explanation": text, "test": st.test.document()}


def summary_text(doc: dict) -> str:
    """The human summary of a document (stdout)."""
    lines = [f"diagnose {doc['recording']} against {doc['airframe']} ({doc['duration_s']:.0f} s)"]
    rule = doc.get("decision_rule", {})
    if rule:
        lines.append(f"decision rule: false-alarm probability {rule['false_alarm_per_recording']:g} per "
                     f"recording ({rule['test']})")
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
            test = f.get("test")
            p = f"  [p = {test['p_value']:.2g}]" if test and test.get("p_value") is not None else ""
            lines.append(f"  * {f['effect']}" + (f" ({f['target']})" if f["target"] else "") + ": "
                         + f["explanation"] + p)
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


def rms_by_channel(windows, raw: np.ndarray) -> dict[str, float | None]:
    """RMS of the windowed residual per compared channel [the channel's SI unit]."""
    out = {}
    for c in windows.channels:
        e = raw[..., OUTPUT_CHANNELS.index(c)]
        e = e[np.isfinite(e)]
        out[c] = round_sig(float(np.sqrt(np.mean(e**2)))) if e.size else None
    return out


def round_sig(v: float, digits: int = 3) -> float | None:
    if not np.isfinite(v):
        return None
    return float(f"{v:.{digits}g}")
