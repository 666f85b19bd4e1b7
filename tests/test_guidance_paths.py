"""Fillets, half-planes and the path manager's switching (B&M ch. 11, Algorithms 5-8)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companiond.guidance import (
    TRANSITIONS,
    HalfPlane,
    Line,
    ManagerError,
    ManagerEvent,
    ManagerMode,
    ManagerState,
    MissionError,
    MissionLimits,
    Orbit,
    PathManager,
    command_loiter,
    command_resume,
    cross_track_error,
    dubins_path,
    dubins_segments,
    fillet,
    manage,
    mission_from_dict,
    next_mode,
    plan_mission,
    sample_dubins,
    start,
    validate_mission,
)

HOME = {"lat_deg": 47.0, "lon_deg": 8.0, "alt_amsl_m": 400.0}
# R = 25^2 / (g tan 32.5 deg) = 99.9 m, close to a round 100 m.
LIMITS = MissionLimits(bank_limit_rad=math.radians(32.5))


def mission(points, transition="dubins", **extra):
    wps = [dict(north_m=n, east_m=e, alt_m=h, **x) for n, e, h, *rest in points
           for x in [rest[0] if rest else {}]]
    return mission_from_dict({"home": HOME, "transition": transition, "airspeed_m_s": 25.0,
                              "waypoints": wps, **extra})


def test_half_plane_is_horizontal_and_normalised():
    h = HalfPlane([10, 0, -100], [2, 0, 5])
    assert np.allclose(h.normal_ned, [1, 0, 0])
    assert not h.contains([9.9, 50, 0])
    assert h.contains([10.0, -50, -500])  # on the plane counts as crossed; altitude ignored
    assert h.signed_distance([13, 0, 0]) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        HalfPlane([0, 0, 0], [0, 0, 1])


def test_fillet_geometry_right_angle():
    # North 500 m, then east: a right turn; varrho = 90 deg so the tangent distance is R.
    f = fillet([0, 0, -100], [500, 0, -100], [500, 500, -100], 50.0)
    assert f.direction == 1
    assert f.tangent_distance_m == pytest.approx(50.0)
    assert np.allclose(f.entry_ned, [450, 0, -100])
    assert np.allclose(f.exit_ned, [500, 50, -100])
    assert np.allclose(f.centre_ned, [450, 50, -100])
    assert f.turn_angle_rad == pytest.approx(math.pi / 2)
    left = fillet([0, 0, 0], [500, 0, 0], [500, -500, 0], 50.0)
    assert left.direction == -1
    assert fillet([0, 0, 0], [100, 0, 0], [300, 0, 0], 50.0) is None  # collinear
    with pytest.raises(ValueError):
        fillet([0, 0, 0], [0, 0, 0], [1, 1, 0], 50.0)


def test_fillet_tangent_distance_for_a_shallow_turn():
    # 30 deg change of course: varrho = 150 deg, tangent = R / tan(75 deg).
    b = [500 + 500 * math.cos(math.radians(30)), 500 * math.sin(math.radians(30)), 0]
    f = fillet([0, 0, 0], [500, 0, 0], b, 100.0)
    assert f.tangent_distance_m == pytest.approx(100.0 / math.tan(math.radians(75)))
    assert f.turn_angle_rad == pytest.approx(math.radians(30))


def _fly_ideal(state, plan, points, courses=None):
    """Feed positions to the manager; return (segment ids, modes) per point."""
    seen = []
    for k, p in enumerate(points):
        state, path = manage(state, np.array([p[0], p[1], -100.0]), plan, time_s=0.1 * k)
        seen.append((state.mode, state.waypoint_index, state.segment_index, type(path).__name__))
    return state, seen


def test_fillet_switching_on_the_planned_corner():
    m = mission([(0, 0, 100), (800, 0, 100), (800, 800, 100), (1600, 800, 100)], "fillet")
    plan = plan_mission(m, LIMITS)
    R = plan.radius_m[1]
    line, arc = plan.legs[1]
    assert isinstance(line.path, Line) and isinstance(arc.path, Orbit)
    assert np.allclose(line.exit_plane.point_ned[:2], [800 - R, 0])
    state = ManagerState(mode=ManagerMode.FOLLOW, waypoint_index=1, segments=plan.legs[1])
    # Fly north along the first leg in 1 m steps: the arc starts exactly at the tangent point.
    northings = np.arange(0.0, 800.0 - R + 5.0, 1.0)
    state, seen = _fly_ideal(state, plan, [(n, 0.0) for n in northings])
    first_arc = next(k for k, s in enumerate(seen) if s[3] == "Orbit")
    assert northings[first_arc] == pytest.approx(800 - R, abs=1.0)
    # Round the fillet (centre (800 - R, R)): leaves it when the exit point (800, R) is passed.
    bearings = np.linspace(-math.pi / 2, 0.05, 200)  # clockwise: bearing increasing
    pts = [(800 - R + R * math.cos(b), R + R * math.sin(b)) for b in bearings]
    state, seen = _fly_ideal(state, plan, pts)
    assert all(s[3] == "Orbit" for s in seen[:150])
    switched = next(k for k, s in enumerate(seen) if s[1] == 2)
    assert bearings[switched] == pytest.approx(0.0, abs=0.01)  # at the exit tangent point
    assert seen[-1][3] == "Line"


def test_straight_transition_switches_at_the_bisector():
    m = mission([(0, 0, 100), (800, 0, 100), (800, 800, 100), (1600, 800, 100)], "straight")
    plan = plan_mission(m, LIMITS)
    (seg,) = plan.legs[1]
    assert np.allclose(seg.exit_plane.normal_ned, [math.sqrt(0.5), math.sqrt(0.5), 0])
    assert seg.exit_plane.contains([800, 0, -100])
    assert not seg.exit_plane.contains([790, 0, -100])


def test_straight_and_fillet_legs_enter_loiters_tangentially():
    for transition in ("straight", "fillet"):
        plan = plan_mission(mission([(0, 0, 100), (800, 0, 100), (800, 800, 100)], transition),
                            LIMITS)
        last = plan.legs[2][-1]
        end = last.exit_plane.point_ned
        orbit = plan.loiter_orbit(2)
        assert cross_track_error(orbit, end) == pytest.approx(0.0, abs=1e-6)
        assert math.remainder(orbit.course_at(end) - last.path.course_rad, 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-9)


def test_long_arc_is_armed_before_it_can_end():
    # From (0, 0) facing north to (-100, 50) facing north, R = 100: LSL with a first arc of
    # 3.6 rad. Its start lies inside its own exit half-plane; a naive test would switch at once.
    path = dubins_path([0, 0, -100], 0.0, [-100, 50, -100], 0.0, 100.0)
    assert path.word == "LSL" and path.part_lengths_m[0] > math.pi * 100
    segs = dubins_segments(path, 25.0, 0)
    assert segs[0].exit_plane.contains(segs[0].start_ned)
    m = mission([(-100, 50, 100, {"course_deg": 0.0}), (900, 50, 100)])
    plan = plan_mission(m, LIMITS)
    state = ManagerState(mode=ManagerMode.FOLLOW, waypoint_index=0, segments=segs)
    points, _ = sample_dubins(path, step_m=2.0)
    points = np.vstack([points, points[-1] + [[2.0, 0.0], [4.0, 0.0]]])  # and on, northwards
    _, seen = _fly_ideal(state, plan, points)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    first_switch = next(k for k, x in enumerate(seen) if x[2] == 1)
    assert s[first_switch] == pytest.approx(path.part_lengths_m[0], abs=2.5)
    arrival = next(k for k, x in enumerate(seen) if x[1] == 1)
    assert s[arrival] == pytest.approx(path.length_m, abs=2.5)


def test_loiter_counts_turns_then_goes_on():
    m = mission([(0, 0, 100), (1000, 0, 100, {"loiter": {"radius_m": 150, "turns": 2,
                                                          "direction": "ccw"}}),
                 (1000, 1000, 100)])
    plan = plan_mission(m, LIMITS)
    # The leg to waypoint 1 ends on the circle, entering tangentially (course north, ccw:
    # the entry point is east of the centre).
    end = plan.legs[1][-1].exit_plane.point_ned
    assert np.allclose(end[:2], [1000, 150], atol=1e-6)
    state = dataclasses.replace(ManagerState(mode=ManagerMode.LOITER_WAYPOINT, waypoint_index=1),
                                orbit=plan.loiter_orbit(1), loiter=plan.loiters[1])
    angles = math.pi / 2 - np.linspace(0, 2.2 * 2 * math.pi, 800)  # ccw: bearing decreasing
    pts = [(1000 + 150 * math.cos(a), 150 * math.sin(a)) for a in angles]
    state, seen = _fly_ideal(state, plan, pts)
    left = next(k for k, x in enumerate(seen) if x[0] is ManagerMode.FOLLOW)
    assert angles[0] - angles[left] == pytest.approx(4 * math.pi, abs=0.05)
    assert seen[left][1] == 2


def test_timed_loiter_needs_and_uses_time():
    m = mission([(0, 0, 100), (1000, 0, 100, {"loiter": {"radius_m": 150, "time_s": 10}}),
                 (1000, 1000, 100)])
    plan = plan_mission(m, LIMITS)
    state = dataclasses.replace(ManagerState(mode=ManagerMode.LOITER_WAYPOINT, waypoint_index=1),
                                orbit=plan.loiter_orbit(1), loiter=plan.loiters[1])
    p = np.array([1150.0, 0.0, -100.0])
    with pytest.raises(ManagerError, match="time"):
        manage(state, p, plan)
    state, _ = manage(state, p, plan, time_s=100.0)
    state, _ = manage(state, p, plan, time_s=109.9)
    assert state.mode is ManagerMode.LOITER_WAYPOINT
    state, _ = manage(state, p, plan, time_s=110.0)
    assert state.mode is ManagerMode.FOLLOW and state.waypoint_index == 2


def test_mission_ends_in_an_unlimited_loiter_of_the_chosen_direction():
    m = mission([(0, 0, 100), (1000, 0, 100)],
                final_loiter={"radius_m": 200.0, "direction": "ccw"})
    plan = plan_mission(m, LIMITS)
    assert plan.loiters[-1].unlimited and plan.loiters[-1].direction == -1
    leg = plan.legs[1]
    state = ManagerState(mode=ManagerMode.FOLLOW, waypoint_index=1, segments=leg,
                         segment_index=len(leg) - 1, armed=True)
    plane = leg[-1].exit_plane
    state, path = manage(state, plane.point_ned - 0.1 * plane.normal_ned, plan)
    assert state.mode is ManagerMode.FOLLOW
    state, path = manage(state, plane.point_ned + 0.1 * plane.normal_ned, plan)
    assert state.mode is ManagerMode.LOITER_END
    assert isinstance(path, Orbit) and path.direction == -1 and path.radius_m == 200.0
    # Default end loiter: clockwise, of the planning radius.
    plan2 = plan_mission(mission([(0, 0, 100), (1000, 0, 100)]), LIMITS)
    assert plan2.loiters[-1].direction == 1
    assert plan2.loiters[-1].radius_m == pytest.approx(plan2.radius_m[-1])


def test_commanded_loiter_and_resume():
    m = mission([(0, 0, 100), (1000, 0, 100), (1000, 1000, 100)])
    plan = plan_mission(m, LIMITS)
    state = start(plan, [-200.0, -50.0, -100.0], 0.2)
    assert state.mode is ManagerMode.FOLLOW and state.waypoint_index == 0
    p, course = np.array([-100.0, -30.0, -100.0]), 0.3
    loitering = command_loiter(state, p, course, 150.0, -1)
    loitering, path = manage(loitering, p, plan)
    assert loitering.mode is ManagerMode.LOITER_COMMANDED
    # The circle passes through the aircraft, tangent to its course: no transient.
    assert cross_track_error(path, p) == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(path.course_at(p) - course, 2 * math.pi) == pytest.approx(0, abs=1e-12)
    resumed = command_resume(loitering, plan, p, course)
    assert resumed.mode is ManagerMode.FOLLOW and resumed.waypoint_index == 0
    with pytest.raises(ManagerError):
        command_resume(resumed, plan, p, course)
    assert resumed.mode is ManagerMode.FOLLOW  # the failed event left it as it was


def test_transition_table_refuses_illegal_events():
    assert next_mode(ManagerMode.IDLE, ManagerEvent.START) is ManagerMode.FOLLOW
    for mode in ManagerMode:
        for event in ManagerEvent:
            if (mode, event) in TRANSITIONS:
                continue
            with pytest.raises(ManagerError):
                next_mode(mode, event)
    with pytest.raises(ManagerError, match="start"):
        manage(ManagerState(), np.zeros(3), plan_mission(mission([(0, 0, 100), (900, 0, 100)]),
                                                          LIMITS))


def test_path_manager_recorder_runs_a_leg():
    plan = plan_mission(mission([(0, 0, 100), (1000, 0, 100)]), LIMITS)
    pm = PathManager(plan)
    pm.start([-500.0, 0.0, -100.0], 0.0)
    path = pm.update([-400.0, 0.0, -100.0])
    assert isinstance(path, Line | Orbit)
    pm.loiter([-400.0, 0.0, -100.0], 0.0, 150.0, 1)
    assert pm.state.mode is ManagerMode.LOITER_COMMANDED
    pm.resume([-400.0, 0.0, -100.0], 0.0)
    assert pm.state.mode is ManagerMode.FOLLOW


def test_dubins_leg_altitude_ramps_with_distance():
    m = mission([(0, 0, 100), (1000, 300, 140)])
    plan = plan_mission(m, LIMITS)
    leg = plan.legs[1]
    assert leg[0].altitude_start_m == pytest.approx(100.0)
    assert leg[-1].altitude_end_m == pytest.approx(140.0)
    total = sum(s.length_m for s in leg)
    run = 0.0
    for s in leg:
        assert s.altitude_start_m == pytest.approx(100 + 40 * run / total, abs=1e-6)
        run += s.length_m


def test_planned_path_is_continuous_and_single_waypoint_missions_work():
    from companiond.guidance import sample_segments

    plan = plan_mission(mission([(0, 0, 100), (1000, 300, 120), (1200, 1200, 120),
                                 (0, 1200, 100)]), LIMITS)
    pts = sample_segments(plan, step_m=5.0)
    gaps = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    assert gaps.max() < 5.5  # no jumps where segments meet (Dubins paths are C1)
    one = plan_mission(mission([(500, 0, 100)]), LIMITS)
    state = start(one, [0.0, 0.0, -100.0], 0.0)
    for n in np.arange(0.0, 600.0, 2.0):
        state, path = manage(state, np.array([n, 0.0, -100.0]), one)
        if state.mode is ManagerMode.LOITER_END:
            break
    assert state.mode is ManagerMode.LOITER_END and isinstance(path, Orbit)


def _segment_end_course(seg):
    if seg.is_arc:
        n = seg.exit_plane.normal_ned
        return math.atan2(n[1], n[0])
    return seg.path.course_rad


def _segment_start_course(seg):
    if seg.is_arc:
        return seg.path.course_at(seg.start_ned)
    return seg.path.course_rad


@settings(max_examples=40, deadline=None)
@given(points=st.lists(st.tuples(st.floats(-3000, 3000), st.floats(-3000, 3000),
                                 st.floats(50, 150)), min_size=2, max_size=5),
       transition=st.sampled_from(["dubins", "fillet", "straight"]))
def test_planned_legs_are_continuous_in_position_and_course(points, transition):
    m = mission([(n, e, h) for n, e, h in points], transition)
    try:
        validate_mission(m, LIMITS)
    except MissionError:
        assume(False)
    plan = plan_mission(m, LIMITS)
    segs = [s for leg in plan.legs for s in leg]
    for a, b in itertools.pairwise(segs):
        assert np.hypot(*(a.exit_plane.point_ned - b.start_ned)[:2]) < 1e-6
        if transition != "straight":  # straight legs turn at the waypoint by design
            gap = math.remainder(_segment_end_course(a) - _segment_start_course(b), 2 * math.pi)
            assert abs(gap) < 1e-6
        assert a.altitude_end_m == pytest.approx(b.altitude_start_m, abs=1e-6)


def test_an_orbit_at_another_height_is_the_validated_orbit_there():
    # the arc's altitude ramp builds one each control cycle without re-validating
    from companiond.guidance.paths import Orbit

    orbit = Orbit(np.array([100.0, -50.0, -80.0]), 150.0, -1, 21.0)
    moved = orbit.at_height(95.5)
    built = Orbit(np.array([100.0, -50.0, -95.5]), 150.0, -1, 21.0)
    assert moved.centre_ned.tolist() == built.centre_ned.tolist()
    assert not moved.centre_ned.flags.writeable and moved.centre_ned.dtype == np.float64
    assert (moved.radius_m, moved.direction, moved.airspeed_m_s) == (150.0, -1, 21.0)
    assert orbit.centre_ned[2] == -80.0  # the original is untouched
    with pytest.raises(ValueError, match="finite"):
        orbit.at_height(math.nan)
