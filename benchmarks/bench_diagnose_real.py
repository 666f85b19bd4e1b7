"""`companiond diagnose` / `identify` on the real recordings: UAV-ART and ALFA.

Run::

    /opt/venv/bin/python benchmarks/bench_diagnose_real.py [--only uavart|alfa|sitl|jsbsim] [--out DIR]

What it prints
--------------
UAV-ART (../shared/data/real/uavart-doublets, 50 Hz doublets of a small ArduPlane UAV):

1. fit-on-one / score-on-another: for each pair (FIT -> SCORE) of manoeuvres, the fit score
   and per-channel R^2 of SCORE against the template airframe
   ``companiond/diagnose/airframes/uavart.toml`` (published mass, inertia, geometry; the
   Aerosonde's coefficients) and against the airframe identified from FIT
   (``diagnose SCORE --identify-from FIT``). FIT may be several doublets: the script writes
   them into one CSV with 5 s gaps between them (gaps over 1 s are cut by the tool, so each
   doublet is its own airborne segment).
2. the sensor errors the tool reports (airspeed scale, sensor delay, control offsets,
   moment biases, whatever it returns, claimed or not) beside the authors' own
   data-compatibility estimates (``biases_*.csv``). Only this script reads those files; the
   tool is given the manoeuvre CSVs alone.

ALFA (Carbon-Z T-28): ``diagnose`` on every flight against the Aerosonde and with
``--identify-from`` the healthy flight that has a working pitot; every finding with its
evidence, and a check that no significant finding lies outside the catalog's plausibility
bounds (absurd = a claimed parameter outside ``catalog_for`` bounds, or a claimed wind
above 15 m/s for this 1.4 m, ~18 m/s aircraft).

ArduPlane SITL (../shared/data/sitl/arduplane-guided-wind4, SIM_Plane physics) and the JSBSim
c172p flight of tests/test_diagnose_jsbsim.py: the second part of each flight against the
nominal airframe and identified on the first part, per channel the residual in
physical units beside the noise level it is weighed against.

Every diagnosis is a subprocess of the public command line (``companiond diagnose``), so
this measures exactly what a user gets.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REAL = Path("/work/shared/data/real")
if not REAL.exists():
    REAL = REPO.parent / "shared" / "data" / "real"
UAVART = REAL / "uavart-doublets" / "maneuvers"
UAVART_AIRFRAME = REPO / "companiond" / "diagnose" / "airframes" / "uavart.toml"
EXE = [sys.executable, "-m", "companiond"]

F1 = "2022_05_07_11_13_57"
F2 = "2022_05_07_12_57_56"
F3 = "2023_02_01_14_21_28"

#: (fit manoeuvres, scored manoeuvres). Same-flight pairs first (same aircraft state, same
#: day); el_4 is the one the authors marked as poorly executed, so it is only scored.
UAVART_PAIRS = [
    ([f"{F1}_el_2"], [f"{F1}_el_3", f"{F1}_el_1"]),
    ([f"{F1}_el_1", f"{F1}_el_2", f"{F1}_ail_1", f"{F1}_ail_2", f"{F1}_rud_1"],
     [f"{F1}_el_3", f"{F1}_el_4", f"{F1}_ail_3", f"{F1}_ail_4", f"{F2}_ail_1", f"{F2}_el_1"]),
    ([f"{F1}_ail_1"], [f"{F1}_ail_3"]),
    ([f"{F3}_el_1", f"{F3}_ail_1"], [f"{F1}_el_3", f"{F1}_ail_3"]),
]

#: Flights of the ALFA set (folder names under data/real); HEALTHY has a working pitot.
ALFA = ["alfa-no-failure", "alfa-no-failure-with-airspeed", "alfa-engine-failure",
        "alfa-elevator-failure", "alfa-rudder-right-failure", "alfa-left-aileron-failure",
        "alfa-right-aileron-failure", "alfa-both-ailerons-failure"]
HEALTHY = "alfa-no-failure-with-airspeed"

SENSOR_EFFECTS = ("airspeed_sensor_scale", "sensor_delay", "control_offset", "moment_bias", "wind")


def diagnose(rec: str | Path, out_json: Path, airframe: str | Path | None = None,
             identify_from: str | Path | None = None) -> tuple[dict | None, float, str]:
    """Run ``companiond diagnose`` and return (document or None, seconds, stderr tail)."""
    cmd = [*EXE, "diagnose", str(rec), "--json", str(out_json), "--quiet"]
    if airframe is not None:
        cmd += ["--airframe", str(airframe)]
    if identify_from is not None:
        cmd += ["--identify-from", str(identify_from)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=900)
    dt = time.perf_counter() - t0
    if proc.returncode != 0 or not out_json.exists():
        return None, dt, (proc.stderr.strip().splitlines() or ["?"])[-1]
    return json.loads(out_json.read_text()), dt, ""


def concat_csv(names: list[str], path: Path, gap_s: float = 5.0) -> Path:
    """Write the manoeuvre CSVs one after the other, shifted in time with ``gap_s`` between,
    with the surface calibration ``PWM2degree_v4.csv`` beside them: the reader maps the AETR
    servo units to deflections through the calibration it finds next to a CSV (hal/formats/
    csv.py), so a copy elsewhere without it would fly raw units as if linear."""
    rows_out: list[dict] = []
    header: list[str] | None = None
    t_next = 0.0
    for name in names:
        with open(UAVART / f"{name}.csv", newline="") as fh:
            reader = csv.DictReader(fh)
            header = header or list(reader.fieldnames or [])
            rows = list(reader)
        t0 = float(rows[0]["time"])
        t_last = t_next
        for row in rows:
            row = dict(row)
            t_last = t_next + float(row["time"]) - t0
            row["time"] = f"{t_last:.4f}"
            rows_out.append(row)
        t_next = t_last + gap_s
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows_out)
    calibration = UAVART.parent / "PWM2degree_v4.csv"
    if calibration.is_file() and not (path.parent / calibration.name).exists():
        shutil.copy(calibration, path.parent / calibration.name)
    return path


def fit_line(doc: dict | None, key: str = "final") -> str:
    if doc is None:
        return "-"
    fit = doc[key]["fit"]
    chans = " ".join(f"{c}={fit[c]['r2']:+.2f}" for c in ("p", "q", "r", "phi", "theta", "Va")
                     if c in fit)
    c2n = doc.get("method", {}).get("cost_to_noise_before" if key == "baseline" else "cost_to_noise_after")
    c2n_s = f", residual {c2n:.0f}x noise" if isinstance(c2n, (int, float)) else ""
    return f"score {doc[key]['score']:.3f}{c2n_s} ({chans})"


def finding_line(f: dict) -> str:
    params = {k: v for k, v in f["params"].items() if not isinstance(v, list)}
    ps = ", ".join(f"{k}={v:.4g}" if isinstance(v, (int, float)) else f"{k}={v}"
                   for k, v in params.items())
    sig = "CLAIMED" if f["significant"] else "not claimed"
    unc = f.get("uncertainty")
    if unc:
        ps += " +- " + ", ".join("None" if v is None else f"{v:.2g}" for v in unc.values())
    onset = f" from t={f['t_start_s']:.1f}s" if f.get("t_start_s") is not None else ""
    return (f"{f['effect']}/{f['target'] or '-'} {ps}{onset} [{sig}] "
            f"score {f['score_before']:.3f}->{f['score_after']:.3f}")


def absurd(doc: dict, airframe_name: str | Path) -> list[str]:
    """Significant findings outside the catalog's plausibility bounds (the tool's own bounds)."""
    from companiond.diagnose.catalog import catalog_for
    from companiond.model.airframe import load_airframe

    cat = {e.key: e for e in catalog_for(load_airframe(str(airframe_name)), 25.0)}
    bad = []
    for f in doc["findings"]:
        if not f["significant"] or f["effect"] == "other":
            continue
        if f["effect"] == "wind":
            wh = math.hypot(f["params"].get("wn", 0.0), f["params"].get("we", 0.0))
            if wh > 15.0 or abs(f["params"].get("wd", 0.0)) > 2.0:
                bad.append(finding_line(f))
            continue
        key = f"{f['effect']}:{f['target']}" if f["target"] else f["effect"]
        entry = cat.get(key)
        if entry is None:
            continue
        for p in entry.params:
            v = f["params"].get(p.json_name)
            if p.json_name.startswith("delta_C") and f["effect"] == "damping_error":
                continue  # relative to the (identified) airframe's own value: not checkable here
            if v is not None and not (p.plausible_lo - 1e-9 <= v <= p.plausible_hi + 1e-9):
                bad.append(finding_line(f))
    return bad


def read_biases(flight: str) -> dict[str, float]:
    path = UAVART / f"biases_{flight}.csv"
    if not path.exists():
        return {}
    with open(path, newline="") as fh:
        return {r["name"]: float(r["value"]) for r in csv.DictReader(fh)}


def short_name(name: str) -> str:
    """A:el_2 for flight 2022-05-07 11-13-57, B: for 12-57-56, C: for 2023-02-01."""
    return name.replace(F1 + "_", "A:").replace(F2 + "_", "B:").replace(F3 + "_", "C:")


def run_uavart(out: Path) -> None:
    print("\n=== UAV-ART doublets: fit on some, score on others ===")
    print(f"template airframe: {UAVART_AIRFRAME.relative_to(REPO)}")
    sensor_rows: list[tuple[str, str, str]] = []
    for i, (fit_names, score_names) in enumerate(UAVART_PAIRS):
        fit_path = (UAVART / f"{fit_names[0]}.csv" if len(fit_names) == 1
                    else concat_csv(fit_names, out / f"fit{i}.csv"))
        print(f"\n-- identify from {', '.join(short_name(n) for n in fit_names)}")
        for name in score_names:
            rec = UAVART / f"{name}.csv"
            before, t_b, err_b = diagnose(rec, out / f"u{i}_{name}_nom.json", UAVART_AIRFRAME)
            after, t_a, err_a = diagnose(rec, out / f"u{i}_{name}_id.json", UAVART_AIRFRAME, fit_path)
            short = short_name(name)
            print(f"  {short:8s} template: {fit_line(before, 'baseline') if before else err_b}")
            print(f"  {'':8s} identified: {fit_line(after, 'baseline') if after else err_a}"
                  f"  -> after findings {fit_line(after)}  ({t_b:.0f}+{t_a:.0f} s)")
            for doc, label in ((before, "template"), (after, "identified")):
                if doc is None:
                    continue
                for f in doc["findings"]:
                    if f["effect"] in SENSOR_EFFECTS:
                        sensor_rows.append((short, label, finding_line(f)))
                bad = absurd(doc, UAVART_AIRFRAME)
                if bad:
                    print(f"    ABSURD ({label}): {bad}")
            if after is not None and "identified" in after:
                ident = after["identified"]
                print(f"    identified coefficients (R^2 of equation error {ident.get('r2')}):")
                print("     " + ", ".join(f"{k}={v['value']:.3g}+-{v['sigma']:.2g}"
                                          for k, v in ident["coefficients"].items()))
    print("\n=== UAV-ART sensor errors: tool vs the authors' data-compatibility estimates ===")
    for flight in (F1, F3):
        b = read_biases(flight)
        print(f"  authors ({flight}): " + ", ".join(f"{k}={v:+.4g}" for k, v in b.items()))
    print("  tool (every sensor-type finding, claimed or not):")
    if not sensor_rows:
        print("    none: the tool reported no airspeed scale, sensor delay, offset or bias")
    for short, label, line in sensor_rows:
        print(f"    {short:8s} {label:10s} {line}")


def run_alfa(out: Path) -> None:
    print("\n=== ALFA (Carbon-Z T-28) ===")
    healthy = REAL / HEALTHY
    for name in ALFA:
        rec = REAL / name
        for label, ident in (("aerosonde", None), ("identified", healthy)):
            if ident is not None and name == HEALTHY:
                continue
            doc, dt, err = diagnose(rec, out / f"{name}_{label}.json", None, ident)
            if not print_fit(doc, err, dt, f"{name} [{label}]"):
                continue
            for note in doc.get("notes", []):
                print(f"   note: {note}")
            for m in doc["mismatch"][:3]:
                print(f"   mismatch {m['channel']} {m['t_start_s']:.0f}-{m['t_end_s']:.0f}s "
                      f"share {m['share']:.2f}: {m['note']}")
            for f in doc["findings"]:
                print(f"   finding: {finding_line(f)}")
                print(f"     evidence: {f['explanation'][:400]}")
            bad = absurd(doc, "aerosonde")
            print(f"   absurd claimed findings: {bad if bad else 'none'}")


SITL = Path("/work/shared/data/sitl/arduplane-guided-wind4/flight.tlog")
if not SITL.exists():
    SITL = REPO.parent / "shared" / "data" / "sitl" / "arduplane-guided-wind4" / "flight.tlog"
SITL_SPLIT_S = 150.0
SITL_PLANE = REPO / "companiond" / "diagnose" / "airframes" / "sitl_plane.toml"


def channel_table(doc: dict) -> list[str]:
    """Per channel: cost/noise before -> after findings, RMS residual [SI] before -> after,
    and the noise level the residual is weighed against (estimated from the data; floored)."""
    m = doc.get("method", {})
    rows = []
    for c in m.get("channels", []):
        rb, ra = m.get("residual_rms_before", {}).get(c), m.get("residual_rms_after", {}).get(c)
        ne, nu = m.get("noise_estimated", {}).get(c), m.get("noise_used", {}).get(c)
        if rb is None or ra is None or not nu:
            continue
        rows.append(f"     {c:5s} rms {rb:9.4g} -> {ra:9.4g} {m['units'][c]:5s}  "
                    f"(~{(rb / nu) ** 2:8.0f} -> {(ra / nu) ** 2:8.0f} x noise; noise used {nu:.3g}, "
                    f"estimated {ne if ne is not None else float('nan'):.2g})")
    return rows


def print_fit(doc: dict | None, err: str, dt: float, label: str) -> bool:
    """The run's heading and its fit before and after; False when diagnose refused it."""
    print(f"\n-- {label} ({dt:.0f} s)")
    if doc is None:
        print(f"   exit 2: {err}")
        return False
    print(f"   baseline {fit_line(doc, 'baseline')}")
    print(f"   final    {fit_line(doc)}")
    return True


def print_doc(doc: dict | None, err: str, dt: float, label: str) -> None:
    if not print_fit(doc, err, dt, label):
        return
    for row in channel_table(doc):
        print(row)
    for f in doc["findings"]:
        print(f"   finding: {finding_line(f)}")
    if "identified" in doc:
        ident = doc["identified"]
        print(f"   identified ({ident['method'].get('output_error')}; wind alongside "
              f"{ident['method'].get('wind_ned')}, airspeed gain "
              f"{ident['method'].get('airspeed_sensor_gain')}):")
        print("     " + ", ".join(f"{k}={v['value']:.4g}+-{v['sigma']:.2g}"
                                  for k, v in ident["coefficients"].items()))
        print("     held: " + ", ".join(sorted(ident.get("held", {}))))


def run_sitl(out: Path) -> None:
    """ArduPlane SITL (SIM_Plane physics): nominal Aerosonde vs identified on the first part."""
    print("\n=== ArduPlane SITL arduplane-guided-wind4 (true wind 4 m/s from 30 deg) ===")
    if not SITL.exists():
        print("   (recording not found)")
        return
    rec = f"{SITL}@{SITL_SPLIT_S:g}:"
    doc, dt, err = diagnose(rec, out / "sitl_nominal.json")
    print_doc(doc, err, dt, f"{SITL_SPLIT_S:g} s - end against the Aerosonde")
    doc, dt, err = diagnose(rec, out / "sitl_ident.json", None, f"{SITL}@0:{SITL_SPLIT_S:g}")
    print_doc(doc, err, dt,
              f"{SITL_SPLIT_S:g} s - end, identified on 0-{SITL_SPLIT_S:g} s (Aerosonde template)")
    # SITL's own physics (SIM_Plane) transcribed into the airframe format: what the model
    # family can do on this flight with the right coefficients, and identification from them
    doc, dt, err = diagnose(rec, out / "sitl_plane_nominal.json", SITL_PLANE)
    print_doc(doc, err, dt, f"{SITL_SPLIT_S:g} s - end against sitl_plane.toml (SIM_Plane transcribed)")
    doc, dt, err = diagnose(rec, out / "sitl_plane_ident.json", SITL_PLANE, f"{SITL}@0:{SITL_SPLIT_S:g}")
    print_doc(doc, err, dt,
              f"{SITL_SPLIT_S:g} s - end, identified on 0-{SITL_SPLIT_S:g} s (sitl_plane.toml template)")


def run_jsbsim(out: Path) -> None:
    """JSBSim c172p under the sim bridge (the flight of tests/test_diagnose_jsbsim.py)."""
    import importlib.util

    print("\n=== JSBSim c172p (tests/test_diagnose_jsbsim.py flight; wind 5 m/s from 307 deg) ===")
    spec = importlib.util.spec_from_file_location("jsbsim_proof", REPO / "tests" / "test_diagnose_jsbsim.py")
    try:
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except Exception as exc:  # jsbsim missing: the section is skipped, not the benchmark
        print(f"   skipped: {type(exc).__name__}: {exc}")
        return
    path = out / "c172p.tlog"
    t0 = time.perf_counter()
    mod.fly(path)
    print(f"   flight {time.perf_counter() - t0:.0f} s")
    rec = f"{path}@{mod.SPLIT_S:g}:{mod.DURATION_S:g}"
    doc, dt, err = diagnose(rec, out / "jsb_nominal.json", mod.C172P)
    print_doc(doc, err, dt, "second half against the hand-made c172p.toml")
    doc, dt, err = diagnose(rec, out / "jsb_ident.json", mod.C172P, f"{path}@0:{mod.SPLIT_S:g}")
    print_doc(doc, err, dt, "second half, identified on the first half (c172p.toml template)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("uavart", "alfa", "sitl", "jsbsim"))
    ap.add_argument("--out", type=Path, default=None, help="keep the JSON documents here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        if args.only in (None, "uavart"):
            run_uavart(out)
        if args.only in (None, "alfa"):
            run_alfa(out)
        if args.only in (None, "sitl"):
            run_sitl(out)
        if args.only in (None, "jsbsim"):
            run_jsbsim(out)
        print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
