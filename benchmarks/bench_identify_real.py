"""``identify`` and the model terms on aircraft outside the model family: the proof's tables.

    python benchmarks/bench_identify_real.py [--only jsbsim|uavart|alfa|sitl]

Every figure is the tool's own method: windows of 3 s simulated from the recorded state at
their start through the recorded surfaces (identify.windows, the steady wind of the data's
own evidence), never refitted on the data they score.

- **JSBSim c172p** (the sim bridge's JSBSim plant; the doublet flight of
  benchmarks/bench_diagnose_jsbsim.py, cached in /tmp/diagnose-runs/jsbsim-set/healthy.tlog):
  identified on the first half, the second half's residual in multiples of the noise
  (diagnose's ``cost_to_noise``) with the hand-made template, the identified airframe, and
  the identified airframe with the model terms ``diagnose`` claims on the first half; the
  terms found next to the functions of JSBSim's own aircraft file.
- **UAV-ART** (../shared/data/real/uavart-doublets; surfaces through PWM2degree_v4.csv):
  identified from three doublets of 2022-05-07 11-13-57, every other doublet predicted;
  R^2 per channel, on-axis (q on elevator, p on aileron, r on rudder) and off-axis.
- **ALFA** (Carbon-Z T-28): identified from alfa-no-failure, the right-aileron flight's
  healthy part (before the onset its PROVENANCE.md gives, 73.38 s) predicted; R^2 of p, q, r
  with the template and the identified airframe.
- **ArduPlane SITL** (../shared/data/sitl): identified on 0-150 s, 150 s-end scored.

Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from companiond import one_blas_thread

one_blas_thread()

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import numpy as np  # noqa: E402
from bench_diagnose_real import ALFA, F1, F2, F3, REAL, SITL, UAVART, UAVART_AIRFRAME, concat_csv  # noqa: E402

from companiond.diagnose.pipeline import Settings, diagnose_flight  # noqa: E402
from companiond.diagnose.read import load_flight  # noqa: E402
from companiond.identify.data import RecordingUnusable  # noqa: E402
from companiond.identify.fit import identify_flight  # noqa: E402
from companiond.identify.wind import steady_wind_ned  # noqa: E402
from companiond.identify.windows import cut_windows, fit_metrics, nominal_params, param_index  # noqa: E402
from companiond.model.airframe import Airframe, load_airframe  # noqa: E402

AIRFRAMES = REPO / "companiond" / "diagnose" / "airframes"
JSBSIM_FLIGHT = Path("/tmp/diagnose-runs/jsbsim-set/healthy.tlog")
JSBSIM_SPLIT_S = 75.0
JSBSIM_END_S = 150.0
ALFA_ONSET_S = 73.38  # alfa-right-aileron-failure/PROVENANCE.md
ALFA_MARGIN_S = 1.0
SITL_SPLIT_S = 150.0
ON_AXIS = {"el": "q", "ail": "p", "rud": "r"}


def predicted(path: str, airframe: Airframe, max_windows: int = 60) -> dict:
    """Windows of ``path`` flown with ``airframe`` in the data's steady wind: R^2 per channel
    and the cost in multiples of the noise."""
    flight = load_flight(path, airframe)
    windows = cut_windows(flight, airframe, max_windows=max_windows)
    theta = nominal_params(airframe)
    i = param_index("wind_n")
    theta[i:i + 3] = steady_wind_ned(flight)
    fit, score, _ = fit_metrics(windows, theta)
    r = windows.residuals(theta[None])
    return {"fit": fit, "score": score, "cost_to_noise": float(np.mean(r**2)),
            "windows": int(windows.starts.size)}


def identify(path: str, template: Airframe) -> tuple[Airframe, object, float]:
    t0 = time.perf_counter()
    ide = identify_flight(load_flight(path, template), template, Path(path.split("@")[0]).name)
    return ide.airframe, ide, time.perf_counter() - t0


def r2(res: dict, ch: str) -> str:
    v = res["fit"].get(ch, {}).get("r2")
    return "-" if v is None or not math.isfinite(v) else f"{v:+.2f}"


# --- JSBSim ---------------------------------------------------------------------------------

#: What each regressor of the vocabulary stands for among a JSBSim aircraft's properties.
_JSBSIM_NAMES = {"alpha_dot_hat": ("alphadot",),
                 "t_c": ("qbar-induced", "propulsion", "thrust"),
                 "delta_t": ("qbar-induced", "propulsion", "thrust", "throttle"),
                 "q_hat": ("q-aero",), "p_hat": ("p-aero",),
                 "r_hat": ("r-aero",), "alpha": ("aero/alpha",), "beta": ("aero/beta",),
                 "delta_e": ("elevator",), "delta_a": ("aileron",), "delta_r": ("rudder",)}


def jsbsim_functions(aircraft: str = "c172p") -> dict[str, list[tuple[str, str]]]:
    """Axis -> ``(function name, the properties it reads)`` of JSBSim's own aerodynamics
    (``aero/function/qbar-induced-psf`` is the propeller's slipstream over the tail)."""
    import jsbsim  # the optional extra: only this table needs it

    root = Path(jsbsim.get_default_root_dir()) / "aircraft" / aircraft / f"{aircraft}.xml"
    tree = ET.parse(root)
    out: dict[str, list[tuple[str, str]]] = {}
    for axis in tree.getroot().iter("axis"):
        for fn in axis.findall("function"):
            props = " ".join(p.text or "" for tag in ("property", "independentVar") for p in fn.iter(tag))
            out.setdefault(axis.get("name"), []).append((fn.get("name"), props.lower()))
    return out


def run_jsbsim() -> None:
    print("\n=== JSBSim c172p: identified on 0-75 s, 75-150 s predicted ===")
    if not JSBSIM_FLIGHT.exists():
        print(f"  {JSBSIM_FLIGHT} missing: run benchmarks/bench_diagnose_jsbsim.py --fly-only first")
        return
    template = load_airframe(AIRFRAMES / "c172p.toml")
    fit_part = f"{JSBSIM_FLIGHT}@0:{JSBSIM_SPLIT_S:g}"
    score_part = f"{JSBSIM_FLIGHT}@{JSBSIM_SPLIT_S:g}:{JSBSIM_END_S:g}"
    ident, _, t_id = identify(fit_part, template)
    t0 = time.perf_counter()
    diag = diagnose_flight(load_flight(fit_part, ident), ident, "c172p-identified", Settings())
    t_diag = time.perf_counter() - t0
    with_terms = diag.windows.airframe
    claimed = [f for f in diag.document["findings"] if f["effect"] == "model_term" and f["significant"]]
    rows = [("template c172p.toml", template), ("identified on 0-75 s", ident),
            ("identified + model terms claimed on 0-75 s", with_terms)]
    print(f"  (identify {t_id:.0f} s, diagnose of the identification part {t_diag:.0f} s)")
    print("  | airframe | residual / noise | p | q | r | phi | theta | Va |")
    print("  |---|---|---|---|---|---|---|---|")
    for label, af in rows:
        res = predicted(score_part, af)
        cells = " | ".join(r2(res, c) for c in ("p", "q", "r", "phi", "theta", "Va"))
        print(f"  | {label} | {res['cost_to_noise']:.1f}x | {cells} |")
    print("  model terms claimed on the identification part:")
    for f in claimed:
        print(f"    {f['target']} {f['params']} (p = {f['test']['p_value']:.2g})")
    if not claimed:
        print("    none")
    searches = diag.document["findings"]
    weighed = [f for f in searches if f["effect"] == "model_term" and not f["significant"]]
    for f in weighed:
        print(f"    weighed, not claimed: {f['target']} {f['params']} (p = {f['test']['p_value']:.2g})")
    print("  proposals not weighed: " + "; ".join(diag.document["method"]["model_terms"]["not_weighed"][:8]))
    try:
        functions = jsbsim_functions()
    except ImportError:
        print("  (jsbsim not installed: JSBSim's own terms not listed)")
        return
    print("  JSBSim's own c172p aerodynamics (the truth the terms stand for):")
    for axis, fns in functions.items():
        print(f"    {axis}: " + ", ".join(name.split("/")[-1] for name, _ in fns))
    for f in claimed + weighed:
        regs = f["params"].get("regressors", {})
        def names_all(text: str, regs=regs) -> bool:
            return bool(regs) and all(any(k in text.lower() for k in _JSBSIM_NAMES.get(r, ())) for r in regs)

        match = [name.split("/")[-1] for fns in functions.values() for name, props in fns if names_all(props)]
        print(f"    {f['target']} {'*'.join(regs) or 'table(alpha)'} stands for: {', '.join(match) or '?'}")


# --- UAV-ART --------------------------------------------------------------------------------

UAVART_FIT = [f"{F1}_el_1", f"{F1}_el_2", f"{F1}_ail_1"]
UAVART_SCORE = [f"{F1}_el_3", f"{F1}_el_4", f"{F1}_ail_2", f"{F1}_ail_3", f"{F1}_ail_4", f"{F1}_rud_1",
                f"{F2}_el_1", f"{F2}_ail_1", f"{F2}_ail_2", f"{F3}_el_1", f"{F3}_ail_1"]


def run_uavart(tmp: Path) -> None:
    print("\n=== UAV-ART: identified from three doublets of 2022-05-07 11-13-57, the others predicted ===")
    template = load_airframe(UAVART_AIRFRAME)
    fit_path = concat_csv(UAVART_FIT, tmp / "uavart_fit.csv")  # the calibration is copied beside it
    ident, ide, t_id = identify(str(fit_path), template)
    print(f"  identified from {', '.join(n[len(F1) + 1:] for n in UAVART_FIT)} in {t_id:.0f} s; held: "
          + ", ".join(sorted(ide.held)))
    print("  | doublet | day | airframe | on-axis R^2 | p | q | r | phi | theta | off-axis min |")
    print("  |---|---|---|---|---|---|---|---|---|---|")
    for name in UAVART_SCORE:
        kind = name.split("_")[-2]
        on = ON_AXIS[kind]
        day = "same day" if name.startswith("2022_05_07") else "other day"
        for label, af in (("template", template), ("identified", ident)):
            try:
                res = predicted(str(UAVART / f"{name}.csv"), af)
            except RecordingUnusable as exc:  # a doublet too short to cut windows from: say so
                print(f"  | {name} | {day} | {label} | {str(exc).splitlines()[0]} |")
                continue
            off = [res["fit"][c]["r2"] for c in ("p", "q", "r") if c != on and c in res["fit"]]
            short = name[len(F1) + 1:] if name.startswith(F1) else name
            cells = " | ".join(r2(res, c) for c in ("p", "q", "r", "phi", "theta"))
            print(f"  | {short} | {day} | {label} | {r2(res, on)} | {cells} | {min(off):+.2f} |")


# --- ALFA -----------------------------------------------------------------------------------

def run_alfa() -> None:
    print("\n=== ALFA: identified from alfa-no-failure, right-aileron flight before its onset predicted ===")
    assert "alfa-no-failure" in ALFA
    template = load_airframe("aerosonde")
    ident, ide, t_id = identify(str(REAL / "alfa-no-failure"), template)
    print(f"  template: aerosonde; identified in {t_id:.0f} s; held: {', '.join(sorted(ide.held))}")
    healthy_part = f"{REAL / 'alfa-right-aileron-failure'}@0:{ALFA_ONSET_S - ALFA_MARGIN_S:g}"
    print("  | flight | airframe | p | q | r | phi | theta | residual / noise |")
    print("  |---|---|---|---|---|---|---|---|")
    for flight, path in (("alfa-no-failure (its own fit data)", str(REAL / "alfa-no-failure")),
                         (f"right-aileron 0-{ALFA_ONSET_S - ALFA_MARGIN_S:g} s", healthy_part)):
        for label, af in (("template", template), ("identified", ident)):
            res = predicted(path, af)
            cells = " | ".join(r2(res, c) for c in ("p", "q", "r", "phi", "theta"))
            print(f"  | {flight} | {label} | {cells} | {res['cost_to_noise']:.1f}x |")


# --- SITL -----------------------------------------------------------------------------------

def run_sitl() -> None:
    print("\n=== ArduPlane SITL: identified on 0-150 s, 150 s-end predicted ===")
    template = load_airframe(AIRFRAMES / "sitl_plane.toml")
    ident, _, t_id = identify(f"{SITL}@0:{SITL_SPLIT_S:g}", template)
    print(f"  template sitl_plane.toml; identified in {t_id:.0f} s")
    print("  | airframe | residual / noise | p | q | r | phi | theta | Va |")
    print("  |---|---|---|---|---|---|---|---|")
    for label, af in (("template", template), ("identified", ident)):
        res = predicted(f"{SITL}@{SITL_SPLIT_S:g}:", af)
        print(f"  | {label} | {res['cost_to_noise']:.1f}x | "
              + " | ".join(r2(res, c) for c in ("p", "q", "r", "phi", "theta", "Va")) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("jsbsim", "uavart", "alfa", "sitl"))
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()} {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; "
          f"python {platform.python_version()}")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name, run in (("jsbsim", run_jsbsim), ("uavart", lambda: run_uavart(Path(tmp))),
                          ("alfa", run_alfa), ("sitl", run_sitl)):
            if args.only in (None, name):
                run()
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
