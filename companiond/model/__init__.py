"""The flight-dynamics model: airframe files, forces and moments, equations of motion, trim,
linearisation and modes (pure: numpy and scipy only, no I/O).

The public names below are imported lazily (PEP 562), so importing a submodule such as
``companiond.model.airframe`` does not pay for scipy, and ``companiond --help`` stays fast.

- :mod:`~companiond.model.airframe`: the airframe TOML file and the servo PWM mapping.
- :mod:`~companiond.model.frames`: NED / body FRD, quaternions, Euler angles, geodetic.
- :mod:`~companiond.model.dynamics`: batched 6-DoF forces, moments, derivatives, RK4.
- :mod:`~companiond.model.trim`: wings-level and coordinated-turn trims.
- :mod:`~companiond.model.linear`: Jacobians, the book's linear models, the five modes,
  the book's transfer-function coefficients.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> the submodule that defines it
_EXPORTS: dict[str, str] = {
    # airframe file and servo mapping
    "Actuators": "airframe",
    "Aero": "airframe",
    "Airframe": "airframe",
    "AirframeError": "airframe",
    "Environment": "airframe",
    "Geometry": "airframe",
    "MassProperties": "airframe",
    "Propulsion": "airframe",
    "Servo": "airframe",
    "ServoMap": "airframe",
    "airframe_to_toml": "airframe",
    "builtin_airframe_names": "airframe",
    "load_airframe": "airframe",
    "parse_airframe": "airframe",
    "pwm_from_surfaces": "airframe",
    "servo_map_from_params": "airframe",
    "surfaces_from_pwm": "airframe",
    # frames
    "R_ned_b_from_euler": "frames",
    "R_ned_b_from_quaternion": "frames",
    "euler_from_quaternion": "frames",
    "body_rates_from_euler_rates": "frames",
    "euler_rates_from_body_rates": "frames",
    "geodetic_from_ned": "frames",
    "ned_from_geodetic": "frames",
    "quaternion_from_euler": "frames",
    "quaternion_normalise": "frames",
    "wrap_pi": "frames",
    # dynamics
    "STATE12_NAMES": "dynamics",
    "STATE_NAMES": "dynamics",
    "AirData": "dynamics",
    "air_data": "dynamics",
    "derivatives": "dynamics",
    "forces_moments": "dynamics",
    "propeller_thrust_torque": "dynamics",
    "rigid_body_derivatives": "dynamics",
    "rk4": "dynamics",
    "rk4_step": "dynamics",
    "simulate": "dynamics",
    "state12_from_state13": "dynamics",
    "state13_from_state12": "dynamics",
    # trim
    "TrimError": "trim",
    "TrimResult": "trim",
    "trim_turn": "trim",
    "trim_wings_level": "trim",
    # linearisation, modes, transfer functions
    "Approximation": "linear",
    "LinearModel": "linear",
    "ModalAnalysis": "linear",
    "Mode": "linear",
    "ModeCharacteristics": "linear",
    "TFCoefficients": "linear",
    "euler_state_derivatives": "linear",
    "jacobians": "linear",
    "lateral_model": "linear",
    "longitudinal_model": "linear",
    "modal_analysis": "linear",
    "mode_characteristics": "linear",
    "transfer_function_coefficients": "linear",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'companiond.model' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"companiond.model.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs; never executed
    from companiond.model.airframe import (  # noqa: F401
        Actuators,
        Aero,
        Airframe,
        AirframeError,
        Environment,
        Geometry,
        MassProperties,
        Propulsion,
        Servo,
        ServoMap,
        airframe_to_toml,
        builtin_airframe_names,
        load_airframe,
        parse_airframe,
        pwm_from_surfaces,
        servo_map_from_params,
        surfaces_from_pwm,
    )
    from companiond.model.dynamics import (  # noqa: F401
        STATE12_NAMES,
        STATE_NAMES,
        AirData,
        air_data,
        derivatives,
        forces_moments,
        propeller_thrust_torque,
        rigid_body_derivatives,
        rk4,
        rk4_step,
        simulate,
        state12_from_state13,
        state13_from_state12,
    )
    from companiond.model.frames import (  # noqa: F401
        R_ned_b_from_euler,
        R_ned_b_from_quaternion,
        euler_from_quaternion,
        euler_rates_from_body_rates,
        geodetic_from_ned,
        ned_from_geodetic,
        quaternion_from_euler,
        quaternion_normalise,
        wrap_pi,
    )
    from companiond.model.linear import (  # noqa: F401
        Approximation,
        LinearModel,
        ModalAnalysis,
        Mode,
        ModeCharacteristics,
        TFCoefficients,
        euler_state_derivatives,
        jacobians,
        lateral_model,
        longitudinal_model,
        modal_analysis,
        mode_characteristics,
        transfer_function_coefficients,
    )
    from companiond.model.trim import TrimError, TrimResult, trim_turn, trim_wings_level  # noqa: F401
