"""Fleet diagnosis throughput and the generated fleet's trend detection.

Flies the generated fleet (sim_bridge.fleet.plan_fleet: by default 8 vehicles x 12 flights
of 20 s, six Aerosondes on the sim bridge and two Cessna 172s on the JSBSim plant; vehicle
2's aileron loses 2 % a flight, vehicle 5 gains parasitic drag after its sixth flight),
then measures throughput on a sample of it: serially (in this process), on a LocalCluster
of 1 worker and on one of 2 workers, the same recordings each time, no cache.

Both clusters are started (and timed) first, and every worker has diagnosed one recording
before the clock runs, so the runs measure the steady state a fleet of hundreds of
recordings sees rather than the few seconds each worker spends importing companiond. The
three configurations then take turns for ``--rounds`` rounds: the machine's speed drifts
from minute to minute, and a ratio is taken within a round, where all three met the same
machine. Printed per configuration: recordings per minute, compute per recording (the
diagnoses' own time) and the scheduler's overhead per recording (a worker's wall time less
the diagnoses' compute time); then the 2-worker / 1-worker ratio of each round and their
median. Last, with ``--report``, the whole fleet on 2 workers and the fleet report's named
vehicles.

    nice -n 10 python benchmarks/bench_fleet.py --out /tmp/bench-fleet [--sample 24] [--rounds 3] [--report]
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import time
import warnings
from pathlib import Path

from companiond import one_blas_thread

one_blas_thread()  # one core per diagnosis, as the workers run it

from distributed import Client, LocalCluster  # noqa: E402

from companiond.fleet import diagnose_fleet, fleet_report, write_fleet_report  # noqa: E402
from companiond.fleet.report import summary_lines  # noqa: E402
from companiond.fleet.run import airframe_for, diagnose_one, local_cluster  # noqa: E402
from sim_bridge.fleet import fly_fleet, plan_fleet  # noqa: E402

CONFIGS = (("serial (in process)", 0), ("LocalCluster, 1 worker", 1),
           ("LocalCluster, 2 workers", 2))


def _started_cluster(workers: int, warm_up: Path) -> tuple[LocalCluster, float, float]:
    """The LocalCluster diagnose_fleet starts, its start time and its warm-up time
    (every worker diagnoses ``warm_up`` once: the imports and first-call costs)."""
    t0 = time.monotonic()
    cluster = local_cluster(workers)
    started = time.monotonic() - t0
    t0 = time.monotonic()
    with Client(cluster) as client:
        futures = [client.submit(diagnose_one, str(warm_up), airframe_for(warm_up, "aerosonde"),
                                 workers=[address], pure=False)
                   for address in client.scheduler_info()["workers"]]
        client.gather(futures)
    return cluster, started, time.monotonic() - t0


def main() -> None:
    # the two clusters' shutdown chatter, and the second's note that the first holds the
    # HTTP port, are not figures
    logging.getLogger("distributed").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message="Port 8787 is already in use")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench-fleet"))
    ap.add_argument("--vehicles", type=int, default=8)
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    ap.add_argument("--drag-after", type=int, default=6,
                    help="the drag rise comes after this flight (default 6)")
    ap.add_argument("--jsbsim", type=int, default=2,
                    help="the last N vehicles are JSBSim Cessna 172s (default 2)")
    ap.add_argument("--sample", type=int, default=24,
                    help="recordings in each throughput run (default 24)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds of the three configurations, taking turns (default 3)")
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

    clusters = {}
    for _, workers in CONFIGS[1:]:
        cluster, started, warmed = _started_cluster(workers, sample[0])
        clusters[workers] = cluster
        print(f"LocalCluster of {workers}: started in {started:.1f} s, every worker's first "
              f"diagnosis (imports included) {warmed:.1f} s", flush=True)
    runs: dict[int, list[tuple[float, float, float]]] = {w: [] for _, w in CONFIGS}
    try:
        for round_ in range(1, args.rounds + 1):
            for label, workers in CONFIGS:
                address = None if workers == 0 else clusters[workers].scheduler_address
                result = diagnose_fleet(sample, workers=0 if address is None else workers,
                                        scheduler=address, progress=None)
                compute = sum(r.compute_s for r in result.results) / len(sample)
                overhead = (result.wall_s * max(workers, 1)) / len(sample) - compute
                runs[workers].append((result.wall_s, compute, overhead))
                print(f"round {round_}: {label:<24} {len(sample)} recordings in "
                      f"{result.wall_s:6.1f} s: {60.0 * len(sample) / result.wall_s:6.2f} "
                      f"recordings/min; compute {compute:4.2f} s/recording; overhead "
                      f"{overhead:+5.2f} s/recording", flush=True)
    finally:
        for cluster in clusters.values():
            cluster.close()

    print(f"\nmedian of {args.rounds} rounds, {len(sample)} recordings each:")
    for label, workers in CONFIGS:
        wall = statistics.median(r[0] for r in runs[workers])
        compute = statistics.median(r[1] for r in runs[workers])
        overhead = statistics.median(r[2] for r in runs[workers])
        print(f"  {label:<24} {60.0 * len(sample) / wall:6.2f} recordings/min; compute "
              f"{compute:4.2f} s/recording; overhead {overhead:+5.2f} s/recording")
    ratios = [one[0] / two[0] for one, two in zip(runs[1], runs[2], strict=True)]
    serial = [one[0] / two[0] for one, two in zip(runs[0], runs[2], strict=True)]
    print("2 workers / 1 worker per round: " + ", ".join(f"{r:.2f}x" for r in ratios)
          + f"; median {statistics.median(ratios):.2f}x")
    print("2 workers / serial per round: " + ", ".join(f"{r:.2f}x" for r in serial)
          + f"; median {statistics.median(serial):.2f}x")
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
