"""``companiond run`` against real ArduPlane firmware (tests/sitl.py), end to end.

SITL is taken off in TAKEOFF and put in GUIDED from the ground station (SERIAL0); the
daemon runs as a real process on SERIAL1 (TCP ``5762 + 10 I``), engaged by an operator
over zenoh, flying its default mission. What is asserted is what the firmware reports:
HEARTBEAT's mode, SIMSTATE's true attitude, VFR_HUD's throttle, SIM_STATE's altitude
(tests/sitl_companion.py), and the daemon's own log and tlog.

The handoff (docs/arduplane.md, "The handoff, measured"): whatever ends the setpoints,
ArduPlane holds the last one for GUIDED_TIMEOUT (3 s), then flies its own GUIDED to the
guided point the daemon kept ahead on the path. The bounds over the 10 s after the stop,
in a turn and on a straight leg: bank within 45 deg (ArduPlane's own limit for a loiter
capture; without the rule 38-60 deg, docs/arduplane.md), throttle never above the cruise
throttle by more than 20 points (without the rule: up to 69 %), the altitude within 10 m
of where it was (the rule's figures, with and without it: docs/arduplane.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil
from sitl import FBWA, GUIDED, LOITER
from sitl_companion import (
    Observer,
    applied_errors,
    companion_params,
    daemon_traffic,
    fly_engaged,
    handoff_figures,
    operator_command,
    operator_engage,
    sent_around,
)

pytestmark = pytest.mark.sitl

#: Simulated seconds per wall second: the daemon keeps up at 25 Hz of vehicle time.
SPEEDUP = 3.0
#: The daemon's default mission altitude (default_mission), the takeoff's too [m].
TAKEOFF_ALT_M = 100.0
#: Flight time engaged before the companion is stopped [s, vehicle] (then, for a given
#: kind of leg, until the aircraft is on one).
ENGAGED_S = 20.0
#: The window measured after the companion stops: the 3 s hold and 7 s of ArduPlane [s].
HANDOFF_WINDOW_S = 10.0
BANK_LIMIT_DEG = 45.0
THROTTLE_OVER_CRUISE = 20.0
ALTITUDE_LIMIT_M = 10.0
#: Flight time of each engagement of the re-engage tests [s, vehicle].
REENGAGE_LEG_S = 12.0
TARGETS_LEG_S = 20.0
#: How far ArduPlane's true course trails its GUIDED_CHANGE_HEADING target in the
#: mission's turns (its heading controller, GUIDED_P) [s].
COURSE_LAG_S = 2.0
#: From the pilot's switch in the firmware to the daemon's stand-down, at most [s]
#: (docs/daemon.md: the HEARTBEAT within 25 ms, the daemon's next cycle).
MODE_SWITCH_S = 0.5


def _airborne_in_guided(sitl):
    proc = sitl(speedup=SPEEDUP, params=companion_params())
    gcs = proc.vehicle()
    gcs.takeoff(TAKEOFF_ALT_M)
    gcs.guided()
    observer = Observer(gcs).start()
    return proc, observer


def _no_spurious_link_loss(companion) -> None:
    """The link came up once, at the first heartbeat, and was never lost: the watchdog
    starts with the first heartbeat the daemon reads, not with the process."""
    ups = [e for e in companion.events("link") if e.get("to") == "standby"]
    losses = [e for e in companion.events("link") if e.get("to") == "disconnected"]
    assert len(ups) == 1 and not losses, f"link events at start: {companion.events('link')}"
    assert not companion.logged("no vehicle heartbeat")


def test_daemon_engages_flies_and_stands_down_on_a_mode_switch(sitl, tmp_path):
    proc, observer = _airborne_in_guided(sitl)
    link = f"tcp:127.0.0.1:{proc.ports.serial1}"
    companion = fly_engaged(observer, tmp_path / "run", link, ENGAGED_S)
    try:
        _no_spurious_link_loss(companion)
        assert observer.modes()[-1][1] == GUIDED
        # the daemon flew it: near the mission's 100 m (SITL's truth; it climbs there from
        # the takeoff's 95-100 m) over the last half of the engaged flight
        _, pos = observer.of("GLOBAL_POSITION_INT")[-1]
        home_alt_m = (pos.alt - pos.relative_alt) / 1000.0
        heights = [m.alt - home_alt_m
                   for _, m in observer.of("SIM_STATE", observer.boot_s - ENGAGED_S / 2)]
        assert heights and max(abs(h - TAKEOFF_ALT_M) for h in heights) < 8.0
        observer.set_mode(FBWA)
        observer.run_for(2.0)
        code, _ = companion.terminate()
        assert code == 0
        stand_downs = [e for e in companion.events()
                       if e.get("from") == "engaged" and e.get("to") == "standby"]
        assert stand_downs and "FBWA" in stand_downs[0]["reason"], companion.log[-5:]
        at = stand_downs[0]["unix_s"]
        before, after = sent_around(companion.tlog, at)
        assert before > 10 * ENGAGED_S and after == 0  # 25 Hz setpoints, none after
        reposition = mavutil.mavlink.MAV_CMD_DO_REPOSITION
        before, after = sent_around(companion.tlog, at, "COMMAND_INT", reposition)
        assert before > ENGAGED_S and after == 0  # the guided point kept, none after
    finally:
        companion.close()
        observer.stop()


@pytest.mark.parametrize(("stop", "leg"), [("kill", "turn"), ("kill", "straight"),
                                         ("terminate", "turn")])
def test_the_handoff_when_the_daemon_stops_is_gentle(sitl, tmp_path, stop, leg):
    proc, observer = _airborne_in_guided(sitl)
    link = f"tcp:127.0.0.1:{proc.ports.serial1}"
    companion = fly_engaged(observer, tmp_path / "run", link, ENGAGED_S, leg)
    try:
        _no_spurious_link_loss(companion)
        stop_s = observer.boot_s
        getattr(companion, stop)()
        observer.run_for(HANDOFF_WINDOW_S + 0.5)
        figures = handoff_figures(observer, stop_s, HANDOFF_WINDOW_S)
        assert observer.modes()[-1][1] == GUIDED  # ArduPlane's own GUIDED carries on
        assert figures["bank_max_deg"] < BANK_LIMIT_DEG, figures
        assert figures["throttle_max"] <= figures["cruise_throttle"] + THROTTLE_OVER_CRUISE, \
            figures
        assert figures["altitude_change_max_m"] < ALTITUDE_LIMIT_M, figures
        if stop == "terminate":  # the stand-down's last point goes out before the exit
            at = next(e["unix_s"] for e in companion.events() if e.get("from") == "engaged")
            reposition = mavutil.mavlink.MAV_CMD_DO_REPOSITION
            assert sent_around(companion.tlog, at, "COMMAND_INT", reposition)[1] == 1
    finally:
        companion.close()
        observer.stop()



def _engagements(companion) -> list[tuple[str, float, str]]:
    """``("engage" | "stand-down", vehicle time, reason)`` of the daemon's engagement
    transitions, in order."""
    out = []
    for e in companion.events("transition"):
        if e.get("to") == "engaged":
            out.append(("engage", e["time_s"], e["reason"]))
        elif e.get("from") == "engaged":
            out.append(("stand-down", e["time_s"], e["reason"]))
    return out


def _true_course_deg(observer, t: float) -> float | None:
    """The true course over ground at vehicle time ``t`` (SIM_STATE's velocity) [deg]."""
    near = observer.of("SIM_STATE", t - 0.1, t + 0.1)
    if not near:
        return None
    m = near[len(near) // 2][1]
    return math.degrees(math.atan2(m.ve, m.vn)) % 360.0


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def test_reengaged_after_a_mode_change_the_attitude_setpoints_resume_and_apply(sitl, tmp_path):
    """Engaged, stood down by the pilot's LOITER, back in GUIDED, engaged again: the
    setpoints stop while stood down, resume at 25 Hz, and ArduPlane applies them
    (NAV_CONTROLLER_OUTPUT's nav_roll / nav_pitch are the commanded attitude; the true bank
    follows it) in both engagements."""
    proc, observer = _airborne_in_guided(sitl)
    link = f"tcp:127.0.0.1:{proc.ports.serial1}"
    companion = fly_engaged(observer, tmp_path / "run", link, REENGAGE_LEG_S)
    try:
        observer.set_mode(LOITER)
        observer.run_for(2.0)
        observer.set_mode(GUIDED)
        reply = operator_engage(companion)
        assert reply.get("ok"), reply
        observer.run_for(REENGAGE_LEG_S)
        end_s = observer.boot_s
        code, _ = companion.terminate()
        assert code == 0
        steps = _engagements(companion)
        assert [k for k, _, _ in steps][:3] == ["engage", "stand-down", "engage"], steps
        assert "LOITER" in steps[1][2], steps
        (_, first_s, _), (_, down_s, _), (_, again_s, _) = steps[:3]
        assert [m for _, m in observer.modes(down_s)][-1] == GUIDED
        assert LOITER in [m for _, m in observer.modes(down_s)]
        traffic = daemon_traffic(companion.tlog)
        assert len(traffic.attitude_between(down_s + 0.05, again_s - 0.05)) == 0
        resumed = traffic.attitude_between(again_s, end_s)
        assert len(resumed) > 20.0 * (end_s - again_s), len(resumed)  # 25 Hz asked
        for since, until in ((first_s + 1.0, down_s - 0.5), (again_s + 1.0, end_s - 0.5)):
            errors = applied_errors(observer, traffic.attitude, since, until)
            commanded = traffic.attitude_between(since, until)
            assert len(errors) > 10.0 * (until - since), len(errors)  # NCO at 25 Hz asked
            assert np.abs(commanded[:, 1]).max() > 10.0  # a bank was commanded, not only level
            assert np.median(errors, axis=0).max() < 0.1, errors
            assert np.percentile(errors, 95, axis=0).max() < 0.3, errors
            truth = observer.of("SIMSTATE", since, until)
            j = np.searchsorted(commanded[:, 0], [t for t, _ in truth]).clip(1, len(commanded)) - 1
            bank_error = np.degrees([m.roll for _, m in truth]) - commanded[j, 1]
            assert np.sqrt(np.mean(bank_error**2)) < 5.0, bank_error
    finally:
        companion.close()
        observer.stop()


def test_guided_targets_tier_flies_hands_over_to_loiter_and_reengages(sitl, tmp_path):
    """The guided-targets tier (GUIDED_CHANGE_HEADING course + GUIDED_CHANGE_ALTITUDE +
    DO_CHANGE_SPEED): every target ACCEPTED, ArduPlane turns onto the commanded course
    (the true course, 2 s behind its heading controller) and holds the altitude and airspeed
    (NAV_CONTROLLER_OUTPUT); the operator's disengage puts it in LOITER (the CHANGE_* targets
    never time out); back in GUIDED it is engaged again and the targets resume; the pilot's
    FBWA then stands it down with no mode change over the pilot's."""
    proc, observer = _airborne_in_guided(sitl)
    link = f"tcp:127.0.0.1:{proc.ports.serial1}"
    companion = fly_engaged(observer, tmp_path / "run", link, TARGETS_LEG_S,
                            setpoint_tier="guided_targets")
    try:
        reply = operator_command(companion, "disengage")
        assert reply.get("ok"), reply
        observer.wait(lambda: observer.modes()[-1][1] == LOITER, 5.0, "the safe mode LOITER")
        observer.run_for(2.0)
        observer.set_mode(GUIDED)
        reply = operator_engage(companion)
        assert reply.get("ok"), reply
        observer.run_for(REENGAGE_LEG_S)
        fbwa_s = observer.set_mode(FBWA)
        observer.run_for(3.0)
        code, _ = companion.terminate()
        assert code == 0
        steps = _engagements(companion)
        assert [k for k, _, _ in steps][:4] == ["engage", "stand-down", "engage", "stand-down"]
        assert "disengage" in steps[1][2] and "FBWA" in steps[3][2], steps
        traffic = daemon_traffic(companion.tlog)
        mav = mavutil.mavlink
        assert not len(traffic.attitude)  # this tier never sends SET_ATTITUDE_TARGET
        heading = mav.MAV_CMD_GUIDED_CHANGE_HEADING
        for command in (heading, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, mav.MAV_CMD_DO_CHANGE_SPEED):
            assert traffic.sent(command, steps[2][1]), command  # resumed once re-engaged
            # ACCEPTED while engaged (one in flight at the pilot's switch finds it in FBWA)
            for (_, since, _), (_, until, _) in (steps[0:2], steps[2:4]):
                assert set(traffic.results(command, since, until - MODE_SWITCH_S)) == \
                    {mav.MAV_RESULT_ACCEPTED}, (command, traffic.acks)
        safe = [p for _, p in traffic.sent(mav.MAV_CMD_DO_SET_MODE)]
        assert [int(p[1]) for p in safe] == [LOITER]  # at the disengage; none over the FBWA
        assert [m for _, m in observer.modes(fbwa_s)] and \
            set(m for _, m in observer.modes(fbwa_s)) == {FBWA}
        for (_, since, _), (_, until, _) in (steps[0:2], steps[2:4]):
            since += 3.0  # the first course command's turn-in
            courses = traffic.sent(heading, since - 10.0, until)
            errors, flown = [], []
            for t, m in observer.of("NAV_CONTROLLER_OUTPUT", since, until):
                assert abs(m.alt_error) < 3.0 and abs(m.aspd_error) < 200.0, m  # aspd in cm/s
                wanted = [p[1] for tc, p in courses if tc <= t - COURSE_LAG_S]
                course = _true_course_deg(observer, t)
                if wanted and course is not None:
                    errors.append(abs(_wrap_deg(course - wanted[-1])))
                    flown.append(course)
            turned = np.ptp(np.unwrap(np.radians(flown)))
            assert math.degrees(turned) > 30.0, flown  # it turns (a 0.3 deg bank limit: not)
            assert np.median(errors) < 15.0 and np.percentile(errors, 90) < 30.0, errors
    finally:
        companion.close()
        observer.stop()
