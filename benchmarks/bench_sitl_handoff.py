"""The handoff on real ArduPlane firmware: ArduPlane's own flight after ``companiond run``
stops, with the daemon's guided point kept ahead (``handoff_ahead_s`` 30, the default) and
without it (0: ArduPlane's guided point stays where GUIDED was entered).

Each case: SITL (tests/sitl.py, ``--model plane``, plane.parm) taken off in TAKEOFF to
100 m, GUIDED from the ground station; ``companiond run`` on SERIAL1 (TCP 5762 + 10 I)
engaged over zenoh, flying its default mission for ENGAGED seconds and then until it is in
a turn (|bank| over 15 deg for 2 s) or on a straight leg (under 3 deg); then ``kill -9``
or SIGTERM. Over the 10 s after (the 3 s GUIDED_TIMEOUT hold, then ArduPlane's GUIDED):
the largest true bank (SIMSTATE) during the hold and after it, the throttle's range
against the cruise throttle (VFR_HUD, its mean over the 5 s before), the largest change of
the true altitude (SIM_STATE) from the stop's; and the mean |bank| over the 2 s before the stop.

Run: ``python benchmarks/bench_sitl_handoff.py [--engaged 12 ...] [--legs turn straight any]
[--repeats 1] [--speedup 3]`` (``any``: stopped right after ``--engaged``, wherever the
mission is)
(the SITL binary of $COMPANIOND_SITL or ../shared/sitl/arduplane).

``--mission SECONDS`` measures instead how the daemon flies before any handoff: the same
takeoff and GUIDED, then the daemon (in this process, so that each control cycle's path is
known: ``Daemon(on_cycle=...)``, engaged as soon as its estimator allows) flies its default
mission for SECONDS of vehicle time, in calm air and in a 7 m/s wind from 240 deg
(``--winds``: SIM_WIND_SPD/DIR pairs), in each setpoint tier of ``--tiers``. Scored against
SITL's truth (``companiond.demo.score_rows``, the demo's scoring: the entry leg and the
first 15 s not scored): the cross-track error of SIMSTATE's position to the path the
daemon was following at that moment, the altitude error of SIM_STATE's altitude (above
ArduPilot's home) to the commanded one, the airspeed error of SIM_STATE's velocity less the
simulated wind to the commanded airspeed, at SIMSTATE's 25 Hz.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the SITL fixture (tests/sitl.py) and its helpers

import sitl  # noqa: E402
from sitl_companion import Observer, companion_params, fly_engaged, handoff_figures  # noqa: E402

ALTITUDE_M = 100.0
WINDOW_S = 10.0
#: --mission: what the observer reads (the truth only). It shares the daemon's process
#: here: at a speedup of 3 on a loaded 2-core machine the observer's decoding and the
#: daemon together fall behind the vehicle (the daemon's queued heartbeats then look 1.5 s
#: old and it declares the link lost), so --mission runs at --speedup 1 by default.
MISSION_STREAMS = {"SIMSTATE": 25, "SIM_STATE": 25, "GLOBAL_POSITION_INT": 2}


def fly_case(workdir: Path, stop: str, ahead_s: float, engaged_s: float, leg: str | None,
             speedup: float) -> dict[str, float]:
    """One flight (module docstring); :func:`sitl_companion.handoff_figures` and the
    largest true altitude error from the mission's 100 m."""
    with sitl.Sitl(sitl.find_sitl(), workdir / "sitl", speedup=speedup,
                   params=companion_params()) as proc:
        gcs = proc.vehicle()
        gcs.takeoff(ALTITUDE_M)
        gcs.guided()
        with Observer(gcs) as observer:
            link = f"tcp:127.0.0.1:{proc.ports.serial1}"
            companion = fly_engaged(observer, workdir / "run", link, engaged_s, leg,
                                    handoff_ahead_s=ahead_s)
            try:
                stop_s = observer.boot_s
                getattr(companion, stop)()
                observer.run_for(WINDOW_S + 0.5)
            finally:
                companion.close()
            figures = handoff_figures(observer, stop_s, WINDOW_S)
            _, pos = observer.of("GLOBAL_POSITION_INT")[-1]
            home_alt_m = (pos.alt - pos.relative_alt) / 1000.0  # ArduPilot's home
            figures["altitude_error_max_m"] = max(
                abs(m.alt - home_alt_m - ALTITUDE_M)
                for _, m in observer.of("SIM_STATE", stop_s, stop_s + WINDOW_S))
            return figures


def _truth_rows(observer: Observer, cycles: list[dict], home, wind_ne: np.ndarray,
                home_alt_m: float) -> list[dict]:
    """The demo's scoring rows (``companiond.demo.score_rows``) at each SIMSTATE: SITL's true
    position against the path of the last cycle before it."""
    from companiond.core.frames import ned_from_geodetic
    from companiond.guidance.manager import cross_track_error

    times = np.array([c["time_s"] for c in cycles])
    states = observer.of("SIM_STATE")
    state_t = np.array([t for t, _ in states])
    rows = []
    for t, m in observer.of("SIMSTATE", times[0], times[-1]):
        i = int(np.searchsorted(times, t, side="right")) - 1
        k = int(np.clip(np.searchsorted(state_t, t), 0, len(states) - 1))
        state = states[k][1]
        cycle = cycles[i]
        height = state.alt - home_alt_m
        p_true = ned_from_geodetic(m.lat / 1e7, m.lng / 1e7, home.alt_amsl_m + height,
                                   home.lat_deg, home.lon_deg, home.alt_amsl_m)
        command = cycle["output"].command
        airspeed = math.hypot(state.vn - wind_ne[0], state.ve - wind_ne[1], state.vd)
        p_est = np.asarray(cycle["p_ned"], float)
        rows.append({"time_s": t, "waypoint": cycle["waypoint"], "path": cycle["output"].path,
                     "xt_true": cross_track_error(cycle["output"].path, p_true),
                     "xt_est": cross_track_error(cycle["output"].path, p_est),
                     "est_err": float(np.hypot(*(p_est[:2] - p_true[:2]))),
                     "alt_err": command.altitude_m - height,
                     "spd_err": command.airspeed_m_s - airspeed})
    return rows


async def _fly_mission(link: str, observer: Observer, seconds: float, tier: str,
                       workdir: Path) -> tuple[list[dict], object]:
    """The daemon on ``link``, engaged once it may be, for ``seconds`` of vehicle time; its
    cycle records and its mission plan."""
    from companiond.config import DaemonConfig
    from companiond.daemon import Daemon
    from companiond.daemon.tlogs import tlog_path
    from hal.links import LinkConfig, open_link

    base = DaemonConfig()
    # Tracking is measured, not the link's watchdog: on the shared 2-core machine a niced
    # process is starved for seconds at a time (measured: 1.5-1.8 s without a heartbeat read,
    # the link declared lost mid-flight), so the watchdog is at its 10 s maximum; the failure
    # monitor, whose fits share the loop, is off.
    config = dataclasses.replace(
        base, vehicle=dataclasses.replace(base.vehicle, link=link, heartbeat_timeout_s=10.0),
        control=dataclasses.replace(base.control, setpoint_tier=tier),
        monitor=dataclasses.replace(base.monitor, enabled=False),
        bus=dataclasses.replace(base.bus, enabled=False),
        logging=dataclasses.replace(base.logging, data_dir=str(workdir)))
    cycles: list[dict] = []
    workdir.mkdir(parents=True, exist_ok=True)
    link_config = LinkConfig(tlog_path=str(tlog_path(workdir)), heartbeat_timeout_s=10.0)
    async with open_link(link, link_config) as mav:
        daemon = Daemon(config, mav, on_cycle=cycles.append, manage_gc=True)
        task = asyncio.create_task(daemon.run(), name="daemon")
        try:
            while daemon.engage("benchmark") is not None:
                if task.done():
                    task.result()
                await asyncio.sleep(0.2)
            start_s = observer.boot_s
            while observer.boot_s < start_s + seconds:
                await asyncio.sleep(0.2)
        finally:
            daemon.stop("flight over")
            try:
                async with asyncio.timeout(5.0):
                    await task
            except TimeoutError:
                task.cancel()
    return cycles, daemon.plan, list(daemon.events)


def fly_mission(workdir: Path, seconds: float, wind: tuple[float, float], tier: str,
                speedup: float) -> dict[str, float]:
    """One flight of ``--mission`` (module docstring); the whole flight's figures."""
    from companiond.demo import SETTLE_S, score_rows

    speed, frm = wind
    params = companion_params(SIM_WIND_SPD=speed, SIM_WIND_DIR=frm)
    wind_ne = -speed * np.array([math.cos(math.radians(frm)), math.sin(math.radians(frm))])
    with sitl.Sitl(sitl.find_sitl(), workdir / "sitl", speedup=speedup, params=params) as proc:
        gcs = proc.vehicle()
        gcs.takeoff(ALTITUDE_M)
        gcs.guided()
        with Observer(gcs, MISSION_STREAMS) as observer:
            link = f"tcp:127.0.0.1:{proc.ports.serial1}"
            cycles, plan, events = asyncio.run(_fly_mission(link, observer, seconds, tier,
                                                            workdir / "run"))
            _, pos = observer.of("GLOBAL_POSITION_INT")[-1]
            home_alt_m = (pos.alt - pos.relative_alt) / 1000.0  # ArduPilot's home
            rows = _truth_rows(observer, cycles, plan.mission.home, wind_ne, home_alt_m)
    lost = [e for e in events if e.kind in ("transition", "link") and e.old == "engaged"
            and not e.reason.startswith("shutting down")]
    if lost:
        raise RuntimeError(f"the daemon stood down mid-flight: {lost[0].reason}")
    _, total = score_rows(rows)
    # the rows score_rows scores: after the entry leg and the settling time
    entry_end = next((i for i, r in enumerate(rows) if r["waypoint"] != rows[0]["waypoint"]),
                     len(rows))
    kept = [r for r in rows[entry_end:] if r["time_s"] >= rows[0]["time_s"] + SETTLE_S] or rows
    # what guidance saw (its own estimate against the path) and the estimate's own error
    total["estimate_cross_track_mean_m"] = float(np.mean([abs(r["xt_est"]) for r in kept]))
    total["estimate_error_mean_m"] = float(np.mean([r["est_err"] for r in kept]))
    return total


def mission_main(args) -> int:
    print("| tier | wind | scored | cross-track mean | cross-track max | altitude RMS "
          "| airspeed RMS | lines: cross-track mean / max | orbits: cross-track mean / max "
          "| estimate: cross-track mean, horizontal error mean |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    winds = list(zip(args.winds[::2], args.winds[1::2], strict=True))
    for _ in range(args.repeats):
        for tier in args.tiers:
            for wind in winds:
                with tempfile.TemporaryDirectory() as tmp:
                    f = fly_mission(Path(tmp), args.mission, wind, tier, args.speedup)
                what = f"{wind[0]:g} m/s from {wind[1]:g} deg" if wind[0] else "calm"
                print(f"| {tier} | {what} | {f['duration_s']:.0f} s "
                      f"| {f['cross_track_mean_m']:.2f} m | {f['cross_track_max_m']:.2f} m "
                      f"| {f['altitude_rms_m']:.2f} m | {f['airspeed_rms_m_s']:.2f} m/s "
                      f"| {f.get('line_cross_track_mean_m', math.nan):.2f} / "
                      f"{f.get('line_cross_track_max_m', math.nan):.2f} m "
                      f"| {f.get('orbit_cross_track_mean_m', math.nan):.2f} / "
                      f"{f.get('orbit_cross_track_max_m', math.nan):.2f} m "
                      f"| {f['estimate_cross_track_mean_m']:.2f} m, "
                      f"{f['estimate_error_mean_m']:.2f} m |", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engaged", type=float, nargs="+", default=[12.0],
                        help="seconds engaged before looking for the leg [vehicle s]")
    parser.add_argument("--legs", nargs="+", default=["turn", "straight"],
                        choices=["turn", "straight", "any"],
                        help="any: stop right after --engaged, wherever the mission is")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--speedup", type=float, default=None,
                        help="simulated per wall second (default 3; --mission 1)")
    parser.add_argument("--stops", nargs="+", default=["kill", "terminate"],
                        choices=["kill", "terminate"])
    parser.add_argument("--mission", type=float, default=0.0, metavar="SECONDS",
                        help="fly the default mission this long and score it (no handoff)")
    parser.add_argument("--winds", type=float, nargs="+", default=[0.0, 0.0, 7.0, 240.0],
                        help="--mission: SIM_WIND_SPD SIM_WIND_DIR pairs")
    parser.add_argument("--tiers", nargs="+", default=["attitude"],
                        choices=["attitude", "guided_targets"])
    args = parser.parse_args(argv)
    if sitl.find_sitl() is None:
        print(sitl.missing_reason(), file=sys.stderr)
        return 2
    if len(args.winds) % 2:
        print("--winds takes SPEED DIRECTION pairs", file=sys.stderr)
        return 2
    if args.speedup is None:
        args.speedup = 1.0 if args.mission else 3.0
    if args.mission:
        return mission_main(args)
    print("| stop | engaged | leg | guided point | bank before | max bank: held (3 s) "
          "| max bank: ArduPlane's own (7 s) | throttle (cruise) | altitude change "
          "| altitude error from 100 m |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for _ in range(args.repeats):
        for engaged_s in args.engaged:
            for leg in args.legs:
                for stop in args.stops:
                    for ahead_s in (30.0, 0.0):
                        with tempfile.TemporaryDirectory() as tmp:
                            f = fly_case(Path(tmp), stop, ahead_s, engaged_s,
                                         None if leg == "any" else leg, args.speedup)
                        point = f"{ahead_s:g} s ahead" if ahead_s else "none"
                        print(f"| {'kill -9' if stop == 'kill' else 'SIGTERM'} | {engaged_s:g} s "
                              f"| {leg} | {point} | {f['bank_before_deg']:.1f} deg "
                              f"| {f['bank_held_max_deg']:.1f} deg "
                              f"| {f['bank_own_max_deg']:.1f} deg "
                              f"| {f['throttle_min']:.0f}-{f['throttle_max']:.0f} % "
                              f"({f['cruise_throttle']:.0f} %) "
                              f"| {f['altitude_change_max_m']:.1f} m "
                              f"| {f['altitude_error_max_m']:.1f} m |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
