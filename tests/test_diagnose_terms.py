"""``diagnose``'s model terms: a term the airframe lacks, found through the whole diagnosis.

The recording is a sim-bridge doublet flight of an Aerosonde with one term the model family
lacks, propwash on the elevator (``C_m += -3 t_c delta_e``), diagnosed against the plain
Aerosonde. The diagnosis must claim that term, within 10 % of its value, and no other
model term; ``--write-airframe``'s file must load and fly. (The recordings whose physics is
inside the family, where no model term may be claimed, are the bench sample's:
benchmarks/bench_diagnose_sample.py.)
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companiond.diagnose.pipeline import diagnose_recording
from companiond.diagnose.terms import airframe_document, search_candidates
from companiond.model.airframe import ExtraTerms, ProductTerm, load_airframe

AEROSONDE = load_airframe("aerosonde")
TRUE_TERM = ProductTerm("C_m", {"t_c": 1, "delta_e": 1}, -3.0)


@pytest.fixture(scope="module")
def diagnosis(tmp_path_factory):
    from sim_bridge.doublets import fly_doublets
    from sim_bridge.plant import Plant, trim_straight_level

    path = tmp_path_factory.mktemp("terms") / "propwash.tlog"
    true = dataclasses.replace(AEROSONDE, name="aerosonde-propwash", extra_terms=ExtraTerms((TRUE_TERM,)))
    trim = trim_straight_level(true, 25.0, altitude_m=150.0)
    plant = Plant(true, trim.x13, (), None, delta0_cmd=trim.delta_cmd)
    params = {"SCHED_LOOP_RATE": 100, "AIRSPEED_CRUISE": 25.0, "AIRSPEED_MIN": 17, "AIRSPEED_MAX": 35,
              "TRIM_THROTTLE": round(100 * float(trim.delta_cmd[3]))}
    crashed = fly_doublets(path, plant, (-35.363261, 149.165230, 584.0), true, params, 120.0, seed=0)
    assert not crashed
    return diagnose_recording(path, AEROSONDE, "aerosonde")


def test_the_missing_term_is_claimed_within_ten_percent_and_no_other(diagnosis):
    doc = diagnosis.document
    terms = [f for f in doc["findings"] if f["effect"] == "model_term"]
    claimed = [f for f in terms if f["significant"]]
    assert [(f["target"], f["params"]["regressors"]) for f in claimed] == [("C_m", TRUE_TERM.powers)], terms
    value = claimed[0]["params"]["value"]
    assert abs(value - TRUE_TERM.value) < 0.1 * abs(TRUE_TERM.value), value
    assert claimed[0]["score_after"] > claimed[0]["score_before"]
    assert claimed[0]["test"]["p_value"] < claimed[0]["test"]["level"]
    # the search's multiplicity is in the level: the share of one hypothesis over every candidate
    m = doc["method"]["model_terms"]
    assert m["candidates"] > 300
    assert claimed[0]["test"]["level"] == pytest.approx(doc["decision_rule"]["level_from_start"]
                                                        / m["candidates"], rel=1e-3)


def test_the_written_airframe_loads_and_flies(diagnosis, tmp_path):
    from sim_bridge.plant import Plant, trim_straight_level

    out = tmp_path / "with-terms.toml"
    out.write_text(airframe_document(diagnosis, "propwash.tlog"))
    back = load_airframe(str(out))
    (term,) = back.extra_terms.terms
    assert term.coefficient == "C_m" and term.powers == TRUE_TERM.powers
    assert abs(float(term.value) - TRUE_TERM.value) < 0.1 * abs(TRUE_TERM.value)
    assert "model term found by diagnose" in out.read_text()
    trim = trim_straight_level(back, 25.0, altitude_m=150.0)
    plant = Plant(back, trim.x13, (), None, delta0_cmd=trim.delta_cmd)
    x0 = np.array(plant.truth.x13, float)
    for _ in range(round(10.0 / plant.dt)):  # 10 s at the trim
        plant.step(trim.delta_cmd)
    x = np.array(plant.truth.x13, float)
    assert np.all(np.isfinite(x))
    assert abs(x[2] - x0[2]) < 1.0  # trimmed with the term: straight and level over 10 s
    assert abs(x[0] - x0[0]) > 200.0  # and flying (25 m/s)


def test_the_candidates_are_the_vocabulary_products_and_hinges_the_family_lacks():
    rng = np.random.default_rng(0)
    regs = {name: rng.normal(0.0, 0.05, 400) for name in
            ("alpha", "beta", "p_hat", "q_hat", "r_hat", "alpha_dot_hat", "delta_a", "delta_e", "delta_r",
             "delta_t", "t_c")}
    c_m = [c.name for c in search_candidates("C_m", regs)]
    assert "alpha" not in c_m and "delta_e" not in c_m and "q_hat" not in c_m
    assert "alpha_dot_hat" in c_m and "delta_e*t_c" in c_m and "alpha^2" in c_m
    assert any(n.startswith("max(alpha") for n in c_m)
    c_n = [c.name for c in search_candidates("C_n", regs)]
    assert "beta" not in c_n and not any(n.startswith("max(alpha") for n in c_n)
