"""``companiond modes``: the stability report, its JSON form and its errors."""

from __future__ import annotations

import json
import math

import pytest

from companiond.cli import main


def test_report_lists_trim_and_the_five_modes(capsys):
    assert main(["modes"]) == 0
    out = capsys.readouterr().out
    assert "Va 25.00 m/s" in out  # the Aerosonde's default airspeed
    for name in ("short period", "phugoid", "roll subsidence", "spiral", "Dutch roll",
                 "short-period approximation", "roll subsidence from L_p",
                 "Spiral criterion", "spirally unstable"):
        assert name in out


def test_json_report(capsys):
    assert main(["modes", "--json", "--va", "22", "--gamma", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["trim"]["Va"] == 22.0
    assert doc["trim"]["gamma"] == pytest.approx(math.radians(2.0))
    assert doc["trim"]["residual"] < 1e-8
    assert [m["name"] for m in doc["modes"]] == [
        "short period", "phugoid", "roll subsidence", "spiral", "Dutch roll"]
    assert doc["longitudinal"]["states"] == ["u", "w", "q", "theta", "h"]
    assert len(doc["lateral"]["A"]) == 5
    assert "a_phi1" in doc["transfer_function_coefficients"]


def test_turn_report(capsys):
    assert main(["modes", "--radius", "-150"]) == 0
    assert "coordinated left turn, radius 150 m" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [(["--va", "90"], "throttle"), (["--va", "-1"], "--va"), (["--gamma", "95"], "--gamma"),
     (["--airframe", "no-such-plane"], "no-such-plane"), (["--radius", "0"], "--radius")],
)
def test_bad_input_is_one_line_exit_2(capsys, argv, fragment):
    assert main(["modes", *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err
    assert err.count("\n") == 1


def test_unreadable_recording_is_one_line_naming_the_file_once(capsys, tmp_path):
    missing = tmp_path / "flight.tlog"
    assert main(["modes", "--recording", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.count(str(missing)) == 1




def test_recording_json_reports_status_and_reason(capsys, real_data):
    # a real 6 s UAV-ART elevator doublet: no phugoid can be fitted, and the JSON says why
    path = real_data / "uavart-doublets" / "maneuvers" / "2022_05_07_11_13_57_el_1.csv"
    assert main(["modes", "--recording", str(path), "--airframe",
                 "companiond/diagnose/airframes/uavart.toml", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["phugoid"]["status"] == "not found" and "30 s" in doc["phugoid"]["reason"]
    assert doc["short_period"]["status"] in ("identified", "unresolved")
    assert doc["predicted"]["short_period"]["omega_n_rad_s"] > 0
    assert all("status" in ev for ev in doc["short_period"]["events"])
