"""Benchmark of ``companiond diagnose`` on concealed-effect recordings.

Flies (or reuses) a set of sim-bridge recordings (sim_bridge/recordings.py: the bridge's
ArduPlane emulation closed loop, a ground station flying GUIDED with test inputs, the
bridge's own .tlog) over three airframes: the built-in Aerosonde,
companiond/diagnose/airframes/trainer.toml (a rescaled, perturbed 3.6 kg trainer) and
companiond/diagnose/airframes/uavart.toml (the UAV-ART's published mass, inertia and
geometry). Each has zero, one or two catalog effects, some at 40 % magnitude (near the
noise floor), some starting mid-flight. Every recording is diagnosed against its own
airframe without its truth sidecar being read by the tool; the benchmark then compares.

Printed: detection rate (the true effect and target are the top significant finding),
false-positive rate (any significant finding on a no-effect recording), parameter errors
(median / 90th percentile; wind as the error of the wind vector over its size), onset
errors, all also per effect type; diagnosis times; and a 5-minute 50 Hz recording's
diagnosis time.

    /opt/venv/bin/python benchmarks/bench_diagnose.py [--n 50] [--dir /tmp/diag-bench] [--jobs 2]
    /opt/venv/bin/python benchmarks/bench_diagnose.py --generate-only --dir DIR   # the set only
    /opt/venv/bin/python benchmarks/bench_diagnose.py --score-only --dir DIR      # saved results
    /opt/venv/bin/python benchmarks/bench_diagnose.py --long-only --dir DIR       # 5-minute timing

Each diagnosis runs with one BLAS thread per process, as ``companiond diagnose`` does.

Figures are printed, never asserted (STYLE.md: performance lives in benchmarks/).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from companiond import one_blas_thread

# as `companiond diagnose` does (companiond/commands/diagnose.py): one BLAS thread per process
one_blas_thread()

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_diagnose_sample import source_hash  # noqa: E402

#: the diagnoses saved in DIR are of this source (a re-run with other code diagnoses again)
_TAG = source_hash()
AIRFRAMES = ("aerosonde", str(REPO / "companiond" / "diagnose" / "airframes" / "trainer.toml"),
             str(REPO / "companiond" / "diagnose" / "airframes" / "uavart.toml"))
DURATION_S = 60.0


def _effect_menu(rng: np.random.Generator, weak: bool):
    from sim_bridge.recordings import ConcealedEffect as E

    s = 0.4 if weak else 1.0
    return [
        lambda: E("actuator_lag", str(rng.choice(["elevator", "aileron", "rudder"])),
                  {"tau_s": float(rng.uniform(0.04, 0.15) * (0.6 if weak else 1.0))}),
        lambda: E("actuator_delay", str(rng.choice(["elevator", "aileron"])),
                  {"delay_s": float(rng.uniform(0.04, 0.12) * (0.6 if weak else 1.0))}),
        lambda: E("control_effectiveness", str(rng.choice(["elevator", "aileron", "rudder"])),
                  {"gain": float(1.0 - s * rng.uniform(0.25, 0.5))}),
        lambda: E("wind", None, {"wn": float(rng.uniform(-6, 6) * s), "we": float(rng.uniform(-6, 6) * s),
                                 "wd": 0.0}),
        lambda: E("control_offset", str(rng.choice(["elevator", "aileron", "rudder"])),
                  {"offset_rad": float(rng.choice([-1, 1]) * rng.uniform(0.02, 0.05) * s)}),
        lambda: E("moment_bias", "pitch",
                  {"delta_C": float(rng.choice([-1, 1]) * rng.uniform(0.01, 0.03) * s)}),
        lambda: E("damping_error", "roll", {"delta_C": float(rng.uniform(0.15, 0.3) * s)}),
        lambda: E("thrust_scale", None, {"gain": float(1.0 - s * rng.uniform(0.2, 0.4))}),
        lambda: E("drag_error", None, {"delta_C_D_p": float(s * rng.uniform(0.02, 0.05))}),
        lambda: E("airspeed_sensor_scale", None,
                  {"gain": float(1.0 + rng.choice([-1, 1]) * s * rng.uniform(0.06, 0.15))}),
        lambda: E("sensor_delay", None, {"delay_s": float(rng.uniform(0.04, 0.1))}),
        lambda: E("mass_error", None, {"mass_kg": -1.0}),  # filled per airframe below
    ]


def plan(n: int, seed: int = 2026) -> list[dict]:
    """The recordings: airframes in turn; per ten, two without an effect, one weak, two
    starting mid-flight, one with a second effect, four plain."""
    from companiond.model.airframe import load_airframe

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        airframe = AIRFRAMES[i % len(AIRFRAMES)]
        kind = i % 10
        effects = []
        if kind not in (0, 5):
            e = _effect_menu(rng, kind == 3)[int(rng.integers(12))]()
            if e.effect == "mass_error":
                m = load_airframe(airframe).mass.mass
                e = type(e)("mass_error", None, {"mass_kg": float(m * rng.uniform(1.15, 1.3))})
            if kind in (4, 8):  # starts mid-flight
                e = type(e)(e.effect, e.target, e.params, onset_s=float(rng.uniform(20, 40)))
            effects.append(e)
            if kind == 7:  # a second effect
                e2 = _effect_menu(rng, False)[int(rng.integers(3))]()
                if (e2.effect, e2.target) != (e.effect, e.target):
                    effects.append(e2)
        out.append({"name": f"rec{i:03d}", "airframe": airframe, "effects": effects, "seed": 100 + i})
    return out


def _generate(item, folder: Path) -> Path:
    from sim_bridge.recordings import fly, write_recording

    path = folder / f"{item['name']}.tlog"
    if not path.exists():
        write_recording(fly(item["airframe"], item["effects"], duration_s=DURATION_S,
                            seed=item["seed"]), path)
    return path


def _diagnose(args):
    item, folder = args
    import warnings

    warnings.simplefilter("ignore")
    from companiond.diagnose import diagnose_recording
    from companiond.model.airframe import load_airframe

    path = _generate(item, folder)
    done = folder / f"{item['name']}.diagnosis-{_TAG}.json"
    if done.exists():
        saved = json.loads(done.read_text())
        return item["name"], saved["doc"], saved["seconds"]
    t0 = time.monotonic()
    doc = diagnose_recording(path, load_airframe(item["airframe"]), Path(item["airframe"]).stem).document
    seconds = time.monotonic() - t0
    done.write_text(json.dumps({"doc": doc, "seconds": seconds}))
    return item["name"], doc, seconds


def param_errors(truth: dict, found: dict) -> dict[str, float]:
    """Relative error of each true parameter; a wind as one vector |w_found - w| / |w|."""
    if truth["effect"] == "wind":
        w = np.array([truth["params"].get(k, 0.0) for k in ("wn", "we", "wd")])
        f = np.array([found["params"].get(k, 0.0) for k in ("wn", "we", "wd")])
        return {"wind": float(np.linalg.norm(f - w) / max(np.linalg.norm(w), 1e-9))}
    return {k: abs(found["params"][k] - v) / abs(v) for k, v in truth["params"].items()
            if v != 0 and k in found["params"]}


def score(results, folder: Path) -> dict:
    """Detection, false positives, parameter and onset errors, overall and per effect type.

    Sensor findings of the data-compatibility check (accelerometer and gyro biases: the
    bridge's sensors have them) are not effects of the catalog and are left out."""
    s = {"n_eff": 0, "n_hit": 0, "n_clean": 0, "n_fp": 0, "perr": [], "oerr": [], "misses": [],
         "by_type": defaultdict(lambda: {"n": 0, "hit": 0, "perr": [], "oerr": []})}
    for name, doc, _ in results:
        truth = json.loads((folder / f"{name}.truth.json").read_text())["effects"]
        sig = [f for f in doc["findings"] if f["significant"]
               and not (f["effect"] == "other" and f["target"] in ("accelerometer", "gyro", "alpha", "beta"))]
        if not truth:
            s["n_clean"] += 1
            if sig:
                s["n_fp"] += 1
                s["misses"].append((name, "false positive", [(f["effect"], f["target"]) for f in sig]))
            continue
        s["n_eff"] += 1
        first = truth[0]
        t = s["by_type"][first["effect"]]
        t["n"] += 1
        keys = [(f["effect"], f["target"]) for f in sig]
        true_keys = [(e["effect"], e["target"]) for e in truth]
        if keys and keys[0] in true_keys:
            s["n_hit"] += 1
            t["hit"] += 1
            top = sig[0]
            hit = truth[true_keys.index(keys[0])]
            t_hit = s["by_type"][hit["effect"]] if hit is not first else t
            errs = param_errors(hit, top)
            s["perr"] += list(errs.values())
            t_hit["perr"] += list(errs.values())
            if hit["onset_s"] is not None:
                err = abs(top["t_start_s"] - hit["onset_s"]) if top["t_start_s"] is not None else np.inf
                s["oerr"].append(err)
                t_hit["oerr"].append(err)
        else:
            onset = f" from {first['onset_s']:.1f} s" if first["onset_s"] is not None else ""
            s["misses"].append((name, f"{first['effect']}/{first['target']} {first['params']}{onset}",
                                [(f["effect"], f["target"], f["params"]) for f in sig[:2]]))
    return s


def _pct(values, q) -> str:
    return f"{np.percentile(values, q):.1%}" if values else "-"


def report(results, folder: Path, wall_s: float) -> None:
    s = score(results, folder)
    print(f"recordings: {len(results)} ({s['n_eff']} with effects, {s['n_clean']} without), "
          f"{DURATION_S:.0f} s at 50 Hz each, airframes: "
          f"{', '.join(Path(a).stem for a in AIRFRAMES)}; wall time {wall_s:.0f} s")
    print(f"detection rate (true effect and target are the top significant finding): "
          f"{s['n_hit']}/{s['n_eff']} = {s['n_hit'] / max(s['n_eff'], 1):.0%}")
    print(f"false-positive rate (significant finding on a no-effect recording): "
          f"{s['n_fp']}/{s['n_clean']} = {s['n_fp'] / max(s['n_clean'], 1):.0%}")
    if s["perr"]:
        print(f"parameter error of detected effects: median {_pct(s['perr'], 50)}, 90th percentile "
              f"{_pct(s['perr'], 90)}, max {max(s['perr']):.1%}, within 25 %: "
              f"{np.mean(np.array(s['perr']) < 0.25):.0%}")
    if s["oerr"]:
        print(f"onset error: median {np.median(s['oerr']):.2f} s, max {np.max(s['oerr']):.2f} s, "
              f"within 2 s: {np.mean(np.array(s['oerr']) < 2.0):.0%}")
    print("per effect type (first concealed effect): detected / n, parameter error median / 90th, "
          "onset error max")
    for name, t in sorted(s["by_type"].items()):
        onset = f", onset max {max(t['oerr']):.2f} s" if t["oerr"] else ""
        print(f"  {name:24s} {t['hit']}/{t['n']}   {_pct(t['perr'], 50)} / {_pct(t['perr'], 90)}{onset}")
    times = [r[2] for r in results]
    print(f"diagnosis time per {DURATION_S:.0f} s recording: median {np.median(times):.1f} s, "
          f"max {np.max(times):.1f} s")
    for m in s["misses"]:
        print("  miss:", *m)


def long_recording(folder: Path) -> None:
    """Time one 5-minute 50 Hz recording."""
    from companiond.diagnose import diagnose_recording
    from companiond.model.airframe import load_airframe
    from sim_bridge.recordings import ConcealedEffect as E
    from sim_bridge.recordings import fly, write_recording

    path = folder / "long_5min.tlog"
    if not path.exists():
        write_recording(fly("aerosonde", [E("actuator_lag", "elevator", {"tau_s": 0.08})],
                            duration_s=300.0, seed=77), path)
    load0 = os.getloadavg()[0]
    t0, c0 = time.monotonic(), os.times()
    doc = diagnose_recording(path, load_airframe("aerosonde")).document
    wall, c1 = time.monotonic() - t0, os.times()
    cpu = (c1.user - c0.user) + (c1.system - c0.system)
    top = next((f"{f['effect']}/{f['target']} {f['params']}" for f in doc["findings"]
                if f["significant"]), "none")
    # other work on the machine stretches the wall time: the load and the CPU time say how much
    print(f"5-minute 50 Hz recording (elevator lag 80 ms): diagnosed in {wall:.1f} s "
          f"(CPU {cpu:.1f} s of which system {c1.system - c0.system:.1f} s; CPU count {os.cpu_count()}, "
          f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after); top finding {top}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--dir", default="/tmp/diag-bench")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--generate-only", action="store_true")
    ap.add_argument("--skip-long", action="store_true", help="skip the 5-minute timing")
    ap.add_argument("--long-only", action="store_true", help="only the 5-minute timing")
    ap.add_argument("--score-only", action="store_true",
                    help="score the diagnoses already saved in DIR (a partial run)")
    args = ap.parse_args(argv)
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    items = plan(args.n)
    if args.long_only:
        long_recording(folder)
        return 0
    if args.generate_only:
        for item in items:
            print(_generate(item, folder))
        return 0
    t0 = time.monotonic()
    results = []
    if args.score_only:
        for p in items:
            f = folder / f"{p['name']}.diagnosis-{_TAG}.json"
            if f.exists():
                saved = json.loads(f.read_text())
                results.append((p["name"], saved["doc"], saved["seconds"]))
        args.skip_long = True
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for name, doc, dt in pool.map(_diagnose, [(p, folder) for p in items]):
                results.append((name, doc, dt))
                print(f"{name}: {dt:5.1f} s  " + ", ".join(
                    f"{f['effect']}/{f['target']}" for f in doc["findings"] if f["significant"]),
                    file=sys.stderr)
    report(results, folder, time.monotonic() - t0)
    if not args.skip_long:
        long_recording(folder)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
