"""Real ArduPlane firmware for the tests: start SITL, fly it from a ground-station link, stop it.

Theory of operation
-------------------
``arduplane`` is ArduPilot's firmware built for the host (../shared/sitl/README.md). The
fixture runs it the way its README says it must be run:

- **its own working directory** (it writes ``eeprom.bin`` and ``logs/`` there), a pytest
  ``tmp_path``; ``--wipe`` so every run starts from the defaults files;
- **a free instance number** ``-I N``: its ports are ``5760 + 10 N`` (SERIAL0, the ground
  station), ``5762 + 10 N`` (SERIAL1), ``5763 + 10 N`` (SERIAL2, a companion), UDP
  ``5501 + 10 N`` (RC input, bound by SITL) and UDP ``9002 + 10 N`` (where it sends its
  servo frames with ``--model JSON``). An instance is taken when a lock file in the temp
  directory is locked by this process *and* every one of those ports can be bound, so two
  pytest runs, two xdist workers of one run (or another engineer's SITL) never collide;
- **a speedup**: rates inside the firmware are in simulated time, so every wait here is
  in the vehicle's time (``time_boot_ms`` of what it sends), never the wall clock's;
- **the parent-process rule**: the binary exits as soon as its parent exits. The test
  process is the parent and lives for the whole test, so no keeper process is needed;
  the rule is also the last line of defence: if pytest itself is killed, SITL follows;
- **stopped by its PID whatever happens**: SIGTERM, then SIGKILL after
  :data:`STOP_GRACE_S` (SITL ignores SIGTERM in some states, e.g. while it waits for a
  JSON physics backend that has gone).

SITL does not start its main loop before a client connects to SERIAL0 ("Waiting for
connection"), so :meth:`Sitl.start` returns once that port accepts, and the ground
station (:class:`Vehicle`) is the first client.

:class:`Vehicle` is a ground station on one port (pymavlink's ``mavutil`` over TCP, as a
user's script would be). Its helpers are the steps a person flies by hand: set a
parameter and read it back, set a mode, arm until the pre-arm checks pass, take off in
TAKEOFF, switch to GUIDED, request a message interval, read SIMSTATE (SITL's truth).
Commands are encoded by ``hal.commands``, the same encoders the daemon uses.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil

from hal.commands import Command, arm, encode_command, set_message_interval, set_mode

REPO = Path(__file__).resolve().parents[1]
ENV_BINARY = "COMPANIOND_SITL"
#: SITL's home: ArduPilot's CMAC test field, the sim bridge scenarios' origin too.
HOME = (-35.363261, 149.165230, 584.0, 353.0)
#: Wall seconds for SERIAL0 to accept after the process starts (a loaded 2-core machine).
START_TIMEOUT_S = 30.0
#: Wall seconds between SIGTERM and SIGKILL when stopping.
STOP_GRACE_S = 3.0
#: Vehicle seconds for a command's COMMAND_ACK or a parameter's PARAM_VALUE.
ACK_TIMEOUT_S = 3.0
#: Sends of a command or parameter before giving up on its acknowledgement.
COMMAND_TRIES = 3
#: Vehicle seconds after boot within which the pre-arm checks pass (measured ~20 s).
ARM_TIMEOUT_S = 90.0
#: Wall seconds floor on any wait, so that a high speedup on a busy machine still waits.
MIN_WALL_WAIT_S = 5.0
MAX_INSTANCE = 60

# ArduPlane custom_mode numbers (ARDUPLANE.md)
MANUAL, CIRCLE, FBWA, AUTO, RTL, LOITER, TAKEOFF, GUIDED = 0, 1, 5, 10, 11, 12, 13, 15


class SitlError(RuntimeError):
    """SITL did not start, or did not do what a step asked within its time."""


def find_sitl() -> Path | None:
    """The SITL binary: ``$COMPANIOND_SITL``, else ``shared/sitl/arduplane`` beside the clone
    (``../shared``, or ``../../shared`` for a worktree under ``work/wt/``); None if absent."""
    env = os.environ.get(ENV_BINARY)
    if env:
        return Path(env) if Path(env).is_file() else None
    for shared in (REPO.parent / "shared", REPO.parent.parent / "shared"):
        binary = shared / "sitl" / "arduplane"
        if binary.is_file() and os.access(binary, os.X_OK):
            return binary
    return None


def missing_reason() -> str:
    """Why the SITL tests skip (the binary is absent)."""
    env = os.environ.get(ENV_BINARY)
    if env:
        return f"${ENV_BINARY}={env} is not a file"
    return (f"no ArduPlane SITL binary: set ${ENV_BINARY} or put it at ../shared/sitl/arduplane "
            "beside the repository")


@dataclass(frozen=True, slots=True)
class Ports:
    """The ports of SITL instance ``instance`` (ArduPilot's ``-I``)."""

    instance: int

    @property
    def serial0(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def serial1(self) -> int:
        return 5762 + 10 * self.instance

    @property
    def serial2(self) -> int:
        return 5763 + 10 * self.instance

    @property
    def rc_udp(self) -> int:
        return 5501 + 10 * self.instance

    @property
    def json_udp(self) -> int:
        return 9002 + 10 * self.instance


def _bindable(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))  # SITL binds all interfaces
        except OSError:
            return False
    return True


def claim_instance(first: int = 1) -> tuple[int, int]:
    """A free instance number and the lock's file descriptor (keep it open while in use).

    Instance 0 (the README's ports) is left to people running SITL by hand.
    """
    for n in range(first, MAX_INSTANCE):
        path = Path(tempfile.gettempdir()) / f"companiond-sitl-I{n}.lock"
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # per open file: held against this process too
        except OSError:
            os.close(fd)
            continue
        p = Ports(n)
        tcp = all(_bindable(x, socket.SOCK_STREAM) for x in (p.serial0, p.serial1, p.serial2))
        if tcp and all(_bindable(x, socket.SOCK_DGRAM) for x in (p.rc_udp, p.json_udp)):
            return n, fd
        os.close(fd)
    raise SitlError(f"no free SITL instance in 1..{MAX_INSTANCE - 1}")


def write_parm(path: Path, params: Mapping[str, float]) -> Path:
    """A defaults file (``NAME VALUE`` lines) for ``--defaults``: set at boot, before the
    first loop, so that reboot-only parameters (SCHED_LOOP_RATE, SIM_RATE_HZ) apply."""
    path.write_text("".join(f"{k} {float(v):g}\n" for k, v in params.items()), encoding="ascii")
    return path


class Sitl:
    """One ArduPlane SITL process (see the module docstring). A context manager.

    Parameters
    ----------
    binary : the ``arduplane`` executable.
    workdir : an empty directory it may write into.
    model : ``plane`` (ArduPilot's SIM_Plane) or ``JSON:127.0.0.1`` (an external physics
        backend on UDP ``ports.json_udp``).
    speedup : simulated time per wall time.
    params : set at boot through an extra defaults file (after plane.parm and
        loop100.parm, so they win).
    defaults : the defaults files; plane.parm and loop100.parm beside the binary if None.
    """

    def __init__(self, binary: Path, workdir: Path, *, model: str = "plane",
                 speedup: float = 10.0, params: Mapping[str, float] | None = None,
                 defaults: Iterable[Path] | None = None, home=HOME) -> None:
        self.binary = Path(binary)
        self.workdir = Path(workdir)
        self.model = model
        self.speedup = float(speedup)
        self.params = dict(params or {})
        self.home = tuple(home)
        if defaults is None:
            defaults = [self.binary.parent / "plane.parm", self.binary.parent / "loop100.parm"]
        self.defaults = [Path(d) for d in defaults]
        self.proc: subprocess.Popen | None = None
        self.ports: Ports | None = None
        self._lock_fd: int | None = None
        self.log_path = self.workdir / "sitl.out"

    def command_line(self) -> list[str]:
        defaults = list(self.defaults)
        if self.params:
            defaults.append(write_parm(self.workdir / "test.parm", self.params))
        return [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}",
                f"-I{self.ports.instance}", "--home", ",".join(f"{v:g}" for v in self.home),
                "--defaults", ",".join(str(d) for d in defaults), "--wipe"]

    def claim(self) -> Ports:
        """Take a free instance number now (before :meth:`start`), e.g. to start a JSON
        physics backend on ``ports.json_udp`` first."""
        if self.ports is None:
            instance, self._lock_fd = claim_instance()
            self.ports = Ports(instance)
        return self.ports

    def start(self) -> Sitl:
        self.claim()
        self.workdir.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as log:
            # this process is the parent SITL polls: it must outlive the flight (docstring)
            self.proc = subprocess.Popen(self.command_line(), cwd=self.workdir, stdout=log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True)
        try:
            self._wait_listening(self.ports.serial0)
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_listening(self, port: int) -> None:
        """Until SITL listens on ``port`` (read from /proc: a probe connection would be
        taken as SERIAL0's client)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SitlError(f"SITL exited with {self.proc.returncode}: {self.tail()}")
            if _listening(port):
                return
            time.sleep(0.05)
        raise SitlError(f"SITL did not listen on TCP {port} within {START_TIMEOUT_S:g} s: "
                        f"{self.tail()}")

    def tail(self, n: int = 400) -> str:
        """The end of SITL's console output (for error messages)."""
        try:
            return self.log_path.read_text(errors="replace")[-n:].replace("\n", " | ")
        except OSError:
            return ""

    def vehicle(self, port: int | None = None, *, source_system: int = 255) -> Vehicle:
        """A ground station on ``port`` (SERIAL0 by default). On SERIAL0 it asks for
        SYSTEM_TIME and GLOBAL_POSITION_INT at 5 Hz: the link streams nothing with a
        ``time_boot_ms`` by default, and the waits count vehicle time."""
        vehicle = Vehicle(port or self.ports.serial0, self.speedup, source_system=source_system)
        if port is None:
            vehicle.set_rate("SYSTEM_TIME", 5)
            vehicle.set_rate("GLOBAL_POSITION_INT", 5)
        return vehicle

    def stop(self) -> int | None:
        """Stop the process by its PID (SIGTERM, then SIGKILL); its exit status."""
        code = None
        if self.proc is not None:
            if self.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(self.proc.pid, signal.SIGKILL)
                    self.proc.wait()
            code = self.proc.returncode
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        return code

    def __enter__(self) -> Sitl:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _listening(port: int) -> bool:
    """Whether some socket listens on TCP ``port`` (IPv4), from /proc/net/tcp."""
    needle = f":{port:04X} "
    with open("/proc/net/tcp") as f:
        return any(needle in line and line.split()[3] == "0A" for line in f)


class Vehicle:
    """A ground station on one SITL TCP port: helpers for the steps of a flight.

    Every timeout is in the vehicle's seconds (``boot_s``, from ``time_boot_ms``), with a
    wall-clock guard of ``timeout / speedup`` times 4 plus :data:`MIN_WALL_WAIT_S`.
    """

    def __init__(self, port: int, speedup: float, *, source_system: int = 255) -> None:
        self.port = port
        self.speedup = speedup
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}",
                                                       source_system=source_system,
                                                       source_component=190, autoreconnect=False,
                                                       retries=0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.mav = self.conn.mav
        self.boot_s = 0.0
        self.last: dict[str, object] = {}
        self.statustext: list[tuple[float, str]] = []
        self.observers: list[Callable[[object], None]] = []
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 30.0,
                  what="the first HEARTBEAT")

    # ------------------------------------------------------------------ receiving
    def _wall_guard(self, timeout_s: float) -> float:
        return time.monotonic() + 4.0 * timeout_s / self.speedup + MIN_WALL_WAIT_S

    def recv(self, wall_timeout_s: float = 0.5):
        """The next message from the vehicle (or None), bookkeeping done."""
        msg = self.conn.recv_match(blocking=True, timeout=wall_timeout_s)
        return None if msg is None else self._note(msg)

    def _note(self, msg):
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return None
        if msg.get_srcSystem() != 1:
            return msg
        ms = getattr(msg, "time_boot_ms", None)
        if ms is not None:
            self.boot_s = max(self.boot_s, ms / 1000.0)
        self.last[kind] = msg
        if kind == "STATUSTEXT":
            self.statustext.append((self.boot_s, msg.text))
        for observe in self.observers:
            observe(msg)
        return msg

    def drain(self) -> None:
        """Read everything queued on the link, so that what comes next is current (a link
        nobody read during a takeoff holds half a minute of old messages)."""
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            self._note(msg)

    def wait(self, predicate: Callable[[object], bool], timeout_s: float, *, what: str = ""):
        """The first message satisfying ``predicate`` within ``timeout_s`` vehicle seconds."""
        start = self.boot_s
        guard = self._wall_guard(timeout_s)
        while True:
            msg = self.recv()
            if msg is not None and predicate(msg):
                return msg
            if (start and self.boot_s - start > timeout_s) or time.monotonic() > guard:
                raise SitlError(f"no {what or 'matching message'} within {timeout_s:g} s "
                                f"(vehicle time {self.boot_s:.1f} s; last STATUSTEXT: "
                                f"{self.statustext[-3:]})")

    def message(self, kind: str, timeout_s: float = 5.0):
        """The next message of type ``kind``."""
        return self.wait(lambda m: m.get_type() == kind, timeout_s, what=kind)

    def run_for(self, seconds: float, on_message: Callable[[object], None] | None = None) -> None:
        """Read everything for ``seconds`` of vehicle time."""
        end = self.boot_s + seconds
        guard = self._wall_guard(seconds)
        while self.boot_s < end:
            msg = self.recv()
            if msg is not None and on_message is not None:
                on_message(msg)
            if time.monotonic() > guard:
                raise SitlError(f"vehicle time stalled at {self.boot_s:.1f} s")

    # ------------------------------------------------------------------ sending
    def send(self, msg) -> None:
        self.mav.send(msg)

    def command(self, cmd: Command, *, timeout_s: float = ACK_TIMEOUT_S,
                tries: int = COMMAND_TRIES) -> int:
        """Send ``cmd`` and return its COMMAND_ACK result (MAV_RESULT), sending it again
        (``confirmation`` + 1, as MAVLink's command protocol does) when no ACK came: a
        link read slower than SITL writes it (a loaded machine, a high speedup) loses
        messages, the ACK among them."""
        for attempt in range(tries):
            self.send(encode_command(cmd, 1, 1, confirmation=attempt))
            try:
                ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK"
                                and m.command == cmd.command, timeout_s,
                                what=f"COMMAND_ACK of {cmd.name or cmd.command}")
            except SitlError:
                if attempt == tries - 1:
                    raise
                continue
            return int(ack.result)
        raise AssertionError("unreachable")

    def set_param(self, name: str, value: float, *, timeout_s: float = ACK_TIMEOUT_S,
                  tries: int = COMMAND_TRIES) -> float:
        """PARAM_SET (again when no echo came, as for :meth:`command`), then the
        PARAM_VALUE that echoes it; the value the vehicle holds."""
        for attempt in range(tries):
            self.mav.param_set_send(1, 1, name.encode(), float(value),
                                    mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                reply = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                                  timeout_s, what=f"PARAM_VALUE {name}")
            except SitlError:
                if attempt == tries - 1:
                    raise
                continue
            return float(reply.param_value)
        raise AssertionError("unreachable")

    def get_param(self, name: str, *, timeout_s: float = ACK_TIMEOUT_S) -> float:
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        reply = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                          timeout_s, what=f"PARAM_VALUE {name}")
        return float(reply.param_value)

    def set_mode(self, mode: int) -> None:
        """DO_SET_MODE, then wait until HEARTBEAT reports it."""
        result = self.command(set_mode(mode))
        if result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
            raise SitlError(f"DO_SET_MODE {mode}: result {result}")
        self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                  and m.custom_mode == mode, 5.0, what=f"HEARTBEAT in mode {mode}")

    def set_rate(self, kind: str, rate_hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL for message ``kind`` on this link; the result."""
        msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{kind}")
        return self.command(set_message_interval(msg_id, rate_hz))

    def arm_until_accepted(self, mode: int | None = None,
                           timeout_s: float = ARM_TIMEOUT_S) -> float:
        """COMPONENT_ARM_DISARM(1) once a vehicle second until ACCEPTED; the boot time
        [s] it was accepted at. The pre-arm checks refuse it for ~20 s after boot.

        With ``mode``, the vehicle is put (back) in that mode before each try: a mode set
        in the first second after boot is undone when the RC input starts (FLTMODE_CH
        reads its first valid frame), and arming in MANUAL would not take off.
        """
        start = self.boot_s
        while True:
            hb = self.last.get("HEARTBEAT")
            if mode is not None and (hb is None or hb.custom_mode != mode):
                self.set_mode(mode)
            elif self.command(arm()) == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                return self.boot_s
            if self.boot_s - start > timeout_s:
                raise SitlError(f"not armed within {timeout_s:g} s: {self.statustext[-5:]}")
            self.run_for(1.0)

    def relative_alt_m(self) -> float:
        return self.message("GLOBAL_POSITION_INT").relative_alt / 1000.0

    def takeoff(self, altitude_m: float = 60.0, *, timeout_s: float = 60.0) -> float:
        """TKOFF_ALT, TAKEOFF mode, arm until accepted, climb to within 5 m of the
        altitude; the arming boot time [s]."""
        self.set_param("TKOFF_ALT", altitude_m)
        armed_at = self.arm_until_accepted(TAKEOFF)

        def climbed(m) -> bool:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 \
                    and m.custom_mode != TAKEOFF:
                raise SitlError(f"left TAKEOFF for mode {m.custom_mode} while climbing")
            return m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt / 1000.0 > altitude_m - 5.0

        self.wait(climbed, timeout_s, what=f"climb to {altitude_m:g} m")
        return armed_at

    def upload_mission(self, items: list[tuple[int, float, float, float, tuple]],
                       *, timeout_s: float = 10.0) -> None:
        """Upload a mission (the MAVLink mission protocol: MISSION_COUNT, then one
        MISSION_ITEM_INT per request, then MISSION_ACK). ``items`` are
        ``(MAV_CMD, lat_deg, lon_deg, alt_m above home, (param1..4))``; item 0 is home and
        is written as given (ArduPlane replaces it)."""
        mav = mavutil.mavlink
        self.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
        while True:
            msg = self.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST",
                                                       "MISSION_ACK"), timeout_s,
                            what="MISSION_REQUEST or MISSION_ACK")
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mav.MAV_MISSION_ACCEPTED:
                    raise SitlError(f"mission refused: MISSION_ACK type {msg.type}")
                return
            seq = msg.seq
            command, lat, lon, alt, params = items[seq]
            p1, p2, p3, p4 = (tuple(params) + (0.0,) * 4)[:4]
            self.mav.mission_item_int_send(
                1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1,
                p1, p2, p3, p4, round(lat * 1e7), round(lon * 1e7), alt,
                mav.MAV_MISSION_TYPE_MISSION)

    def guided(self) -> None:
        self.set_mode(GUIDED)

    def simstate(self, timeout_s: float = 5.0):
        """The next SIMSTATE (SITL's truth: roll, pitch, yaw [rad], lat/lng [1e-7 deg],
        xacc.. [m/s^2], xgyro.. [rad/s])."""
        return self.message("SIMSTATE", timeout_s)

    def close(self) -> None:
        self.conn.close()


def heading_deg(msg) -> float:
    """The heading of a SIMSTATE or ATTITUDE [deg, 0..360)."""
    return math.degrees(msg.yaw) % 360.0
