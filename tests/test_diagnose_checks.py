"""The evidence checks of companiond/diagnose/checks.py, each tripped by a recording built for it.

Every recording is a sim-bridge tlog (sim_bridge/recordings.py: the bridge's plant with the
effect, its sensors, its ArduPlane emulation closing the attitude loops, a ground station
on a loopback socket flying GUIDED with test inputs), read back through hal like a user's
log. For each check the candidate the fit stage would hand it is fitted on the recording,
and the check must refuse it; beside it a recording (or value) it must let pass.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companiond.diagnose import CHECKS
from companiond.diagnose.catalog import VERTICAL_WIND, catalog_for
from companiond.diagnose.checks import (
    Context,
    Verdict,
    check_bound,
    check_one_value,
    check_reference,
    check_resolution,
    check_vertical_informative,
    check_wind_evidence,
    entry_of,
)
from companiond.diagnose.fit import fit_candidate, fit_nuisance, nominal_model
from companiond.diagnose.read import load_flight
from companiond.diagnose.rule import Rule
from companiond.identify.windows import cut_windows
from companiond.model.airframe import load_airframe
from hal.recording import load_signals
from sim_bridge.recordings import ConcealedEffect as E
from sim_bridge.recordings import fly, write_recording

AF = load_airframe("aerosonde")
RULE = Rule(0.01, from_start=33, with_onset=33 * 10)
DURATION_S = 40.0


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    """The recordings, flown once: name -> tlog."""
    tmp = tmp_path_factory.mktemp("checks")
    stiff = dataclasses.replace(AF, aero=dataclasses.replace(AF.aero, C_m_alpha=0.7 * AF.aero.C_m_alpha))
    plan = {
        "healthy": (AF, [], {}),
        "delay_4ms": (AF, [E("sensor_delay", None, {"delay_s": 0.004})], {}),
        "aileron_1.8": (AF, [E("control_effectiveness", "aileron", {"gain": 1.8})], {}),
        "wind": (AF, [E("wind", None, {"wn": 4.0, "we": -3.0, "wd": 0.8})], {}),
        # twice as long: airspeed halves far enough apart to tell an updraft from a lift error
        "wind_80s": (AF, [E("wind", None, {"wn": 4.0, "we": -3.0, "wd": 0.8})], {"duration_s": 80.0}),
        "pitch_bias_a": (AF, [E("moment_bias", "pitch", {"delta_C": 0.01})], {"seed": 1}),
        "pitch_bias_b": (AF, [E("moment_bias", "pitch", {"delta_C": 0.01})], {"seed": 2}),
        "pitch_stiffer": (stiff, [], {"duration_s": 120.0}),
        "updraft_open_loop": (AF, [E("wind", None, {"wn": 0.0, "we": 0.0, "wd": -1.0})],
                              {"open_loop": True, "open_loop_scale": 0.3}),
    }
    out = {}
    for name, (af, effects, kw) in plan.items():
        flight = fly(af, effects, duration_s=kw.pop("duration_s", DURATION_S), seed=kw.pop("seed", 3), **kw)
        assert not flight.crashed, name
        out[name] = write_recording(flight, tmp / f"{name}.tlog")
    return out


def _setup(path: Path):
    flight = load_flight(path, AF)
    windows = cut_windows(flight, AF)
    model = fit_nuisance(windows, nominal_model(AF))
    catalog = catalog_for(AF, float(np.nanmean(flight.speed[flight.airborne])))
    return windows, model, catalog


def _fit(path: Path, effect: str, target, x0, entry=None):
    windows, model, catalog = _setup(path)
    entry = entry or entry_of(catalog, effect, target)
    cand = fit_candidate(windows, model, (entry,), np.asarray(x0, float), None)
    return cand, Context(windows, model, RULE)


def test_the_table_says_what_each_check_tests_and_why():
    names = [c.name for c in CHECKS]
    assert names == ["gusts_in_the_air", "resolution", "bound", "wind_evidence", "reference", "one_value",
                     "vertical_informative"]
    for c in CHECKS:
        assert len(c.tests) > 30 and len(c.why) > 30 and callable(c.run)


def test_resolution_refuses_a_time_shorter_than_half_a_sample(recordings):
    cand, ctx = _fit(recordings["delay_4ms"], "sensor_delay", None, [0.01])
    assert 0.0 <= cand.values[0] < 0.01  # the log's 20 ms samples cannot resolve it
    out = check_resolution(cand, ctx)
    assert out.verdict is Verdict.REFUSE and "sample interval" in out.reason
    longer = dataclasses.replace(cand, values=np.array([0.04]))
    assert check_resolution(longer, ctx).verdict is Verdict.PASS


def test_bound_refuses_an_effect_the_data_push_past_physics(recordings):
    cand, ctx = _fit(recordings["aileron_1.8"], "control_effectiveness", "aileron", [1.3])
    assert cand.values[0] == pytest.approx(1.5, abs=0.05) and cand.beyond_bound
    assert check_bound(cand, ctx).verdict is Verdict.REFUSE
    inside, ctx_h = _fit(recordings["healthy"], "control_effectiveness", "aileron", [1.0])
    assert check_bound(inside, ctx_h).verdict is Verdict.PASS


def _with_autopilot_wind(tlog: Path, out: Path, wind_ne) -> Path:
    """The recording as contract CSV (recording.md), with an autopilot wind estimate column."""
    sig = load_signals(tlog)
    names = [n for n in ("phi", "theta", "psi", "p", "q", "r", "ax", "ay", "az", "lat", "lon", "alt",
                         "vn", "ve", "vd", "Va", "throttle") if n in sig.columns]
    names += [n for n in sig.columns if n.startswith("servo") and np.any(sig.columns[n] > 0)]
    keep = np.isfinite(sig.columns["phi"])
    with out.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *names, "wind_n", "wind_e"])
        for i in np.flatnonzero(keep):
            w.writerow([f"{sig.time_s[i]:.4f}", *(f"{sig.columns[n][i]:.8g}" for n in names),
                        f"{wind_ne[0]:.3f}", f"{wind_ne[1]:.3f}"])
    return out


def test_wind_evidence_refuses_a_wind_the_autopilot_contradicts(recordings, tmp_path):
    agree = _with_autopilot_wind(recordings["wind"], tmp_path / "agree.csv", (4.0, -3.0))
    contradict = _with_autopilot_wind(recordings["wind"], tmp_path / "contradict.csv", (-4.0, 3.0))
    cand, ctx = _fit(agree, "wind", None, [3.0, -2.0])
    assert np.hypot(cand.values[0] - 4.0, cand.values[1] + 3.0) < 0.5
    out = check_wind_evidence(cand, ctx)
    assert out.verdict is Verdict.PASS and "agrees with the autopilot's WIND estimate" in out.reason
    cand_c, ctx_c = _fit(contradict, "wind", None, [3.0, -2.0])
    out_c = check_wind_evidence(cand_c, ctx_c)
    assert out_c.verdict is Verdict.REFUSE and "disagrees" in out_c.reason


def test_reference_refuses_what_the_healthy_flight_needs_too(recordings):
    cand, ctx = _fit(recordings["pitch_bias_b"], "moment_bias", "pitch", [0.005])
    assert cand.values[0] == pytest.approx(0.01, abs=0.002)
    for ref_name, verdict in (("pitch_bias_a", Verdict.REFUSE), ("healthy", Verdict.PASS)):
        ref_windows, ref_model, _ = _setup(recordings[ref_name])
        with_ref = dataclasses.replace(ctx, reference=ref_windows, reference_model=ref_model)
        out = check_reference(cand, with_ref)
        assert out.verdict is verdict, (ref_name, out.reason)


def test_one_value_passes_one_physical_effect(recordings):
    real, ctx_r = _fit(recordings["pitch_bias_a"], "moment_bias", "pitch", [0.005])
    assert check_one_value(real, ctx_r).verdict is Verdict.PASS


def test_one_value_refuses_a_stand_in_for_a_model_error(recordings):
    """The plant's pitch stiffness is 0.7 of the airframe file's: a pitch moment bias fitted to
    it takes one value at low airspeed (high alpha) and another at high airspeed; a 120 s
    flight with speed steps has its airspeed halves far enough apart to show it."""
    cand, ctx = _fit(recordings["pitch_stiffer"], "moment_bias", "pitch", [0.0])
    assert not cand.beyond_bound
    out = check_one_value(cand, ctx)
    assert out.verdict is Verdict.REFUSE and "stands in for a model error" in out.reason


def test_vertical_informative_refuses_a_vertical_wind_the_flight_cannot_tell_apart(recordings):
    """Open loop at one throttle, small inputs, nearly one airspeed: an updraft and a lift error
    look alike. An 80 s closed-loop flight with speed steps tells them apart."""
    windows, model, catalog = _setup(recordings["updraft_open_loop"])
    wind = entry_of(catalog, "wind", None)
    full = dataclasses.replace(wind, params=(*wind.params, VERTICAL_WIND))
    cand = fit_candidate(windows, model, (full,), np.array([0.0, 0.0, -0.5]), None)
    out = check_vertical_informative(cand, Context(windows, model, RULE))
    assert out.verdict is Verdict.REFUSE and "lift or thrust" in out.reason
    w2, m2, _ = _setup(recordings["wind_80s"])
    cand2 = fit_candidate(w2, m2, (full,), np.array([3.0, -2.0, 0.5]), None)
    assert cand2.values[2] == pytest.approx(0.8, abs=0.2)
    assert check_vertical_informative(cand2, Context(w2, m2, RULE)).verdict is Verdict.PASS
