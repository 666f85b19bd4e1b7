"""A steady wind's vertical component is claimed only with evidence of its own (issue 10).

In the windowed simulations a vertical wind and a lift or thrust model error are nearly the
same thing (explain._vertical_wind). On the real-firmware ArduPlane SITL flight (true wind
4 m/s from 30 deg, no vertical wind), identified on its first part and diagnosed on the
rest, the free fit gives a vertical wind of about -0.6 m/s, which changes with airspeed as
a lift error does; EKF3's WIND carries no vertical estimate (speed_z = 0). It used to be
claimed; now the horizontal wind is claimed and the vertical part held at 0 with its reason.

The positive control: two sim-bridge flights in the same 0.8 m/s downdraft, at 19 and at
30 m/s, written as contract CSV (which has no WIND columns, so no autopilot estimate to lean
on) and joined with a gap between them, against the right airframe. The vertical wind is
claimed from the recording's own evidence: the same value at both airspeeds, where a lift
error would have given values about 1.6x apart.
"""

from __future__ import annotations

import csv
import math

import pytest

from companiond.diagnose import ConcealedEffect as E
from companiond.diagnose import diagnose_recording, fly, write_recording
from companiond.diagnose.identify import identify_airframe
from companiond.model.airframe import load_airframe

SPLIT_S = 150.0


def _wind(doc):
    return [f for f in doc["findings"] if f["effect"] == "wind"]


def test_sitl_vertical_wind_is_not_claimed_without_its_own_evidence(sitl_flight):
    if not sitl_flight.exists():
        pytest.skip("SITL recording not available")
    ident = identify_airframe(f"{sitl_flight}@0:{SPLIT_S:g}", load_airframe("aerosonde"))
    doc = diagnose_recording(f"{sitl_flight}@{SPLIT_S:g}:", ident.airframe, "identified").document
    claimed = [f for f in _wind(doc) if f["significant"]]
    assert claimed, [f["explanation"] for f in doc["findings"]]
    w = claimed[0]
    # the horizontal wind is found: 4 m/s from 30 deg is NED (-3.46, -2.00)
    assert math.hypot(w["params"]["wn"] + 4 * math.cos(math.radians(30)),
                      w["params"]["we"] + 4 * math.sin(math.radians(30))) < 0.5, w["params"]
    # the vertical one is not claimed: held at 0, with the free fit's value and the reason
    assert w["params"]["wd"] == 0.0
    held = w["held"]["wd"]
    assert held["fitted"] < -0.3  # what used to be claimed (truth 0)
    assert "airspeed" in held["reason"] or "throttle" in held["reason"] or "upwind" in held["reason"]
    assert "held at 0" in w["explanation"]


def _join_csv(parts, path, gap_s=5.0):
    """The contract CSVs one after the other, ``gap_s`` apart (the tool cuts gaps over 1 s)."""
    rows, header, t_next = [], None, 0.0
    for part in parts:
        with open(part, newline="") as fh:
            reader = csv.DictReader(fh)
            header = header or reader.fieldnames
            block = list(reader)
        t0, t_last = float(block[0]["time_s"]), t_next
        for row in block:
            t_last = t_next + float(row["time_s"]) - t0
            rows.append({**row, "time_s": f"{t_last:.4f}"})
        t_next = t_last + gap_s
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)
    return path


def test_a_real_downdraft_is_claimed_on_the_recordings_own_evidence(tmp_path):
    wind = [E("wind", None, {"wn": 3.0, "we": -2.0, "wd": 0.8})]
    parts = [write_recording(fly("aerosonde", wind, duration_s=30.0, seed=40 + i, Va_trim=va),
                             tmp_path / f"va{va:.0f}.csv") for i, va in enumerate((19.0, 30.0))]
    path = _join_csv(parts, tmp_path / "two_speeds.csv")
    doc = diagnose_recording(path, load_airframe("aerosonde"), "aerosonde").document
    claimed = [f for f in _wind(doc) if f["significant"]]
    assert claimed, [f["explanation"] for f in doc["findings"]]
    assert claimed[0]["params"]["wd"] == pytest.approx(0.8, abs=0.15)
    assert "held" not in claimed[0]
