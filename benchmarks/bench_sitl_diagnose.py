"""`companiond diagnose` on real ArduPlane firmware flights with SITL's own effects.

Each flight is bench_estimation_sitl.py's (``record``: TAKEOFF to 100 m, five GUIDED legs
with roll doublets, pitch 3-2-1-1s and throttle steps; ArduPlane V4.8.0-dev SITL, the
``plane`` model) with one SIM_* effect of ArduPilot's simulator, set at boot or, for an
effect with an onset, at the start of the third GUIDED leg. A user's view: the airframe
is identified from the healthy (calm) flight with ``companiond identify --template
companiond/diagnose/airframes/sitl_plane.toml`` (SIM_Plane transcribed), and each flight is read with
``companiond diagnose FLIGHT --airframe IDENTIFIED --reference HEALTHY --json OUT`` as a
subprocess of the public command line (against the template itself when identify refuses to
write an airframe, exit 2, as a user would then). Printed per flight: the effect injected, what
diagnose claimed (its claims' effect, target and parameters), the p-value of the claim
(or of the best candidate when nothing was claimed) and the wall time.

Run: ``python benchmarks/bench_sitl_diagnose.py [--record] [DIR]`` (DIR default
/tmp/companiond-sitl-diagnose; --record flies the flights into it; the SITL binary of
$COMPANIOND_SITL or ../shared/sitl/arduplane).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_estimation_sitl import record  # noqa: E402  (the flight profile, one copy)

#: SIM_Plane transcribed (docs/diagnose.md): the template identify starts from
TEMPLATE = REPO / "companiond" / "diagnose" / "airframes" / "sitl_plane.toml"
CALM = {"SIM_WIND_SPD": 0.0, "SIM_SERVO_SPEED": 0.0}
#: name -> (boot parameters, parameters set at the onset or None, what is injected)
FLIGHTS = {
    "healthy": (CALM, None, "none (the reference)"),
    "wind7": ({**CALM, "SIM_WIND_SPD": 7.0, "SIM_WIND_DIR": 240.0}, None,
              "wind 7 m/s from 240 deg"),
    "servo_slow": ({**CALM, "SIM_SERVO_SPEED": 0.3}, None,
                   "servo speed SIM_SERVO_SPEED 0.3 s per 60 deg"),
    # SIM_ENGINE_MUL scales the servo channels of the SIM_ENGINE_FAIL bitmask (bit 2: the
    # throttle, SERVO3) on their way into the physics: SERVO_OUTPUT_RAW still reads the
    # autopilot's own output
    "engine_0.6": (CALM, {"SIM_ENGINE_MUL": 0.6, "SIM_ENGINE_FAIL": 4},
                   "engine SIM_ENGINE_MUL 0.6 (SIM_ENGINE_FAIL 4) from leg 3"),
    "pitot_1.2": ({**CALM, "SIM_ARSPD_RATIO": 1.99 / 1.44}, None,
                  "pitot reads 1.2 x (SIM_ARSPD_RATIO 1.38, ARSPD_RATIO 1.99)"),
    "gps_lag_300": ({**CALM, "SIM_GPS1_LAG_MS": 300.0}, None,
                    "GPS lag SIM_GPS1_LAG_MS 300 (EK3_GPS_DELAY left at its default)"),
    "turbulence": ({**CALM, "SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 120.0, "SIM_WIND_TURB": 2.0},
                   None, "wind 5 m/s from 120 deg, SIM_WIND_TURB 2"),
}


def run(cmd: list[str]) -> tuple[int, float, str]:
    t0 = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    return done.returncode, time.monotonic() - t0, (done.stderr.strip().splitlines()[-1:] \
        and done.stderr.strip().splitlines()[-1]) or ""


def _p(finding: dict) -> float:
    test = finding.get("test") or {}
    p = test.get("p_value")
    return float("nan") if p is None else float(p)


def _p_text(finding: dict) -> str:
    p = _p(finding)
    return "-" if p != p else f"{p:.2g}"  # NaN: the finding carries no test


def _describe(finding: dict) -> str:
    # scalars only: a structural mismatch's increments and residual terms are its own table
    params = ", ".join(f"{k} {v:.3g}" for k, v in (finding.get("params") or {}).items()
                       if isinstance(v, int | float) and not isinstance(v, bool))
    onset = finding.get("t_start_s")
    where = f" from {onset:.0f} s" if isinstance(onset, int | float) else ""
    return f"{finding.get('effect')} {finding.get('target') or ''} ({params}){where}".replace(
        "  ", " ")


def claims_of(doc: dict) -> tuple[str, str]:
    """What diagnose claimed (its ``significant`` findings) and their p-values; when it
    claimed nothing, its best candidate weighed and not claimed."""
    findings = doc.get("findings") or []
    claimed = [f for f in findings if f.get("significant")]
    if claimed:
        return "; ".join(map(_describe, claimed)), ", ".join(map(_p_text, claimed))
    if findings:
        best = min(findings, key=_p)
        return f"nothing (best candidate: {_describe(best)})", _p_text(best)
    return "nothing", "-"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", nargs="?", default="/tmp/companiond-sitl-diagnose")
    ap.add_argument("--record", action="store_true", help="fly the flights into DIR first")
    ap.add_argument("--only", nargs="+", choices=sorted(FLIGHTS), default=sorted(FLIGHTS))
    ap.add_argument("--from-json", action="store_true",
                    help="print the table from the diagnose documents already in DIR")
    args = ap.parse_args(argv)
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    for name in ["healthy", *args.only]:
        path = folder / f"{name}.tlog"
        if (args.record and name in args.only) or not path.exists():
            params, onset, _ = FLIGHTS[name]
            record(path, params, onset)
    healthy = folder / "healthy.tlog"
    airframe = folder / "identified.toml"
    cli = [sys.executable, "-m", "companiond"]
    if not airframe.exists():
        code, wall, last = run([*cli, "identify", "--template", str(TEMPLATE), "--out",
                                str(airframe), str(healthy)])
        if code == 2:  # identify refused: a user diagnoses against the template then
            print(f"identify refused ({code}): {last}; diagnosing against the template "
                  f"{TEMPLATE.name}", flush=True)
            airframe = TEMPLATE
        elif code:
            print(f"identify failed ({code}): {last}", file=sys.stderr)
            return 1
        else:
            print(f"identified {airframe} from {healthy} in {wall:.0f} s")
    print("| flight | effect injected | diagnose claimed | p-value | exit | wall |")
    print("|---|---|---|---|---|---|")
    for name in args.only:
        out = folder / f"{name}.diagnose.json"
        if args.from_json:
            code, wall, last = 0, float("nan"), ""
        else:
            code, wall, last = run([*cli, "diagnose", str(folder / f"{name}.tlog"),
                                    "--airframe", str(airframe), "--reference", str(healthy),
                                    "--json", str(out), "--quiet"])
        try:
            claimed, p = claims_of(json.loads(out.read_text()))
        except (OSError, ValueError):
            claimed, p = f"no JSON: {last}", "-"
        print(f"| {name} | {FLIGHTS[name][2]} | {claimed} | {p} | {code} | {wall:.0f} s |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
