"""``companiond diagnose``: why a simulation and a recording differ (contracts/diagnose.md)."""

from __future__ import annotations

import argparse
import sys

from companiond import one_blas_thread


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="RECORDING", nargs="+",
                        help=".tlog, .bin, .csv or an ALFA folder; with --fleet-report, any "
                             "number of recordings, folders and globs")
    parser.add_argument("--airframe", default="aerosonde", metavar="FILE_OR_NAME",
                        help="airframe file or built-in name (default aerosonde); with --fleet-report, for "
                             "every recording whose folder holds no airframe.toml of its own")
    parser.add_argument("--json", metavar="OUT.json", help="write the companiond.diagnose/1 document")
    parser.add_argument("--report", metavar="OUT_DIR", help="write plots and an HTML page")
    parser.add_argument("--identify-from", metavar="HEALTHY_RECORDING",
                        help="identify the airframe from a healthy flight first (FILE or "
                             "FILE@T0:T1 for a part of it), then diagnose; a claim the healthy "
                             "flight needs too describes the airframe model and is not claimed")
    parser.add_argument("--reference", metavar="HEALTHY_RECORDING",
                        help="a healthy flight of the same aircraft (FILE or FILE@T0:T1), the one "
                             "--airframe was identified from: a claim it needs too describes the "
                             "airframe model and is not claimed (default: --identify-from's flight)")
    parser.add_argument("--write-airframe", metavar="OUT.toml",
                        help="write the airframe with the model terms diagnose claimed (and the "
                             "changes of the family's coefficients that come with them), which "
                             "companiond sim can fly")
    parser.add_argument("--max-effects", type=int, default=2, help="catalog effects to combine (default 2)")
    parser.add_argument("--false-alarm", type=float, default=0.01, metavar="P",
                        help="probability of any claim on a recording the model explains, per "
                             "recording (default 0.01)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    # the fleet's options (companiond/commands/fleet_diagnose.py)
    parser.add_argument("--fleet-report", metavar="OUT",
                        help="diagnose every recording on Dask and write OUT/fleet.html and "
                             "OUT/fleet.json (per-vehicle trends; docs/fleet.md)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help="with --fleet-report: a running Dask scheduler (default: a "
                             "LocalCluster on this machine)")
    parser.add_argument("--workers", type=int, default=2,
                        help="with --fleet-report: LocalCluster worker processes (default 2)")


def run(args: argparse.Namespace) -> int:
    # before numpy loads (one_blas_thread says why)
    one_blas_thread()
    # several recordings: the fleet run, its own module (after the BLAS setting above)
    from companiond.commands.fleet_diagnose import one_recording, run_fleet_report

    if args.fleet_report:
        return run_fleet_report(args)
    args.recording = one_recording(args)
    # numpy-backed modules load here, after the BLAS setting above
    import json
    import time
    from pathlib import Path

    from companiond.cli import UsageError
    from companiond.diagnose.pipeline import Settings, diagnose_recording, identify_recording
    from companiond.identify.data import RecordingUnusable
    from companiond.model.airframe import AirframeError, load_airframe

    start = time.monotonic()

    def progress(text: str) -> None:
        if not args.quiet:
            print(f"[{time.monotonic() - start:6.1f} s] {text}", file=sys.stderr, flush=True)

    if not 0.0 < args.false_alarm < 1.0:
        raise UsageError(f"--false-alarm {args.false_alarm:g}: a probability between 0 and 1 is needed")
    if args.max_effects < 0:
        raise UsageError(f"--max-effects {args.max_effects}: a count of 0 or more is needed")
    try:
        airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    name = Path(args.airframe).stem if Path(args.airframe).exists() else args.airframe
    identified = None
    try:
        if args.identify_from:
            progress(f"identifying the airframe from {args.identify_from}")
            identified = identify_recording(args.identify_from, airframe, progress=progress)
            airframe = identified.airframe
            name = f"{name} identified from {Path(args.identify_from).name}"
        progress(f"reading {args.recording}")
        # the healthy flight also tells a real change from what the identification lacks
        settings = Settings(false_alarm=args.false_alarm, max_effects=args.max_effects)
        reference = args.reference or args.identify_from or None
        diagnosis = diagnose_recording(args.recording, airframe, name, settings, reference=reference,
                                       progress=progress)
    except RecordingUnusable as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    doc = diagnosis.document
    if identified is not None:
        doc["identified"] = identified.summary_dict()
    print(diagnosis.summary())
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=2))
    if args.write_airframe:
        from companiond.diagnose.terms import airframe_document  # only for --write-airframe

        Path(args.write_airframe).parent.mkdir(parents=True, exist_ok=True)
        Path(args.write_airframe).write_text(airframe_document(diagnosis, Path(args.recording).name))
        progress(f"airframe with the model terms: {args.write_airframe}")
    if args.report:
        from companiond.diagnose.figures import write_report  # matplotlib: only for --report

        page = write_report(diagnosis, args.report)
        progress(f"report: {page}")
    progress("done")
    return 0
