"""Where the test suite's time goes: CPU seconds and wall seconds per test file.

The suite runs on two cores, so its wall time cannot fall below its CPU time over two,
however xdist spreads the tests; this tells which files hold that CPU. As a pytest plugin it
records, per test, the CPU time of the worker process and of the children it reaped (the
subprocesses, process pools and clusters a test starts and stops) and the wall time, one
JSON line per test in ``$SUITE_CPU_DIR`` (default ``suite-cpu/``); run as a script it prints
the table.

    PYTHONPATH=benchmarks python -m pytest -q -p suite_cpu    # the README's suite, recorded
    python benchmarks/suite_cpu.py [--top 30] [--schedule] [DIR]  # the table

Children still running when a test ends (a session-wide server) are counted when reaped,
under the test that reaps them. Wall seconds are each test's own, including its setup and
teardown; their sum over the workers is the workers' busy time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest

DEFAULT_DIR = "suite-cpu"


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    cpu0, wall0, start = _cpu_s(), time.monotonic(), time.time()
    yield
    out = Path(os.environ.get("SUITE_CPU_DIR", DEFAULT_DIR))
    out.mkdir(parents=True, exist_ok=True)
    record = {"test": item.nodeid, "cpu_s": _cpu_s() - cpu0, "wall_s": time.monotonic() - wall0,
              "start": start, "worker": os.environ.get("PYTEST_XDIST_WORKER", "main")}
    with open(out / f"{os.getpid()}.jsonl", "a") as f:
        f.write(json.dumps(record) + "\n")


def per_file(folder: Path) -> dict[str, tuple[float, float, int]]:
    """``{test file: (CPU s, wall s, tests)}`` from the records in ``folder``."""
    totals: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    for path in sorted(folder.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            record = json.loads(line)
            entry = totals[record["test"].split("::", 1)[0]]
            entry[0] += record["cpu_s"]
            entry[1] += record["wall_s"]
            entry[2] += 1
    return {k: (v[0], v[1], int(v[2])) for k, v in totals.items()}


def schedule(folder: Path) -> list[str]:
    """Lines on how the workers' time was spread: each worker's busy time and when it ran out
    of work, from the first test's start (a worker idle long before the last one ends holds
    no test that could have moved), and the longer tests still running at the end."""
    records = [json.loads(line) for path in sorted(folder.glob("*.jsonl"))
               for line in path.read_text().splitlines()]
    records = [r for r in records if "start" in r]
    if not records:
        return []
    t0 = min(r["start"] for r in records)
    end = max(r["start"] + r["wall_s"] for r in records)
    lines = [f"first test to last: {end - t0:.0f} s"]
    workers: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        workers[r["worker"]].append(r)
    for name, own in sorted(workers.items()):
        busy = sum(r["wall_s"] for r in own)
        last = max(r["start"] + r["wall_s"] for r in own) - t0
        lines.append(f"  {name}: {len(own)} tests, busy {busy:.0f} s, out of work at {last:.0f} s")
    tail = sorted((r for r in records
                   if r["start"] + r["wall_s"] > end - 60.0 and r["wall_s"] >= 2.0),
                  key=lambda r: r["start"])
    lines.append("tests of 2 s or more running in the last 60 s:")
    lines += [f"  {r['worker']}: {r['test']} ({r['start'] - t0:.0f} s to "
              f"{r['start'] + r['wall_s'] - t0:.0f} s)" for r in tail]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default=os.environ.get("SUITE_CPU_DIR", DEFAULT_DIR),
                        help="the records' folder (default: $SUITE_CPU_DIR or suite-cpu/)")
    parser.add_argument("--top", type=int, default=30, help="files shown (default 30)")
    parser.add_argument("--schedule", action="store_true",
                        help="also each worker's busy time, when it ran out of work, and the "
                             "tests of the last minute")
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    files = per_file(folder) if folder.is_dir() else {}
    if not files:
        print(f"suite_cpu: no records in {folder}/ (run the suite with -p suite_cpu first)",
              file=sys.stderr)
        return 2
    cpu = sum(v[0] for v in files.values())
    wall = sum(v[1] for v in files.values())
    tests = sum(v[2] for v in files.values())
    print(f"{tests} tests: {cpu:.0f} CPU s (at least {cpu / 2:.0f} s of wall time on 2 cores), "
          f"{wall:.0f} s of worker time")
    print("| file | CPU s | wall s | tests | share of CPU |\n|---|---|---|---|---|")
    for name, (c, w, n) in sorted(files.items(), key=lambda kv: -kv[1][0])[:args.top]:
        print(f"| {Path(name).stem} | {c:.1f} | {w:.1f} | {n} | {100 * c / cpu:.1f} % |")
    if args.schedule:
        print("\n".join(schedule(folder)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
