"""Stage 5, select: which fitted candidates the decision rule claims, one step at a time.

One step of the stepwise search (SIDPAC's): the screened catalog (screen.py) is fitted for
its best few entries and the one with the strongest statistic (fit.py), each from the start
and, where the screening saw a change point, from an onset; the onset is kept when the rule
supports it more (its p-value over the stricter onset level below the from-the-start one's
over its level). Of the candidates the rule claims, the one that explains the most (the
lowest windows' cost and accelerometer misfit together) is weighed first; the first that the
evidence checks pass (checks.py) enters the model. A claimed horizontal wind is then offered
its vertical part, tested by the same rule and checks. Every candidate looked at is a
:class:`Decision` with its test and its checks' outcomes.

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companiond.diagnose.catalog import VERTICAL_WIND, CatalogEntry
from companiond.diagnose.checks import Context, Outcome, Verdict, run_checks
from companiond.diagnose.fit import (
    Candidate,
    Model,
    fit_candidate,
    fit_many,
    lag_or_delay,
    refine_onset,
    specific_force_misfit,
)
from companiond.diagnose.rule import Rule, Test, wald
from companiond.diagnose.screen import Screened
from companiond.identify.windows import Windows

__all__ = ["Decision", "Step", "decide_step", "t_squared", "with_onset_if_it_pays"]

#: Screened candidates fitted per step (in the screening's order), and the one with the
#: strongest statistic when they do not hold it.
TOP_K = 3
#: A screened candidate whose p-value is this many times its level is not worth a fit.
_HOPELESS = 1e6


@dataclass(frozen=True, slots=True)
class Decision:
    """One candidate weighed: its test, its checks, whether it is claimed."""

    candidate: Candidate
    test: Test
    outcomes: tuple[Outcome, ...]

    @property
    def claimed(self) -> bool:
        return self.test.rejects and all(o.verdict is Verdict.PASS for o in self.outcomes)

    @property
    def reasons(self) -> list[str]:
        """Why it is not claimed (empty when it is)."""
        out = []
        if not self.test.rejects:
            out.append(f"the test does not reject \"no effect\" (p = {self.test.p_value:.2g}, level "
                       f"{self.test.level:.2g})")
        out += [o.reason for o in self.outcomes if o.verdict is Verdict.REFUSE]
        return out


@dataclass(frozen=True, slots=True)
class Step:
    """The outcome of one step: the decisions in the order weighed, and the one claimed."""

    decisions: tuple[Decision, ...]

    @property
    def claimed(self) -> Decision | None:
        return next((d for d in self.decisions if d.claimed), None)


def t_squared(test: Test) -> float:
    """Hotelling's T^2 of a test (its F statistic scaled back)."""
    p, dof2 = test.dof
    return test.statistic * p * (dof2 + p - 1) / max(dof2, 1.0)


def _test(cand: Candidate, rule: Rule) -> Test:
    return wald(cand.evidence, rule.level(cand.onset_s is not None), explains=cand.cost < cand.cost_before)


def with_onset_if_it_pays(start: Candidate, late: Candidate, rule: Rule) -> Candidate:
    """Of an effect fitted from the start and from an onset, the hypothesis the rule supports
    most: the smaller p-value over its level (the onset's level is the stricter one)."""
    if late.onset_s is None or late.evidence is None:
        return start
    t_start, t_late = _test(start, rule), _test(late, rule)
    return late if t_late.p_value / t_late.level < t_start.p_value / t_start.level else start


def decide_step(windows: Windows, catalog: tuple[CatalogEntry, ...], model: Model,
                screened: tuple[Screened, ...], rule: Rule, ctx: Context, progress=None) -> Step:
    """Fit the best screened candidates and weigh them (module docstring)."""
    todo = [s for s in screened[:TOP_K] if s.ratio(rule) < _HOPELESS]
    # and the strongest statistic, where the expected reductions rank it lower: both
    # linearised measures are approximate for large effects, and the fit decides
    strongest = min(screened, key=lambda s: s.ratio(rule), default=None)
    if strongest is not None and strongest.ratio(rule) < 1.0 and all(s is not strongest for s in todo):
        todo.append(strongest)
    if not todo:
        return Step(())
    if progress:
        progress("fitting " + ", ".join(s.entry.key for s in todo))
    jobs = []
    for s in todo:
        jobs.append(((s.entry,), s.x0_start, None))
    fitted = fit_many(windows, model, jobs)
    cands = []
    for s, start in zip(todo, fitted, strict=True):
        cand = start
        if s.onset_index is not None:
            seed = replace(start, values=s.x0, onset_s=float(windows.window_times[s.onset_index]),
                           slot=model.next_slot)
            late = refine_onset(windows, model, seed)
            cand = with_onset_if_it_pays(start, late, rule)
        cands.append(cand)
    # the candidates the rule claims first, the one that explains the most first among them
    # (SIDPAC's stepwise: the largest reduction enters); then the others
    tested = [(_test(c, rule), c) for c in cands]
    explained = _misfit(windows, model, [c for t, c in tested if t.rejects])
    weighed = sorted(tested, key=lambda tc: (not tc[0].rejects, explained[id(tc[1])] if tc[0].rejects
                                             else tc[0].p_value / tc[0].level))
    decisions = []
    for test, cand in weighed:
        if test.rejects:
            form = lag_or_delay(windows, model, cand, catalog)
            if form is not cand:
                cand, test = form, _test(form, rule)
        outcomes = run_checks(cand, ctx) if test.rejects else ()
        decision = Decision(cand, test, outcomes)
        if decision.claimed and cand.entries[0].effect == "wind":
            decision = _vertical_wind(windows, model, decision, rule, ctx)
        decisions.append(decision)
        if decision.claimed:
            break
    return Step(tuple(decisions))


def _misfit(windows: Windows, model: Model, cands: list[Candidate]) -> dict[int, float]:
    """How much of the recording each candidate leaves unexplained, lowest first explains the
    most: the log of the windows' cost plus the accelerometers' misfit at the recorded states
    (fit.specific_force_misfit), two measurements with the windows as replicates, each a
    Gaussian likelihood with its own unknown variance. The windows alone cannot tell a force
    from a moment whose integrated responses agree (a mass change part-way, taken up by the
    autopilot, against a pitch moment bias); the accelerometers see the force where it acts."""
    out = {id(c): math.log(max(c.cost, 1e-300)) for c in cands}
    if len(cands) > 1:
        forces = specific_force_misfit(windows, model, cands)
        if forces is not None:
            for c, f in zip(cands, forces, strict=True):
                out[id(c)] += float(f)
    return out


def _vertical_wind(windows: Windows, model: Model, horizontal: Decision, rule: Rule,
                   ctx: Context) -> Decision:
    """A claimed horizontal wind offered its vertical part: the three components fitted, the
    vertical one tested by the rule and weighed by the checks; otherwise it stays at 0 and the
    finding says why (``held``)."""
    h = horizontal.candidate
    entry = replace(h.entries[0], params=(*h.entries[0].params, VERTICAL_WIND))
    full = fit_candidate(windows, model, (entry,), np.append(h.values, 0.0), h.onset_s, slot=h.slot)
    test = wald(full.evidence, rule.level(False), index=2, explains=full.cost < h.cost)
    reason = ""
    if test.rejects:
        outcomes = run_checks(full, ctx)
        refused = [o.reason for o in outcomes if o.verdict is Verdict.REFUSE]
        if not refused:
            return Decision(full, _test(full, rule), outcomes)
        reason = refused[0]
    else:
        reason = (f"the rule does not claim it (p = {test.p_value:.2g}, level {test.level:.2g})")
    held = {"wd": {"fitted": round(float(full.values[2]), 4),
                   "sigma": round(float(full.sigma[2]), 4) if np.isfinite(full.sigma[2]) else None,
                   "reason": reason}}
    return replace(horizontal, candidate=replace(h, held=held))
