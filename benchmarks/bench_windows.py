"""Speed of the output-error windows (``companiond.identify.windows.simulate_windows``), the
integrator every diagnosis spends most of its time in, against a baseline revision in the same run.

A diagnosis flies candidate models over 3 s windows of the recording from the recorded
state: batches of ``C`` candidates x ``W`` windows, 150 RK4 steps each at 50 Hz. Its fits
ask for small batches one after another (a least-squares iteration flies the current
values and one finite-difference row per parameter: ``C = 2`` for a one-parameter effect),
so the cost per step of a small batch, not the throughput of a large one, sets how long a
diagnosis takes.

Measured, each as the best of many short runs alternating between the two sides (on a
shared machine the best of short runs is the uncontended speed and both sides see the same
load):

- ``simulate_windows`` on one bench-sample flight for the batch shapes a diagnosis uses,
  the working tree against ``--baseline REV`` (``companiond/identify/windows.py`` of REV,
  loaded beside the current one on the current model core);
- the flight-path reconstruction smoother of equation error
  (``companiond.identify.equation_error._smooth_air_velocity``) on the same flight's length.

Both sides' outputs are compared too (largest difference, in the outputs' own units).

Run: ``python benchmarks/bench_windows.py [--baseline efb6464] [--rounds 7] [--flight DIR]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from companiond import one_blas_thread

one_blas_thread()  # as `companiond diagnose` runs

import numpy as np  # noqa: E402

from companiond.diagnose.read import load_flight  # noqa: E402
from companiond.identify import equation_error, windows  # noqa: E402
from companiond.model.airframe import load_airframe  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_diagnose_sample import SAMPLE  # noqa: E402
from bench_dynamics import module_at  # noqa: E402

#: (candidates, windows): a one-parameter fit's iteration, the same on a short flight, a
#: screening batch
SHAPES = ((2, 30), (2, 6), (9, 30), (100, 15))


def best_seconds(runs: dict, rounds: int) -> dict[str, float]:
    """The best wall time of each of ``runs`` (name -> callable), alternating every round."""
    names = list(runs)
    best = dict.fromkeys(names, float("inf"))
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            t0 = time.perf_counter()
            runs[name]()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="efb6464", help="git revision to compare with")
    parser.add_argument("--rounds", type=int, default=7, help="alternating runs per case")
    parser.add_argument("--flight", type=Path, default=SAMPLE / "b07",
                        help="a folder with flight.tlog and airframe.toml")
    args = parser.parse_args(argv)

    airframe = load_airframe(args.flight / "airframe.toml")
    flight = load_flight(args.flight / "flight.tlog", airframe)
    base = module_at(args.baseline, "companiond/identify/windows.py", "windows_baseline")
    base_ee = module_at(args.baseline, "companiond/identify/equation_error.py", "ee_baseline")
    cut = windows.cut_windows(flight, airframe)
    rng = np.random.default_rng(0)
    nominal = windows.nominal_params(airframe)
    print(f"{args.flight.name}: {flight.duration_s:.0f} s at {1 / flight.arrays.dt:.0f} Hz; "
          f"windows of {cut.n_steps} steps; baseline {args.baseline}; best of {args.rounds}")
    print(f"{'C x W':>9} {'baseline [ms]':>14} {'now [ms]':>10} {'speed-up':>9} "
          f"{'ms per step, now':>17} {'largest difference':>19}")
    for C, W in SHAPES:
        starts = cut.starts[np.linspace(0, cut.starts.size - 1, W).round().astype(int)]
        params = np.repeat(nominal[None], C, axis=0)
        col = windows.param_index("gust_scale")  # vary something every candidate flies
        params[:, col] = rng.uniform(0.0, 1.0, C)

        def run(mod, starts=starts, params=params):
            return mod.simulate_windows(flight.arrays, starts, cut.n_steps, airframe, params)

        best = best_seconds({"base": lambda: run(base), "now": lambda: run(windows)}, args.rounds)
        diff = float(np.nanmax(np.abs(run(base)[0] - run(windows)[0])))
        print(f"{C:>4} x {W:<3} {1e3 * best['base']:14.1f} {1e3 * best['now']:10.1f} "
              f"{best['base'] / best['now']:8.2f}x {1e3 * best['now'] / cut.n_steps:17.2f} "
              f"{diff:19.2e}")

    a = flight.arrays
    n = a.time_s.size
    y = rng.normal(0.0, 0.3, (n, 3)) + np.array([25.0, 0.0, 1.0])
    acc, om, g = rng.normal(0, 1, (n, 3)), rng.normal(0, 0.3, (n, 3)), rng.normal(0, 1, (n, 3))
    r_var = np.array([0.01, 0.01, 0.02])

    def smooth(mod):
        return mod._smooth_air_velocity(y, acc, om, g, a.dt, r_var, 1e-4)

    best = best_seconds({"base": lambda: smooth(base_ee), "now": lambda: smooth(equation_error)},
                        max(3, args.rounds // 2))
    diff = float(np.max(np.abs(smooth(base_ee) - smooth(equation_error))))
    print(f"air-velocity smoother, {n} samples: baseline {best['base']:.2f} s, now "
          f"{best['now']:.2f} s, {best['base'] / best['now']:.2f}x; largest difference {diff:.1e} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
