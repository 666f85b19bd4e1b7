"""The daemon's link end to end: the sim bridge over real loopback UDP (companiond.demo's
flight rig), a real zenoh bus, and someone else on the daemon's port.

- a stray sender at 200 datagrams/s beside the vehicle at 50 Hz, for 30 s of flight: the
  daemon misses no heartbeat, never stands down, and sends the stray sender nothing;
- mode changes are noticed within 0.3 s of the vehicle's clock;
- no link loss at start-up, however long the link queued samples before the daemon read;
- a vehicle whose packets fail their signature check is said in the log and in the health
  the bus publishes, and in the engage refusal.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import socket
import threading
import time
import tomllib

import numpy as np
import pytest
from conftest import run_async
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companiond.config import ControlConfig, DaemonConfig, VehicleConfig
from companiond.core.samples import PlaneMode
from companiond.daemon import Daemon
from companiond.demo import flight_rig
from companiond.safety import Engagement
from hal.links import LinkConfig, MavlinkLink
from sim_bridge.scenario import _BUILTIN_DIR, parse_scenario

STRAY_RATE_HZ = 200.0
STRAY_FLIGHT_S = 30.0


def _scenario_at_100_hz():
    """The default scenario with SCHED_LOOP_RATE 100, so that 50 Hz streams are granted
    (ArduPilot's cap is 0.8 x the loop rate)."""
    path = _BUILTIN_DIR / "default.toml"
    data = tomllib.loads(path.read_text())
    data.setdefault("autopilot", {})["params"] = {"SCHED_LOOP_RATE": 100}
    return parse_scenario(data, str(path), base_dir=path.parent)


class StraySender(threading.Thread):
    """Datagrams at ``rate_hz`` from a socket of its own: random bytes, frame starts with
    junk, MAVLink 1 and 2 frames cut short, valid MAVLink of another system, and heartbeats
    with the vehicle's own system id claiming FBWA; it records whatever comes back."""

    def __init__(self, port: int, rate_hz: float, seed: int = 7) -> None:
        super().__init__(daemon=True)
        self.port, self.rate_hz = port, rate_hz
        self.rng = np.random.default_rng(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.addr = self.sock.getsockname()
        self.stop = threading.Event()
        self.sent = 0
        self.received = b""
        other = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        spoof = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        att = mavlink.MAVLink_attitude_message(1000, 1.0, 0, 0, 0, 0, 0)
        fbwa = mavlink.MAVLink_heartbeat_message(1, 3, 0xD1, int(PlaneMode.FBWA), 4, 3)
        self.frames = [bytes(att.pack(other)), bytes(att.pack(other, force_mavlink1=True)),
                       bytes(fbwa.pack(other)) + bytes(att.pack(other)), bytes(fbwa.pack(spoof))]

    def datagram(self) -> bytes:
        kind = int(self.rng.integers(5))
        if kind == 0:
            return self.rng.bytes(int(self.rng.integers(1, 301)))
        if kind == 1:
            return bytes((0xFD if self.rng.random() < 0.5 else 0xFE,)) + \
                self.rng.bytes(int(self.rng.integers(0, 300)))
        if kind == 2:
            frame = self.frames[int(self.rng.integers(2))]
            return frame[:int(self.rng.integers(1, len(frame)))]
        return self.frames[2 + int(self.rng.integers(2))]

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            self.sock.sendto(self.datagram(), ("127.0.0.1", self.port))
            self.sent += 1
            while True:
                try:
                    self.received += self.sock.recv(65536)
                except (BlockingIOError, OSError):
                    break
            lag = t0 + self.sent / self.rate_hz - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        self.sock.close()


def _count_heartbeats(sim_port) -> list:
    """The vehicle's heartbeats the bridge sends on the daemon's port, as they leave it
    (a counter around the bridge's own write, the one instrument of this test)."""
    sent: list[float] = []
    write = sim_port.link.write

    def counting(buf: bytes) -> None:
        if not sim_port.link.closed and buf[0] == 0xFD and buf[7:10] == b"\0\0\0":
            sent.append(time.monotonic())
        write(buf)
    sim_port.link.write = counting
    return sent


@pytest.mark.slow
def test_stray_traffic_beside_the_vehicle_for_30_s(tmp_path, async_run):
    config = DaemonConfig(control=ControlConfig(autostart=False, rate_hz=50.0),
                          vehicle=VehicleConfig(stream_rate_hz=50.0))

    async def scenario():
        async with flight_rig(tmp_path, scenario=_scenario_at_100_hz(), config=config,
                              speedup=3.0) as rig:
            d = rig.daemon
            await rig.gcs_guided_armed()
            await rig.wait_for(rig.streams_granted, 10.0, "the 50 Hz streams")
            assert (await rig.engage())["ok"]
            await rig.fly_for(2.0)
            port = int(rig.config.vehicle.link.rsplit(":", 1)[1])
            hb_sent = _count_heartbeats(rig.sim_port)
            hb_before = rig.link._per_type.get("HEARTBEAT", 0)
            events_before = len(d.events)
            att_before = rig.link._per_type.get("ATTITUDE", 0)
            sp_before = d.setpoints_sent
            rig.speedup = 1.0  # the vehicle's rates are wall-clock rates from here on
            stray = StraySender(port, STRAY_RATE_HZ)
            stray.start()
            t0 = time.monotonic()
            worst_age = 0.0
            while time.monotonic() - t0 < STRAY_FLIGHT_S:
                await asyncio.sleep(0.05)
                worst_age = max(worst_age, time.monotonic() - d.vehicle.heartbeat_rx_s)
                assert d.engagement is Engagement.ENGAGED, d.events[-1]
            stray.stop.set()
            await asyncio.to_thread(stray.join, 5)
            await asyncio.sleep(0.1)  # the last heartbeat on its way
            wall = time.monotonic() - t0
            received = rig.link._per_type.get("HEARTBEAT", 0) - hb_before
            attitude_hz = (rig.link._per_type.get("ATTITUDE", 0) - att_before) / wall
            return (stray, len(hb_sent), received, worst_age, d.events[events_before:],
                    attitude_hz, d.setpoints_sent - sp_before, rig.link.statistics(), wall)

    stray, sent, received, worst_age, events, attitude_hz, setpoints, stats, wall = \
        async_run(scenario(), timeout_s=90)
    print(f"\n{stray.sent} stray datagrams in {wall:.1f} s; vehicle heartbeats sent {sent}, "
          f"received {received}; ATTITUDE {attitude_hz:.1f} Hz; {setpoints} setpoints; "
          f"worst heartbeat age {worst_age:.2f} s; {stats.foreign_datagrams} foreign "
          f"datagrams dropped")
    assert stray.sent >= 0.9 * STRAY_RATE_HZ * STRAY_FLIGHT_S
    assert attitude_hz > 45.0  # the vehicle really streamed at 50 Hz
    assert sent > 100 and received == sent  # not one heartbeat missed
    assert worst_age < 1.0  # 5 Hz heartbeats, on a loaded machine's scheduling
    assert events == []  # not one stand-down, not one link loss
    assert setpoints > 0.9 * 50.0 * STRAY_FLIGHT_S
    assert stray.received == b""  # the stray sender got nothing, no setpoint, no heartbeat
    assert stats.foreign_datagrams >= stray.sent - 2 and stats.peer is not None


def test_mode_changes_are_noticed_within_0_3_s(tmp_path, async_run):
    """The daemon asks for HEARTBEAT at 5 Hz (ArduPlane also sends one at each mode change,
    docs/arduplane.md); ten changes at different phases of the heartbeat's cadence."""
    rng = np.random.default_rng(3)

    async def scenario():
        async with flight_rig(tmp_path, speedup=3.0) as rig:
            d = rig.daemon
            await rig.gcs_guided_armed()
            await rig.wait_for(rig.streams_granted, 10.0, "the streams")
            await rig.fly_for(1.0)  # every stream request answered
            latencies = []
            for k in range(10):
                target = ("FBWA", "LOITER")[k % 2]
                await rig.fly_for(float(rng.uniform(0.2, 1.2)))
                ack = await rig.set_mode(target)
                assert ack == 0
                changed_at = rig.bridge.time_s  # the vehicle changed mode at this tick
                async with asyncio.timeout(10):
                    while d.vehicle.mode != target:
                        await asyncio.sleep(0.002)
                latencies.append(d.vehicle.time_s - changed_at)
            return latencies

    latencies = async_run(scenario(), timeout_s=90)
    print("\nmode change noticed after [s]:", " ".join(f"{x:.2f}" for x in latencies))
    assert max(latencies) <= 0.3, latencies


def _pymavlink_vehicle(port: int, stop: threading.Event, key: bytes | None = None) -> None:
    """A minimal ArduPlane on its own socket: HEARTBEAT at 1 Hz (GUIDED, armed) and
    ATTITUDE at 25 Hz on a boot clock, as a thread."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = bytearray(key)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        boot_ms = int((time.monotonic() - t0) * 1000)
        msgs = [mavlink.MAVLink_attitude_message(boot_ms, 0.05, 0.02, 0.0, 0, 0, 0)]
        if k % 25 == 0:
            msgs.insert(0, mavlink.MAVLink_heartbeat_message(1, 3, 0xD9, 15, 4, 3))
        sock.sendto(b"".join(bytes(m.pack(mav)) for m in msgs), ("127.0.0.1", port))
        mav.seq = (mav.seq + len(msgs)) % 256
        k += 1
        time.sleep(max(0.0, t0 + k / 25.0 - time.monotonic()))
    sock.close()


async def _link_port(link) -> int:
    async with asyncio.timeout(2):
        while link._transport is None:
            await asyncio.sleep(0.01)
    return link._transport.transport.get_extra_info("sockname")[1]


def test_no_link_loss_at_start_up_after_a_backlog():
    """The link queued 3 s of telemetry before the daemon read any (``companiond run``
    designs its gains meanwhile): its heartbeat watchdog starts with the first heartbeat
    it reads, so the old arrival times do not read as a link silent for 3 s."""
    async def body():
        config = DaemonConfig(control=ControlConfig(autostart=False))
        async with MavlinkLink("udpin:127.0.0.1:0", LinkConfig(
                vehicle_system=1, heartbeat_timeout_s=config.vehicle.heartbeat_timeout_s)) as link:
            stop = threading.Event()
            vehicle = threading.Thread(target=_pymavlink_vehicle, args=(await _link_port(link), stop),
                                       daemon=True)
            vehicle.start()
            try:
                await asyncio.sleep(3.0)  # the backlog
                daemon = Daemon(config, link)
                task = asyncio.get_running_loop().create_task(daemon.run())
                await asyncio.sleep(2.5)
                daemon.stop("test over")
                await task
            finally:
                stop.set()
                await asyncio.to_thread(vehicle.join, 5)
            return daemon.events

    events = run_async(body(), timeout_s=30)
    kinds = [(e.old, e.new) for e in events]
    assert kinds == [("disconnected", "standby")], [(e.old, e.new, e.reason) for e in events]


def test_a_vehicle_failing_its_signature_is_said_in_the_log_the_health_and_the_refusal(
        tmp_path, caplog):
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(bytes(range(32)))
    key_file.chmod(0o600)

    async def body():
        config = DaemonConfig(control=ControlConfig(autostart=False))
        config = dataclasses.replace(config, vehicle=dataclasses.replace(
            config.vehicle, signing_key_file=str(key_file)))
        link_config = LinkConfig(vehicle_system=1, signing_key_file=str(key_file))
        async with MavlinkLink("udpin:127.0.0.1:0", link_config) as link:
            stop = threading.Event()
            port = await _link_port(link)
            vehicle = threading.Thread(target=_pymavlink_vehicle, args=(port, stop), daemon=True)
            vehicle.start()  # it does not sign
            try:
                daemon = Daemon(config, link)
                task = asyncio.get_running_loop().create_task(daemon.run())
                await asyncio.sleep(1.5)
                refusal = daemon.engage("operator: test")
                health = daemon.snapshot()["health"]
                daemon.stop("test over")
                await task
            finally:
                stop.set()
                await asyncio.to_thread(vehicle.join, 5)
            return refusal, health

    with caplog.at_level(logging.INFO, logger="companiond"):
        refusal, health = run_async(body(), timeout_s=30)
    lines = [r.getMessage() for r in caplog.records if "rejected: bad signature" in r.getMessage()]
    assert len(lines) == 1 and " packets from 127.0.0.1:" in lines[0]
    assert "rejected: bad signature" in health["link"] and health["signature_rejected"] > 10
    assert refusal is not None and refusal.startswith("no vehicle heartbeat yet (")
    assert "rejected: bad signature" in refusal


def test_a_daemon_held_up_behind_its_link_loses_it_once_and_regains_it_at_a_fresh_heartbeat():
    """The daemon was held up for 5 s (a starved process) while the link kept reading the
    vehicle's 1 Hz heartbeats, stamped as they arrived. Its first cycle after the stall
    finds the newest heartbeat it has *processed* 5 s old and loses the link; the queued
    heartbeats it then reads are older than the timeout and do not bring the link back one
    by one (each followed by a cycle that would lose it again), the first fresh one does.
    No link at all is needed: the daemon's state machine is driven with samples."""
    from companiond.core.samples import Heartbeat

    now = {"s": 0.0}
    daemon = Daemon(DaemonConfig(control=ControlConfig(autostart=False)), link=None,
                    clock=lambda: now["s"])

    def heartbeat(received_s: float) -> Heartbeat:
        return Heartbeat(received_s, received_s, 1, 1, 1, 3, 0x81 | 0x80, int(PlaneMode.GUIDED), 4)

    for t in (0.0, 1.0, 2.0):
        now["s"] = t
        daemon.on_sample(heartbeat(t))
        daemon.cycle(t)
    now["s"] = 7.5  # held up from 2.0 s; heartbeats at 3..7 s queued meanwhile
    daemon.cycle(now["s"])
    for t in (3.0, 4.0, 5.0, 6.0, 7.0):
        daemon.on_sample(heartbeat(t))
        now["s"] += 0.01
        daemon.cycle(now["s"])
    links = [(e.old, e.new) for e in daemon.events if "disconnected" in (e.old, e.new)]
    assert links == [("disconnected", "standby"), ("standby", "disconnected"),
                     ("disconnected", "standby")], [(e.old, e.new, e.reason) for e in daemon.events]
    assert daemon.engagement is Engagement.STANDBY
