"""The diagnosis's batching shortcuts change its speed, never its numbers (issue 8, performance).

Candidate models are flown many to a batch, in chunks, with their actuator chains shared,
several least-squares fits in lockstep, and an onset's cost from the few windows it
changes. Each shortcut is checked here against the plain computation on a small synthetic
flight (a held attitude with elevator and aileron square waves: the numbers need not be
physical, only the same).
"""

from __future__ import annotations

import numpy as np
import pytest

from companiond.diagnose import explain as ex
from companiond.diagnose.catalog import catalog_for
from companiond.diagnose.flight import Flight
from companiond.diagnose.model import FlightArrays, nominal_params, param_index, simulate_windows
from companiond.model.airframe import load_airframe

DT = 0.02


@pytest.fixture(scope="module")
def problem():
    af = load_airframe("aerosonde")
    K = 1500  # 30 s
    t = DT * np.arange(K)
    rng = np.random.default_rng(3)
    d_e = -0.05 + 0.03 * np.sign(np.sin(2.1 * t + 0.3))
    d_a = 0.02 * np.sign(np.sin(1.3 * t))
    cmd = np.column_stack([d_e, d_a, np.zeros(K), np.full(K, 0.5)])
    euler = np.column_stack([0.05 * np.sin(0.4 * t), 0.04 + 0.01 * np.sin(0.7 * t), 0.3 + 0.01 * t])
    omega = np.column_stack([0.02 * np.cos(0.4 * t), 0.007 * np.cos(0.7 * t), np.full(K, 0.01)])
    v_ned = np.column_stack([np.full(K, 24.0), np.full(K, 3.0), 0.2 * np.sin(0.5 * t)])
    arrays = FlightArrays(time_s=t, delta_cmd=cmd, euler=euler + rng.normal(0, 1e-3, (K, 3)),
                          omega_b=omega, v_ned=v_ned, Va=np.full(K, 24.2),
                          accel_b=np.full((K, 3), np.nan))
    channels = ("p", "q", "r", "phi", "theta", "Va", "vn", "ve", "vd")
    flight = Flight(path="synthetic", arrays=arrays, airborne=np.ones(K, bool), noise={},
                    channels=channels, wind_autopilot=None, native_rate_hz=50.0)
    n = 50  # 1 s windows: 29 of them
    starts = np.arange(0, K - n - 1, n)
    scale = np.array([0.01, 0.01, 0.01, 0.005, 0.005, 0.3, 0.1, 0.1, 0.1])
    return ex.Problem(flight, af, starts, n, 1, channels, scale, catalog_for(af, 24.0))


def _rows(problem):
    nom = nominal_params(problem.airframe)
    changes = [{}, {"tau_e": 0.06}, {"delay_a": 0.05}, {"tau_e": 0.06, "onset": 11.3},
               {"sensor_delay": 0.03}, {"gain_e": 0.7, "offset_a": 0.01}, {"dC_m_q": -2.0},
               {"tau_e": 0.3, "delay_e": 0.02}, {"wind_n": 2.0, "onset": 7.0}]
    rows = []
    for ch in changes:
        th = nom.copy()
        for k, v in ch.items():
            th[param_index(k)] = v
        rows.append(th)
    return np.array(rows)


def test_a_candidate_flies_the_same_alone_or_in_a_batch(problem):
    """Shared actuator chains with their own warm-ups: nothing depends on the batch."""
    P = _rows(problem)
    a = problem.flight.arrays
    together, meas = simulate_windows(a, problem.starts, problem.n_steps, problem.airframe, P)
    for i in range(P.shape[0]):
        alone, meas_i = simulate_windows(a, problem.starts, problem.n_steps, problem.airframe, P[i : i + 1])
        np.testing.assert_allclose(together[i], alone[0], rtol=0, atol=1e-12, equal_nan=True)
        np.testing.assert_array_equal(meas[i], meas_i[0])
    # the lag is flown (it changes the pitch rate), and a delay too
    assert np.nanmax(np.abs(together[1, ..., 4] - together[0, ..., 4])) > 1e-3
    assert np.nanmax(np.abs(together[2, ..., 3] - together[0, ..., 3])) > 1e-4


def test_residuals_in_small_batches_equal_one_batch(problem, monkeypatch):
    P = _rows(problem)
    whole = problem.residuals(P)
    monkeypatch.setattr(ex, "BATCH_AIRCRAFT", 2 * problem.starts.size)  # two candidates a batch
    np.testing.assert_allclose(problem.residuals(P), whole, rtol=0, atol=1e-10)


def test_onset_cost_from_the_windows_it_changes_equals_flying_all(problem):
    P = _rows(problem)
    for th in (P[1], P[2], P[4], P[7]):
        onsets = np.arange(9.0, 14.0, 0.1)
        fast, _ = ex._onset_costs(problem, th, onsets)
        rows = np.repeat(th[None], onsets.size, axis=0)
        rows[:, param_index("onset")] = onsets
        full = ex._cost(problem.residuals(rows))
        np.testing.assert_allclose(fast, full, rtol=1e-10)
        assert np.ptp(full) > 0  # the onset matters


def test_fits_in_lockstep_equal_fits_one_by_one(problem):
    base = nominal_params(problem.airframe)
    by_key = {e.key: e for e in problem.catalog}
    jobs = [(base, (by_key["actuator_lag:elevator"],), np.array([0.03]), None),
            (base, (by_key["damping_error:pitch"],), np.array([0.5]), 10.0),
            (base, (by_key["wind"],), np.array([1.0, 0.0, 0.0]), None)]
    together = ex._fit_many(problem, jobs)
    for job, got in zip(jobs, together, strict=True):
        alone = ex._fit_candidate(problem, *job)
        np.testing.assert_allclose(got.values, alone.values, rtol=1e-12, atol=1e-15)
        assert got.cost == pytest.approx(alone.cost, rel=1e-12)


def test_a_failing_fit_in_lockstep_raises_instead_of_hanging(problem, monkeypatch):
    base = nominal_params(problem.airframe)
    entry = next(e for e in problem.catalog if e.key == "actuator_lag:elevator")
    calls = {"n": 0}
    real = problem.residuals

    def flaky(rows, starts=None):
        calls["n"] += 1
        if calls["n"] == 2:
            raise FloatingPointError("boom")
        return real(rows, starts)

    monkeypatch.setattr(problem, "residuals", flaky)
    with pytest.raises(FloatingPointError, match="boom"):
        ex._fit_many(problem, [(base, (entry,), np.array([0.03]), None)] * 2)
