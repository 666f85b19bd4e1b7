"""The companion on real ArduPlane firmware: what the daemon's SITL tests and
benchmarks/bench_sitl_handoff.py share.

- :func:`companion_params`: SITL set up as a user sets up a flight controller for a
  companion computer on a telemetry port (SERIAL1 or SERIAL2): 921600 baud. At the default
  57600 the streams the daemon asks for (25 Hz ATTITUDE and SCALED_IMU, 10 Hz position, air data and servos)
  fill the port: ArduPilot then skips messages (measured: ATTITUDE gaps of 100-200 ms,
  the 25 Hz IMU late by seconds) and the filter starves.
- :class:`Observer`: the ground station's link read on its own thread, every message kept
  with the vehicle's time (``time_boot_ms``): SITL's truth (SIMSTATE, SIM_STATE) beside
  what ArduPlane reports it does (NAV_CONTROLLER_OUTPUT, VFR_HUD, HEARTBEAT), and the
  ground station's commands (a mode change) sent on it. A TCP client of SITL must keep
  reading: SITL blocks once a client's socket buffer is full (measured: the whole
  simulation stalls about a minute after the ground station's link stops being read).
- :func:`handoff_figures`: what ArduPlane's own GUIDED did after the companion stopped;
  :func:`on_leg`: a turn or a straight leg, by the true bank.
- :func:`sent_around`: what the daemon's tlog records as sent before and after a moment.
- :func:`daemon_traffic`: the daemon's tlog in the vehicle's time: its SET_ATTITUDE_TARGET
  commands, its guided-target commands and the vehicle's COMMAND_ACKs;
  :func:`applied_errors`: how far NAV_CONTROLLER_OUTPUT's nav_roll / nav_pitch were from
  the attitude commanded.
- :func:`fly_engaged`: ``companiond run`` started, engaged, flown.
- :class:`Operator`: an operator's zenoh session sending the daemon's bus commands.
- :class:`CompanionProcess`: ``companiond run`` as a real process (SIGTERM, ``kill -9``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hal.commands import encode_command, set_mode

#: The companion's serial ports (SERIAL1, TCP 5762, and SERIAL2, TCP 5763) at 921600 baud
#: ("921"), as ArduPilot's companion-computer set-up asks, and the ground station's
#: (SERIAL0) as fast for the observer's streams.
COMPANION_PARAMS = {"SERIAL0_BAUD": 921, "SERIAL1_BAUD": 921, "SERIAL2_BAUD": 921}
#: What the observer asks for on its link [Hz, vehicle time].
OBSERVER_STREAMS = {"SIMSTATE": 25, "SIM_STATE": 25, "NAV_CONTROLLER_OUTPUT": 25,
                    "VFR_HUD": 25, "GLOBAL_POSITION_INT": 10}
#: Wall seconds for ``companiond run`` to log that it is running (imports and the gains'
#: child process on a loaded 2-core machine).
PROCESS_START_TIMEOUT_S = 60.0
#: ArduPlane's GUIDED_TIMEOUT (plane.parm's default): how long the last setpoint is held [s].
GUIDED_TIMEOUT_S = 3.0
#: Wall seconds for one bus command's reply.
OPERATOR_TIMEOUT_S = 3.0


def companion_params(**extra: float) -> dict[str, float]:
    """SITL boot parameters: the companion's ports (:data:`COMPANION_PARAMS`) and ``extra``."""
    return {**COMPANION_PARAMS, **extra}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Observer:
    """A :class:`sitl.Vehicle` read on a thread; ``rows`` holds ``(boot_s, type, msg)``.

    The streams are asked for before the thread starts (the request waits for its
    COMMAND_ACK on the same link); once it runs, :meth:`command` and :meth:`set_mode` send
    on the link and find their answers in ``rows``. Use as a context manager, or
    ``start`` / ``stop``.
    """

    def __init__(self, vehicle, streams: Mapping[str, float] = OBSERVER_STREAMS) -> None:
        self.vehicle = vehicle
        for kind, hz in streams.items():
            vehicle.set_rate(kind, hz)
        self.rows: list[tuple[float, str, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sitl-observer", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.vehicle.recv(0.2)
            if msg is not None and msg.get_srcSystem() == 1:
                self.rows.append((self.vehicle.boot_s, msg.get_type(), msg))

    @property
    def boot_s(self) -> float:
        """The vehicle's time as last seen [s]."""
        return self.vehicle.boot_s

    def start(self) -> Observer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> Observer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def of(self, kind: str, since_s: float = -math.inf, until_s: float = math.inf) -> list:
        """``(boot_s, msg)`` of one message type within a span of vehicle time."""
        return [(t, m) for t, k, m in list(self.rows) if k == kind and since_s <= t <= until_s]

    def modes(self, since_s: float = -math.inf) -> list[tuple[float, int]]:
        """``(boot_s, custom_mode)`` of the vehicle's HEARTBEATs."""
        return [(t, m.custom_mode) for t, m in self.of("HEARTBEAT", since_s)
                if m.get_srcComponent() == 1]

    def wait(self, predicate, timeout_s: float, what: str = "") -> None:
        """Until ``predicate()`` holds, or ``timeout_s`` vehicle seconds pass (with a wall
        guard as :class:`sitl.Vehicle`'s)."""
        start = self.boot_s
        guard = time.monotonic() + 4.0 * timeout_s / self.vehicle.speedup + 5.0
        while not predicate():
            if self.boot_s - start > timeout_s or time.monotonic() > guard:
                raise AssertionError(f"no {what} within {timeout_s:g} s of vehicle time "
                                     f"(at {self.boot_s:.1f} s)")
            time.sleep(0.02)

    def run_for(self, seconds: float) -> None:
        """Let ``seconds`` of vehicle time pass."""
        end = self.boot_s + seconds
        self.wait(lambda: self.boot_s >= end, seconds + 1.0, f"{seconds:g} s of flight")

    def command(self, cmd, timeout_s: float = 3.0) -> int:
        """Send ``cmd`` from the ground station; its COMMAND_ACK result."""
        for attempt in range(3):  # an ACK lost on a loaded machine: send it again
            sent_s = self.boot_s
            self.vehicle.send(encode_command(cmd, 1, 1, confirmation=attempt))
            try:
                self.wait(lambda sent_s=sent_s: any(m.command == cmd.command
                                      for _, m in self.of("COMMAND_ACK", sent_s)),
                          timeout_s, f"COMMAND_ACK of {cmd.name}")
            except AssertionError:
                continue
            return int(next(m for _, m in self.of("COMMAND_ACK", sent_s)
                        if m.command == cmd.command).result)
        raise AssertionError(f"no COMMAND_ACK of {cmd.name} in 3 tries")

    def set_mode(self, mode: int) -> float:
        """DO_SET_MODE from the ground station; the vehicle time of the first HEARTBEAT in
        the new mode."""
        sent_s = self.boot_s
        assert self.command(set_mode(mode)) == 0, f"DO_SET_MODE {mode} refused"
        self.wait(lambda: any(m == mode for _, m in self.modes(sent_s)), 5.0,
                  f"HEARTBEAT in mode {mode}")
        return next(t for t, m in self.modes(sent_s) if m == mode)


def handoff_figures(observer: Observer, stop_s: float, window_s: float = 10.0,
                    hold_s: float = GUIDED_TIMEOUT_S) -> dict[str, float]:
    """ArduPlane's own flight after the companion's last setpoint at ``stop_s``.

    Over ``[stop_s, stop_s + window_s]`` (the held setpoint for GUIDED_TIMEOUT, then
    GUIDED's own navigation): the largest true bank (SIMSTATE) [deg], the throttle's range
    (VFR_HUD) [%] against the cruise throttle (its mean over the 5 s before), and the
    largest change of the true altitude (SIM_STATE) from the altitude at ``stop_s`` [m];
    the largest bank during the hold (the companion's last command) and after it
    (ArduPlane's own GUIDED) apart; and the mean true bank over the 2 s before ``stop_s``
    (a turn or a straight leg).
    """
    after = observer.of("SIMSTATE", stop_s, stop_s + window_s)

    def bank_max(since_s: float, until_s: float) -> float:
        return max(abs(math.degrees(m.roll)) for _, m in observer.of("SIMSTATE", since_s, until_s))

    before = observer.of("SIMSTATE", stop_s - 2.0, stop_s)
    throttle_before = [m.throttle for _, m in observer.of("VFR_HUD", stop_s - 5.0, stop_s)]
    throttle_after = [m.throttle for _, m in observer.of("VFR_HUD", stop_s, stop_s + window_s)]
    heights = [m.alt for _, m in observer.of("SIM_STATE", stop_s, stop_s + window_s)]
    return {"bank_max_deg": max(abs(math.degrees(m.roll)) for _, m in after),
            "bank_held_max_deg": bank_max(stop_s, stop_s + hold_s),
            "bank_own_max_deg": bank_max(stop_s + hold_s, stop_s + window_s),
            "bank_before_deg": float(np.mean([abs(math.degrees(m.roll)) for _, m in before])),
            "cruise_throttle": float(np.mean(throttle_before)),
            "throttle_max": float(max(throttle_after)), "throttle_min": float(min(throttle_after)),
            "altitude_change_max_m": max(abs(h - heights[0]) for h in heights),
            "window_s": window_s}


def on_leg(observer: Observer, leg: str, span_s: float = 2.0) -> bool:
    """Whether the last ``span_s`` of true bank (SIMSTATE) is a ``"straight"`` leg (every
    |bank| under 3 deg) or a ``"turn"`` (every |bank| over 15 deg)."""
    banks = [abs(math.degrees(m.roll)) for _, m in observer.of("SIMSTATE", observer.boot_s - span_s)]
    if len(banks) < 10:
        return False
    return max(banks) < 3.0 if leg == "straight" else min(banks) > 15.0


class Operator:
    """An operator's own zenoh session (peer, connected to the daemon's endpoint)."""

    def __init__(self, endpoint: str, vehicle_name: str) -> None:
        import zenoh  # the bus's own library, only where an operator is needed

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = zenoh.open(conf)
        self.prefix = f"companiond/{vehicle_name}/cmd"

    def command(self, name: str, payload: dict | None = None) -> dict:
        """One command; the daemon's reply (``{"ok": False, "reason": "no reply"}`` if none)."""
        replies = list(self.session.get(f"{self.prefix}/{name}", payload=json.dumps(payload or {}),
                                        timeout=OPERATOR_TIMEOUT_S))
        if not replies or replies[0].ok is None:
            return {"ok": False, "reason": "no reply"}
        return json.loads(replies[0].ok.payload.to_bytes())

    def engage(self, timeout_s: float = 30.0) -> dict:
        """``engage`` until accepted (the estimator converging), or the last refusal."""
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.command("engage", {"reason": "SITL test operator"})
            if reply.get("ok") or time.monotonic() > deadline:
                return reply
            time.sleep(0.3)

    def close(self) -> None:
        self.session.close()


class CompanionProcess:
    """``companiond run --config FILE`` as a real process, its JSON log lines read on a
    thread. Stop it by its PID: :meth:`terminate` (SIGTERM) or :meth:`kill` (SIGKILL)."""

    def __init__(self, workdir: Path, link: str, *, name: str = "sitl", **control) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.name = name
        self.data_dir = workdir / "data"
        lines = [f'[vehicle]\nlink = "{link}"\nname = "{name}"\n', "[control]\n"]
        lines += [f"{k} = {json.dumps(v)}\n" for k, v in control.items()]
        lines += [f'[bus]\nlisten = ["{self.endpoint}"]\n',
                  f'[logging]\ndata_dir = "{self.data_dir}"\n']
        workdir.mkdir(parents=True, exist_ok=True)
        self.config = workdir / "companiond.toml"
        self.config.write_text("".join(lines))
        self.log: list[dict] = []
        self.proc = subprocess.Popen([sys.executable, "-m", "companiond", "run", "--config",
                                      str(self.config)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        self._reader = threading.Thread(target=self._read, name="companiond-log", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            try:
                self.log.append(json.loads(line))
            except ValueError:
                self.log.append({"msg": line.decode(errors="replace").rstrip()})

    @property
    def tlog(self) -> Path:
        """The flight's tlog (what ``companiond run`` logged at start)."""
        return Path(next(e["tlog"] for e in list(self.log) if "tlog" in e))

    def events(self, kind: str | None = None) -> list[dict]:
        """The engagement events logged (``old``/``new`` state, ``reason``, ``unix_s``)."""
        return [e for e in list(self.log) if "unix_s" in e and (kind is None or e.get("kind") == kind)]

    def logged(self, words: str) -> bool:
        return any(words in str(entry.get("msg", "")) for entry in list(self.log))

    def wait_logged(self, words: str, timeout_s: float = PROCESS_START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.logged(words):
            if self.proc.poll() is not None:
                raise AssertionError(f"companiond run exited ({self.proc.returncode}): "
                                     f"{self.log[-5:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"companiond run never logged {words!r}: {self.log[-5:]}")
            time.sleep(0.05)

    def terminate(self, timeout_s: float = 10.0) -> tuple[int, float]:
        """SIGTERM; the exit status and the wall seconds it took to exit."""
        t0 = time.monotonic()
        os.kill(self.proc.pid, signal.SIGTERM)
        code = self.proc.wait(timeout_s)
        return code, time.monotonic() - t0

    def kill(self) -> None:
        """``kill -9``: no stand-down, no last word to the vehicle."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10.0)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.kill()
        self._reader.join(timeout=5.0)
        for pipe in (self.proc.stdout, self.proc.stderr):
            pipe.close()


def sent_around(tlog: Path, unix_s: float, kind: str = "SET_ATTITUDE_TARGET",
                command: int | None = None) -> tuple[int, int]:
    """How many ``kind`` messages the daemon's tlog records before and after ``unix_s``
    (Unix time); for COMMAND_INT/COMMAND_LONG only those of ``command``. Only the daemon
    sends these on its link (the vehicle answers with COMMAND_ACK)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    before = after = 0
    try:
        while (msg := log.recv_match(type=kind)) is not None:
            if command is not None and msg.command != command:
                continue
            if msg._timestamp > unix_s:
                after += 1
            else:
                before += 1
    finally:
        log.close()
    return before, after


@dataclass
class DaemonTraffic:
    """The daemon's tlog read in the vehicle's time (``time_boot_ms``).

    ``attitude``: (N, 4) ``boot_s, roll_deg, pitch_deg, thrust`` of each SET_ATTITUDE_TARGET
    (stamped by the daemon with the vehicle time it had); ``commands``: ``(boot_s, command,
    params)`` of each COMMAND_LONG / COMMAND_INT it sent (``params`` seven floats, x / y of
    COMMAND_INT as degrees), ``acks``: ``(boot_s, command, result)`` of the vehicle's
    COMMAND_ACKs. The boot time of a message without ``time_boot_ms`` is interpolated from
    the Unix stamps of the vehicle's own messages around it.
    """

    attitude: np.ndarray
    commands: list[tuple[float, int, tuple[float, ...]]]
    acks: list[tuple[float, int, int]]
    boot_of_unix: tuple[np.ndarray, np.ndarray]

    def boot_s(self, unix_s: float) -> float:
        """The vehicle time at Unix time ``unix_s``."""
        return float(np.interp(unix_s, *self.boot_of_unix))

    def sent(self, command: int, since_s: float = -math.inf, until_s: float = math.inf) -> list:
        """``(boot_s, params)`` of the commands ``command`` sent within a span."""
        return [(t, p) for t, c, p in self.commands if c == command and since_s <= t <= until_s]

    def results(self, command: int, since_s: float = -math.inf,
                until_s: float = math.inf) -> list[int]:
        """The vehicle's COMMAND_ACK results for ``command`` within a span."""
        return [r for t, c, r in self.acks if c == command and since_s <= t <= until_s]

    def attitude_between(self, since_s: float, until_s: float) -> np.ndarray:
        a = self.attitude
        return a[(a[:, 0] >= since_s) & (a[:, 0] <= until_s)] if len(a) else a


def daemon_traffic(tlog: Path, vehicle_system: int = 1) -> DaemonTraffic:
    """The daemon's tlog in the vehicle's time (:class:`DaemonTraffic`)."""
    from pymavlink import mavutil

    from companiond.core.frames import euler_from_quaternion

    unix, boot, attitude, commands, acks = [], [], [], [], []
    pending = []  # (unix, kind, fields) until the clock is known around them
    log = mavutil.mavlink_connection(str(tlog))
    try:
        while (msg := log.recv_match()) is not None:
            kind = msg.get_type()
            ms = getattr(msg, "time_boot_ms", None)
            if msg.get_srcSystem() == vehicle_system and ms is not None:
                unix.append(msg._timestamp)
                boot.append(ms / 1000.0)
            if kind == "SET_ATTITUDE_TARGET":
                roll, pitch, _ = euler_from_quaternion(np.asarray(msg.q, float))
                attitude.append((msg.time_boot_ms / 1000.0, math.degrees(roll),
                                 math.degrees(pitch), msg.thrust))
            elif kind == "COMMAND_LONG":
                pending.append((msg._timestamp, "cmd", msg.command,
                                (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                 msg.param6, msg.param7)))
            elif kind == "COMMAND_INT":
                pending.append((msg._timestamp, "cmd", msg.command,
                                (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7,
                                 msg.y / 1e7, msg.z)))
            elif kind == "COMMAND_ACK" and msg.get_srcSystem() == vehicle_system:
                pending.append((msg._timestamp, "ack", msg.command, int(msg.result)))
    finally:
        log.close()
    clock = (np.asarray(unix), np.asarray(boot))
    for stamp, what, command, value in pending:
        at = float(np.interp(stamp, *clock))
        (commands if what == "cmd" else acks).append((at, int(command), value))
    return DaemonTraffic(np.asarray(attitude, float).reshape(-1, 4), commands, acks, clock)


def applied_errors(observer: Observer, attitude: np.ndarray, since_s: float, until_s: float,
                   lag_s: float = 0.3) -> np.ndarray:
    """(M, 2) ``|nav_roll - roll|, |nav_pitch - pitch|`` [deg] of each NAV_CONTROLLER_OUTPUT
    in ``[since_s, until_s]`` against the command it applied: of the commands stamped in the
    ``lag_s`` before it (the link's transit and the observer's coarse clock: a row carries the
    latest ``time_boot_ms`` seen, up to one 25 Hz period late), the closest in roll and pitch
    together. An empty array if none was commanded then."""
    rows = []
    for t, m in observer.of("NAV_CONTROLLER_OUTPUT", since_s, until_s):
        near = attitude[(attitude[:, 0] >= t - lag_s) & (attitude[:, 0] <= t + 0.05)]
        if not len(near):
            continue
        err = np.abs(near[:, 1:3] - (m.nav_roll, m.nav_pitch))
        rows.append(err[np.argmin(err.sum(axis=1))])
    return np.asarray(rows, float).reshape(-1, 2)


def operator_engage(companion: CompanionProcess) -> dict:
    """The operator's ``engage`` of a running ``companiond run``, over its own zenoh session."""
    operator = Operator(companion.endpoint, companion.name)
    try:
        return operator.engage()
    finally:
        operator.close()


def operator_command(companion: CompanionProcess, name: str, payload: dict | None = None) -> dict:
    """One operator command (``disengage``, ``loiter``, ...) to a running ``companiond run``."""
    operator = Operator(companion.endpoint, companion.name)
    try:
        return operator.command(name, payload)
    finally:
        operator.close()


def fly_engaged(gcs_observer: Observer, workdir: Path, link: str, seconds: float,
                leg: str | None = None, leg_timeout_s: float = 60.0,
                **control) -> CompanionProcess:
    """``companiond run`` on ``link``, engaged by an operator over zenoh, flown for
    ``seconds`` of vehicle time and then, with ``leg``, until the aircraft is on that kind
    of leg (:func:`on_leg`, within ``leg_timeout_s``); the running process."""
    companion = CompanionProcess(workdir, link, **control)
    try:
        companion.wait_logged("companiond running")
        reply = operator_engage(companion)
        assert reply.get("ok"), f"engage refused: {reply}"
        gcs_observer.run_for(seconds)
        if leg is not None:
            gcs_observer.wait(lambda: on_leg(gcs_observer, leg), leg_timeout_s, f"a {leg} leg")
    except BaseException:
        companion.close()
        raise
    return companion
