"""Model terms: physics the model family leaves out, found in what the catalog leaves.

Theory of operation
-------------------
After the catalog steps, the recording's forces and moments are reconstructed as the six
non-dimensional coefficients (identify.equation_error.vocabulary_data: consistently
filtered, the air-relative velocity from the kinematics, the wind the catalog claimed or
the recording's own evidence of it, the deflections through the actuator effects the
catalog claimed). For each coefficient, stepwise regression in SIDPAC's manner
(identify.structure.discover_structure) over the family's own terms, always refitted (so a
moment bias, a damping or effectiveness error the catalog claimed is absorbed there), and
the candidate extra terms of contracts/dynamics.md (products of the regressor vocabulary up
to second order, and hinges in alpha that make a table) *proposes* the terms the
reconstruction supports.

A proposal is a claim only when the decision rule (rule.py) says so, on the windows, like
every catalog effect: the proposed term, with the change it brings to the family's own
coefficients in the equation-error refit, is scaled by one gain ``g`` (0: the model as it
is, 1: the equation-error estimate) and ``g`` is fitted by Gauss-Newton on the windows, the
sensor offsets profiled out as in fit.py; the robust Wald test of ``g`` beyond its negligible
size is held to the rule's level. The whole search counts as one hypothesis from the start
of the recording (pipeline's Rule), and its level is shared equally (Bonferroni) among
every candidate the stepwise regression could have proposed, so the per-recording
false-alarm probability holds whatever the regression chose. A term is negligible when what
it adds to its coefficient, beyond what the family's own terms can take up, is under
:data:`NEGLIGIBLE_SHARE` of the coefficient's recorded variation.

Accepted terms enter the model in the order of their F statistic; each later proposal is
fitted on top of the ones accepted. The result carries the windows with the accepted
terms in their airframe, for what follows (the structural finding, the final fit).

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from companiond.diagnose.fit import Model
from companiond.diagnose.rule import TEST_NAME, Rule, Test, WindowEvidence, wald, window_covariance
from companiond.identify.data import Flight
from companiond.identify.equation_error import vocabulary_data
from companiond.identify.structure import (
    FAMILY,
    Candidate,
    StructureResult,
    alpha_knots,
    discover_structure,
    product_candidates,
)
from companiond.identify.windows import (
    ACTUATOR_EFFECTS,
    BATCH_AIRCRAFT,
    SENSOR_BIAS_COLUMNS,
    Windows,
    effects_of_params,
    follows_of,
    param_index,
)
from companiond.model.actuators import actuator_response
from companiond.model.airframe import (
    REGRESSORS,
    TERM_COEFFICIENTS,
    Airframe,
    AlphaTable,
    ExtraTerms,
    ProductTerm,
    airframe_to_toml,
)

__all__ = ["FAMILY_FIELDS", "NEGLIGIBLE_SHARE", "TermClaim", "Terms", "airframe_document", "model_terms",
           "reweigh", "search_candidates", "with_proposals"]

#: A term adding less than this share of its coefficient's recorded variation (RMS, beyond
#: what the family's own terms take up) is negligible: no engineer would add it to a model.
NEGLIGIBLE_SHARE = 0.05
#: Proposals weighed on the windows at most (the strongest by F): each costs a few
#: simulations of every window.
MAX_PROPOSALS = 6
#: Secant iterations of a proposal's gain.
_ITERATIONS = 3
#: The gain is fitted within these bounds [-] (1: the equation-error estimate).
_GAIN_RANGE = (-2.0, 4.0)
_NUISANCE_STEP = 1e-3
#: Fewest reconstructed samples to search (a few seconds of a 50 Hz flight).
_MIN_SAMPLES = 500
#: The family's terms as airframe fields (dynamics.md); the drag polar's alpha terms have no
#: field of their own and stay as the airframe has them.
FAMILY_FIELDS: dict[str, dict[tuple[tuple[str, int], ...], str]] = {
    "C_L": {(): "C_L_0", (("alpha", 1),): "C_L_alpha", (("q_hat", 1),): "C_L_q",
            (("delta_e", 1),): "C_L_delta_e"},
    "C_D": {(): "C_D_p", (("q_hat", 1),): "C_D_q", (("delta_e", 1),): "C_D_delta_e"},
    "C_m": {(): "C_m_0", (("alpha", 1),): "C_m_alpha", (("q_hat", 1),): "C_m_q",
            (("delta_e", 1),): "C_m_delta_e"},
    **{c: {(): f"{c}_0", (("beta", 1),): f"{c}_beta", (("p_hat", 1),): f"{c}_p",
           (("r_hat", 1),): f"{c}_r", (("delta_a", 1),): f"{c}_delta_a",
           (("delta_r", 1),): f"{c}_delta_r"} for c in ("C_Y", "C_ell", "C_n")},
}


@dataclass(frozen=True, slots=True)
class TermClaim:
    """One proposed term weighed on the windows.

    Attributes
    ----------
    coefficient : ``C_L`` ... ``C_n``.
    term : the product term at its equation-error value, or None for a table.
    table : the table in alpha at its equation-error values, or None for a product.
    family_change : airframe aero field -> the change to the family's coefficient that comes
        with the term (the equation-error refit with it, against without it).
    gain, gain_sigma : the windows' fit of the scale of the equation-error estimate, and its
        uncertainty (the rule's window covariance) [-]; the rule tests the gain.
    test : the rule's verdict.
    equation_error : the equation-error estimate: ``value``, ``sigma``, ``f`` (a product),
        the coefficient's residual ``rms_before``/``rms_after`` and ``r2_before``/``r2_after``
        of the family alone and with every term the search chose.
    cost_before, cost_after : weighted window cost without and with it.
    """

    coefficient: str
    term: ProductTerm | None
    table: AlphaTable | None
    family_change: dict
    gain: float
    gain_sigma: float
    test: Test
    equation_error: dict
    cost_before: float
    cost_after: float

    @property
    def claimed(self) -> bool:
        return self.test.rejects

    @property
    def label(self) -> str:
        return self.term.label if self.term is not None else "table(alpha)"

    def applied(self, airframe: Airframe) -> Airframe:
        """``airframe`` with this term (or table) and its family change."""
        return _apply(airframe, self.term, self.table, self.family_change)


@dataclass(frozen=True)
class Terms:
    """The stage's result.

    Attributes
    ----------
    claims : every proposal weighed, in the order weighed.
    windows : the windows with the accepted terms (and their family changes) in the airframe.
    candidates : candidate terms the search could propose (the level's multiplicity).
    level : the p-value a proposal had to fall below.
    searches : coefficient -> the stepwise search (identify.structure.StructureResult).
    skipped : why nothing was searched, or None.
    screened : proposals not flown on the windows, each with why (negligible, or the
        equation error's own F short of the level).
    proposals : the proposals weighed (``_Proposal``), for :func:`reweigh`.
    """

    claims: tuple[TermClaim, ...]
    windows: Windows
    candidates: int
    level: float
    searches: dict
    skipped: str | None = None
    screened: tuple[str, ...] = ()
    proposals: tuple = ()

    @property
    def accepted(self) -> tuple[TermClaim, ...]:
        return tuple(c for c in self.claims if c.claimed)

    @property
    def airframe(self) -> Airframe:
        return self.windows.airframe


def _family_candidates(coefficient: str) -> list[Candidate]:
    return [Candidate(tuple((n, p[n]) for n in REGRESSORS if n in p)) for p in FAMILY[coefficient]]


def search_candidates(coefficient: str, regressors: dict) -> list[Candidate]:
    """The candidate extra terms of ``coefficient``: every product of the vocabulary up to
    second order that is not a family term, and hinges in alpha for ``C_L, C_D, C_m``."""
    base = set(_family_candidates(coefficient))
    out = [c for c in product_candidates(tuple(regressors), 2) if c not in base]
    if coefficient in ("C_L", "C_D", "C_m"):
        out += [Candidate(knot_rad=float(k)) for k in alpha_knots(regressors["alpha"])]
    return out


def _with_claimed_actuators(flight: Flight, airframe: Airframe, model: Model) -> Flight:
    """``flight`` with its commands passed through the actuator effects ``model`` claims (a
    lag, a delay, an effectiveness or an offset): the deflections the aircraft flew."""
    effects = [e for e in effects_of_params(model.theta[None], airframe, model.slot_map)
               if e.name in ACTUATOR_EFFECTS]
    if not effects:
        return flight
    a = flight.arrays
    delta = np.asarray(actuator_response(a.delta_cmd[:, None, :], effects, a.dt, float(a.time_s[0])),
                       float)[:, 0, :]
    return dataclasses.replace(flight, arrays=dataclasses.replace(a, delta_cmd=delta))


def _claimed_wind(model: Model) -> np.ndarray | None:
    w = model.theta[[param_index(c) for c in ("wind_n", "wind_e", "wind_d")]]
    return np.asarray(w, float) if np.any(w != 0.0) else None


@dataclass(frozen=True, slots=True)
class _Proposal:
    """What the equation error proposes for one coefficient: a term (or the table) with
    its value, the family change that comes with it, and its negligible gain."""

    coefficient: str
    term: ProductTerm | None
    table: AlphaTable | None
    family_change: dict
    negligible_gain: float
    f_statistic: float
    equation_error: dict


def _lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    return theta


def _proposals(result: StructureResult, y: np.ndarray, regs: dict) -> list[_Proposal]:
    """Each extra product term of ``result``, and its hinges together as one table: the value
    in the search's model, the change of the family's coefficients it brings (the model's
    family minus the family refitted without it) and the gain under which it is negligible."""
    if not result.extra:
        return []
    n = y.size
    coef = result.coefficient
    family = [t.candidate for t in result.family]
    extras = list(result.extra)
    hinge = [t for t in extras if t.candidate.knot_rad is not None]
    groups = [[t] for t in extras if t.candidate.knot_rad is None] + ([hinge] if hinge else [])
    fields = FAMILY_FIELDS[coef]
    full_family = np.array([t.value for t in result.family])
    sd = float(np.std(y)) or 1e-12
    summary = {"rms_before": result.rms_before, "rms_after": result.rms_after,
               "r2_before": result.r2_before, "r2_after": result.r2_after}
    alpha = regs["alpha"]
    out = []
    for group in groups:
        others = [t.candidate for t in extras if t not in group]
        X_without = np.column_stack([c.values(regs, n) for c in [*family, *others]])
        without = _lstsq(X_without, y)[: len(family)]
        change = {fields[c.regressors]: float(d) for c, d in zip(family, full_family - without, strict=True)
                  if c.regressors in fields and d != 0.0}
        contribution = sum(t.value * t.candidate.values(regs, n) for t in group)
        beyond = contribution - X_without @ _lstsq(X_without, contribution)
        rms = float(np.sqrt(np.mean(beyond**2))) or 1e-300
        if group is hinge:
            table = result.table((float(alpha.min()), float(alpha.max())))
            term, f_stat, ee = None, min(t.f_statistic for t in group), dict(summary)
        else:
            t = group[0]
            table = None
            term = ProductTerm(coef, t.candidate.regressors, t.value)
            f_stat = t.f_statistic
            ee = dict(summary, value=t.value, sigma=t.sigma, f=t.f_statistic)
        out.append(_Proposal(coef, term, table, change, NEGLIGIBLE_SHARE * sd / rms, f_stat, ee))
    return out


def _apply(airframe: Airframe, term: ProductTerm | None, table: AlphaTable | None,
           family_change: dict) -> Airframe:
    """``airframe`` with a term (or a table) added and its family coefficients changed."""
    aero = dataclasses.replace(airframe.aero, **{k: getattr(airframe.aero, k) + d
                                                 for k, d in family_change.items()})
    extra = airframe.extra_terms
    extra = ExtraTerms((*extra.terms, term), extra.tables) if term is not None \
        else ExtraTerms(extra.terms, (*extra.tables, table))
    return dataclasses.replace(airframe, aero=aero, extra_terms=extra)


def _at_gain(term: ProductTerm | None, table: AlphaTable | None, coefficient: str, gain: float):
    if term is not None:
        return dataclasses.replace(term, value=gain * float(term.value)), None
    return None, AlphaTable(coefficient, table.alpha_rad, gain * np.asarray(table.values))


def _scaled(airframe: Airframe, prop: _Proposal, gain: float) -> Airframe:
    """``airframe`` with ``prop`` at ``gain`` times its equation-error estimate."""
    term, table = _at_gain(prop.term, prop.table, prop.coefficient, gain)
    return _apply(airframe, term, table, {k: gain * d for k, d in prop.family_change.items()})


def _offsets_basis(windows: Windows, model: Model) -> tuple[np.ndarray, np.ndarray]:
    """The model's weighted residual ``(W, L)`` on the windows and an orthonormal basis of the
    sensor offsets' directions (their Jacobian at the model, fit.py's variable projection)."""
    theta = model.theta
    rows = [theta]
    for c in SENSOR_BIAS_COLUMNS:
        th = theta.copy()
        th[param_index(c)] += _NUISANCE_STEP
        rows.append(th)
    r = windows.residuals(np.array(rows), onset_slot=model.slot_map)
    r0 = r[0].reshape(r.shape[1], -1)
    Jn = np.stack([(r[1 + i].ravel() - r0.ravel()) / _NUISANCE_STEP for i in range(len(SENSOR_BIAS_COLUMNS))],
                  axis=1)
    return r0, np.linalg.qr(Jn)[0]


def _at_estimates(windows: Windows, model: Model, props: list[_Proposal]) -> np.ndarray | None:
    """``(C, W, n, m)`` the windows' residuals of the model with each of ``props`` at its
    equation-error estimate, one proposal per candidate row, flown as one batch (each term's
    value and each family change an array over the batch's aircraft, nonzero on its own row's
    windows); None when the batch would not be flown as one (identify.windows.BATCH_AIRCRAFT)."""
    C, W = len(props), windows.starts.size
    if C * W > BATCH_AIRCRAFT:
        return None
    airframe = windows.airframe
    terms, tables = list(airframe.extra_terms.terms), list(airframe.extra_terms.tables)
    family: dict[str, np.ndarray] = {}
    for c, prop in enumerate(props):
        on = np.repeat(np.arange(C) == c, W).astype(float)  # (C * W,), candidate-major
        if prop.term is not None:
            terms.append(dataclasses.replace(prop.term, value=on * float(prop.term.value)))
        else:
            tables.append(AlphaTable(prop.coefficient, prop.table.alpha_rad,
                                     on[:, None] * np.asarray(prop.table.values)[None, :]))
        for k, d in prop.family_change.items():
            family[k] = family.get(k, 0.0) + on * d
    aero = dataclasses.replace(airframe.aero, **{k: getattr(airframe.aero, k) + d for k, d in family.items()})
    batch = dataclasses.replace(windows, airframe=dataclasses.replace(
        airframe, aero=aero, extra_terms=ExtraTerms(tuple(terms), tuple(tables))))
    return batch.residuals(np.repeat(model.theta[None], C, axis=0), onset_slot=model.slot_map)


def _weigh(windows: Windows, model: Model, prop: _Proposal, level: float, basis=None, r_estimate=None
           ) -> tuple[TermClaim, Windows]:
    """Fit the proposal's gain on the windows (secant steps, the sensor offsets profiled out)
    and weigh it by the rule; the claim and the windows flown with it (``basis``: the
    model's :func:`_offsets_basis` on these windows, when already known; ``r_estimate``: the
    residual with the proposal at its estimate, when already flown)."""
    slots = model.slot_map
    theta = model.theta

    def resid(g: float) -> tuple[np.ndarray, Windows]:
        w = dataclasses.replace(windows, airframe=_scaled(windows.airframe, prop, g))
        return w.residuals(theta[None], onset_slot=slots)[0], w

    r0, Q = _offsets_basis(windows, model) if basis is None else basis

    def project(v):
        return v - Q @ (Q.T @ v)

    f0 = project(r0.ravel())
    cost_before = float(f0 @ f0)
    W = r0.shape[0]
    follows = follows_of(windows.flight, windows.starts)

    def verdict(g, f, J):
        ev = WindowEvidence(jac=J.reshape(W, -1, 1), resid=f.reshape(W, -1), delta=np.array([g]),
                            follows=follows, negligible=np.array([prop.negligible_gain]))
        return ev, wald(ev, level, name=f"{TEST_NAME}, model term", explains=float(f @ f) < cost_before)

    # The residual's slope in the gain from the equation-error estimate (g = 1), the best
    # gain on that line, and the rule's test there: a proposal the linearised test is far from
    # claiming is not flown again; one that it may claim is refined by secant steps on the
    # flown residuals and weighed at the best of them.
    w1 = dataclasses.replace(windows, airframe=_scaled(windows.airframe, prop, 1.0))
    r1 = w1.residuals(theta[None], onset_slot=slots)[0] if r_estimate is None else r_estimate
    f1 = project(r1.ravel())
    J = f1 - f0
    jj = float(J @ J)
    g = float(np.clip(-float(J @ f0) / jj, _GAIN_RANGE[0], _GAIN_RANGE[1])) if jj > 0.0 else 0.0
    ev, test = verdict(g, f0 + g * J, J)
    best = (1.0, float(f1 @ f1), f1, w1)
    if test.p_value < math.sqrt(level):
        g_prev, f_prev = 1.0, f1
        for _ in range(_ITERATIONS):
            rg, wg = resid(g)
            fg = project(rg.ravel())
            if float(fg @ fg) < best[1]:
                best = (g, float(fg @ fg), fg, wg)
            if abs(g - g_prev) < 1e-3:
                break
            J = (fg - f_prev) / (g - g_prev)
            jj = float(J @ J)
            if jj <= 0.0:
                break
            g_next = float(np.clip(g - float(J @ fg) / jj, *_GAIN_RANGE))
            if abs(g_next - g) < 0.01 * max(abs(g), 0.1):
                break
            g_prev, f_prev, g = g, fg, g_next
        g, _cost, fg, wg = best
        ev, test = verdict(g, fg, J)
        cost = _cost
    else:
        cost = float((f0 + g * J) @ (f0 + g * J))
        wg = best[3]
    sigma = float(np.sqrt(max(window_covariance(ev)[0, 0], 0.0)))
    # The claim carries the equation-error estimate (g = 1): the windows decide whether the
    # term is there, but their gain also takes up what the catalog's claims share with it (a
    # pitch damping error beside an alpha-dot or propwash term), while the force and moment
    # regression refits the family's own terms beside it.
    claim = TermClaim(prop.coefficient, prop.term, prop.table, dict(prop.family_change), g, sigma, test,
                      prop.equation_error, cost_before, cost)
    return claim, (w1 if test.rejects else windows)


def model_terms(windows: Windows, model: Model, rule: Rule, progress=None) -> Terms:
    """Search the recording for terms the model family leaves out, weigh each on the windows
    (module docstring); ``rule.level(False)`` is the search's share as one hypothesis."""
    say = progress or (lambda _text: None)
    flight, airframe = windows.flight, windows.airframe
    try:
        actuated = _with_claimed_actuators(flight, airframe, model)
        data = vocabulary_data(actuated, airframe, _claimed_wind(model))
    except (ValueError, np.linalg.LinAlgError) as exc:  # a segment too short to filter
        return Terms((), windows, 0, rule.level(False), {}, f"no reconstruction: {exc}")
    y_all, regs_all = data["targets"], data["regressors"]
    n = next(iter(y_all.values())).size
    if n < _MIN_SAMPLES:
        return Terms((), windows, 0, rule.level(False), {}, f"{n} reconstructed samples, too few to search")
    lengths = data["segments"]
    per_coef = {c: search_candidates(c, regs_all) for c in TERM_COEFFICIENTS}
    n_cand = sum(len(v) for v in per_coef.values())
    level = rule.level(False) / max(n_cand, 1)
    searches, proposals = {}, []
    for coef in TERM_COEFFICIENTS:
        y = y_all[coef]
        ok = np.isfinite(y) & np.all([np.isfinite(v) for v in regs_all.values()], axis=0)
        if np.count_nonzero(ok) < _MIN_SAMPLES:
            continue
        regs = {k: v[ok] for k, v in regs_all.items()}
        segs = lengths if ok.all() else None
        result = discover_structure(coef, y[ok], regs, candidates=per_coef[coef], segments=segs)
        searches[coef] = result
        proposals += _proposals(result, y[ok], regs)
    # A proposal the equation error itself finds negligible, or supports less than the level
    # asks, is not flown: leaving a test out only lowers the false-alarm probability.
    weighed, screened = [], []
    for prop in sorted(proposals, key=lambda p: -p.f_statistic):
        label = f"{prop.coefficient} {prop.term.label if prop.term is not None else 'table(alpha)'}"
        p_ee = float(stats.chi2.sf(prop.f_statistic, 1))
        if prop.negligible_gain >= 1.0:
            value = prop.equation_error.get("value")
            screened.append(f"{label}: negligible in the equation error"
                            + (f" ({value:+.3g})" if value is not None else ""))
        elif p_ee >= level:
            screened.append(f"{label}: equation-error F {prop.f_statistic:.1f} (p {p_ee:.2g}) above "
                            "the level")
        else:
            weighed.append(prop)
    claims = []
    weighed = weighed[:MAX_PROPOSALS]
    basis = _offsets_basis(windows, model) if weighed else None
    # every proposal at its estimate in one batch (the proposals are weighed one after the
    # other, each on top of those claimed: the batch holds until one is)
    at_estimates = _at_estimates(windows, model, weighed) if weighed else None
    for i, prop in enumerate(weighed):
        say(f"model term: {prop.coefficient} {prop.term.label if prop.term is not None else 'table(alpha)'}")
        r_est = None if at_estimates is None else at_estimates[i]
        claim, with_it = _weigh(windows, model, prop, level, basis, r_est)
        claims.append(claim)
        if claim.claimed:
            windows = with_it
            basis = _offsets_basis(windows, model)
            at_estimates = None
    return Terms(tuple(claims), windows, n_cand, level, searches, screened=tuple(screened),
                 proposals=tuple(weighed[:MAX_PROPOSALS]))


def with_proposals(airframe: Airframe, terms: Terms) -> Airframe:
    """``airframe`` with every proposal the stage weighed at its equation-error estimate (and
    the family changes that come with them): the airframe the catalog is searched again with
    once a term was claimed, so that no catalog effect stands in for a term."""
    for prop in terms.proposals:
        airframe = _scaled(airframe, prop, 1.0)
    return airframe


def reweigh(windows: Windows, model: Model, terms: Terms, progress=None) -> Terms:
    """Weigh each of ``terms``' proposals again on ``model`` (the catalog searched with every
    proposal in the airframe, :func:`with_proposals`): each against the airframe with all the
    others at their estimates, at the same level. The result's windows hold the claimed ones
    at their fitted gains."""
    say = progress or (lambda _text: None)
    props = terms.proposals
    claims = []
    for k, prop in enumerate(props):
        say(f"model term, with the catalog searched again: {prop.coefficient} "
            f"{prop.term.label if prop.term is not None else 'table(alpha)'}")
        base = windows.airframe
        for j, other in enumerate(props):
            if j != k:
                base = _scaled(base, other, 1.0)
        claim, _ = _weigh(dataclasses.replace(windows, airframe=base), model, prop, terms.level)
        claims.append(claim)
    airframe = windows.airframe
    for claim in claims:
        if claim.claimed:
            airframe = claim.applied(airframe)
    return dataclasses.replace(terms, claims=tuple(claims),
                               windows=dataclasses.replace(windows, airframe=airframe))


def airframe_document(diagnosis, recording_name: str) -> str:
    """The diagnosed airframe with the model terms claimed, as an airframe file (airframe.md):
    each term's header comment gives its value's uncertainty and the rule's p-value. The
    catalog's effects are findings about the flight, not the airframe, and are not written."""
    airframe = diagnosis.windows.airframe
    claimed = [f for f in diagnosis.document["findings"] if f["effect"] == "model_term" and f["significant"]]
    comments = {}
    n_terms = len(airframe.extra_terms.terms) - sum(1 for f in claimed if "value" in f["params"])
    n_tables = len(airframe.extra_terms.tables) - sum(1 for f in claimed if "values" in f["params"])
    for f in claimed:
        note = (f"model term found by diagnose in {recording_name} (p = {f['test']['p_value']:.2g}, "
                f"level {f['test']['level']:.2g})")
        if "value" in f["params"]:
            n_terms += 1
            sigma = f["uncertainty"].get("value")
            comments[f"aero.terms.{n_terms}"] = note + (f", +- {sigma:.3g}" if sigma is not None else "")
        else:
            n_tables += 1
            comments[f"aero.tables.{n_tables}"] = note
    for f in claimed:
        for field_name, change in f.get("family_change", {}).items():
            comments[f"aero.{field_name}"] = f"changed by {change:+.4g} with the {f['target']} model term"
    header = (f"{airframe.name}: written by companiond diagnose --write-airframe from {recording_name}.\n"
              f"{len(claimed)} model term(s) claimed at a false-alarm probability of "
              f"{diagnosis.document['decision_rule']['false_alarm_per_recording']:g} per recording.")
    return airframe_to_toml(airframe, comments, header)
