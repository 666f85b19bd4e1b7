"""Frames and attitude conventions, written down once.

- World frame: NED (north, east, down), local tangent plane at a reference point.
- Body frame: FRD (x forward, y right, z down), the book's body axes.
- Quaternions are scalar-first ``[e0, e1, e2, e3]`` and rotate body into NED:
  ``v_ned = R_ned_b(q) @ v_b``.
- Euler angles are 3-2-1 (yaw ``psi``, then pitch ``theta``, then roll ``phi``) [rad].

Every function accepts a single vector or a batch with a leading axis: Euler angles as
arrays of any (matching) shape, quaternions as ``(..., 4)``, matrices as ``(..., 3, 3)``.

Source: Beard & McLain, *Small Unmanned Aircraft*, 2012, ch. 2 and appendix B
(eq. 2.4-2.5 for R_vb, B.1-B.6 for the quaternion forms).
"""

from __future__ import annotations

import numpy as np

from companiond.model.constants import WGS84_A, WGS84_F

__all__ = [
    "R_ned_b_from_euler",
    "R_ned_b_from_quaternion",
    "body_rates_from_euler_rates",
    "euler_from_quaternion",
    "euler_rates_from_body_rates",
    "geodetic_from_ned",
    "ned_from_geodetic",
    "quaternion_from_euler",
    "quaternion_normalise",
    "wrap_pi",
]


def wrap_pi(angle_rad):
    """Wrap an angle [rad] into [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def quaternion_from_euler(phi, theta, psi) -> np.ndarray:
    """Scalar-first quaternion ``(..., 4)`` from 3-2-1 Euler angles [rad] (B&M eq. B.1)."""
    phi, theta, psi = np.broadcast_arrays(
        np.asarray(phi, float), np.asarray(theta, float), np.asarray(psi, float)
    )
    cph, sph = np.cos(phi / 2), np.sin(phi / 2)
    cth, sth = np.cos(theta / 2), np.sin(theta / 2)
    cps, sps = np.cos(psi / 2), np.sin(psi / 2)
    e0 = cps * cth * cph + sps * sth * sph
    e1 = cps * cth * sph - sps * sth * cph
    e2 = cps * sth * cph + sps * cth * sph
    e3 = sps * cth * cph - cps * sth * sph
    return np.stack([e0, e1, e2, e3], axis=-1)


def euler_from_quaternion(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3-2-1 Euler angles ``(phi, theta, psi)`` [rad] from a scalar-first quaternion (B&M B.2)."""
    q = np.asarray(q, float)
    e0, e1, e2, e3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = np.arctan2(2.0 * (e0 * e1 + e2 * e3), e0**2 + e3**2 - e1**2 - e2**2)
    theta = np.arcsin(np.clip(2.0 * (e0 * e2 - e1 * e3), -1.0, 1.0))
    psi = np.arctan2(2.0 * (e0 * e3 + e1 * e2), e0**2 + e1**2 - e2**2 - e3**2)
    return phi, theta, psi


def quaternion_normalise(q) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (the two signs are one attitude)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def R_ned_b_from_quaternion(q) -> np.ndarray:
    """Rotation ``(..., 3, 3)`` taking body FRD vectors into NED (B&M eq. B.6, R_vb = R_b^v)."""
    q = np.asarray(q, float)
    e0, e1, e2, e3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = e1**2 + e0**2 - e2**2 - e3**2
    R[..., 0, 1] = 2.0 * (e1 * e2 - e3 * e0)
    R[..., 0, 2] = 2.0 * (e1 * e3 + e2 * e0)
    R[..., 1, 0] = 2.0 * (e1 * e2 + e3 * e0)
    R[..., 1, 1] = e2**2 + e0**2 - e1**2 - e3**2
    R[..., 1, 2] = 2.0 * (e2 * e3 - e1 * e0)
    R[..., 2, 0] = 2.0 * (e1 * e3 - e2 * e0)
    R[..., 2, 1] = 2.0 * (e2 * e3 + e1 * e0)
    R[..., 2, 2] = e3**2 + e0**2 - e1**2 - e2**2
    return R


def R_ned_b_from_euler(phi, theta, psi) -> np.ndarray:
    """Rotation ``(..., 3, 3)`` taking body FRD vectors into NED from 3-2-1 Euler [rad] (eq. 2.5)."""
    phi, theta, psi = np.broadcast_arrays(
        np.asarray(phi, float), np.asarray(theta, float), np.asarray(psi, float)
    )
    cph, sph = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)
    R = np.empty(phi.shape + (3, 3))
    R[..., 0, 0] = cth * cps
    R[..., 0, 1] = sph * sth * cps - cph * sps
    R[..., 0, 2] = cph * sth * cps + sph * sps
    R[..., 1, 0] = cth * sps
    R[..., 1, 1] = sph * sth * sps + cph * cps
    R[..., 1, 2] = cph * sth * sps - sph * cps
    R[..., 2, 0] = -sth
    R[..., 2, 1] = sph * cth
    R[..., 2, 2] = cph * cth
    return R


def euler_rates_from_body_rates(phi, theta, p, q, r):
    """``(phi_dot, theta_dot, psi_dot)`` [rad/s] from body rates [rad/s] (B&M eq. 3.3)."""
    sph, cph = np.sin(phi), np.cos(phi)
    tth, cth = np.tan(theta), np.cos(theta)
    phi_dot = p + sph * tth * q + cph * tth * r
    theta_dot = cph * q - sph * r
    psi_dot = (sph * q + cph * r) / cth
    return phi_dot, theta_dot, psi_dot


def body_rates_from_euler_rates(phi, theta, phi_dot, theta_dot, psi_dot):
    """``(p, q, r)`` [rad/s] from 3-2-1 Euler angle rates [rad/s]: the inverse of
    :func:`euler_rates_from_body_rates` (B&M eq. 3.2; Stevens & Lewis eq. 1.4-4 inverted)."""
    sph, cph = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    p = phi_dot - sth * psi_dot
    q = cph * theta_dot + sph * cth * psi_dot
    r = -sph * theta_dot + cph * cth * psi_dot
    return p, q, r


def _prime_vertical_radius(lat_rad):
    e2 = WGS84_F * (2.0 - WGS84_F)
    return WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat_rad) ** 2), e2


def ned_from_geodetic(lat_deg, lon_deg, alt_m, ref_lat_deg, ref_lon_deg, ref_alt_m) -> np.ndarray:
    """NED position [m] of geodetic points relative to a reference point, through ECEF (WGS-84).

    Exact (no flat-earth approximation), so it stays right over the tens of kilometres a
    long flight covers. ``alt`` is height above the ellipsoid or AMSL, consistently [m].
    """

    def ecef(lat, lon, alt):
        lat, lon = np.radians(lat), np.radians(lon)
        N, e2 = _prime_vertical_radius(lat)
        x = (N + alt) * np.cos(lat) * np.cos(lon)
        y = (N + alt) * np.cos(lat) * np.sin(lon)
        z = (N * (1.0 - e2) + alt) * np.sin(lat)
        return np.stack(np.broadcast_arrays(x, y, z), axis=-1)

    d = ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float))
    d = d - ecef(ref_lat_deg, ref_lon_deg, ref_alt_m)
    lat0, lon0 = np.radians(ref_lat_deg), np.radians(ref_lon_deg)
    sl, cl = np.sin(lat0), np.cos(lat0)
    so, co = np.sin(lon0), np.cos(lon0)
    north = -sl * co * d[..., 0] - sl * so * d[..., 1] + cl * d[..., 2]
    east = -so * d[..., 0] + co * d[..., 1]
    down = -(cl * co * d[..., 0] + cl * so * d[..., 1] + sl * d[..., 2])
    return np.stack([north, east, down], axis=-1)


def geodetic_from_ned(p_ned, ref_lat_deg, ref_lon_deg, ref_alt_m):
    """Geodetic ``(lat_deg, lon_deg, alt_m)`` of NED points [m] about a reference (inverse of
    :func:`ned_from_geodetic`; iterative latitude, converged to well under a millimetre)."""
    p_ned = np.asarray(p_ned, float)
    lat0, lon0 = np.radians(ref_lat_deg), np.radians(ref_lon_deg)
    N0, e2 = _prime_vertical_radius(lat0)
    x0 = (N0 + ref_alt_m) * np.cos(lat0) * np.cos(lon0)
    y0 = (N0 + ref_alt_m) * np.cos(lat0) * np.sin(lon0)
    z0 = (N0 * (1.0 - e2) + ref_alt_m) * np.sin(lat0)
    n, e, d = p_ned[..., 0], p_ned[..., 1], p_ned[..., 2]
    sl, cl = np.sin(lat0), np.cos(lat0)
    so, co = np.sin(lon0), np.cos(lon0)
    x = x0 - sl * co * n - so * e - cl * co * d
    y = y0 - sl * so * n + co * e - cl * so * d
    z = z0 + cl * n - sl * d
    lon = np.arctan2(y, x)
    rho = np.hypot(x, y)
    lat = np.arctan2(z, rho * (1.0 - e2))
    for _ in range(5):
        N, _ = _prime_vertical_radius(lat)
        alt = rho / np.cos(lat) - N
        lat = np.arctan2(z, rho * (1.0 - e2 * N / (N + alt)))
    N, _ = _prime_vertical_radius(lat)
    alt = rho / np.cos(lat) - N
    return np.degrees(lat), np.degrees(lon), alt
