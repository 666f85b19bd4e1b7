"""A lag or a delay refitted in its other form (explain._lag_or_delay) keeps an onset
uncertainty, and the same one whichever form wins.

The lag/delay comparison refits the winning form at the onset already estimated. Before,
the onset uncertainty survived only when the *other* form won (it was copied over) and was
dropped (None) when the same form won its refit; now it is re-measured on the refitted
model's own onset profile in both cases, so the document always carries
``t_start_uncertainty_s`` beside an onset, and it is the uncertainty of the model reported.
"""

from __future__ import annotations

import numpy as np
import pytest

from companiond.diagnose import ConcealedEffect as E
from companiond.diagnose import fly, load_flight, write_recording
from companiond.diagnose.explain import (
    _fit_candidate,
    _lag_or_delay,
    _onset_estimate,
    build_problem,
)
from companiond.diagnose.model import nominal_params
from companiond.model.airframe import load_airframe

AF = load_airframe("aerosonde")
ONSET_S = 12.0


@pytest.fixture(scope="module", params=["actuator_lag", "actuator_delay"])
def case(request, tmp_path_factory):
    """An elevator lag (or delay) of 0.1 s from 12 s on, and a problem over 30 s of it."""
    effect = request.param
    params = {"tau_s": 0.1} if effect == "actuator_lag" else {"delay_s": 0.1}
    path = write_recording(fly("aerosonde", [E(effect, "elevator", params, onset_s=ONSET_S)],
                               duration_s=30.0, seed=11),
                           tmp_path_factory.mktemp("ld") / f"{effect}.tlog")
    problem = build_problem(load_flight(path, AF), AF)
    entry = {e.key: e for e in problem.catalog}[f"{effect}:elevator"]
    sibling = {e.key: e for e in problem.catalog}[
        ("actuator_delay" if effect == "actuator_lag" else "actuator_lag") + ":elevator"]
    return problem, entry, sibling


def _check(problem, start_entry, start_value, winner_effect):
    base = nominal_params(AF)
    # a poor starting value (far from the truth) so that the comparison's refit improves on it
    cand = _fit_candidate(problem, base, (start_entry,), np.array([start_value]), ONSET_S, max_nfev=1)
    cand.onset_sigma_s = 0.123  # the estimate made for the starting model
    out = _lag_or_delay(problem, base, cand)
    assert out is not cand, "the comparison should have refitted"
    assert out.entries[0].effect == winner_effect
    assert out.onset_s == pytest.approx(ONSET_S)
    assert out.values[0] == pytest.approx(0.1, rel=0.1)  # the concealed 0.1 s
    assert out.onset_sigma_s is not None
    # the uncertainty is the refitted model's own, not the starting model's
    assert out.onset_sigma_s == pytest.approx(_onset_estimate(problem, base, out)[1])
    assert 0.0 < out.onset_sigma_s < 3.0


def test_same_form_wins_keeps_an_onset_uncertainty(case):
    problem, entry, _sibling = case
    _check(problem, entry, 0.03, entry.effect)


def test_other_form_wins_gets_its_own_onset_uncertainty(case):
    problem, entry, sibling = case
    _check(problem, sibling, 0.03, entry.effect)
