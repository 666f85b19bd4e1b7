"""The guidance proof, end to end: the daemon flies the default mission (six
waypoints, Dubins transitions, a final 150 m orbit) against the sim bridge over real UDP
and a real zenoh session, in calm air, in an 8 m/s steady wind and in that wind with
light Dryden turbulence. Scored against the simulator's ground truth, never the EKF.

Targets (Nelson et al. 2007, "Vector field path following for miniature air vehicles",
IEEE T-RO 23(3); rosplane's flight results): mean cross-track under one Aerosonde
wingspan (2.9 m) on lines and on orbits, maximum under three (8.7 m), altitude RMS under
2 m and airspeed RMS under 1 m/s, on every leg, in calm air and in steady wind. In
turbulence the cross-track targets hold as they are; the altitude and airspeed errors
are measured against the true (gusty) air data, whose gusts no outer loop follows (light
MIL-F-8785C turbulence at 100 m: sigma_u ~ 1.1 m/s, sigma_w ~ 0.8 m/s), so they are
bounded at 3 m and 2.5 m/s over the flight and reported per leg.

The plots of planned against flown paths go to ``$COMPANIOND_PROOF_DIR`` (default: a
pytest temporary folder, printed) as ``<scenario>/demo-path.png``: looked at, not
asserted on. ``python benchmarks/bench_daemon.py --proof`` flies the same three longer. The steady-wind
case is ``companiond demo``'s own flight (the default scenario); beside the guidance targets
each case checks the daemon's side: cycle latency, the mode events, lockstep held, and a
tlog pymavlink reads back with the 25 Hz setpoints.
"""

from __future__ import annotations

import asyncio
import math
import os
import tomllib
from pathlib import Path

import pytest
from pymavlink import mavutil

import sim_bridge.scenario
from companiond.demo import run_demo
from sim_bridge.scenario import parse_scenario

DEFAULT_SCENARIO = Path(sim_bridge.scenario.__file__).parent / "scenarios" / "default.toml"

#: Vehicle seconds flown after engaging: the whole pattern and half the final orbit.
DURATION_S = 175.0


def scenario_variant(name: str, wind_m_s: float, turbulence: str | None):
    """The default scenario with another wind (from the west) and turbulence setting."""
    data = tomllib.loads(DEFAULT_SCENARIO.read_text())
    data["name"] = name
    data["wind"] = {"speed_m_s": wind_m_s, "from_deg": 270.0}
    data["turbulence"] = {"enabled": turbulence is not None,
                          "intensity": turbulence or "moderate"}
    return parse_scenario(data, f"<{name}>")


CASES = {
    "calm": (0.0, None),
    "wind8": (8.0, None),
    "wind8-turbulence": (8.0, "light"),
}


@pytest.fixture  # per test: the three flights may fly on different workers
def proof_dir(tmp_path_factory) -> Path:
    folder = os.environ.get("COMPANIOND_PROOF_DIR")
    path = Path(folder) if folder else tmp_path_factory.mktemp("guidance-proof")
    path.mkdir(parents=True, exist_ok=True)
    print(f"\nguidance proof plots: {path}")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_mission_flown_within_the_vector_field_targets(case, proof_dir):
    wind, turbulence = CASES[case]
    scenario = scenario_variant(case, wind, turbulence)
    result = asyncio.run(run_demo(proof_dir / case, duration_s=DURATION_S, speedup=math.inf,
                                  scenario=scenario, progress=lambda _: None,
                                  title=f"guidance proof: {case}"))
    print(f"\n[{case}]\n{result.summary()}")
    assert not result.crashed
    assert Path(result.plot).stat().st_size > 10_000
    stand_downs = [e for e in result.events if e["from"] == "engaged"]
    assert len(stand_downs) == 1 and "shutting down" in stand_downs[0]["reason"], result.events
    # the final orbit was reached and flown (the leg to the last waypoint, then the loiter)
    assert max(result.per_leg) == 5 and result.per_leg[5]["duration_s"] > 30.0
    for kind in ("line", "orbit"):
        assert result.extra[f"{kind}_cross_track_mean_m"] < 2.9, (kind, result.extra)
    assert result.cross_track_max_m < 8.7
    for wp, leg in result.per_leg.items():
        assert leg["cross_track_mean_m"] < 2.9, (wp, leg)
        assert leg["cross_track_max_m"] < 8.7, (wp, leg)
        if turbulence is None:
            assert leg["altitude_rms_m"] < 2.0, (wp, leg)
            assert leg["airspeed_rms_m_s"] < 1.0, (wp, leg)
    if turbulence is None:
        assert result.altitude_rms_m < 2.0 and result.airspeed_rms_m_s < 1.0
    else:
        assert result.altitude_rms_m < 3.0 and result.airspeed_rms_m_s < 2.5
    # the EKF's wind against the truth (a steady wind; under turbulence the truth carries gusts)
    assert math.isfinite(result.wind_error_m_s)
    # over the scored flight; the last estimate alone, in turbulence, carries the gusts
    # (measured in turbulence: RMS 1.5-1.8 m/s, last 1.2-2.5 m/s; steady wind: 0.3-1.0)
    assert result.extra["wind_error_rms_m_s"] < (1.5 if turbulence is None else 2.5)
    assert result.wind_error_m_s < (2.0 if turbulence is None else 3.5)
    assert math.hypot(*result.wind_true_ne) == pytest.approx(wind)
    # the daemon's side of the flight: its cycle latency, its mode events, lockstep held
    # (the sim went on without the daemon's answer on under 2 % of its 50 Hz ticks)
    assert 0 < result.latency_p50_ms <= result.latency_p99_ms
    assert [e["to"] for e in result.events] == ["standby", "engaged", "standby"]
    assert result.extra["lockstep_timeouts"] < 0.02 * 50 * result.extra["vehicle_s"]
    # the daemon's tlog holds the whole flight, readable by pymavlink: 25 Hz setpoints
    conn = mavutil.mavlink_connection(result.tlog)
    sent = sum(1 for _ in iter(lambda: conn.recv_match(type="SET_ATTITUDE_TARGET"), None))
    conn.close()
    assert sent > 0.9 * 25 * DURATION_S
