"""A generated fleet: recordings of several aircraft over many days, with the slow changes a
fleet's maintenance records would show, for ``companiond diagnose --fleet-report``
(companiond.fleet) to read back.

Every vehicle has its own manufacturing scatter, drawn once per vehicle within what a
production line gives. Most vehicles are Aerosondes (their aileron and elevator
effectiveness, parasitic drag and thrust scattered), each flight flown by
:func:`sim_bridge.recordings.fly` (the sim bridge with the effects in its plant, closed loop
through a ground station on a loopback socket). The last ``jsbsim`` vehicles are JSBSim's
Cessna 172 (its aileron and elevator effectiveness scattered on JSBSim's own control
properties), flown by :func:`sim_bridge.recordings.fly_jsbsim`, physics the project did not
write; their folder holds the airframe they are diagnosed against
(companiond/diagnose/airframes/c172p.toml, numbers from JSBSim's c172p.xml) as
``airframe.toml``, the fleet run's per-vehicle file. For the Aerosondes chosen, a trend:

- ``servo``: the aileron's effectiveness falls ``servo_loss`` per flight (a servo
  weakening, a hinge stiffening);
- ``drag``: a parasitic-drag rise of ``drag_rise`` from flight ``drag_after + 1`` on (a
  repair that left a fairing off).

Recordings are written as ``OUT/<vehicle>/<vehicle>_<YYYY-MM-DD>_fNN.tlog`` (one flight a
day), each with the generator's ``.truth.json`` beside it, which the fleet diagnosis never
reads (it searches for recordings only).
"""

from __future__ import annotations

import datetime as dt
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_bridge.recordings import ConcealedEffect, fly, fly_jsbsim, write_recording

__all__ = ["FleetFlight", "fly_fleet", "plan_fleet"]

#: Manufacturing scatter (1 sigma) of each vehicle's parameters: effectiveness and thrust
#: as fractions of nominal, drag as a parasitic-drag coefficient.
SCATTER = {"aileron": 0.01, "elevator": 0.01, "thrust": 0.01, "drag": 0.001}
FIRST_DAY = dt.date(2026, 3, 2)
#: The airframe file each JSBSim aircraft is flown through and diagnosed against.
JSBSIM_AIRFRAMES = {"c172p": Path(__file__).resolve().parents[1] / "companiond" / "diagnose"
                    / "airframes" / "c172p.toml"}
#: The fleet run's per-vehicle airframe file (companiond.fleet.run.VEHICLE_AIRFRAME).
VEHICLE_AIRFRAME = "airframe.toml"


@dataclass(frozen=True, slots=True)
class FleetFlight:
    """One flight of the generated fleet: who, when, and what its plant flies."""

    vehicle: str
    flight: int  # 1-based
    date: dt.date
    seed: int
    effects: tuple[ConcealedEffect, ...]
    plant: str = "sim_bridge"  # or "jsbsim:<aircraft>"

    @property
    def name(self) -> str:
        return f"{self.vehicle}_{self.date.isoformat()}_f{self.flight:02d}"


def plan_fleet(vehicles: int = 8, flights: int = 12, *, servo: int = 2, drag: int = 5,
               servo_loss: float = 0.02, drag_rise: float = 0.02, drag_after: int = 6,
               jsbsim: int = 0, seed: int = 2026) -> list[FleetFlight]:
    """The flights of ``vehicles`` x ``flights``; vehicle number ``servo`` (1-based) has the
    weakening aileron, vehicle ``drag`` the drag rise after flight ``drag_after``; the last
    ``jsbsim`` vehicles are JSBSim Cessnas (neither trend may fall on them)."""
    first_cessna = vehicles - jsbsim + 1
    if not 0 <= jsbsim <= vehicles or max(servo, drag) >= first_cessna:
        raise ValueError(f"the trends (vehicles {servo} and {drag}) must fall on the Aerosondes, "
                         f"1 to {first_cessna - 1}")
    rng = np.random.default_rng(seed)
    plan = []
    for v in range(1, vehicles + 1):
        name = f"uav{v:02d}"
        aileron = 1.0 + SCATTER["aileron"] * float(rng.standard_normal())
        elevator = 1.0 + SCATTER["elevator"] * float(rng.standard_normal())
        thrust = 1.0 + SCATTER["thrust"] * float(rng.standard_normal())
        cd = SCATTER["drag"] * float(rng.standard_normal())
        for k in range(1, flights + 1):
            a = aileron * (1.0 - servo_loss * (k - 1)) if v == servo else aileron
            d = cd + (drag_rise if v == drag and k > drag_after else 0.0)
            effects = (
                ConcealedEffect("control_effectiveness", "aileron", {"gain": round(a, 5)}),
                ConcealedEffect("control_effectiveness", "elevator", {"gain": round(elevator, 5)}),
            )
            if v < first_cessna:
                effects += (ConcealedEffect("thrust_scale", None, {"gain": round(thrust, 5)}),
                            ConcealedEffect("drag_error", None, {"delta_C_D_p": round(d, 5)}))
            plan.append(FleetFlight(name, k, FIRST_DAY + dt.timedelta(days=k - 1),
                                    int(rng.integers(0, 2**31)), effects,
                                    "sim_bridge" if v < first_cessna else "jsbsim:c172p"))
    return plan


def _fly_one(flight: FleetFlight, out_dir: str, duration_s: float) -> str:
    path = Path(out_dir) / flight.vehicle / f"{flight.name}.tlog"
    if path.is_file():
        return str(path)
    if flight.plant == "sim_bridge":
        write_recording(fly("aerosonde", flight.effects, duration_s=duration_s,
                            seed=flight.seed), path)
    else:
        aircraft = flight.plant.split(":", 1)[1]
        airframe = JSBSIM_AIRFRAMES[aircraft]
        fly_jsbsim(path, airframe, flight.effects, duration_s=duration_s, seed=flight.seed,
                   aircraft=aircraft)
        own = path.parent / VEHICLE_AIRFRAME
        if not own.is_file():  # the flights fly in parallel: whole or absent
            tmp = own.with_name(f"{own.name}.{flight.name}.tmp")
            shutil.copyfile(airframe, tmp)
            tmp.replace(own)
    return str(path)


def fly_fleet(plan: list[FleetFlight], out_dir: str | Path, *, duration_s: float = 20.0,
              processes: int = 1) -> list[Path]:
    """Fly every planned flight (an existing recording is kept); the recordings' paths."""
    if processes <= 1:
        return [Path(_fly_one(f, str(out_dir), duration_s)) for f in plan]
    with ProcessPoolExecutor(processes) as pool:
        return [Path(p) for p in pool.map(_fly_one, plan, [str(out_dir)] * len(plan),
                                          [duration_s] * len(plan))]
