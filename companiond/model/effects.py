"""The effect catalog (contracts/diagnose.md): perturbations of the nominal model.

Theory of operation
-------------------
An :class:`Effect` is one named physical departure from the nominal model of
contracts/dynamics.md: a steady wind, an elevator that lags its command, a payload pod
that adds drag. The simulator switches effects on to make a flight that the nominal
model does not explain; ``companiond diagnose`` adds effects to the nominal model to
explain a recording. Both use the pure functions below, so what the simulator flies is
exactly what the diagnosis fits.

Effects act in four places:

1. **the airframe** (:func:`airframe_with_effects`): ``moment_bias`` (added to
   ``C_ell_0`` / ``C_m_0`` / ``C_n_0``), ``damping_error`` (added to ``C_ell_p`` /
   ``C_m_q`` / ``C_n_r``), ``drag_error`` (added to ``C_D_p``), ``mass_error`` (replaces
   the mass; the inertia is left unchanged: a payload at the centre of gravity);
2. **the actuator chain** (:func:`actuator_step`, one step; :func:`actuator_response`, a
   whole command sequence for a batch of candidates at once), per channel, in signal order::

       command -> transport delay -> servo (first-order lag, rate limit)
               -> + offset (surfaces) -> x effectiveness gain -> deflection the air sees

3. **the forces** (:func:`thrust_scale_of`, :func:`steady_wind_of`,
   :func:`turbulence_sigma_of`), passed to :mod:`companiond.model.dynamics`;
4. **the sensors** (:func:`airspeed_sensor_gain_of`, :func:`sensor_delay_of`).

Every parameter may be a float or an ``(N,)`` array: N candidate models flown side by
side with the batched dynamics (``diagnose`` fits this way). An effect with ``onset_s``
is inactive (its neutral value) before that time: a failure mid-flight. ``onset_s`` may
also be an ``(N,)`` array of candidate onsets.

Channel order of a deflection vector is the dynamics' ``[delta_e, delta_a, delta_r,
delta_t]`` (:data:`CHANNELS`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from companiond.model.airframe import Airframe

__all__ = [
    "CATALOG",
    "CHANNELS",
    "ActuatorParams",
    "ActuatorState",
    "Effect",
    "EffectError",
    "EffectSpec",
    "active_effects",
    "actuator_initial",
    "actuator_neutral_command",
    "actuator_params",
    "actuator_response",
    "actuator_step",
    "airframe_with_effects",
    "airspeed_sensor_gain_of",
    "effect_from_dict",
    "effect_to_dict",
    "is_active",
    "sensor_delay_of",
    "steady_wind_of",
    "thrust_scale_of",
    "turbulence_sigma_of",
    "validate_effects",
]

#: Actuator channels in the order of the dynamics' input vector ``delta``.
CHANNELS = ("elevator", "aileron", "rudder", "throttle")
_CHANNEL_INDEX = {name: i for i, name in enumerate(CHANNELS)}
_SURFACES = ("aileron", "elevator", "rudder")
_AXES = ("roll", "pitch", "yaw")


class EffectError(ValueError):
    """An effect that is not in the catalog or has a wrong target or parameter."""


@dataclass(frozen=True, slots=True)
class EffectSpec:
    """One catalog entry: allowed targets, parameters with units and neutral values."""

    targets: tuple[str, ...] | None  # None: the effect takes no target
    params: Mapping[str, str]  # parameter name -> unit
    neutral: Mapping[str, float]  # parameter name -> value that means "no effect"
    doc: str
    sim_only: bool = False  # not in the diagnose catalog (the simulator can still fly it)


def _spec(targets, params, neutral, doc, sim_only=False) -> EffectSpec:
    return EffectSpec(targets, MappingProxyType(params), MappingProxyType(neutral), doc, sim_only)


#: The effect catalog of contracts/diagnose.md (plus the simulator-only rate limit).
CATALOG: Mapping[str, EffectSpec] = MappingProxyType(
    {
        "wind": _spec(None, {"wn": "m/s", "we": "m/s", "wd": "m/s"},
                      {"wn": 0.0, "we": 0.0, "wd": 0.0},
                      "steady wind, NED components of the air's velocity over ground"),
        "turbulence": _spec(None, {"sigma": "m/s"}, {"sigma": 0.0},
                            "Dryden gusts; sigma is the vertical intensity sigma_w "
                            "(companiond.model.wind)"),
        "actuator_lag": _spec(CHANNELS, {"tau_s": "s"}, {"tau_s": 0.0},
                              "first-order lag between command and deflection"),
        "actuator_delay": _spec(CHANNELS, {"delay_s": "s"}, {"delay_s": 0.0},
                                "transport delay between command and deflection"),
        "actuator_rate_limit": _spec(CHANNELS, {"rate_max": "rad/s (throttle 1/s)"},
                                     {"rate_max": math.inf},
                                     "servo slew-rate limit", sim_only=True),
        "control_effectiveness": _spec(CHANNELS, {"gain": "-"}, {"gain": 1.0},
                                       "true deflection effect = gain x nominal"),
        "control_offset": _spec(_SURFACES, {"offset_rad": "rad"}, {"offset_rad": 0.0},
                                "surface zero is not at servo trim"),
        "moment_bias": _spec(_AXES, {"delta_C": "-"}, {"delta_C": 0.0},
                             "added to C_ell_0 / C_m_0 / C_n_0"),
        "damping_error": _spec(_AXES, {"delta_C": "1/rad"}, {"delta_C": 0.0},
                               "added to C_ell_p / C_m_q / C_n_r"),
        "drag_error": _spec(None, {"delta_C_D_p": "-"}, {"delta_C_D_p": 0.0},
                            "extra parasitic drag, added to C_D_p"),
        "thrust_scale": _spec(None, {"gain": "-"}, {"gain": 1.0},
                              "thrust = gain x nominal"),
        "mass_error": _spec(None, {"mass_kg": "kg"}, {},
                            "the aircraft's true mass (inertia unchanged)"),
        "airspeed_sensor_scale": _spec(None, {"gain": "-"}, {"gain": 1.0},
                                       "measured airspeed = gain x true airspeed"),
        "sensor_delay": _spec(None, {"delay_s": "s"}, {"delay_s": 0.0},
                              "attitude/IMU/airspeed streams lag the true motion"),
    }
)

# Parameter bounds checked at construction: (low, high, low inclusive).
_BOUNDS: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("turbulence", "sigma"): (0.0, math.inf, True),
    ("actuator_lag", "tau_s"): (0.0, math.inf, True),
    ("actuator_delay", "delay_s"): (0.0, math.inf, True),
    ("actuator_rate_limit", "rate_max"): (0.0, math.inf, False),
    ("mass_error", "mass_kg"): (0.0, math.inf, False),
    ("sensor_delay", "delay_s"): (0.0, math.inf, True),
    ("thrust_scale", "gain"): (0.0, math.inf, True),
    ("airspeed_sensor_scale", "gain"): (0.0, math.inf, False),
}

_AIRFRAME_FIELD = {
    ("moment_bias", "roll"): "C_ell_0",
    ("moment_bias", "pitch"): "C_m_0",
    ("moment_bias", "yaw"): "C_n_0",
    ("damping_error", "roll"): "C_ell_p",
    ("damping_error", "pitch"): "C_m_q",
    ("damping_error", "yaw"): "C_n_r",
}


def _as_param(value: Any, where: str):
    """A float, or a float array of shape (N,); anything else is an EffectError."""
    if isinstance(value, bool):
        raise EffectError(f"{where} must be a number, got {value!r}")
    if isinstance(value, int | float | np.floating | np.integer):
        value = float(value)
        if not math.isfinite(value) and value != math.inf:
            raise EffectError(f"{where} must be finite, got {value!r}")
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise EffectError(f"{where} must be a number or an (N,) array, got {value!r}") from None
    if arr.ndim == 0:
        return _as_param(float(arr), where)
    if arr.ndim != 1:
        raise EffectError(f"{where} must be a number or an (N,) array, got shape {arr.shape}")
    if np.any(np.isnan(arr)) or np.any(arr == -np.inf):
        raise EffectError(f"{where} must be finite")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class Effect:
    """One catalog effect, validated at construction.

    Parameters
    ----------
    name : catalog name (:data:`CATALOG`), e.g. ``"actuator_lag"``.
    target : ``aileron / elevator / rudder / throttle`` for actuator effects,
        ``roll / pitch / yaw`` for moment effects, ``None`` for the others.
    params : the catalog's parameters in SI units (``{"tau_s": 0.09}``); each a float or
        an ``(N,)`` array (N candidate models).
    onset_s : time [s] from which the effect acts; ``None`` = from the start. May be an
        ``(N,)`` array of candidate onsets.

    Raises
    ------
    EffectError
        Unknown name, missing or wrong target, unknown, missing or out-of-range parameter.
    """

    name: str
    target: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    onset_s: Any = None

    def __post_init__(self) -> None:
        spec = CATALOG.get(self.name)
        if spec is None:
            known = ", ".join(CATALOG)
            raise EffectError(f"unknown effect {self.name!r} (known: {known})")
        if spec.targets is None:
            if self.target is not None:
                raise EffectError(f"effect {self.name} takes no target, got {self.target!r}")
        elif self.target not in spec.targets:
            raise EffectError(
                f"effect {self.name} needs target one of {', '.join(spec.targets)}, "
                f"got {self.target!r}"
            )
        if not isinstance(self.params, Mapping):
            raise EffectError(f"effect {self.name}: params must be a table of numbers")
        for key in self.params:
            if key not in spec.params:
                raise EffectError(
                    f"effect {self.name}: unknown parameter {key!r} "
                    f"(expected {', '.join(spec.params)})"
                )
        clean: dict[str, Any] = {}
        for key in spec.params:
            where = f"effect {self.name}: parameter {key}"
            if key not in self.params:
                raise EffectError(f"effect {self.name}: missing parameter {key!r} [{spec.params[key]}]")
            value = _as_param(self.params[key], where)
            low, high, low_inclusive = _BOUNDS.get((self.name, key), (-math.inf, math.inf, True))
            arr = np.asarray(value)
            too_low = np.any(arr < low) if low_inclusive else np.any(arr <= low)
            if too_low or np.any(arr > high):
                bound = ">=" if low_inclusive else ">"
                raise EffectError(f"{where} must be {bound} {low} [{spec.params[key]}], got {value}")
            if key != "rate_max" and np.any(np.isinf(arr)):
                raise EffectError(f"{where} must be finite, got {value}")
            clean[key] = value
        object.__setattr__(self, "params", MappingProxyType(clean))
        if self.onset_s is not None:
            onset = _as_param(self.onset_s, f"effect {self.name}: onset_s")
            if np.any(np.asarray(onset) < 0.0) or np.any(np.isinf(np.asarray(onset))):
                raise EffectError(f"effect {self.name}: onset_s must be >= 0 s and finite")
            object.__setattr__(self, "onset_s", onset)

    @property
    def key(self) -> tuple[str, str | None]:
        """``(name, target)``: at most one effect per key in a set of effects."""
        return (self.name, self.target)

    def __repr__(self) -> str:
        target = f", target={self.target!r}" if self.target else ""
        onset = f", onset_s={self.onset_s!r}" if self.onset_s is not None else ""
        return f"Effect({self.name!r}{target}, params={dict(self.params)!r}{onset})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Effect):
            return NotImplemented
        if self.key != other.key or set(self.params) != set(other.params):
            return False
        same_onset = (self.onset_s is None) == (other.onset_s is None) and (
            self.onset_s is None or np.array_equal(self.onset_s, other.onset_s)
        )
        return same_onset and all(np.array_equal(self.params[k], other.params[k]) for k in self.params)

    __hash__ = None  # type: ignore[assignment]  # params may be arrays

    def __reduce__(self):
        # A mapping proxy does not pickle; rebuild from plain values (process pools).
        return (Effect, (self.name, self.target, dict(self.params), self.onset_s))


def effect_from_dict(data: Mapping[str, Any], where: str = "effect") -> Effect:
    """An :class:`Effect` from a flat table ``{name, target?, onset_s?, <params>...}``.

    This is the form of a scenario file's ``[[effects]]`` entry and of the ground-truth
    sidecar. Errors are :class:`EffectError` prefixed with ``where``.
    """
    if not isinstance(data, Mapping):
        raise EffectError(f"{where}: must be a table")
    data = dict(data)
    name = data.pop("name", None)
    if not isinstance(name, str):
        raise EffectError(f"{where}: missing key name (the effect's catalog name)")
    target = data.pop("target", None)
    onset = data.pop("onset_s", None)
    if "params" in data and isinstance(data["params"], Mapping):
        nested = dict(data.pop("params"))
        nested.update(data)
        data = nested
    try:
        return Effect(name=name, target=target, params=data, onset_s=onset)
    except EffectError as exc:
        raise EffectError(f"{where}: {exc}") from None


def effect_to_dict(effect: Effect) -> dict[str, Any]:
    """The flat table of :func:`effect_from_dict` (arrays become lists), JSON/TOML-ready."""

    def plain(v):
        return v.tolist() if isinstance(v, np.ndarray) else v

    out: dict[str, Any] = {"name": effect.name}
    if effect.target is not None:
        out["target"] = effect.target
    out.update({k: plain(v) for k, v in effect.params.items()})
    if effect.onset_s is not None:
        out["onset_s"] = plain(effect.onset_s)
    return out


def validate_effects(effects: Iterable[Effect]) -> tuple[Effect, ...]:
    """The effects as a tuple, checked: Effect instances, one per ``(name, target)``,
    and all ``(N,)`` arrays of one length N."""
    out = tuple(effects)
    seen: set[tuple[str, str | None]] = set()
    lengths: set[int] = set()
    for e in out:
        if not isinstance(e, Effect):
            raise EffectError(f"not an Effect: {e!r}")
        if e.key in seen:
            target = f" on {e.target}" if e.target else ""
            raise EffectError(f"effect {e.name}{target} given twice")
        seen.add(e.key)
        for v in (*e.params.values(), e.onset_s):
            if isinstance(v, np.ndarray):
                lengths.add(v.shape[0])
    if len(lengths) > 1:
        raise EffectError(f"effect parameter arrays have different lengths {sorted(lengths)}")
    return out


def is_active(effect: Effect, t_s):
    """Whether ``effect`` acts at time ``t_s`` [s]: True, or an ``(N,)`` bool array."""
    if effect.onset_s is None:
        return True
    if type(t_s) is float and type(effect.onset_s) is float:  # one aircraft, per step
        return t_s >= effect.onset_s
    active = np.asarray(t_s) >= effect.onset_s
    return bool(active) if active.ndim == 0 else active


def active_effects(effects: Iterable[Effect], t_s: float) -> tuple[Effect, ...]:
    """The effects acting (for at least one candidate) at ``t_s`` [s]."""
    return tuple(e for e in effects if np.any(is_active(e, t_s)))


def _value(effects: Iterable[Effect], name: str, target: str | None, param: str, t_s, neutral):
    """Parameter of the effect ``(name, target)`` at ``t_s``, or ``neutral`` if absent or
    not yet active. Float in, float out; arrays broadcast."""
    for e in effects:
        if e.name == name and e.target == target:
            active = is_active(e, t_s)
            value = e.params[param]
            if active is True:
                return value
            if active is False:
                return neutral
            return np.where(active, value, neutral)
    return neutral


# --------------------------------------------------------------------------- airframe


def airframe_with_effects(airframe: Airframe, effects: Iterable[Effect], t_s: float = math.inf) -> Airframe:
    """The airframe with the airframe-level effects active at ``t_s`` applied.

    ``moment_bias`` roll/pitch/yaw adds ``delta_C`` to ``C_ell_0 / C_m_0 / C_n_0``;
    ``damping_error`` adds ``delta_C`` to ``C_ell_p / C_m_q / C_n_r``; ``drag_error`` adds
    ``delta_C_D_p`` to ``C_D_p``; ``mass_error`` sets the mass to ``mass_kg`` with the
    inertia unchanged (extra mass at the centre of gravity). Returns ``airframe`` itself
    when nothing applies. Array parameters give array coefficients (batched dynamics).

    Parameters
    ----------
    t_s : time [s]; the default (``inf``) applies every effect regardless of onset.
    """
    effects = tuple(effects)
    aero_changes: dict[str, Any] = {}
    for (name, target), field_name in _AIRFRAME_FIELD.items():
        d = _value(effects, name, target, "delta_C", t_s, 0.0)
        if not (isinstance(d, float) and d == 0.0):
            aero_changes[field_name] = getattr(airframe.aero, field_name) + d
    d = _value(effects, "drag_error", None, "delta_C_D_p", t_s, 0.0)
    if not (isinstance(d, float) and d == 0.0):
        aero_changes["C_D_p"] = airframe.aero.C_D_p + d
    out = airframe
    if aero_changes:
        out = dataclasses.replace(out, aero=dataclasses.replace(out.aero, **aero_changes))
    nominal_mass = airframe.mass.mass
    mass = _value(effects, "mass_error", None, "mass_kg", t_s, nominal_mass)
    if mass is not nominal_mass:
        out = dataclasses.replace(out, mass=dataclasses.replace(out.mass, mass=mass))
    return out


# ------------------------------------------------------------------- forces and sensors


def thrust_scale_of(effects: Iterable[Effect], t_s: float):
    """Thrust multiplier [-] at ``t_s`` (``thrust_scale`` effect; 1 when absent)."""
    return _value(tuple(effects), "thrust_scale", None, "gain", t_s, 1.0)


def steady_wind_of(effects: Iterable[Effect], t_s: float) -> np.ndarray:
    """Steady wind ``wind_ned`` [m/s] at ``t_s``: ``(3,)``, or ``(N, 3)`` for array params."""
    effects = tuple(effects)
    comps = [_value(effects, "wind", None, k, t_s, 0.0) for k in ("wn", "we", "wd")]
    return np.stack(np.broadcast_arrays(*[np.asarray(c, float) for c in comps]), axis=-1)


def turbulence_sigma_of(effects: Iterable[Effect], t_s: float):
    """Vertical Dryden gust intensity ``sigma_w`` [m/s] at ``t_s`` (0 when absent)."""
    return _value(tuple(effects), "turbulence", None, "sigma", t_s, 0.0)


def airspeed_sensor_gain_of(effects: Iterable[Effect], t_s: float):
    """Measured/true airspeed ratio [-] at ``t_s`` (``airspeed_sensor_scale``; 1 when absent)."""
    return _value(tuple(effects), "airspeed_sensor_scale", None, "gain", t_s, 1.0)


def sensor_delay_of(effects: Iterable[Effect], t_s: float):
    """Lag [s] of the attitude/IMU/airspeed streams behind the true motion at ``t_s``."""
    return _value(tuple(effects), "sensor_delay", None, "delay_s", t_s, 0.0)


# ---------------------------------------------------------------------- actuator chain


@dataclass(frozen=True, slots=True)
class ActuatorState:
    """State of the four actuator channels.

    Attributes
    ----------
    position : ``(..., 4)`` servo positions after lag and rate limit, before offset and
        effectiveness [rad, rad, rad, 0..1].
    history : ``(K, ..., 4)`` the last K commands, newest first (``history[0]`` is the
        command of the latest step); the transport delay reads it.
    """

    position: np.ndarray
    history: np.ndarray

    @property
    def max_delay_steps(self) -> int:
        """Longest delay the history can represent, in steps."""
        return self.history.shape[0] - 2


def actuator_neutral_command(delta_true, effects: Iterable[Effect], t_s: float = 0.0) -> np.ndarray:
    """The steady command ``(..., 4)`` that holds the deflections ``delta_true`` when the
    chain has settled: inverse of offset and effectiveness (lag, delay, rate limit do not
    change a steady value). Used to start a flight in trim."""
    effects = tuple(effects)
    gain = _per_channel(effects, "control_effectiveness", "gain", t_s, 1.0)
    offset = _per_channel(effects, "control_offset", "offset_rad", t_s, 0.0)
    return np.asarray(delta_true, float) / gain - offset


def actuator_initial(delta_cmd0, effects: Iterable[Effect] = (), dt: float = 0.01,
                     max_delay_s: float | None = None) -> ActuatorState:
    """A settled chain holding the command ``delta_cmd0`` ``(..., 4)``.

    The history is long enough for the largest ``actuator_delay`` among ``effects`` (or
    ``max_delay_s`` [s] if larger), plus two steps for interpolation.
    """
    cmd = np.asarray(delta_cmd0, float)
    if cmd.shape[-1:] != (4,):
        raise ValueError(f"delta_cmd0 must have 4 columns (e, a, r, t), got shape {cmd.shape}")
    longest = 0.0 if max_delay_s is None else float(max_delay_s)
    for e in effects:
        if e.name == "actuator_delay":
            longest = max(longest, float(np.max(e.params["delay_s"])))
    k = math.ceil(longest / dt - 1e-9) + 2
    history = np.broadcast_to(cmd, (k, *cmd.shape)).copy()
    return ActuatorState(position=cmd.copy(), history=history)


def _per_channel(effects, name: str, param: str, t_s, neutral) -> np.ndarray:
    """``(..., 4)`` parameter of an actuator effect per channel (neutral where absent)."""
    vals = [np.asarray(_value(effects, name, ch, param, t_s, neutral), float) for ch in CHANNELS]
    return np.stack(np.broadcast_arrays(*vals), axis=-1)


@dataclass(frozen=True, slots=True)
class ActuatorParams:
    """The actuator effects' parameters at one time, per channel ``(..., 4)``.

    Build with :func:`actuator_params`; pass to :func:`actuator_step` in place of the
    effects to save re-reading them each step while nothing switches on. Treat the arrays
    as read-only: whether the chain is ideal, and the per-``dt`` constants of the
    one-aircraft path, are computed from them once.
    """

    tau_s: np.ndarray  # first-order lag [s]; 0 = none
    delay_s: np.ndarray  # transport delay [s]
    rate_max: np.ndarray  # slew-rate limit [rad/s, throttle 1/s]; inf = none
    gain: np.ndarray  # effectiveness [-]
    offset_rad: np.ndarray  # surface offset [rad]

    @property
    def is_ideal(self) -> bool:
        """True when the chain is the identity (no actuator effect acting); computed once
        per parameter set."""
        return _derived(self).ideal


class _Derived:
    """What :func:`actuator_step` derives from one ActuatorParams, computed once."""

    __slots__ = ("ideal", "params", "per_dt")

    def __init__(self, prm: ActuatorParams) -> None:
        self.params = prm  # keeps prm alive: its id is not reused while cached
        self.ideal = bool(
            np.all(np.asarray(prm.tau_s) == 0.0) and np.all(np.asarray(prm.delay_s) == 0.0)
            and np.all(np.isinf(prm.rate_max)) and np.all(np.asarray(prm.gain) == 1.0)
            and np.all(np.asarray(prm.offset_rad) == 0.0))
        self.per_dt: dict = {}  # (dt, history length) -> _Channels


_DERIVED: dict[int, _Derived] = {}
_DERIVED_CACHE_SIZE = 256


def _derived(prm: ActuatorParams) -> _Derived:
    d = _DERIVED.get(id(prm))
    if d is None or d.params is not prm:
        if len(_DERIVED) >= _DERIVED_CACHE_SIZE:
            _DERIVED.clear()
        d = _DERIVED[id(prm)] = _Derived(prm)
    return d


def actuator_params(effects: Iterable[Effect], t_s) -> ActuatorParams:
    """The actuator effects active at ``t_s`` [s] as per-channel arrays."""
    effects = tuple(effects)
    return ActuatorParams(
        tau_s=_per_channel(effects, "actuator_lag", "tau_s", t_s, 0.0),
        delay_s=_per_channel(effects, "actuator_delay", "delay_s", t_s, 0.0),
        rate_max=_per_channel(effects, "actuator_rate_limit", "rate_max", t_s, math.inf),
        gain=_per_channel(effects, "control_effectiveness", "gain", t_s, 1.0),
        offset_rad=_per_channel(effects, "control_offset", "offset_rad", t_s, 0.0),
    )


def actuator_step(state: ActuatorState, delta_cmd, effects: Iterable[Effect] | ActuatorParams,
                  dt: float, t_s: float) -> tuple[ActuatorState, np.ndarray]:
    """Advance the actuator chain by one step of ``dt`` [s] starting at ``t_s`` [s].

    Parameters
    ----------
    state : chain state (:func:`actuator_initial`).
    delta_cmd : ``(4,)`` or ``(N, 4)`` commanded ``[delta_e, delta_a, delta_r, delta_t]``
        [rad, rad, rad, 0..1], held over the step.
    effects : the effects (only actuator effects are read), or their
        :class:`ActuatorParams` at ``t_s``.

    Returns
    -------
    (state, delta_true)
        ``delta_true`` ``(..., 4)`` is the deflection the airframe sees over the step: the
        mean over the step of the servo position (so that the result barely depends on
        ``dt`` and RK4 gets the zero-order-hold equivalent), plus offset, times gain.
        With no actuator effect it equals ``delta_cmd`` exactly.

    Notes
    -----
    - Delay: the command is read ``delay_s`` back in the history, linearly interpolated
      between steps: the step-average of the delayed zero-order-hold signal.
    - Lag: exact discretisation of ``x' = (u - x) / tau``: ``x1 = u + (x0 - u) e^{-dt/tau}``;
      step mean ``u + (x0 - u) (tau/dt) (1 - e^{-dt/tau})``.
    - Rate limit: the step's change is clipped to ``+-rate_max dt``; the mean is then the
      average of the two ends (the servo slews linearly).
    - Offset adds to the surface angle; effectiveness multiplies the deflection's effect
      (the offset's too: a damaged surface is damaged at every angle).
    """
    if isinstance(effects, ActuatorParams):
        prm = effects
        derived = _derived(prm)  # cached: the caller reuses its parameters
    else:
        prm = actuator_params(effects, t_s)
        derived = _Derived(prm)
    cmd = np.asarray(delta_cmd, float)
    if derived.ideal and cmd.shape == state.position.shape == state.history.shape[1:] \
            and all(np.ndim(a) <= 1 for a in (prm.tau_s, prm.delay_s, prm.rate_max, prm.gain,
                                             prm.offset_rad)):
        # No actuator effect acting: the chain is the identity, but the history still
        # records the commands (a delay that starts later reads them). The same numbers
        # as the general path below: x1 = mean = cmd, delta_true = 1 * (cmd + 0).
        history = np.empty_like(state.history)
        history[0] = cmd
        history[1:] = state.history[:-1]
        return ActuatorState(position=cmd.copy(), history=history), cmd + 0.0
    if cmd.shape == state.position.shape == state.history.shape[1:] == (4,) and all(
            a.shape == (4,) for a in (prm.tau_s, prm.delay_s, prm.rate_max, prm.gain,
                                      prm.offset_rad)):
        return _actuator_step_one(state, cmd, prm, dt, derived)
    tau, delay, rate, gain, offset = prm.tau_s, prm.delay_s, prm.rate_max, prm.gain, prm.offset_rad

    shape = np.broadcast_shapes(cmd.shape, state.position.shape, tau.shape, delay.shape,
                                rate.shape, gain.shape, offset.shape)
    cmd = np.broadcast_to(cmd, shape)
    x0 = np.broadcast_to(state.position, shape)
    k = state.history.shape[0]
    if state.history.shape[1:] == shape:
        hist_old = state.history
    else:
        pad = (1,) * (len(shape) - state.position.ndim)
        hist_old = np.broadcast_to(state.history.reshape((k, *pad, *state.position.shape)),
                                   (k, *shape))
    history = np.empty((k, *shape))
    history[0] = cmd
    history[1:] = hist_old[:-1]

    # Transport delay: fractional index into the history (0 = this step's command).
    if np.any(delay > 0.0):
        steps = np.broadcast_to(delay / dt, shape)
        if np.any(steps > state.max_delay_steps + 1e-9):
            raise ValueError(
                f"actuator delay {float(np.max(delay)):.3f} s exceeds the chain's history "
                f"({state.max_delay_steps * dt:.3f} s); build it with actuator_initial(effects=...)"
            )
        i0 = np.floor(steps + 1e-12).astype(int)
        frac = steps - i0
        h0 = np.take_along_axis(history, i0[None], axis=0)[0]
        h1 = np.take_along_axis(history, np.minimum(i0 + 1, k - 1)[None], axis=0)[0]
        u = h0 + frac * (h1 - h0)
    else:
        u = cmd

    # Servo: first-order lag, exact over the step.
    lagged = tau > 0.0
    if np.any(lagged):
        tau_safe = np.where(lagged, tau, 1.0)
        decay = np.where(lagged, np.exp(-dt / tau_safe), 0.0)
        x1 = u + (x0 - u) * decay
        mean = np.where(lagged, u + (x0 - u) * (tau_safe / dt) * (1.0 - decay), u)
    else:
        x1 = u
        mean = u

    # Rate limit on the step's change.
    if np.any(np.isfinite(rate)):
        max_step = rate * dt
        limited = np.abs(x1 - x0) > max_step
        x1_lim = x0 + np.clip(x1 - x0, -max_step, max_step)
        mean = np.where(limited, 0.5 * (x0 + x1_lim), mean)
        x1 = np.where(limited, x1_lim, x1)

    delta_true = gain * (mean + offset)
    return ActuatorState(position=np.array(x1, float), history=history), delta_true


# One aircraft: the same chain in scalar math, per channel. Every per-step number is the
# general path's expression in the same order (IEEE arithmetic gives the same bits); the
# parameter-only terms (the lag's e^{-dt/tau}, the delay's indices) are computed once per
# (parameters, dt) by the general path's own numpy expressions and cached.


@dataclass(frozen=True, slots=True)
class _Channels:
    """Per-channel constants of one ActuatorParams at one dt, as Python floats."""

    delayed: bool
    i0: tuple[int, ...]
    frac: tuple[float, ...]
    lagged: tuple[bool, ...] | None  # None: no channel lags
    decay: tuple[float, ...]
    mean_gain: tuple[float, ...]  # (tau / dt) for the lag's step mean
    one_minus_decay: tuple[float, ...]
    max_step: tuple[float, ...] | None  # None: no rate limit
    gain: tuple[float, ...]
    offset: tuple[float, ...]


def _delay_steps(delay_s: np.ndarray, dt: float, k_history: int) -> tuple[np.ndarray, np.ndarray]:
    """A transport delay in whole steps back and the fraction of the next [-]; the chain
    keeps ``k_history`` commands, so a delay needs at most ``k_history - 2`` steps."""
    steps = delay_s / dt
    if np.any(steps > k_history - 2 + 1e-9):
        raise ValueError(
            f"actuator delay {float(np.max(delay_s)):.3f} s exceeds the chain's history "
            f"({(k_history - 2) * dt:.3f} s); build it with actuator_initial(effects=...)"
        )
    whole = np.floor(steps + 1e-12).astype(int)
    return whole, steps - whole


def _channels(prm: ActuatorParams, dt: float, k: int) -> _Channels:
    tau, delay, rate = prm.tau_s, prm.delay_s, prm.rate_max
    delayed = bool(np.any(delay > 0.0))
    i0, frac = (0, 0, 0, 0), (0.0, 0.0, 0.0, 0.0)
    if delayed:
        i0_arr, frac_arr = _delay_steps(delay, dt, k)
        i0, frac = tuple(i0_arr.tolist()), tuple(frac_arr.tolist())
    lagged = tau > 0.0
    decay = mean_gain = one_minus_decay = (0.0,) * 4
    if np.any(lagged):
        tau_safe = np.where(lagged, tau, 1.0)
        decay_arr = np.where(lagged, np.exp(-dt / tau_safe), 0.0)
        decay = tuple(decay_arr.tolist())
        mean_gain = tuple((tau_safe / dt).tolist())
        one_minus_decay = tuple((1.0 - decay_arr).tolist())
    max_step = tuple((rate * dt).tolist()) if np.any(np.isfinite(rate)) else None
    return _Channels(delayed, i0, frac, tuple(lagged.tolist()) if np.any(lagged) else None,
                     decay, mean_gain, one_minus_decay, max_step, tuple(prm.gain.tolist()),
                     tuple(prm.offset_rad.tolist()))


def _actuator_step_one(state: ActuatorState, cmd: np.ndarray, prm: ActuatorParams,
                       dt: float, derived: _Derived) -> tuple[ActuatorState, np.ndarray]:
    """:func:`actuator_step` of one aircraft (``(4,)`` command, state and parameters)."""
    k = state.history.shape[0]
    per_dt = derived.per_dt
    ch = per_dt.get((dt, k))
    if ch is None:
        ch = per_dt[(dt, k)] = _channels(prm, dt, k)
    history = np.empty_like(state.history)
    history[0] = cmd
    history[1:] = state.history[:-1]
    x0 = state.position.tolist()
    if ch.delayed:
        last = k - 1
        u = []
        for c in range(4):
            i = ch.i0[c]
            h0 = float(history[i, c])
            h1 = float(history[min(i + 1, last), c])
            u.append(h0 + ch.frac[c] * (h1 - h0))
    else:
        u = cmd.tolist()
    if ch.lagged is not None:
        x1 = [u[c] + (x0[c] - u[c]) * ch.decay[c] for c in range(4)]
        mean = [u[c] + (x0[c] - u[c]) * ch.mean_gain[c] * ch.one_minus_decay[c]
                if ch.lagged[c] else u[c] for c in range(4)]
    else:
        x1, mean = list(u), list(u)
    if ch.max_step is not None:
        for c in range(4):
            m = ch.max_step[c]
            step = x1[c] - x0[c]
            if abs(step) > m:
                x1_lim = x0[c] + min(max(step, -m), m)
                mean[c] = 0.5 * (x0[c] + x1_lim)
                x1[c] = x1_lim
    delta_true = np.array([ch.gain[c] * (mean[c] + ch.offset[c]) for c in range(4)])
    return ActuatorState(position=np.array(x1), history=history), delta_true


# ----------------------------------------------------------- whole command sequences


def actuator_response(delta_cmd_seq, effects: Iterable[Effect] | ActuatorParams, dt: float,
                      t0_s=0.0, state: ActuatorState | None = None) -> np.ndarray:
    """The actuator chain over a whole command sequence: :func:`actuator_step` in a loop.

    Equal (to rounding, tested to 1e-12) to::

        state = state or actuator_initial(delta_cmd_seq[0], effects, dt)
        for k in range(K):
            state, delta_true[k] = actuator_step(state, delta_cmd_seq[k], effects, dt,
                                                 t0_s + k * dt)

    but the delay, the parameters over time (onsets) and the lag's step mean are computed
    for all K steps at once; only the lag's state recursion (and the rate limit, when one
    acts) runs step by step, vectorised over the batch. This is what ``companiond
    diagnose`` flies its candidate models with, so they see the simulator's chain.

    Parameters
    ----------
    delta_cmd_seq : ``(K, 4)`` or ``(K, N, 4)`` commands ``[delta_e, delta_a, delta_r,
        delta_t]`` [rad, rad, rad, 0..1], each held over its step of ``dt``.
    effects : the effects (only actuator effects are read; ``(N,)`` parameters and onsets
        are N candidates), or constant :class:`ActuatorParams`.
    dt : step [s].
    t0_s : time [s] of the first step: a float, or ``(N,)`` per-candidate start times
        (windows of one flight starting at different times).
    state : chain state before the first step; default: settled on ``delta_cmd_seq[0]``
        (:func:`actuator_initial`, with a history long enough for the effects' delays).

    Returns
    -------
    delta_true_seq : ``(K, ..., 4)`` the deflection the airframe sees over each step
        (step mean of the servo position, plus offset, times gain; throttle not clipped).

    Raises
    ------
    ValueError
        A delay longer than the state's history, or a command without 4 columns.
    """
    cmd = np.asarray(delta_cmd_seq, float)
    if cmd.ndim < 2 or cmd.shape[-1] != 4:
        raise ValueError(f"delta_cmd_seq must have shape (K, 4) or (K, N, 4), got {cmd.shape}")
    K = cmd.shape[0]
    is_params = isinstance(effects, ActuatorParams)
    effects_t: tuple[Effect, ...] = () if is_params else tuple(effects)
    if state is None:
        if is_params:
            state = actuator_initial(cmd[0], (), dt, max_delay_s=float(np.max(effects.delay_s)))
        else:
            state = actuator_initial(cmd[0], effects_t, dt)
    # --- parameters at every step: (K, ..., 4) or constant (..., 4)
    t0 = np.asarray(t0_s, float)
    if is_params:
        prm = effects
    else:
        timed = any(e.onset_s is not None and e.name.startswith(("actuator_", "control_"))
                    for e in effects_t)
        if timed:  # times (K, 1) or (K, N): timed parameters come out (K, 1 or N, 4)
            k_t = (np.arange(K, dtype=float) * dt).reshape(K, 1)
            t_seq = t0.reshape(1, -1) + k_t
            prm = actuator_params(effects_t, t_seq)
        else:
            prm = actuator_params(effects_t, float(t0) if t0.ndim == 0 else t0)
    raw = [np.asarray(a, float) for a in (prm.tau_s, prm.delay_s, prm.rate_max, prm.gain,
                                           prm.offset_rad)]
    with_k = [not is_params and timed and a.ndim == 3 for a in raw]  # leading K axis
    shape = np.broadcast_shapes(cmd.shape[1:], state.position.shape,
                                *[a.shape[1:] if wk else a.shape for a, wk in zip(raw, with_k, strict=True)])
    single = cmd.ndim == 2 and shape == (1, 4)  # one aircraft: drop the batch axis again
    if single:
        shape = (4,)
        raw = [a.reshape(K, 4) if wk else a for a, wk in zip(raw, with_k, strict=True)]
    tau, delay, rate, gain, offset = (
        np.broadcast_to(a if wk else a[None], (K, *shape)) for a, wk in zip(raw, with_k, strict=True))
    cmd = np.broadcast_to(cmd, (K, *shape))

    # --- the commands oldest first: the state's history (reversed), then the sequence
    kh = state.history.shape[0]
    pad = (1,) * (len(shape) - state.position.ndim)
    hist = np.broadcast_to(state.history.reshape((kh, *pad, *state.position.shape)), (kh, *shape))
    ext = np.concatenate([hist[::-1], cmd], axis=0)  # ext[kh + k] is the command of step k

    # --- transport delay: step k reads the history kh + k - i back, interpolated
    if np.any(delay > 0.0):
        i0, frac = _delay_steps(delay, dt, kh)
        now = (kh + np.arange(K)).reshape((K,) + (1,) * len(shape))
        h0 = np.take_along_axis(ext, now - i0, axis=0)
        h1 = np.take_along_axis(ext, now - np.minimum(i0 + 1, kh - 1), axis=0)
        u = h0 + frac * (h1 - h0)
    else:
        u = cmd

    # --- servo: first-order lag (exact over each step), its step mean, rate limit
    lagged = tau > 0.0
    limited_any = bool(np.any(np.isfinite(rate)))
    x0 = np.array(np.broadcast_to(state.position, shape), float)
    if np.any(lagged) or limited_any:
        tau_safe = np.where(lagged, tau, 1.0)
        with np.errstate(over="ignore"):  # a vanishing tau: e^{-inf} = 0, as in actuator_step
            decay = np.where(lagged, np.exp(-dt / tau_safe), 0.0)
        mean_gain = tau_safe / dt
        one_minus = 1.0 - decay
        max_step = rate * dt if limited_any else None
        mean = np.empty((K, *shape))
        x = x0
        for k in range(K):
            uk = u[k]
            x1 = uk + (x - uk) * decay[k]
            m = np.where(lagged[k], uk + (x - uk) * mean_gain[k] * one_minus[k], uk)
            if max_step is not None:
                ms = max_step[k]
                lim = np.abs(x1 - x) > ms
                if np.any(lim):
                    x1_lim = x + np.clip(x1 - x, -ms, ms)
                    m = np.where(lim, 0.5 * (x + x1_lim), m)
                    x1 = np.where(lim, x1_lim, x1)
            mean[k] = m
            x = x1
    else:
        mean = u
    return gain * (mean + offset)
