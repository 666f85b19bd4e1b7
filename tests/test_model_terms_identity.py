"""An airframe without extra terms flies exactly the model it flew before the terms existed.

The golden file ``tests/data/model_golden.npz`` holds the model core's outputs, written by
the model core as it was before the extra terms of contracts/dynamics.md were added (the
note ``tests/data/model_golden.md`` says how). This test recomputes every one of them: the
single-aircraft path bit for bit, numpy's batch path to round-off (numpy picks its
transcendental kernels by the CPU, so its last bits are the machine's): derivatives, forces
and moments on a set of states on both paths (single-aircraft ``math`` and numpy batch,
with and without wind, gusts, a thrust scale and per-aircraft coefficients), RK4 steps, an
integrated flight of 15 s of doublets, a trim and its Jacobians, and a plant flight with wind,
turbulence and an actuator lag.

Regenerate (only when the model itself is meant to change): ``python
tests/test_model_terms_identity.py --write``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from companiond.core.frames import quaternion_from_euler
from companiond.model.airframe import load_airframe
from companiond.model.dynamics import derivatives, forces_moments, rk4_step, simulate
from companiond.model.effects import Effect
from companiond.model.linear import jacobians
from companiond.model.trim import trim_turn, trim_wings_level

GOLDEN = Path(__file__).parent / "data" / "model_golden.npz"
AEROSONDE = load_airframe("aerosonde")
N_STATES = 48


def _states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(0.0, 100.0, (n, 3))
    x[:, 3] = rng.uniform(8.0, 35.0, n)
    x[:, 4:6] = rng.normal(0.0, 3.0, (n, 2))
    x[:, 6:10] = quaternion_from_euler(rng.uniform(-1.0, 1.0, n), rng.uniform(-0.6, 0.6, n),
                                       rng.uniform(-3.0, 3.0, n))
    x[:, 10:13] = rng.normal(0.0, 0.6, (n, 3))
    delta = np.column_stack([rng.uniform(-0.4, 0.4, (n, 3)), rng.uniform(0.0, 1.0, n)])
    return x, delta


def _per_aircraft(rng: np.random.Generator, n: int):
    af = AEROSONDE
    return dataclasses.replace(
        af,
        mass=dataclasses.replace(af.mass, mass=rng.uniform(9.0, 13.0, n)),
        aero=dataclasses.replace(af.aero, C_m_q=rng.uniform(-45.0, -30.0, n),
                                 C_L_alpha=rng.uniform(5.0, 6.0, n)),
        environment=dataclasses.replace(af.environment, rho=rng.uniform(1.0, 1.3, n)),
    )


def _doublets(steps: int) -> np.ndarray:
    """Elevator, aileron and rudder doublets about the 25 m/s trim, one after the other."""
    trim = trim_wings_level(AEROSONDE, 25.0)
    delta = np.tile(trim.delta, (steps, 1))
    t = 0.01 * np.arange(steps)
    for column, start in ((0, 1.0), (1, 5.0), (2, 9.0)):
        delta[(t >= start) & (t < start + 0.5), column] += 0.05
        delta[(t >= start + 0.5) & (t < start + 1.0), column] -= 0.05
    return delta


def golden_outputs() -> dict[str, np.ndarray]:
    """Every output the golden file pins, computed by the model core as it is now."""
    rng = np.random.default_rng(20260101)
    x, delta = _states(rng, N_STATES)
    wind = rng.normal(0.0, 4.0, (N_STATES, 3))
    gust = rng.normal(0.0, 1.0, (N_STATES, 3))
    thrust = rng.uniform(0.5, 1.5, N_STATES)
    per = _per_aircraft(rng, N_STATES)
    out: dict[str, np.ndarray] = {}
    out["batch_xdot"] = derivatives(x, delta, AEROSONDE)
    out["batch_xdot_wind"] = derivatives(x, delta, AEROSONDE, wind, gust, thrust)
    out["batch_xdot_steady_wind"] = derivatives(x, delta, AEROSONDE, wind[0], 0.0, 0.8)
    out["batch_xdot_per_aircraft"] = derivatives(x, delta, per, wind)
    f, m = forces_moments(x, delta, AEROSONDE, wind, gust, thrust)
    out["batch_force"], out["batch_moment"] = f, m
    out["batch_step"] = rk4_step(x, delta, 0.01, AEROSONDE, wind, gust, thrust)
    out["batch_step_per_aircraft"] = rk4_step(x, delta, 0.02, per, wind)
    single_xdot, single_xdot_wind, single_f, single_m, single_step = [], [], [], [], []
    for i in range(N_STATES):
        single_xdot.append(derivatives(x[i], delta[i], AEROSONDE))
        single_xdot_wind.append(derivatives(x[i], delta[i], AEROSONDE, wind[i], gust[i],
                                            float(thrust[i])))
        fi, mi = forces_moments(x[i], delta[i], AEROSONDE, wind[i], gust[i], float(thrust[i]))
        single_f.append(fi)
        single_m.append(mi)
        single_step.append(rk4_step(x[i], delta[i], 0.01, AEROSONDE, wind[i], gust[i],
                                    float(thrust[i])))
    out["single_xdot"] = np.array(single_xdot)
    out["single_xdot_wind"] = np.array(single_xdot_wind)
    out["single_force"], out["single_moment"] = np.array(single_f), np.array(single_m)
    out["single_step"] = np.array(single_step)

    trim = trim_wings_level(AEROSONDE, 25.0)
    controls = _doublets(1500)
    out["flight_single"] = simulate(trim.x13, controls, 0.01, AEROSONDE)[::10]
    x0 = np.tile(trim.x13, (4, 1))
    per4 = _per_aircraft(np.random.default_rng(7), 4)
    out["flight_batch"] = simulate(x0, np.repeat(controls[:, None, :], 4, axis=1), 0.01, per4,
                                   wind_ned=np.array([2.0, -1.0, 0.0]))[::10]
    out["trim_x13"], out["trim_delta"] = trim.x13, trim.delta
    turn = trim_turn(AEROSONDE, 22.0, 0.05, -150.0)
    out["turn_x13"], out["turn_delta"] = turn.x13, turn.delta
    A, B = jacobians(AEROSONDE, trim.x12, trim.delta)
    out["jacobian_A"], out["jacobian_B"] = A, B
    out["plant_flight"] = _plant_flight()
    return out


def _plant_flight() -> np.ndarray:
    """30 s of the sim bridge's plant with wind, turbulence and an elevator lag, doublets on
    top of the trim command: the truth state every 0.1 s."""
    from sim_bridge.plant import Plant, trim_straight_level

    effects = (Effect("wind", None, {"wn": 3.0, "we": -2.0, "wd": 0.0}),
               Effect("turbulence", None, {"sigma": 1.0}),
               Effect("actuator_lag", "elevator", {"tau_s": 0.05}))
    trim = trim_straight_level(AEROSONDE, 25.0, effects=effects)
    plant = Plant(AEROSONDE, trim.x13, effects, np.random.default_rng(11),
                  delta0_cmd=trim.delta_cmd)
    controls = _doublets(1500)
    rows = []
    for k in range(3000):
        cmd = trim.delta_cmd + (controls[k % 1500] - controls[0])
        plant.step(cmd)
        if k % 10 == 9:
            rows.append(plant.truth.x13.copy())
    return np.array(rows)


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def now() -> dict[str, np.ndarray]:
    return golden_outputs()


def test_golden_file_covers_every_output(golden, now):
    assert set(golden) == set(now)


#: outputs computed by Python's ``math`` on one aircraft (and the trims and Jacobians built on
#: them): the same bits on any x86-64 machine, so compared bit for bit
SCALAR_KEYS = ("single_xdot", "single_xdot_wind", "single_force", "single_moment", "single_step",
               "flight_single", "trim_x13", "trim_delta", "turn_x13", "turn_delta",
               "jacobian_A", "jacobian_B")
#: numpy's batch path: numpy chooses its sin, cos, exp and arctan2 kernels by the CPU's SIMD
#: extensions (AVX2 or AVX-512), and these differ in the last bits (measured: up to 40 ulp on
#: one evaluation; the file was written with AVX2 kernels, and on an AVX-512 machine
#: ``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL"`` gives its bits back exactly). The bound,
#: relative to each output's largest magnitude, is far below any change of the model (a
#: coefficient changed in its sixth digit moves the outputs by 2e-7)
BATCH_RELATIVE_BOUND = 1e-13
#: integrated flights carry those last bits through thousands of steps (and the plant's
#: turbulence filter through 3000): measured 1.4e-16 for the batch flight, 3.9e-12 for the plant
FLIGHT_RELATIVE_BOUND = 1e-9
FLIGHT_KEYS = ("flight_batch", "plant_flight")


def _differing(golden, now, keys, relative_bound):
    out = {}
    for k in keys:
        if golden[k].shape != now[k].shape:
            out[k] = "shape"
            continue
        scale = float(np.max(np.abs(golden[k])))
        error = float(np.max(np.abs(golden[k] - now[k])))
        if relative_bound == 0.0:
            if not np.array_equal(golden[k].view(np.uint64), now[k].view(np.uint64)):
                out[k] = error
        elif not error <= relative_bound * scale:
            out[k] = error / scale
    return out


def test_every_output_on_one_aircraft_is_bit_identical(golden, now):
    assert not _differing(golden, now, SCALAR_KEYS, 0.0)


def test_every_batch_output_is_the_same_model_to_round_off(golden, now):
    batch_keys = sorted(set(golden) - set(SCALAR_KEYS) - set(FLIGHT_KEYS))
    assert batch_keys and all(k.startswith("batch_") for k in batch_keys)
    assert not _differing(golden, now, batch_keys, BATCH_RELATIVE_BOUND)
    assert not _differing(golden, now, FLIGHT_KEYS, FLIGHT_RELATIVE_BOUND)


def test_the_bounds_see_a_change_of_the_model(golden):
    """A coefficient changed in its sixth digit is caught on the batch path and on the flights."""
    changed = dataclasses.replace(AEROSONDE, aero=dataclasses.replace(
        AEROSONDE.aero, C_m_alpha=AEROSONDE.aero.C_m_alpha * (1.0 + 1e-6)))
    rng = np.random.default_rng(20260101)
    x, delta = _states(rng, N_STATES)
    # the same inputs as the golden file's: the unchanged model is within the bound on them
    assert not _differing(golden, {"batch_xdot": derivatives(x, delta, AEROSONDE)},
                          ["batch_xdot"], BATCH_RELATIVE_BOUND)
    moved = {"batch_xdot": derivatives(x, delta, changed)}
    assert _differing(golden, moved, ["batch_xdot"], BATCH_RELATIVE_BOUND)
    trim = trim_wings_level(AEROSONDE, 25.0)
    x0 = np.tile(trim.x13, (4, 1))
    per4 = _per_aircraft(np.random.default_rng(7), 4)
    controls = np.repeat(_doublets(1500)[:, None, :], 4, axis=1)

    def flight(airframe):
        return simulate(x0, controls, 0.01, airframe, wind_ned=np.array([2.0, -1.0, 0.0]))[::10]

    assert not _differing(golden, {"flight_batch": flight(per4)}, ["flight_batch"],
                          FLIGHT_RELATIVE_BOUND)
    per4 = dataclasses.replace(per4, aero=dataclasses.replace(
        per4.aero, C_m_alpha=per4.aero.C_m_alpha * (1.0 + 1e-6)))
    moved["flight_batch"] = flight(per4)
    assert _differing(golden, moved, ["flight_batch"], FLIGHT_RELATIVE_BOUND)


def test_the_golden_flight_really_moves(golden):
    """The pinned flights are not trivial: the doublets move the aircraft off its trim."""
    flight = golden["flight_single"]
    assert np.ptp(flight[:, 11]) > 0.1 and np.ptp(flight[:, 10]) > 0.1
    assert np.ptp(golden["plant_flight"][:, 11]) > 0.1


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_model_terms_identity.py --write")
    np.savez_compressed(GOLDEN, **golden_outputs())
    print(f"wrote {GOLDEN}")
