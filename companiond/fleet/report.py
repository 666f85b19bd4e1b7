"""The fleet report: what many flights of many vehicles show that one flight cannot.

Theory of operation
-------------------
Each recording's ``companiond.diagnose/1`` document (contracts/diagnose.md) gives, in its
findings, the identified parameters with their uncertainties: control effectiveness per
surface, parasitic drag, thrust, the airspeed sensor's scale, the accelerometer and gyro
biases. A flight whose findings do not name a parameter flew it at the airframe's nominal
value to the diagnosis's resolution, and counts as nominal (marked ``found: false``).

Recordings are grouped by vehicle and ordered by date (:func:`vehicle_and_date`). A vehicle
is compared with the vehicles of its own aircraft type (the airframe it was diagnosed
against: a Cessna's drag is not an Aerosonde's). For every parameter and aircraft type the
fleet's centre is the median over every flight of every vehicle of that type and its
scatter 1.4826 x the median absolute deviation (robust: the few vehicles that drift do not
widen it). A flight lies outside the scatter when it is further from the centre than
``max(SCATTER_K x scatter, SIGMA_K x its own uncertainty, the parameter's resolution)``;
the resolution (:data:`PARAMETERS`) is the smallest change the report names, since a
healthy fleet whose findings are all nominal has no scatter at all. A vehicle is named
when its flights leave the scatter on :data:`PERSIST` consecutive flights up to its last
one (a trend, not one odd flight), with the flight where that run starts. Each vehicle's
trend is the least-squares slope per flight with its standard error.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FLEET_SCHEMA", "PARAMETERS", "Parameter", "fleet_report", "flight_parameters",
           "summary_lines", "vehicle_and_date", "write_fleet_report"]

FLEET_SCHEMA = "companiond.fleet/1"
#: Outside the scatter: beyond this many robust standard deviations of the fleet ...
SCATTER_K = 4.0
#: ... and this many of the flight's own uncertainty.
SIGMA_K = 3.0
#: Consecutive flights outside the scatter, up to the last one, that make a trend.
PERSIST = 2
_MAD_TO_SIGMA = 1.4826  # a normal distribution's sigma over its median absolute deviation


@dataclass(frozen=True, slots=True)
class Parameter:
    """One identified parameter the report follows across flights."""

    name: str  # the report's key
    effect: str
    target: str | None
    param: str  # the finding's params key
    label: str
    unit: str
    nominal: float  # its value when no finding names it
    resolution: float  # the smallest departure from the fleet's centre the report names


PARAMETERS: tuple[Parameter, ...] = (
    # 4 %: below it a fitted effectiveness is within what an airframe file's throw describes
    Parameter("aileron_effectiveness", "control_effectiveness", "aileron", "gain",
              "aileron effectiveness", "x nominal", 1.0, 0.04),
    Parameter("elevator_effectiveness", "control_effectiveness", "elevator", "gain",
              "elevator effectiveness", "x nominal", 1.0, 0.04),
    Parameter("rudder_effectiveness", "control_effectiveness", "rudder", "gain",
              "rudder effectiveness", "x nominal", 1.0, 0.04),
    # a tenth of the Aerosonde's C_D_p (0.0437, Beard & McLain table E.2)
    Parameter("parasitic_drag", "drag_error", None, "delta_C_D_p", "parasitic drag",
              "delta C_D_p", 0.0, 0.004),
    Parameter("thrust", "thrust_scale", None, "gain", "thrust", "x nominal", 1.0, 0.04),
    Parameter("airspeed_sensor", "airspeed_sensor_scale", None, "gain", "airspeed sensor scale",
              "x true airspeed", 1.0, 0.02),
    # an uncalibrated MEMS accelerometer's bias; a gyro's after its start-up calibration
    *(Parameter(f"accel_bias_{a}", "other", "accelerometer", f"bias_{a}_m_s2",
                f"accelerometer bias {a}", "m/s^2", 0.0, 0.1) for a in "xyz"),
    *(Parameter(f"gyro_bias_{a}", "other", "gyro", f"bias_{a}_rad_s", f"gyro bias {a}",
                "rad/s", 0.0, 0.005) for a in "xyz"),
)

_DATE = re.compile(r"(\d{4}-\d{2}-\d{2})")


def vehicle_and_date(path: str | Path, shared_folder: bool) -> tuple[str, dt.date | None]:
    """The vehicle and date of a recording from where it is and what it is called.

    The vehicle is the recording's folder name, or, when every recording sits in one
    folder (``shared_folder``), its file name up to the first ``_``. The date is a
    ``YYYY-MM-DD`` in the file name, else a tlog's first timestamp (recording.md: 8 bytes,
    big-endian microseconds since the epoch), else unknown.
    """
    path = Path(path)
    vehicle = path.stem.split("_")[0] if shared_folder else path.parent.name
    match = _DATE.search(path.name)
    if match:
        try:
            return vehicle, dt.date.fromisoformat(match.group(1))
        except ValueError:
            pass
    if path.suffix.lower() == ".tlog":
        try:
            with open(path, "rb") as f:
                stamp_us = int.from_bytes(f.read(8), "big")
            return vehicle, dt.datetime.fromtimestamp(stamp_us * 1e-6, dt.UTC).date()
        except (OSError, ValueError, OverflowError):
            pass
    return vehicle, None


def flight_parameters(document: dict) -> dict[str, dict[str, Any]]:
    """Every followed parameter of one diagnosis: ``{name: {value, sigma, found}}``."""
    out = {}
    for p in PARAMETERS:
        out[p.name] = {"value": p.nominal, "sigma": None, "found": False}
        for f in document.get("findings", []):
            if f.get("effect") == p.effect and f.get("target") == p.target \
                    and p.param in f.get("params", {}):
                sigma = (f.get("uncertainty") or {}).get(p.param)
                out[p.name] = {"value": float(f["params"][p.param]), "sigma": sigma,
                               "found": True, "significant": bool(f.get("significant"))}
                break
    return out


def _slope(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of y on x and its standard error (nan with fewer than 3)."""
    if x.size < 3 or np.ptp(x) == 0:
        return math.nan, math.nan
    A = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    s2 = float(resid @ resid) / (x.size - 2)
    cov = s2 * np.linalg.inv(A.T @ A)
    return float(coef[0]), float(math.sqrt(max(cov[0, 0], 0.0)))


def fleet_report(results: Iterable) -> dict[str, Any]:
    """The ``companiond.fleet/1`` document of a fleet run's results
    (:class:`~companiond.fleet.run.RecordingResult` objects)."""
    results = list(results)
    folders = {Path(r.path).parent for r in results}
    shared = len(folders) == 1
    flights: dict[str, list[dict]] = {}
    aircraft_of: dict[str, str] = {}
    failed = []
    for r in results:
        vehicle, date = vehicle_and_date(r.path, shared)
        if not r.ok:
            failed.append({"recording": Path(r.path).name, "vehicle": vehicle,
                           "reason": r.reason})
            continue
        doc = r.document
        aircraft_of.setdefault(vehicle, r.aircraft or doc.get("airframe", ""))
        flights.setdefault(vehicle, []).append({
            "recording": Path(r.path).name, "date": date.isoformat() if date else None,
            "score_before": doc["baseline"]["score"], "score_after": doc["final"]["score"],
            "findings": [{"effect": f["effect"], "target": f["target"], "params": f["params"],
                          "t_start_s": f.get("t_start_s")}
                         for f in doc["findings"] if f.get("significant")],
            "params": flight_parameters(doc),
        })
    for items in flights.values():
        items.sort(key=lambda f: (f["date"] or "", f["recording"]))
        for i, f in enumerate(items, 1):
            f["flight"] = i
    types: dict[str, list[str]] = {}
    for vehicle in sorted(flights):
        types.setdefault(aircraft_of[vehicle], []).append(vehicle)
    parameters, outliers, trends = {}, [], {v: {} for v in flights}
    for p in PARAMETERS:
        by_type = {}
        for aircraft, vehicles in types.items():
            group = [f for v in vehicles for f in flights[v]]
            values = np.array([f["params"][p.name]["value"] for f in group])
            centre = float(np.median(values))
            scatter = float(_MAD_TO_SIGMA * np.median(np.abs(values - centre)))
            by_type[aircraft] = {"fleet_centre": centre, "fleet_scatter": scatter,
                                 "vehicles": vehicles,
                                 "found_in": int(sum(f["params"][p.name]["found"] for f in group))}
            for vehicle in vehicles:
                outliers += _vehicle_trend(p, vehicle, aircraft, flights[vehicle], centre, scatter,
                                           trends[vehicle])
        if by_type:
            parameters[p.name] = {"label": p.label, "unit": p.unit, "nominal": p.nominal,
                                  "resolution": p.resolution,
                                  "found_in": sum(t["found_in"] for t in by_type.values()),
                                  "aircraft": by_type}
    return {
        "schema": FLEET_SCHEMA,
        "recordings": len(results), "diagnosed": len(results) - len(failed),
        "failed": failed,
        "method": {"centre": "median over every flight of the vehicle's aircraft type",
                   "scatter": "1.4826 x MAD",
                   "scatter_k": SCATTER_K, "sigma_k": SIGMA_K, "persist_flights": PERSIST},
        "parameters": parameters,
        "outliers": outliers,
        "vehicles": {v: {"aircraft": aircraft_of[v], "flights": flights[v], "trends": trends[v]}
                     for v in sorted(flights)},
    }


def _vehicle_trend(p: Parameter, vehicle: str, aircraft: str, items: list[dict], centre: float,
                   scatter: float, trends: dict) -> list[dict]:
    """Mark each of a vehicle's flights inside or outside its type's scatter, record its trend
    in ``trends``; the vehicle's outlier entry when its last flights leave the scatter."""
    x = np.array([f["flight"] for f in items], float)
    y = np.array([f["params"][p.name]["value"] for f in items])
    slope, slope_sigma = _slope(x, y)
    outside = []
    for f in items:
        entry = f["params"][p.name]
        sigma = entry["sigma"] or 0.0
        limit = max(SCATTER_K * scatter, SIGMA_K * sigma, p.resolution)
        entry["outside"] = bool(abs(entry["value"] - centre) > limit)
        outside.append(entry["outside"])
    trends[p.name] = {"slope_per_flight": slope, "slope_sigma": slope_sigma,
                      "first": float(y[0]), "last": float(y[-1])}
    run = 0
    for o in reversed(outside):
        if not o:
            break
        run += 1
    if run < PERSIST:
        return []
    first = items[len(items) - run]
    return [{"vehicle": vehicle, "aircraft": aircraft, "parameter": p.name, "label": p.label,
             "leaves_scatter_at_flight": first["flight"], "date": first["date"],
             "recording": first["recording"], "value": first["params"][p.name]["value"],
             "last_value": float(y[-1]), "fleet_centre": centre,
             "limit": max(SCATTER_K * scatter, p.resolution),
             "slope_per_flight": slope, "slope_sigma": slope_sigma}]


def summary_lines(doc: dict) -> list[str]:
    """The report in a few lines: the recordings not diagnosed, the vehicles named."""
    lines = [f"  not diagnosed: {f['recording']}: {f['reason']}" for f in doc["failed"]]
    for o in doc["outliers"]:
        lines.append(f"  {o['vehicle']}: {o['label']} leaves the fleet's scatter at flight "
                     f"{o['leaves_scatter_at_flight']} ({o['date']}): {o['value']:.4g}, "
                     f"{o['last_value']:.4g} at the last (fleet {o['fleet_centre']:.4g}; trend "
                     f"{o['slope_per_flight']:+.4f} +- {o['slope_sigma']:.4f} a flight)")
    if not doc["outliers"]:
        lines.append("  no vehicle leaves the fleet's scatter")
    return lines


# -- the page ------------------------------------------------------------------------------


def _plot(doc: dict, name: str) -> str:
    """One parameter across flights, every vehicle, as an inline PNG (base64)."""
    # matplotlib (and its font cache) only for the page, the file backend chosen first
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    par = doc["parameters"][name]
    named = {o["vehicle"] for o in doc["outliers"] if o["parameter"] == name}
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    for k, (aircraft, group) in enumerate(par["aircraft"].items()):
        limit = max(SCATTER_K * group["fleet_scatter"], par["resolution"])
        label = "fleet scatter" + (f" ({aircraft})" if len(par["aircraft"]) > 1 else "")
        ax.axhspan(group["fleet_centre"] - limit, group["fleet_centre"] + limit,
                   color=("0.9", "#dde8f5", "#f5e6dd")[k % 3], label=label)
    for vehicle, v in doc["vehicles"].items():
        x = [f["flight"] for f in v["flights"]]
        y = [f["params"][name]["value"] for f in v["flights"]]
        e = [f["params"][name]["sigma"] or 0.0 for f in v["flights"]]
        style = dict(lw=2.0, zorder=3, label=vehicle) if vehicle in named else \
            dict(lw=0.8, color="0.55", zorder=2)
        ax.errorbar(x, y, yerr=e, marker="o", ms=3, capsize=2, **style)
    ax.set_xlabel("flight")
    ax.set_ylabel(f"{par['label']} [{par['unit']}]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _html(doc: dict) -> str:
    e = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>companiond fleet report"
             "</title><style>body{font-family:sans-serif;max-width:70em;margin:2em auto}"
             "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
             "font-size:90%}</style></head><body><h1>Fleet report</h1>",
             f"<p>{doc['diagnosed']} of {doc['recordings']} recordings diagnosed, "
             f"{len(doc['vehicles'])} vehicles.</p><h2>Vehicles leaving the fleet's scatter</h2>"]
    if doc["outliers"]:
        parts.append("<table><tr><th>vehicle</th><th>parameter</th><th>leaves at flight</th>"
                     "<th>date</th><th>value then / last</th><th>fleet centre</th>"
                     "<th>trend per flight</th></tr>")
        for o in doc["outliers"]:
            parts.append(f"<tr><td>{e(o['vehicle'])}</td><td>{e(o['label'])}</td>"
                         f"<td>{o['leaves_scatter_at_flight']}</td><td>{e(str(o['date']))}</td>"
                         f"<td>{o['value']:.4g} / {o['last_value']:.4g}</td>"
                         f"<td>{o['fleet_centre']:.4g}</td><td>{o['slope_per_flight']:+.3g} "
                         f"&plusmn; {o['slope_sigma']:.2g}</td></tr>")
        parts.append("</table>")
    else:
        parts.append("<p>None: every vehicle's parameters stay within the fleet's scatter.</p>")
    if doc["failed"]:
        parts.append("<h2>Recordings not diagnosed</h2><ul>")
        parts += [f"<li>{e(f['recording'])}: {e(f['reason'])}</li>" for f in doc["failed"]]
        parts.append("</ul>")
    parts.append("<h2>Trends</h2>")
    for name, par in doc["parameters"].items():
        if par["found_in"] == 0:
            continue  # nominal on every flight: nothing to draw
        parts.append(f"<h3>{e(par['label'])}</h3><img alt='{e(par['label'])}' "
                     f"src='data:image/png;base64,{_plot(doc, name)}'>")
    parts.append("<h2>Per-flight findings</h2><table><tr><th>vehicle</th><th>flight</th>"
                 "<th>date</th><th>recording</th><th>score</th><th>significant findings</th></tr>")
    for vehicle, v in doc["vehicles"].items():
        for f in v["flights"]:
            found = "; ".join(
                f"{x['effect']}{'/' + x['target'] if x['target'] else ''} "
                + ", ".join(f"{k}={val:.4g}" for k, val in x["params"].items()
                            if isinstance(val, int | float))
                for x in f["findings"]) or "-"
            parts.append(f"<tr><td>{e(vehicle)}</td><td>{f['flight']}</td><td>{e(str(f['date']))}"
                         f"</td><td>{e(f['recording'])}</td><td>{f['score_before']:.3f} &rarr; "
                         f"{f['score_after']:.3f}</td><td>{e(found)}</td></tr>")
    parts.append("</table></body></html>")
    return "\n".join(parts)


def write_fleet_report(doc: dict, out_dir: str | Path) -> tuple[Path, Path]:
    """``out_dir``/fleet.html (one file, plots inline) and ``out_dir``/fleet.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page, data = out / "fleet.html", out / "fleet.json"
    page.write_text(_html(doc))
    data.write_text(json.dumps(_finite(doc), indent=2, allow_nan=False) + "\n")
    return page, data


def _finite(value):
    """``value`` with NaN (an undefined trend) as JSON null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
