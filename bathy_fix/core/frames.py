"""Rotations, sonar beams, quaternions and grid convergence.

Conventions (design §2):

* angles are radians everywhere in this module's API, except :func:`rotation_rpy_deg`;
* the map / world frame ``map`` is the map's projected CRS: x = grid easting, y = grid
  northing, z = up (ENU, REP-103).  "True ENU" is the local east-north-up frame whose y axis
  points to true north; it differs from the map frame by the grid convergence ``eta``;
* the body frame ``base_link`` and the sensor frame ``sonar_link`` are FLU (x forward,
  y left, z up).  The paper's body frame is FRD: a paper vector ``(x, y, z)`` is the FLU
  vector ``(x, -y, -z)``;
* quaternions are ROS order ``(x, y, z, w)`` and rotate body (FLU) vectors into the world
  (ENU) frame;
* paper attitude: heading gamma (clockwise from true north), pitch delta (nose up +), roll
  epsilon (starboard down +).  In ROS terms: ENU yaw = pi/2 - gamma, ENU pitch = -delta,
  ENU roll = epsilon (checked against the paper's chain in the tests);
* grid convergence eta (paper eq. 7) is the grid bearing of true north: positive when true
  north lies east of grid north.  A true bearing gamma has grid bearing gamma + eta.  Note
  that pyproj's ``meridian_convergence`` has the opposite sign.

The paper's rotation matrices (eqs 1-11) are provided as ``rot_*`` for cross-checking; the
ROS route (:func:`quat_from_hpr`, :func:`beams_to_map`) is what the rest of the package uses.
Eq. (4) of the paper is misprinted; :func:`rot_delta` implements the corrected matrix.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
import pyproj

__all__ = [
    "R_UTM_TO_ENU",
    "GridConvergence",
    "beams_to_map",
    "cone_beams",
    "down_ray",
    "grid_convergence",
    "hpr_from_quat",
    "matrix_to_quat",
    "paper_beam_vector",
    "plane_beams",
    "quat_from_hpr",
    "quat_from_rpy",
    "quat_multiply",
    "quat_rotate",
    "quat_to_matrix",
    "rot_alpha",
    "rot_beta",
    "rot_delta",
    "rot_epsilon",
    "rot_eta",
    "rot_gamma",
    "rotation_rpy_deg",
    "rpy_from_quat",
    "scan_azimuths",
    "slerp",
    "true_to_grid_matrix",
]

#: Paper eq. (11): (grid north, grid east, down) -> map frame (east, north, up).
R_UTM_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_UTM_TO_ENU.setflags(write=False)

_GIMBAL_EPS = 1e-9


# --------------------------------------------------------------------------- validation


def _finite(value: Any, name: str) -> np.ndarray:
    """Convert to a float array and reject NaN / inf, naming the argument."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _vector3(value: Any, name: str) -> np.ndarray:
    arr = _finite(value, name)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    return arr


def _matrix3(value: Any, name: str) -> np.ndarray:
    arr = _finite(value, name)
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {arr.shape}")
    if not np.allclose(arr @ arr.T, np.eye(3), atol=1e-6) or np.linalg.det(arr) <= 0.0:
        raise ValueError(f"{name} must be a rotation matrix (orthonormal, det +1)")
    return arr


def _quat(value: Any, name: str) -> np.ndarray:
    """Validate a (..., 4) quaternion array and return it normalised."""
    arr = _finite(value, name)
    if arr.ndim < 1 or arr.shape[-1] != 4:
        raise ValueError(f"{name} must have shape (..., 4) in (x, y, z, w) order, "
                         f"got {arr.shape}")
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError(f"{name} has zero norm: not a rotation")
    return arr / norm


def _unit4(value: Any, name: str) -> tuple[float, float, float, float] | None:
    """One float64 (4,) quaternion as normalised floats, with :func:`_quat`'s checks and
    messages; None for anything else (the vectorised path takes it).  A single quaternion
    through numpy's vectorised arithmetic costs ~15-30 us; the INS and EKF paths convert one
    per sample."""
    if not (isinstance(value, np.ndarray) and value.shape == (4,)
            and value.dtype == np.float64):
        return None
    x, y, z, w = value.tolist()
    if not all(math.isfinite(c) for c in (x, y, z, w)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-12:
        raise ValueError(f"{name} has zero norm: not a rotation")
    return x / norm, y / norm, z / norm, w / norm


# --------------------------------------------------------------------- paper rotations


def _stack(rows: list[list[Any]], shape: tuple[int, ...]) -> np.ndarray:
    out = np.empty(shape + (3, 3))
    for i, row in enumerate(rows):
        for j, entry in enumerate(row):
            out[..., i, j] = entry
    return out


def rot_alpha(a: Any) -> np.ndarray:
    """Paper eq. (1): vertical steer by depression ``a`` about the FRD y axis.

    Parameters
    ----------
    a : float or ndarray, rad
        Depression angle, negative for a downward beam.

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]`` (FRD body frame).
    """
    a = _finite(a, "a")
    c, s = np.cos(a), np.sin(a)
    return _stack([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], a.shape)


def rot_beta(b: Any) -> np.ndarray:
    """Paper eq. (2): azimuth steer by ``b`` about the FRD z axis, positive to starboard.

    Parameters
    ----------
    b : float or ndarray, rad
        Azimuth, positive clockwise seen from above (to starboard).

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[cos b, -sin b, 0], [sin b, cos b, 0], [0, 0, 1]]`` (FRD body frame).
    """
    b = _finite(b, "b")
    c, s = np.cos(b), np.sin(b)
    return _stack([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], b.shape)


def rot_gamma(g: Any) -> np.ndarray:
    """Paper eq. (3): NED -> heading-rotated frame, heading ``g`` clockwise from north.

    Parameters
    ----------
    g : float or ndarray, rad
        Heading, clockwise from (true) north.

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[cos g, sin g, 0], [-sin g, cos g, 0], [0, 0, 1]]``.
    """
    g = _finite(g, "g")
    c, s = np.cos(g), np.sin(g)
    return _stack([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]], g.shape)


def rot_delta(d: Any) -> np.ndarray:
    """Paper eq. (4), corrected: pitch ``d`` (nose up +) about the intermediate y axis.

    The printed eq. (4) has four rows and a wrong sign; the matrix used in
    ``body = R_eps R_delta R_gamma ned`` is the one returned here (DESIGN 3.1).

    Parameters
    ----------
    d : float or ndarray, rad
        Pitch, nose up positive.

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[cos d, 0, -sin d], [0, 1, 0], [sin d, 0, cos d]]``.
    """
    d = _finite(d, "d")
    c, s = np.cos(d), np.sin(d)
    return _stack([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]], d.shape)


def rot_epsilon(e: Any) -> np.ndarray:
    """Paper eq. (5): roll ``e`` (starboard down +) about the body x axis.

    Parameters
    ----------
    e : float or ndarray, rad
        Roll, starboard down positive.

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[1, 0, 0], [0, cos e, sin e], [0, -sin e, cos e]]``.
    """
    e = _finite(e, "e")
    c, s = np.cos(e), np.sin(e)
    return _stack([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]], e.shape)


def rot_eta(eta: Any) -> np.ndarray:
    """Paper eq. (9): true NED -> grid (north, east, down) by the grid convergence ``eta``.

    Parameters
    ----------
    eta : float or ndarray, rad
        Grid convergence (paper sign: grid bearing of true north).

    Returns
    -------
    (..., 3, 3) ndarray
        ``[[cos eta, -sin eta, 0], [sin eta, cos eta, 0], [0, 0, 1]]``.
    """
    eta = _finite(eta, "eta")
    c, s = np.cos(eta), np.sin(eta)
    return _stack([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], eta.shape)


def paper_beam_vector(alpha: Any, beta: Any, heading: Any, pitch: Any, roll: Any,
                      eta: Any) -> np.ndarray:
    """Beam direction in the map frame by the paper's chain (eqs 1-11).

    ``v = R · R_eta · R_gammaᵀ R_deltaᵀ R_epsilonᵀ · R_beta R_alpha · [1, 0, 0]ᵀ``, with the
    corrected eq. (4).  This is the reference the ROS route is tested against; the sonar
    is assumed at the body origin with no mount rotation (the paper's setting).

    Parameters
    ----------
    alpha, beta : float or ndarray, rad
        Beam depression (negative down) and azimuth (positive to starboard), FRD body.
    heading, pitch, roll : float or ndarray, rad
        Paper attitude gamma, delta, epsilon relative to true NED.
    eta : float or ndarray, rad
        Grid convergence (paper sign).

    Returns
    -------
    (..., 3) ndarray
        Unit beam direction in the map frame (grid east, grid north, up); the inputs
        broadcast together, scalars give shape ``(3,)``.
    """
    args = np.broadcast_arrays(*(_finite(v, n) for v, n in (
        (alpha, "alpha"), (beta, "beta"), (heading, "heading"), (pitch, "pitch"),
        (roll, "roll"), (eta, "eta"))))
    a, b, g, d, e, h = args
    u_beta = (rot_beta(b) @ rot_alpha(a))[..., :, 0]
    body_to_ned = (np.swapaxes(rot_gamma(g), -1, -2) @ np.swapaxes(rot_delta(d), -1, -2)
                   @ np.swapaxes(rot_epsilon(e), -1, -2))
    full = R_UTM_TO_ENU @ rot_eta(h) @ body_to_ned
    return np.einsum("...ij,...j->...i", full, u_beta)


def true_to_grid_matrix(eta: Any) -> np.ndarray:
    """Rotation taking a true-ENU vector to the map (grid) frame.

    A rotation about z (up) by ``-eta``: true north ``(0, 1, 0)`` becomes
    ``(sin eta, cos eta, 0)``, i.e. grid bearing ``eta``.  Equals
    ``R_UTM_TO_ENU @ rot_eta(eta) @ R_UTM_TO_ENU.T``.

    Parameters
    ----------
    eta : float or ndarray, rad
        Grid convergence (paper sign).

    Returns
    -------
    (..., 3, 3) ndarray
    """
    eta = _finite(eta, "eta")
    c, s = np.cos(eta), np.sin(eta)
    return _stack([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]], eta.shape)


# ------------------------------------------------------------------------ sensor beams


def cone_beams(depression: Any, azimuths: Any) -> np.ndarray:
    """Beam unit vectors of a cone of beams (the paper's beam model), sensor frame (FLU).

    The paper's ``R_beta R_alpha [1, 0, 0]ᵀ``: depression applied first, then azimuth,
    converted from FRD to FLU.  Beams sharing one depression lie on a cone, not a plane.

    Parameters
    ----------
    depression : float or (B,) array_like, rad
        Depression alpha, negative for a downward beam (FLU z < 0).
    azimuths : float or (B,) array_like, rad
        Azimuth beta, positive to starboard (FLU y < 0).  For a ``sensor_msgs/LaserScan``
        angle theta (counter-clockwise, to port) use ``beta = -theta``.

    Returns
    -------
    (B, 3) ndarray
        ``(cos a cos b, -cos a sin b, sin a)`` in ``sonar_link`` (FLU).
    """
    a = _finite(depression, "depression")
    b = _finite(azimuths, "azimuths")
    if a.ndim > 1 or b.ndim > 1:
        raise ValueError(f"depression and azimuths must be scalars or 1-D, got shapes "
                         f"{a.shape} and {b.shape}")
    try:
        a, b = np.broadcast_arrays(np.atleast_1d(a), np.atleast_1d(b))
    except ValueError as exc:
        raise ValueError(f"depression {a.shape} and azimuths {b.shape} do not "
                         f"broadcast") from exc
    ca = np.cos(a)
    return np.stack([ca * np.cos(b), -ca * np.sin(b), np.sin(a)], axis=-1)


def plane_beams(angles: Any) -> np.ndarray:
    """Beam unit vectors in the sensor x-y plane (LaserScan semantics), sensor frame (FLU).

    The sonar mount rotation (:func:`rotation_rpy_deg`) is what tilts this plane.

    Parameters
    ----------
    angles : float or (B,) array_like, rad
        LaserScan angles theta, counter-clockwise from the sensor x axis (to port).

    Returns
    -------
    (B, 3) ndarray
        ``(cos theta, sin theta, 0)`` in ``sonar_link`` (FLU).
    """
    th = _finite(angles, "angles")
    if th.ndim > 1:
        raise ValueError(f"angles must be a scalar or 1-D, got shape {th.shape}")
    th = np.atleast_1d(th)
    return np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=-1)


def scan_azimuths(angle_min: float, angle_increment: float, n: int) -> np.ndarray:
    """The angles of a ``sensor_msgs/LaserScan``: ``angle_min + i * angle_increment``.

    Parameters
    ----------
    angle_min, angle_increment : float, rad
        As in the message (counter-clockwise, to port positive).
    n : int
        Number of ranges in the message.

    Returns
    -------
    (n,) ndarray, rad
        LaserScan angles theta (counter-clockwise).  These feed :func:`plane_beams`
        directly; for :func:`cone_beams` pass ``-theta`` (azimuth positive to starboard).
    """
    amin = float(_finite(angle_min, "angle_min"))
    inc = float(_finite(angle_increment, "angle_increment"))
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    return amin + inc * np.arange(int(n), dtype=float)


# --------------------------------------------------------------------- quaternions


def quat_to_matrix(q: Any) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised first).

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternion ``(x, y, z, w)``, body -> world.  Need not be unit; must be finite and
        non-zero.

    Returns
    -------
    (..., 3, 3) ndarray
        ``R`` with ``v_world = R @ v_body``.

    Raises
    ------
    ValueError
        Wrong shape, non-finite or zero-norm ``q``.
    """
    one = _unit4(q, "q")
    if one is not None:
        x, y, z, w = one
        return np.array([
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]])
    q = _quat(q, "q")
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return _stack([
        [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
        [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
        [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
    ], q.shape[:-1])


def matrix_to_quat(R: Any) -> np.ndarray:
    """Quaternion of a rotation matrix (Shepperd's method), with ``w >= 0``.

    Parameters
    ----------
    R : (..., 3, 3) array_like
        Rotation matrices (orthonormal, det +1, to 1e-6).

    Returns
    -------
    (..., 4) ndarray
        Unit quaternions ``(x, y, z, w)`` with ``quat_to_matrix(q) == R``.
    """
    R = _finite(R, "R")
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    eye = np.eye(3)
    if (not np.allclose(R @ np.swapaxes(R, -1, -2), eye, atol=1e-6)
            or np.any(np.linalg.det(R) <= 0.0)):
        raise ValueError("R must be a rotation matrix (orthonormal, det +1)")
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.diagonal(m, axis1=1, axis2=2)
    # Four candidate forms; pick the one with the largest pivot for each matrix.
    pivots = np.column_stack([diag, tr])          # (N, 4): 4x^2-ish, 4y^2, 4z^2, 4w^2
    choice = np.argmax(pivots, axis=1)
    out = np.empty((m.shape[0], 4))
    for k in range(4):
        sel = choice == k
        if not np.any(sel):
            continue
        r = m[sel]
        if k == 3:
            s = 2.0 * np.sqrt(1.0 + tr[sel])
            out[sel] = np.column_stack([(r[:, 2, 1] - r[:, 1, 2]) / s,
                                        (r[:, 0, 2] - r[:, 2, 0]) / s,
                                        (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s])
        else:
            i, j, h = k, (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, h, h])
            q = np.empty((r.shape[0], 4))
            q[:, i] = 0.25 * s
            q[:, j] = (r[:, j, i] + r[:, i, j]) / s
            q[:, h] = (r[:, h, i] + r[:, i, h]) / s
            q[:, 3] = (r[:, h, j] - r[:, j, h]) / s
            out[sel] = q
    out[out[:, 3] < 0.0] *= -1.0
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(R.shape[:-2] + (4,))


def quat_multiply(q1: Any, q2: Any) -> np.ndarray:
    """Hamilton product ``q1 * q2`` (ROS order): rotate by ``q2`` first, then ``q1``.

    Parameters
    ----------
    q1, q2 : (..., 4) array_like
        Quaternions ``(x, y, z, w)`` (normalised first); shapes broadcast.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternion with ``quat_to_matrix(q1 * q2) == quat_to_matrix(q1) @
        quat_to_matrix(q2)``.
    """
    one1, one2 = _unit4(q1, "q1"), _unit4(q2, "q2")
    if one1 is not None and one2 is not None:
        (x1, y1, z1, w1), (x2, y2, z2, w2) = one1, one2
        return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                         w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
    a = _quat(q1, "q1")
    b = _quat(q2, "q2")
    x1, y1, z1, w1 = np.moveaxis(a, -1, 0)
    x2, y2, z2, w2 = np.moveaxis(b, -1, 0)
    return np.stack([
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ], axis=-1)


def quat_rotate(q: Any, v: Any) -> np.ndarray:
    """Rotate vectors by a quaternion: ``quat_to_matrix(q) @ v``.

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternion ``(x, y, z, w)``, body -> world.
    v : (..., 3) array_like
        Vectors in the body frame; shapes broadcast with ``q``.

    Returns
    -------
    (..., 3) ndarray
        Vectors in the world frame.
    """
    R = quat_to_matrix(q)
    v = _finite(v, "v")
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ValueError(f"v must have shape (..., 3), got {v.shape}")
    return np.einsum("...ij,...j->...i", R, v)


def quat_from_rpy(roll: Any, pitch: Any, yaw: Any) -> np.ndarray:
    """Quaternion from roll, pitch, yaw as tf2 ``setRPY`` (fixed axes X, Y, Z).

    ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``: roll about x first, then pitch about the fixed
    y, then yaw about the fixed z.  In ROS ENU/FLU, positive pitch is nose *down* and yaw
    is counter-clockwise from east.

    Parameters
    ----------
    roll, pitch, yaw : float or ndarray, rad
        Shapes broadcast.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternion ``(x, y, z, w)``, body -> world.
    """
    r, p, y = np.broadcast_arrays(_finite(roll, "roll"), _finite(pitch, "pitch"),
                                  _finite(yaw, "yaw"))
    cr, sr = np.cos(r / 2.0), np.sin(r / 2.0)
    cp, sp = np.cos(p / 2.0), np.sin(p / 2.0)
    cy, sy = np.cos(y / 2.0), np.sin(y / 2.0)
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=-1)


def rpy_from_quat(q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw of a quaternion (inverse of :func:`quat_from_rpy`).

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternion ``(x, y, z, w)``, body -> world.

    Returns
    -------
    roll, pitch, yaw : ndarray, rad, shape ``q.shape[:-1]``
        ``roll, yaw`` in (-pi, pi], ``pitch`` in [-pi/2, pi/2].  At gimbal lock
        (``|pitch| = pi/2``) roll is set to 0 and the whole rotation about z goes to yaw.
    """
    R = quat_to_matrix(q)
    spitch = np.clip(-R[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(spitch)
    cp = np.hypot(R[..., 0, 0], R[..., 1, 0])
    lock = cp < _GIMBAL_EPS
    roll = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
                   np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    pitch = np.where(lock, np.sign(spitch) * np.pi / 2.0, pitch)
    return roll, pitch, yaw


def quat_from_hpr(heading: Any, pitch: Any, roll: Any) -> np.ndarray:
    """ENU/FLU quaternion from the paper's attitude (heading, pitch, roll).

    Uses ENU yaw = pi/2 - heading, ENU pitch = -pitch, ENU roll = roll; with that the
    quaternion applied to the FLU form of a paper (FRD) body vector equals the paper's
    ``R · R_gammaᵀ R_deltaᵀ R_epsilonᵀ`` chain (eta = 0) to machine precision.

    Parameters
    ----------
    heading : float or ndarray, rad
        gamma, clockwise from north (true north gives a true-ENU attitude).
    pitch : float or ndarray, rad
        delta, nose up positive.
    roll : float or ndarray, rad
        epsilon, starboard down positive.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternion ``(x, y, z, w)``, FLU body -> ENU world.
    """
    h = _finite(heading, "heading")
    p = _finite(pitch, "pitch")
    r = _finite(roll, "roll")
    return quat_from_rpy(r, -p, np.pi / 2.0 - h)


def hpr_from_quat(q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Paper heading, pitch, roll of an ENU/FLU quaternion (inverse of :func:`quat_from_hpr`).

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternion ``(x, y, z, w)``, FLU body -> ENU world.

    Returns
    -------
    heading, pitch, roll : ndarray, rad, shape ``q.shape[:-1]``
        heading gamma in [0, 2 pi) clockwise from north; pitch delta (nose up +) in
        [-pi/2, pi/2]; roll epsilon (starboard down +) in (-pi, pi].
    """
    roll, pitch, yaw = rpy_from_quat(q)
    heading = np.mod(np.pi / 2.0 - yaw, 2.0 * np.pi)
    heading = np.where(heading >= 2.0 * np.pi, 0.0, heading)
    return heading, -pitch, roll


def slerp(q0: Any, q1: Any, f: Any) -> np.ndarray:
    """Spherical linear interpolation along the shortest path.

    ``q`` and ``-q`` are the same rotation: ``q1`` is flipped when ``dot(q0, q1) < 0`` so
    the interpolation never takes the long way round.

    Parameters
    ----------
    q0, q1 : (..., 4) array_like
        End quaternions ``(x, y, z, w)`` (normalised first).
    f : float or ndarray
        Fraction, 0 gives ``q0`` and 1 gives (the same rotation as) ``q1``; values outside
        [0, 1] extrapolate.  Broadcasts with the leading shape of the quaternions.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternions.
    """
    a = _quat(q0, "q0")
    b = _quat(q1, "q1")
    f = _finite(f, "f")[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    w1 = np.where(small, f, np.sin(f * theta) / safe)
    out = w0 * a + w1 * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def rotation_rpy_deg(rpy_deg: Any) -> np.ndarray:
    """Rotation matrix of a mount given as roll, pitch, yaw in degrees (URDF / tf2 order).

    Parameters
    ----------
    rpy_deg : (3,) array_like, deg
        ``(roll, pitch, yaw)`` of the child frame (e.g. ``sonar_link``) in its parent
        (``base_link``), fixed axes X, Y, Z as :func:`quat_from_rpy`.

    Returns
    -------
    (3, 3) ndarray
        ``R`` with ``v_parent = R @ v_child`` (sensor -> body).
    """
    rpy = np.radians(_vector3(rpy_deg, "rpy_deg"))
    return quat_to_matrix(quat_from_rpy(rpy[0], rpy[1], rpy[2]))


# ------------------------------------------------------------------ grid convergence


class GridConvergence:
    """Grid convergence eta of a projected CRS, by the paper's eq. (7).

    For each map point, the longitude/latitude is found, two points on that meridian at
    latitude ``lat -/+ dlat`` are projected back, and ``eta = atan2(x2 - x1, y2 - y1)``
    (central difference).  Paper sign: positive when true north lies east of grid north
    (west of the central meridian in the northern hemisphere for UTM).  pyproj's
    ``get_factors(...).meridian_convergence`` is the same angle with the opposite sign.

    Parameters
    ----------
    crs : pyproj.CRS or anything ``pyproj.CRS.from_user_input`` accepts
        The map's projected CRS (x = easting, y = northing; ``always_xy`` order).
    dlat_deg : float, deg
        Half the latitude difference of the two points (default 1e-4 deg, ~11 m).
    """

    def __init__(self, crs: Any, dlat_deg: float = 1e-4) -> None:
        try:
            self.crs = pyproj.CRS.from_user_input(crs)
        except pyproj.exceptions.CRSError as exc:
            raise ValueError(f"crs is not a valid CRS: {crs!r} ({exc})") from exc
        if not self.crs.is_projected:
            raise ValueError(f"crs must be a projected CRS, got {self.crs.name!r}")
        dlat = float(_finite(dlat_deg, "dlat_deg"))
        if not 0.0 < dlat < 1.0:
            raise ValueError(f"dlat_deg must be in (0, 1) deg, got {dlat_deg!r}")
        self.dlat_deg = dlat
        geo = self.crs.geodetic_crs
        self._inverse = pyproj.Transformer.from_crs(self.crs, geo, always_xy=True)
        self._forward = pyproj.Transformer.from_crs(geo, self.crs, always_xy=True)

    def __call__(self, x: Any, y: Any) -> np.ndarray | float:
        """Convergence eta at map points.

        Parameters
        ----------
        x, y : float or ndarray, map units
            Map-frame easting and northing; shapes broadcast.

        Returns
        -------
        float or ndarray, rad
            eta, broadcast shape of ``x`` and ``y`` (a float for scalar input).  NaN where
            the point lies outside the projection's domain.
        """
        x = _finite(x, "x")
        y = _finite(y, "y")
        x, y = np.broadcast_arrays(x, y)
        lon, lat = self._inverse.transform(x, y, errcheck=False)
        lon = np.asarray(lon, dtype=float)
        lat = np.asarray(lat, dtype=float)
        lat1 = np.clip(lat - self.dlat_deg, -90.0, 90.0)
        lat2 = np.clip(lat + self.dlat_deg, -90.0, 90.0)
        x1, y1 = self._forward.transform(lon, lat1, errcheck=False)
        x2, y2 = self._forward.transform(lon, lat2, errcheck=False)
        with np.errstate(invalid="ignore"):
            eta = np.arctan2(np.asarray(x2) - np.asarray(x1), np.asarray(y2) - np.asarray(y1))
        eta = np.where(np.isfinite(eta) & np.isfinite(lat) & (lat2 > lat1), eta, np.nan)
        return float(eta) if eta.ndim == 0 else eta

    def __repr__(self) -> str:
        return f"GridConvergence({self.crs.to_string()!r}, dlat_deg={self.dlat_deg})"


@lru_cache(maxsize=16)
def _cached_convergence(crs: Any) -> GridConvergence:
    return GridConvergence(crs)


def grid_convergence(crs: Any, x: Any, y: Any) -> np.ndarray | float:
    """Grid convergence eta at map points (paper eq. 7); see :class:`GridConvergence`.

    The transformers are cached per (hashable) ``crs`` value.

    Parameters
    ----------
    crs : pyproj.CRS, str or int
        The map's projected CRS.
    x, y : float or ndarray, map units
        Map-frame easting and northing; shapes broadcast.

    Returns
    -------
    float or ndarray, rad
        eta, positive when true north lies east of grid north.
    """
    try:
        gc = _cached_convergence(crs)
    except TypeError:  # unhashable user input (e.g. a PROJ JSON dict)
        gc = GridConvergence(crs)
    return gc(x, y)


# --------------------------------------------------------------------- ping geometry


def _body_to_map(attitude_q: Any, eta: Any) -> np.ndarray:
    q = _quat(attitude_q, "attitude_q")
    if q.shape != (4,):
        raise ValueError(f"attitude_q must have shape (4,), got {q.shape}")
    eta = _finite(eta, "eta")
    if eta.ndim != 0:
        raise ValueError(f"eta must be a scalar, got shape {eta.shape}")
    return true_to_grid_matrix(eta) @ quat_to_matrix(q)


def beams_to_map(beam_dirs_sensor: Any, mount_xyz: Any, mount_rotation: Any,
                 attitude_q: Any, eta: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ray offsets and directions of one ping in the map frame.

    ``direction = T(eta) @ R(attitude_q) @ mount_rotation @ beam`` and
    ``offset = T(eta) @ R(attitude_q) @ mount_xyz`` with ``T`` = :func:`true_to_grid_matrix`.

    Parameters
    ----------
    beam_dirs_sensor : (B, 3) array_like
        Beam directions in the sensor frame (FLU, ``sonar_link``), e.g. from
        :func:`cone_beams` or :func:`plane_beams`; normalised here, must be non-zero.
    mount_xyz : (3,) array_like, m
        Sensor position (phase centre) in the body frame (FLU, ``base_link``).
    mount_rotation : (3, 3) array_like
        Sensor -> body rotation (e.g. :func:`rotation_rpy_deg`).
    attitude_q : (4,) array_like
        Vehicle attitude ``(x, y, z, w)``, FLU body -> true ENU (or grid ENU with
        ``eta = 0`` when the heading is grid referenced).
    eta : float, rad
        Grid convergence at the vehicle (paper sign), e.g. from :func:`grid_convergence`.

    Returns
    -------
    offsets : (B, 3) ndarray, m
        Ray origin minus vehicle position, map frame (the rotated lever arm, per beam).
    directions : (B, 3) ndarray
        Unit ray directions, map frame.
    """
    beams = _finite(beam_dirs_sensor, "beam_dirs_sensor")
    if beams.ndim != 2 or beams.shape[1] != 3:
        raise ValueError(f"beam_dirs_sensor must have shape (B, 3), got {beams.shape}")
    norms = np.linalg.norm(beams, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("beam_dirs_sensor contains a zero-length direction")
    lever = _vector3(mount_xyz, "mount_xyz")
    mount = _matrix3(mount_rotation, "mount_rotation")
    R = _body_to_map(attitude_q, eta)
    directions = (beams / norms) @ (R @ mount).T
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    offsets = np.broadcast_to(R @ lever, directions.shape).copy()
    return offsets, directions


def down_ray(mount_xyz: Any, attitude_q: Any, eta: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The DVL altitude ray: straight down in the world from the rotated DVL lever arm.

    Parameters
    ----------
    mount_xyz : (3,) array_like, m
        DVL position in the body frame (FLU, ``base_link``).
    attitude_q : (4,) array_like
        Vehicle attitude ``(x, y, z, w)``, FLU body -> true ENU.
    eta : float, rad
        Grid convergence at the vehicle (paper sign).

    Returns
    -------
    offset : (3,) ndarray, m
        DVL position minus vehicle position, map frame.
    direction : (3,) ndarray
        ``(0, 0, -1)``.
    """
    lever = _vector3(mount_xyz, "mount_xyz")
    R = _body_to_map(attitude_q, eta)
    return R @ lever, np.array([0.0, 0.0, -1.0])
