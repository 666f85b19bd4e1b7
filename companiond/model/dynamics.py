"""Nominal 6-DoF fixed-wing dynamics (contracts/dynamics.md), batched over aircraft.

Theory of operation
-------------------
The state of one aircraft is the book's 12-state vector with the attitude held as a
scalar-first quaternion (13 numbers, the order of mavsim's ``MavDynamics``)::

    x = [p_n, p_e, p_d, u, v, w, e0, e1, e2, e3, p, q, r]
        [m (NED)      , m/s (body), quaternion body->NED, rad/s (body)]

and its input ``delta = [delta_e, delta_a, delta_r, delta_t]`` [rad, rad, rad, 0..1].
Every function takes a batch: ``x`` shaped ``(N, 13)``, ``delta`` ``(N, 4)``, wind
``(N, 3)`` or ``(3,)``; a single aircraft may pass ``(13,)`` and gets ``(13,)`` back.
Every coefficient of the :class:`~companiond.model.airframe.Airframe` may be a float
or an ``(N,)`` array, so N candidate models fly side by side in one call.

The optional extra terms of an airframe (:attr:`~companiond.model.airframe.Airframe.extra_terms`,
dynamics.md "Extra terms") are added inside their coefficient's parentheses, after the model
family's own terms; an airframe without them takes none of that code, and flies the model
family to the last bit as before. Terms in ``alpha_dot_hat = c alpha' / (2 Va)`` make the
translational equations implicit: ``alpha'`` depends on ``(u', w')``, which depend on the
forces, which depend on ``alpha'``. With the air-relative velocity ``(u_r, w_r)`` and its
rate ``u_r' = u' + (omega x R^T w_ned)_x`` (a steady wind turns in body axes; a gust is held
over the step), ``alpha' = (u_r w_r' - w_r u_r') / (u_r^2 + w_r^2)`` and ``(u', w')`` are
linear in the alpha-dot force terms: the 2x2 system in ``(u', w')`` has rank-one coupling,
and eliminating it leaves one linear equation in ``alpha_dot_hat``, solved exactly (with
powers 2-3 of ``alpha_dot_hat`` in a force coefficient it is a cubic, solved by Newton's
method from the linear solution to round-off). ``forces_moments`` returns the wrench at
that solution, so ``derivatives`` and ``rigid_body_derivatives(forces_moments(...))`` agree.

Pure functions only: ``forces_moments`` (aerodynamics and propulsion), ``derivatives``
(rigid body + kinematics), ``rk4_step`` (integration, quaternion renormalised; ``rk4``
is the same integrator for any derivative function). One aircraft given as a float
``(13,)`` array with scalar coefficients runs on a pure-``math`` path ~10x faster than
numpy; the equations are written once for both paths (see "the physics, written once").

Source: Beard & McLain, *Small Unmanned Aircraft* (2012), eq. 3.14-3.17 (equations of
motion), 4.6-4.19 (forces and moments), and the 2nd-edition propeller model of ch. 4.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, fields

import numpy as np
from scipy.special import expit

from companiond.core.frames import (
    euler_from_quaternion,
    euler_rates_from_body_rates,
    quaternion_from_euler,
)
from companiond.model.airframe import (
    NO_EXTRA_TERMS,
    REGRESSORS,
    TERM_COEFFICIENTS,
    Airframe,
    ExtraTerms,
)

__all__ = [
    "STATE12_NAMES",
    "STATE_NAMES",
    "AirData",
    "air_data",
    "derivatives",
    "euler_state_derivatives",
    "extra_coefficients",
    "forces_moments",
    "propeller_speed",
    "propeller_thrust_torque",
    "rigid_body_derivatives",
    "rk4",
    "rk4_step",
    "simulate",
    "state12_from_state13",
    "state13_from_state12",
]

#: Column names of the quaternion state.
STATE_NAMES = ("p_n", "p_e", "p_d", "u", "v", "w", "e0", "e1", "e2", "e3", "p", "q", "r")
#: Column names of the Euler state (``companiond modes`` and the contracts use this one).
STATE12_NAMES = ("p_n", "p_e", "p_d", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")

_VA_FLOOR = 1e-3  # [m/s] keeps the rate terms c q / (2 Va) finite at rest; physics unaffected


def _batch(x: np.ndarray, width: int) -> tuple[np.ndarray, bool]:
    x = np.asarray(x, float)
    if x.ndim == 1:
        if x.shape[0] != width:
            raise ValueError(f"expected {width} columns, got shape {x.shape}")
        return x[None, :], True
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"expected shape (N, {width}), got {x.shape}")
    return x, False


def state13_from_state12(x12) -> np.ndarray:
    """Quaternion state ``(..., 13)`` from the Euler state ``(..., 12)``."""
    x12 = np.asarray(x12, float)
    quat = quaternion_from_euler(x12[..., 6], x12[..., 7], x12[..., 8])
    return np.concatenate([x12[..., :6], quat, x12[..., 9:]], axis=-1)


def state12_from_state13(x13) -> np.ndarray:
    """Euler state ``(..., 12)`` from the quaternion state ``(..., 13)``."""
    x13 = np.asarray(x13, float)
    phi, theta, psi = euler_from_quaternion(x13[..., 6:10])
    return np.concatenate([x13[..., :6], np.stack([phi, theta, psi], -1), x13[..., 10:]], axis=-1)


@dataclass(frozen=True, slots=True)
class AirData:
    """Air-relative quantities of a batch: each field an ``(N,)`` array."""

    Va: np.ndarray  # airspeed [m/s]
    alpha: np.ndarray  # angle of attack [rad]
    beta: np.ndarray  # sideslip [rad]
    v_air_b: np.ndarray  # (N, 3) air-relative velocity, body [m/s]


# --- elementary functions of the two paths -----------------------------------------------


class _NumpyOps:
    """The elementary functions of the batch path: ``(N,)`` arrays."""

    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)
    asin = staticmethod(np.arcsin)
    sign = staticmethod(np.sign)
    expit = staticmethod(expit)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def clip(x, lo, hi):
        # np.clip's numbers (NaN passes through) without its Python wrapper, ~10x its cost
        # on the batch path's small arrays
        return np.minimum(np.maximum(x, lo), hi)

    @staticmethod
    def table(alpha, table: _Table):
        """``table`` at ``alpha (N,)``: linear between breakpoints, end values held outside."""
        xp, fp = table.alpha_rad, table.values
        j = np.clip(np.searchsorted(xp, alpha, side="right") - 1, 0, xp.size - 2)
        x0 = xp[j]
        t = np.clip((alpha - x0) / (xp[j + 1] - x0), 0.0, 1.0)
        if fp.ndim == 1:
            f0, f1 = fp[j], fp[j + 1]
        else:  # per-aircraft values (N, M)
            rows = np.arange(fp.shape[0])
            f0, f1 = fp[rows, j], fp[rows, j + 1]
        return f0 + t * (f1 - f0)


def _scalar_sign(value: float) -> float:
    return (value > 0.0) - (value < 0.0)


def _scalar_expit(value: float) -> float:
    if value >= 0.0:
        return 1.0 / (1.0 + math.exp(-value))
    z = math.exp(value)
    return z / (1.0 + z)


class _MathOps:
    """The same functions on Python floats: the fast single-aircraft path."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    sqrt = staticmethod(math.sqrt)
    atan2 = staticmethod(math.atan2)
    asin = staticmethod(math.asin)
    sign = staticmethod(_scalar_sign)
    expit = staticmethod(_scalar_expit)
    maximum = staticmethod(max)

    @staticmethod
    def clip(value, lo, hi):
        return min(max(value, lo), hi)

    @staticmethod
    def table(alpha, table: _Table):
        xp, fp = table.alpha_list, table.values_list
        j = min(max(bisect_right(xp, alpha) - 1, 0), len(xp) - 2)
        x0 = xp[j]
        t = min(max((alpha - x0) / (xp[j + 1] - x0), 0.0), 1.0)
        f0 = fp[j]
        return f0 + t * (fp[j + 1] - f0)


# --- the extra terms, compiled for the core ------------------------------------------------
# dynamics.md "Extra terms". An airframe's ExtraTerms become index tuples once (cached per
# ExtraTerms object, which dataclasses.replace shares between copies of an airframe), so the
# core loops over terms only when there are terms.

_COEFFICIENT = {name: i for i, name in enumerate(TERM_COEFFICIENTS)}  # C_L C_D C_Y C_ell C_m C_n
_REGRESSOR = {name: i for i, name in enumerate(REGRESSORS)}
_ALPHA_DOT = _REGRESSOR["alpha_dot_hat"]
_T_C = _REGRESSOR["t_c"]
#: C_L, C_D: alpha-dot terms there make u', w' implicit (a C_Y one moves v' only, which alpha'
#: does not depend on)
_LIFT_DRAG = (0, 1)


@dataclass(frozen=True, slots=True)
class _Table:
    coefficient: int
    alpha_rad: np.ndarray
    values: np.ndarray
    alpha_list: list
    values_list: list | None  # None: per-aircraft values (batch path only)


@dataclass(frozen=True, slots=True)
class _Terms:
    """An airframe's extra terms as the core reads them.

    ``explicit``: ``(coefficient, value, factors)`` without ``alpha_dot_hat``;
    ``implicit``: ``(coefficient, value, factors, power)`` with ``alpha_dot_hat^power``
    (``factors`` the other regressors); factors are ``((regressor index, power), ...)``.
    """

    explicit: tuple
    implicit: tuple
    tables: tuple[_Table, ...]
    implicit_force: bool  # an alpha-dot term in C_L or C_D
    implicit_power: int  # highest power of alpha_dot_hat in C_L, C_D
    needs_t_c: bool
    scalar: bool  # every value a float: the single-aircraft path may fly it


def _compile_terms(extra: ExtraTerms) -> _Terms:
    explicit, implicit = [], []
    needs_t_c, scalar, implicit_power = False, True, 0
    for term in extra.terms:
        c = _COEFFICIENT[term.coefficient]
        factors = tuple((_REGRESSOR[name], n) for name, n in term.regressors
                        if name != "alpha_dot_hat")
        value = term.value if isinstance(term.value, float) else np.asarray(term.value)
        scalar = scalar and isinstance(value, float)
        needs_t_c = needs_t_c or any(i == _T_C for i, _ in factors)
        power = term.powers.get("alpha_dot_hat", 0)
        if power:
            implicit.append((c, value, factors, power))
            if c in _LIFT_DRAG:
                implicit_power = max(implicit_power, power)
        else:
            explicit.append((c, value, factors))
    tables = []
    for table in extra.tables:
        per_aircraft = table.values.ndim == 2
        scalar = scalar and not per_aircraft
        tables.append(_Table(_COEFFICIENT[table.coefficient], table.alpha_rad, table.values,
                             table.alpha_rad.tolist(),
                             None if per_aircraft else table.values.tolist()))
    return _Terms(tuple(explicit), tuple(implicit), tuple(tables), implicit_power > 0,
                  implicit_power, needs_t_c, scalar)


_IDENTITY_CACHE_SIZE = 64


def _by_identity(cache: dict, obj, compute):
    """``compute(obj)``, cached in ``cache`` by the object's identity (the entry keeps ``obj``
    alive, so its id is never reused while it is in the cache)."""
    entry = cache.get(id(obj))
    if entry is not None and entry[0] is obj:
        return entry[1]
    value = compute(obj)
    if len(cache) >= _IDENTITY_CACHE_SIZE:
        cache.clear()
    cache[id(obj)] = (obj, value)
    return value


_COMPILED: dict[int, tuple[ExtraTerms, _Terms]] = {}


def _compiled_terms(extra: ExtraTerms) -> _Terms:
    return _by_identity(_COMPILED, extra, _compile_terms)


def _product(regs, factors):
    """``prod(x_k ^ n_k)`` of ``factors`` over the regressor values ``regs`` (1.0 for none)."""
    out = 1.0
    for i, n in factors:
        x = regs[i]
        out = out * (x if n == 1 else (x * x if n == 2 else x * x * x))
    return out


def _explicit_increments(ops, terms: _Terms, regs, alpha) -> list:
    """The six coefficient increments of the terms without ``alpha_dot_hat`` (None: none)."""
    dC = [None] * 6
    for c, value, factors in terms.explicit:
        add = value * _product(regs, factors)
        dC[c] = add if dC[c] is None else dC[c] + add
    for table in terms.tables:
        add = ops.table(alpha, table)
        c = table.coefficient
        dC[c] = add if dC[c] is None else dC[c] + add
    return dC


def _alpha_dot_hat(ops, terms: _Terms, regs, wrench, x, air, R, wind, Va_div, qbar_S, sa, ca,
                   airframe: Airframe):
    """``(alpha_dot_hat, polynomial)``: the exact ``c alpha' / (2 Va)`` of the equations of
    motion with the alpha-dot terms in them, and per coefficient the coefficients of its
    powers ``{power: sum value * other factors}`` (module docstring)."""
    u, v, w, _, _, _, _, p, q, r = x[3:]
    f_x, _, f_z = wrench[:3]
    u_r, w_r = air
    poly: list[dict] = [{} for _ in range(6)]
    for c, value, factors, n in terms.implicit:
        add = value * _product(regs, factors)
        poly[c][n] = add if n not in poly[c] else poly[c][n] + add
    inv_m = 1.0 / airframe.mass.mass
    # (u_r', w_r') without the alpha-dot forces: B&M eq. 3.15 plus the turning steady wind
    du = r * v - q * w + f_x * inv_m
    dw = q * u - p * v + f_z * inv_m
    if wind is not None:
        wn, we, wd = wind
        wb_x = R[0] * wn + R[3] * we + R[6] * wd  # R_ned_b^T w_ned
        wb_y = R[1] * wn + R[4] * we + R[7] * wd
        wb_z = R[2] * wn + R[5] * we + R[8] * wd
        du = du + (q * wb_z - r * wb_y)
        dw = dw + (p * wb_y - q * wb_x)
    # alpha_dot_hat = k (u_r w_r' - w_r u_r'), k = c / (2 Va) / (u_r^2 + w_r^2)
    k = ((0.5 * airframe.geometry.c) / Va_div) / ops.maximum(u_r * u_r + w_r * w_r,
                                                             _VA_FLOOR * _VA_FLOOR)
    a0 = k * (u_r * dw - w_r * du)
    if not terms.implicit_force:
        return a0, poly
    # the alpha-dot forces per power: X_n, Z_n [N], and their share of alpha_dot_hat, k_n
    gain = {}
    for n in range(1, terms.implicit_power + 1):
        L_n, D_n = (poly[i].get(n) for i in _LIFT_DRAG)
        if L_n is None and D_n is None:
            continue
        L_n = 0.0 if L_n is None else L_n
        D_n = 0.0 if D_n is None else D_n
        X_n = qbar_S * (sa * L_n - ca * D_n)  # f_x = ... - cos(a) F_drag + sin(a) F_lift
        Z_n = -qbar_S * (sa * D_n + ca * L_n)  # f_z = ... - sin(a) F_drag - cos(a) F_lift
        gain[n] = (k * inv_m) * (u_r * Z_n - w_r * X_n)
    # a = a0 + sum_n gain_n a^n: linear in a for power 1 (the 2x2 system, eliminated)
    k1 = gain.get(1, 0.0)
    a = a0 / (1.0 - k1)
    if terms.implicit_power > 1:  # a cubic: Newton from the linear solution
        for _ in range(_NEWTON_STEPS):
            g = a - a0
            dg = 1.0
            for n, k_n in gain.items():
                g = g - k_n * _power(a, n)
                dg = dg - n * k_n * _power(a, n - 1)
            a = a - g / dg
    return a, poly


_NEWTON_STEPS = 8  # from the linear solution; quadratic convergence, far below round-off by then


def _power(a, n: int):
    return 1.0 if n == 0 else (a if n == 1 else (a * a if n == 2 else a * a * a))


# --- the physics, written once ------------------------------------------------------------
# The functions below hold every equation of the model. They take components (``u``,
# ``e0``, ``p``, ...) that are either ``(N,)`` arrays with ``ops = _NumpyOps`` (the batch
# path; per-aircraft parameters broadcast) or Python floats with ``ops = _MathOps`` (the
# single-aircraft path, ~10x faster than numpy for one aircraft). Only arithmetic and
# ``ops`` functions appear in them, so the two paths cannot drift apart; a test pins them
# together to 1e-12. A wind or gust of ``None`` is zero (and costs nothing).


def _rotation_core(e0, e1, e2, e3):
    """The nine entries of ``R_ned_b`` by rows (B&M eq. B.6), for a unit quaternion."""
    a, b, c, d = e0 * e0, e1 * e1, e2 * e2, e3 * e3
    t1, t2, t3 = 2.0 * e1, 2.0 * e2, 2.0 * e3
    e1e2, e0e3 = t1 * e2, t3 * e0
    e1e3, e0e2 = t1 * e3, t2 * e0
    e2e3, e0e1 = t2 * e3, t1 * e0
    ab, cd = a - b, c - d
    return (a + b - c - d, e1e2 - e0e3, e1e3 + e0e2,
            e1e2 + e0e3, ab + cd, e2e3 - e0e1,
            e1e3 - e0e2, e2e3 + e0e1, ab - cd)


def _air_data_core(ops, u, v, w, R, wind, gust):
    """``(Va, alpha, beta, u_r, v_r, w_r)`` (dynamics.md, "Air-relative quantities")."""
    if wind is not None:  # [u_r, v_r, w_r] = [u, v, w] - R_ned_b^T w_ned
        wn, we, wd = wind
        u = u - (R[0] * wn + R[3] * we + R[6] * wd)
        v = v - (R[1] * wn + R[4] * we + R[7] * wd)
        w = w - (R[2] * wn + R[5] * we + R[8] * wd)
    if gust is not None:  # ... - gust_b
        u, v, w = u - gust[0], v - gust[1], w - gust[2]
    Va = ops.sqrt(u * u + v * v + w * w)
    alpha = ops.atan2(w, u)
    beta = ops.asin(ops.clip(v / ops.maximum(Va, _VA_FLOOR), -1.0, 1.0))
    return Va, alpha, beta, u, v, w


def _motor_speed_core(ops, Va, delta_t, pr, rho):
    """``Omega`` [rad/s], the steady speed of motor and propeller (dynamics.md, "Propulsion")."""
    D = pr.D_prop
    two_pi = 2.0 * math.pi
    a = pr.C_Q0 * rho * D**5 / two_pi**2
    b = (pr.C_Q1 * rho * D**4 / two_pi) * Va + pr.K_Q * pr.K_V / pr.R_motor
    # V_in = V_max delta_t
    c = (pr.C_Q2 * rho * D**3) * (Va * Va) - (pr.K_Q * pr.V_max / pr.R_motor) * delta_t \
        + pr.K_Q * pr.i0
    return (ops.sqrt(ops.maximum(b * b - 4.0 * a * c, 0.0)) - b) / (2.0 * a)


def _propeller_core(ops, Va, delta_t, pr, rho):
    """``(T_p, Q_p)`` [N, N m] (dynamics.md, "Propulsion")."""
    D = pr.D_prop
    two_pi = 2.0 * math.pi
    Omega = _motor_speed_core(ops, Va, delta_t, pr, rho)  # [rad/s]
    J = (two_pi / D) * Va / Omega  # advance ratio
    C_T = (pr.C_T2 * J + pr.C_T1) * J + pr.C_T0
    C_Q = (pr.C_Q2 * J + pr.C_Q1) * J + pr.C_Q0
    n2 = Omega * Omega / two_pi**2  # revolutions per second, squared
    k = rho * D**4
    return (k * n2) * C_T, (k * D * n2) * C_Q


def _wrench_core(ops, x, delta, airframe: Airframe, wind, gust, thrust_scale, R=None):
    """Body force and moment components ``(f_x, f_y, f_z, l, m, n)`` (dynamics.md)."""
    u, v, w, e0, e1, e2, e3, p, q, r = x[3:]
    d_e, d_a, d_r, d_t = delta
    if R is None:
        R = _rotation_core(e0, e1, e2, e3)
    Va, alpha, beta, u_r, _, w_r = _air_data_core(ops, u, v, w, R, wind, gust)
    Va_div = ops.maximum(Va, _VA_FLOOR)

    A, G = airframe.aero, airframe.geometry
    rho = airframe.environment.rho
    S, b, c = G.S_wing, G.b, G.c
    qbar_S = (0.5 * rho * S) * (Va * Va)

    # Stall blend, written as 1 - expit(.) expit(.) so that it never overflows (same
    # function as the contract's ratio of exponentials).
    sigma = 1.0 - ops.expit(-A.M * (alpha - A.alpha0)) * ops.expit(A.M * (alpha + A.alpha0))
    C_L_lin = A.C_L_0 + A.C_L_alpha * alpha
    sa, ca = ops.sin(alpha), ops.cos(alpha)
    C_L = C_L_lin + sigma * (2.0 * ops.sign(alpha) * sa * sa * ca - C_L_lin)
    C_D = A.C_D_p + C_L_lin * C_L_lin * (S / (math.pi * G.e * b * b))
    c_2Va_q = (0.5 * c) * q / Va_div
    b_2Va = (0.5 * b) / Va_div
    b_2Va_p, b_2Va_r = b_2Va * p, b_2Va * r
    F_lift = qbar_S * (C_L + A.C_L_q * c_2Va_q + A.C_L_delta_e * d_e)
    F_drag = qbar_S * (C_D + A.C_D_q * c_2Va_q + A.C_D_delta_e * d_e)

    T_p, Q_p = _propeller_core(ops, Va, d_t, airframe.propulsion, rho)

    # (the shared empty set by identity first: the one test an airframe without terms pays)
    extra = airframe.extra_terms
    terms = None if extra is NO_EXTRA_TERMS or not (extra.terms or extra.tables) \
        else _compiled_terms(extra)
    if terms is not None:  # dynamics.md "Extra terms": inside each coefficient's parentheses
        # t_c = T_p / (qbar S_wing), with the thrust that acts (the thrust_scale effect's)
        t_c = thrust_scale * T_p / ((0.5 * rho * S) * (Va_div * Va_div)) if terms.needs_t_c \
            else None
        regs = (alpha, beta, b_2Va_p, c_2Va_q, b_2Va_r, None, d_a, d_e, d_r, d_t, t_c)
        dC = _explicit_increments(ops, terms, regs, alpha)
        if dC[0] is not None:
            F_lift = F_lift + qbar_S * dC[0]
        if dC[1] is not None:
            F_drag = F_drag + qbar_S * dC[1]

    # gravity in body axes: m g R_ned_b^T e_z = m g (third row of R_ned_b) (B&M eq. B.9)
    mg = airframe.mass.mass * airframe.environment.gravity
    f_x = mg * R[6] - ca * F_drag + sa * F_lift + thrust_scale * T_p
    f_y = mg * R[7] + qbar_S * (
        A.C_Y_0 + A.C_Y_beta * beta + A.C_Y_p * b_2Va_p + A.C_Y_r * b_2Va_r
        + A.C_Y_delta_a * d_a + A.C_Y_delta_r * d_r
    )
    f_z = mg * R[8] - sa * F_drag - ca * F_lift
    ell = (qbar_S * b) * (
        A.C_ell_0 + A.C_ell_beta * beta + A.C_ell_p * b_2Va_p + A.C_ell_r * b_2Va_r
        + A.C_ell_delta_a * d_a + A.C_ell_delta_r * d_r
    ) - Q_p
    m = (qbar_S * c) * (A.C_m_0 + A.C_m_alpha * alpha + A.C_m_q * c_2Va_q + A.C_m_delta_e * d_e)
    n = (qbar_S * b) * (
        A.C_n_0 + A.C_n_beta * beta + A.C_n_p * b_2Va_p + A.C_n_r * b_2Va_r
        + A.C_n_delta_a * d_a + A.C_n_delta_r * d_r
    )
    if terms is None:
        return f_x, f_y, f_z, ell, m, n
    if terms.implicit:
        a, poly = _alpha_dot_hat(ops, terms, regs, (f_x, f_y, f_z), x, (u_r, w_r), R, wind,
                                 Va_div, qbar_S, sa, ca, airframe)
        implicit = [None] * 6
        for i in range(6):  # (not ``c``: that is the chord)
            for power, coefficient in poly[i].items():
                add = coefficient * _power(a, power)
                implicit[i] = add if implicit[i] is None else implicit[i] + add
        if implicit[0] is not None or implicit[1] is not None:  # alpha-dot lift and drag
            dL = 0.0 if implicit[0] is None else implicit[0]
            dD = 0.0 if implicit[1] is None else implicit[1]
            f_x = f_x + qbar_S * (sa * dL - ca * dD)
            f_z = f_z - qbar_S * (sa * dD + ca * dL)
        for i in range(2, 6):
            if implicit[i] is not None:
                dC[i] = implicit[i] if dC[i] is None else dC[i] + implicit[i]
    if dC[2] is not None:
        f_y = f_y + qbar_S * dC[2]
    if dC[3] is not None:
        ell = ell + (qbar_S * b) * dC[3]
    if dC[4] is not None:
        m = m + (qbar_S * c) * dC[4]
    if dC[5] is not None:
        n = n + (qbar_S * b) * dC[5]
    return f_x, f_y, f_z, ell, m, n


def _rigid_body_core(x, wrench, mp, R=None):
    """The 13 state-derivative components (B&M eq. 3.14-3.17 with quaternions, B.3)."""
    u, v, w, e0, e1, e2, e3, p, q, r = x[3:]
    f_x, f_y, f_z, ell, m, n = wrench
    if R is None:
        R = _rotation_core(e0, e1, e2, e3)
    # [p_n', p_e', p_d'] = R_ned_b [u, v, w]
    pn_dot = R[0] * u + R[1] * v + R[2] * w
    pe_dot = R[3] * u + R[4] * v + R[5] * w
    pd_dot = R[6] * u + R[7] * v + R[8] * w

    inv_mass = 1.0 / mp.mass
    u_dot = r * v - q * w + f_x * inv_mass
    v_dot = p * w - r * u + f_y * inv_mass
    w_dot = q * u - p * v + f_z * inv_mass

    hp, hq, hr = 0.5 * p, 0.5 * q, 0.5 * r
    e0_dot = -hp * e1 - hq * e2 - hr * e3
    e1_dot = hp * e0 + hr * e2 - hq * e3
    e2_dot = hq * e0 - hr * e1 + hp * e3
    e3_dot = hr * e0 + hq * e1 - hp * e2

    Jx, Jy, Jz, Jxz = mp.Jx, mp.Jy, mp.Jz, mp.Jxz
    Gamma = Jx * Jz - Jxz * Jxz  # B&M eq. 3.13
    G1 = Jxz * (Jx - Jy + Jz) / Gamma
    G2 = (Jz * (Jz - Jy) + Jxz * Jxz) / Gamma
    G3 = Jz / Gamma
    G4 = Jxz / Gamma
    G5 = (Jz - Jx) / Jy
    G6 = Jxz / Jy
    G7 = ((Jx - Jy) * Jx + Jxz * Jxz) / Gamma
    G8 = Jx / Gamma
    pq, qr = p * q, q * r
    p_dot = G1 * pq - G2 * qr + G3 * ell + G4 * n
    q_dot = G5 * (p * r) - G6 * (p * p - r * r) + m / Jy
    r_dot = G7 * pq - G1 * qr + G4 * ell + G8 * n
    return (pn_dot, pe_dot, pd_dot, u_dot, v_dot, w_dot,
            e0_dot, e1_dot, e2_dot, e3_dot, p_dot, q_dot, r_dot)


def _derivatives_core(ops, x, delta, airframe, wind, gust, thrust_scale):
    R = _rotation_core(x[6], x[7], x[8], x[9])
    wrench = _wrench_core(ops, x, delta, airframe, wind, gust, thrust_scale, R)
    return _rigid_body_core(x, wrench, airframe.mass, R)


# --- the batch path -------------------------------------------------------------------------


def _vector_columns(value):
    """Three ``(N,)``-broadcastable components of a ``(3,)``, ``(N, 3)`` or scalar vector;
    ``None`` when it is zero."""
    value = np.asarray(value, float)
    if not value.any():
        return None
    if value.ndim == 0:
        return value, value, value
    if value.shape[-1] != 3 or value.ndim > 2:
        raise ValueError(f"expected a 3-vector or (N, 3), got shape {value.shape}")
    if value.ndim == 1:
        return value[0], value[1], value[2]
    rows = np.ascontiguousarray(value.T)
    return rows[0], rows[1], rows[2]


def _rows(components, n: int) -> np.ndarray:
    """``(len(components), N)`` from components that are ``(N,)`` arrays or scalars."""
    out = np.empty((len(components), n))
    for i, component in enumerate(components):
        out[i] = component
    return out


def _columns(components, n: int) -> np.ndarray:
    """``(N, len(components))``, C-contiguous."""
    return np.ascontiguousarray(_rows(components, n).T)


def _components(x: np.ndarray) -> np.ndarray:
    """The rows of ``x.T`` as contiguous ``(N,)`` arrays (strided columns are slow)."""
    return np.ascontiguousarray(x.T)


def extra_coefficients(airframe: Airframe, regressors) -> dict[str, np.ndarray]:
    """The coefficient increments of the airframe's extra terms at given regressor values.

    Parameters
    ----------
    regressors : mapping of every regressor the terms use (names of
        :data:`~companiond.model.airframe.REGRESSORS`, ``alpha`` always for a table) to its
        values [rad or -], scalars or equal-shape arrays; ``alpha_dot_hat`` is taken as given.

    Returns
    -------
    ``{coefficient: increment}`` for every coefficient of
    :data:`~companiond.model.airframe.TERM_COEFFICIENTS` (zeros where no term adds) [-].
    """
    values = {name: np.asarray(v, float) for name, v in regressors.items()}
    shape = np.broadcast_shapes(*(v.shape for v in values.values())) if values else ()
    out = {name: np.zeros(shape) for name in TERM_COEFFICIENTS}
    extra = airframe.extra_terms
    if not (extra.terms or extra.tables):
        return out
    terms = _compiled_terms(extra)
    used = {i for _, _, factors in terms.explicit for i, _ in factors} \
        | {i for _, _, factors, _ in terms.implicit for i, _ in factors}
    if terms.implicit:
        used.add(_ALPHA_DOT)
    if terms.tables:
        used.add(_REGRESSOR["alpha"])
    missing = sorted(REGRESSORS[i] for i in used if REGRESSORS[i] not in values)
    if missing:
        raise KeyError(f"the extra terms need the regressors {', '.join(missing)}")
    regs = tuple(values.get(name) for name in REGRESSORS)
    alpha = np.broadcast_to(values["alpha"], shape) if "alpha" in values else None
    dC = _explicit_increments(_NumpyOps, terms, regs, alpha)
    a = regs[_ALPHA_DOT]
    for c, value, factors, power in terms.implicit:
        add = value * _product(regs, factors) * _power(a, power)
        dC[c] = add if dC[c] is None else dC[c] + add
    for i, name in enumerate(TERM_COEFFICIENTS):
        if dC[i] is not None:
            out[name] = out[name] + dC[i]
    return out


def air_data(x, wind_ned=0.0, gust_b=0.0) -> AirData:
    """Airspeed, angle of attack and sideslip (dynamics.md, "Air-relative quantities").

    ``wind_ned`` is the steady wind [m/s, NED], ``gust_b`` the gust [m/s, body].
    """
    x, _ = _batch(x, 13)
    n = x.shape[0]
    u, v, w, e0, e1, e2, e3 = _components(x[:, 3:10])
    Va, alpha, beta, u_r, v_r, w_r = _air_data_core(
        _NumpyOps, u, v, w, _rotation_core(e0, e1, e2, e3), _vector_columns(wind_ned),
        _vector_columns(gust_b),
    )
    v_air_b = _columns((u_r, v_r, w_r), n)
    Va, alpha, beta = (np.broadcast_to(a, (n,)) for a in (Va, alpha, beta))
    return AirData(Va=Va, alpha=alpha, beta=beta, v_air_b=v_air_b)


def propeller_thrust_torque(Va, delta_t, airframe: Airframe):
    """Propeller thrust ``T_p`` [N] and torque ``Q_p`` [N m] (dynamics.md, "Propulsion").

    The motor speed ``Omega`` solves the steady torque balance of motor and propeller.
    """
    return _propeller_core(
        _NumpyOps, np.asarray(Va, float), np.asarray(delta_t, float), airframe.propulsion,
        airframe.environment.rho,
    )


def propeller_speed(Va, delta_t, airframe: Airframe):
    """Motor and propeller speed ``Omega`` [rad/s] at airspeed ``Va`` [m/s] and throttle
    ``delta_t`` [0..1]: the same steady torque balance that gives the thrust
    (dynamics.md, "Propulsion"), for instruments that show the propeller turning."""
    return _motor_speed_core(
        _NumpyOps, np.asarray(Va, float), np.asarray(delta_t, float), airframe.propulsion,
        airframe.environment.rho,
    )


def forces_moments(x, delta, airframe: Airframe, wind_ned=0.0, gust_b=0.0, thrust_scale=1.0):
    """Body forces ``(N, 3)`` [N] and moments ``(N, 3)`` [N m] (dynamics.md).

    ``thrust_scale`` multiplies the propeller's thrust (the ``thrust_scale`` effect);
    1 is the nominal model.
    """
    if _fast_path_applies(x, delta, airframe, wind_ned, gust_b, thrust_scale):
        wrench = _wrench_core(_MathOps, x.tolist(), delta.tolist(), airframe,
                              _scalar_vector(wind_ned), _scalar_vector(gust_b),
                              float(thrust_scale))
        return np.array(wrench[:3]), np.array(wrench[3:])
    x, single = _batch(x, 13)
    delta, _ = _batch(delta, 4)
    n = x.shape[0]
    wrench = _wrench_core(_NumpyOps, _components(x), _components(delta), airframe,
                          _vector_columns(wind_ned),
                          _vector_columns(gust_b), np.asarray(thrust_scale, float))
    force_b, moment_b = _columns(wrench[:3], n), _columns(wrench[3:], n)
    if single:
        return force_b[0], moment_b[0]
    return force_b, moment_b


def rigid_body_derivatives(x, force_b, moment_b, airframe: Airframe) -> np.ndarray:
    """``x_dot (N, 13)`` of the rigid body under a body wrench (B&M eq. 3.14-3.17, B.3)."""
    x, single = _batch(x, 13)
    force_b = np.atleast_2d(force_b)
    moment_b = np.atleast_2d(moment_b)
    x_dot = _columns(_rigid_body_core(_components(x), (*_components(force_b),
                                                       *_components(moment_b)), airframe.mass),
                     x.shape[0])
    return x_dot[0] if single else x_dot


def derivatives(x, delta, airframe: Airframe, wind_ned=0.0, gust_b=0.0, thrust_scale=1.0):
    """State derivative ``x_dot`` of the nominal model: ``updfcn(x, u, params)``."""
    if _fast_path_applies(x, delta, airframe, wind_ned, gust_b, thrust_scale):
        return np.array(_derivatives_core(
            _MathOps, x.tolist(), delta.tolist(), airframe, _scalar_vector(wind_ned),
            _scalar_vector(gust_b), float(thrust_scale),
        ))
    x, single = _batch(x, 13)
    delta, _ = _batch(delta, 4)
    x_dot = _columns(_derivatives_core(
        _NumpyOps, _components(x), _components(delta), airframe, _vector_columns(wind_ned),
        _vector_columns(gust_b),
        np.asarray(thrust_scale, float),
    ), x.shape[0])
    return x_dot[0] if single else x_dot


# --- the single-aircraft path ------------------------------------------------------------

#: Airframes already checked to hold only scalar coefficients, by identity.
_SCALAR_AIRFRAMES: dict[int, tuple[Airframe, bool]] = {}


def _holds_scalars(airframe: Airframe) -> bool:
    extra = airframe.extra_terms
    return all(
        isinstance(getattr(section, f.name), int | float)
        for section in (airframe.mass, airframe.geometry, airframe.environment, airframe.aero,
                        airframe.propulsion)
        for f in fields(section)
    ) and (not (extra.terms or extra.tables) or _compiled_terms(extra).scalar)


def _airframe_is_scalar(airframe: Airframe) -> bool:
    entry = _SCALAR_AIRFRAMES.get(id(airframe))  # the hit inline: once per single-aircraft step
    if entry is not None and entry[0] is airframe:
        return entry[1]
    return _by_identity(_SCALAR_AIRFRAMES, airframe, _holds_scalars)


def _scalar_vector(value) -> tuple[float, float, float] | None:
    if isinstance(value, int | float):
        return None if value == 0 else (float(value),) * 3
    a, b, c = np.asarray(value, float).tolist()
    return None if a == b == c == 0 else (a, b, c)


def _is_vector(value, size: int) -> bool:
    return (isinstance(value, np.ndarray) and value.shape == (size,)
            and value.dtype == np.float64)


def _is_scalar_or_3(value) -> bool:
    return isinstance(value, int | float) or np.shape(value) in ((), (3,))


def _fast_path_applies(x, delta, airframe, wind_ned, gust_b, thrust_scale) -> bool:
    """One aircraft given as float ``(13,)`` and ``(4,)`` arrays with scalar parameters:
    use the ``math`` path (other inputs take the batch path, with the same numbers)."""
    return (
        _is_vector(x, 13) and _is_vector(delta, 4)
        and (isinstance(thrust_scale, int | float) or np.ndim(thrust_scale) == 0)
        and _is_scalar_or_3(wind_ned) and _is_scalar_or_3(gust_b)
        and _airframe_is_scalar(airframe)
    )


def _rk4_step_scalar(x, delta, dt, airframe, wind, gust, thrust_scale) -> list[float]:
    def f(state):
        return _derivatives_core(_MathOps, state, delta, airframe, wind, gust, thrust_scale)

    h = 0.5 * dt
    k1 = f(x)
    k2 = f([a + h * b for a, b in zip(x, k1, strict=True)])
    k3 = f([a + h * b for a, b in zip(x, k2, strict=True)])
    k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)])
    s = dt / 6.0
    out = [a + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
           for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]
    norm = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    out[6:10] = [e / norm for e in out[6:10]]
    return out


# --- integration ------------------------------------------------------------------------------


def _normalise_quaternion_columns(x: np.ndarray) -> np.ndarray:
    x = x.copy()
    x[..., 6:10] /= np.linalg.norm(x[..., 6:10], axis=-1, keepdims=True)
    return x


def rk4(f, x, dt):
    """Classical RK4 step of ``x_dot = f(x)`` over ``dt`` [s] on quaternion states
    ``(..., 13)``, renormalising the quaternion after the step (B&M app. B)."""
    x = np.asarray(x, float)
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return _normalise_quaternion_columns(x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


def rk4_step(x, delta, dt, airframe: Airframe, wind_ned=0.0, gust_b=0.0, thrust_scale=1.0):
    """One classical fourth-order Runge-Kutta step of ``dt`` [s], inputs held over the step.

    The quaternion is renormalised after the step (the integrator does not preserve it).
    A single aircraft (``x`` a float ``(13,)`` array, scalar coefficients) takes the
    ``math`` path, which gives the batch path's numbers to round-off, ~10x faster.
    """
    if _fast_path_applies(x, delta, airframe, wind_ned, gust_b, thrust_scale):
        return np.array(_rk4_step_scalar(
            x.tolist(), delta.tolist(), float(dt), airframe, _scalar_vector(wind_ned),
            _scalar_vector(gust_b), float(thrust_scale),
        ))
    x, single = _batch(x, 13)
    delta, _ = _batch(delta, 4)
    wind = _vector_columns(wind_ned)
    gust = _vector_columns(gust_b)
    thrust_scale = np.asarray(thrust_scale, float)
    n = x.shape[0]
    delta_rows = _components(delta)

    def f(rows):  # on the transposed state (13, N): every component contiguous
        return _rows(_derivatives_core(_NumpyOps, rows, delta_rows, airframe, wind, gust,
                                       thrust_scale), n)

    x_rows = _components(x)
    k1 = f(x_rows)
    k2 = f(x_rows + (0.5 * dt) * k1)
    k3 = f(x_rows + (0.5 * dt) * k2)
    k4 = f(x_rows + dt * k3)
    out = x_rows + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    out[6:10] /= np.sqrt(np.einsum("ij,ij->j", out[6:10], out[6:10]))
    out = np.ascontiguousarray(out.T)
    return out[0] if single else out


def simulate(x0, delta_history, dt, airframe: Airframe, wind_ned=0.0, thrust_scale=1.0):
    """Integrate from ``x0`` over a sequence of inputs.

    Parameters
    ----------
    x0 : ``(13,)`` or ``(N, 13)`` initial state.
    delta_history : ``(K, 4)`` or ``(K, N, 4)`` inputs, one per step of ``dt`` [s].

    Returns
    -------
    ``(K + 1, 13)`` or ``(K + 1, N, 13)``: the initial state and the state after each step.
    """
    x = np.asarray(x0, float)
    out = [x]
    for delta in np.asarray(delta_history, float):
        x = rk4_step(x, delta, dt, airframe, wind_ned, 0.0, thrust_scale)
        out.append(x)
    return np.stack(out)


def euler_state_derivatives(x12, delta, airframe: Airframe, wind_ned=0.0, gust_b=0.0,
                            thrust_scale=1.0) -> np.ndarray:
    """``x_dot (..., 12)`` of the Euler state ``[p_ned, v_b, phi, theta, psi, omega_b]``.

    The nonlinear model of :func:`companiond.model.dynamics.derivatives` with the attitude
    rates from the Euler kinematics (B&M eq. 3.3) instead of the quaternion's.
    """
    x12 = np.asarray(x12, float)
    x_dot13 = derivatives(state13_from_state12(x12), delta, airframe, wind_ned, gust_b,
                          thrust_scale)
    phi_dot, theta_dot, psi_dot = euler_rates_from_body_rates(
        x12[..., 6], x12[..., 7], x12[..., 9], x12[..., 10], x12[..., 11]
    )
    return np.concatenate(
        [x_dot13[..., :6], np.stack([phi_dot, theta_dot, psi_dot], -1), x_dot13[..., 10:]], -1
    )
