"""Measurement models of the attitude EKF: Euler angles of a quaternion and their Jacobian.

The measurement is the triple of 1-2-3 Euler angles ``y = [phi, theta, psi]`` (4.10), written
through five elements of the attitude matrix ``C(q)`` (2.10) as functions of the quaternion
``q = [e1, e2, e3, eta]`` (scalar last)::

    c11 = eta^2 + e1^2 - e2^2 - e3^2        c21 = 2 (e1 e2 - e3 eta)
    c31 = 2 (e1 e3 + e2 eta)                c32 = 2 (e2 e3 - e1 eta)
    c33 = eta^2 - e1^2 - e2^2 + e3^2

    phi   = atan2(-c32, c33)
    theta = atan2(c31, rho),  rho = sqrt(c32^2 + c33^2)
    psi   = atan2(-c21, c11)

The angles themselves are computed by the project's one conversion,
:func:`fmus.attitude.euler123_of_quaternion` (the same ``phi`` and ``theta``; ``psi`` by an
equal, better conditioned form near gimbal lock); the Jacobian below is that of these formulas.
``theta`` uses ``atan2(c31, rho)``, equal to the document's ``asin(c31)`` on the unit sphere
(``c31^2 + c32^2 + c33^2 = |q|^4``). With this form every angle is a ratio of quadratic forms,
so ``h(s q) = h(q)`` for any ``s > 0`` and the Jacobian satisfies ``H q = 0``: the measurement
cannot see the norm of the quaternion, only its direction, which is what an additive
quaternion EKF with renormalisation needs.

Jacobian (the document's closed forms 4.11-4.23 were lost in extraction; derived here by the
chain rule). Gradients with respect to ``[e1, e2, e3, eta]``::

    grad c11 = 2 [ e1, -e2, -e3,  eta]      grad c21 = 2 [ e2,  e1, -eta, -e3]
    grad c31 = 2 [ e3, eta,  e1,   e2]      grad c32 = 2 [-eta, e3,  e2,  -e1]
    grad c33 = 2 [-e1, -e2,  e3,  eta]

    d phi   = (c32 dc33 - c33 dc32) / (c32^2 + c33^2)
    d psi   = (c21 dc11 - c11 dc21) / (c21^2 + c11^2)
    d theta = (rho dc31 - c31 d rho) / (c31^2 + rho^2),  d rho = (c32 dc32 + c33 dc33) / rho

They are singular at ``theta = +/-90 deg`` (``rho = 0``), as the Euler angles themselves.

The ``accmag`` measurement turns an accelerometer and a magnetometer reading into the same
three angles by TRIAD with gravity first (:func:`euler_from_accmag`).

Plain Python floats inside: these functions run once per filter step on 4 numbers.
"""

from __future__ import annotations

import math

import numpy as np

from .. import testbed
from ..attitude import dcm_to_euler123, euler123_from_elements, euler123_of_quaternion, wrap_angle

__all__ = [
    "euler_measurement",
    "euler_measurement_jacobian",
    "euler_measurement_and_jacobian",
    "triad_attitude",
    "euler_from_accmag",
    "DEFAULT_M_REF",
    "GRAVITY_DIRECTION_REF",
    "MAG_MODES",
    "DOWN_REF",
    "vector_measurement_and_jacobian",
    "vector_pair_model",
    "vectors_measurement",
    "vectors_measurement_jacobian",
    "field_azimuth",
    "heading_jacobian",
    "euler_residual_from_vectors",
    "triad_euler",
]

#: Local geomagnetic field in NED, nT (SPEC.md section 3: about 23 100 nT, I = -38 deg, D = -22 deg)
DEFAULT_M_REF = testbed.M_REF
#: Direction of the specific force at rest in NED: ``-g_ref / |g_ref| = [0, 0, -1]``
GRAVITY_DIRECTION_REF = (0.0, 0.0, -1.0)


def euler_measurement(q) -> tuple[float, float, float]:
    """Predicted measurement ``h(q)``: 1-2-3 Euler angles of a quaternion (4.10).

    Parameters
    ----------
    q : sequence of 4 float
        Quaternion ``[e1, e2, e3, eta]``; any positive multiple gives the same angles.

    Returns
    -------
    tuple of 3 float
        ``(phi, theta, psi)`` in rad.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    return euler123_of_quaternion(e1, e2, e3, eta)


def euler_measurement_and_jacobian(q) -> tuple[tuple[float, float, float], list[list[float]]]:
    """``h(q)`` and its analytic Jacobian ``H_q = dh/dq`` (3x4) in one pass.

    Parameters
    ----------
    q : sequence of 4 float
        Quaternion ``[e1, e2, e3, eta]``.

    Returns
    -------
    angles : tuple of 3 float
        ``(phi, theta, psi)`` in rad.
    H : list of 3 lists of 4 float
        Rows ``d phi/dq, d theta/dq, d psi/dq`` (rad per unit of quaternion component).
    """
    e1, e2, e3, eta = (float(v) for v in q)
    c11 = eta * eta + e1 * e1 - e2 * e2 - e3 * e3
    c21 = 2.0 * (e1 * e2 - e3 * eta)
    c31 = 2.0 * (e1 * e3 + e2 * eta)
    c32 = 2.0 * (e2 * e3 - e1 * eta)
    c33 = eta * eta - e1 * e1 - e2 * e2 + e3 * e3
    rho2 = c32 * c32 + c33 * c33
    rho = math.sqrt(rho2)
    psi2 = c21 * c21 + c11 * c11
    # The gradients of the c_ij are taken divided by 2 (grad c11 / 2 = [e1, -e2, -e3, eta], ...);
    # the 2 goes into the coefficients.
    # d phi = (c32 dc33 - c33 dc32) / rho2
    a32 = -2.0 * c33 / rho2
    a33 = 2.0 * c32 / rho2
    # d theta = (rho2 dc31 - c31 (c32 dc32 + c33 dc33)) / (rho (c31^2 + rho2))
    den = 2.0 / (rho * (c31 * c31 + rho2))
    t31 = rho2 * den
    t32 = -c31 * c32 * den
    t33 = -c31 * c33 * den
    # d psi = (c21 dc11 - c11 dc21) / psi2
    p11 = 2.0 * c21 / psi2
    p21 = -2.0 * c11 / psi2
    H = [
        # grad c32/2 = [-eta, e3, e2, -e1], grad c33/2 = [-e1, -e2, e3, eta]
        [-a32 * eta - a33 * e1, a32 * e3 - a33 * e2, a32 * e2 + a33 * e3, -a32 * e1 + a33 * eta],
        # grad c31/2 = [e3, eta, e1, e2]
        [t31 * e3 - t32 * eta - t33 * e1, t31 * eta + t32 * e3 - t33 * e2,
         t31 * e1 + t32 * e2 + t33 * e3, t31 * e2 - t32 * e1 + t33 * eta],
        # grad c11/2 = [e1, -e2, -e3, eta], grad c21/2 = [e2, e1, -eta, -e3]
        [p11 * e1 + p21 * e2, -p11 * e2 + p21 * e1, -p11 * e3 - p21 * eta, p11 * eta - p21 * e3],
    ]
    return euler123_of_quaternion(e1, e2, e3, eta), H


def euler_measurement_jacobian(q) -> np.ndarray:
    """Analytic Jacobian ``H_q = dh/dq`` (3x4) of :func:`euler_measurement`.

    Parameters
    ----------
    q : sequence of 4 float
        Quaternion ``[e1, e2, e3, eta]``, away from ``theta = +/-90 deg``.

    Returns
    -------
    ndarray, shape (3, 4)
    """
    return np.array(euler_measurement_and_jacobian(q)[1])


def triad_attitude(b1, b2, r1, r2) -> np.ndarray:
    """Attitude matrix (reference -> body) by TRIAD, the first pair exact.

    ``C`` maps ``r1`` onto the direction of ``b1`` exactly and puts ``r2`` in the plane of
    ``b1, b2``: ``C = [t1b t2b t3b] [t1r t2r t3r]^T`` with ``t1 = v1/|v1|``,
    ``t2 = (v1 x v2)/|v1 x v2|``, ``t3 = t1 x t2``.

    Parameters
    ----------
    b1, b2 : array_like, shape (3,)
        The two vectors measured in body axes (any length).
    r1, r2 : array_like, shape (3,)
        The same two vectors in the reference frame.

    Returns
    -------
    ndarray, shape (3, 3)

    Raises
    ------
    ValueError
        If a vector is zero or the two vectors of a pair are parallel (no attitude).
    """
    def triad(v1, v2):
        v1 = np.asarray(v1, dtype=float)
        v2 = np.asarray(v2, dtype=float)
        n1 = math.sqrt(float(v1 @ v1))
        c = np.cross(v1, v2)
        n2 = math.sqrt(float(c @ c))
        if not (n1 > 0.0 and n2 > 1e-12 * n1 * math.sqrt(float(v2 @ v2)) and math.isfinite(n2)):
            raise ValueError("TRIAD needs two finite, non-zero, non-parallel vectors")
        t1 = v1 / n1
        t2 = c / n2
        return np.column_stack((t1, t2, np.cross(t1, t2)))

    return triad(b1, b2) @ triad(r1, r2).T


def euler_from_accmag(f_body, m_body, m_ref=DEFAULT_M_REF) -> np.ndarray:
    """1-2-3 Euler angles from an accelerometer and a magnetometer reading (``accmag``).

    TRIAD with gravity first: the specific force at rest ``f = C (-g_ref)`` (NED,
    ``g_ref = [0, 0, 1] g``) is matched exactly to ``[0, 0, -1]``, the magnetic field
    ``m = C m_ref`` fixes the rotation about it; the angles are those of the resulting ``C``
    (SPEC.md section 2), so noise-free readings give back the true angles to rounding.

    Note that with the 1-2-3 sequence ``phi`` and ``theta`` come from the third row of ``C``
    (the body z axis in NED), which needs both vectors: gravity alone fixes ``phi, theta``
    only for ``psi = 0``. The accelerometer noise therefore reaches all three angles.

    Parameters
    ----------
    f_body : array_like, shape (3,)
        Specific force in body axes (any unit, e.g. g).
    m_body : array_like, shape (3,)
        Magnetic field in body axes (any unit, the same as ``m_ref``).
    m_ref : array_like, shape (3,)
        Magnetic field in NED (default :data:`DEFAULT_M_REF`, nT).

    Returns
    -------
    ndarray, shape (3,)
        ``[phi, theta, psi]`` in rad.

    Raises
    ------
    ValueError
        If a reading is zero or the two are parallel.
    """
    return dcm_to_euler123(triad_attitude(f_body, m_body, GRAVITY_DIRECTION_REF, m_ref))


# -- the vectors measurement ----------------------------------------------------------------
#
# The accelerometer and magnetometer directions themselves (the document's proposed
# improvement, SPEC.md section 8). For a reference direction ``r`` (NED, unit) the predicted
# body direction is ``h(q) = C(q) r / |q|^2``: ``C(q) r`` is a quadratic form in ``q``, so the
# division makes ``h(s q) = h(q)`` and ``H q = 0`` exactly, as for the Euler angles. With
# ``g(q) = C(q) r = (eta^2 - e.e) r + 2 e (e.r) - 2 eta (e x r)`` (2.10)::
#
#     dg/de   = 2 [(e.r) I3 + e r^T - r e^T + eta [r x]]      (3x3)
#     dg/deta = 2 [eta r - e x r]                              (3x1)
#     H = (J - 2 h q^T) / |q|^2,  J = [dg/de, dg/deta]
#
# The magnetometer can instead be used for heading only (``mag_mode = "heading"``): the
# residual is the azimuth of the measured field, expressed in NED through the prior
# estimate, minus the azimuth (declination) of the reference field; it is applied along
# ``H_psi = 2 (a (x)_H q)^T``, ``a = [0, 0, 1]`` the NED down axis and ``(x)_H`` the Hamilton
# product with ``q`` read as ``(eta, e)``. A rotation of the estimate by ``d`` about the
# vertical changes that azimuth by exactly ``d``, and ``H_psi`` gives ``d`` for it and 0 for
# any rotation about a horizontal axis: the magnetometer then corrects heading only and a
# disturbed inclination of the field (indoors) cannot tilt the estimate. It is a decoupled
# update by design: the azimuth computed through the prior does depend on the prior's tilt
# (with the factor tan(dip)); that dependence is deliberately left out of ``H_psi``.

MAG_MODES = ("full", "heading")
#: Down axis of NED, about which the heading is measured
DOWN_REF = (0.0, 0.0, 1.0)


def vector_measurement_and_jacobian(q, r) -> tuple[tuple[float, float, float], list[list[float]]]:
    """Predicted body direction ``h(q) = C(q) r / |q|^2`` and its Jacobian ``dh/dq`` (3x4).

    Parameters
    ----------
    q : sequence of 4 float
        Quaternion ``[e1, e2, e3, eta]`` (any non-zero norm).
    r : sequence of 3 float
        Reference direction in NED (unit for a unit ``h``).

    Returns
    -------
    h : tuple of 3 float
    H : list of 3 lists of 4 float
        ``H q = 0``.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    r1, r2, r3 = (float(v) for v in r)
    n2 = e1 * e1 + e2 * e2 + e3 * e3 + eta * eta
    inv = 1.0 / n2
    er = e1 * r1 + e2 * r2 + e3 * r3
    # e x r
    x1, x2, x3 = e2 * r3 - e3 * r2, e3 * r1 - e1 * r3, e1 * r2 - e2 * r1
    k = eta * eta - (e1 * e1 + e2 * e2 + e3 * e3)
    g1 = k * r1 + 2.0 * (e1 * er - eta * x1)
    g2 = k * r2 + 2.0 * (e2 * er - eta * x2)
    g3 = k * r3 + 2.0 * (e3 * er - eta * x3)
    h1, h2, h3 = g1 * inv, g2 * inv, g3 * inv
    # J_e = 2 [(e.r) I + e r^T - r e^T + eta [r x]],  [r x] = [[0,-r3,r2],[r3,0,-r1],[-r2,r1,0]]
    J = [
        [2.0 * (er + e1 * r1 - r1 * e1), 2.0 * (e1 * r2 - r1 * e2 - eta * r3), 2.0 * (e1 * r3 - r1 * e3 + eta * r2),
         2.0 * (eta * r1 - x1)],
        [2.0 * (e2 * r1 - r2 * e1 + eta * r3), 2.0 * (er + e2 * r2 - r2 * e2), 2.0 * (e2 * r3 - r2 * e3 - eta * r1),
         2.0 * (eta * r2 - x2)],
        [2.0 * (e3 * r1 - r3 * e1 - eta * r2), 2.0 * (e3 * r2 - r3 * e2 + eta * r1), 2.0 * (er + e3 * r3 - r3 * e3),
         2.0 * (eta * r3 - x3)],
    ]
    q4 = (e1, e2, e3, eta)
    H = [[(J[i][j] - 2.0 * hi * q4[j]) * inv for j in range(4)] for i, hi in enumerate((h1, h2, h3))]
    return (h1, h2, h3), H


def _direction_terms(q, r2, jacobian: bool = True) -> tuple:
    """What both vector models share: ``C(q) r / |q|^2`` for ``r1 = (0, 0, -1)`` and ``r2``, the
    accelerometer rows of the Jacobian (12) and the intermediate terms of the field's rows; with
    ``jacobian=False`` the two directions only (the MEKF's update, whose Jacobian is a cross product)."""
    e1, e2, e3, eta = q
    r1_, r2_, r3_ = r2
    n2 = e1 * e1 + e2 * e2 + e3 * e3 + eta * eta
    inv = 1.0 / n2
    k = eta * eta - (e1 * e1 + e2 * e2 + e3 * e3)
    # r = (0, 0, -1): e.r = -e3, e x r = (-e2, e1, 0)
    a1 = 2.0 * (eta * e2 - e1 * e3) * inv
    a2 = -2.0 * (e2 * e3 + eta * e1) * inv
    a3 = (-k - 2.0 * e3 * e3) * inv
    # r2 general
    er = e1 * r1_ + e2 * r2_ + e3 * r3_
    x1, x2, x3 = e2 * r3_ - e3 * r2_, e3 * r1_ - e1 * r3_, e1 * r2_ - e2 * r1_
    b1 = (k * r1_ + 2.0 * (e1 * er - eta * x1)) * inv
    b2 = (k * r2_ + 2.0 * (e2 * er - eta * x2)) * inv
    b3 = (k * r3_ + 2.0 * (e3 * er - eta * x3)) * inv
    if not jacobian:
        return (a1, a2, a3), (b1, b2, b3)
    t1, t2, t3, t4 = 2.0 * e1 * inv, 2.0 * e2 * inv, 2.0 * e3 * inv, 2.0 * eta * inv
    i2 = 2.0 * inv
    # J / 2 for r1 = (0, 0, -1): (e.r) I + e r^T - r e^T + eta [r x] and eta r - e x r,
    # [r x] = [[0, 1, 0], [-1, 0, 0], [0, 0, 0]]; row i of H is (J_i / 2) i2 - h_i t
    H_acc = (-e3 * i2 - a1 * t1, eta * i2 - a1 * t2, -e1 * i2 - a1 * t3, e2 * i2 - a1 * t4,
             -eta * i2 - a2 * t1, -e3 * i2 - a2 * t2, -e2 * i2 - a2 * t3, -e1 * i2 - a2 * t4,
             e1 * i2 - a3 * t1, e2 * i2 - a3 * t2, -e3 * i2 - a3 * t3, -eta * i2 - a3 * t4)
    return (a1, a2, a3), H_acc, (b1, b2, b3), (er, x1, x2, x3, t1, t2, t3, t4, i2)


def vector_pair_model(q, r2) -> tuple[tuple, tuple]:
    """Both directions in one pass, flat: ``h = (h1, h2)`` (6) and ``H`` (6x4, row-major, 24).

    The same numbers as two calls of :func:`vector_measurement_and_jacobian` with
    ``r1 = [0, 0, -1]`` and ``r2``, written out for speed (the filter calls it per sample).
    """
    e1, e2, e3, eta = q
    r1_, r2_, r3_ = r2
    h_acc, H_acc, h_mag, (er, x1, x2, x3, t1, t2, t3, t4, i2) = _direction_terms(q, r2)
    jb = ((er, e1 * r2_ - r1_ * e2 - eta * r3_, e1 * r3_ - r1_ * e3 + eta * r2_, eta * r1_ - x1),
          (e2 * r1_ - r2_ * e1 + eta * r3_, er, e2 * r3_ - r2_ * e3 - eta * r1_, eta * r2_ - x2),
          (e3 * r1_ - r3_ * e1 - eta * r2_, e3 * r2_ - r3_ * e2 + eta * r1_, er, eta * r3_ - x3))
    H = list(H_acc)
    for hi, row in zip(h_mag, jb):
        H += [row[0] * i2 - hi * t1, row[1] * i2 - hi * t2, row[2] * i2 - hi * t3, row[3] * i2 - hi * t4]
    return h_acc + h_mag, tuple(H)


def heading_mode_model(q, r2, m_body) -> tuple:
    """What the ``heading`` mode needs per sample, in one pass over ``q``.

    Returns ``(h_acc, H_acc, h_mag, azimuth, H_psi)``: the predicted accelerometer direction
    (3) and its Jacobian (3x4, row-major, 12), the predicted field direction (3, for the
    residual output), the azimuth of ``m_body`` seen through ``q`` (rad) and the heading row
    (4). Bit for bit the numbers of :func:`vector_pair_model` (its first three rows and its
    field direction), :func:`field_azimuth` and :func:`heading_jacobian`, written once for
    speed (the filter calls it per sample).
    """
    e1, e2, e3, eta = q
    mx, my, mz = m_body
    h_acc, H_acc, h_mag, _ = _direction_terms(q, r2)
    # the heading row as heading_jacobian
    j = 2.0 / (e1 * e1 + e2 * e2 + e3 * e3 + eta * eta)
    return h_acc, H_acc, h_mag, _azimuth(e1, e2, e3, eta, mx, my, mz), ((-e2) * j, e1 * j, eta * j, -e3 * j)


def vectors_measurement(q, m_ref=DEFAULT_M_REF) -> np.ndarray:
    """``h(q) = [C(q) r1, C(q) r2] / |q|^2`` (6): the predicted accelerometer and magnetometer directions.

    ``r1 = [0, 0, -1]`` (the specific force at rest points up), ``r2 = m_ref / |m_ref|``.
    """
    r2 = np.asarray(m_ref, dtype=float)
    r2 = r2 / math.sqrt(float(r2 @ r2))
    return np.concatenate((vector_measurement_and_jacobian(q, GRAVITY_DIRECTION_REF)[0],
                           vector_measurement_and_jacobian(q, r2)[0]))


def vectors_measurement_jacobian(q, m_ref=DEFAULT_M_REF) -> np.ndarray:
    """Analytic Jacobian (6x4) of :func:`vectors_measurement`."""
    r2 = np.asarray(m_ref, dtype=float)
    r2 = r2 / math.sqrt(float(r2 @ r2))
    return np.vstack((vector_measurement_and_jacobian(q, GRAVITY_DIRECTION_REF)[1],
                      vector_measurement_and_jacobian(q, r2)[1]))


def field_azimuth(q, m_body) -> float:
    """Azimuth (rad, from north towards east) of a body vector expressed in NED through ``q``.

    ``m_ned = C(q)^T m_body``; returns ``atan2(m_e, m_n)``.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    mx, my, mz = (float(v) for v in m_body)
    return _azimuth(e1, e2, e3, eta, mx, my, mz)


def _azimuth(e1: float, e2: float, e3: float, eta: float, mx: float, my: float, mz: float) -> float:
    # first two rows of C^T (columns of C): C^T[0] = (c11, c21, c31), C^T[1] = (c12, c22, c32)
    c11 = eta * eta + e1 * e1 - e2 * e2 - e3 * e3
    c21 = 2.0 * (e1 * e2 - e3 * eta)
    c31 = 2.0 * (e1 * e3 + e2 * eta)
    c12 = 2.0 * (e1 * e2 + e3 * eta)
    c22 = eta * eta - e1 * e1 + e2 * e2 - e3 * e3
    c32 = 2.0 * (e2 * e3 - e1 * eta)
    return math.atan2(c12 * mx + c22 * my + c32 * mz, c11 * mx + c21 * my + c31 * mz)


def heading_jacobian(q) -> list[float]:
    """``H_psi = 2 (a (x)_H q)^T / |q|^2`` (1x4), ``a`` = NED down: the heading row of the ``heading`` mode.

    For ``q`` read as the Hamilton quaternion ``(eta, e)`` (numerically the body -> NED
    rotation), ``a (x)_H q`` has scalar part ``-a.e`` and vector part ``eta a + a x e``.
    Returned in the state order ``[e1, e2, e3, eta]``.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    inv = 2.0 / (e1 * e1 + e2 * e2 + e3 * e3 + eta * eta)
    # a = (0, 0, 1): a x e = (-e2, e1, 0), a.e = e3
    return [(-e2) * inv, e1 * inv, eta * inv, -e3 * inv]


def _triad_frame(v1, v2):
    """Columns t1 = v1/|v1|, t2 = (v1 x v2)/|.|, t3 = t1 x t2 as three float triples, or None."""
    a1, a2, a3 = v1
    b1, b2, b3 = v2
    n1 = math.sqrt(a1 * a1 + a2 * a2 + a3 * a3)
    c1, c2, c3 = a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1
    n2 = math.sqrt(c1 * c1 + c2 * c2 + c3 * c3)
    nb = math.sqrt(b1 * b1 + b2 * b2 + b3 * b3)
    if not (n1 > 0.0 and n2 > 1e-12 * n1 * nb and math.isfinite(n2)):
        return None
    t1 = (a1 / n1, a2 / n1, a3 / n1)
    t2 = (c1 / n2, c2 / n2, c3 / n2)
    t3 = (t1[1] * t2[2] - t1[2] * t2[1], t1[2] * t2[0] - t1[0] * t2[2], t1[0] * t2[1] - t1[1] * t2[0])
    return t1, t2, t3


def triad_euler(f_body, m_body, m_ref=DEFAULT_M_REF):
    """:func:`euler_from_accmag` written with floats (the same angles to rounding), or None if undefined."""
    b = _triad_frame(tuple(float(v) for v in f_body), tuple(float(v) for v in m_body))
    r = _triad_frame(GRAVITY_DIRECTION_REF, tuple(float(v) for v in m_ref))
    if b is None or r is None:
        return None
    (b1, b2, b3), (r1, r2, r3) = b, r

    def c(i, j):  # C = sum_k t_k^b (t_k^r)^T
        return b1[i] * r1[j] + b2[i] * r2[j] + b3[i] * r3[j]

    return euler123_from_elements(c(0, 1), c(0, 2), c(1, 1), c(1, 2), c(2, 0), c(2, 1), c(2, 2))


def euler_residual_from_vectors(q, f_body, m_body, m_ref=DEFAULT_M_REF) -> tuple[float, float, float]:
    """The residual of a ``vectors`` update shown as angles: ``wrap(a_triad - h(q))``.

    ``a_triad`` are the 1-2-3 angles of the TRIAD attitude of the two measured vectors (what
    ``accmag`` would measure, :func:`triad_euler`), ``h(q)`` the angles of the prior. Zeros
    if TRIAD is not defined (parallel or zero vectors).
    """
    a = triad_euler(f_body, m_body, m_ref)
    if a is None:
        return (0.0, 0.0, 0.0)
    h = euler_measurement(q)
    return (wrap_angle(a[0] - h[0]), wrap_angle(a[1] - h[1]), wrap_angle(a[2] - h[2]))
