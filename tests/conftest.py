"""Shared fixtures.

- ``shared_data``: the project's shared/ data folder (real flights, SITL flight).
- ``sitl``: starts real ArduPlane SITL processes (tests/sitl.py) and stops them after the
  test; skips, saying why, when the binary is absent. Tests using it carry ``@pytest.mark.sitl``.
- Async hygiene: every test that runs an event loop through :func:`run_async` must leave
  no task behind; a leftover task fails the test (STYLE.md rule 28).
- Parallel runs: the suite runs on every core through pytest-xdist (``--dist loadgroup``
  in pyproject.toml), with one worker more than the CPUs
  (:func:`pytest_xdist_auto_num_workers`). :func:`pytest_collection_modifyitems` puts the
  tests that share a module- or class-scoped fixture in one group per module, so that one
  worker runs them one after the other and the fixture (a fleet flown, a recording identified) is built
  once, not once per worker; and it puts every real-SITL test in one group, so that two
  firmware processes never fly at once on a 2-core machine (their waits are in vehicle
  time, with wall-clock guards measured on one flight at a time). The ``slow`` tests are
  collected first, so that the run does not end on one of them. Hypothesis runs without
  its per-example deadline (the ``suite`` profile) for the same reason: no timing asserts.
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

from companiond import one_blas_thread

# as `companiond diagnose` runs: the suite's workers already use every core (before numpy loads)
one_blas_thread()

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

# No per-example deadline for property tests: a wall-clock limit is a timing assertion, and
# on a machine whose cores every worker shares an example can wait longer than 200 ms.
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")


def _find_shared() -> Path:
    """The project's shared/ folder: $COMPANIOND_SHARED_DIR, else beside the clone."""
    candidates = [REPO.parent / "shared", REPO / "shared", REPO.parent.parent / "shared"]
    if os.environ.get("COMPANIOND_SHARED_DIR"):
        candidates.insert(0, Path(os.environ["COMPANIOND_SHARED_DIR"]))
    for candidate in candidates:
        if (candidate / "data").is_dir():
            return candidate
    raise FileNotFoundError("the shared/ folder (with data/) is neither beside the repository "
                            "nor named by COMPANIOND_SHARED_DIR")


#: fixture scopes that outlive one test: their users must run on one worker, in a row
SHARED_SCOPES = ("class", "module", "package")


def xdist_group_of(item: pytest.Item) -> str | None:
    """The xdist group ``item`` runs in (None: any worker, in any order): ``sitl`` for the
    real-SITL tests, the test's file for a test using a fixture shared beyond one test."""
    if item.get_closest_marker("sitl") is not None:
        return "sitl"
    # pytest's resolved fixture closure of the test (no public accessor)
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for name in info.names_closure:
        definitions = info.name2fixturedefs.get(name, ())
        if definitions and definitions[-1].scope in SHARED_SCOPES:
            return item.nodeid.split("::", 1)[0]
    return None


def pytest_xdist_auto_num_workers(config) -> int | None:
    """``-n logical`` / ``-n auto``: one worker per CPU, and one more.

    Some tests are paced by the wall clock, not the CPU (real SITL firmware at a fixed speedup,
    daemons flying in real time, a 30 s soak of a link): while they wait, the extra worker
    keeps both cores busy. ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still wins (xdist's own rule)."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None  # xdist reads it
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cpus or 1) + 1


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        group = xdist_group_of(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    # The long tests first (``slow``; a stable sort keeps every other order): xdist hands out
    # work in collection order (after its groups), so a parallel run then ends on short tests
    # that even out the workers, not on one long flight while the other workers stand idle.
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _find_shared()


@pytest.fixture(scope="session")
def real_data(shared_dir) -> Path:
    return shared_dir / "data" / "real"


@pytest.fixture(scope="session")
def sitl_flight(shared_dir) -> Path:
    return shared_dir / "data" / "sitl" / "arduplane-guided-wind4" / "flight.tlog"


@pytest.fixture
def sitl(tmp_path):
    """``start(**kwargs) -> Sitl``: a started SITL (tests/sitl.py), stopped after the test."""
    import sitl as sitl_module

    binary = sitl_module.find_sitl()
    if binary is None:
        pytest.skip(sitl_module.missing_reason())
    started = []

    def start(prepare=None, **kwargs):
        """``prepare(ports)`` runs once the instance is claimed, before SITL starts (a
        JSON physics backend must listen first)."""
        proc = sitl_module.Sitl(binary, tmp_path / f"sitl{len(started)}", **kwargs)
        started.append(proc)
        if prepare is not None:
            prepare(proc.claim())
        return proc.start()

    yield start
    for proc in started:
        proc.stop()


def run_async(coro, timeout_s: float = 30.0):
    """Run ``coro`` in a fresh event loop; fail if it leaves tasks running or overruns."""

    async def guarded():
        async with asyncio.timeout(timeout_s):
            result = await coro
        current = asyncio.current_task()
        leftovers = [t for t in asyncio.all_tasks() if t is not current and not t.done()]
        for t in leftovers:
            t.cancel()
        if leftovers:
            names = ", ".join(t.get_name() for t in leftovers)
            raise AssertionError(f"test left tasks running: {names}")
        return result

    return asyncio.run(guarded())


@pytest.fixture
def async_run():
    return run_async
