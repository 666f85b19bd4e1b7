"""Fleet diagnosis throughput and the generated fleet's trend detection.

Flies the generated fleet (sim_bridge.fleet.plan_fleet: by default 8 vehicles x 12 flights
of 20 s, six Aerosondes on the sim bridge and two Cessna 172s on the JSBSim plant; vehicle
2's aileron loses 2 % a flight, vehicle 5 gains parasitic drag after its sixth flight),
then diagnoses a sample of it serially (in this process), on a LocalCluster of 1 worker and
of 2 workers (no cache, the same recordings each time), and prints recordings per minute,
the 2-worker/1-worker ratio and the scheduler's overhead per recording (a worker's wall time
less the diagnoses' own compute time). Last, with ``--report``, the whole fleet on 2 workers
and the fleet report's named vehicles.

    nice -n 10 python benchmarks/bench_fleet.py --out /tmp/bench-fleet [--sample 8] [--report]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core per diagnosis, as the workers run it

from companiond.fleet import diagnose_fleet, fleet_report, write_fleet_report  # noqa: E402
from companiond.fleet.report import summary_lines  # noqa: E402
from sim_bridge.fleet import fly_fleet, plan_fleet  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench-fleet"))
    ap.add_argument("--vehicles", type=int, default=8)
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    ap.add_argument("--drag-after", type=int, default=6,
                    help="the drag rise comes after this flight (default 6)")
    ap.add_argument("--jsbsim", type=int, default=2,
                    help="the last N vehicles are JSBSim Cessna 172s (default 2)")
    ap.add_argument("--sample", type=int, default=8,
                    help="recordings in each throughput run (default 8)")
    ap.add_argument("--report", action="store_true", help="then the whole fleet and its report")
    args = ap.parse_args()

    plan = plan_fleet(args.vehicles, args.flights, drag=min(5, args.vehicles - args.jsbsim),
                      drag_after=args.drag_after, jsbsim=args.jsbsim)
    t0 = time.monotonic()
    paths = fly_fleet(plan, args.out / "recordings", duration_s=args.duration, processes=2)
    print(f"machine: {platform.node()}, {os.cpu_count()} cores; fleet {args.vehicles} x "
          f"{args.flights} flights of {args.duration:.0f} s ({args.jsbsim} vehicles on JSBSim) "
          f"flown in {time.monotonic() - t0:.0f} s")
    # the sample mixes vehicles and flights as the fleet does (every k-th recording)
    sample = paths[::max(len(paths) // args.sample, 1)][:args.sample]
    rows = []
    for label, workers in (("serial (in process)", 0), ("LocalCluster, 1 worker", 1),
                           ("LocalCluster, 2 workers", 2)):
        result = diagnose_fleet(sample, workers=workers, progress=None)
        compute = sum(r.compute_s for r in result.results)
        per_min = 60.0 * len(sample) / result.wall_s
        overhead = (result.wall_s * max(workers, 1) - compute) / len(sample)
        rows.append((label, result.wall_s, per_min, compute / len(sample), overhead))
        print(f"{label:<26} {len(sample)} recordings in {result.wall_s:7.1f} s: "
              f"{per_min:6.2f} recordings/min; compute {compute / len(sample):5.1f} s/recording; "
              f"overhead {overhead:+5.2f} s/recording", flush=True)
    print(f"2 workers / 1 worker: {rows[2][2] / rows[1][2]:.2f}x; "
          f"2 workers / serial: {rows[2][2] / rows[0][2]:.2f}x")
    if args.report:
        t0 = time.monotonic()
        result = diagnose_fleet(paths, workers=2, cache_dir=args.out / "cache", progress=None)
        doc = fleet_report(result.results)
        page, _ = write_fleet_report(doc, args.out / "report")
        print(f"whole fleet ({len(paths)} recordings) on 2 workers: {time.monotonic() - t0:.0f} s;"
              f" {doc['diagnosed']} diagnosed, {len(doc['failed'])} failed; report {page}")
        print("\n".join(summary_lines(doc)))


if __name__ == "__main__":
    main()
