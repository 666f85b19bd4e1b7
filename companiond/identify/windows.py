"""Output error on windows: the nominal plant plus catalog effects, simulated in one batch.

Theory of operation
-------------------
Output-error identification of a whole flight drifts (the closed loop is not in the model),
so every comparison is made on short *windows*, each re-initialised from the recorded state
at its start (multiple shooting). A *candidate* is the nominal airframe plus a vector of
effect parameters (:data:`PARAM_NAMES`); ``C`` candidates over ``W`` windows are one batch of
``N = C * W`` aircraft flown side by side by the model core, each with its own coefficients
(the core accepts ``(N,)`` arrays for every airframe coefficient).

The parameter vector covers the whole catalog of contracts/diagnose.md, so a model with one
effect, two effects, or an onset time part-way through the flight is just another row::

    wind_n, wind_e, wind_d                 steady wind [m/s, NED]
    tau_e, tau_a, tau_r, tau_t             first-order actuator lag [s]
    delay_e, delay_a, delay_r, delay_t     transport delay [s]
    gain_e, gain_a, gain_r, gain_t         control effectiveness [-]
    offset_e, offset_a, offset_r           surface zero offset [rad]
    dC_ell_0, dC_m_0, dC_n_0               moment bias [-]
    dC_ell_p, dC_m_q, dC_n_r               damping error [-]
    dC_D_p                                 extra parasitic drag [-]
    thrust_gain                            thrust scale [-]
    mass                                   true mass [kg]
    pitot_gain                             airspeed sensor scale [-]
    sensor_delay                           attitude/IMU stream delay [s]
    onset, onset_2, onset_3                times effects start [s]; -inf: from the start
    gust_scale                             multiplies FlightArrays.gust_b, the gusts
                                           reconstructed from the recording [-]
    bias_phi, bias_theta                   attitude stream offsets [rad] (measured = true + bias)
    bias_p, bias_q, bias_r                 rate stream offsets [rad/s]
    dC_L_0 ... dC_n_p                      coefficient increments outside the catalog (the
                                           structure alternative, identification)

Each effect column starts at one of the onset columns (``onset_slot``: column -> 0, 1, 2; a
column the map does not name is on from the start; without a map every column starts at
``onset``), so two effects that began at different times are one row. The sensor offsets
are the recording's own small calibration errors: the window starts from the recording
minus them and is compared as the model plus them.

Effects act through the simulator's own functions (companiond.model.effects; one
implementation serves both): a candidate's parameters become catalog :class:`Effect` objects
with ``(N,)`` arrays (:func:`effects_of_params`); the actuator chain (delay with fractional
interpolation, first-order lag as the step mean, offset then effectiveness) is
:func:`~companiond.model.effects.actuator_response` over each window's command sequence, run
from a warm-up before the window so that the lag and delay hold the recorded command history;
the coefficient increments and mass are :func:`~companiond.model.effects.airframe_with_effects`,
the thrust scale, wind and pitot gain :func:`~companiond.model.effects.thrust_scale_of`,
:func:`~companiond.model.effects.steady_wind_of` and
:func:`~companiond.model.effects.airspeed_sensor_gain_of`. Only the coefficient increments
outside the catalog, the reconstructed gusts (the dynamics' ``gust_b``), the sensor offsets
and the sensor delay (which shift what is compared, not the motion) are applied here; so is
the recording's own airspeed filter (``FlightArrays.airspeed_lag_s``, measured by
companiond.diagnose.read.airspeed_lag), which lags the predicted airspeed as the firmware
lags the measured one.

Pure functions of numpy arrays; no I/O.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from companiond.core.frames import R_ned_b_from_quaternion, euler_from_quaternion, quaternion_from_euler
from companiond.identify.data import OUTPUT_CHANNELS, Flight, FlightArrays, RecordingUnusable
from companiond.model.actuators import actuator_response
from companiond.model.airframe import Airframe
from companiond.model.dynamics import forces_moments, rk4_step
from companiond.model.effects import (
    Effect,
    airframe_with_effects,
    airspeed_sensor_gain_of,
    steady_wind_of,
    thrust_scale_of,
)

__all__ = [
    "ACTUATOR_EFFECTS",
    "FIT_CHANNELS",
    "OUTPUT_CHANNELS",
    "PARAM_NAMES",
    "WINDOW_S",
    "Windows",
    "cut_windows",
    "effective_tau",
    "effects_of_params",
    "first_order_lag",
    "fit_metrics",
    "follows_of",
    "nominal_params",
    "param_index",
    "simulate_windows",
    "warmup_steps",
]

PARAM_NAMES: tuple[str, ...] = (
    "wind_n", "wind_e", "wind_d",
    "tau_e", "tau_a", "tau_r", "tau_t",
    "delay_e", "delay_a", "delay_r", "delay_t",
    "gain_e", "gain_a", "gain_r", "gain_t",
    "offset_e", "offset_a", "offset_r",
    "dC_ell_0", "dC_m_0", "dC_n_0",
    "dC_ell_p", "dC_m_q", "dC_n_r",
    "dC_D_p", "thrust_gain", "mass", "pitot_gain", "sensor_delay",
    "onset", "onset_2", "onset_3",
    "gust_scale",
    "bias_phi", "bias_theta", "bias_p", "bias_q", "bias_r",
    "dC_L_0", "dC_L_alpha", "dC_Y_beta", "dC_m_alpha", "dC_ell_beta", "dC_n_beta", "dC_ell_r", "dC_n_p",
)
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
#: Columns holding effect start times, by slot.
ONSET_COLUMNS = ("onset", "onset_2", "onset_3")
#: The recording's own sensor offsets (nuisance parameters of every model).
SENSOR_BIAS_COLUMNS = ("bias_phi", "bias_theta", "bias_p", "bias_q", "bias_r")
#: Coefficient increments outside the catalog: aero field -> column.
INCREMENT_COLUMNS = {"C_L_0": "dC_L_0", "C_L_alpha": "dC_L_alpha", "C_Y_beta": "dC_Y_beta",
                     "C_m_alpha": "dC_m_alpha", "C_ell_beta": "dC_ell_beta", "C_n_beta": "dC_n_beta",
                     "C_ell_r": "dC_ell_r", "C_n_p": "dC_n_p"}

#: Channels that come from the attitude/IMU stream (shifted by ``sensor_delay``).
_SENSOR_CHANNELS = ("phi", "theta", "psi", "p", "q", "r", "ax", "ay", "az")


def param_index(name: str) -> int:
    """Column of ``name`` in a parameter vector."""
    return _IDX[name]


def nominal_params(airframe: Airframe) -> np.ndarray:
    """The parameter vector of the nominal model (no effect at all)."""
    theta = np.zeros(len(PARAM_NAMES))
    for name in ("gain_e", "gain_a", "gain_r", "gain_t", "thrust_gain", "pitot_gain"):
        theta[_IDX[name]] = 1.0
    theta[_IDX["mass"]] = float(airframe.mass.mass)
    for name in ONSET_COLUMNS:
        theta[_IDX[name]] = -np.inf
    return theta


def first_order_lag(u: np.ndarray, dt: float, tau_s: float,
                    y0: np.ndarray | float | None = None) -> np.ndarray:
    """``u`` seen through the first-order lag ``tau_s dy/dt = u - y``, along the last axis.

    Exact discretisation for an input linear between its samples (first-order hold):
    ``y[k+1] = a y[k] + b0 u[k+1] + b1 u[k]`` with ``a = exp(-dt/tau)``,
    ``b0 = 1 - tau/dt (1 - a)``, ``b1 = tau/dt (1 - a) - a`` (Franklin, Powell & Workman,
    *Digital Control of Dynamic Systems*, 3rd ed., ch. 6, the triangle-hold equivalent).

    Parameters
    ----------
    u : ``(..., K)`` input samples, ``dt`` apart [any unit].
    dt : sample period [s].
    tau_s : time constant [s]; 0 (or less) returns ``u`` unchanged.
    y0 : the filter's output at the first sample, ``(...)`` [unit of u]; None (or NaN): ``u[..., 0]``
        (settled on the first input).

    Returns
    -------
    ``(..., K)`` the lagged signal [unit of u].
    """
    u = np.asarray(u, float)
    if tau_s <= 0.0 or u.shape[-1] == 0:
        return u.copy()
    a = math.exp(-dt / tau_s)
    r = tau_s / dt * (1.0 - a)
    b0, b1 = 1.0 - r, r - a
    first = u[..., 0]
    start = first if y0 is None else np.where(np.isfinite(y0), y0, first)
    zi = np.asarray(start - b0 * first, float)[..., None]
    return lfilter([b0, b1], [1.0, -a], u, axis=-1, zi=zi)[0]


def _interp_columns(t_query: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of ``y (K, m)`` at ``t_query (...)`` -> ``(..., m)``."""
    flat = t_query.reshape(-1)
    out = np.empty((flat.size, y.shape[1]))
    for j in range(y.shape[1]):
        out[:, j] = np.interp(flat, t, y[:, j])
    return out.reshape(*t_query.shape, y.shape[1])


_CH = ("e", "a", "r", "t")
_CH_NAME = {"e": "elevator", "a": "aileron", "r": "rudder", "t": "throttle"}
#: (catalog effect, target, catalog parameter, PARAM_NAMES column, neutral value, lower bound)
_EFFECT_COLUMNS = (
    *[("actuator_lag", _CH_NAME[c], "tau_s", f"tau_{c}", 0.0, 0.0) for c in _CH],
    *[("actuator_delay", _CH_NAME[c], "delay_s", f"delay_{c}", 0.0, 0.0) for c in _CH],
    *[("control_effectiveness", _CH_NAME[c], "gain", f"gain_{c}", 1.0, -math.inf) for c in _CH],
    *[("control_offset", _CH_NAME[c], "offset_rad", f"offset_{c}", 0.0, -math.inf) for c in _CH[:3]],
    ("moment_bias", "roll", "delta_C", "dC_ell_0", 0.0, -math.inf),
    ("moment_bias", "pitch", "delta_C", "dC_m_0", 0.0, -math.inf),
    ("moment_bias", "yaw", "delta_C", "dC_n_0", 0.0, -math.inf),
    ("damping_error", "roll", "delta_C", "dC_ell_p", 0.0, -math.inf),
    ("damping_error", "pitch", "delta_C", "dC_m_q", 0.0, -math.inf),
    ("damping_error", "yaw", "delta_C", "dC_n_r", 0.0, -math.inf),
    ("drag_error", None, "delta_C_D_p", "dC_D_p", 0.0, -math.inf),
    ("thrust_scale", None, "gain", "thrust_gain", 1.0, 0.0),
    ("airspeed_sensor_scale", None, "gain", "pitot_gain", 1.0, 1e-6),
)
#: Columns the actuator chain reads (lag, delay, effectiveness, offset, and the onsets).
_ACTUATOR_COLUMNS = [*(_IDX[c] for _, _, _, c, _, _ in _EFFECT_COLUMNS
                       if c.startswith(("tau_", "delay_", "gain_", "offset_"))),
                     *(_IDX[c] for c in ONSET_COLUMNS)]
_TAU_COLUMNS = [_IDX[f"tau_{c}"] for c in _CH]
_DELAY_COLUMNS = [_IDX[f"delay_{c}"] for c in _CH]
#: The effects that act between a command and the deflection the aircraft flies.
ACTUATOR_EFFECTS = ("actuator_lag", "actuator_delay", "control_effectiveness", "control_offset")


def _slot(column: str, onset_slot) -> int | None:
    """The onset column ``column`` starts at: without a slot map every column the first
    (``onset``); with one, the column's slot, or None (from the start) when it has none."""
    if onset_slot is None:
        return 0
    return onset_slot.get(column)


def _onset_of(P: np.ndarray, column: str, onset_slot) -> np.ndarray | None:
    """``(N,)`` start times [s] of the effect in ``column`` (0 for from the start), or None
    when every candidate has it from the start."""
    slot = _slot(column, onset_slot)
    if slot is None:
        return None
    onset = P[:, _IDX[ONSET_COLUMNS[slot]]]
    if not np.any(np.isfinite(onset)):
        return None
    return np.where(np.isfinite(onset), np.maximum(onset, 0.0), 0.0)


def effects_of_params(params: np.ndarray, airframe: Airframe, onset_slot=None) -> tuple[Effect, ...]:
    """The catalog effects of ``(N, len(PARAM_NAMES))`` candidate vectors, as the simulator's
    :class:`~companiond.model.effects.Effect` objects with ``(N,)`` parameter arrays.

    An effect is left out when every candidate has its neutral value. Its ``onset_s`` is its
    onset column's (``onset_slot``: column name -> slot of :data:`ONSET_COLUMNS`, default 0;
    ``-inf``, from the start, becomes 0 s: the recording's first message). Parameters below
    their physical bound (a negative lag, a negative thrust gain) are clamped to it.
    ``sensor_delay``, the gusts, the sensor offsets and the coefficient increments outside
    the catalog are not catalog effects of the motion and are not returned.
    """
    P = np.atleast_2d(np.asarray(params, float))
    out: list[Effect] = []
    wind = P[:, 0:3]
    if np.any(wind != 0.0):
        out.append(Effect("wind", None, {"wn": wind[:, 0], "we": wind[:, 1], "wd": wind[:, 2]},
                          _onset_of(P, "wind_n", onset_slot)))
    for name, target, key, column, neutral, low in _EFFECT_COLUMNS:
        v = P[:, _IDX[column]]
        if np.any(v != neutral):
            out.append(Effect(name, target, {key: np.maximum(v, low)}, _onset_of(P, column, onset_slot)))
    mass = P[:, _IDX["mass"]]
    if np.any(mass != float(airframe.mass.mass)):
        out.append(Effect("mass_error", None, {"mass_kg": np.maximum(mass, 1e-3)},
                          _onset_of(P, "mass", onset_slot)))
    return tuple(out)


def _active(P: np.ndarray, column: str, onset_slot, tk) -> np.ndarray | float:
    """1 where the effect in ``column`` is on at time ``tk`` [s], else 0 (per candidate)."""
    slot = _slot(column, onset_slot)
    if slot is None:
        return np.ones(P.shape[0])
    onset = P[:, _IDX[ONSET_COLUMNS[slot]]]
    return (tk >= onset).astype(float)


def _with_increments(airframe_b: Airframe, P: np.ndarray, onset_slot, tk) -> Airframe:
    """``airframe_b`` plus the coefficient increments outside the catalog, where active."""
    changes = {}
    for field_name, column in INCREMENT_COLUMNS.items():
        d = P[:, _IDX[column]]
        if np.any(d != 0.0):
            on = _active(P, column, onset_slot, tk)
            changes[field_name] = getattr(airframe_b.aero, field_name) + d * on
    if not changes:
        return airframe_b
    return dataclasses.replace(airframe_b, aero=dataclasses.replace(airframe_b.aero, **changes))


def warmup_steps(tau_max: float, delay_max: float, h: float) -> int:
    """Steps the actuator chain runs before a window so its lag and delay hold the history.

    The chain starts settled on the command ``delay + 8 tau`` before the window (capped at
    3 s for the lag): the lag's memory of that start is then ``e^-8 = 3e-4`` of the command
    change, so a candidate's deflections do not depend on what else shares its batch.
    """
    if tau_max <= 0.0 and delay_max <= 0.0:
        return 0
    return math.ceil((delay_max + min(8.0 * tau_max, 3.0)) / h - 1e-9) + 1


def _specific_force(force_b, x, airframe_b: Airframe):
    """Accelerometer reading [m/s^2, body]: (total force - weight) / m."""
    e0, e1, e2, e3 = x[:, 6], x[:, 7], x[:, 8], x[:, 9]
    g = airframe_b.environment.gravity
    gb = np.stack([2.0 * (e1 * e3 - e2 * e0), 2.0 * (e2 * e3 + e1 * e0),
                   e3**2 + e0**2 - e1**2 - e2**2], axis=1) * g
    m = np.asarray(airframe_b.mass.mass, float).reshape(-1, 1)
    return force_b / m - gb


def simulate_windows(
    flight: FlightArrays,
    starts: np.ndarray,
    n_steps: int,
    airframe: Airframe,
    params: np.ndarray,
    substeps: int = 1,
    with_accel: bool = False,
    onset_slot=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``C`` candidate models on ``W`` windows, each from the recorded state.

    Parameters
    ----------
    flight : the recording on its uniform grid.
    starts : ``(W,)`` grid indices of the window starts; every window needs
        ``starts + n_steps < K``.
    n_steps : grid steps per window.
    airframe : the nominal airframe.
    params : ``(C, len(PARAM_NAMES))`` candidate parameter vectors.
    substeps : RK4 steps per grid step (low-rate recordings).
    with_accel : also return the accelerometer outputs (one more force evaluation per step).
    onset_slot : column name -> slot of :data:`ONSET_COLUMNS` its effect starts at; a column
        the map does not name is on from the start. None: every column starts at the first,
        ``onset``.

    Returns
    -------
    predicted : ``(C, W, n_steps + 1, len(OUTPUT_CHANNELS))`` model outputs as the sensors
        would report them (the sensor offsets added; airspeed scaled by ``pitot_gain`` and,
        when the recording's airspeed stream is filtered, ``flight.airspeed_lag_s > 0``,
        passed through the same first-order lag started from the recorded airspeed at the
        window's start).
    measured : same shape, the recording as each candidate compares it (shifted by the
        candidate's ``sensor_delay``).
    """
    params = np.atleast_2d(np.asarray(params, float))
    starts = np.asarray(starts, int)
    C, W = params.shape[0], starts.size
    N = C * W
    P = np.repeat(params, W, axis=0)  # (N, n_params), candidate-major
    t = flight.time_s
    dt = flight.dt
    h = dt / substeps
    k_idx = starts[:, None] + np.arange(n_steps + 1)[None, :]  # (W, n+1)
    t_win = t[k_idx]  # (W, n+1)
    t_all = np.broadcast_to(t_win[None], (C, W, n_steps + 1)).reshape(N, n_steps + 1)

    # --- what each candidate compares against (sensor delay shifts the attitude/IMU stream)
    meas_grid = flight.measured()
    measured = np.broadcast_to(meas_grid[k_idx][None], (C, W, n_steps + 1, meas_grid.shape[1])).copy()
    sensor_cols = [OUTPUT_CHANNELS.index(c) for c in _SENSOR_CHANNELS]
    slot_delay = _slot("sensor_delay", onset_slot)
    for c in range(C):
        d = params[c, _IDX["sensor_delay"]]
        if d != 0.0:
            shifted = _interp_columns(t_win + d, t, meas_grid[:, sensor_cols])
            # a delay that starts part-way (onset; -inf = from the start) shifts only after it
            start = -np.inf if slot_delay is None else params[c, _IDX[ONSET_COLUMNS[slot_delay]]]
            later = (t_win >= start)[..., None]
            measured[c][..., sensor_cols] = np.where(later, shifted, meas_grid[k_idx][..., sensor_cols])
    measured = measured.reshape(N, n_steps + 1, -1)

    # --- initial states from the (shifted) recording, or its reconstruction when given; the
    # recording's own sensor offsets taken out (the true attitude and rates start the window)
    m0 = measured[:, 0, :].copy()
    if flight.init_state is not None:
        init = flight.init_state[starts]  # (W, 9)
        m0[:, 0:6] = np.tile(init[:, 0:6], (C, 1))
        m0[:, 7:10] = np.tile(init[:, 6:9], (C, 1))
    bias = P[:, [_IDX[c] for c in SENSOR_BIAS_COLUMNS]]  # (N, 5): phi, theta, p, q, r
    has_bias = bool(np.any(bias != 0.0))
    if has_bias:
        m0[:, 0:2] -= bias[:, 0:2]
        m0[:, 3:6] -= bias[:, 2:5]
    phi0, theta0, psi0 = m0[:, 0], m0[:, 1], m0[:, 2]
    quat0 = quaternion_from_euler(phi0, theta0, psi0)
    R0 = R_ned_b_from_quaternion(quat0)
    v_ned0 = m0[:, 7:10]
    v_b0 = np.einsum("nji,nj->ni", R0, v_ned0)
    x = np.zeros((N, 13))
    x[:, 3:6] = v_b0
    x[:, 6:10] = quat0
    x[:, 10:13] = m0[:, 3:6]

    # --- the actuator chain of companiond.model.effects over each window's commands. The
    # logged commands are held between samples (ArduPlane writes its outputs once per loop):
    # the sub-step command is the mean of that staircase over the sub-step (exact, from its
    # piecewise-linear running integral). The chain starts a warm-up before the window so
    # that its delay and lag hold the recorded command history at the window's start.
    effects = effects_of_params(P, airframe, onset_slot)
    # The chain only reads the actuator columns (and the onsets): candidates that share them
    # share their deflections, which are computed once per distinct set (a screening batch
    # has a few distinct actuators among hundreds of candidates). Each set's chain runs its
    # own warm-up (warmup_steps), so a candidate's deflections depend on its parameters
    # only, not on what else shares the batch.
    act_rows, act_first, act_inv = np.unique(params[:, _ACTUATOR_COLUMNS], axis=0, return_index=True,
                                             return_inverse=True)
    act_inv = np.asarray(act_inv).reshape(-1)
    U = act_rows.shape[0]
    pre_u = np.array([warmup_steps(max(float(np.max(params[i, _TAU_COLUMNS])), 0.0),
                                   max(float(np.max(params[i, _DELAY_COLUMNS])), 0.0), h)
                      for i in act_first])
    n_pre = int(pre_u.max())
    n_sub = n_steps * substeps + 1
    t_cmd = t_win[:, :1] + h * np.arange(-n_pre, n_sub)[None, :]  # (W, n_pre + n_sub)
    cmd_w = np.empty((W, n_pre + n_sub, 4))
    if flight.input_hold:
        t_edges = np.concatenate([t, [t[-1] + dt]])
    for j in range(4):
        if flight.input_hold:
            cum = np.concatenate([[0.0], np.cumsum(flight.delta_cmd[:, j] * dt)])
            cmd_w[:, :, j] = (np.interp(t_cmd + h, t_edges, cum) - np.interp(t_cmd, t_edges, cum)) / h
        else:  # a slow log samples a faster command: interpolate at mid-step
            cmd_w[:, :, j] = np.interp(t_cmd + 0.5 * h, t, flight.delta_cmd[:, j])
    if flight.input_hold:  # before the first sample the command is the first command
        first = t_cmd < t[0]
        cmd_w[first] = flight.delta_cmd[0]
    d_u = np.empty((n_sub, U, W, 4))
    for n_pre_g in np.unique(pre_u):
        g = np.flatnonzero(pre_u == n_pre_g)
        cmd_g = cmd_w[:, n_pre - n_pre_g :]  # (W, n_pre_g + n_sub, 4)
        act_effects = [e for e in effects_of_params(np.repeat(params[act_first[g]], W, axis=0), airframe,
                                                    onset_slot)
                       if e.name in ACTUATOR_EFFECTS]
        if not act_effects:  # an ideal actuator: the deflection is the command
            d_u[:, g] = np.swapaxes(cmd_g[:, n_pre_g:], 0, 1)[:, None]
            continue
        G = g.size
        cmd_seq = np.broadcast_to(cmd_g[None], (G, *cmd_g.shape)).reshape(G * W, *cmd_g.shape[1:])
        t0_chain = np.tile(t_win[:, 0], G) - n_pre_g * h
        resp = actuator_response(np.swapaxes(cmd_seq, 0, 1), act_effects, h, t0_chain)[n_pre_g:]
        d_u[:, g] = np.asarray(resp, float).reshape(n_sub, G, W, 4)
    delta_true = d_u[:, act_inv].reshape(n_sub, N, 4)
    delta_true = np.ascontiguousarray(delta_true, float)  # (n_sub, N, 4)
    delta_true[..., 3] = np.clip(delta_true[..., 3], 0.0, 1.0)

    # --- the gusts reconstructed from the recording, scaled per candidate (body axes)
    gust_scale = P[:, _IDX["gust_scale"]]
    gust_sub = None
    if flight.gust_b is not None and np.any(gust_scale != 0.0):
        t_sub = t_win[:, :1] + h * np.arange(n_sub)[None, :]  # (W, n_sub)
        g_w = _interp_columns(t_sub, t, np.nan_to_num(flight.gust_b))  # (W, n_sub, 3)
        gust_sub = np.swapaxes(np.tile(g_w, (C, 1, 1)), 0, 1) * gust_scale[None, :, None]  # (n_sub, N, 3)

    onset_cols = [_IDX[c] for c in ONSET_COLUMNS]
    has_onset = bool(np.any(np.isfinite(P[:, onset_cols])))

    def at(tk):
        """Airframe, wind, thrust scale and pitot gain of every candidate at ``tk``."""
        af_b = airframe_with_effects(airframe, effects, tk)
        af_b = _with_increments(af_b, P, onset_slot, tk)
        wind = np.broadcast_to(steady_wind_of(effects, tk), (N, 3))
        return af_b, wind, thrust_scale_of(effects, tk), airspeed_sensor_gain_of(effects, tk)

    def gust_at(k, tk):
        if gust_sub is None:
            return 0.0
        if not has_onset:
            return gust_sub[k]
        return gust_sub[k] * _active(P, "gust_scale", onset_slot, tk)[:, None]

    out = np.empty((N, n_steps + 1, len(OUTPUT_CHANNELS)))
    if not has_onset:
        airframe_b, wind, thrust, pitot = at(math.inf)

    def outputs(x, airframe_b, delta_eff, wind, gust, thrust, pitot):
        phi, th, psi = euler_from_quaternion(x[:, 6:10])
        R = R_ned_b_from_quaternion(x[:, 6:10])
        v_ned = np.einsum("nij,nj->ni", R, x[:, 3:6])
        wind_b = np.einsum("nji,nj->ni", R, wind) + gust
        Va = np.linalg.norm(x[:, 3:6] - wind_b, axis=1)
        if with_accel:
            force_b, _ = forces_moments(x, delta_eff, airframe_b, wind, gust, thrust)
            acc = _specific_force(force_b, x, airframe_b)
        else:
            acc = np.full((x.shape[0], 3), np.nan)
        return np.column_stack([phi, th, psi, x[:, 10:13], pitot * Va, v_ned, acc])

    # Without the accelerometers the outputs need only the state, wind, gust and pitot gain
    # of each grid step: kept, and computed for every step at once after the integration
    # (one batch of elementwise functions instead of one per step).
    kept = []
    for k in range(n_sub):
        tk = t_all[:, 0] + h * k
        if has_onset:
            airframe_b, wind, thrust, pitot = at(tk)
        gust = gust_at(k, tk)
        d_eff = delta_true[k]
        if k % substeps == 0:
            if with_accel:
                out[:, k // substeps, :] = outputs(x, airframe_b, d_eff, wind, gust, thrust, pitot)
            else:
                kept.append((x, wind, gust, pitot))
        if k == n_sub - 1:
            break
        x = rk4_step(x, d_eff, h, airframe_b, wind, gust, thrust)
    if kept:
        def steps(i, shape):  # (N * steps, *shape), candidate-major like ``out``
            return np.stack([np.broadcast_to(np.asarray(s[i], float), (N, *shape)) for s in kept],
                            axis=1).reshape(N * len(kept), *shape)

        out[:] = outputs(steps(0, (13,)), None, None, steps(1, (3,)), steps(2, (3,)), None,
                         steps(3, ())).reshape(out.shape)
    out[..., 2] = measured[:, :1, 2] + _wrap(out[..., 2] - measured[:, :1, 2])
    if has_bias:  # the sensors report the true attitude and rates plus their offsets
        out[..., 0:2] += bias[:, None, 0:2]
        out[..., 3:6] += bias[:, None, 2:5]
    if flight.airspeed_lag_s > 0.0:
        # the airspeed stream's own filter (AP_Airspeed): the sensor reports the lagged
        # airspeed; its state at the window start is the recorded (filtered) reading
        iv = OUTPUT_CHANNELS.index("Va")
        out[..., iv] = first_order_lag(out[..., iv], dt, flight.airspeed_lag_s, measured[:, 0, iv])
    shape = (C, W, n_steps + 1, len(OUTPUT_CHANNELS))
    return out.reshape(shape), measured.reshape(shape)


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


# --- windows of one flight -------------------------------------------------------------------

#: Channels compared (contracts/diagnose.md: at least p q r phi theta Va, plus velocities).
FIT_CHANNELS = ("p", "q", "r", "phi", "theta", "Va", "vn", "ve", "vd")
#: Lowest weight scale per channel [SI]: a perfect sensor still has quantisation, and a nearly
#: noise-free simulator (SITL: 1e-14 m/s on its velocities) is weighed as a good real autopilot.
SCALE_FLOOR = {"p": 0.003, "q": 0.003, "r": 0.003, "phi": 0.002, "theta": 0.002, "psi": 0.002,
               "Va": 0.1, "vn": 0.05, "ve": 0.05, "vd": 0.05}
#: Window length [s]: long enough for the short period and a roll response, short enough that
#: the open-loop simulation of a closed-loop flight does not drift away.
WINDOW_S = 3.0
#: Weighted residual given to a sample whose simulation diverged (a bad fit, not a gap).
DIVERGED = 1e4
#: Windows that start less than this apart in one airborne stretch count as neighbours [s]:
#: the length scale of low-altitude gusts over a small UAV's speed is a few seconds.
FOLLOW_S = 10.0
#: Aircraft (candidates x windows) flown per batch; measured on a 5-minute 50 Hz recording:
#: 1500 integrates ~1/3 faster per aircraft than batches of 10 000.
BATCH_AIRCRAFT = 1500


@dataclass(frozen=True)
class Windows:
    """A flight and an airframe cut into windows for output-error fits.

    Attributes
    ----------
    flight : the recording.
    airframe : the nominal airframe every parameter vector is applied to.
    starts : ``(W,)`` grid indices of the window starts.
    n_steps : grid steps per window.
    substeps : RK4 steps per grid step (slow logs).
    channels : compared channels (of :data:`FIT_CHANNELS`).
    scale : ``(m,)`` weight of each channel [its SI unit]: the noise level, never below
        :data:`SCALE_FLOOR`, plus the input uncertainty of a slow servo log.
    """

    flight: Flight
    airframe: Airframe
    starts: np.ndarray
    n_steps: int
    substeps: int
    channels: tuple[str, ...]
    scale: np.ndarray
    #: the last few single-model simulations (a document asks for the same models' fits,
    #: costs and residuals several times) and the count of aircraft flown
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def ch_idx(self) -> list[int]:
        return [OUTPUT_CHANNELS.index(c) for c in self.channels]

    @property
    def evals(self) -> int:
        """Candidate models flown so far (each over every window it was asked for)."""
        return int(self._memo.get("evals", 0))

    @property
    def window_times(self) -> np.ndarray:
        return self.flight.time_s[self.starts]

    @property
    def window_s(self) -> float:
        return self.n_steps * self.flight.arrays.dt

    @property
    def follows(self) -> np.ndarray:
        """:func:`follows_of` these windows."""
        return follows_of(self.flight, self.starts)

    def simulate(self, params: np.ndarray, starts: np.ndarray | None = None, onset_slot=None):
        """:func:`simulate_windows` of ``params`` ``(C, len(PARAM_NAMES))`` on these windows
        (or on ``starts``): ``(predicted, measured)``, each ``(C, W, n_steps + 1, 13)``.
        ``onset_slot``: column -> onset slot (:func:`simulate_windows`)."""
        params = np.atleast_2d(np.asarray(params, float))
        slots = None if onset_slot is None else tuple(sorted(onset_slot.items()))
        key = (params.tobytes(), slots) if starts is None and params.shape[0] == 1 else None
        memo = self._memo
        if key is not None and key in memo:
            return memo[key]
        starts = self.starts if starts is None else starts
        memo["evals"] = memo.get("evals", 0) + int(params.shape[0])
        out = simulate_windows(self.flight.arrays, starts, self.n_steps, self.airframe, params,
                               self.substeps, onset_slot=onset_slot)
        if key is not None:
            for a in out:
                a.flags.writeable = False
            cached = [k for k in memo if k != "evals"]
            if len(cached) >= 4:
                memo.pop(cached[0])
            memo[key] = out
        return out

    def residuals(self, params: np.ndarray, starts: np.ndarray | None = None,
                  onset_slot=None) -> np.ndarray:
        """Weighted residuals ``(C, W, n_steps, m)``, predicted minus measured over the
        channel's scale (the initial sample, fixed, left out; a missing sample 0).

        The candidates are flown in batches of about :data:`BATCH_AIRCRAFT` aircraft
        (candidates x windows): a batch that fits the processor's caches integrates faster
        per aircraft than one huge batch. Every window is simulated on its own, so the
        split does not change the result.
        """
        params = np.atleast_2d(np.asarray(params, float))
        W = (self.starts if starts is None else np.asarray(starts)).size
        C = params.shape[0]
        ci = self.ch_idx
        out = np.empty((C, W, self.n_steps, len(ci)))
        per = max(1, BATCH_AIRCRAFT // max(W, 1))
        inv_scale = 1.0 / self.scale
        with np.errstate(all="ignore"):
            for c0 in range(0, C, per):
                pred, meas = self.simulate(params[c0 : c0 + per], starts, onset_slot)
                p = pred[:, :, 1:][..., ci]
                m = meas[:, :, 1:][..., ci]
                e = out[c0 : c0 + per]
                np.subtract(p, m, out=e)
                e *= inv_scale
                bad = ~np.isfinite(p)  # a diverged candidate is a bad fit, not a missing sample
                if bad.any():
                    e[bad] = DIVERGED
                missing = ~np.isfinite(m)
                if missing.any():
                    e[missing] = 0.0
                np.clip(e, -DIVERGED, DIVERGED, out=e)
        return out


def follows_of(flight: Flight, starts: np.ndarray) -> np.ndarray:
    """``(W,)`` True where the window at ``starts[w]`` follows the one before it within one
    airborne stretch, less than :data:`FOLLOW_S` later (a disturbance can outlast both)."""
    out = np.zeros(len(starts), bool)
    air = flight.airborne
    t = flight.time_s
    for w in range(1, len(starts)):
        a, b = int(starts[w - 1]), int(starts[w])
        out[w] = bool(t[b] - t[a] <= FOLLOW_S and np.all(air[a : b + 1]))
    return out


def cut_windows(flight: Flight, airframe: Airframe, window_s: float = WINDOW_S,
                max_windows: int | None = None) -> Windows:
    """Cut the airborne segments of ``flight`` into windows and fix the channel weights.

    Windows are laid end to end inside airborne stretches; beyond ``max_windows`` an evenly
    spread subset is kept. A servo log slower than the autopilot's loop does not say what
    the command did between its samples: the two reconstructions (interpolated and held) give
    two simulations, and their difference, the input uncertainty, joins each channel's weight.

    Raises
    ------
    RecordingUnusable : no airborne stretch of one window.
    """
    dt = flight.arrays.dt
    n = max(5, round(window_s / dt))
    air = flight.airborne
    starts = []
    k = 0
    while k + n < air.size:
        if np.all(air[k : k + n + 1]):
            starts.append(k)
            k += n
        else:
            k += 1
    if not starts:
        raise RecordingUnusable(f"{flight.path}: no airborne stretch of {window_s:.0f} s to compare")
    starts = np.asarray(starts)
    if max_windows and starts.size > max_windows:
        pick = np.linspace(0, starts.size - 1, max_windows).round().astype(int)
        starts = starts[np.unique(pick)]
    channels = tuple(c for c in FIT_CHANNELS if c in flight.channels)
    scale = np.array([max(flight.noise.get(c, 0.0) or 0.0, SCALE_FLOOR[c]) for c in channels])
    substeps = max(1, math.ceil(dt / 0.02 - 1e-9))
    windows = Windows(flight, airframe, starts, n, substeps, channels, scale)
    if not flight.arrays.input_hold:
        nominal = nominal_params(airframe)[None]
        with np.errstate(all="ignore"):
            a, _ = windows.simulate(nominal)
            held = dataclasses.replace(windows, flight=dataclasses.replace(
                flight, arrays=dataclasses.replace(flight.arrays, input_hold=True)))
            b, _ = held.simulate(nominal)
        ci = windows.ch_idx
        d = np.nan_to_num(a[0, :, 1:, ci] - b[0, :, 1:, ci])
        extra = np.sqrt(np.mean(d.reshape(-1, len(ci)) ** 2, axis=0))
        # 3x: both reconstructions are guesses of one unknown
        windows = dataclasses.replace(windows, scale=np.sqrt(scale**2 + (3.0 * extra) ** 2))
    return windows


def fit_metrics(windows: Windows, params: np.ndarray, onset_slot=None) -> tuple[dict, float, np.ndarray]:
    """Per-channel R^2, NRMSE and Theil's U of one model; the score; the raw residuals.

    ``score`` is the mean over channels of ``max(R^2, 0)``, R^2 = 1 - SSE/SST over the
    compared window samples (SST about the recorded mean), so 1 is a perfect fit. The raw
    residuals are ``(W, n_steps, 13)`` predicted minus measured [SI].
    """
    with np.errstate(all="ignore"):
        pred, meas = windows.simulate(np.atleast_2d(params), onset_slot=onset_slot)
    fit = {}
    r2s = []
    raw = pred[0, :, 1:, :] - meas[0, :, 1:, :]
    for c in windows.channels:
        j = OUTPUT_CHANNELS.index(c)
        y = meas[0, :, 1:, j].ravel()
        yh = pred[0, :, 1:, j].ravel()
        ok = np.isfinite(y) & np.isfinite(yh)
        y, yh = y[ok], yh[ok]
        e = yh - y
        sst = float(np.sum((y - y.mean()) ** 2)) or 1e-12
        r2 = 1.0 - float(np.sum(e**2)) / sst
        nrmse = float(np.sqrt(np.mean(e**2)) / (np.std(y) or 1e-12))
        theil = float(np.sqrt(np.mean(e**2)) / (np.sqrt(np.mean(y**2)) + np.sqrt(np.mean(yh**2)) or 1e-12))
        fit[c] = {"r2": round(r2, 4), "nrmse": round(nrmse, 4), "theil": round(theil, 4)}
        r2s.append(max(r2, 0.0))
    return fit, float(np.mean(r2s)), raw


def effective_tau(r: np.ndarray) -> float:
    """Integrated autocorrelation time [samples] of residuals ``(W, n, m)`` (>= 1): the median
    over channels of ``1 + 2 sum rho(k)`` up to the first lag where ``rho`` drops below 0.05."""
    taus = []
    for j in range(r.shape[2]):
        x = r[:, :, j]
        x = x - x.mean(axis=1, keepdims=True)
        v = np.mean(x * x)
        if v <= 0:
            continue
        tau = 1.0
        for lag in range(1, min(r.shape[1] - 1, 200)):
            rho = np.mean(x[:, lag:] * x[:, :-lag]) / v
            if rho < 0.05:
                break
            tau += 2.0 * rho
        taus.append(tau)
    return float(np.median(taus)) if taus else 1.0
