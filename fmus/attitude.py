"""Attitude mathematics shared by every component.

Conventions (SPEC.md section 2):

- quaternion scalar last, ``q = [e1, e2, e3, eta]``, unit norm;
- attitude matrix reference -> body, ``v_body = C(q) @ v_ref`` with
  ``C(q) = (eta^2 - e.e) I3 + 2 e e^T - 2 eta [e x]`` (2.10);
- Euler angles of the 1-2-3 sequence, ``C = R3(psi) R2(theta) R1(phi)`` (2.15);
- quaternion product ``q (x) p`` such that ``C(q (x) p) = C(q) C(p)`` (Shuster's order);
- kinematics ``q' = 0.5 Omega(w) q = 0.5 Xi(q) w`` (2.5-2.7).

Every function takes and returns numpy arrays in SI units (rad, rad/s, s).
The module holds no state and imports nothing but numpy: it is copied into every FMU.
"""

from __future__ import annotations

import math

import numpy as np

_TWO_PI = 2.0 * math.pi

__all__ = [
    "skew",
    "quaternion_to_dcm",
    "dcm_to_quaternion",
    "euler123_to_dcm",
    "euler123_from_elements",
    "dcm_to_euler123",
    "euler123_of_quaternion",
    "quaternion_to_euler123",
    "euler123_to_quaternion",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_normalize",
    "quaternion_canonical",
    "omega_matrix",
    "xi_matrix",
    "quaternion_transition",
    "rotation_vector_between",
    "wrap_angle",
]


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[a x]`` with ``[a x] b = a x b``.

    Parameters
    ----------
    a : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    a1, a2, a3 = (float(v) for v in a)
    return np.array([[0.0, -a3, a2], [a3, 0.0, -a1], [-a2, a1, 0.0]])


def quaternion_to_dcm(q: np.ndarray) -> np.ndarray:
    """Attitude matrix (reference -> body) of a quaternion, equation (2.10).

    Parameters
    ----------
    q : array_like, shape (4,)
        Quaternion ``[e1, e2, e3, eta]``; it is used as given (not normalised).

    Returns
    -------
    ndarray, shape (3, 3)
        ``C`` with ``v_body = C @ v_ref``.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    return np.array(
        [
            [eta * eta + e1 * e1 - e2 * e2 - e3 * e3, 2.0 * (e1 * e2 + e3 * eta), 2.0 * (e1 * e3 - e2 * eta)],
            [2.0 * (e1 * e2 - e3 * eta), eta * eta - e1 * e1 + e2 * e2 - e3 * e3, 2.0 * (e2 * e3 + e1 * eta)],
            [2.0 * (e1 * e3 + e2 * eta), 2.0 * (e2 * e3 - e1 * eta), eta * eta - e1 * e1 - e2 * e2 + e3 * e3],
        ]
    )


def dcm_to_quaternion(C: np.ndarray) -> np.ndarray:
    """Quaternion of an attitude matrix by Shepperd's method.

    Equations (2.16-2.19) divide by ``4 eta`` and fail as ``eta -> 0``; Shepperd's
    method computes the largest of ``|eta|, |e1|, |e2|, |e3|`` from the diagonal
    and the other three from the off-diagonal terms, so it is accurate everywhere.

    Parameters
    ----------
    C : array_like, shape (3, 3)
        Proper orthogonal attitude matrix (reference -> body).

    Returns
    -------
    ndarray, shape (4,)
        Unit quaternion, scalar last, with ``eta >= 0``.
    """
    C = np.asarray(C, dtype=float)
    c11, c12, c13 = C[0]
    c21, c22, c23 = C[1]
    c31, c32, c33 = C[2]
    trace = c11 + c22 + c33
    # 4 x the squares of eta, e1, e2, e3
    candidates = (1.0 + trace, 1.0 + 2.0 * c11 - trace, 1.0 + 2.0 * c22 - trace, 1.0 + 2.0 * c33 - trace)
    k = max(range(4), key=candidates.__getitem__)
    s = 0.5 * math.sqrt(max(candidates[k], 0.0))
    f = 0.25 / s
    if k == 0:
        q = (f * (c23 - c32), f * (c31 - c13), f * (c12 - c21), s)
    elif k == 1:
        q = (s, f * (c12 + c21), f * (c13 + c31), f * (c23 - c32))
    elif k == 2:
        q = (f * (c12 + c21), s, f * (c23 + c32), f * (c31 - c13))
    else:
        q = (f * (c13 + c31), f * (c23 + c32), s, f * (c12 - c21))
    return quaternion_canonical(quaternion_normalize(np.array(q)))


def euler123_to_dcm(angles: np.ndarray) -> np.ndarray:
    """Attitude matrix ``C = R3(psi) R2(theta) R1(phi)`` of 1-2-3 Euler angles (2.15).

    Parameters
    ----------
    angles : array_like, shape (3,)
        ``[phi, theta, psi]`` in rad.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi, theta, psi = (float(v) for v in angles)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf + sp * cf, -cp * st * cf + sp * sf],
            [-sp * ct, -sp * st * sf + cp * cf, sp * st * cf + cp * sf],
            [st, -ct * sf, ct * cf],
        ]
    )


def euler123_from_elements(c12: float, c13: float, c22: float, c23: float,
                           c31: float, c32: float, c33: float) -> tuple[float, float, float]:
    """1-2-3 Euler angles from seven elements of an attitude matrix (2.12-2.14): the one
    conversion every component uses (matrices, quaternions, the TRIAD attitude).

    ``theta`` is computed as ``atan2(c31, hypot(c32, c33))``, which equals the
    document's ``asin(c31)`` but keeps full precision near +/-90 deg, where ``asin``
    loses half the digits. ``phi = atan2(-c32, c33)`` as in the document; ``psi`` is
    read from ``M = C R1(phi)^T = R3(psi) R2(theta)``, whose entries ``m12 = sin psi``
    and ``m22 = cos psi`` stay well conditioned at any ``theta``. Near gimbal lock the
    document's ``psi = atan2(-c21, c11)`` divides two numbers of size ``cos(theta)``
    and loses ``log10(1/cos theta)`` digits independently of ``phi``, so the angles no
    longer reproduce ``C``; this way ``psi`` absorbs the error of ``phi`` and
    ``euler123_to_dcm`` of the result reproduces ``C`` to rounding everywhere. At
    exactly +/-90 deg (``hypot(c32, c33) < 1e-12``) only ``phi +/- psi`` is defined;
    ``phi = 0`` is returned then. Every angle is a ratio of elements, so a matrix scaled by
    ``s > 0`` (the matrix of a quaternion of norm ``sqrt(s)``) gives the same angles.

    Parameters
    ----------
    c12, c13, c22, c23, c31, c32, c33 : float
        Elements ``C[i-1, j-1]`` of the attitude matrix (reference -> body).

    Returns
    -------
    tuple of 3 float
        ``(phi, theta, psi)`` in rad; ``phi, psi`` in (-pi, pi], ``theta`` in [-pi/2, pi/2].
    """
    # atan2 returns [-pi, pi]; (-pi, pi] only needs -pi (a -0.0 numerator) turned into pi, which is
    # what wrap_angle does to it (and nothing to any other value)
    cos_theta = math.hypot(c32, c33)
    theta = math.atan2(c31, cos_theta)
    if cos_theta < 1e-12:
        psi = math.atan2(c12, c22)
        return 0.0, theta, (math.pi if psi == -math.pi else psi)
    phi = math.atan2(-c32, c33)
    cf, sf = math.cos(phi), math.sin(phi)
    psi = math.atan2(c12 * cf + c13 * sf, c22 * cf + c23 * sf)
    return (math.pi if phi == -math.pi else phi), theta, (math.pi if psi == -math.pi else psi)


def dcm_to_euler123(C: np.ndarray) -> np.ndarray:
    """1-2-3 Euler angles of an attitude matrix (2.12-2.14), by :func:`euler123_from_elements`.

    Parameters
    ----------
    C : array_like, shape (3, 3)

    Returns
    -------
    ndarray, shape (3,)
        ``[phi, theta, psi]`` in rad; ``phi, psi`` in (-pi, pi], ``theta`` in [-pi/2, pi/2].
    """
    C = np.asarray(C, dtype=float)
    return np.array(euler123_from_elements(float(C[0, 1]), float(C[0, 2]), float(C[1, 1]), float(C[1, 2]),
                                           float(C[2, 0]), float(C[2, 1]), float(C[2, 2])))


def euler123_of_quaternion(e1: float, e2: float, e3: float, eta: float) -> tuple[float, float, float]:
    """1-2-3 Euler angles of a quaternion (4.10) on plain floats: the per-step path.

    The elements of ``C(q)`` (2.10) that :func:`euler123_from_elements` reads, formed as
    :func:`quaternion_to_dcm` forms them, so the result equals
    ``dcm_to_euler123(quaternion_to_dcm(q))`` bit for bit.

    Parameters
    ----------
    e1, e2, e3, eta : float
        Quaternion, scalar last; any positive multiple gives the same angles.

    Returns
    -------
    tuple of 3 float
        ``(phi, theta, psi)`` in rad.
    """
    return euler123_from_elements(
        2.0 * (e1 * e2 + e3 * eta), 2.0 * (e1 * e3 - e2 * eta),
        eta * eta - e1 * e1 + e2 * e2 - e3 * e3, 2.0 * (e2 * e3 + e1 * eta),
        2.0 * (e1 * e3 + e2 * eta), 2.0 * (e2 * e3 - e1 * eta), eta * eta - e1 * e1 - e2 * e2 + e3 * e3)


def quaternion_to_euler123(q: np.ndarray) -> np.ndarray:
    """1-2-3 Euler angles of a quaternion, equation (4.10), by :func:`euler123_of_quaternion`.

    Parameters
    ----------
    q : array_like, shape (4,)
        Quaternion, scalar last (used as given, not normalised).

    Returns
    -------
    ndarray, shape (3,)
        ``[phi, theta, psi]`` in rad.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    return np.array(euler123_of_quaternion(e1, e2, e3, eta))


def euler123_to_quaternion(angles: np.ndarray) -> np.ndarray:
    """Quaternion of 1-2-3 Euler angles, as the product of the three axis rotations.

    Parameters
    ----------
    angles : array_like, shape (3,)
        ``[phi, theta, psi]`` in rad.

    Returns
    -------
    ndarray, shape (4,)
        Unit quaternion, scalar last, with ``eta >= 0``.
    """
    phi, theta, psi = (0.5 * float(v) for v in angles)
    q1 = np.array([math.sin(phi), 0.0, 0.0, math.cos(phi)])
    q2 = np.array([0.0, math.sin(theta), 0.0, math.cos(theta)])
    q3 = np.array([0.0, 0.0, math.sin(psi), math.cos(psi)])
    return quaternion_canonical(quaternion_multiply(q3, quaternion_multiply(q2, q1)))


def quaternion_multiply(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Quaternion product with ``C(q (x) p) = C(q) @ C(p)``.

    Parameters
    ----------
    q, p : array_like, shape (4,)
        Quaternions, scalar last.

    Returns
    -------
    ndarray, shape (4,)
    """
    q = np.asarray(q, dtype=float)
    p = np.asarray(p, dtype=float)
    eq, nq = q[:3], q[3]
    ep, np_ = p[:3], p[3]
    vec = nq * ep + np_ * eq - np.cross(eq, ep)
    return np.array([vec[0], vec[1], vec[2], nq * np_ - eq @ ep])


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse for a unit quaternion): ``[-e, eta]``."""
    q = np.asarray(q, dtype=float)
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quaternion_normalize(q: np.ndarray) -> np.ndarray:
    """Quaternion divided by its norm.

    Raises
    ------
    ValueError
        If the norm is zero or not finite.
    """
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"cannot normalise quaternion {q}: its norm is {n}")
    return q / n


def quaternion_canonical(q: np.ndarray) -> np.ndarray:
    """The one of ``q, -q`` (the same attitude) with ``eta >= 0``."""
    q = np.asarray(q, dtype=float)
    return -q if q[3] < 0.0 else q


def omega_matrix(w: np.ndarray) -> np.ndarray:
    """``Omega(w) = [[-[w x], w], [-w^T, 0]]`` of the kinematics ``q' = 0.5 Omega(w) q`` (2.6-2.7).

    Parameters
    ----------
    w : array_like, shape (3,)
        Body rate in rad/s.

    Returns
    -------
    ndarray, shape (4, 4)
    """
    w1, w2, w3 = (float(v) for v in w)
    return np.array(
        [
            [0.0, w3, -w2, w1],
            [-w3, 0.0, w1, w2],
            [w2, -w1, 0.0, w3],
            [-w1, -w2, -w3, 0.0],
        ]
    )


def xi_matrix(q: np.ndarray) -> np.ndarray:
    """``Xi(q) = [[eta I3 + [e x]], [-e^T]]`` (4x3), with ``Omega(w) q = Xi(q) w``.

    Parameters
    ----------
    q : array_like, shape (4,)

    Returns
    -------
    ndarray, shape (4, 3)
    """
    e1, e2, e3, eta = (float(v) for v in q)
    return np.array(
        [
            [eta, -e3, e2],
            [e3, eta, -e1],
            [-e2, e1, eta],
            [-e1, -e2, -e3],
        ]
    )


def quaternion_transition(w: np.ndarray, dt: float) -> np.ndarray:
    """Exact quaternion transition over ``dt`` at constant rate ``w`` (2.8-2.9).

    ``Phi_q = cos(|w| dt / 2) I4 + sin(|w| dt / 2) / |w| Omega(w)``; the limit
    ``|w| -> 0`` is taken through ``sinc`` so a zero rate gives the identity.

    Parameters
    ----------
    w : array_like, shape (3,)
        Body rate in rad/s, held constant over the step.
    dt : float
        Step in s.

    Returns
    -------
    ndarray, shape (4, 4)
    """
    w = np.asarray(w, dtype=float)
    half = 0.5 * dt * math.sqrt(float(w @ w))
    # sin(|w| dt/2)/|w| = (dt/2) sinc(|w| dt/2); np.sinc(x) = sin(pi x)/(pi x)
    s = 0.5 * dt * float(np.sinc(half / math.pi))
    return math.cos(half) * np.eye(4) + s * omega_matrix(w)


def rotation_vector_between(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Small-rotation error of an estimate: the rotation vector of ``C(q_est) C(q_true)^T``.

    Parameters
    ----------
    q_est, q_true : array_like, shape (4,)

    Returns
    -------
    ndarray, shape (3,)
        Rotation vector in rad, in body axes; its norm is the angle between the two
        attitudes in [0, pi], whatever the signs of the quaternions.
    """
    dq = quaternion_canonical(quaternion_multiply(q_est, quaternion_conjugate(q_true)))
    v = dq[:3]
    s = math.sqrt(float(v @ v))
    if s < 1e-300:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, dq[3])
    # C(q_est) = (I - [dtheta x] + ...) C(q_true): dtheta = 2 e for a small dq
    return angle * v / s


def wrap_angle(a):
    """Angle wrapped to (-pi, pi].

    Parameters
    ----------
    a : float or ndarray
        Angle(s) in rad.

    Returns
    -------
    float or ndarray
        The same type as ``a``.
    """
    if isinstance(a, (float, int)):
        # scalar fast path (the per-step code calls this with floats)
        if not math.isfinite(a):
            return math.nan
        r = math.remainder(float(a), _TWO_PI)
        return math.pi if r <= -math.pi else r
    a = np.asarray(a, dtype=float)
    # fmod is exact, and so are the shifts by 2 pi below (Sterbenz), so the array path
    # returns bit for bit what the scalar path (math.remainder, also exact) returns.
    w = np.fmod(a, _TWO_PI)
    w = np.where(w <= -math.pi, w + _TWO_PI, np.where(w > math.pi, w - _TWO_PI, w))
    if np.ndim(w) == 0:
        return float(w)
    return w
