"""The decision rule's false-alarm rate, seen on recordings without any effect, against its setting.

``companiond diagnose --false-alarm P`` promises that a recording the model explains gets a
claim with probability at most ``P``. This counts, on no-effect recordings from three
generators, the share with any claim at ``P = 0.01`` and ``P = 0.05``, with its 95 %
Clopper-Pearson interval:

- the bench sample's no-effect flights (../shared/data/bench-sample: an independent
  simulator, its own dynamics, autopilot and sensor models), against their airframe files;
- JSBSim c172p flights without an injected effect (bench_diagnose_jsbsim.py's ``nNN``),
  against the airframe identified from a healthy flight, that flight as ``--reference``;
- sim-bridge flights without an effect (sim_bridge/recordings.py: the project's plant,
  sensors and ArduPlane emulation) over the Aerosonde, the trainer and the UAV-ART
  airframes, against their own airframe files.

A *claim* is a significant finding of a catalog effect, turbulence or a structural mismatch:
what the rule decides. Sensor findings of the data-compatibility check (accelerometer and gyro
biases) are counted apart: every one of these simulators gives its sensors biases, so they
are not false alarms (the bench sample's README counts a stated bias within 30 % of its own
as true).

    python benchmarks/bench_diagnose_calibration.py [--n-simbridge 40] [--dir DIR]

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

from bench_diagnose_jsbsim import fly_set as fly_jsbsim_set  # noqa: E402
from bench_diagnose_sample import SAMPLE, run_flight, source_hash  # noqa: E402
from scipy import stats  # noqa: E402

AIRFRAMES = ("aerosonde", str(REPO / "companiond" / "diagnose" / "airframes" / "trainer.toml"),
             str(REPO / "companiond" / "diagnose" / "airframes" / "uavart.toml"))
DURATION_S = 60.0
SENSOR_TARGETS = ("accelerometer", "gyro", "alpha", "beta")


def simbridge_set(folder: Path, n: int) -> list[Path]:
    """``n`` sim-bridge flights without an effect, in the bench sample's layout (cached)."""
    from companiond.model.airframe import airframe_to_toml, load_airframe
    from sim_bridge.recordings import fly, write_recording

    out = []
    for i in range(n):
        d = folder / f"s{i:03d}"
        d.mkdir(parents=True, exist_ok=True)
        if not (d / "truth.json").exists():
            af = load_airframe(AIRFRAMES[i % len(AIRFRAMES)])
            rec = write_recording(fly(af, (), duration_s=DURATION_S, seed=500 + i), d / "flight.tlog")
            rec.with_suffix(".truth.json").unlink()
            (d / "airframe.toml").write_text(airframe_to_toml(af))
            (d / "truth.json").write_text(json.dumps({"kind": "none", "effects": [], "noise": {}}))
        out.append(d)
    return out


def interval(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a binomial share ``k / n``."""
    a = 1.0 - conf
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def claims(res: dict) -> tuple[list[str], list[str]]:
    """(claims the rule decides, sensor-bias findings) of one run."""
    if res["status"] != "ok":
        return [f"run failed: {res['status']}"], []
    sig = [f for f in res["doc"]["findings"] if f["significant"]]
    sensor = [f for f in sig if f["effect"] == "other" and f["target"] in SENSOR_TARGETS]
    rule = [f for f in sig if f not in sensor]
    return [f"{f['effect']}/{f['target']}" for f in rule], [f["target"] for f in sensor]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="/tmp/diagnose-runs/calibration")
    ap.add_argument("--jsbsim-dir", default="/tmp/diagnose-runs/jsbsim-set")
    ap.add_argument("--n-simbridge", type=int, default=40)
    ap.add_argument("--false-alarm", type=float, nargs="+", default=[0.01, 0.05])
    args = ap.parse_args(argv)
    root = Path(args.dir)
    cache = root / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    sources = {
        "bench sample": [SAMPLE / b for b in ("b10", "b11", "b12", "b14")],
        "JSBSim c172p": [d for d in fly_jsbsim_set(Path(args.jsbsim_dir)) if d.name.startswith("n")],
        "sim bridge": simbridge_set(root / "simbridge", args.n_simbridge),
    }
    tag = source_hash()
    n = sum(len(v) for v in sources.values())
    print(f"{n} no-effect recordings ({', '.join(f'{k}: {len(v)}' for k, v in sources.items())}); machine: "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; source {tag}")
    for p in args.false_alarm:
        total = 0
        lines = []
        for name, folders in sources.items():
            k = 0
            for d in folders:
                res = run_flight(d, p, cache, tag)
                rule, sensor = claims(res)
                k += bool(rule)
                if rule or sensor:
                    lines.append(f"    {name} {d.name}: {', '.join(rule) or '-'}"
                                 + (f"  (sensor biases: {', '.join(sensor)})" if sensor else ""))
                print(f"  p={p:g} {name} {d.name}: {res['status']} {res['seconds']:.1f} s {rule}",
                      file=sys.stderr)
            lo, hi = interval(k, len(folders))
            print(f"  --false-alarm {p:g}  {name:13s} {k}/{len(folders)} with a claim "
                  f"(95 % interval {100 * lo:.1f}-{100 * hi:.1f} %)")
            total += k
        lo, hi = interval(total, n)
        inside = "inside" if lo <= p <= hi else "OUTSIDE"
        print(f"  --false-alarm {p:g}  all           {total}/{n} = {100 * total / n:.1f} % with a claim, "
              f"95 % interval {100 * lo:.1f}-{100 * hi:.1f} %: the setting {100 * p:g} % is {inside} it")
        print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
