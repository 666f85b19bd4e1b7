"""Equation error: the airframe's coefficients regressed on the forces and moments the
recording shows (Klein & Morelli, *Aircraft System Identification*, AIAA 2006, ch. 5-6).

Theory of operation
-------------------
**1. Equation error with consistently filtered signals.** At every airborne sample the
forces and moments the aircraft felt are reconstructed from the recording,

    F_b = m a_meas                           (accelerometer: aerodynamic force + thrust)
    M_b = J omega_dot + omega x (J omega)    (gyros; Jxz coupling included)

and regressed, in *dimensional* form, on the model's own terms (dynamics.md), for instance
``M_y = qbar S c (C_m_0 + C_m_alpha alpha + C_m_q c q / 2Va + C_m_delta_e delta_e)``.
Every signal of the regression - the targets and every regressor product such as
``qbar S b beta`` - goes through the *same* zero-phase low-pass filter ``F`` (fourth-order
Butterworth, ``sosfiltfilt``, cut-off ``FILTER_HZ``), and ``omega_dot`` is the derivative of
the filtered rates (``F`` commutes with d/dt). The equation therefore stays exact under the
filter while the noise above the cut-off is removed; differentiating raw gyros (or
smoothing the target and the regressors differently) biases every slope. The
held servo commands act over the interval that follows each sample: the command regressor
at a sample is the staircase's band-limited value there (the box average centred half a
step earlier, to second order). Air-relative velocity is
the ground velocity minus the data's own wind evidence, rotated into body axes, then
reconstructed with the accelerometers and gyros (a Rauch-Tung-Striebel smoother of the
body-axis kinematics, :func:`_smooth_air_velocity`): GPS velocity rotated by a noisy
attitude carries 2-3 mrad of noise on alpha and beta, as much as a closed-loop flight's
sideslip, which would bias every beta derivative towards zero (errors in variables).

Collinearity (closed loop: the roll-rate loop keeps ``p`` proportional to ``delta_a``, a yaw
damper ``delta_r`` to ``r``) is diagnosed per equation with variance inflation factors and
the parameter uncertainties; a coefficient whose estimate is not resolved (relative
standard error above ``MAX_REL_SIGMA`` of its size) or is collinear (VIF above ``MAX_VIF``)
is held at the template's value and the equation refitted without it;
:attr:`~companiond.identify.result.Identified.held` says which and why.

Equation-error uncertainties are Cramér-Rao bounds corrected for coloured residuals
(Morelli & Klein, "Determining the accuracy of maximum likelihood parameter estimates with
colored residuals", NASA CR-194893, 1994): ``Cov = (X^T X)^-1 [sum_k R_ee(k) sum_i x_i
x_{i-k}^T] (X^T X)^-1`` with the residual autocorrelation ``R_ee`` (the filtered residual
is coloured; ``s^2 (X^T X)^-1`` would be several times too small).

**1b. Axial force** (:func:`axial_fit`). The accelerometer's x axis measures thrust
minus drag: when the template's propeller and drag polar miss it by more than
``AXIAL_MISFIT`` of the weight, the thrust level, its fall with airspeed and the drag polar
(``C_D_p`` >= 0, ``e``) are fitted to it by robust nonlinear least squares, keeping the
template's motor (shaft speed, torque). Without this step a template propeller of another
aircraft let the output error trade an impossible thrust against a negative drag
(ArduPlane SITL, Aerosonde template: thrust -40..-130 N at every throttle, C_D_p -0.53).

**1b'. Asymmetric throws** (:func:`throw_asymmetry`). A surface whose deflection per
microsecond differs on the two sides of its trim (a differential aileron; JSBSim's c172p:
aileron +15/-20 deg, elevator +23/-28 deg behind symmetric servo endpoints) deflects
``delta (1 + a sign(delta))``; its dominant equation regressed on ``|delta|`` as well gives
``a`` (with ``alpha^2`` and ``|beta|`` alongside, the symmetric nonlinearities a ``|delta|``
slope could stand in for). When resolved, and when the remapped airframe flies the
identification windows better than the symmetric one (ArduPlane SITL's elevator gave
a = -0.43 that way on symmetric servos, and flew worse: 588x -> 703x the noise, refused),
the servo endpoints and the throw of the airframe are moved to match
(:func:`with_throw_asymmetry`: the same PWM then gives the true deflection, in the
identification and in every diagnosis that reads the airframe's servo map), and the equation
error is run again on the remapped deflections. Only for logs whose servo map is the
airframe's: a log's own SERVOn_* parameters would override the identified endpoints.

**1c. Steady wind only** (:func:`steady_wind_mask`). Samples where the airspeed and the
ground velocity disagree with one steady wind (a wind gradient in the climb-out, a gust) are
left out of both steps: their alpha, beta and qbar are wrong by what the wind is off.

Pure numpy/scipy on a :class:`~companiond.identify.data.Flight`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize
from scipy.ndimage import binary_dilation, uniform_filter1d
from scipy.signal import butter, savgol_filter, sosfiltfilt

from companiond.core.constants import GRAVITY
from companiond.core.frames import R_ned_b_from_euler
from companiond.identify.coefficients import MAX_REL_SIGMA, SIGN, apply_changes, scale_of
from companiond.identify.data import Flight, RecordingUnusable
from companiond.identify.wind import steady_wind_ned, wind_evidence
from companiond.model.airframe import Airframe
from companiond.model.dynamics import propeller_thrust_torque
from companiond.model.servos import BOOK_SIGN, THROW_KEY

__all__ = ["EQUATIONS", "FILTER_HZ", "axial_fit", "colored_covariance", "equation_error",
           "equation_error_data", "reconstructed_state", "steady_wind_mask", "throw_asymmetry",
           "vocabulary_data"]

#: Equation -> (coefficient, regressor) terms of the model (dynamics.md).
EQUATIONS = {
    "C_m": (("C_m_0", "1"), ("C_m_alpha", "alpha"), ("C_m_q", "qh"), ("C_m_delta_e", "de")),
    "C_ell": (("C_ell_0", "1"), ("C_ell_beta", "beta"), ("C_ell_p", "ph"), ("C_ell_r", "rh"),
              ("C_ell_delta_a", "da"), ("C_ell_delta_r", "dr")),
    "C_n": (("C_n_0", "1"), ("C_n_beta", "beta"), ("C_n_p", "ph"), ("C_n_r", "rh"),
            ("C_n_delta_a", "da"), ("C_n_delta_r", "dr")),
    "C_Y": (("C_Y_0", "1"), ("C_Y_beta", "beta"), ("C_Y_delta_a", "da"), ("C_Y_delta_r", "dr")),
    "C_L": (("C_L_0", "1"), ("C_L_alpha", "alpha"), ("C_L_q", "qh"), ("C_L_delta_e", "de")),
}
#: Least spread of a regressor for its coefficient to be tried [rad or -].
#: (A floor against regressors that are noise only; whether an excited term is resolved is
#: the uncertainty's business: qh = c q / 2Va is 4e-4 for a pitch rate of 0.1 rad/s.)
_MIN_SPREAD = {"alpha": 0.002, "beta": 0.001, "qh": 0.0001, "ph": 0.0005, "rh": 0.0002,
               "de": 0.002, "da": 0.002, "dr": 0.002, "1": 0.0}
#: Zero-phase low-pass cut-off of the equation-error signals [Hz] (capped by the data rate).
FILTER_HZ = 5.0
#: A coefficient is held at the template's value when its standard error exceeds
#: coefficients.MAX_REL_SIGMA of its size, or when its regressor's variance inflation factor
#: exceeds this (Belsley, Kuh & Welsch; Klein & Morelli 5.4: VIF > 10 is harmful collinearity;
#: closed loop makes 20-30 common and harmless when the uncertainty is small, so the
#: uncertainty decides below this).
MAX_VIF = 40.0




def segments(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """``[start, stop)`` runs of True in ``mask`` at least ``min_len`` long."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= min_len]


def _derivative(y: np.ndarray, dt: float) -> np.ndarray:
    """Fourth-order central difference along axis 0 (second order at the ends)."""
    out = np.gradient(y, dt, axis=0)
    if y.shape[0] >= 5:
        out[2:-2] = (-y[4:] + 8 * y[3:-1] - 8 * y[1:-3] + y[:-4]) / (12 * dt)
    return out


def _smooth_air_velocity(y: np.ndarray, acc: np.ndarray, omega: np.ndarray, g_b: np.ndarray, dt: float,
                         r_var: np.ndarray, q_var: float) -> np.ndarray:
    """Flight-path reconstruction of the air-relative body velocity (Rauch-Tung-Striebel).

    States ``[u, v, w, b_ax, b_ay, b_az]`` (air-relative velocity, accelerometer bias) with
    the kinematics ``v' = (a_meas - b_a) + g_b - omega x v`` (a steady wind leaves it
    unchanged), measured by ``y = R_ned_b^T (v_ned - w_ned)``. GPS velocity rotated by a
    noisy attitude carries ~2-3 mrad of noise on alpha and beta, the size of a well-flown
    flight's sideslip: as regressors they would bias every beta derivative towards zero
    (errors in variables). The accelerometers and gyros know the fast part much better.

    Parameters
    ----------
    y, acc, omega, g_b : ``(N, 3)`` [m/s, m/s^2, rad/s, m/s^2].
    r_var : ``(3,)`` measurement noise variance [m^2/s^2]; q_var : velocity process noise
        variance per step [m^2/s^2].
    """
    N = y.shape[0]
    Q = np.diag([q_var] * 3 + [1e-8 * dt] * 3)
    Rm = np.diag(r_var)
    # the transition of each step, all at once: F_k = I + dt [[-[omega_{k-1} x], -I], [0, 0]]
    F_all = np.broadcast_to(np.eye(6), (N, 6, 6)).copy()
    w_ = omega[:-1]
    F_all[1:, 0, 1], F_all[1:, 0, 2] = dt * w_[:, 2], -dt * w_[:, 1]
    F_all[1:, 1, 0], F_all[1:, 1, 2] = -dt * w_[:, 2], dt * w_[:, 0]
    F_all[1:, 2, 0], F_all[1:, 2, 1] = dt * w_[:, 1], -dt * w_[:, 0]
    F_all[1:, 0:3, 3:6] = -dt * np.eye(3)
    drive = dt * (acc[:-1] + g_b[:-1])  # (N - 1, 3)
    x = np.zeros((N, 6))
    P = np.zeros((N, 6, 6))
    xp_all = np.zeros((N, 6))
    Pp_all = np.zeros((N, 6, 6))
    xk = np.concatenate([y[0], np.zeros(3)])
    Pk = np.diag(list(r_var) + [0.05**2] * 3)
    for k in range(N):
        if k > 0:
            F = F_all[k]
            xk = F @ xk
            xk[:3] += drive[k - 1]
            Pk = F @ Pk @ F.T + Q
        xp_all[k], Pp_all[k] = xk, Pk
        K = np.linalg.solve(Pk[:3, :3] + Rm, Pk[:3, :]).T  # (6, 3)
        xk = xk + K @ (y[k] - xk[:3])
        Pk = Pk - K @ Pk[:3, :]
        x[k], P[k] = xk, Pk
    # the smoother's gains C_k = P_k F_{k+1}^T Pp_{k+1}^-1 need only the forward pass: one
    # batched solve; the backward sweep is then one small product a step
    if N > 1:
        C = np.swapaxes(np.linalg.solve(np.swapaxes(Pp_all[1:], 1, 2),
                                        np.swapaxes(P[:-1] @ np.swapaxes(F_all[1:], 1, 2), 1, 2)),
                        1, 2)
    xs = x.copy()
    for k in range(N - 2, -1, -1):
        xs[k] = x[k] + C[k] @ (xs[k + 1] - xp_all[k + 1])
    return xs[:, :3]


def _ee_signals(flight: Flight, airframe: Airframe, wind_ned=None) -> dict:
    """Filtered dimensional targets and regressors of the airborne part of ``flight``.

    Returns a dict with per-equation ``target`` arrays [N or N m], regressor arrays
    ``X[eq][reg]`` (the regressor times ``qbar S`` (x ``b`` or ``c``)), the filtered
    non-dimensional regressors and ``qbar_S`` for reporting, and the sample count.
    """
    a = flight.arrays
    dt = a.dt
    fs = 1.0 / dt
    wind_ned = steady_wind_ned(flight) if wind_ned is None else np.asarray(wind_ned, float)
    fc = min(FILTER_HZ, 0.3 * fs, 0.45 * max(slow_rate_hz(flight), 1.0))  # below the slowest Nyquist
    sos = butter(4, fc / (0.5 * fs), output="sos")
    edge = max(3, math.ceil(1.5 / fc / dt))  # filter transients at segment ends
    ok = flight.airborne & np.all(np.isfinite(a.accel_b), axis=1) & np.all(np.isfinite(a.euler), axis=1)
    segs = segments(ok, 2 * edge + max(10, int(1.0 / dt)))

    s_att, s_vel, s_acc, s_gyr, va_typ = noise_levels(flight)
    r_var = np.full(3, s_vel**2 + (va_typ * s_att) ** 2)
    q_var = (s_acc**2 + (GRAVITY * s_att) ** 2 + (va_typ * s_gyr) ** 2) * dt**2
    smooth = slow_rate_hz(flight) >= 8.0  # the kinematics need fast attitude and IMU streams
    M_ = airframe.mass
    G = airframe.geometry
    rho = airframe.environment.rho
    J = np.array([[M_.Jx, 0, -M_.Jxz], [0, M_.Jy, 0], [-M_.Jxz, 0, M_.Jz]], float)
    d_all = a.delta_cmd
    if a.input_hold:  # the held command acts over the step after its sample
        # The continuous input is a staircase: its band-limited value at sample i is the box
        # average of width dt centred half a step earlier; (-1, 13, 13, -1) / 24 over samples
        # i-2..i+1 matches that box's response to second order (sinc = 1 - x^2/24).
        dp = np.pad(d_all, ((2, 1), (0, 0)), mode="edge")
        d_mid = (-dp[:-3] + 13 * dp[1:-2] + 13 * dp[2:-1] - dp[3:]) / 24.0
    else:
        d_mid = d_all
    keys = ("1", "alpha", "beta", "qh", "ph", "rh", "de", "da", "dr")
    out_t: dict[str, list] = {k: [] for k in EQUATIONS}
    out_x: dict[str, dict[str, list]] = {e: {r: [] for _, r in terms} for e, terms in EQUATIONS.items()}
    out_nd: dict[str, list] = {k: [] for k in (*keys, "Va", "qbar_S", "t")}
    for s0, s1 in segs:
        sl = slice(s0, s1)
        phi, th, psi = a.euler[sl].T
        R = R_ned_b_from_euler(phi, th, psi)
        wind_sl = wind_ned[sl] if wind_ned.ndim == 2 else wind_ned[None, :]  # a wind per sample, or one
        v_air_b = np.einsum("kji,kj->ki", R, a.v_ned[sl] - wind_sl)
        if smooth:
            g_b = np.einsum("kji,j->ki", R, np.array([0.0, 0.0, airframe.environment.gravity]))
            v_air_b = _smooth_air_velocity(v_air_b, a.accel_b[sl], a.omega_b[sl], g_b, dt, r_var, q_var)
        Va = np.maximum(np.linalg.norm(v_air_b, axis=1), 1.0)
        alpha = np.arctan2(v_air_b[:, 2], v_air_b[:, 0])
        beta = np.arcsin(np.clip(v_air_b[:, 1] / Va, -1, 1))
        omega = a.omega_b[sl]
        d = d_mid[sl]
        qbar = 0.5 * rho * Va**2
        T_p, Q_p = propeller_thrust_torque(Va, np.clip(d[:, 3], 0.0, 1.0), airframe)
        force = M_.mass * a.accel_b[sl]
        f_ax = force[:, 0] - T_p
        raw = {
            "Mx": np.cross(omega, omega @ J.T)[:, 0] + Q_p,
            "My": np.cross(omega, omega @ J.T)[:, 1],
            "Mz": np.cross(omega, omega @ J.T)[:, 2],
            "Fy": force[:, 1],
            "L": np.sin(alpha) * f_ax - np.cos(alpha) * force[:, 2],
            "qS": qbar * G.S_wing,
            "1": np.ones_like(Va), "alpha": alpha, "beta": beta,
            # qbar * (c q / 2 Va) = rho Va c q / 4: computed so, without dividing by a noisy Va
            "qS_qh": 0.25 * rho * Va * G.c * omega[:, 1] * G.S_wing,
            "qS_ph": 0.25 * rho * Va * G.b * omega[:, 0] * G.S_wing,
            "qS_rh": 0.25 * rho * Va * G.b * omega[:, 2] * G.S_wing,
            "de": d[:, 0], "da": d[:, 1], "dr": d[:, 2], "Va": Va,
            "abs_de": np.abs(d[:, 0]), "abs_da": np.abs(d[:, 1]), "abs_dr": np.abs(d[:, 2]),
            "alpha2": alpha**2, "beta_abs": np.abs(beta),
            "Fx": force[:, 0], "thr": np.clip(d[:, 3], 0.0, 1.0),
            "D": -(np.cos(alpha) * f_ax + np.sin(alpha) * force[:, 2]), "T": T_p,
        }
        for k in ("alpha", "beta", "de", "da", "dr", "abs_de", "abs_da", "abs_dr", "alpha2", "beta_abs"):
            raw[f"qS_{k}"] = raw["qS"] * raw[k]
        Jw_f = sosfiltfilt(sos, omega @ J.T, axis=0)
        filt = {k: sosfiltfilt(sos, v) for k, v in raw.items()}
        Jw_dot = _derivative(Jw_f, dt)
        target = {"C_m": Jw_dot[:, 1] + filt["My"], "C_ell": Jw_dot[:, 0] + filt["Mx"],
                  "C_n": Jw_dot[:, 2] + filt["Mz"], "C_Y": filt["Fy"], "C_L": filt["L"]}
        inner = slice(edge, (s1 - s0) - edge)
        ref = {"C_m": G.c, "C_ell": G.b, "C_n": G.b, "C_Y": 1.0, "C_L": 1.0}
        for eq, terms in EQUATIONS.items():
            out_t[eq].append(target[eq][inner])
            for _, reg in terms:
                col = filt["qS"] if reg == "1" else filt[f"qS_{reg}"]
                out_x[eq][reg].append(ref[eq] * col[inner])
        for eq, terms in EQUATIONS.items():  # |delta| of the throw-asymmetry test
            for _, reg in terms:
                if reg in _ASYMMETRY:
                    out_x[eq].setdefault(f"abs_{reg}", []).append(ref[eq] * filt[f"qS_abs_{reg}"][inner])
            for reg in _ASYM_CONTROLS.get(eq, ()):
                out_x[eq].setdefault(reg, []).append(ref[eq] * filt[f"qS_{reg}"][inner])
        qS_f = filt["qS"][inner]
        out_nd["qbar_S"].append(qS_f)
        for k in keys:
            src = filt["qS"] if k == "1" else filt[f"qS_{k}"]
            out_nd[k].append(src[inner] / qS_f)
        out_nd["Va"].append(filt["Va"][inner])
        out_nd["t"].append(a.time_s[sl][inner])
        out_nd.setdefault("_F_x", []).append(filt["Fx"][inner])  # m a_x: aerodynamic + thrust [N]
        out_nd.setdefault("thr", []).append(filt["thr"][inner])
        out_nd.setdefault("_C_m", []).append(target["C_m"][inner] / (qS_f * G.c))
        out_nd.setdefault("_C_ell", []).append(target["C_ell"][inner] / (qS_f * G.b))
        out_nd.setdefault("_C_n", []).append(target["C_n"][inner] / (qS_f * G.b))
        out_nd.setdefault("_C_Y", []).append(target["C_Y"][inner] / qS_f)
        out_nd.setdefault("_C_L", []).append(target["C_L"][inner] / qS_f)
        out_nd.setdefault("_C_D", []).append(filt["D"][inner] / qS_f)
        out_nd.setdefault("t_c", []).append(filt["T"][inner] / qS_f)
        # c alpha' / 2 Va from the filtered alpha (the filter commutes with d/dt)
        out_nd.setdefault("alpha_dot_hat", []).append(
            (G.c * _derivative(filt["alpha"], dt) / (2.0 * np.maximum(filt["Va"], 1.0)))[inner])
    cat = lambda v: np.concatenate(v) if v else np.zeros(0)  # noqa: E731
    return {"target": {k: cat(v) for k, v in out_t.items()},
            "X": {e: {r: cat(v) for r, v in regs.items()} for e, regs in out_x.items()},
            "nd": {k: cat(v) for k, v in out_nd.items()},
            "segments": [(s1 - s0 - 2 * edge) for s0, s1 in segs], "filter_hz": fc}


def reconstructed_state(flight: Flight, airframe: Airframe, wind_ned=None) -> np.ndarray | None:
    """``(K, 9)`` ``phi, theta, psi, p, q, r, vn, ve, vd`` with the noise taken out, to start
    simulation windows from (flight-path reconstruction).

    The air-relative velocity is the kinematic smoother's (:func:`_smooth_air_velocity`),
    turned back into ground velocity with the same wind; attitude and rates get a cubic
    Savitzky-Golay fit over 9 samples (their noise, not their transients). Outside the
    airborne segments, and for streams slower than 8 Hz, the recording itself. A window
    started from raw samples carries their noise as an initial-condition error into the
    whole window (3 mrad of sideslip is the size of a closed-loop flight's sideslip).
    """
    a = flight.arrays
    if slow_rate_hz(flight) < 8.0 or not np.all(np.isfinite(a.accel_b[flight.airborne])):
        return None
    wind_ned = steady_wind_ned(flight) if wind_ned is None else np.asarray(wind_ned, float)

    out = np.column_stack([a.euler, a.omega_b, a.v_ned]).astype(float)
    dt = a.dt
    s_att, s_vel, s_acc, s_gyr, va_typ = noise_levels(flight)
    r_var = np.full(3, s_vel**2 + (va_typ * s_att) ** 2)
    q_var = (s_acc**2 + (GRAVITY * s_att) ** 2 + (va_typ * s_gyr) ** 2) * dt**2
    g = np.array([0.0, 0.0, airframe.environment.gravity])
    for s0, s1 in segments(flight.airborne, 12):
        sl = slice(s0, s1)
        att = savgol_filter(a.euler[sl], 9, 3, axis=0)
        out[sl, 0:3] = att
        out[sl, 3:6] = savgol_filter(a.omega_b[sl], 9, 3, axis=0)
        R = R_ned_b_from_euler(*a.euler[sl].T)
        v_air = np.einsum("kji,kj->ki", R, a.v_ned[sl] - wind_ned[None, :])
        g_b = np.einsum("kji,j->ki", R, g)
        v_air = _smooth_air_velocity(v_air, a.accel_b[sl], a.omega_b[sl], g_b, dt, r_var, q_var)
        R_s = R_ned_b_from_euler(*att.T)
        out[sl, 6:9] = np.einsum("kij,kj->ki", R_s, v_air) + wind_ned[None, :]
    return out


def slow_rate_hz(flight: Flight) -> float:
    """The slowest of the streams the reconstruction needs (attitude, body rates) [Hz]: a log
    may carry its rates faster than its attitude (ALFA: attitude at 2.6 Hz)."""
    att = float(flight.extra.get("rates", {}).get("attitude", flight.native_rate_hz) or 0.0)
    return min(flight.native_rate_hz, att) if att > 0 else flight.native_rate_hz


#: Air data and wind triangle must agree within this many robust standard deviations of
#: their (2-s averaged) difference, and within ``STEADY_WIND_MIN_M_S``, for a sample to count
#: as flown in the steady wind the identification assumes.
STEADY_WIND_SIGMAS = 4.0
STEADY_WIND_MIN_M_S = 0.5


def steady_wind_mask(flight: Flight) -> tuple[np.ndarray, float]:
    """Samples where the airspeed agrees with the ground velocity minus one steady wind.

    Identification assumes one steady wind over the flight (the air-relative velocity is
    ``v_ned - w``). Near the ground the wind has a gradient (boundary layer; the ArduPlane
    SITL flight's wind grows as the square root of height up to 60 m, so its climb-out flies
    in half the wind), and gusts break it for a while: there the regressors alpha, beta, and
    qbar are wrong by what the wind is off, and a few seconds of that decided the lift and
    pitch derivatives (measured on the SITL flight, identified on 0-150 s, held-out 150-281 s
    with the identification's wind and pitot gain: 127x -> 86x the noise with the 6 s of
    climb-out this leaves out). Where the pitot is usable, its reading
    (scaled by its median ratio to the triangle) is compared with ``|v_ned - w|``; 2-s runs
    whose difference is beyond ``STEADY_WIND_SIGMAS`` robust sigmas (and 0.5 m/s) are left
    out, with 1 s either side. Without a pitot nothing can be checked: all samples stay.

    Returns the mask and the seconds it excludes.
    """
    a = flight.arrays
    keep = np.ones(flight.airborne.size, bool)
    if not flight.pitot_ok:
        return keep, 0.0
    ev = wind_evidence(flight)
    if ev is None:
        return keep, 0.0
    w = ev.wind_ned
    m = flight.airborne & np.isfinite(a.Va)
    if np.count_nonzero(m) < 100:
        return keep, 0.0
    tri = np.linalg.norm(a.v_ned - np.asarray(w, float)[None, :], axis=1)
    gain = float(np.median(a.Va[m] / np.maximum(tri[m], 1.0)))
    r = np.where(m, np.nan_to_num(a.Va) - gain * tri, 0.0)
    n2 = max(1, round(2.0 / a.dt))
    rs = uniform_filter1d(r, n2)
    cnt = uniform_filter1d(m.astype(float), n2)
    rs = np.where(cnt > 0.5, rs / np.maximum(cnt, 1e-9), 0.0)
    med = float(np.median(rs[m]))
    mad = 1.4826 * float(np.median(np.abs(rs[m] - med)))
    bad = m & (np.abs(rs - med) > max(STEADY_WIND_SIGMAS * mad, STEADY_WIND_MIN_M_S))
    bad = binary_dilation(bad, iterations=max(1, round(1.0 / a.dt)))
    keep = ~bad
    return keep, float(np.count_nonzero(bad & flight.airborne) * a.dt)


def noise_levels(flight: Flight) -> tuple[float, float, float, float, float]:
    """(attitude [rad], velocity [m/s], accelerometer [m/s^2], gyro [rad/s], typical speed)."""
    a = flight.arrays
    nz = flight.noise
    ok = flight.airborne
    va_typ = float(np.nanmedian(np.linalg.norm(a.v_ned[ok], axis=1))) if np.any(ok) else 20.0
    s_att = float(np.nanmax([nz.get("phi", 0.002), nz.get("theta", 0.002), 1e-4]))
    s_vel = float(np.nanmax([nz.get("vn", 0.05), nz.get("vd", 0.05), 0.01]))
    s_acc = float(np.nanmax([nz.get("ax", 0.1), nz.get("ay", 0.1), 0.02]))
    s_gyr = float(np.nanmax([nz.get("p", 0.004), nz.get("r", 0.004), 1e-4]))
    return s_att, s_vel, s_acc, s_gyr, va_typ


def equation_error_data(flight: Flight, airframe: Airframe, wind_ned=None) -> dict[str, np.ndarray]:
    """Per-sample filtered coefficients and regressors of the airborne part of ``flight``.

    Keys: the equations (``C_m C_ell C_n C_Y C_L``, measured coefficients) and the regressors
    (``1 alpha beta qh ph rh de da dr``), plus ``Va`` and ``t``. Each regressor is the filtered
    ``qbar S x`` over the filtered ``qbar S`` (so ``sum C_i x_i`` reproduces the coefficient).
    ``wind_ned``: the air mass's velocity, ``(3,)`` for the whole flight or ``(K, 3)`` per
    sample; default the recording's steady wind.
    """
    s = _ee_signals(flight, airframe, wind_ned)
    nd = s["nd"]
    out = {k: nd[k] for k in ("1", "alpha", "beta", "qh", "ph", "rh", "de", "da", "dr", "Va", "t")}
    for eq in EQUATIONS:
        out[eq] = nd[f"_{eq}"]
    return out


#: The extra terms' vocabulary (model.airframe.REGRESSORS) -> the reconstruction's names.
_VOCABULARY = {"alpha": "alpha", "beta": "beta", "p_hat": "ph", "q_hat": "qh", "r_hat": "rh",
               "alpha_dot_hat": "alpha_dot_hat", "delta_a": "da", "delta_e": "de", "delta_r": "dr",
               "delta_t": "thr", "t_c": "t_c"}


def vocabulary_data(flight: Flight, airframe: Airframe, wind_ned=None) -> dict:
    """The six coefficients the recording shows and the extra terms' whole regressor
    vocabulary (contracts/dynamics.md, "Extra terms") at the same airborne samples.

    Returns ``{"targets": {C_L, C_D, C_Y, C_ell, C_m, C_n: (N,)}, "regressors": {name: (N,)},
    "segments": [lengths of the contiguous runs], "t": (N,)}``; the same consistently
    filtered signals as :func:`equation_error_data` (``C_D`` from the axial and normal
    specific force less the airframe's thrust, ``t_c`` the filtered thrust over the filtered
    ``qbar S``, ``alpha_dot_hat`` from the derivative of the filtered alpha).
    """
    s = _ee_signals(flight, airframe, wind_ned)
    nd = s["nd"]
    targets = {eq: nd.get(f"_{eq}", np.zeros(0)) for eq in ("C_L", "C_D", "C_Y", "C_ell", "C_m", "C_n")}
    regressors = {name: nd.get(key, np.zeros(0)) for name, key in _VOCABULARY.items()}
    return {"targets": targets, "regressors": regressors, "segments": list(s["segments"]), "t": nd["t"]}


def _autocov(e: np.ndarray, lengths: list[int], max_lag: int) -> np.ndarray:
    """Residual autocovariance ``R_ee(k)``, k = 0..L, within segments (no cross-segment pairs)."""
    R = np.zeros(max_lag + 1)
    cnt = np.zeros(max_lag + 1)
    i = 0
    for n in lengths:
        x = e[i : i + n]
        i += n
        for k in range(min(max_lag, n - 1) + 1):
            R[k] += float(x[k:] @ x[: n - k])
            cnt[k] += n - k
    return R / np.maximum(cnt, 1)


def _corr_lag(e: np.ndarray, lengths: list[int], max_lag: int) -> int:
    """Lag after which the residual autocorrelation has died out (first drop below 0.02)."""
    R = _autocov(e, lengths, max_lag)
    if R[0] <= 0:
        return 0
    rho = R / R[0]
    below = np.flatnonzero(np.abs(rho) < 0.02)
    return int(below[0]) if below.size else max_lag


def colored_covariance(X: np.ndarray, e: np.ndarray, lengths: list[int], max_lag: int = 250) -> np.ndarray:
    """Morelli & Klein's parameter covariance of least squares with coloured residuals.

    ``Cov = (X^T X)^-1 [sum_{|k|<=L} R_ee(k) sum_i x_i x_{i-k}^T] (X^T X)^-1`` with ``R_ee``
    the residual autocovariance and ``L`` the lag at which it has died out; pairs never
    straddle two airborne segments.
    """
    L = _corr_lag(e, lengths, max_lag)
    R = _autocov(e, lengths, L)
    p = X.shape[1]
    S = np.zeros((p, p))
    i = 0
    for n in lengths:
        Xs = X[i : i + n]
        i += n
        S += R[0] * (Xs.T @ Xs)
        for k in range(1, min(L, n - 1) + 1):
            Mk = Xs[k:].T @ Xs[: n - k]
            S += R[k] * (Mk + Mk.T)
    Ainv = np.linalg.pinv(X.T @ X)
    cov = Ainv @ S @ Ainv
    # never below the white-residual bound (a residual anticorrelated by chance)
    s2 = float(e @ e) / max(e.size - p, 1)
    return cov + np.diag(np.maximum(np.diag(Ainv) * s2 - np.diag(cov), 0.0))


def _robust_lstsq(X: np.ndarray, y: np.ndarray, lengths
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least squares, then again without the samples whose residual is beyond 4 robust
    sigmas (spikes, glitches: few; segment lengths are kept so lags stay within segments).

    Returns the estimate, its residual (0 at the samples left out), the kept-sample mask and
    the coloured-residual covariance of the estimate (Morelli & Klein,
    :func:`colored_covariance`)."""
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ theta
    mad = 1.4826 * np.median(np.abs(e - np.median(e)))
    w = np.abs(e) <= 4.0 * max(mad, 1e-12)
    Xw = X * w[:, None]
    theta, *_ = np.linalg.lstsq(Xw, y * w, rcond=None)
    e = (y - X @ theta) * w
    return theta, e, w, colored_covariance(Xw, e, lengths)


def _vif(X: np.ndarray, names: list[str]) -> dict[str, float]:
    """Variance inflation factor ``1 / (1 - R_j^2)`` of every non-constant column, ``R_j^2``
    that of the column regressed on all the others (Klein & Morelli 5.4); ``inf`` for an
    exact linear dependence."""
    cols = [i for i, n in enumerate(names) if n != "1"]
    out = {n: 1.0 for n in names}
    if len(cols) < 2:
        return out
    Z = X[:, cols] - X[:, cols].mean(axis=0)
    sd = Z.std(axis=0)
    sd[sd == 0] = 1.0
    Z = Z / sd
    for j, i in enumerate(cols):
        others = np.delete(Z, j, axis=1)
        coef, *_ = np.linalg.lstsq(others, Z[:, j], rcond=None)
        res = Z[:, j] - others @ coef
        r2 = 1.0 - float(res @ res) / max(float(Z[:, j] @ Z[:, j]), 1e-300)
        out[names[i]] = float(1.0 / (1.0 - r2)) if r2 < 1.0 - 1e-12 else math.inf
    return out


def _regress(eq: str, sig: dict, template, held: dict[str, str]):
    """Least squares of one equation with the collinearity/identifiability hold rule."""
    y_all = sig["target"][eq]
    X_all = sig["X"][eq]
    nd = sig["nd"]
    lengths = sig["segments"]
    terms = list(EQUATIONS[eq])
    free = []
    y = y_all.copy()
    for coeff, reg in terms:
        if reg != "1" and np.std(nd[reg]) < _MIN_SPREAD[reg]:
            held[coeff] = f"not excited (spread of {reg} {np.std(nd[reg]):.2g})"
            y = y - float(getattr(template, coeff)) * X_all[reg]
        else:
            free.append((coeff, reg))
    while True:
        if not free:
            return {}, {}, 0.0
        X = np.column_stack([X_all[r] for _, r in free])
        theta, e, w, cov = _robust_lstsq(X, y, lengths)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        names = [r for _, r in free]
        vif = _vif(X[w], names)
        worst, worst_score, why = None, 0.0, ""
        for i, (coeff, reg) in enumerate(free):
            tval = float(getattr(template, coeff))
            rel = sd[i] / scale_of(coeff, tval, theta[i])
            sign = SIGN.get(coeff)
            bad_sign = sign is not None and np.sign(theta[i]) != sign and abs(theta[i]) > 2 * sd[i]
            score = rel / MAX_REL_SIGMA
            reason = f"not resolved (+-{sd[i]:.2g} on {theta[i]:+.3g}, VIF {vif[reg]:.0f})"
            if vif[reg] > MAX_VIF:
                score = max(score, vif[reg] / MAX_VIF)
                reason = f"collinear (VIF {vif[reg]:.0f}), estimate {theta[i]:+.3g} +- {sd[i]:.2g}"
            if bad_sign:
                score = max(score, 10.0)
                reason = f"estimate {theta[i]:+.3g} +- {sd[i]:.2g} has the wrong sign"
            if score > 1.0 and score > worst_score and reg != "1":
                worst, worst_score, why = i, score, reason
        if worst is None:
            break
        coeff, reg = free.pop(worst)
        held[coeff] = why
        y = y - float(getattr(template, coeff)) * X_all[reg]
    ss = float(np.sum((y_all - y_all.mean()) ** 2)) or 1e-12
    # R^2 of the whole equation (held terms included) in coefficient form
    r2 = 1.0 - float(e @ e) / ss
    return ({c: float(v) for (c, _), v in zip(free, theta, strict=True)},
            {c: float(s) for (c, _), s in zip(free, sd, strict=True)}, r2)


def equation_error(flight: Flight, template: Airframe):
    sig = _ee_signals(flight, template)
    n = int(sig["nd"]["1"].size)
    if n < 50:
        raise RecordingUnusable(f"{flight.path}: too few airborne samples with accelerations to identify "
                                "(the recording needs the accelerometer, ax ay az)")
    values, sigma, r2, held = {}, {}, {}, {}
    for eq in EQUATIONS:
        v, s, r = _regress(eq, sig, template.aero, held)
        values.update(v)
        sigma.update(s)
        r2[eq] = r
    return values, sigma, r2, held, n, sig["filter_hz"], sig


#: Throw-asymmetry test: command regressor -> (its dominant equation, surface, column of delta).
_ASYMMETRY = {"de": ("C_m", "elevator", 0), "da": ("C_ell", "aileron", 1), "dr": ("C_n", "rudder", 2)}
#: An asymmetry ``a`` (deflection ``delta (1 + a sign(delta))`` per logged ``delta``) is taken
#: when it is resolved beyond ``ASYM_SIGMAS`` coloured-residual sigmas (6: those sigmas are
#: about 2x optimistic on short flights, tests/test_identify_accuracy.py; UAV-ART's five
#: doublets give an elevator a = +0.22 +- 0.06, 3.5 sigma, not taken), at least ``ASYM_MIN``
#: (a 6 % difference between the two sides' throws) and at most ``ASYM_MAX`` (3:1 throws:
#: beyond that a fault, not a linkage).
ASYM_SIGMAS = 6.0
#: ... and when the remapped equation-error airframe flies the identification windows with at
#: most this fraction of the symmetric one's cost.
ASYM_COST_GAIN = 0.9
#: Symmetric nonlinearities a |delta| regressor could stand in for, regressed alongside it:
#: a pitch moment curved in alpha (ArduPlane SITL's plane: without alpha^2 its elevator gave
#: a = -0.42 +- 0.07 on symmetric servos), a yawing/rolling moment in |beta|.
_ASYM_CONTROLS = {"C_m": ("alpha2",), "C_ell": ("beta_abs",), "C_n": ("beta_abs",)}
ASYM_MIN = 0.03
ASYM_MAX = 0.5


def throw_asymmetry(sig: dict, template, held: dict[str, str]
                     ) -> tuple[dict[str, tuple[float, float, str]], dict[str, str]]:
    """Asymmetric surface throws from the equation error: (surface -> (a, sigma, note) of the
    accepted ones, surface -> what the test found for every surface).

    A surface whose deflection per microsecond of servo output differs on the two sides of
    its trim (a differential aileron, an elevator linkage at an angle, JSBSim's c172p
    aileron +15/-20 deg and elevator +23/-28 deg behind symmetric servo endpoints) is
    ``delta_true = delta (1 + a sign(delta))`` with ``delta`` the deflection the servo map
    gives (the mean of the two sides' gains goes into the control derivative). Then
    ``C delta_true = C delta + C a |delta|``: the surface's dominant equation (``C_m`` for
    the elevator, ``C_ell`` for the aileron, ``C_n`` for the rudder) is regressed on its own
    terms, the other surfaces' ``|delta|`` (an asymmetric aileron's adverse yaw is not an
    asymmetric rudder), ``alpha^2`` or ``|beta|`` (``_ASYM_CONTROLS``) and ``|delta|``; ``a``
    is the ratio of the two slopes, its sigma the delta method on the coloured-residual
    covariance. A surface that hardly crosses its trim cannot show two throws, and is left
    alone. The caller still checks the windows (companiond.identify.fit).
    """
    out, notes = {}, {}
    nd = sig["nd"]
    for reg, (eq, surface, _) in _ASYMMETRY.items():
        key = f"abs_{reg}"
        if key not in sig["X"][eq] or np.std(nd[reg]) < _MIN_SPREAD[reg]:
            notes[surface] = "not excited"
            continue
        d = nd[reg]
        sides = min(np.mean(d > 0.2 * np.std(d)), np.mean(d < -0.2 * np.std(d)))
        if sides < 0.1:  # stays on one side of its trim: the two throws cannot be told apart
            notes[surface] = f"not tested: only {sides:.0%} of the samples on one side of the trim"
            continue
        terms = [(c, r) for c, r in EQUATIONS[eq] if not held.get(c, "").startswith("not excited")]
        y = sig["target"][eq].copy()
        for c, r in EQUATIONS[eq]:
            if (c, r) not in terms:
                y = y - float(getattr(template, c)) * sig["X"][eq][r]
        # every surface of the equation gets its |delta|: an asymmetric aileron's adverse yaw
        # must not be taken for an asymmetric rudder (closed loop: |delta_a| and |delta_r| rise
        # together in every turn entry)
        others = [f"abs_{r}" for _, r in EQUATIONS[eq] if r in _ASYMMETRY and r != reg]
        names = [r for _, r in terms] + list(_ASYM_CONTROLS.get(eq, ())) + others + [key]
        X = np.column_stack([sig["X"][eq][r] for r in names])
        theta, _, w, cov = _robust_lstsq(X, y, sig["segments"])
        vif = _vif(X[w], names)[key]
        i_lin, i_abs = names.index(reg), len(names) - 1
        c_lin, c_abs = float(theta[i_lin]), float(theta[i_abs])
        sd_lin = math.sqrt(max(cov[i_lin, i_lin], 0.0))
        if abs(c_lin) < 5.0 * sd_lin or vif > MAX_VIF:
            notes[surface] = f"not resolved: {reg} slope {c_lin:+.3g} +- {sd_lin:.2g}, |{reg}| VIF {vif:.0f}"
            continue
        a = c_abs / c_lin
        var = (cov[i_abs, i_abs] + a * a * cov[i_lin, i_lin] - 2.0 * a * cov[i_abs, i_lin]) / c_lin**2
        sd = math.sqrt(max(var, 0.0))
        note = f"{eq} on |{reg}|: a = {a:+.3f} +- {sd:.2g} (VIF {vif:.0f})"
        if abs(a) >= ASYM_MIN and abs(a) > ASYM_SIGMAS * sd and abs(a) <= ASYM_MAX:
            out[surface] = (a, sd, note)
            notes[surface] = note + ", taken"
        else:
            notes[surface] = note + ", not taken (symmetric within its resolution, or beyond 3:1)"
    return out, notes


def remap_deflections(delta: np.ndarray, asym: dict[str, tuple[float, float, str]]) -> np.ndarray:
    """``delta (1 + a sign(delta))`` per asymmetric surface (``delta`` ``(K, 4)``)."""
    out = np.array(delta, float, copy=True)
    for surface, (a, _, _) in asym.items():
        j = next(col for _, (_, s, col) in _ASYMMETRY.items() if s == surface)
        out[:, j] = out[:, j] * (1.0 + a * np.sign(out[:, j]))
    return out


def with_throw_asymmetry(airframe: Airframe, asym: dict[str, tuple[float, float, str]]) -> Airframe:
    """``airframe`` whose servo map and throws give ``delta (1 + a sign(delta))``.

    The larger side's gain ``1 + |a|`` goes into the throw (``actuators.delta_*_max``) and
    the servo endpoints move outwards (``pwm_min`` / ``pwm_max``) so that the normalised
    servo reaches ``(1 + a s)/(1 + |a|) <= 1`` at the old endpoint: no new saturation.
    """
    servos, act = {}, {}
    for surface, (a, _, _) in asym.items():
        sv = getattr(airframe.servos, surface)
        book = BOOK_SIGN[surface] * (-1.0 if sv.reversed else 1.0)  # sign of delta above trim
        f_hi, f_lo = 1.0 + a * book, 1.0 - a * book
        big = 1.0 + abs(a)
        trim = sv.pwm_trim
        servos[surface] = dataclasses.replace(sv, pwm_max=trim + (sv.pwm_max - trim) * big / f_hi,
                                              pwm_min=trim - (trim - sv.pwm_min) * big / f_lo)
        act[THROW_KEY[surface]] = getattr(airframe.actuators, THROW_KEY[surface]) * big
    return dataclasses.replace(airframe, servos=dataclasses.replace(airframe.servos, **servos),
                               actuators=dataclasses.replace(airframe.actuators, **act))


#: The axial-force fit replaces the template's propeller and drag polar only when these miss
#: the measured axial force by more than this fraction of the weight (RMS): a template that
#: is right (or nearly) is not re-fitted on filter-level detail.
AXIAL_MISFIT = 0.02
#: Free terms of the axial-force equation: (name, lower bound, upper bound). Positive terms
#: are fitted in log form. ``C_D_p`` >= 0: a parasitic drag is a drag.
AXIAL_TERMS = (("propulsion.thrust_gain", 0.02, 50.0), ("propulsion.speed_gain", 0.0, 3.0),
                ("C_D_p", 0.0, 1.0), ("geometry.e", 0.2, 3.0))


def axial_fit(sig: dict, template: Airframe, airframe: Airframe) -> tuple[dict, dict, dict]:
    """Equation error of the axial force: propeller and drag polar from ``m a_x``.

    The accelerometer's x axis measures thrust minus drag plus the lift's forward component,
    ``m a_x = T(V_a, delta_t) - qbar S (C_D cos alpha - C_L sin alpha)`` with ``C_L`` the lift
    already identified and ``C_D = C_D_p + C_L_lin^2 S / (pi e b^2) + C_D_q c q/2V_a +
    C_D_delta_e delta_e`` (dynamics.md). Thrust and drag are seen only as this difference;
    they separate through the throttle, which moves the thrust alone. The propeller keeps the
    model core's motor/propeller form (B&M 2nd ed. 4.3) and the template's motor (shaft speed
    and torque), with two free terms of physical meaning: the thrust level (``thrust_gain``
    on C_T0..C_T2) and its fall with airspeed (``speed_gain`` on the advance-ratio slopes
    C_T1, C_T2); with the drag polar ``C_D_p`` >= 0 and ``e``. A template propeller measured on another
    aircraft is otherwise forced to explain a thrust it cannot have: the output error then
    trades it against the drag polar (measured on SITL: thrust negative at full throttle,
    C_D_p -0.53). Nonlinear least squares (soft-L1, robust to spikes) on the filtered
    signals; uncertainties are the coloured-residual bounds of the linearised problem.

    Returns (values, sigmas, info); empty when the fit does not beat the template's axial
    model by 10 % or the flight does not move the throttle.
    """
    nd = sig["nd"]
    if "_F_x" not in nd or nd["_F_x"].size < 50:
        return {}, {}, {}
    thr, Va, y = nd["thr"], nd["Va"], nd["_F_x"]
    if np.std(thr) < 0.02:
        return {}, {}, {"axial_fit": "not run (throttle hardly moves)"}
    A, G = airframe.aero, airframe.geometry
    alpha, qh, de, qS = nd["alpha"], nd["qh"], nd["de"], nd["qbar_S"]
    C_L_lin = A.C_L_0 + A.C_L_alpha * alpha
    lift = C_L_lin + A.C_L_q * qh + A.C_L_delta_e * de
    ca, sa = np.cos(alpha), np.sin(alpha)
    ind = C_L_lin**2 * G.S_wing / (math.pi * G.b**2)
    fixed_drag = A.C_D_q * qh + A.C_D_delta_e * de
    names = [n for n, _, _ in AXIAL_TERMS]
    log_terms = {"propulsion.thrust_gain", "geometry.e"}
    start = {"propulsion.thrust_gain": 1.0, "propulsion.speed_gain": 1.0,
             "C_D_p": max(float(A.C_D_p), 1e-3), "geometry.e": float(G.e)}
    lo = {n: (l if l is not None else start[n] * 1e-2) for n, l, _ in AXIAL_TERMS}
    hi = {n: (h if h is not None else start[n] * 1e2) for n, _, h in AXIAL_TERMS}

    def to_x(v):
        return np.array([math.log(v[n]) if n in log_terms else v[n] for n in names])

    def from_x(x):
        return {n: (math.exp(x[i]) if n in log_terms else float(x[i])) for i, n in enumerate(names)}

    def predict(v):
        af = apply_changes(template, {k: val for k, val in v.items() if k.startswith("propulsion.")})
        with np.errstate(all="ignore"):
            T, _ = propeller_thrust_torque(Va, thr, af)
        C_D = v["C_D_p"] + ind / v["geometry.e"] + fixed_drag
        return np.nan_to_num(T, nan=-1e6) - qS * (C_D * ca - lift * sa)

    scale = max(float(np.std(y)), 1e-6)

    def resid(x):
        return (predict(from_x(x)) - y) / scale

    x0 = to_x(start)
    bl = np.array([math.log(lo[n]) if n in log_terms else lo[n] for n in names])
    bh = np.array([math.log(hi[n]) if n in log_terms else hi[n] for n in names])
    x0 = np.clip(x0, bl + 1e-9, bh - 1e-9)
    e_template = (predict({**start, "C_D_p": float(A.C_D_p)}) - y)
    try:
        res = optimize.least_squares(resid, x0, bounds=(bl, bh), loss="soft_l1", f_scale=2.0,
                                     max_nfev=200, x_scale=1.0)
    except (ValueError, np.linalg.LinAlgError):
        return {}, {}, {"axial_fit": "failed"}
    v = from_x(res.x)
    e = predict(v) - y
    rms0, rms1 = float(np.sqrt(np.mean(e_template**2))), float(np.sqrt(np.mean(e**2)))
    info = {"axial_fit_rms_N": [round(rms0, 3), round(rms1, 3)]}
    if not rms1 < 0.9 * rms0:
        info["axial_fit"] = "not accepted (no better than the template's propeller and drag)"
        return {}, {}, info
    # coloured-residual covariance of the linearised problem, in the natural units
    Jx = res.jac * scale
    dvdx = np.array([v[n] if n in log_terms else 1.0 for n in names])
    X = Jx / dvdx[None, :]
    active = np.abs(res.active_mask) == 0
    sd = np.full(len(names), np.inf)
    if np.any(active):
        cov = colored_covariance(X[:, active], e, sig["segments"])
        sd[active] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    info["axial_fit"] = "accepted"
    vals = {n: v[n] for n in names}
    sig_out = {n: float(sd[i]) for i, n in enumerate(names)}
    return vals, sig_out, info
