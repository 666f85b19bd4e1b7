"""Real flights (../shared/data/real): no absurd finding.

ALFA (a Carbon-Z T-28 flown by ArduPlane, attitude at 2.6 Hz, faults injected at the
autopilot's outputs so that the logged servo commands already carry them) against the
built-in Aerosonde, another aircraft; UAV-ART's elevator and aileron doublets against the
UAV-ART's published mass, inertia and geometry with the Aerosonde's coefficients. Against
another aircraft's coefficients the model's structure is wrong, and that is what the
diagnosis must say: a structural mismatch, and no catalog effect standing in for it, no
claimed value on a plausibility bound, no wind a small UAV could not fly in, no failure
claimed part-way through a healthy flight. The tool never reads the folders' PROVENANCE
files (nor ALFA's DISABLE_* parameters): the test picks the flights.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companiond.diagnose import Settings, catalog_for, diagnose_recording
from companiond.diagnose.checks import AIRCRAFT_EFFECTS
from companiond.model.airframe import load_airframe

REAL = Path("/work/shared/data/real")
if not REAL.exists():
    REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
UAVART = REAL / "uavart-doublets" / "maneuvers"
UAVART_AIRFRAME = Path(__file__).resolve().parents[1] / "companiond/diagnose/airframes/uavart.toml"
pytestmark = pytest.mark.skipif(not REAL.exists(), reason="real recordings not present")
SETTINGS = Settings(max_windows=30)


def _absurd(doc: dict, airframe) -> list[str]:
    """Claims no physics allows: a value outside (or pinned on) its plausibility bound, a wind
    beyond 0.6 of the aircraft's ~20 m/s."""
    catalog = {e.key: e for e in catalog_for(airframe, 25.0)}
    bad = []
    for f in doc["findings"]:
        if not f["significant"] or f["effect"] in ("other", "turbulence"):
            continue
        key = f"{f['effect']}:{f['target']}" if f["target"] else f["effect"]
        if f["effect"] == "wind":  # ALFA and UAV-ART fly at 15-20 m/s
            if math.hypot(f["params"]["wn"], f["params"]["we"]) > 12.0:
                bad.append(f"wind {f['params']}")
            continue
        if any(c["check"] == "bound" and c["verdict"] == "refuse" for c in f.get("checks", [])):
            bad.append(f"{key} claimed although on its bound")
        for p in catalog[key].params if key in catalog else ():
            v = f["params"].get(p.json_name)
            if v is not None and not p.plausible_lo - 1e-9 <= v <= p.plausible_hi + 1e-9:
                bad.append(f"{key} {p.json_name}={v}")
    return bad


def _says_the_structure_is_weighed(doc: dict, enough_windows: bool = True) -> None:
    """Another aircraft's coefficients: the document weighs the structure alternative and
    says how far above the noise the residual is (claimed or not: on a short real flight
    the rule's window-robust test has few windows to go on, and a doublet of 5-11 s has
    two or three, too few to weigh eight increments at all)."""
    structure = [f for f in doc["findings"] if f["effect"] == "other" and f["target"] == "airframe"]
    assert structure, doc["findings"]
    if enough_windows:
        assert structure[0]["test"]["p_value"] < 0.05, structure[0]["test"]
    assert "noise level" in structure[0]["explanation"]


@pytest.mark.slow
@pytest.mark.parametrize("flight", ["alfa-no-failure", "alfa-engine-failure", "alfa-elevator-failure"])
def test_alfa_against_another_aircraft_is_structural_and_not_absurd(flight):
    af = load_airframe("aerosonde")
    doc = diagnose_recording(REAL / flight, af, "aerosonde", SETTINGS).document
    claims = [f for f in doc["findings"] if f["significant"]]
    _says_the_structure_is_weighed(doc)
    assert not _absurd(doc, af), _absurd(doc, af)
    if flight == "alfa-no-failure":  # a healthy flight: no failure of the aircraft part-way
        assert not [f for f in claims if f["effect"] in AIRCRAFT_EFFECTS and f["t_start_s"] is not None]


@pytest.mark.parametrize("manoeuvre", ["2022_05_07_11_13_57_el_3", "2022_05_07_11_13_57_ail_3"])
def test_uavart_doublets_are_not_absurd(manoeuvre):
    af = load_airframe(UAVART_AIRFRAME)
    doc = diagnose_recording(UAVART / f"{manoeuvre}.csv", af, "uavart", SETTINGS).document
    assert not _absurd(doc, af), _absurd(doc, af)
    # the Aerosonde's coefficients on the UAV-ART: the structure is what is wrong
    _says_the_structure_is_weighed(doc, enough_windows=False)
