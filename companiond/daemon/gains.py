"""The outer loops' gains, designed in a short-lived child interpreter."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys

from companiond.stack import ControlGains

__all__ = ["DESIGN_AIRSPEED_M_S", "GAINS_DESIGN_TIMEOUT_S", "design_gains_isolated"]

#: The airspeed the outer loops' gains are designed at (the default mission's) [m/s].
DESIGN_AIRSPEED_M_S = 22.0
#: Longest the gains' design may take in its child interpreter (trim and linearisation) [s].
GAINS_DESIGN_TIMEOUT_S = 60.0

_GAINS_CHILD = """\
import dataclasses, json, sys
from companiond.stack import gains_from_airframe, load_airframe
gains = gains_from_airframe(load_airframe(sys.argv[1]), float(sys.argv[2]))
print(json.dumps(dataclasses.asdict(gains)))
"""


async def design_gains_isolated(airframe: str, airspeed_m_s: float = DESIGN_AIRSPEED_M_S,
                                timeout_s: float = GAINS_DESIGN_TIMEOUT_S) -> ControlGains:
    """:func:`~companiond.control.gains.gains_from_airframe` in a short-lived child
    interpreter: the same gains, but the trim's solver (scipy.optimize with scipy.sparse,
    scipy.spatial and scipy.fft: 16 MB resident, 0.3 s) never enters the daemon's
    long-running process. ``companiond run`` does this while its link and bus open.

    Raises
    ------
    RuntimeError
        The child failed (its last line of stderr) or took longer than ``timeout_s``.
    """
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", _GAINS_CHILD, airframe, repr(float(airspeed_m_s)),
        stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE)
    try:
        async with asyncio.timeout(timeout_s):
            out, err = await proc.communicate()
    except (TimeoutError, asyncio.CancelledError) as exc:  # no orphan left behind
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        await proc.wait()
        if isinstance(exc, asyncio.CancelledError):
            raise
        raise RuntimeError(f"vehicle.airframe {airframe}: designing the gains took over "
                           f"{timeout_s:g} s") from None
    if proc.returncode != 0:
        last = (err.decode(errors="replace").strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"vehicle.airframe {airframe}: designing the gains failed: {last}")
    return ControlGains(**json.loads(out))
