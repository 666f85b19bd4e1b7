"""From a recording to the aligned arrays the diagnosis works on.

Theory of operation
-------------------
1. Read the recording's signals (hal.recording.load_signals: tlog, bin, csv, ALFA folders).
2. Put every signal on one uniform time grid (the attitude stream's rate, at most 50 Hz),
   interpolating across short gaps only; longer gaps split the flight.
3. Map servo outputs to deflections through the airframe's servo map, overridden by the
   recording's own SERVOn_* parameters (airframe.md).
4. Check the air data: a pitot that reads zero or a constant while the aircraft moves is
   reported and the airspeed channel is dropped (never turned into an effect).
5. Find the airborne segments: moving faster than a third of the cruise speed, above the
   lowest altitude of the flight, not on a gap.

The result, :class:`Flight`, carries :class:`~companiond.diagnose.model.FlightArrays` plus the
airborne mask, the autopilot's own wind estimate when present (evidence, not truth), the
noise level of every channel estimated from the data, and notes for the report.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companiond.diagnose.model import OUTPUT_CHANNELS, FlightArrays
from companiond.model.airframe import Airframe, servo_map_from_params, surfaces_from_pwm
from companiond.model.frames import ned_from_geodetic

__all__ = ["Flight", "RecordingUnusable", "flight_from_series", "load_flight", "noise_floor"]

_GAP_S = 1.0  # [s] longer holes in the attitude stream split the flight (no interpolation)
_MAX_RATE_HZ = 50.0
_MIN_RATE_HZ = 2.0
_MIN_DURATION_S = 5.0  # two 3-s windows at least (a UAV-ART doublet lasts 5-11 s)


class RecordingUnusable(ValueError):  # noqa: N818 (reads as a statement: the recording is unusable)
    """A recording the diagnosis cannot use; the message is one line naming file and problem."""


@dataclass(frozen=True, slots=True)
class Flight:
    """A recording prepared for diagnosis (SI units, radians, NED, body FRD)."""

    path: str
    arrays: FlightArrays
    airborne: np.ndarray  # (K,) bool
    noise: dict[str, float]  # channel -> white-noise standard deviation estimated from data
    channels: tuple[str, ...]  # channels that are present and usable
    wind_autopilot: np.ndarray | None  # (K, 3) the autopilot's wind estimate [m/s, NED]
    native_rate_hz: float
    notes: tuple[str, ...] = ()
    pitot_ok: bool = True
    extra: dict = field(default_factory=dict)

    @property
    def time_s(self) -> np.ndarray:
        return self.arrays.time_s

    @property
    def duration_s(self) -> float:
        return float(self.arrays.time_s[-1] - self.arrays.time_s[0])


def _read_signals(path: Path, airframe: Airframe):
    """Native-rate series (name -> (t, values)), parameters and servo map of a recording.

    One reader: hal.recording (tlog, DataFlash bin, recording.md CSV, ALFA folders). Its
    refusals and I/O or format errors become :class:`RecordingUnusable` with its own line;
    anything else is a reader bug and propagates as one (it is not hidden behind another
    reader's guess).
    """
    from hal.recording import RecordingError, load_signals

    try:
        sig = load_signals(path, airframe=airframe)
    except RecordingError as exc:
        text = str(exc).splitlines()[0] if str(exc) else f"{path}: unreadable"
        raise RecordingUnusable(text) from None
    except (OSError, EOFError, ValueError) as exc:  # truncated, undecodable, not a recording
        raise RecordingUnusable(f"{path}: cannot read: {type(exc).__name__}: {exc}") from None
    series = dict(sig.native) if sig.native else {
        k: (np.asarray(sig.time_s, float), np.asarray(v, float)) for k, v in sig.columns.items()}
    return series, dict(sig.params or {}), sig.servo_map, sig


def _finite_series(t: np.ndarray, y: np.ndarray):
    ok = np.isfinite(y) & np.isfinite(t)
    return t[ok], y[ok]


def _native_rate(t: np.ndarray, y: np.ndarray) -> float:
    tt, yy = _finite_series(t, y)
    if tt.size < 3:
        return 0.0
    # count changes, not repeats (a log resampled by a reader repeats held values)
    changes = np.count_nonzero(np.diff(yy) != 0) + 1
    return changes / max(tt[-1] - tt[0], 1e-9)


def _update_rate(t: np.ndarray, y: np.ndarray) -> float:
    """Rate at which a held stream (servo outputs) is updated [Hz].

    A command that does not change for a while (a steady servo, 1 us quantisation) still
    comes at its stream's rate: counting changes alone would call a quiet 50 Hz stream slow.
    The shortest regular interval between changes (their 10th percentile) is the update
    period; a slow stream resampled by a reader (repeated values) never changes faster.
    """
    tt, yy = _finite_series(t, y)
    if tt.size < 3:
        return 0.0
    tc = tt[1:][np.diff(yy) != 0]
    if tc.size < 10:
        return _native_rate(t, y)
    step = np.diff(tc)
    step = step[step > 0]
    if step.size == 0:
        return _native_rate(t, y)
    return max(_native_rate(t, y), 1.0 / float(np.percentile(step, 10)))


def _resample(t_grid, t, y, max_gap_s=_GAP_S):
    tt, yy = _finite_series(t, y)
    if tt.size < 2:
        return np.full(t_grid.shape, np.nan), np.zeros(t_grid.shape, bool)
    order = np.argsort(tt, kind="stable")
    tt, yy = tt[order], yy[order]
    out = np.interp(t_grid, tt, yy)
    idx = np.searchsorted(tt, t_grid)
    idx = np.clip(idx, 1, tt.size - 1)
    gap = (tt[idx] - tt[idx - 1]) > max_gap_s
    gap |= (t_grid < tt[0]) | (t_grid > tt[-1])
    out[gap] = np.nan
    return out, gap


def noise_floor(y: np.ndarray, dt: float) -> float:
    """White-noise standard deviation of a smooth signal sampled at ``dt`` [same unit as y].

    The third difference of a signal whose dynamics are slow compared with the sampling
    is almost pure noise: ``var(diff3) = 20 sigma^2`` for white noise. The median absolute
    deviation makes it robust to manoeuvre onsets.
    """
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if y.size < 10:
        return float("nan")
    d3 = np.diff(y, 3)
    mad = np.median(np.abs(d3 - np.median(d3))) * 1.4826
    return float(mad / math.sqrt(20.0))


def load_flight(path: str | Path, airframe: Airframe, rate_hz: float | None = None) -> Flight:
    """Read a recording and prepare it for diagnosis.

    Raises
    ------
    RecordingUnusable
        no such file, unreadable, no servo outputs, no attitude, too short, never airborne.
    """
    path, t_range = split_time_range(path)
    if not path.exists():
        raise RecordingUnusable(f"{path}: no such file")
    series, params, servo_map, signals = _read_signals(path, airframe)
    flight = flight_from_series(str(path), series, params, airframe, rate_hz, servo_map)
    # the raw signals too, for checks that work on the sensors' own streams (compatibility.py)
    flight.extra["signals"] = signals
    flight.extra["t_range_s"] = t_range
    if t_range is not None:
        t = flight.time_s
        inside = (t >= t_range[0]) & (t <= t_range[1])
        airborne = flight.airborne & inside
        if not np.any(airborne):
            raise RecordingUnusable(f"{path}: no airborne data between {t_range[0]} and {t_range[1]} s")
        flight = dataclasses.replace(flight, airborne=airborne,
                                     notes=(*flight.notes, f"only {t_range[0]:g}-{t_range[1]:g} s used"))
    return flight


def split_time_range(path) -> tuple[Path, tuple[float, float] | None]:
    """``flight.tlog@60:140`` -> (``flight.tlog``, (60, 140)): a part of a recording [s]."""
    text = str(path)
    if "@" in text and not Path(text).exists():
        head, _, rng = text.rpartition("@")
        try:
            a, b = (float(v) if v else d for v, d in zip(rng.split(":"), (-np.inf, np.inf), strict=True))
        except ValueError:
            raise RecordingUnusable(f"{text}: a time range is written FILE@START:END in seconds") from None
        return Path(head), (a, b)
    return Path(text), None


def _has(series, key) -> bool:
    return key in series and np.any(np.isfinite(series[key][1]))


def _servo_deflections(t_grid, series, params, airframe, name, servo_map=None):
    servos = servo_map or (servo_map_from_params(params, airframe.servos) if params else airframe.servos)
    pwm = {}
    for surface in ("aileron", "elevator", "throttle", "rudder"):
        ch = getattr(servos, surface).channel
        key = f"servo{ch}"
        if not _has(series, key):
            if surface == "throttle" and _has(series, "throttle"):
                continue
            if all(_has(series, k) for k in ("delta_e", "delta_a", "delta_r")):
                break
            raise RecordingUnusable(
                f"{name}: no servo outputs for the {surface} (SERVO{ch}); check the airframe's "
                "[servos] map or the recording's SERVOn_FUNCTION parameters"
            )
        # servo outputs are held values between samples (interpolated when the stream is fast)
        t, y = series[key]
        pwm[ch] = _resample(t_grid, t, y, 5.0)[0]
        pwm[ch] = _fill(pwm[ch])
    else:
        if servos.throttle.channel not in pwm:
            thr = _fill(_resample(t_grid, *series["throttle"], 5.0)[0])
            pwm[servos.throttle.channel] = servos.throttle.pwm_min + thr * (
                servos.throttle.pwm_max - servos.throttle.pwm_min)
        return surfaces_from_pwm(pwm, airframe, servos), servos
    # surface deflections logged directly (UAV-ART style)
    out = [_fill(_resample(t_grid, *series[k], 5.0)[0]) for k in ("delta_e", "delta_a", "delta_r")]
    if _has(series, "delta_t"):
        out.append(_fill(_resample(t_grid, *series["delta_t"], 5.0)[0]))
    elif _has(series, "throttle"):
        out.append(_fill(_resample(t_grid, *series["throttle"], 5.0)[0]))
    else:
        raise RecordingUnusable(f"{name}: no throttle in the recording")
    return np.column_stack(out), servos


def _fill(y):
    """Hold the first/last finite value over the ends (servo streams start late)."""
    y = np.asarray(y, float)
    ok = np.isfinite(y)
    if not np.any(ok) or np.all(ok):
        return y
    idx = np.arange(y.size)
    return np.interp(idx, idx[ok], y[ok])


def flight_from_series(name, series, params, airframe: Airframe, rate_hz=None, servo_map=None) -> Flight:
    """:func:`load_flight` on series already read (``series``: name -> (time_s, values))."""
    notes: list[str] = []
    for need in ("phi", "theta", "psi"):
        if not _has(series, need):
            raise RecordingUnusable(f"{name}: no attitude ({need}) in the recording")
    t0 = min(float(np.nanmin(t)) for t, _ in series.values() if len(t))
    series = {k: (np.asarray(t, float) - t0, np.asarray(v, float)) for k, (t, v) in series.items()}
    att_rate = _native_rate(*series["phi"])
    rate_rates = _native_rate(*series["p"]) if "p" in series else 0.0
    native = max(att_rate, rate_rates)
    if native < _MIN_RATE_HZ:
        raise RecordingUnusable(f"{name}: attitude stream at {native:.1f} Hz is too slow to diagnose")
    grid_rate = float(rate_hz or min(_MAX_RATE_HZ, max(10.0, round(native))))
    tt, _ = _finite_series(*series["phi"])
    t_grid = np.arange(tt[0], tt[-1], 1.0 / grid_rate)
    if t_grid.size < grid_rate * _MIN_DURATION_S:
        raise RecordingUnusable(f"{name}: too short ({t_grid.size / grid_rate:.1f} s of attitude; "
                                f"need {_MIN_DURATION_S:.0f} s)")
    if native < 8:
        notes.append(f"attitude stream at {native:.1f} Hz only: fast modes are not resolved")
    gap_s = max(_GAP_S, 2.5 / native)

    def grid(key, max_gap=gap_s):
        return _resample(t_grid, *series[key], max_gap)

    phi, g1 = grid("phi")
    theta, g2 = grid("theta")
    tp, yp = _finite_series(*series["psi"])
    psi = np.interp(t_grid, tp, np.unwrap(yp))
    gap_any = g1 | g2
    dt = 1.0 / grid_rate
    if all(_has(series, k) for k in ("p", "q", "r")):
        omega = np.column_stack([grid(k)[0] for k in ("p", "q", "r")])
    else:
        notes.append("no body rates in the recording: derived from the attitude")
        phid, thd, psid = (np.gradient(a, dt) for a in (phi, theta, psi))
        omega = np.column_stack([
            phid - np.sin(theta) * psid,
            np.cos(phi) * thd + np.sin(phi) * np.cos(theta) * psid,
            -np.sin(phi) * thd + np.cos(phi) * np.cos(theta) * psid,
        ])
    gap_any |= ~np.all(np.isfinite(omega), axis=1)

    # ground velocity: recorded, or differentiated from position
    if all(_has(series, k) for k in ("vn", "ve", "vd")):
        v_ned = np.column_stack([grid(k, 3.0)[0] for k in ("vn", "ve", "vd")])
    elif all(_has(series, k) for k in ("lat", "lon", "alt")):
        lat, lon, alt = (grid(k, 3.0)[0] for k in ("lat", "lon", "alt"))
        ok = np.isfinite(lat)
        ned = ned_from_geodetic(lat, lon, alt, lat[ok][0], lon[ok][0], alt[ok][0])
        v_ned = np.gradient(ned, dt, axis=0)
        notes.append("no ground velocity in the recording: differentiated from position")
    else:
        raise RecordingUnusable(f"{name}: no ground velocity (vn, ve, vd) and no position")
    gap_any |= ~np.all(np.isfinite(v_ned), axis=1)

    # airspeed: usable only when it moves with the flight
    Va = np.full(t_grid.size, np.nan)
    pitot_ok = False
    gs = np.linalg.norm(np.nan_to_num(v_ned), axis=1)
    if _has(series, "Va"):
        Va_g, _ = grid("Va", 3.0)
        moving = gs > 5.0
        if np.count_nonzero(moving) > 10:
            va_m = Va_g[moving]
            if not np.any(np.isfinite(va_m)) or np.nanmax(va_m) < 1.0:
                notes.append("airspeed reads zero while the aircraft moves: dead pitot, Va not used")
            elif np.nanstd(va_m) < 0.05:
                notes.append(f"airspeed is constant at {np.nanmean(va_m):.1f} m/s while the aircraft "
                             "moves: stuck pitot, Va not used")
            else:
                Va = Va_g
                pitot_ok = True
    else:
        notes.append("no airspeed in the recording")

    accel = np.full((t_grid.size, 3), np.nan)
    if all(_has(series, k) for k in ("ax", "ay", "az")):
        accel = np.column_stack([grid(k)[0] for k in ("ax", "ay", "az")])

    delta, servos = _servo_deflections(t_grid, series, params, airframe, name, servo_map)
    gap_any |= ~np.all(np.isfinite(delta), axis=1)

    # autopilot wind estimate (evidence)
    wind_ap = None
    if all(_has(series, k) for k in ("wind_n", "wind_e")):
        wn = grid("wind_n", 5.0)[0]
        we = grid("wind_e", 5.0)[0]
        wd = grid("wind_d", 5.0)[0] if _has(series, "wind_d") else np.zeros_like(wn)
        wind_ap = np.column_stack([wn, we, np.nan_to_num(wd)])

    # airborne: moving well, above the ground phase of the flight (if any), no gap
    speed = np.where(np.isfinite(Va), Va, gs)
    cruise = np.nanpercentile(speed, 75) if np.any(np.isfinite(speed)) else 0.0
    airborne = np.nan_to_num(speed) > max(5.0, cruise / 3.0)
    if _has(series, "alt"):
        alt = grid("alt", 3.0)[0]
        still = ~airborne & np.isfinite(alt)
        if np.count_nonzero(still) > grid_rate:  # a ground phase: its altitude is the field's
            ground = np.nanmedian(alt[still])
            airborne &= np.nan_to_num(alt - ground, nan=0.0) > 3.0
    airborne &= ~gap_any
    n_gap = int(np.count_nonzero(gap_any))
    if n_gap > grid_rate:
        notes.append(f"{n_gap / grid_rate:.1f} s of gaps in the streams, excluded")
    if not np.any(airborne):
        raise RecordingUnusable(f"{name}: no airborne segment found")

    servo_keys = [k for k in series if k.startswith("servo")] or [
        k for k in ("delta_e", "delta_a", "delta_r") if k in series]
    servo_rate = max((_update_rate(*series[k]) for k in servo_keys), default=native)
    if servo_rate < 25.0:
        notes.append(f"servo outputs at {servo_rate:.0f} Hz: commands interpolated between samples")
    arrays = FlightArrays(time_s=t_grid, delta_cmd=np.nan_to_num(delta), input_hold=servo_rate >= 25.0,
                          euler=np.column_stack([phi, theta, psi]),
                          omega_b=np.nan_to_num(omega), v_ned=np.nan_to_num(v_ned), Va=Va, accel_b=accel)
    meas = arrays.measured()
    noise = {}
    for j, ch in enumerate(OUTPUT_CHANNELS):
        noise[ch] = noise_floor(meas[airborne, j], dt)
    channels = [c for c in ("p", "q", "r", "phi", "theta", "psi", "Va", "vn", "ve", "vd")
                if np.mean(np.isfinite(meas[airborne, OUTPUT_CHANNELS.index(c)])) > 0.9]
    return Flight(path=str(name), arrays=arrays, airborne=airborne, noise=noise,
                  channels=tuple(channels), wind_autopilot=wind_ap, native_rate_hz=native,
                  notes=tuple(notes), pitot_ok=pitot_ok,
                  extra={"servo_map": servos, "t0_s": t0, "rates": {"attitude": att_rate},
                         "servo_rate_hz": float(servo_rate)})
