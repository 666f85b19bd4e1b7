"""Plausibility bounds (issue 10): an estimate outside its bounds is never significant.

Two kinds of test: for every catalog parameter, a candidate that explains the mismatch
but sits past its bound is refused by the decision rule; and whole recordings built to tempt
the estimator past a bound (a pitot reading 0.35 x the airspeed, a different aircraft),
flown by the sim bridge (companiond.diagnose.generate) and read as its tlog or as the same
log exported to contract CSV.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companiond.diagnose import ConcealedEffect as E
from companiond.diagnose import diagnose_recording, fly, load_flight, write_recording
from companiond.diagnose.catalog import catalog_for
from companiond.diagnose.explain import Candidate, _decide, build_problem
from companiond.model.airframe import load_airframe

TRAINER = Path(__file__).resolve().parents[1] / "companiond" / "diagnose" / "airframes" / "trainer.toml"
AF = load_airframe("aerosonde")
ENTRIES = catalog_for(AF, 25.0)


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    path = write_recording(fly("aerosonde", (), duration_s=20.0, seed=5),
                           tmp_path_factory.mktemp("b") / "short.csv")
    return build_problem(load_flight(path, AF), AF)


@pytest.mark.parametrize("entry", ENTRIES, ids=[e.key for e in ENTRIES])
def test_every_bound_refuses_an_estimate_beyond_it(entry, problem):
    # beyond the upper bound (or below the lower bound where the upper is the nominal)
    values = []
    for p in entry.params:
        beyond = p.plausible_hi + 0.5 * (p.plausible_hi - p.plausible_lo) + 1e-3
        values.append(min(beyond, p.fit_hi))
    cand = Candidate((entry,), np.array(values), None, cost=1000.0, sigma=np.full(len(values), 1e-3))
    decision = _decide(problem, cand, cost_before=1e6, noise_cost=1000.0, n_eff=1e5)
    assert not decision.significant
    assert any("implausible" in r for r in decision.reasons)
    # and the same candidate within bounds would have been claimed
    inside = np.array([p.nominal + 2 * p.floor if p.plausible_lo <= p.nominal + 2 * p.floor <= p.plausible_hi
                       else 0.5 * (p.plausible_lo + p.plausible_hi) for p in entry.params])
    ok = _decide(problem, Candidate((entry,), inside, None, 1000.0, np.full(inside.size, 1e-3)),
                 1e6, 1000.0, 1e5)
    assert ok.significant, ok.reasons


def _no_implausible_claim(doc):
    entries = {e.key: e for e in catalog_for(AF, 25.0)}
    for f in doc["findings"]:
        if not f["significant"] or f["effect"] == "other":
            continue
        key = f"{f['effect']}:{f['target']}" if f["target"] else f["effect"]
        for p in entries[key].params:
            v = f["params"][p.json_name]
            assert p.plausible_lo - 1e-9 <= v <= p.plausible_hi + 1e-9 or key == "wind", (key, v)


def test_a_broken_pitot_is_not_reported_as_a_scale(tmp_path):
    # a pitot at 0.35 x the airspeed tempts airspeed_sensor_scale below its 0.5 bound
    path = write_recording(fly("aerosonde", [E("airspeed_sensor_scale", None, {"gain": 0.35})],
                               duration_s=30.0, seed=6), tmp_path / "pitot035.tlog")
    doc = diagnose_recording(path, AF, "aerosonde").document
    _no_implausible_claim(doc)
    assert not [f for f in doc["findings"] if f["significant"] and f["effect"] == "airspeed_sensor_scale"]


def test_a_different_aircraft_is_structural_mismatch(tmp_path):
    trainer = load_airframe(TRAINER)
    path = write_recording(fly(trainer, (), duration_s=30.0, seed=7), tmp_path / "trainer.tlog")
    doc = diagnose_recording(path, AF, "aerosonde").document
    _no_implausible_claim(doc)
    structural = [f for f in doc["findings"] if f["effect"] == "other" and f["target"] == "airframe"]
    assert structural and structural[0]["significant"]
    assert "identif" in structural[0]["explanation"]
