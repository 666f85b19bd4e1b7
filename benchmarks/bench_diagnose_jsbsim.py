"""``companiond diagnose`` on JSBSim flights with effects injected at the JSBSim plant.

JSBSim's c172p (its own aerodynamic tables, piston engine and flight control system) is
flown under the sim bridge in GUIDED with pitch, roll and rudder doublets sent over a real
UDP link (sim_bridge/doublets.py); the effects are injected on JSBSim's own properties
(sim_bridge/jsbsim_plant.py: a wind, a mass carried at the c.g., a surface's command scaled
or lagged before JSBSim's flight control system), some from the start, some part-way.
Nothing of companiond.model flies them. The airframe the diagnosis starts from is identified
once by ``companiond identify`` from a healthy flight of the same aircraft (the hand-made
companiond/diagnose/airframes/c172p.toml as template), and that flight is every diagnosis's
``--reference``: what it needs too is the identified model's limit, not a finding.

The set is written in the layout of ../shared/data/bench-sample (``NAME/flight.tlog``,
``airframe.toml``, ``reference.tlog``, ``truth.json``) and scored by bench_diagnose_sample.py
with the sample README's definitions (detection, false positives, spurious, precision,
parameter and onset errors, run time).

    python benchmarks/bench_diagnose_jsbsim.py [--dir DIR] [--false-alarm 0.01 0.05] [--fly-only]

Flights and documents are cached in DIR. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from companiond import one_blas_thread

one_blas_thread()

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_diagnose_sample import print_score, run_flight, score, scorer, source_hash  # noqa: E402

C172P = REPO / "companiond" / "diagnose" / "airframes" / "c172p.toml"
DURATION_S = 150.0
NOMINAL_MASS_KG = 852.75  # c172p.toml (JSBSim's weight with pilot and fuel)

#: name -> (effects as (effect, target, params, onset_s), seed, steady wind from the start [m/s, NED])
PLAN = {
    "j01": ([("wind", None, {"wn": -3.0, "we": 4.0, "wd": 0.0}, None)], 1, (0, 0, 0)),
    "j02": ([("wind", None, {"wn": 4.0, "we": -3.0, "wd": 0.0}, 70.0)], 2, (0, 0, 0)),
    "j03": ([("mass_error", None, {"mass_kg": NOMINAL_MASS_KG + 150.0}, None)], 3, (0, 0, 0)),
    "j04": ([("mass_error", None, {"mass_kg": NOMINAL_MASS_KG + 200.0}, 80.0)], 4, (0, 0, 0)),
    "j05": ([("control_effectiveness", "elevator", {"gain": 0.6}, None)], 5, (0, 0, 0)),
    "j06": ([("control_effectiveness", "aileron", {"gain": 0.5}, 60.0)], 6, (0, 0, 0)),
    "j07": ([("control_effectiveness", "rudder", {"gain": 0.4}, None)], 7, (0, 0, 0)),
    "j08": ([("actuator_lag", "elevator", {"tau_s": 0.25}, None)], 8, (0, 0, 0)),
    "j09": ([("actuator_lag", "aileron", {"tau_s": 0.3}, 70.0)], 9, (0, 0, 0)),
    "j10": ([("actuator_lag", "rudder", {"tau_s": 0.4}, None)], 10, (0, 0, 0)),
    "j11": ([("wind", None, {"wn": 5.0, "we": 2.0, "wd": 0.0}, None),
             ("control_effectiveness", "aileron", {"gain": 0.5}, 80.0)], 11, (0, 0, 0)),
    "j12": ([("wind", None, {"wn": -2.0, "we": -5.0, "wd": 0.0}, 90.0)], 12, (0, 0, 0)),
    **{f"n{i:02d}": ([], 40 + i, (0, 0, 0)) for i in range(1, 9)},
}
HEALTHY_SEED = 100


def fly_set(folder: Path) -> list[Path]:
    """The identification flight, the identified airframe and every flight of :data:`PLAN`
    in the bench sample's layout (cached)."""
    from companiond.diagnose import identify_recording
    from companiond.model.airframe import airframe_to_toml, load_airframe
    from sim_bridge.recordings import ConcealedEffect, fly_jsbsim

    folder.mkdir(parents=True, exist_ok=True)
    healthy = folder / "healthy.tlog"
    if not healthy.exists():
        fly_jsbsim(healthy, C172P, (), DURATION_S, seed=HEALTHY_SEED)
    identified = folder / "c172p-identified.toml"
    if not identified.exists():
        template = load_airframe(C172P)
        ident = identify_recording(healthy, template)
        header = f"identified from {healthy.name} by companiond identify"
        identified.write_text(airframe_to_toml(ident.airframe, comments=ident.comments(), header=header))
    out = []
    for name, (effects, seed, wind) in PLAN.items():
        d = folder / name
        d.mkdir(exist_ok=True)
        if not (d / "truth.json").exists():
            concealed = [ConcealedEffect(e, t, p, on) for e, t, p, on in effects]
            rec = fly_jsbsim(d / "flight.tlog", C172P, concealed, DURATION_S, seed=seed, wind_ned=wind)
            sidecar = json.loads(rec.with_suffix(".truth.json").read_text())
            rec.with_suffix(".truth.json").unlink()
            kind = ("none", "single", "double")[min(len(effects), 2)]
            truth = {"kind": kind, "nominal_mass_kg": NOMINAL_MASS_KG, "noise": {}, "plant": sidecar["plant"],
                     "crashed": sidecar["crashed"],
                     "effects": [{**e, "onset_boot_s": e["onset_s"]} for e in sidecar["effects"]]}
            (d / "truth.json").write_text(json.dumps(truth, indent=2))
        for src, dst in ((identified, d / "airframe.toml"), (healthy, d / "reference.tlog")):
            if not dst.exists():
                dst.symlink_to(src)
        out.append(d)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="/tmp/diagnose-runs/jsbsim-set")
    ap.add_argument("--false-alarm", type=float, nargs="+", default=[0.01])
    ap.add_argument("--fly-only", action="store_true")
    args = ap.parse_args(argv)
    folders = fly_set(Path(args.dir))
    if args.fly_only:
        return 0
    cache = Path(args.dir) / "cache"
    cache.mkdir(exist_ok=True)
    tag = source_hash()
    print(f"{len(folders)} JSBSim c172p flights of {DURATION_S:.0f} s in {args.dir}; machine: "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; source {tag}")
    for p in args.false_alarm:
        results = [run_flight(d, p, cache, tag) for d in folders]
        print_score(score(folders, results, scorer()), f"--false-alarm {p:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
