"""The MAVLink codec: SI conversions, bad input, and a bounded fuzz over the decoder.

Reference encodings come from pymavlink itself (ardupilotmega dialect): what a real
ArduPilot sends, decoded by our codec, must give the documented SI values.
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companiond.core.constants import GRAVITY
from companiond.core.samples import (
    Attitude,
    CommandAck,
    GlobalPosition,
    GpsFix,
    Heartbeat,
    Imu,
    ParamValue,
    Pressure,
    ServoOutputs,
    StatusText,
    VfrHud,
    Wind,
)
from hal.codec import DIRECT_TYPES, MavlinkCodec, decode_frames, split_tlog


def vehicle_samples(codec: MavlinkCodec, data: bytes, received_s: float | None = None) -> list:
    """The vehicle's samples of ``data``, through the one decode path."""
    return [s for packet in codec.decode(data, received_s) for s in packet.samples]


class _Sink:
    def __init__(self):
        self.buf = bytearray()

    def write(self, data):
        self.buf += data


def vehicle(sysid: int = 1) -> tuple[mavlink.MAVLink, _Sink]:
    sink = _Sink()
    return mavlink.MAVLink(sink, srcSystem=sysid, srcComponent=1), sink


def telemetry_bytes(n: int = 5, sysid: int = 1, mavlink1: bool = False) -> bytes:
    mav, sink = vehicle(sysid)
    for i in range(n):
        mav.send(mavlink.MAVLink_heartbeat_message(1, 3, 0x51 | 0x80, 15, 4, 3), force_mavlink1=mavlink1)
        mav.send(mavlink.MAVLink_attitude_message(1000 + 20 * i, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03),
                 force_mavlink1=mavlink1)
    return bytes(sink.buf)


def test_every_telemetry_type_in_si_units():
    mav, sink = vehicle()
    msgs = [
        mavlink.MAVLink_heartbeat_message(1, 3, 0x51 | 0x80, 15, 4, 3),
        mavlink.MAVLink_attitude_message(5000, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03),
        mavlink.MAVLink_scaled_imu_message(5010, 100, -200, -1000, 10, 20, -30, 0, 0, 0, 0),
        mavlink.MAVLink_global_position_int_message(5020, -353632610, 1491652299, 584070, 100000,
                                                    1234, -567, 89, 33457),
        mavlink.MAVLink_gps_raw_int_message(5030000, 3, -353632610, 1491652299, 584070, 121, 200,
                                            1500, 9000, 10, 0, 1500, 2500, 300, 0),
        mavlink.MAVLink_vfr_hud_message(20.5, 21.0, 90, 55, 584.07, -1.5),
        mavlink.MAVLink_scaled_pressure_message(5040, 1013.25, 1.5, 2150, 0),
        mavlink.MAVLink_servo_output_raw_message(5050000, 0, 1500, 1600, 1100, 1400, 0, 0, 0, 0),
        mavlink.MAVLink_statustext_message(6, b"ArduPilot Ready"),
        mavlink.MAVLink_wind_message(30.0, 4.0, 0.5),
        mavlink.MAVLink_command_ack_message(43002, 0),
        mavlink.MAVLink_param_value_message(b"SCHED_LOOP_RATE", 50.0, 4, 1413, 7),
    ]
    for m in msgs:
        mav.send(m)
    codec = MavlinkCodec(clock=lambda: 42.0)
    out = vehicle_samples(codec, bytes(sink.buf))
    by_type = {type(s): s for s in out}
    hb = by_type[Heartbeat]
    assert hb.armed and hb.mode_name == "GUIDED" and codec.vehicle_system == 1
    att = by_type[Attitude]
    assert (att.time_s, att.received_s, att.phi) == (5.0, 42.0, pytest.approx(0.1))
    np.testing.assert_allclose(att.omega_b, [0.01, 0.02, 0.03], rtol=1e-6)
    imu = by_type[Imu]
    np.testing.assert_allclose(imu.accel_b, np.array([100, -200, -1000]) * GRAVITY / 1000)
    np.testing.assert_allclose(imu.gyro_b, [0.010, 0.020, -0.030])
    pos = by_type[GlobalPosition]
    assert pos.lat_deg == pytest.approx(-35.363261) and pos.alt_m == pytest.approx(584.07)
    np.testing.assert_allclose(pos.v_ned, [12.34, -5.67, 0.89])
    assert pos.heading_rad == pytest.approx(math.radians(334.57))
    gps = by_type[GpsFix]
    assert gps.time_s == pytest.approx(5.03) and gps.eph_m == pytest.approx(1.21)
    assert gps.course_rad == pytest.approx(math.radians(90.0)) and gps.satellites == 10
    assert gps.h_acc_m == pytest.approx(1.5) and gps.vel_acc_m_s == pytest.approx(0.3)
    hud = by_type[VfrHud]
    assert hud.throttle == pytest.approx(0.55) and hud.heading_rad == pytest.approx(math.pi / 2)
    # no time field: the last vehicle clock seen (GPS fix time is not the clock)
    assert hud.time_s == pytest.approx(5.02)
    pr = by_type[Pressure]
    assert pr.pressure_pa == pytest.approx(101325.0) and pr.temperature_k == pytest.approx(294.65)
    assert by_type[ServoOutputs].pwm_us == {1: 1500, 2: 1600, 3: 1100, 4: 1400}
    assert by_type[StatusText].text == "ArduPilot Ready"
    # wind FROM 30 deg at 4 m/s: the air moves toward 210 deg
    np.testing.assert_allclose(by_type[Wind].wind_ned,
                               [-4 * math.cos(math.radians(30)), -4 * math.sin(math.radians(30)), 0.5],
                               atol=1e-6)
    assert by_type[CommandAck].command == 43002
    assert by_type[ParamValue].name == "SCHED_LOOP_RATE" and by_type[ParamValue].value == 50.0
    stats = codec.statistics()
    assert stats.packets_received == len(msgs) and stats.packets_lost == 0 and stats.bad_crc == 0


def test_other_systems_are_not_the_vehicle():
    gcs, sink = vehicle(255)
    gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    gcs.send(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0))
    codec = MavlinkCodec()
    assert vehicle_samples(codec, bytes(sink.buf) + telemetry_bytes(1, sysid=7))[0].system_id == 7
    assert codec.vehicle_system == 7


def test_mavlink1_mixed_with_2():
    codec = MavlinkCodec()
    data = telemetry_bytes(3, mavlink1=True) + telemetry_bytes(3)
    samples = vehicle_samples(codec, data)
    assert sum(isinstance(s, Attitude) for s in samples) == 6
    st_ = codec.statistics()
    assert st_.mavlink1_packets == 6 and st_.mavlink2_packets == 6


def test_garbage_bad_crc_truncation_unknown_ids_and_loss():
    good = telemetry_bytes(10)
    codec = MavlinkCodec()
    damaged = bytearray(good)
    damaged[20] ^= 0x55  # inside the first ATTITUDE payload
    junk = bytes(range(0, 250, 3))  # contains no 0xFD/0xFE
    unknown = bytearray(telemetry_bytes(1)[:12 + 9])  # a heartbeat
    unknown[7] = 0xEE  # message id 0x0000EE... -> unknown, CRC not checkable
    stream = junk + bytes(damaged) + bytes(unknown) + good[: len(good) // 2]
    samples = []
    for k in range(0, len(stream), 7):  # arbitrary chunking, like a serial port
        samples += vehicle_samples(codec, stream[k:k + 7])
    s = codec.statistics()
    assert s.garbage_bytes >= len(junk)
    assert s.bad_crc + s.unknown_ids >= 2
    assert sum(isinstance(x, Attitude) for x in samples) >= 10 - 1 + 4


def test_sequence_gaps_are_lost_packets():
    mav, sink = vehicle()
    chunks = []
    for i in range(10):
        mav.send(mavlink.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0))
        chunks.append(bytes(sink.buf))
        sink.buf.clear()
    codec = MavlinkCodec(vehicle_system=1)
    vehicle_samples(codec, b"".join(c for k, c in enumerate(chunks) if k not in (3, 4, 7)))
    assert codec.statistics().packets_lost == 3


def test_nan_fields_are_counted_and_skipped():
    mav, sink = vehicle()
    mav.send(mavlink.MAVLink_attitude_message(1, math.nan, 0, 0, 0, 0, 0))
    mav.send(mavlink.MAVLink_vfr_hud_message(math.inf, 0, 0, 0, 0, 0))
    mav.send(mavlink.MAVLink_attitude_message(2, 0.1, 0, 0, 0, 0, 0))
    codec = MavlinkCodec(vehicle_system=1)
    out = vehicle_samples(codec, bytes(sink.buf))
    assert [s.phi for s in out] == [pytest.approx(0.1)]
    assert codec.statistics().non_finite == 2


def test_bulk_decoder_matches_pymavlink(sitl_flight):
    data = sitl_flight.read_bytes()[:300_000]
    frames = split_tlog(data)
    mav = mavlink.MAVLink(None)
    for msg_id in np.unique(frames.msg_id)[:40].tolist():
        idx = np.flatnonzero(frames.msg_id == msg_id)[:50]
        arr = decode_frames(frames, idx)
        for row, k in zip(arr, idx.tolist(), strict=True):
            s = int(frames.start[k])
            total = int(frames.header_len[k] + frames.payload_len[k] + 2)
            m = mav.decode(bytearray(data[s:s + total]))
            for name in m.ordered_fieldnames:
                theirs = getattr(m, name)
                ours = row[name]
                if isinstance(theirs, bytes | str):
                    theirs = theirs.encode() if isinstance(theirs, str) else theirs
                    assert ours.rstrip(b"\0") == theirs.rstrip(b"\0")
                else:
                    np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))


# --- fuzz (bounded: hypothesis with a fixed example budget, derandomised) ----------------------

_VALID = telemetry_bytes(4) + telemetry_bytes(2, mavlink1=True)


def _mutated_chunks(mutations, chunk: int) -> list[bytes]:
    """``_VALID`` with ``data[pos] = value`` for each mutation, cut into ``chunk``-byte reads."""
    data = bytearray(_VALID)
    for pos, value in mutations:
        data[pos] = value
    return [bytes(data[k:k + chunk]) for k in range(0, len(data), chunk)]


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600))
def test_fuzz_stream_decoder_random_bytes(data):
    codec = MavlinkCodec()
    out = vehicle_samples(codec, data)
    assert isinstance(out, list)
    s = codec.statistics()
    assert s.bytes_received == len(data)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)), max_size=12),
       st.integers(1, 64))
def test_fuzz_stream_decoder_mutated_frames(mutations, chunk):
    codec = MavlinkCodec()
    out = []
    for piece in _mutated_chunks(mutations, chunk):
        out += vehicle_samples(codec, piece)
    for s in out:  # whatever got through is well-formed
        if isinstance(s, Attitude):
            assert np.all(np.isfinite(s.omega_b))
    if not mutations:
        assert sum(isinstance(s, Attitude) for s in out) == 6


def _tlog(payload: bytes) -> bytes:
    out = bytearray()
    mav = mavlink.MAVLink(None)
    k = 0
    while k < len(payload):
        m = mav.decode(bytearray(payload[k:k + (12 + payload[k + 1] if payload[k] == 0xFD
                                                  else 8 + payload[k + 1])]))
        buf = m.get_msgbuf()
        out += (1_700_000_000_000_000 + k).to_bytes(8, "big") + buf
        k += len(buf)
    return bytes(out)


_VALID_TLOG = _tlog(_VALID)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, len(_VALID_TLOG) - 1), st.integers(0, 255)), max_size=12),
       st.integers(0, len(_VALID_TLOG)))
def test_fuzz_tlog_splitter(mutations, cut):
    data = bytearray(_VALID_TLOG[:cut])
    for pos, value in mutations:
        if pos < len(data):
            data[pos] = value
    frames = split_tlog(bytes(data))
    mav = mavlink.MAVLink(None)
    for k in range(len(frames.start)):  # every frame it returns is a CRC-valid packet
        s = int(frames.start[k])
        total = int(frames.header_len[k] + frames.payload_len[k] + 2)
        mav.decode(bytearray(data[s:s + total]))
    c = frames.counts
    assert c["mavlink1"] + c["mavlink2"] == len(frames.start)
    if not mutations and cut == len(_VALID_TLOG):
        assert len(frames.start) == 12


def test_the_compass_of_imu_messages_is_a_magnetometer_sample_in_tesla():
    """SCALED_IMU / RAW_IMU carry the field in milligauss, HIGHRES_IMU in gauss; a vehicle
    without a compass sends zeros, which make no sample."""
    from companiond.core.samples import Imu, Magnetometer

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mavlink.MAVLink_heartbeat_message(1, 3, 0x51, 15, 4, 3),
        mavlink.MAVLink_scaled_imu_message(1000, 0, 0, -1000, 0, 0, 0, 224, 80, -528),
        mavlink.MAVLink_raw_imu_message(1_010_000, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_highres_imu_message(1_020_000, 0, 0, -9.8, 0, 0, 0, 0.2, -0.1, 0.45,
                                            1000.0, 0, 0, 20.0, 0x1FFF),
    ]
    data = b""
    for m in msgs:
        data += m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    out = vehicle_samples(MavlinkCodec(), data, 0.0)
    mags = [s for s in out if isinstance(s, Magnetometer)]
    assert [s.source for s in mags] == ["SCALED_IMU", "HIGHRES_IMU"]
    np.testing.assert_allclose(mags[0].mag_b, [224e-7, 80e-7, -528e-7])
    np.testing.assert_allclose(mags[1].mag_b, [0.2e-4, -0.1e-4, 0.45e-4], rtol=1e-6)
    assert mags[0].time_s == 1.0 and mags[1].time_s == pytest.approx(1.02)
    assert sum(isinstance(s, Imu) for s in out) == 3  # the IMU samples are all still there


# --- the direct decode of the hot telemetry: identical to pymavlink's ------------------------


_DOUBLE = struct.Struct("<d").pack


def _comparable(value):
    """A value for an exact ==: its type, floats by their bit pattern (NaN equals the same
    NaN, -0.0 is not 0.0), containers element-wise."""
    kind = type(value)
    if kind is float:
        return (kind, _DOUBLE(value))
    if kind is np.ndarray:
        return (kind, value.dtype.str, value.shape, value.tobytes())
    if kind is list or kind is tuple:
        return (kind, tuple(_comparable(v) for v in value))
    if kind is dict:
        return (kind, {k: _comparable(v) for k, v in value.items()})
    return (kind, value)


def _same(a: dict, b: dict) -> bool:
    return _comparable(a) == _comparable(b)


def _same_message(a, b) -> bool:
    """Same class, header and every attribute (fields, ``_msgbuf``, ``_payload``, ``_crc``,
    ``_signed``, ...)."""
    va, vb = dict(vars(a)), dict(vars(b))
    ha, hb = va.pop("_header", None), vb.pop("_header", None)
    return (type(a) is type(b) and (ha is None) == (hb is None)
            and (ha is None or vars(ha) == vars(hb)) and _same(va, vb))


def _sample_fields(s) -> dict:
    return {f: getattr(s, f) for f in s.__dataclass_fields__}


def _mav_counters(codec):
    mav = codec.mav
    return (mav.total_bytes_received, mav.total_packets_received, mav.total_receive_errors,
            mav.buf_len())


def _decode_both(chunks, **kw):
    """The same bytes through the direct decode and through pymavlink only: messages
    (class, every attribute, header), samples, statistics and pymavlink's own counters
    must be the same. Returns the direct decode's (messages, samples, statistics)."""
    results = []
    for direct in (True, False):
        codec = MavlinkCodec(clock=lambda: 7.0, direct_decode=direct, **kw)
        msgs, samples = [], []
        for c in chunks:
            got = codec.decode(c, 7.0)
            msgs += [packet.message for packet in got]
            for packet in got:
                samples += packet.samples
        results.append((msgs, samples, codec.statistics(), _mav_counters(codec)))
    (fm, fs, fstat, fc), (sm, ss, sstat, sc) = results
    assert len(fm) == len(sm)
    for a, b in zip(fm, sm, strict=True):
        assert _same_message(a, b), (a, b)
    assert len(fs) == len(ss)
    for a, b in zip(fs, ss, strict=True):
        assert type(a) is type(b) and _same(_sample_fields(a), _sample_fields(b)), (a, b)
    assert fstat == sstat
    assert fc == sc
    return fm, fs, fstat


_FORMAT_VALUES = {
    "B": st.integers(0, 255), "b": st.integers(-128, 127), "H": st.integers(0, 65535),
    "h": st.integers(-32768, 32767), "I": st.integers(0, 2**32 - 1),
    "i": st.integers(-2**31, 2**31 - 1), "Q": st.integers(0, 2**64 - 1),
    "q": st.integers(-2**63, 2**63 - 1), "f": st.floats(width=32),  # NaN and inf included
    "d": st.floats(),
}
_DIRECT_CLASSES = [mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{n}")]
                   for n in DIRECT_TYPES]


def _field_values(cls):
    """Values in the constructor's (XML) order; zeros often, so MAVLink 2 truncates."""
    wire = cls.unpacker.format.lstrip("<")
    per_wire = [_FORMAT_VALUES[c] for c in wire]
    return st.tuples(*(st.one_of(st.just(0), per_wire[k]) for k in cls.orders))


@st.composite
def _direct_frames(draw):
    """(packet bytes, message class) of a direct type, MAVLink 1 or 2, any ids."""
    cls = draw(st.sampled_from(_DIRECT_CLASSES))
    values = draw(_field_values(cls))
    mav = mavlink.MAVLink(None, srcSystem=draw(st.integers(0, 255)),
                          srcComponent=draw(st.integers(0, 255)))
    mav.seq = draw(st.integers(0, 255))
    return bytes(cls(*values).pack(mav, force_mavlink1=draw(st.booleans()))), cls


def _reframe(packet: bytes, payload: bytes, **header: int) -> bytes:
    """``packet`` with another payload, length and a correct CRC (and, MAVLink 2, other
    ``incompat`` / ``compat`` flags)."""
    cls = mavlink.mavlink_map[packet[5] if packet[0] == 0xFE
                              else packet[7] | packet[8] << 8 | packet[9] << 16]
    hlen = 6 if packet[0] == 0xFE else 10
    head = bytearray(packet[:hlen])
    head[1] = len(payload)
    for name, k in (("incompat", 2), ("compat", 3)):
        if name in header:
            head[k] = header[name]
    crc = mavlink.x25crc(bytes(head[1:]) + payload + bytes((cls.crc_extra,))).crc
    return bytes(head) + payload + struct.pack("<H", crc)


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_direct_frames(), min_size=1, max_size=6), st.data())
def test_direct_decode_is_pymavlinks_for_any_field_values(frames, data):
    """NaN/inf floats, integer extremes, truncated payloads, MAVLink 1 and 2, any system,
    component and sequence number, bad CRCs, payloads cut shorter or longer than the wire
    size, unknown ids, any compat / incompat flags, one datagram or split anywhere: what
    comes out is what pymavlink gives."""
    packets = []
    for packet, cls in frames:
        hlen = 6 if packet[0] == 0xFE else 10
        payload = packet[hlen:-2]
        how = data.draw(st.sampled_from(("as is", "bad crc", "short", "long", "unknown id",
                                         "compat", "incompat")))
        if how == "bad crc":
            k = data.draw(st.integers(1, len(packet) - 1))
            packet = packet[:k] + bytes((packet[k] ^ data.draw(st.integers(1, 255)),)) + \
                packet[k + 1:]
        elif how == "short" and len(payload) > 1:
            packet = _reframe(packet, payload[:data.draw(st.integers(1, len(payload) - 1))])
        elif how == "long" and packet[0] == 0xFD:
            extra = data.draw(st.binary(min_size=1, max_size=255 - cls.unpacker.size))
            packet = _reframe(packet, payload + bytes(cls.unpacker.size - len(payload)) + extra)
        elif how in ("compat", "incompat") and packet[0] == 0xFD:
            packet = _reframe(packet, payload, **{how: data.draw(st.integers(0, 255))})
        elif how == "unknown id" and packet[0] == 0xFD:
            packet = packet[:7] + b"\xee\xee\x00" + packet[10:]
        packets.append(packet)
    stream = b"".join(packets)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=3)))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    first = frames[0][0]
    system = first[3] if first[0] == 0xFE else first[5]
    _decode_both(chunks, vehicle_system=data.draw(st.sampled_from((None, system))))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)), max_size=12),
       st.integers(1, 64))
def test_direct_decode_counts_bad_input_as_pymavlink_does(mutations, chunk):
    """Garbage, bad CRCs, bad lengths and flags, cut frames: the same drops and counts."""
    out = _decode_both(_mutated_chunks(mutations, chunk))
    if not mutations:
        assert sum(isinstance(x, Attitude) for x in out[1]) == 6


def test_direct_decode_of_truncated_and_extension_free_payloads():
    """MAVLink 2 strips trailing zeros (one kept) and a MAVLink 1 sender may omit the
    extension fields: both are zero-padded to the full wire size, as pymavlink does."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_attitude_message(1000, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_gps_raw_int_message(5, 3, 1, 2, 3, 4, 5, 6, 7, 8)]
    packets = [m.pack(mav) for m in msgs]
    assert [p[1] for p in packets] == [1, 8, 30]  # truncated: 1 of 28, 8 of 28, 30 of 52
    v1 = mavlink.MAVLink_gps_raw_int_message(5, 3, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13)
    v1 = v1.pack(mav, force_mavlink1=True)
    packets.append(_reframe(v1, v1[6:6 + 30]))  # a MAVLink 1 sender without the extensions
    _, samples, stats = _decode_both(packets, vehicle_system=1)
    assert stats.packets_received == 4 and stats.bad_crc == 0 and stats.mavlink1_packets == 1
    gps = [s for s in samples if isinstance(s, GpsFix)]
    assert len(gps) == 2


def test_direct_decode_bypasses_pymavlinks_parser():
    """The hot types really are decoded directly (else the comparisons above compare
    pymavlink with itself); other messages and bad frames still reach pymavlink."""
    codec = MavlinkCodec(vehicle_system=1)
    seen = []
    parse = codec.mav.parse_buffer
    codec.mav.parse_buffer = lambda data: seen.append(bytes(data)) or parse(data)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hot = [mavlink.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0),
           mavlink.MAVLink_scaled_imu_message(10, 1, 2, 3, 4, 5, 6, 0, 0, 0, 0),
           mavlink.MAVLink_vfr_hud_message(20.0, 21.0, 90, 55, 584.0, 0.1)]
    data = b"".join(m.pack(mav) for m in hot)
    hb = mavlink.MAVLink_heartbeat_message(1, 3, 0x51, 15, 4, 3).pack(mav)
    out = vehicle_samples(codec, data + hb + data, 0.0)
    assert [type(s).__name__ for s in out] == ["Attitude", "Imu", "VfrHud", "Heartbeat",
                                               "Attitude", "Imu", "VfrHud"]
    assert seen == [hb]
    bad = bytearray(hot[0].pack(mav))
    bad[-1] ^= 1
    assert vehicle_samples(codec, bytes(bad), 0.0) == [] and seen[-1] == bytes(bad)
    assert codec.statistics().bad_crc == 1


def test_direct_decode_with_signing_goes_through_pymavlink():
    key = bytes(range(32))
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytearray(key)
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    signed = b"".join(mavlink.MAVLink_attitude_message(i, 0.1, 0, 0, 0, 0, 0).pack(signer)
                      for i in range(3))
    # keyed: pymavlink checks the signatures; unkeyed: signed frames are pymavlink's too
    _, samples, stats = _decode_both([signed, telemetry_bytes(2)], signing_key=key,
                                        vehicle_system=1)
    assert stats.signature_rejected == 4 and len(samples) == 3
    _, samples, stats = _decode_both([signed, telemetry_bytes(2)], vehicle_system=1)
    assert stats.signature_rejected == 0 and len(samples) == 3 + 4
    codec = MavlinkCodec(vehicle_system=1)  # a key installed after construction counts too
    codec.mav.signing.secret_key = bytearray(key)
    assert len(vehicle_samples(codec, telemetry_bytes(2) + signed, 0.0)) == 3
    assert codec.statistics().signature_rejected == 4


def _packets(data: bytes) -> list[bytes]:
    f = split_tlog(data)
    out = []
    for s, h, n in zip(f.start.tolist(), f.header_len.tolist(), f.payload_len.tolist(),
                       strict=True):
        out.append(data[s:s + h + n + 2 + (13 if h == 10 and data[s + 2] & 1 else 0)])
    return out


@pytest.mark.slow
def test_direct_decode_of_every_frame_of_the_sitl_flight(sitl_flight):
    """Every frame of the real ArduPlane SITL flight, one datagram per packet and as a
    stream cut in 1000-byte reads (frames split across reads): identical either way."""
    packets = _packets(sitl_flight.read_bytes())
    msgs, _, stats = _decode_both(packets)
    assert stats.packets_received == len(packets) > 70_000
    types = {m.get_type() for m in msgs}
    assert {"ATTITUDE", "SCALED_IMU", "GLOBAL_POSITION_INT", "VFR_HUD", "GPS_RAW_INT"} <= types
    stream = b"".join(packets[:5000])
    _decode_both([stream[k:k + 1000] for k in range(0, len(stream), 1000)])


def test_direct_decode_of_every_frame_of_a_real_flight(real_data):
    """A real ArduPlane flight (ALFA carbonZ, MAVLink 1 with RAW_IMU, SCALED_IMU2,
    GPS_RAW_INT), every frame: identical either way."""
    tlogs = sorted((real_data / "alfa-no-failure").glob("*.tlog"))
    if not tlogs:
        pytest.skip("no ALFA tlog in the real data")
    packets = _packets(tlogs[0].read_bytes())
    msgs, _, stats = _decode_both(packets)
    assert stats.packets_received == len(packets) and stats.mavlink1_packets > 10_000
    assert {"RAW_IMU", "SCALED_IMU2", "GPS_RAW_INT"} <= {m.get_type() for m in msgs}
