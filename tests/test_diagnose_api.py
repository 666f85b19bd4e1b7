"""The public surface of companiond.diagnose (STYLE.md rule 4) and its pure pieces."""

from __future__ import annotations

import math

import numpy as np

import companiond.diagnose as d
from companiond.diagnose.flight import noise_floor
from companiond.diagnose.flight_modes import fit_second_order, log_decrement


def test_public_surface_is_pinned():
    assert d.__all__ == [
        "SCHEMA", "CatalogEntry", "ConcealedEffect", "Diagnosis", "Flight", "Identified",
        "RecordingUnusable", "catalog_for", "diagnose_flight", "diagnose_recording", "fly",
        "identify_airframe", "identify_modes_from_recording", "load_flight", "write_recording",
    ]


def test_noise_floor_recovers_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(1)
    t = np.arange(0, 60, 0.02)
    y = np.sin(0.5 * t) + rng.normal(0, 0.01, t.size)
    np.testing.assert_allclose(noise_floor(y, 0.02), 0.01, rtol=0.1)


def test_second_order_fit_and_log_decrement_recover_a_known_mode():
    # a textbook damped oscillation: omega_n = 4 rad/s, zeta = 0.2
    t = np.arange(0, 4, 0.02)
    wn, z = 4.0, 0.2
    wd = wn * math.sqrt(1 - z**2)
    y = 0.1 * np.exp(-z * wn * t) * np.sin(wd * t)
    fit = fit_second_order(t, y, omega_guess=3.0)
    assert abs(fit["omega_n_rad_s"] - wn) < 0.05 and abs(fit["zeta"] - z) < 0.01 and fit["r2"] > 0.999
    ld = log_decrement(t, y)
    assert abs(ld["zeta"] - z) < 0.03  # sampled peaks: 10 % on 10 samples per period


def _candidate(effect: str, target: str | None, values, onset_s):
    from companiond.diagnose.catalog import catalog_for
    from companiond.diagnose.explain import Candidate
    from companiond.model.airframe import load_airframe

    entry = next(e for e in catalog_for(load_airframe("aerosonde"), 25.0)
                 if (e.effect, e.target) == (effect, target))
    values = np.asarray(values, float)
    return Candidate((entry,), values, onset_s, 0.0, sigma=np.full(values.size, 0.01))


def test_explanation_claims_damage_only_for_a_change_during_the_flight():
    from companiond.diagnose.pipeline import _sentence

    from_start = _sentence(_candidate("control_effectiveness", "aileron", [0.5], None), None)
    midflight = _sentence(_candidate("control_effectiveness", "aileron", [0.5], 18.0), None)
    assert "50 %" in from_start and "start of the recording" in from_start
    assert "damaged" not in from_start
    assert "damaged" in midflight and "from t = 18.0 s" in midflight
    pitot_start = _sentence(_candidate("airspeed_sensor_scale", None, [0.9], None), None)
    pitot_later = _sentence(_candidate("airspeed_sensor_scale", None, [0.9], 18.0), None)
    assert "ARSPD_RATIO" in pitot_start and "ARSPD_RATIO" not in pitot_later


def test_summary_gives_the_residual_in_physical_units_beside_its_noise():
    """A nearly noise-free recording makes "x noise" huge for small errors: the summary says
    how large the residual is in the channel's unit and which noise level it was weighed by."""
    from companiond.diagnose.pipeline import summary_text

    fit = {"p": {"r2": 0.9, "nrmse": 0.3, "theil": 0.1}, "Va": {"r2": 0.8, "nrmse": 0.4, "theil": 0.1}}
    doc = {"recording": "x.tlog", "airframe": "a", "duration_s": 60.0, "baseline": {"fit": fit, "score": 0.5},
           "final": {"fit": fit, "score": 0.85}, "mismatch": [], "findings": [], "notes": [],
           "method": {"residual_rms_after": {"p": 0.04, "Va": 0.69}, "noise_used": {"p": 0.003, "Va": 0.1},
                      "units": {"p": "rad/s", "Va": "m/s"}}}
    text = summary_text(doc)
    assert "rms 0.04 rad/s (noise 0.003)" in text and "rms 0.69 m/s (noise 0.1)" in text
