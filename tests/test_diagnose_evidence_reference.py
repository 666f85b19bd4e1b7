"""A claim against a healthy reference flight (pipeline._reference_check, issue 10).

On ALFA, diagnosing every flight against the airframe identified from the July healthy
flight claimed a low control effectiveness from the first sample on every flight, healthy
ones included: the identification does not transfer across days (servo throw or set-up),
and the claim read as damage. The rule, for any aircraft: with a healthy reference flight
of the same aircraft (``--identify-from``'s), every claimed aircraft effect is refitted on
the reference;

- if the reference needs it too, it describes the airframe model, not this flight;
- if the reference does not and it is there from this flight's first sample, the two
  recordings differ from take-off on (a set-up change explains it as well as damage): a
  note that the identification does not transfer, not a claim;
- with an onset inside the flight it stays a claim (the aircraft changed in flight).

Sim-bridge flights of the Aerosonde, diagnosed against the Aerosonde: a halved aileron
from the first sample plays the other day's set-up.
"""

from __future__ import annotations

import copy

import pytest

from companiond.diagnose import ConcealedEffect as E
from companiond.diagnose import diagnose_recording, fly, write_recording
from companiond.diagnose.pipeline import _reference_check
from companiond.model.airframe import load_airframe

AF = load_airframe("aerosonde")
HALF_AILERON = E("control_effectiveness", "aileron", {"gain": 0.5})
KEY = ("control_effectiveness", "aileron")


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    return {
        "reference": write_recording(fly("aerosonde", (), duration_s=30.0, seed=31), d / "healthy.tlog"),
        "setup": write_recording(fly("aerosonde", [HALF_AILERON], duration_s=30.0, seed=32),
                                 d / "setup.tlog"),
        "reference_too": write_recording(fly("aerosonde", [HALF_AILERON], duration_s=30.0, seed=34),
                                         d / "healthy_too.tlog"),
    }


def _aileron(doc):
    return [f for f in doc["findings"] if (f["effect"], f["target"]) == KEY]


@pytest.fixture(scope="module")
def setup_diagnosis(flights):
    return diagnose_recording(flights["setup"], AF, "aerosonde")


def test_without_a_reference_the_difference_is_claimed(setup_diagnosis):
    found = _aileron(setup_diagnosis.document)
    assert found and found[0]["significant"], setup_diagnosis.summary()
    assert found[0]["t_start_s"] is None


def test_from_the_first_sample_and_not_on_the_reference_is_a_note(flights, setup_diagnosis):
    decisions = copy.deepcopy([d for d in setup_diagnosis.explanation.decisions if d.significant])
    notes = _reference_check(decisions, flights["reference"], AF)
    dec = next(d for d in decisions if (d.candidate.entries[0].effect, d.candidate.entries[0].target) == KEY)
    assert not dec.significant
    assert any("does not transfer" in r for r in dec.reasons), dec.reasons
    assert any("does not transfer" in n for n in notes), notes


def test_also_on_the_reference_is_the_model_not_this_flight(flights, setup_diagnosis):
    decisions = copy.deepcopy([d for d in setup_diagnosis.explanation.decisions if d.significant])
    _reference_check(decisions, flights["reference_too"], AF)
    dec = next(d for d in decisions if (d.candidate.entries[0].effect, d.candidate.entries[0].target) == KEY)
    assert not dec.significant
    assert any("needs it too" in r for r in dec.reasons), dec.reasons


def test_the_document_says_so(flights):
    doc = diagnose_recording(flights["setup"], AF, "aerosonde", reference=flights["reference"]).document
    found = _aileron(doc)
    assert found and not found[0]["significant"]
    assert "does not transfer" in found[0]["explanation"]
    assert "damaged, stuck or disconnected" not in found[0]["explanation"]
    assert any("does not transfer" in n for n in doc["notes"])


def test_an_in_flight_change_stays_a_claim(flights, tmp_path):
    path = write_recording(fly("aerosonde", [E("control_effectiveness", "aileron", {"gain": 0.3},
                                                onset_s=14.0)], duration_s=30.0, seed=33),
                           tmp_path / "inflight.tlog")
    doc = diagnose_recording(path, AF, "aerosonde", reference=flights["reference"]).document
    found = [f for f in _aileron(doc) if f["significant"]]
    assert found, [f["explanation"] for f in doc["findings"]]
    assert found[0]["t_start_s"] == pytest.approx(14.0, abs=2.0)
