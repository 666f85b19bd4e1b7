"""What stops a valid configuration from running here and now, found before the daemon
starts (``companiond run --check``, and ``run`` itself before it touches the vehicle).

:func:`companiond.config.load_config` has checked every key, type and range of the file.
What it cannot see lies outside the file: the link (scheme, port, a serial device that is
not there, a port someone else holds), the data folder (a file, a place nobody may write),
the signing key (missing, readable by others, too short), the mission file (unreadable or
malformed) and the bus's zenoh configuration file. Each problem is one line naming the
configuration file, the key and the problem; :func:`preflight` returns them all.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from companiond.config import DaemonConfig
from companiond.stack import MissionError, load_mission
from hal.links import LinkError, check_link_url, load_signing_key, parse_url

__all__ = ["check_data_dir", "preflight"]


def check_data_dir(path: str | Path) -> str | None:
    """Why the daemon could not write its tlogs into ``path``, or None.

    A folder that exists must take a new file; one that does not must be creatable: its
    nearest existing ancestor a folder that takes a new file. The check writes a temporary
    file and removes it (a permission check alone is wrong for root and for /proc).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{p} is a file, not a folder"
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            return f"{p} cannot be created"
        probe = probe.parent
    if not probe.is_dir():
        return f"{p} cannot be created: {probe} is a file"
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        where = "" if probe == p else f": {probe} does not take new files"
        # ENOENT is what /proc answers: no reason a reader would learn from
        why = "" if exc.errno == errno.ENOENT else f" ({(exc.strerror or str(exc)).lower()})"
        return f"{p} is not writable{where}{why}"
    return None


def preflight(config: DaemonConfig, *, transient: bool = True) -> list[str]:
    """Every problem of ``config`` outside its keys' own ranges, one line each.

    ``transient``: also report what may still resolve itself (a serial adapter not yet
    plugged in, a port another process is about to release); ``run`` leaves those to the
    link, which retries them or says exactly what failed when it opens.
    """
    src = config.source
    problems: list[str] = []
    url = config.vehicle.link
    try:
        parsed = parse_url(url)
    except LinkError as exc:
        problems.append(f"{src}: vehicle.link: {exc}")
        parsed = None
    if parsed is not None and transient:
        problem = check_link_url(url)
        if problem is not None:
            problems.append(f"{src}: vehicle.link: {problem}")
    if config.vehicle.signing_key_file:
        try:
            load_signing_key(config.vehicle.signing_key_file)
        except LinkError as exc:
            problems.append(f"{src}: vehicle.signing_key_file: {exc}")
    problem = check_data_dir(config.logging.data_dir)
    if problem is not None:
        problems.append(f"{src}: logging.data_dir: {problem}")
    if config.control.mission_file:
        try:
            load_mission(config.control.mission_file)
        except MissionError as exc:
            problems.append(f"{src}: control.mission_file: {exc}")
    zenoh_file = config.bus.zenoh_config_file
    if config.bus.enabled and zenoh_file and not os.access(zenoh_file, os.R_OK):
        problems.append(f"{src}: bus.zenoh_config_file: {zenoh_file}: no such file, or "
                        "not readable")
    return problems
