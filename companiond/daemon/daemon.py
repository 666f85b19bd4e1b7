"""The onboard daemon: one asyncio TaskGroup around the pure control chain, and the
engagement state machine.

Theory of operation
-------------------
The tasks, each named, all owned by one :class:`asyncio.TaskGroup`::

    telemetry   link samples -> estimator step (per sample), vehicle status; on each
                ATTITUDE sample the control cycle runs right there, in the same task step:
                gates -> guidance -> envelope -> setpoint to the link, and only then the
                setpoint's publication, the watchdog, the failure monitor over the samples
                queued since the last cycle, and garbage collection (the slack)
    deadline    runs the same cycle when no ATTITUDE came for ``cycle_deadline_s``, so a
                lost link is seen in time; WATCHDOG=1 to systemd comes from the cycle, so a
                stuck loop is restarted even when the process is alive
    commands    bus commands (engage, disengage, mission, loiter), validated and answered
    publisher   state, telemetry and health on the bus at 10 Hz (latest wins), each round
                just after a cycle, in its slack, never between a sample and its setpoint
    targets     the guided-targets tier's acknowledged commands, off the control path
    handoff     the attitude tier's guided point and airspeed for ArduPlane's own GUIDED
                once the setpoints stop (:mod:`companiond.daemon.handoff`), off the path
    shutdown    waits for SIGTERM / SIGINT / the stop event, then stands down and unwinds

Latency (the time from an ATTITUDE sample's arrival to its setpoint's ``sendto``): the
cycle is not a separate task woken by the sample, since that hop costs an event-loop round
and whatever else is ready in it. What lies between the two is kept small enough that a
3-5 times slower cold-cache cycle on a busy board still fits: the estimate a cycle reads
is built in scalar math (:func:`companiond.estimation.estimate`, latitude and longitude
only on demand), the link packs the setpoint without a pymavlink message object, and the
tlog records of both packets are written in the event loop's next round
(benchmarks/bench_daemon.py measures it).
Python's collector is the other tail: a full collection of the ~80 000 objects numpy,
scipy, pymavlink and zenoh leave behind takes 60-120 ms on this machine. With
``manage_gc`` (``companiond run``), :class:`~companiond.daemon.gc_control.SlackCollector`
collects once at start-up,
freezes the survivors (``gc.freeze``) and runs the young collections after a setpoint has
left instead of at an arbitrary allocation inside a cycle.

The control chain itself (:mod:`companiond.stack`) is pure and is the same one the
closed-loop proofs and ``replay`` run. Time: the vehicle's clock (``time_s`` of samples)
paces the control loop and the estimator; the injected monotonic clock measures heartbeat
age and the latency from a sample's arrival to its setpoint being written to the link.

Engagement (:mod:`companiond.safety`): the companion commands only while the vehicle is
armed in GUIDED and the operator engaged it (bus ``engage`` or ``autostart`` on entering
GUIDED). Every stand-down is logged with its reason, published, and, if the guided-targets
tier was in use (whose targets never time out in ArduPlane), followed by a mode change to
the configured safe mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companiond.bus import Bus
from companiond.config import DaemonConfig
from companiond.core.navigation import NavState
from companiond.core.samples import (
    Attitude,
    GlobalPosition,
    Heartbeat,
    LinkEvent,
    StatusText,
    VfrHud,
)
from companiond.core.setpoints import AttitudeSetpoint, GuidedTargets
from companiond.daemon.gains import DESIGN_AIRSPEED_M_S, design_gains_isolated
from companiond.daemon.gc_control import SlackCollector
from companiond.daemon.handoff import (
    HandoffOrder,
    HandoffParams,
    handoff_point,
    smoothed_airspeed,
    speed_due,
)
from companiond.daemon.latency import LatencyStats
from companiond.daemon.logs import finite_json
from companiond.daemon.monitoring import MonitorHook
from companiond.daemon.separation import SeparationMonitor
from companiond.daemon.tlogs import rotate_tlogs, tlog_path
from companiond.notify import Notifier, watchdog_interval_s
from companiond.safety import (
    Engagement,
    EngagementEvent,
    VehicleStatus,
    apply_envelope,
    engage_refusal,
    stand_down_reason,
    transition,
)
from companiond.stack import (
    ControlGains,
    EkfParams,
    EstimatorState,
    GuidanceGains,
    GuidanceOutput,
    Home,
    Mission,
    MissionError,
    MissionLimits,
    MissionPlan,
    NavEstimate,
    NavFrame,
    StackState,
    command_loiter,
    default_mission,
    estimate,
    estimator_step,
    gains_from_airframe,
    guidance_step,
    initial_state,
    load_airframe,
    load_mission,
    mission_from_dict,
    nav_frame,
    plan_mission,
    start_plan,
    validate_mission,
)
from companiond.stack import nav_from_estimate as stack_nav_from_estimate
from hal import commands as cmds
from hal.links import LinkConfig, open_link

__all__ = ["LATENCY_WINDOW", "Daemon", "DaemonEvent", "requested_streams", "run_daemon"]

log = logging.getLogger("companiond.daemon")

#: Waiting for the vehicle's first heartbeat before reporting "still waiting" again [s].
VEHICLE_WAIT_S = 10.0
#: A bus publication round: 10 Hz is what a ground display needs, and cheap.
PUBLISH_PERIOD_S = 0.1
#: Time allowed for the stand-down mode change at shutdown (SIGTERM must finish in 2 s).
SHUTDOWN_COMMAND_TIMEOUT_S = 0.8
#: Guided-targets tier: resend a target when it moved by this much, or after this long.
TARGET_COURSE_STEP_RAD = math.radians(3.0)
TARGET_ALTITUDE_STEP_M = 2.0
TARGET_AIRSPEED_STEP_M_S = 0.5
TARGET_REFRESH_S = 2.0
#: Cycles in the published latency percentiles (the last 20 s at 25 Hz).
LATENCY_WINDOW = 500
#: The vehicle's HEARTBEAT rate asked for. ArduPlane sends a HEARTBEAT on every link at a
#: mode change (docs/arduplane.md); at 5 Hz a lost one still shows the new mode within
#: 0.2 s, and the link-loss watchdog gets a finer grain, for 105 bytes/s.
MODE_HEARTBEAT_HZ = 5.0
#: Waiting for the handoff's COMMAND_ACK [s]: one try, the next point follows in 0.5 s.
HANDOFF_COMMAND_TIMEOUT_S = 0.5


#: Streams asked of the vehicle {message: Hz}; the link caps them at ArduPilot's limit.
def requested_streams(config: DaemonConfig) -> dict[str, float]:
    rate = config.control.rate_hz
    return {
        "ATTITUDE": rate, "SCALED_IMU": max(rate, config.vehicle.stream_rate_hz),
        "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "VFR_HUD": 10.0,
        "SCALED_PRESSURE": 10.0, "WIND": 2.0, "EKF_STATUS_REPORT": 2.0, "SYS_STATUS": 1.0,
        "HEARTBEAT": MODE_HEARTBEAT_HZ,
        # the monitor judges the outputs against the autopilot's demands, and the motion
        # against the outputs, at the IMU's rate
        "SERVO_OUTPUT_RAW": rate if config.monitor.enabled else 10.0,
        "NAV_CONTROLLER_OUTPUT": rate if config.monitor.enabled else 5.0,
    }


@dataclass(frozen=True, slots=True)
class DaemonEvent:
    """One engagement transition (or a notable link event), with its reason."""

    time_s: float  # vehicle time [s]
    monotonic_s: float  # the daemon's monotonic clock [s]
    kind: str  # "transition" | "link" | "command" | "reboot"
    old: str
    new: str
    reason: str
    unix_s: float = 0.0  # wall clock, to find the event in the tlog (stamped in Unix time) [s]

    def as_dict(self) -> dict[str, Any]:
        return {"time_s": self.time_s, "unix_s": self.unix_s, "kind": self.kind,
                "from": self.old, "to": self.new, "reason": self.reason}


@dataclass
class _Vehicle:
    """What the daemon knows of the vehicle (mutated by the telemetry task only)."""

    heartbeat_rx_s: float | None = None
    mode: str = "UNKNOWN"
    armed: bool = False
    time_s: float = 0.0
    home: Home | None = None
    airspeed_m_s: float | None = None  # latest VFR_HUD airspeed [m/s]; None: no pitot reading
    statustext: deque = field(default_factory=lambda: deque(maxlen=20))


class Daemon:
    """The onboard daemon around an open link (and optionally an open bus).

    The class records state between the pure steps; all decisions are in the pure
    functions of :mod:`companiond.safety`, :mod:`companiond.stack` and the estimator.

    Parameters
    ----------
    config : validated :class:`~companiond.config.DaemonConfig`.
    link : an open :class:`hal.ports.VehicleLink` (the daemon does not own it).
    bus : an open :class:`companiond.bus.Bus` or None.
    clock : the monotonic clock the link uses too [s].
    on_cycle : called with each cycle's record (the demo scores the flight with it), after
        the setpoint was sent.
    manage_gc : run Python's garbage collector in the control loop's slack while running
        (:class:`SlackCollector`; process-wide, so ``companiond run`` sets it, not tests).
    control_gains : the outer loops' gains; None designs them here, from the airframe at
        :data:`DESIGN_AIRSPEED_M_S` (``companiond run`` has them designed in a child
        process, :func:`design_gains_isolated`, to keep the trim's solver out of memory).
    """

    def __init__(self, config: DaemonConfig, link, *, bus=None, notifier: Notifier | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_cycle: Callable[[dict[str, Any]], None] | None = None,
                 mission: Mission | None = None, manage_gc: bool = False,
                 control_gains: ControlGains | None = None) -> None:
        self.config = config
        self.link = link
        self.bus = bus
        self.notifier = notifier or Notifier({})
        self.clock = clock
        self.on_cycle = on_cycle
        self.airframe = load_airframe(config.vehicle.airframe)
        self.control_gains: ControlGains = control_gains or gains_from_airframe(
            self.airframe, DESIGN_AIRSPEED_M_S)
        self.guidance_gains = GuidanceGains()
        self.ekf_params = EkfParams(mag_declination_rad=config.estimator.mag_declination_rad)
        self.mission_limits = MissionLimits(
            min_altitude_m=max(config.limits.min_altitude_m, 1.0),
            max_altitude_m=config.limits.max_altitude_m,
            min_airspeed_m_s=config.limits.min_airspeed_m_s,
            max_airspeed_m_s=config.limits.max_airspeed_m_s,
            bank_limit_rad=min(math.radians(config.limits.max_bank_deg) * 0.75,
                               self.control_gains.bank_limit_rad * 0.75),
            wind_speed_m_s=8.0,
        )
        self.estimator: EstimatorState = initial_state()
        self.vehicle = _Vehicle()
        self.engagement = Engagement.DISCONNECTED
        self.events: list[DaemonEvent] = []
        self.mission: Mission | None = mission
        self.plan: MissionPlan | None = None
        self.stack: StackState | None = None
        self.last_setpoint: AttitudeSetpoint | None = None
        self.last_output: GuidanceOutput | None = None
        #: guided targets sent and not yet cleared by a mode change (they never time out)
        self.targets_outstanding = False
        self.setpoints_sent = 0
        self.last_wind_ne = (math.nan, math.nan)  # the estimate the last cycle used [m/s]
        #: sample received -> setpoint written [s]: the last LATENCY_RING and the whole run
        self.latency = LatencyStats()
        self.cycles = 0
        self.ready_sent = False
        self.gc = SlackCollector() if manage_gc else None
        #: the failure monitor, fed in the cycles' slack (companiond.daemon.monitoring)
        self.monitor = MonitorHook(config.monitor, self.airframe) if config.monitor.enabled \
            else None
        self._trigger_rx_s: float | None = None  # the ATTITUDE waiting for its cycle
        self._last_trigger_vehicle_s = -math.inf
        self._in_cycle = False
        self._last_cycle_loop_s = -math.inf  # event-loop clock of the last cycle's end [s]
        self._cycle_done = asyncio.Event()
        self._record: dict[str, Any] | None = None  # the last cycle's, for on_cycle
        self._frames: dict[tuple, NavFrame] = {}  # (EKF origin, home) -> its NavFrame
        self._last_cycle_vehicle_s: float | None = None
        self._last_watchdog_s = -math.inf
        self._watchdog_period_s = watchdog_interval_s()
        self._targets_slot: asyncio.Queue = asyncio.Queue(maxsize=1)
        self.handoff = HandoffParams(ahead_s=config.control.handoff_ahead_s)
        self._handoff_slot: asyncio.Queue = asyncio.Queue(maxsize=1)  # latest wins
        self._handoff_due_s = -math.inf  # vehicle time of the next guided point [s]
        self._engagements = 0  # a new engagement starts the speed memory afresh
        self._speed_sent: tuple[int, float | None] = (0, None)  # (engagement, DO_CHANGE_SPEED)
        self._handoff_airspeed: float | None = None  # the smoothed VFR_HUD airspeed [m/s]
        self.last_nav: NavState | None = None  # the last cycle's, for the handoff
        self._stop = asyncio.Event()
        self._autostart_pending = False
        self._autostart_refusal: str | None = None
        self._watchdog_start_s: float | None = None  # the first heartbeat read [s]
        self.exit_reason = ""
        #: neighbours' predicted closest approaches on the mesh (fleet.separation_m > 0)
        self.separation = SeparationMonitor(config.vehicle.name, config.fleet.separation_m,
                                            config.fleet.separation_horizon_s) \
            if config.fleet.separation_m > 0 else None

    # ---------------------------------------------------------------- the pure-ish steps

    def _frame(self, est: NavEstimate, home: Home) -> NavFrame:
        """The :class:`~companiond.stack.NavFrame` of ``est``'s EKF origin and ``home``, made
        once per pair (the origin changes only when the EKF (re)initialises). Only for an
        initialised estimator (a NaN origin is never equal to itself)."""
        state = est.state
        key = (state.ref_lat_deg, state.ref_lon_deg, state.ref_alt_m, home)
        frame = self._frames.get(key)
        if frame is None:
            if len(self._frames) >= 4:  # a few re-initialisations: forget the old origins
                self._frames.clear()
            frame = self._frames[key] = nav_frame(key[:3], home)
        return frame

    def _about_vehicle_home(self, est: NavEstimate) -> tuple[float, float, float] | None:
        """``est``'s position about the vehicle's home [m, NED], or None (no home yet, or
        no usable position)."""
        home = self.vehicle.home
        p_ned = est.p_ned.tolist()
        if home is None or not math.isfinite(sum(p_ned)):
            return None
        return self._frame(est, home).about_home(p_ned)

    def status(self, now_s: float, est: NavEstimate | None = None) -> VehicleStatus:
        """The gates' view of the vehicle and of an estimate (or the current one), now."""
        est = estimate(self.estimator) if est is None else est
        return self._status(now_s, est, self._about_vehicle_home(est))

    def _status(self, now_s: float, est: NavEstimate, p_home) -> VehicleStatus:
        """:meth:`status` of ``est`` whose position about the vehicle's home is ``p_home``
        [m, NED] (None: unknown)."""
        hb_age = math.inf if self.vehicle.heartbeat_rx_s is None else now_s - self.vehicle.heartbeat_rx_s
        height = math.nan
        distance = math.nan
        if p_home is not None:
            # height as ArduPilot means it (and as nav_from_estimate flies it): alt - home alt
            height = est.alt_m - self.vehicle.home.alt_amsl_m
            distance = math.hypot(p_home[0], p_home[1])
        return VehicleStatus(
            heartbeat_age_s=hb_age, armed=self.vehicle.armed, mode=self.vehicle.mode,
            ekf_health=est.health.value, ekf_reason=est.reason,
            airspeed_m_s=float(est.airspeed_m_s), height_above_home_m=height,
            distance_from_home_m=distance,
        )

    def _transition(self, event: EngagementEvent, reason: str, kind: str = "transition") -> None:
        old = self.engagement
        self.engagement = transition(old, event)
        record = DaemonEvent(self.vehicle.time_s, self.clock(), kind, old.value,
                             self.engagement.value, reason, time.time())
        self.events.append(record)
        level = logging.WARNING if event in (EngagementEvent.STAND_DOWN,
                                             EngagementEvent.LINK_LOST) else logging.INFO
        log.log(level, f"{old.value} -> {self.engagement.value}: {reason}",
                extra={"fields": record.as_dict()})
        if self.bus is not None:
            self.bus.publish("event", record.as_dict())
        if old is Engagement.ENGAGED and self.engagement is not Engagement.ENGAGED:
            final = self._final_handoff()
            if final is not None:
                self._offer_handoff(final)
            self.last_setpoint = None
            self._clear_targets_if_needed()

    def _clear_targets_if_needed(self) -> None:
        """Guided targets never time out (ARDUPLANE.md): while they are outstanding and the
        vehicle is still in GUIDED, put it in the safe mode. A mode change by the pilot
        has cleared them already (and must not be overridden); over a lost link the mode
        change waits for the link to come back (:meth:`_on_heartbeat`)."""
        if not self.targets_outstanding or self.engagement is Engagement.ENGAGED:
            return
        if self.vehicle.mode != "GUIDED":
            self.targets_outstanding = False
            return
        if self.engagement is Engagement.DISCONNECTED:
            return
        log.warning(f"guided targets outstanding: commanding {self.config.control.safe_mode}")
        self._queue_target(("mode", self.config.control.safe_mode))

    def engage(self, reason: str) -> str | None:
        """Engage if allowed now; the refusal reason otherwise."""
        return self._engage(reason, estimate(self.estimator))

    def _engage(self, reason: str, est: NavEstimate) -> str | None:
        """:meth:`engage` on this cycle's estimate ``est`` (computed once per cycle)."""
        if self.engagement is Engagement.ENGAGED:
            return None
        refusal = engage_refusal(self._status(self.clock(), est, self._about_vehicle_home(est)),
                                 self.config.vehicle.heartbeat_timeout_s)
        if refusal is None and self.engagement is Engagement.DISCONNECTED:
            refusal = "link is down"
        problem = getattr(self.link.statistics(), "problem", "") if refusal else ""
        if problem:  # e.g. the vehicle's packets fail their signature check
            refusal = f"{refusal} ({problem})"
        if refusal is None and est.health.value not in ("OK", "DEGRADED"):
            refusal = f"estimator not ready: {est.reason}"
        if refusal is None and self.monitor is not None:
            refusal = self.monitor.refusal
        if refusal is None:
            refusal = self._ensure_plan(est)
        if refusal is not None:
            return refusal
        nav = self._nav(est)
        if nav is None:
            return "no usable estimate yet"
        self.stack = StackState(start_plan(self.plan, nav.p_ned, nav.course))
        self._last_cycle_vehicle_s = None
        self._handoff_due_s = -math.inf
        self._handoff_airspeed = None
        self._engagements += 1
        self._transition(EngagementEvent.ENGAGE, reason)
        return None

    def _ensure_plan(self, est: NavEstimate) -> str | None:
        if self.plan is not None:
            return None
        if self.vehicle.home is None:
            return "home position not known yet"
        try:
            if self.mission is None:
                if self.config.control.mission_file:
                    self.mission = load_mission(self.config.control.mission_file)
                else:
                    home = self.vehicle.home
                    nav = self._nav_about(est, home)
                    if nav is None:
                        return "no usable estimate to lay the default mission out from"
                    self.mission = default_mission(home, nav.p_ned[:2], nav.course)
            validate_mission(self.mission, self.mission_limits)
            self.plan = plan_mission(self.mission, self.mission_limits)
        except MissionError as exc:
            return f"mission rejected: {exc}"
        return None

    def _nav(self, est: NavEstimate | None = None) -> NavState | None:
        """Guidance's view of ``est`` (or of the current estimate) in the mission's frame,
        with the pitot's airspeed; None without a plan or a usable estimate."""
        if self.plan is None:
            return None
        est = estimate(self.estimator) if est is None else est
        return self._nav_about(est, self.plan.mission.home, self._measured_airspeed())

    def _nav_about(self, est: NavEstimate, home: Home,
                   measured_airspeed_m_s: float | None = None) -> NavState | None:
        """:func:`~companiond.stack.nav_from_estimate` of ``est`` about ``home``."""
        if not np.isfinite(est.p_ned).all():
            return None
        return stack_nav_from_estimate(est, self._frame(est, home), measured_airspeed_m_s)

    def _measured_airspeed(self) -> float | None:
        """The pitot's reading for the outer loops, unless the EKF has found the pitot dead."""
        if self.estimator.pitot_dead or not self.ekf_params.fuse_airspeed:
            return None
        return self.vehicle.airspeed_m_s

    # ---------------------------------------------------------------- telemetry

    def on_sample(self, sample) -> None:
        """Fold one telemetry sample into the daemon's state (no I/O): the vehicle's status
        from the types that carry it, then the estimator (which ignores what it does not
        use)."""
        if self.monitor is not None:
            self.monitor.push(sample)  # judged in the slack, after this cycle's setpoint
        kind = type(sample)
        if kind is Heartbeat:
            self._on_heartbeat(sample)
            return
        if kind is LinkEvent:
            if sample.kind == "reboot":
                self.events.append(DaemonEvent(sample.time_s, self.clock(), "reboot", "", "",
                                               sample.detail, time.time()))
                log.warning(f"vehicle rebooted: {sample.detail}")
                # the vehicle's clock restarted: the filter re-initialises on the new one
                self.estimator = estimator_step(self.estimator, sample, self.ekf_params)
            return
        if kind is StatusText:
            self.vehicle.statustext.append(sample.text)
            log.info(f"vehicle: {sample.text}", extra={"fields": {"severity": sample.severity}})
            return
        if kind is VfrHud and math.isfinite(sample.airspeed_m_s):
            self.vehicle.airspeed_m_s = float(sample.airspeed_m_s)
        elif kind is GlobalPosition and self.vehicle.home is None and math.isfinite(sample.alt_m):
            # Home altitude from ArduPilot's own relative altitude; the horizontal origin is
            # where the aircraft was first seen (the default mission is drawn around it).
            self.vehicle.home = Home(sample.lat_deg, sample.lon_deg,
                                     sample.alt_m - sample.relative_alt_m)
        t = sample.time_s
        if math.isfinite(t):
            self.vehicle.time_s = t if kind is Attitude else max(self.vehicle.time_s, t)
        self.estimator = estimator_step(self.estimator, sample, self.ekf_params)
        if kind is Attitude:
            self._trigger_rx_s = sample.received_s

    def _on_heartbeat(self, hb) -> None:
        # The heartbeat watchdog starts with the first heartbeat the daemon reads: samples
        # the link queued before (while the gains were designed) arrived that long ago, and
        # would read as a link silent since then.
        if self._watchdog_start_s is None:
            self._watchdog_start_s = self.clock()
        self.vehicle.heartbeat_rx_s = max(hb.received_s, self._watchdog_start_s)
        entered_guided = hb.mode_name == "GUIDED" and self.vehicle.mode != "GUIDED"
        armed_now = hb.armed and not self.vehicle.armed
        self.vehicle.mode = hb.mode_name
        self.vehicle.armed = hb.armed
        if hb.mode_name != "GUIDED":
            self.targets_outstanding = False  # every mode change clears the guided targets
        # A heartbeat older than the timeout (a backlog read after the daemon was held up)
        # does not bring the link back: the first fresh one does. Otherwise each queued
        # heartbeat would bring it up and the next cycle would lose it again.
        stale = self.clock() - self.vehicle.heartbeat_rx_s > self.config.vehicle.heartbeat_timeout_s
        if self.engagement is Engagement.DISCONNECTED and not stale:
            self._transition(EngagementEvent.LINK_UP, "vehicle heartbeat", kind="link")
            if not self.ready_sent:
                self.notifier.ready(f"vehicle {hb.system_id} in {hb.mode_name}")
                self.ready_sent = True
            self._clear_targets_if_needed()
        if self.config.control.autostart and (entered_guided or armed_now):
            # Armed in GUIDED (the pilot's choice, seen as an edge): engage as soon as the
            # gates allow. Not again after a stand-down until the pilot re-enters GUIDED.
            self._autostart_pending = True
        if not (hb.armed and hb.mode_name == "GUIDED"):
            self._autostart_pending = False

    # ---------------------------------------------------------------- one control cycle

    def cycle(self, now_s: float) -> AttitudeSetpoint | None:
        """Gates, guidance, envelope: the setpoint to send this cycle, or None."""
        self.cycles += 1
        timeout = self.config.vehicle.heartbeat_timeout_s
        # Once per cycle, the gates and guidance see the same estimate
        est = estimate(self.estimator)
        status = self._status(now_s, est, self._about_vehicle_home(est))
        if self.engagement is not Engagement.DISCONNECTED and status.heartbeat_age_s > timeout:
            self._transition(EngagementEvent.LINK_LOST,
                             f"no vehicle heartbeat for {status.heartbeat_age_s:.1f} s", kind="link")
            return None
        if self._autostart_pending and self.engagement is Engagement.STANDBY:
            refusal = self._engage("autostart: vehicle armed in GUIDED", est)
            if refusal is None:
                self._autostart_pending = False
            elif refusal != self._autostart_refusal:
                log.info(f"autostart waiting: {refusal}")
            self._autostart_refusal = refusal
        if self.engagement is not Engagement.ENGAGED:
            return None
        reason = stand_down_reason(status, self.config.limits, timeout)
        nav = self._nav(est)
        if reason is None and nav is None:
            reason = "estimate not usable"
        if reason is not None:
            self._transition(EngagementEvent.STAND_DOWN, reason)
            return None
        dt = 1.0 / self.config.control.rate_hz
        if self._last_cycle_vehicle_s is not None and nav.time_s > self._last_cycle_vehicle_s:
            dt = min(nav.time_s - self._last_cycle_vehicle_s, 0.5)
        self._last_cycle_vehicle_s = nav.time_s
        try:
            self.stack, output = guidance_step(self.stack, nav, self.plan, self.guidance_gains,
                                               self.control_gains, dt)
        except (ValueError, ArithmeticError) as exc:
            self._transition(EngagementEvent.STAND_DOWN, f"guidance failed: {exc}")
            return None
        prev_dt = dt if self.last_setpoint is not None else 0.0
        result = apply_envelope(output.setpoint, self.last_setpoint, self.config.limits, prev_dt)
        if result.stand_down is not None:
            self._transition(EngagementEvent.STAND_DOWN, result.stand_down)
            return None
        self.last_output = output
        self.last_setpoint = result.setpoint
        self.last_nav = nav
        self.last_wind_ne = tuple(est.wind_ne.tolist())
        if self.on_cycle is not None:  # handed over after the setpoint left (_control)
            self._record = {"time_s": nav.time_s, "p_ned": nav.p_ned, "output": output,
                            "setpoint": result.setpoint,
                            "waypoint": self.stack.manager.waypoint_index,
                            "mode": self.stack.manager.mode.value, "clipped": result.clipped}
        return result.setpoint

    # ---------------------------------------------------------------- guided-targets tier

    def _queue_target(self, item) -> None:
        with contextlib.suppress(asyncio.QueueEmpty):
            self._targets_slot.get_nowait()  # latest wins
        self._targets_slot.put_nowait(item)

    async def _send(self, setpoint: AttitudeSetpoint, trigger_rx_s: float | None) -> None:
        if self.config.control.setpoint_tier == "attitude":
            await self.link.send(setpoint)
        else:
            command = self.last_output.command
            self.targets_outstanding = True
            self._queue_target(("targets", command))
        self.setpoints_sent += 1
        if trigger_rx_s is not None:
            self.latency.append(self.clock() - trigger_rx_s)
        if self.monitor is not None and self.config.control.setpoint_tier == "attitude":
            self.monitor.push(setpoint)  # the throttle follows its thrust from now on

    async def _targets_task(self) -> None:
        last: dict[str, tuple[float, float]] = {}  # name -> (value, sent at)
        while True:
            kind, value = await self._targets_slot.get()
            try:
                if kind == "mode":
                    ack = await self.link.command(cmds.set_mode(value))
                    log.warning(f"stand-down mode {value}: result {ack.result}",
                                extra={"fields": {"mode": value, "result": ack.result}})
                    self.events.append(DaemonEvent(self.vehicle.time_s, self.clock(), "command",
                                                   "", value, f"safe mode {value}: result "
                                                   f"{ack.result}", time.time()))
                    if ack.result == 0:
                        self.targets_outstanding = False
                    last.clear()
                    continue
                if self.engagement is not Engagement.ENGAGED:
                    continue  # stood down while this target waited: never send it
                now = self.clock()
                # ArduPlane bounds the bank of GUIDED_CHANGE_HEADING by param3 (atan(a/g)),
                # 0.3 deg when it is 0: the limits' bank, or the aircraft flies straight on
                targets = GuidedTargets.from_command(
                    value.course_rad, value.altitude_m, value.airspeed_m_s,
                    math.radians(self.config.limits.max_bank_deg))
                wanted = {"course": targets.heading_rad, "altitude": targets.altitude_m,
                          "airspeed": targets.airspeed_m_s}
                steps = {"course": TARGET_COURSE_STEP_RAD, "altitude": TARGET_ALTITUDE_STEP_M,
                         "airspeed": TARGET_AIRSPEED_STEP_M_S}
                for name, target in wanted.items():
                    old = last.get(name)
                    if old is not None and abs(target - old[0]) < steps[name] \
                            and now - old[1] < TARGET_REFRESH_S:
                        continue
                    if name == "course":
                        cmd = cmds.change_heading(
                            target, kind="course",
                            lateral_accel_m_s2=targets.lateral_accel_limit_m_s2)
                    elif name == "altitude":
                        cmd = cmds.change_altitude(target, relative=True)
                    else:
                        cmd = cmds.do_change_speed(target)
                    await self.link.command(cmd)
                    last[name] = (target, now)
            except TimeoutError as exc:
                log.warning(f"guided target not acknowledged: {exc}")

    # ---------------------------------------------------------------- bus side

    def handle_command(self, name: str, payload: dict[str, Any]) -> tuple[bool, str, dict]:
        """Validate and apply one operator command; never half-applied."""
        if name == "engage":
            refusal = self.engage(f"operator: {payload.get('reason', 'engage command')}")
            return refusal is None, refusal or "", {"state": self.engagement.value}
        if name == "disengage":
            if self.engagement is Engagement.ENGAGED:
                self._transition(EngagementEvent.DISENGAGE, "operator: disengage command")
            return True, "", {"state": self.engagement.value}
        if name == "mission":
            try:
                mission = mission_from_dict(payload, source="bus mission")
                validate_mission(mission, self.mission_limits)
                plan = plan_mission(mission, self.mission_limits)
            except MissionError as exc:
                return False, str(exc), {}
            self.mission, self.plan = mission, plan
            nav = self._nav()
            if self.engagement is Engagement.ENGAGED and nav is not None:
                self.stack = StackState(start_plan(plan, nav.p_ned, nav.course), self.stack.controller)
            return True, "", {"waypoints": len(mission.waypoints)}
        if name == "loiter":
            if self.engagement is not Engagement.ENGAGED or self.stack is None:
                return False, f"not engaged ({self.engagement.value})", {}
            radius = payload.get("radius_m", 120.0)
            direction = payload.get("direction", 1)
            if isinstance(radius, bool) or not isinstance(radius, int | float) \
                    or not 30.0 <= radius <= 2000.0:
                return False, "radius_m must be a number in 30..2000", {}
            if isinstance(direction, bool) or direction not in (1, -1):
                return False, "direction must be 1 (clockwise) or -1", {}
            nav = self._nav()
            if nav is None:
                return False, "no usable estimate to loiter from", {}
            manager = command_loiter(self.stack.manager, nav.p_ned, nav.course, float(radius),
                                     int(direction), None, nav.airspeed)
            self.stack = StackState(manager, self.stack.controller)
            return True, "", {"radius_m": radius}
        return False, f"unknown command {name!r}", {}

    async def _commands_task(self) -> None:
        while True:
            command = await self.bus.next_command()
            try:
                ok, reason, extra = self.handle_command(command.name, command.payload)
            except Exception as exc:  # a bug must not take the control loop with it
                log.exception("command failed")
                ok, reason, extra = False, f"internal error: {exc}", {}
            command.reply(ok, reason, extra)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """The bus publications, now."""
        est = estimate(self.estimator)
        lat = self.latency.recent(LATENCY_WINDOW)  # what the last 20 s were like
        p50, p99, top = np.quantile(lat, [0.5, 0.99, 1.0]) * 1e3 if lat.size else [math.nan] * 3
        run50, run99 = (q * 1e3 for q in self.latency.quantiles((0.5, 0.99)))
        stats = self.link.statistics()
        return {
            "state": {"time_s": est.time_s, "lat_deg": est.lat_deg, "lon_deg": est.lon_deg,
                      "alt_m": est.alt_m, "v_ned": est.v_ned, "phi": est.phi, "theta": est.theta,
                      "psi": est.psi, "wind_ne": est.wind_ne, "airspeed_m_s": est.airspeed_m_s,
                      "health": est.health.value},
            "telemetry": {"mode": self.vehicle.mode, "armed": self.vehicle.armed,
                          "heartbeat_age_s": stats.heartbeat_age_s,
                          "packets_lost": stats.packets_lost, "bad_crc": stats.bad_crc,
                          "messages_per_s": stats.messages_per_s},
            "health": {"engagement": self.engagement.value, "estimator": est.health.value,
                       "estimator_reason": est.reason,
                       "link": getattr(stats, "problem", "") or None,
                       "signature_rejected": getattr(stats, "signature_rejected", 0),
                       "last_event": self.events[-1].as_dict() if self.events else None},
            "latency": {"cycles": self.cycles, "setpoints": self.setpoints_sent,
                        "window": int(lat.size), "p50_ms": float(p50), "p99_ms": float(p99),
                        "max_ms": float(top), "run_p50_ms": run50, "run_p99_ms": run99,
                        "run_max_ms": self.latency.max_s * 1e3},
        }

    async def _publisher_task(self) -> None:
        loop = asyncio.get_running_loop()
        due_s = loop.time()
        while True:
            due_s = max(due_s + PUBLISH_PERIOD_S, loop.time() - PUBLISH_PERIOD_S)  # no bursts
            await asyncio.sleep(due_s - loop.time())
            # In the slack right after the next cycle (at most a deadline away: a cycle
            # runs at least that often), so the ~1 ms of encoding and zenoh puts never
            # lies between an ATTITUDE's arrival and its setpoint.
            self._cycle_done.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.config.control.cycle_deadline_s):
                    await self._cycle_done.wait()
            snapshot = self.snapshot()
            if self.separation is not None:
                await self._separation_round(snapshot, loop.time())
            for name, payload in snapshot.items():
                self.bus.publish(name, finite_json(payload))

    async def _separation_round(self, snapshot: dict[str, dict[str, Any]], now_s: float) -> None:
        """The neighbours' separation into the health publication; one STATUSTEXT (and a
        log line) when an alert starts (:mod:`companiond.daemon.separation`)."""
        alerts, new = self.separation.check(snapshot["state"], self.bus.neighbours, now_s)
        snapshot["health"]["separation"] = [a.as_dict() for a in alerts]
        for alert in new:
            log.warning(f"separation: {alert.text(self.config.vehicle.name)}",
                        extra={"fields": alert.as_dict()})
            await self.link.send(alert.statustext(self.config.vehicle.name))

    # ---------------------------------------------------------------- the tasks

    async def _telemetry_task(self) -> None:
        period = 1.0 / self.config.control.rate_hz
        async for sample in self.link.samples():
            self.on_sample(sample)
            rx = self._trigger_rx_s
            if rx is None:
                continue
            self._trigger_rx_s = None
            if self.vehicle.time_s - self._last_trigger_vehicle_s < 0.8 * period:
                continue  # telemetry faster than the control rate: skip this one
            if self._in_cycle:
                continue  # the deadline's cycle is (stuck) in its I/O: never two at once
            self._last_trigger_vehicle_s = self.vehicle.time_s
            # The cycle answers this ATTITUDE here, before the rest of the burst is folded
            # in, without a hop through the event loop to another task.
            await self._control(rx)

    async def _deadline_task(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = self.config.control.cycle_deadline_s
        while True:
            wait = self._last_cycle_loop_s + deadline - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
                continue
            if self._in_cycle:  # a cycle is stuck in its I/O: no second one, no watchdog
                await asyncio.sleep(deadline)
                continue
            # no telemetry: run the gates anyway, so a lost link is seen in time
            await self._control(None)

    async def _control(self, trigger_rx_s: float | None) -> None:
        """One control cycle: the setpoint first, then what may wait (the slack)."""
        self._in_cycle = True
        try:
            setpoint = self.cycle(self.clock())
            if setpoint is not None:
                await self._send(setpoint, trigger_rx_s)
        finally:
            self._in_cycle = False
            self._last_cycle_loop_s = asyncio.get_running_loop().time()
        if setpoint is not None:
            if self.bus is not None:
                self.bus.publish("setpoint", {"time_s": self.vehicle.time_s,
                                              "roll_rad": setpoint.roll_rad,
                                              "pitch_rad": setpoint.pitch_rad,
                                              "thrust": setpoint.thrust})
            if self._record is not None:
                record, self._record = self._record, None
                self.on_cycle(record)
        now = self.clock()
        if self._watchdog_period_s is not None and now - self._last_watchdog_s \
                >= self._watchdog_period_s:
            self.notifier.watchdog()
            self._last_watchdog_s = now
        if self.monitor is not None:
            await self._monitor_slack()
        if setpoint is not None:
            self._handoff_step()
        if self.gc is not None:
            self.gc.collect()
        self._cycle_done.set()

    async def _monitor_slack(self) -> None:
        """The failure monitor over the samples queued since the last cycle; each verdict
        logged, published, sent to the ground station, and acted on (docs/monitor.md)."""
        for verdict in self.monitor.drain():
            doc = verdict.as_dict()
            log.warning(f"monitor: {verdict.name}: {verdict.evidence}", extra={"fields": doc})
            if self.bus is not None:
                self.bus.publish("monitor", finite_json(doc))
            try:
                await self.link.send(cmds.statustext(verdict.statustext()))
            except Exception as exc:  # a link down now must not take the cycle with it
                log.warning(f"monitor STATUSTEXT not sent: {exc}")
            if self.monitor.stands_down and self.engagement is Engagement.ENGAGED:
                self._transition(EngagementEvent.STAND_DOWN, f"monitor: {verdict.name}")

    # ---------------------------------------------------------------- the handoff

    def _handoff_wanted(self) -> bool:
        return (self.handoff.enabled and self.config.control.setpoint_tier == "attitude"
                and self.last_nav is not None and self.last_setpoint is not None
                and self.last_output is not None)

    def _handoff_now(self, final: bool) -> HandoffOrder | None:
        """The guided point and airspeed for ArduPlane's own GUIDED if the setpoint just
        sent is the last one (:mod:`companiond.daemon.handoff`). The airspeed is the
        aircraft's own reading (VFR_HUD, smoothed), the speed its TECS compares against: a
        DO_CHANGE_SPEED to it leaves TECS no speed error to correct at the handoff
        (measured: 22 m/s commanded while ArduPlane read 21.1 m/s gave a 69 % throttle step
        and a 3.5 m dive)."""
        nav = self.last_nav
        command = self.last_output.command
        point = handoff_point(nav, self.last_setpoint.roll_rad, command, self.plan.mission.home,
                              self.handoff)
        airspeed = self._handoff_airspeed
        if airspeed is None:
            airspeed = command.airspeed_m_s
        if not (point.finite and math.isfinite(airspeed)):
            return None
        return HandoffOrder(self._engagements, point, float(airspeed), final)

    def _handoff_step(self) -> None:
        """In a cycle's slack: the handoff order for this setpoint, every ``period_s`` of
        vehicle time (latest wins)."""
        if not self._handoff_wanted() or self.last_nav.time_s < self._handoff_due_s:
            return
        reading = self.vehicle.airspeed_m_s
        if reading is not None and math.isfinite(reading):
            self._handoff_airspeed = smoothed_airspeed(self._handoff_airspeed, reading,
                                                       self.handoff.period_s, self.handoff)
        self._handoff_due_s = self.last_nav.time_s + self.handoff.period_s
        order = self._handoff_now(final=False)
        if order is not None:
            self._offer_handoff(order)

    def _offer_handoff(self, order: HandoffOrder) -> None:
        with contextlib.suppress(asyncio.QueueEmpty):
            self._handoff_slot.get_nowait()  # latest wins
        self._handoff_slot.put_nowait(order)

    def _final_handoff(self) -> HandoffOrder | None:
        """At a stand-down with the vehicle still in GUIDED and the link up: the order of
        the last setpoint sent, exact where the periodic one is up to ``period_s`` old.
        None after a mode change (the pilot's mode owns the aircraft, nothing is sent) or
        over a lost link."""
        if (not self._handoff_wanted() or self.vehicle.mode != "GUIDED"
                or self.engagement is Engagement.DISCONNECTED):
            return None
        return self._handoff_now(final=True)

    async def _send_handoff(self, order: HandoffOrder, timeout_s: float) -> None:
        """DO_REPOSITION (param2 0: stays in GUIDED) to the order's point, and
        DO_CHANGE_SPEED when its airspeed is due; one try each."""
        point = order.point
        await self.link.command(
            cmds.reposition(point.lat_deg, point.lon_deg, point.alt_amsl_m,
                            switch_to_guided=False),
            retries=0, timeout_s=timeout_s)
        if order.engagement != self._speed_sent[0]:
            self._speed_sent = (order.engagement, None)
        if speed_due(self._speed_sent[1], order.airspeed_m_s, self.handoff):
            ack = await self.link.command(cmds.do_change_speed(order.airspeed_m_s), retries=0,
                                          timeout_s=timeout_s)
            if ack.result == 0:
                self._speed_sent = (order.engagement, order.airspeed_m_s)

    async def _handoff_task(self) -> None:
        while True:
            order = await self._handoff_slot.get()
            if not order.final and (self.engagement is not Engagement.ENGAGED
                                    or order.engagement != self._engagements):
                continue  # stood down while it waited: the final order has replaced it
            try:
                await self._send_handoff(order, HANDOFF_COMMAND_TIMEOUT_S)
            except TimeoutError as exc:
                log.debug(f"handoff point not acknowledged: {exc}")

    @property
    def cycle_pending(self) -> bool:
        """A telemetry sample is waiting for its control cycle, or the cycle is running (the
        demo's lockstep reads it)."""
        return self._trigger_rx_s is not None or self._in_cycle

    def stop(self, reason: str) -> None:
        """Ask the daemon to shut down (signal handlers and tests call this)."""
        self.exit_reason = self.exit_reason or reason
        self._stop.set()

    async def _shutdown_task(self) -> None:
        await self._stop.wait()
        self.notifier.stopping()
        if self.engagement is Engagement.ENGAGED:
            self._transition(EngagementEvent.STAND_DOWN, f"shutting down: {self.exit_reason}")
            with contextlib.suppress(asyncio.QueueEmpty):
                order = self._handoff_slot.get_nowait()
                if order.final:  # sent here: the handoff task is about to be cancelled
                    with contextlib.suppress(TimeoutError, Exception):
                        async with asyncio.timeout(SHUTDOWN_COMMAND_TIMEOUT_S):
                            await self._send_handoff(order, SHUTDOWN_COMMAND_TIMEOUT_S / 2)
            if self.targets_outstanding and self.vehicle.mode == "GUIDED":
                with contextlib.suppress(TimeoutError, Exception):
                    async with asyncio.timeout(SHUTDOWN_COMMAND_TIMEOUT_S):
                        await self.link.command(cmds.set_mode(self.config.control.safe_mode),
                                                retries=0, timeout_s=SHUTDOWN_COMMAND_TIMEOUT_S)
        raise _Shutdown(self.exit_reason)

    async def run(self) -> str:
        """Run until stopped; the reason it stopped."""
        with contextlib.suppress(Exception):
            await self.link.request_streams(requested_streams(self.config))
        if self.gc is not None:
            self.gc.start()  # start-up is over: what it built lives for the whole run
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._telemetry_task(), name="telemetry")
                tg.create_task(self._deadline_task(), name="deadline")
                tg.create_task(self._targets_task(), name="targets")
                tg.create_task(self._handoff_task(), name="handoff")
                tg.create_task(self._shutdown_task(), name="shutdown")
                if self.bus is not None:
                    tg.create_task(self._commands_task(), name="commands")
                    tg.create_task(self._publisher_task(), name="publisher")
        except* _Shutdown:
            pass
        finally:
            if self.gc is not None:
                self.gc.stop()
        return self.exit_reason


async def _reap(task: asyncio.Task) -> None:
    """Cancel ``task`` if it still runs, and wait for it to finish."""
    if not task.done():
        task.cancel()
    with contextlib.suppress(asyncio.CancelledError, RuntimeError):
        await task


class _Shutdown(Exception):  # noqa: N818 - control flow, not an error
    """Raised inside the task group to unwind every task (not an error)."""


async def run_daemon(config: DaemonConfig, *, clock: Callable[[], float] = time.monotonic,
                     install_signal_handlers: bool = True,
                     started: Callable[[Daemon], None] | None = None) -> str:
    """``companiond run``: open the link (and bus), run the daemon until a signal.

    Returns the reason it stopped. Raises :class:`hal.links.LinkError` or
    :class:`companiond.bus.BusError` for a link or bus that cannot be opened.
    """
    data_dir = Path(config.logging.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    tlog = tlog_path(data_dir)
    rotate_tlogs(data_dir, config.logging.keep_tlogs - 1)
    link_config = LinkConfig(signing_key_file=config.vehicle.signing_key_file or None,
                             tlog_path=str(tlog), vehicle_system=config.vehicle.system_id,
                             heartbeat_timeout_s=config.vehicle.heartbeat_timeout_s)
    async with contextlib.AsyncExitStack() as stack:
        gains = asyncio.create_task(design_gains_isolated(config.vehicle.airframe),
                                    name="gains-design")
        stack.push_async_callback(_reap, gains)  # a link or bus that fails: no orphan child
        link = await stack.enter_async_context(open_link(config.vehicle.link, link_config,
                                                         clock=clock))
        bus = None
        if config.bus.enabled:
            bus = await stack.enter_async_context(Bus(config.bus, config.vehicle.name,
                                                      neighbours=config.fleet.separation_m > 0))
        daemon = Daemon(config, link, bus=bus, notifier=Notifier(), clock=clock, manage_gc=True,
                        control_gains=await gains)
        log.info(f"companiond running: link {config.vehicle.link}, tlog {tlog}",
                 extra={"fields": {"tlog": str(tlog)}})
        if install_signal_handlers:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, daemon.stop, signal.Signals(sig).name)
        if started is not None:
            started(daemon)
        try:
            return await daemon.run()
        finally:
            if install_signal_handlers:
                for sig in (signal.SIGTERM, signal.SIGINT):
                    asyncio.get_running_loop().remove_signal_handler(sig)
