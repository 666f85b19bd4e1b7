"""``companiond identify``: estimate an airframe's coefficients from a healthy flight."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="RECORDING", help="a healthy flight (.tlog, .bin, .csv)")
    parser.add_argument("--template", default="aerosonde", metavar="FILE_OR_NAME",
                        help="airframe whose geometry, mass and servo map to start from (default aerosonde)")
    parser.add_argument("--out", required=True, metavar="AIRFRAME.toml", help="airframe file to write")


def run(args: argparse.Namespace) -> int:
    # the identification (numpy, scipy) loads when the command runs, not for --help
    from pathlib import Path

    from companiond.cli import UsageError
    from companiond.diagnose.pipeline import identify_recording
    from companiond.identify.coefficients import value_of
    from companiond.identify.data import RecordingUnusable
    from companiond.model.airframe import AirframeError, airframe_to_toml, load_airframe

    try:
        template = load_airframe(args.template)
    except AirframeError as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    try:
        ident = identify_recording(args.recording, template)
    except RecordingUnusable as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    worse = ident.worse_than_template()
    if worse is not None:
        raise UsageError(worse)
    how = "equation error + output error" if ident.method.get("output_error") == "accepted" \
        else "equation error"
    header = (f"Identified by companiond identify from {Path(args.recording).name} "
              f"(template {template.name}, {ident.n_samples} samples, {how}).\n"
              "Uncertainties are 1 sigma (Cramer-Rao, corrected for coloured residuals). Coefficients\n"
              "marked 'template value kept' were not resolved by the flight.")
    text = airframe_to_toml(ident.airframe, comments=ident.comments(), header=header)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(f"identified {len(ident.values)} coefficients from {ident.n_samples} samples ({how}) -> {args.out}")
    for k in sorted(ident.sigma):
        print(f"  {k:<22} {ident.values[k]:+10.4f}  +- {ident.sigma[k]:.4f}   "
              f"(template {value_of(template, k):+.4f})")
    if ident.held:
        print("held at the template's value (or near it), with the reason:")
        for k in sorted(ident.held):
            print(f"  {k:<22} {ident.held[k]}")
    wind = ident.method.get("wind_ned")
    if wind is not None:
        print(f"  steady wind fitted alongside (not written): {wind} m/s NED")
    if "airspeed_sensor_gain" in ident.method:
        print(f"  airspeed sensor reads {ident.method['airspeed_sensor_gain']:.3f} x true airspeed "
              "(fitted alongside, not written)")
    print("  equation-error R^2: " + ", ".join(f"{k} {v:.2f}" for k, v in ident.r2.items()))
    return 0
