"""Every recording of a fleet through ``diagnose``, on dask.distributed.

Theory of operation
-------------------
One task per recording: :func:`diagnose_one` calls the public entry point
:func:`companiond.diagnose.diagnose_recording` exactly as ``companiond diagnose FILE`` does
(same airframe, same name, same ``max_effects``), so a document is the same, byte for byte,
as the one the command writes for that file alone. The tasks run on a Dask cluster: a
``LocalCluster`` of worker processes by default (one thread each: a diagnosis is numpy on
one core, and two threads of it in one process would only contend for the GIL), or the
scheduler of a cluster started as Dask users start one (``dask scheduler``,
``dask worker tcp://HOST:8786``). Dask owns the distribution: a worker that dies takes
its task back to the scheduler, which runs it on another worker; a task's key is its
recording's content hash, so a recording is diagnosed once however many times it is listed.

Each recording is diagnosed against its vehicle's airframe: an ``airframe.toml`` in the
recording's folder (a vehicle's folder carries its aircraft's file, as each flight folder of
a benchmark set does), else the run's ``--airframe``. A fleet of several aircraft types is
one run.

A recording that cannot be diagnosed comes back as a failed result with its one-line
reason (the reason ``diagnose`` would print), beside the others. Results are cached by
content hash (the recording's bytes, the airframe file's text, ``max_effects``, the
document's schema and companiond's version): a rerun diagnoses only what is new.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companiond import __version__
from companiond.diagnose import SCHEMA, RecordingUnusable, Settings, diagnose_recording
from companiond.model.airframe import AirframeError, airframe_to_toml, load_airframe

__all__ = ["RECORDING_SUFFIXES", "VEHICLE_AIRFRAME", "FleetError", "FleetResult", "RecordingResult",
           "airframe_for", "diagnose_fleet", "diagnose_one", "expand_recordings", "largest_first",
           "local_cluster", "recording_key", "require_dask"]

#: What a folder is searched for (recording.md's formats); never a ``*.truth.json`` sidecar.
RECORDING_SUFFIXES = (".tlog", ".bin", ".csv")
#: A vehicle's own airframe file, beside its recordings; it overrides the run's airframe.
VEHICLE_AIRFRAME = "airframe.toml"
#: A cluster's scheduler must answer within this long [s] (a cluster on the same network).
SCHEDULER_TIMEOUT_S = 20.0
MISSING_DASK = ("fleet diagnosis needs Dask's distributed scheduler: "
                "pip install 'companiond[fleet]'")


class FleetError(ValueError):
    """An input the fleet run cannot start with (one line)."""


@dataclass(frozen=True, slots=True)
class RecordingResult:
    """One recording's diagnosis: the ``companiond.diagnose/1`` document, or why not."""

    path: str
    key: str  # content hash (the cache entry and the Dask task key)
    ok: bool
    document: dict | None = None
    reason: str = ""
    compute_s: float = 0.0  # the diagnosis itself, in its worker [s]
    cached: bool = False
    aircraft: str = ""  # the airframe's own name (the fleet's scatter is per aircraft type)


@dataclass(frozen=True, slots=True)
class FleetResult:
    """Every recording's result, in input order, and how the run went."""

    results: tuple[RecordingResult, ...]
    wall_s: float
    workers: int  # 0: in this process, no Dask
    scheduler: str = ""
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[RecordingResult]:
        return [r for r in self.results if not r.ok]


def expand_recordings(items: Iterable[str]) -> list[Path]:
    """Folders (searched recursively for :data:`RECORDING_SUFFIXES`), globs and files ->
    the recording files, sorted, each once. FleetError names an item that matches none."""
    found: set[Path] = set()
    for item in items:
        path = Path(item)
        if path.is_dir():
            matches = [p for p in path.rglob("*") if p.is_file()
                       and p.suffix.lower() in RECORDING_SUFFIXES]
        elif glob.has_magic(item):
            matches = [Path(p) for p in glob.glob(item, recursive=True) if Path(p).is_file()]
        elif path.is_file():
            matches = [path]
        else:
            raise FleetError(f"{item}: no such file or folder")
        if not matches:
            raise FleetError(f"{item}: no recording ({', '.join(RECORDING_SUFFIXES)}) in it")
        found.update(p.resolve() for p in matches)
    return sorted(found)


def _airframe_text(airframe: str) -> str:
    try:
        return airframe_to_toml(load_airframe(airframe))
    except AirframeError as exc:
        raise FleetError(str(exc).splitlines()[0]) from None


def recording_key(path: Path, airframe_text: str, max_effects: int) -> str:
    """The content hash of one diagnosis: what it reads and what decides its answer."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    h.update(b"\0" + airframe_text.encode() + f"\0{max_effects}\0{SCHEMA}\0{__version__}".encode())
    return h.hexdigest()[:32]


def airframe_for(path: str | Path, default: str) -> str:
    """The airframe a recording is diagnosed against: :data:`VEHICLE_AIRFRAME` in its
    folder, else ``default`` (a built-in name or a file)."""
    own = Path(path).parent / VEHICLE_AIRFRAME
    return str(own) if own.is_file() else default


def airframe_name(airframe: str) -> str:
    """The name the document gives the airframe (as ``companiond diagnose`` names it)."""
    return Path(airframe).stem if Path(airframe).exists() else airframe


def diagnose_one(path: str, airframe: str, max_effects: int = 2) -> dict[str, Any]:
    """One recording's diagnosis (a Dask task; plain JSON-able data in and out).

    ``{"ok": True, "document": ..., "compute_s": ...}`` or ``{"ok": False, "reason": one
    line, "compute_s": ...}``; never raises for a recording (a bug in the diagnosis is
    that recording's failure, not the fleet's).
    """
    start = time.monotonic()
    try:
        af = load_airframe(airframe)
        document = diagnose_recording(path, af, airframe_name(airframe),
                                      Settings(max_effects=max_effects)).document
    except (RecordingUnusable, AirframeError) as exc:
        return {"ok": False, "reason": str(exc).splitlines()[0],
                "compute_s": time.monotonic() - start}
    except Exception as exc:  # any other failure is this recording's, reported with it
        return {"ok": False, "reason": f"{type(exc).__name__}: {exc}".splitlines()[0],
                "compute_s": time.monotonic() - start}
    return {"ok": True, "document": document, "aircraft": af.name,
            "compute_s": time.monotonic() - start}


def _bar(done: int, total: int, width: int = 30) -> str:
    filled = round(width * done / total) if total else width
    return f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total}"


def _stderr_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _cache_path(cache_dir: Path | None, key: str) -> Path | None:
    return None if cache_dir is None else cache_dir / f"{key}.json"


def diagnose_fleet(recordings: Iterable[str | Path], airframe: str = "aerosonde", *,
                   max_effects: int = 2, cache_dir: str | Path | None = None,
                   scheduler: str | None = None, workers: int = 2,
                   progress: Callable[[str], None] | None = _stderr_progress) -> FleetResult:
    """Diagnose every recording; the results in input order.

    Parameters
    ----------
    recordings : recording files (:func:`expand_recordings` turns folders and globs into them).
    airframe : built-in name or airframe file, for every recording without its own
        (:func:`airframe_for`).
    cache_dir : results by content hash; a cached recording is not diagnosed again.
    scheduler : ``tcp://HOST:8786`` of a running Dask scheduler; None starts a LocalCluster
        of ``workers`` processes (``workers=0``: in this process, one after the other).
    progress : a line per finished recording, with a bar.
    """
    paths = [Path(p) for p in recordings]
    airframes = [airframe_for(p, airframe) for p in paths]
    texts = {a: _airframe_text(a) for a in dict.fromkeys(airframes)}
    cache = None if cache_dir is None else Path(cache_dir)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
    keys = [recording_key(p, texts[a], max_effects) for p, a in zip(paths, airframes, strict=True)]
    airframe_of = dict(zip(keys, airframes, strict=True))
    done: dict[str, RecordingResult] = {}
    for path, key in zip(paths, keys, strict=True):
        entry = _cache_path(cache, key)
        if entry is not None and entry.is_file() and key not in done:
            raw = json.loads(entry.read_text())
            done[key] = RecordingResult(str(path), key, raw["ok"], raw.get("document"),
                                        raw.get("reason", ""), raw.get("compute_s", 0.0), True,
                                        raw.get("aircraft", ""))
    todo = {key: path for path, key in zip(paths, keys, strict=True) if key not in done}
    total, t0 = len(set(keys)), time.monotonic()
    counter = {"n": len(done)}

    def finished(key: str, raw: dict[str, Any]) -> None:
        result = RecordingResult(str(todo[key]), key, raw["ok"], raw.get("document"),
                                 raw.get("reason", ""), raw.get("compute_s", 0.0),
                                 aircraft=raw.get("aircraft", ""))
        done[key] = result
        entry = _cache_path(cache, key)
        if entry is not None and raw.get("cacheable", True):
            tmp = entry.with_suffix(".tmp")
            tmp.write_text(json.dumps({k: v for k, v in raw.items() if k != "cacheable"}))
            tmp.replace(entry)  # whole or absent, whoever reads it
        counter["n"] += 1
        if progress:
            what = "ok" if result.ok else f"FAILED: {result.reason}"
            progress(f"{_bar(counter['n'], total)} {todo[key].name}: {what} "
                     f"({result.compute_s:.1f} s)")

    if progress and done:
        progress(f"{len(done)} of {total} recordings from the cache")
    stats: dict[str, Any] = {"cached": len(done), "diagnosed": len(todo)}
    used_workers = workers
    if todo and scheduler is None and workers == 0:
        for key, path in todo.items():
            finished(key, diagnose_one(str(path), airframe_of[key], max_effects))
    elif todo:
        used_workers = _run_on_dask(todo, airframe_of, max_effects, scheduler, workers,
                                    finished, stats)
    wall = time.monotonic() - t0
    # a recording listed twice (or a copy under another name) was diagnosed once
    results = tuple(dataclasses.replace(done[k], path=str(p))
                    for p, k in zip(paths, keys, strict=True))
    return FleetResult(results, wall, used_workers, scheduler or "", stats)


def require_dask() -> None:
    """FleetError with the one line to install it, when Dask's distributed is missing."""
    try:
        # Dask is the optional `fleet` extra: imported only when a fleet run needs it
        import distributed  # noqa: F401
    except ImportError:
        raise FleetError(MISSING_DASK) from None


def largest_first(todo: dict[str, Path]) -> list[tuple[str, Path]]:
    """``todo``'s ``(key, path)`` items, the largest file first (its size stands for its
    diagnosis's cost; a file that has gone counts as empty, and its task reports why)."""
    def size(path: Path) -> int:
        try:
            return path.stat().st_size
        except OSError:
            return 0
    return sorted(todo.items(), key=lambda item: -size(item[1]))


def local_cluster(workers: int):
    """The LocalCluster a fleet run starts: ``workers`` processes of one thread each (a
    diagnosis is one core's numpy), quiet, no dashboard, on this machine's loopback. Dask's
    nanny starts each worker with one BLAS thread (``distributed.nanny.pre-spawn-environ``)."""
    try:
        # Dask is the optional `fleet` extra: imported only when a fleet run needs it
        from distributed import LocalCluster
    except ImportError:
        raise FleetError(MISSING_DASK) from None
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=40)


def _run_on_dask(todo: dict[str, Path], airframe_of: dict[str, str], max_effects: int,
                 scheduler: str | None, workers: int, finished, stats: dict) -> int:
    try:
        # Dask is the optional `fleet` extra: imported only when a fleet run needs it
        from distributed import Client, as_completed
    except ImportError:
        raise FleetError(MISSING_DASK) from None
    cluster = None
    try:
        if scheduler is None:
            cluster = local_cluster(workers)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise FleetError(f"no Dask scheduler answers at {scheduler}: {exc}") from None
    try:
        n_workers = len(client.scheduler_info()["workers"])
        # the largest recordings first (a recording's size stands for its cost): the last
        # tasks the workers pick up are then the short ones, so the run does not end on one
        # worker finishing a long recording while the others wait
        by_size = largest_first(todo)
        futures = {client.submit(diagnose_one, str(path), airframe_of[key], max_effects,
                                 key=f"diagnose-{key}", pure=False,
                                 priority=len(by_size) - rank): key
                   for rank, (key, path) in enumerate(by_size)}
        t_submit = time.monotonic()
        for future in as_completed(futures):
            key = futures[future]
            try:
                raw = future.result()
            except Exception as exc:  # the task itself was lost (KilledWorker: its workers
                # died again and again): this recording's failure, not cached
                raw = {"ok": False, "reason": f"{type(exc).__name__}: {exc}".splitlines()[0],
                       "compute_s": 0.0, "cacheable": False}
            finished(key, raw)
        stats["dask_wall_s"] = time.monotonic() - t_submit
        stats["workers_seen"] = n_workers
        return n_workers
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
