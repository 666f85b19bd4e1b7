"""Fleet diagnosis: ``diagnose`` on every recording of a fleet, on dask.distributed, and
the report of what a fleet shows that one flight cannot (per-vehicle parameter trends).

Public surface:

- :func:`expand_recordings` (folders and globs -> recording files), :func:`diagnose_fleet`
  (every recording through :func:`companiond.diagnose.diagnose_recording`, cached by
  content hash, on a LocalCluster or a running scheduler), :class:`FleetResult`;
- :func:`fleet_report` (results -> the ``companiond.fleet/1`` document with per-vehicle
  trends and the vehicles leaving the fleet's scatter), :func:`write_fleet_report`
  (one HTML file with its plots inline, and the JSON).

The generated fleet it is proved on (recordings flown by the sim bridge and the JSBSim
plant) is :mod:`sim_bridge.fleet`: generating recordings drives the simulators, a floor
this package does not import.
"""

from companiond.fleet.report import FLEET_SCHEMA, fleet_report, write_fleet_report
from companiond.fleet.run import (
    FleetResult,
    RecordingResult,
    diagnose_fleet,
    diagnose_one,
    expand_recordings,
)

__all__ = [
    "FLEET_SCHEMA",
    "FleetResult",
    "RecordingResult",
    "diagnose_fleet",
    "diagnose_one",
    "expand_recordings",
    "fleet_report",
    "write_fleet_report",
]
