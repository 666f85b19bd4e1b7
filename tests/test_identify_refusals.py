"""``identify`` refuses to write what it cannot know.

- A coefficient the flight does not determine keeps the template's value in the airframe
  written, and its comment says so (never the unresolved estimate).
- An identified airframe whose own fit (diagnose's windowed cost, the same windows and wind)
  is worse than the template's is not written: one line on stderr, exit 2.

The flights are sim-bridge tlogs of the Aerosonde (closed loop, 20 s: too short to excite
every coefficient).
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from companiond.diagnose.read import load_flight
from companiond.identify.coefficients import value_of
from companiond.identify.fit import identify_flight
from companiond.identify.result import Identified
from companiond.model.airframe import airframe_to_toml, load_airframe
from sim_bridge.recordings import fly, write_recording

AEROSONDE = load_airframe("aerosonde")


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    path = write_recording(fly("aerosonde", (), duration_s=20.0, seed=0),
                           tmp_path_factory.mktemp("refusals") / "healthy.tlog")
    return path, identify_flight(load_flight(path, AEROSONDE), AEROSONDE)


def test_an_undetermined_coefficient_keeps_the_template_value_in_the_file(short_flight, tmp_path):
    _, ide = short_flight
    assert ide.held, "20 s of closed-loop flight leaves some coefficient undetermined"
    for name in ide.held:
        assert name not in ide.values
        if name.startswith("servos."):
            continue
        assert value_of(ide.airframe, name) == value_of(AEROSONDE, name), (name, ide.held[name])
    text = airframe_to_toml(ide.airframe, comments=ide.comments())
    for name in ide.held:
        line = next((ln for ln in text.splitlines() if ln.startswith(f"{name.split('.')[-1]} =")), None)
        if line is None or name.startswith("propulsion."):
            continue
        assert "template value kept" in line or "not identified" in line, line
        assert "identified by" not in line, line


def test_the_template_comparison_is_measured_on_the_same_windows(short_flight):
    _, ide = short_flight
    assert ide.method["template_window_cost"] > 0.0
    assert ide.method["identified_window_cost"] > 0.0


def _identified_with_costs(template_cost: float, identified_cost: float) -> Identified:
    return Identified(AEROSONDE, {}, {}, {}, 100, "flight.tlog",
                      method={"template_window_cost": template_cost,
                              "identified_window_cost": identified_cost})


def test_a_fit_worse_than_the_template_is_refused_in_one_line():
    line = _identified_with_costs(5.0, 7.5).worse_than_template()
    assert line is not None and "\n" not in line
    assert "worse than the template" in line and "7.5" in line and "not written" in line
    assert _identified_with_costs(5.0, 4.0).worse_than_template() is None
    assert Identified(AEROSONDE, {}, {}, {}, 100, "x").worse_than_template() is None  # not measured


def test_the_command_exits_2_and_writes_nothing_when_the_template_fits_better(short_flight, tmp_path):
    """The template is the true aircraft here; a template that flies the data better than
    anything identified from it is what the refusal is for. Whichever the measurement gives,
    the command's exit and file must agree with it."""
    path, ide = short_flight
    out = tmp_path / "ident.toml"
    proc = subprocess.run([sys.executable, "-m", "companiond", "identify", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    if ide.worse_than_template() is not None:
        assert proc.returncode == 2, proc.stderr
        assert not out.exists()
        assert len(proc.stderr.strip().splitlines()) == 1 and "worse than the template" in proc.stderr
    else:
        assert proc.returncode == 0, proc.stderr
        assert out.exists()
