"""The control cycle's fast path equals the general functions it stands in for.

Issue 7 (p99 under 2 ms from ATTITUDE to sendto) made the cycle read the EKF's state
vector with scalar math (:func:`companiond.onboard.cycle_estimate`) instead of building a
whole ``NavEstimate``, move positions with the exact affine map between the NED frames,
and build its ``NavState`` from checked floats. Each piece is held here to the function
it replaces, over random states (hypothesis), and the daemon's cycle to the chain built
from those general functions.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companiond.config import DaemonConfig
from companiond.daemon import Daemon
from companiond.estimation import Health, estimate, initial_state
from companiond.guidance.mission import Home
from companiond.guidance.nav import NavState
from companiond.model.frames import geodetic_from_ned
from companiond.onboard import (
    StackState,
    cycle_estimate,
    guidance_step,
    nav_frame,
    nav_from_cycle_estimate,
    nav_from_estimate,
)
from companiond.safety import Engagement, apply_envelope

finite = st.floats(-1.0, 1.0)


def ekf_state(lat, lon, alt, p, v, q, rest, health=Health.OK):
    """An initialised estimator state with the given origin and state-vector parts."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    x = np.concatenate([p, v, q, rest])
    assert x.shape == (22,)
    return dataclasses.replace(initial_state(), x=x, P=np.diag(np.linspace(0.1, 2.0, 21)),
                               time_s=123.456, health=health, reason="fine",
                               ref_lat_deg=lat, ref_lon_deg=lon, ref_alt_m=alt)


states = st.builds(
    ekf_state,
    st.floats(-80.0, 80.0), st.floats(-179.9, 179.9), st.floats(-200.0, 4000.0),
    st.lists(st.floats(-20_000.0, 20_000.0), min_size=3, max_size=3).map(
        lambda p: [p[0], p[1], p[2] / 20.0]),
    st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3),
    st.lists(finite, min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    st.lists(st.floats(-5.0, 5.0), min_size=12, max_size=12),  # biases, wind, k, baro, gust
)


def angle_gap(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@settings(max_examples=150, deadline=None)
@given(states)
def test_cycle_estimate_has_estimate_s_values(state):
    full, fast = estimate(state), cycle_estimate(state)
    assert fast.time_s == full.time_s and fast.health is full.health
    assert fast.reason == full.reason
    assert fast.p_ned == tuple(full.p_ned) and fast.v_ned == tuple(full.v_ned)
    assert fast.wind_ne == tuple(full.wind_ne) and fast.airspeed_scale == full.airspeed_scale
    assert fast.alt_m == pytest.approx(full.alt_m, abs=1e-7)  # [m]: libm vs numpy's
    for name in ("phi", "theta", "psi"):
        assert angle_gap(getattr(fast, name), getattr(full, name)) < 1e-12, name
    assert fast.airspeed_m_s == pytest.approx(full.airspeed_m_s, rel=1e-12, abs=1e-12)


def test_cycle_estimate_of_an_uninitialised_filter_is_nan_like_estimate():
    state = initial_state()
    fast, full = cycle_estimate(state), estimate(state)
    assert fast.health is full.health and fast.reason == full.reason
    for name in ("alt_m", "phi", "theta", "psi", "airspeed_m_s", "airspeed_scale"):
        assert math.isnan(getattr(fast, name)) and math.isnan(getattr(full, name))
    assert all(math.isnan(v) for v in (*fast.p_ned, *fast.v_ned, *fast.wind_ne))


homes = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-50.0, 50.0))
measured = st.one_of(st.none(), st.floats(5.0, 40.0), st.just(math.nan))


@settings(max_examples=150, deadline=None)
@given(states, homes, measured)
def test_nav_from_cycle_estimate_is_nav_from_estimate(state, offset, airspeed):
    home = Home(state.ref_lat_deg + offset[0], state.ref_lon_deg + offset[1],
                state.ref_alt_m + offset[2])
    frame = nav_frame((state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m), home)
    full = nav_from_estimate(estimate(state), home, airspeed)
    fast = nav_from_cycle_estimate(cycle_estimate(state), frame, airspeed)
    assert isinstance(fast, NavState)
    # the position through the exact affine map rather than latitude and longitude
    assert np.abs(fast.p_ned - full.p_ned).max() < 1e-4  # [m]
    assert fast.v_ned.tolist() == full.v_ned.tolist()
    assert fast.wind_ned.tolist() == full.wind_ned.tolist()
    assert fast.airspeed == pytest.approx(full.airspeed, rel=1e-12)
    assert fast.course == full.course and fast.time_s == full.time_s
    for name in ("heading", "roll", "pitch"):
        assert angle_gap(getattr(fast, name), getattr(full, name)) < 1e-12, name
    for array in (fast.p_ned, fast.v_ned, fast.wind_ned):
        assert array.shape == (3,) and array.dtype == np.float64


@pytest.mark.parametrize("index", [0, 2, 3, 6, 8, 16, 18])
def test_a_non_finite_estimate_gives_no_nav_state(index):
    state = ekf_state(-35.36, 149.16, 584.0, [10.0, 20.0, -80.0], [20.0, 3.0, 0.0],
                      [1.0, 0.0, 0.0, 0.0], [0.0] * 12)
    x = state.x.copy()
    x[index] = math.nan
    state = dataclasses.replace(state, x=x)
    home = Home(-35.36, 149.16, 584.0)
    frame = nav_frame((state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m), home)
    fast = nav_from_cycle_estimate(cycle_estimate(state), frame)
    if index == 18:  # the pitot scale: only read with a measured airspeed
        assert fast is not None and nav_from_estimate(estimate(state), home) is not None
    else:  # position, velocity, attitude, wind (through the airspeed)
        assert fast is None and nav_from_estimate(estimate(state), home) is None


def test_from_checked_builds_what_the_validating_constructor_builds():
    args = ((1.0, 2.0, -3.0), (20.0, 1.0, -0.5), 21.0, 0.3, 0.25, 0.1, 0.05,
            (2.0, -1.0, 0.0), 17.5)
    checked, validated = NavState.from_checked(*args), NavState(*args)
    for f in dataclasses.fields(NavState):
        a, b = getattr(checked, f.name), getattr(validated, f.name)
        assert type(a) is type(b) and np.array_equal(a, b), f.name
    assert checked.ground_speed == validated.ground_speed
    assert checked.altitude == validated.altitude


def test_the_daemon_s_cycle_flies_the_chain_of_the_general_functions():
    """One engaged cycle against the same steps built from ``estimate`` and
    ``nav_from_estimate``: the same setpoint."""
    home = Home(-35.36, 149.16, 584.0)
    p_ekf = np.array([150.0, -40.0, -90.0])
    state = ekf_state(-35.3605, 149.1601, 590.0, p_ekf, [18.0, 9.0, -0.4],
                      [0.99, 0.05, 0.02, 0.12], [0.0] * 6 + [1.5, -2.0, 1.02, 0.3, 0.4, -0.2])
    now = 1000.0
    daemon = Daemon(DaemonConfig(), link=None, clock=lambda: now)
    daemon.vehicle.home = home
    daemon.vehicle.heartbeat_rx_s = now
    daemon.vehicle.armed, daemon.vehicle.mode = True, "GUIDED"
    daemon.vehicle.airspeed_m_s = 22.4
    daemon.engagement = Engagement.STANDBY
    daemon.estimator = state
    assert daemon.engage("test") is None and daemon.engagement is Engagement.ENGAGED
    stack = daemon.stack
    setpoint = daemon.cycle(now)
    nav = nav_from_estimate(estimate(state), home, 22.4)
    _, output = guidance_step(stack, nav, daemon.plan, daemon.guidance_gains,
                              daemon.control_gains, 1.0 / daemon.config.control.rate_hz)
    expected = apply_envelope(output.setpoint, None, daemon.config.limits, 0.0).setpoint
    assert setpoint.roll_rad == pytest.approx(expected.roll_rad, abs=1e-9)
    assert setpoint.pitch_rad == pytest.approx(expected.pitch_rad, abs=1e-9)
    assert setpoint.thrust == pytest.approx(expected.thrust, abs=1e-9)
    assert setpoint.valid_until_s == expected.valid_until_s
    assert daemon.last_wind_ne == (1.5, -2.0)
    assert isinstance(daemon.stack, StackState)
    # the frame is built once per pair of origins, not per cycle
    frames = dict(daemon._frames)
    daemon.cycle(now)
    assert daemon._frames == frames and len(frames) == 1


def test_geodetic_altitude_far_from_the_origin_is_the_iterated_one():
    # 20 km out and 3 km up, where the tangent plane is 31 m off the ellipsoid
    from companiond.onboard import _ecef_map, _geodetic_altitude

    ref = (-35.36, 149.16, 584.0)
    for p in ([20_000.0, 0.0, -3000.0], [-15_000.0, 12_000.0, 50.0], [0.0, 0.0, 0.0]):
        _, _, alt = geodetic_from_ned(np.array(p), *ref)
        assert _geodetic_altitude(*p, _ecef_map(*ref)) == pytest.approx(float(alt), abs=1e-7)



def test_the_link_records_after_the_setpoint_left_and_in_order(tmp_path, async_run):
    """The tlog records of an ATTITUDE and of the setpoint answering it are written in
    the event loop's next round (never between the two), in the order of the events."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from companiond.control.setpoints import AttitudeSetpoint
    from hal.codec import split_tlog
    from hal.links import LinkConfig, MavlinkLink
    from hal.samples import Attitude

    tlog = tmp_path / "flight.tlog"
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = [vehicle.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING,
                                        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4).pack(vehicle)]
    for i in range(3):
        vehicle.seq = (i + 1) % 256
        packets.append(vehicle.attitude_encode(1000 + 40 * i, 0.1, 0.02, 1.0, 0.0, 0.0,
                                               0.0).pack(vehicle))

    async def scenario():
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        try:
            config = LinkConfig(tlog_path=str(tlog), sched_loop_rate_hz=50.0)
            async with MavlinkLink("udpin:127.0.0.1:0", config) as link:
                while link._transport is None:
                    await asyncio.sleep(0.01)
                port = link._transport.transport.get_extra_info("sockname")[1]
                peer.sendto(packets[0], ("127.0.0.1", port))  # the vehicle's heartbeat
                for packet in packets[1:]:
                    peer.sendto(packet, ("127.0.0.1", port))
                    sample = None
                    while not isinstance(sample, Attitude):
                        sample = await link.recv(timeout_s=5.0)
                    written = link.tlog.records
                    await link.send(AttitudeSetpoint(0.2, 0.05, 0.5, math.inf))
                    assert link.tlog.records == written  # nothing recorded in between
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0)  # the loop's next round writes the queue
                assert not link._tlog_queue
        finally:
            peer.close()

    async_run(scenario(), timeout_s=10.0)
    frames = split_tlog(tlog.read_bytes())
    names = [mavlink.mavlink_map[i].msgname for i in frames.msg_id.tolist()
             if i in (0, 30, 82)]
    theirs = [n for n in names if n != "HEARTBEAT"]
    assert theirs == ["ATTITUDE", "SET_ATTITUDE_TARGET"] * 3
    assert np.all(np.diff(frames.stamp_us.astype(np.int64)) >= 0)  # in time order
