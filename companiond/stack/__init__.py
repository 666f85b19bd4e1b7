"""The control stack: one control cycle, estimate -> guide -> control (pure).

- :func:`~companiond.stack.cycle.guidance_step`: path manager, follower and outer loops for
  one cycle, the chain the daemon, ``replay`` and the proofs all run;
- :func:`~companiond.stack.cycle.nav_from_estimate`: the estimator's output as guidance's
  :class:`~companiond.core.navigation.NavState`, in the mission's frame;
- :func:`~companiond.stack.closed_loop.fly_mission_closed_loop`: the whole chain flown
  against an aircraft that takes attitude setpoints, with its error figures.

And the parts a host assembles the cycle from (the daemon reaches estimation, guidance,
control and the airframe through the stack only, ../shared/DESIGN.md's floors): the
airframe and its gains, the estimator's parameters, state and step, the mission, its plan
and the path manager's start.
"""

from companiond.control.gains import ControlGains, gains_from_airframe
from companiond.estimation import EkfParams, EstimatorState, NavEstimate, estimate, initial_state
from companiond.estimation import step as estimator_step
from companiond.guidance.follower import GuidanceGains
from companiond.guidance.manager import MissionPlan, command_loiter, plan_mission
from companiond.guidance.manager import start as start_plan
from companiond.guidance.mission import (
    Home,
    Mission,
    MissionError,
    MissionLimits,
    default_mission,
    load_mission,
    mission_from_dict,
    validate_mission,
)
from companiond.model.airframe import Airframe, load_airframe
from companiond.stack.closed_loop import (
    FlightRecord,
    GuidedAircraft,
    error_figures,
    fly_mission_closed_loop,
)
from companiond.stack.cycle import (
    GuidanceOutput,
    NavFrame,
    StackState,
    frame_change,
    guidance_step,
    nav_frame,
    nav_from_estimate,
)

__all__ = [
    "Airframe",
    "ControlGains",
    "EkfParams",
    "EstimatorState",
    "FlightRecord",
    "GuidanceGains",
    "GuidanceOutput",
    "GuidedAircraft",
    "Home",
    "Mission",
    "MissionError",
    "MissionLimits",
    "MissionPlan",
    "NavEstimate",
    "NavFrame",
    "StackState",
    "command_loiter",
    "default_mission",
    "error_figures",
    "estimate",
    "estimator_step",
    "fly_mission_closed_loop",
    "frame_change",
    "gains_from_airframe",
    "guidance_step",
    "initial_state",
    "load_airframe",
    "load_mission",
    "mission_from_dict",
    "nav_frame",
    "nav_from_estimate",
    "plan_mission",
    "start_plan",
    "validate_mission",
]
