"""Speed of the 6-DoF model against JSBSim, in one run on one machine.

Measures, each as the best of a few repeats (wall clock, ``time.perf_counter``):

- single aircraft: RK4 steps per second (the fast ``math`` path that ``rk4_step`` takes
  for a ``(13,)`` state), and the real-time factor at 100 Hz (steps/s / 100);
- the same single aircraft through the numpy batch path (``(1, 13)``), for reference;
- a batch of 256 aircraft: aircraft-steps per second;
- JSBSim (PyPI ``jsbsim``, its ``J3Cub``), one aircraft: ``fdm.run()`` calls per second;
- the same Aerosonde with extra terms (contracts/dynamics.md "Extra terms": an alpha-dot
  term in C_m and in C_L, propwash ``t_c delta_e`` in C_m, a C_L table in alpha), single and
  batch, against the airframe without them, in short alternating runs (below);
- with ``--baseline REV``: the model core (``companiond/model/dynamics.py``) as it was at
  the git revision REV, loaded beside the current one and timed in the same run.

Comparisons (REV against the working tree, terms against none) are the best of many ~10-ms runs that
alternate between the two: on a machine shared with other jobs the best of short runs is
the uncontended speed and both sides see the same load.

Targets: batched aircraft-steps/s >= JSBSim single steps/s; single aircraft
>= 100x real time at 100 Hz (>= 10,000 steps/s).

Run: ``python benchmarks/bench_dynamics.py [--repeats 3] [--no-jsbsim] [--baseline REV]``
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companiond.model import dynamics
from companiond.model.airframe import AlphaTable, ExtraTerms, ProductTerm, load_airframe
from companiond.model.trim import trim_wings_level

DT = 0.01  # [s] 100 Hz


def _best_rate(fn, count: int, repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = max(best, count / (time.perf_counter() - t0))
    return best


def bench_single(airframe, trim, steps: int, repeats: int, core=dynamics) -> float:
    rk4_step = core.rk4_step

    def run():
        x = trim.x13
        for _ in range(steps):
            x = rk4_step(x, trim.delta, DT, airframe)

    return _best_rate(run, steps, repeats)


def bench_single_numpy(airframe, trim, steps: int, repeats: int, core=dynamics) -> float:
    rk4_step = core.rk4_step

    def run():
        x = trim.x13[None, :]
        d = trim.delta[None, :]
        for _ in range(steps):
            x = rk4_step(x, d, DT, airframe)

    return _best_rate(run, steps, repeats)


def bench_batch(airframe, trim, n: int, steps: int, repeats: int, core=dynamics) -> float:
    rk4_step = core.rk4_step
    rng = np.random.default_rng(0)
    x0 = np.tile(trim.x13, (n, 1))
    x0[:, 3] += rng.normal(0.0, 0.5, n)
    delta = np.tile(trim.delta, (n, 1))

    def run():
        x = x0
        for _ in range(steps):
            x = rk4_step(x, delta, DT, airframe)

    return _best_rate(run, n * steps, repeats)


def with_extra_terms(airframe):
    """The airframe with four extra terms of each kind the core evaluates differently: an
    explicit product (propwash), an implicit one in a moment (alpha-dot in C_m), an implicit
    one in a force (alpha-dot in C_L: the translational equations solved for alpha') and a
    table in alpha."""
    terms = ExtraTerms(
        terms=(ProductTerm("C_m", {"alpha_dot_hat": 1}, -6.0),
               ProductTerm("C_L", {"alpha_dot_hat": 1}, 1.5),
               ProductTerm("C_m", {"t_c": 1, "delta_e": 1}, -0.35)),
        tables=(AlphaTable("C_L", [-0.1, 0.0, 0.1, 0.2, 0.26, 0.3],
                           [0.0, 0.0, 0.0, -0.05, -0.2, -0.45]),),
    )
    return dataclasses.replace(airframe, extra_terms=terms)


def module_at(revision: str, path: str, name: str):
    """``path`` of the repository as it was at git ``revision``, as a module of its own."""
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(root), "show", f"{revision}:{path}"],
                            capture_output=True, text=True, check=True).stdout
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses resolve their annotations through it
    exec(compile(source, f"{revision}:{path}", "exec"), module.__dict__)
    return module


def baseline_core(revision: str):
    """``companiond/model/dynamics.py`` as it was at git ``revision``, as a module of its own."""
    return module_at(revision, "companiond/model/dynamics.py", "companiond_dynamics_baseline")


def bench_jsbsim(steps: int, repeats: int) -> tuple[float, str]:
    import jsbsim

    jsbsim.FGJSBBase().debug_lvl = 0
    fdm = jsbsim.FGFDMExec(None)
    fdm.set_debug_level(0)
    if not fdm.load_model("J3Cub"):
        raise RuntimeError("JSBSim could not load J3Cub")
    fdm.set_dt(DT)

    def reset():
        fdm["ic/h-sl-ft"] = 3000.0
        fdm["ic/vc-kts"] = 60.0
        fdm["ic/gamma-deg"] = 0.0
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["fcs/throttle-cmd-norm"] = 0.7

    def run():
        reset()
        for _ in range(steps):
            fdm.run()

    rate = _best_rate(run, steps, repeats)
    note = (f"J3Cub, dt {fdm.get_delta_t():g} s, after {steps * DT:.0f} s: "
            f"altitude {fdm['position/h-sl-ft']:.0f} ft, {fdm['velocities/vc-kts']:.0f} kt")
    return rate, note


#: The three cases timed in short alternating runs: (label, bench, steps of one run ~10 ms).
_SHORT_CASES = (("single aircraft (math path)", bench_single, 200),
                ("single aircraft (numpy, N = 1)", bench_single_numpy, 15),
                ("batch of 256", lambda af, tr, steps, rep, core: bench_batch(af, tr, 256, steps, rep, core),
                 4))


def alternating_best(variants: dict, rounds: int) -> dict[str, dict[str, float]]:
    """``{case: {variant: best rate}}`` for ``variants`` = ``{name: (airframe, trim, core)}``,
    timed in short runs of ~10 ms alternating between the variants (each round reverses the
    order), the best of ``rounds`` each: on a shared machine the best of many short runs is
    the uncontended speed, where long runs mostly measure the other users' load."""
    names = list(variants)
    out = {}
    for label, bench, steps in _SHORT_CASES:
        best = {name: 0.0 for name in names}
        for r in range(rounds):
            for name in (names if r % 2 == 0 else names[::-1]):
                airframe, trim, core = variants[name]
                best[name] = max(best[name], bench(airframe, trim, steps, 1, core))
        out[label] = best
    return out


def print_pair(title: str, results: dict[str, dict[str, float]], first: str, second: str) -> None:
    print(title)
    for label, best in results.items():
        print(f"  {label:<32} {first} {best[first]:12,.0f}   {second} {best[second]:12,.0f}"
              f"   {second} / {first} {best[second] / best[first]:.3f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-jsbsim", action="store_true", help="skip the JSBSim reference")
    parser.add_argument("--baseline", metavar="REV",
                        help="also time the model core of git revision REV, alternating with this one")
    args = parser.parse_args(argv)

    airframe = load_airframe("aerosonde")
    trim = trim_wings_level(airframe, 25.0)
    rounds = 40 * args.repeats
    if args.baseline:
        versus = alternating_best({"baseline": (airframe, trim, baseline_core(args.baseline)),
                                   "current": (airframe, trim, dynamics)}, rounds)
        print_pair(f"no extra terms: the model core at {args.baseline} (baseline) against the working "
                   f"tree (current), best of {rounds} alternating short runs", versus, "baseline", "current")
    termed = with_extra_terms(airframe)
    trim_terms = trim_wings_level(termed, 25.0)
    terms = alternating_best({"without": (airframe, trim, dynamics),
                              "with": (termed, trim_terms, dynamics)}, rounds)
    print_pair("4 extra terms (alpha-dot in C_m and C_L, t_c delta_e in C_m, a C_L table) against "
               f"none, best of {rounds} alternating short runs", terms, "without", "with")
    single = bench_single(airframe, trim, 5000, args.repeats)
    single_np = bench_single_numpy(airframe, trim, 1000, args.repeats)
    batch = bench_batch(airframe, trim, 256, 300, args.repeats)
    print("companiond.model.dynamics, Aerosonde at trim, RK4, dt = 0.01 s (longer runs, best of "
          f"{args.repeats})")
    print(f"  single aircraft (math path):     {single:12,.0f} steps/s   "
          f"real-time factor at 100 Hz: {single * DT:7.1f}x  (target >= 100x)")
    print(f"  single aircraft (numpy, N = 1):  {single_np:12,.0f} steps/s   "
          f"real-time factor at 100 Hz: {single_np * DT:7.1f}x")
    print(f"  batch of 256:                    {batch:12,.0f} aircraft-steps/s")
    print(f"  fast path / numpy path, single:  {single / single_np:12.1f}x")
    if not args.no_jsbsim:
        jsb, note = bench_jsbsim(20000, args.repeats)
        print(f"JSBSim {note}")
        print(f"  single aircraft:                 {jsb:12,.0f} steps/s")
        print(f"ratios: batch-256 / JSBSim = {batch / jsb:.2f} (target >= 1), "
              f"single / JSBSim = {single / jsb:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
