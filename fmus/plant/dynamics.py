"""Rigid-body attitude dynamics of the air-bearing table, with on/off gas valves (SPEC.md section 3).

State ``(q, w)``: the quaternion ``q = [e1, e2, e3, eta]`` (scalar last, reference -> body)
and the body rate ``w`` (rad/s, body axes). Equations::

    q' = 0.5 Omega(w) q                      kinematics (2.5)
    w' = J^-1 (T - w x J w)                  Euler's equations (2.20), full inertia tensor J
    T  = T_q * (valve torque) + T_dist       (2.21) plus a disturbance

A command ``u_i`` in [-1, 1] is a duty cycle: valve ``i`` gives ``T_q sgn(u_i)`` for the first
``|u_i| dt`` of the step and nothing after. The step is split at the sorted switch times into
segments of constant torque, and each segment is integrated by classical fourth-order
Runge-Kutta on the 7-state with a number of substeps chosen from ``|w| h`` (the rotation angle of
a substep), so a switch inside the step is integrated exactly rather than smeared.

Everything per step is plain Python floats: on 3-vectors numpy's per-call overhead (about 1 us)
costs more than the arithmetic. numpy is used only once, to check and invert the inertia.

Inertia convention: ``J_xy``, ``J_xz``, ``J_yz`` are the off-diagonal *elements* of the tensor,
``J = [[J_xx, J_xy, J_xz], [J_xy, J_yy, J_yz], [J_xz, J_yz, J_zz]]`` (so ``J_xy = -int x y dm``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .. import testbed
from ..attitude import euler123_to_quaternion
from ..errors import ParameterError, require_finite, require_positive

__all__ = [
    "DEFAULT_INERTIA",
    "DEFAULT_T_Q",
    "MAX_SUBSTEP_ANGLE",
    "RigidBody",
    "inertia_matrix",
    "rigid_body_derivatives",
    "valve_schedule",
    "propagate_constant_torque",
    "propagate",
    "AttitudePlant",
]

#: ``(J_xx, J_yy, J_zz, J_xy, J_xz, J_yz)`` of the document's chapter 6, kg m^2
DEFAULT_INERTIA = testbed.INERTIA
#: Torque magnitude per axis at 2 bar (2.21-2.22), N m
DEFAULT_T_Q = testbed.T_Q
#: Largest rotation angle ``|w| h`` (rad) of one Runge-Kutta substep. RK4's local error goes
#: as the fifth power of it; at 0.02 rad it is about 1e-11, three decades below the 1e-8
#: required per step, and a 600 s torque-free run keeps energy to about 1e-11.
MAX_SUBSTEP_ANGLE = 0.02

State = tuple  # (e1, e2, e3, eta, w1, w2, w3), Python floats

_INERTIA_NAMES = ("J_xx", "J_yy", "J_zz", "J_xy", "J_xz", "J_yz")


def inertia_matrix(J_xx: float, J_yy: float, J_zz: float, J_xy: float = 0.0, J_xz: float = 0.0,
                   J_yz: float = 0.0) -> np.ndarray:
    """The symmetric inertia tensor (kg m^2) from its six elements.

    Returns
    -------
    ndarray, shape (3, 3)
        ``[[J_xx, J_xy, J_xz], [J_xy, J_yy, J_yz], [J_xz, J_yz, J_zz]]``.
    """
    return np.array([[J_xx, J_xy, J_xz], [J_xy, J_yy, J_yz], [J_xz, J_yz, J_zz]], dtype=float)


@dataclass(frozen=True)
class RigidBody:
    """Validated mass properties and actuator of the table.

    Attributes
    ----------
    J : tuple of 9 float
        Inertia tensor, row-major, kg m^2.
    J_inv : tuple of 9 float
        Its inverse, row-major, 1/(kg m^2).
    T_q : float
        Valve torque magnitude per axis, N m.
    principal_moments : tuple of 3 float
        Eigenvalues of ``J``, ascending, kg m^2.
    """

    J: tuple
    J_inv: tuple
    T_q: float
    principal_moments: tuple

    @classmethod
    def from_parameters(cls, J_xx: float = DEFAULT_INERTIA[0], J_yy: float = DEFAULT_INERTIA[1],
                        J_zz: float = DEFAULT_INERTIA[2], J_xy: float = 0.0, J_xz: float = 0.0,
                        J_yz: float = 0.0, T_q: float = DEFAULT_T_Q) -> "RigidBody":
        """Check the FMU's parameters and precompute the inverse inertia.

        Raises
        ------
        ParameterError
            If an element is not finite, ``J`` is not positive definite, its principal
            moments break the triangle inequality (each <= the sum of the other two, with a
            relative slack of 1e-12 so a flat plate passes), or ``T_q <= 0``.
        """
        values = [require_finite(n, v) for n, v in zip(_INERTIA_NAMES, (J_xx, J_yy, J_zz, J_xy, J_xz, J_yz))]
        for name, v in zip(_INERTIA_NAMES[:3], values[:3]):
            if not v > 0.0:
                raise ParameterError(name, v, "> 0 (a moment of inertia, kg m2)")
        J = inertia_matrix(*values)
        moments = np.linalg.eigvalsh(J)
        if not moments[0] > 0.0:
            # the diagonal is positive, so the products of inertia are too large: name the largest
            k = max(range(3, 6), key=lambda i: abs(values[i]))
            raise ParameterError(
                _INERTIA_NAMES[k], values[k],
                f"small enough for a positive definite inertia tensor (with J_xy J_xz J_yz = "
                f"{values[3]:.6g} {values[4]:.6g} {values[5]:.6g} its smallest principal moment is "
                f"{moments[0]:.6g} kg m2)")
        a, b, c = (float(m) for m in moments)
        if c > (a + b) * (1.0 + 1e-12):
            if not any(values[3:]):
                # principal axes are the body axes: the largest diagonal element is to blame
                k = max(range(3), key=values.__getitem__)
                name, value = _INERTIA_NAMES[k], values[k]
            else:
                name, value = "J (J_xx J_yy J_zz J_xy J_xz J_yz)", tuple(values)
            raise ParameterError(
                name, value,
                f"an inertia whose principal moments satisfy the triangle inequality (each <= the sum "
                f"of the other two); they are ({a:.6g}, {b:.6g}, {c:.6g}) kg m2 and {c:.6g} > {a + b:.6g}")
        T_q = require_positive("T_q", T_q)
        J_inv = np.linalg.inv(J)
        return cls(J=tuple(float(x) for x in J.ravel()), J_inv=tuple(float(x) for x in J_inv.ravel()),
                   T_q=T_q, principal_moments=(a, b, c))


def rigid_body_derivatives(q: Sequence[float], w: Sequence[float], torque: Sequence[float],
                           body: RigidBody) -> tuple[np.ndarray, np.ndarray]:
    """Time derivatives of the state, ``q' = 0.5 Omega(w) q`` and ``w' = J^-1 (T - w x J w)``.

    A readable numpy version, for tests and for anyone who wants the right-hand side; the
    integrator uses an equivalent scalar closure.

    Parameters
    ----------
    q : array_like, shape (4,)
        Quaternion, scalar last.
    w : array_like, shape (3,)
        Body rate, rad/s.
    torque : array_like, shape (3,)
        Total torque in body axes, N m.
    body : RigidBody

    Returns
    -------
    q_dot : ndarray, shape (4,)
    w_dot : ndarray, shape (3,), rad/s^2
    """
    q = np.asarray(q, dtype=float)
    w = np.asarray(w, dtype=float)
    J = np.array(body.J).reshape(3, 3)
    J_inv = np.array(body.J_inv).reshape(3, 3)
    e, eta = q[:3], q[3]
    q_dot = 0.5 * np.concatenate([eta * w - np.cross(w, e), [-(w @ e)]])
    w_dot = J_inv @ (np.asarray(torque, dtype=float) - np.cross(w, J @ w))
    return q_dot, w_dot


def _make_rk4(body: RigidBody) -> Callable[..., State]:
    """RK4 over one constant-torque segment, with the inertia bound in closure cells (fast)."""
    j11, j12, j13, j21, j22, j23, j31, j32, j33 = body.J
    i11, i12, i13, i21, i22, i23, i31, i32, i33 = body.J_inv
    # bound on |w'| from the torque alone, per unit torque norm (largest |J^-1| row sum)
    inv_norm = max(abs(i11) + abs(i12) + abs(i13), abs(i21) + abs(i22) + abs(i23), abs(i31) + abs(i32) + abs(i33))

    def deriv(e1, e2, e3, eta, w1, w2, w3, t1, t2, t3):
        h1 = j11 * w1 + j12 * w2 + j13 * w3
        h2 = j21 * w1 + j22 * w2 + j23 * w3
        h3 = j31 * w1 + j32 * w2 + j33 * w3
        r1 = t1 - (w2 * h3 - w3 * h2)
        r2 = t2 - (w3 * h1 - w1 * h3)
        r3 = t3 - (w1 * h2 - w2 * h1)
        return (0.5 * (w3 * e2 - w2 * e3 + w1 * eta),
                0.5 * (w1 * e3 - w3 * e1 + w2 * eta),
                0.5 * (w2 * e1 - w1 * e2 + w3 * eta),
                -0.5 * (w1 * e1 + w2 * e2 + w3 * e3),
                i11 * r1 + i12 * r2 + i13 * r3,
                i21 * r1 + i22 * r2 + i23 * r3,
                i31 * r1 + i32 * r2 + i33 * r3)

    def rk4(state: State, t1: float, t2: float, t3: float, h: float) -> State:
        e1, e2, e3, eta, w1, w2, w3 = state
        # |w| may grow under torque over the segment: bound it at the end
        w_max = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3) + inv_norm * (abs(t1) + abs(t2) + abs(t3)) * h
        n = int(w_max * h / MAX_SUBSTEP_ANGLE) + 1
        hh = h / n
        h2 = 0.5 * hh
        h6 = hh / 6.0
        for _ in range(n):
            a0, a1, a2, a3, a4, a5, a6 = deriv(e1, e2, e3, eta, w1, w2, w3, t1, t2, t3)
            b0, b1, b2, b3, b4, b5, b6 = deriv(e1 + h2 * a0, e2 + h2 * a1, e3 + h2 * a2, eta + h2 * a3,
                                               w1 + h2 * a4, w2 + h2 * a5, w3 + h2 * a6, t1, t2, t3)
            c0, c1, c2, c3, c4, c5, c6 = deriv(e1 + h2 * b0, e2 + h2 * b1, e3 + h2 * b2, eta + h2 * b3,
                                               w1 + h2 * b4, w2 + h2 * b5, w3 + h2 * b6, t1, t2, t3)
            d0, d1, d2, d3, d4, d5, d6 = deriv(e1 + hh * c0, e2 + hh * c1, e3 + hh * c2, eta + hh * c3,
                                               w1 + hh * c4, w2 + hh * c5, w3 + hh * c6, t1, t2, t3)
            e1 += h6 * (a0 + 2.0 * (b0 + c0) + d0)
            e2 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
            e3 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
            eta += h6 * (a3 + 2.0 * (b3 + c3) + d3)
            w1 += h6 * (a4 + 2.0 * (b4 + c4) + d4)
            w2 += h6 * (a5 + 2.0 * (b5 + c5) + d5)
            w3 += h6 * (a6 + 2.0 * (b6 + c6) + d6)
        # RK4 does not keep |q| = 1 exactly; the drift is ~1e-12 per segment
        s = 1.0 / math.sqrt(e1 * e1 + e2 * e2 + e3 * e3 + eta * eta)
        return (e1 * s, e2 * s, e3 * s, eta * s, w1, w2, w3)

    return rk4


_RK4_CACHE: dict[RigidBody, Callable[..., State]] = {}


def _integrator(body: RigidBody) -> Callable[..., State]:
    rk4 = _RK4_CACHE.get(body)
    if rk4 is None:
        if len(_RK4_CACHE) > 64:  # a long session with many bodies: do not grow for ever
            _RK4_CACHE.clear()
        rk4 = _RK4_CACHE[body] = _make_rk4(body)
    return rk4


def _clip(u: float) -> float:
    return 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)


def valve_schedule(u: Sequence[float], dt: float) -> list[tuple[float, float, float, float]]:
    """Split one step into segments of constant valve state.

    Parameters
    ----------
    u : sequence of 3 float
        Commands, already clipped to [-1, 1].
    dt : float
        Step, s.

    Returns
    -------
    list of (duration, s_x, s_y, s_z)
        Consecutive segments covering ``[0, dt]``; ``s_i`` in {-1, 0, +1} is the valve's torque
        sign on the segment. Valve ``i`` is open on ``[0, |u_i| dt)``.
    """
    ux, uy, uz = u
    open_x, open_y, open_z = abs(ux) * dt, abs(uy) * dt, abs(uz) * dt
    sx = 1.0 if ux > 0.0 else (-1.0 if ux < 0.0 else 0.0)
    sy = 1.0 if uy > 0.0 else (-1.0 if uy < 0.0 else 0.0)
    sz = 1.0 if uz > 0.0 else (-1.0 if uz < 0.0 else 0.0)
    ends = sorted({t for t in (open_x, open_y, open_z) if 0.0 < t < dt})
    ends.append(dt)
    segments = []
    start = 0.0
    for end in ends:
        # a valve is open on the whole segment iff it closes at or after the segment's end
        segments.append((end - start, sx if open_x >= end else 0.0, sy if open_y >= end else 0.0,
                         sz if open_z >= end else 0.0))
        start = end
    return segments


def propagate_constant_torque(state: State, torque: Sequence[float], h: float, body: RigidBody) -> State:
    """Propagate ``(q, w)`` over ``h`` seconds under a constant body torque.

    Parameters
    ----------
    state : tuple of 7 float
        ``(e1, e2, e3, eta, w_x, w_y, w_z)``.
    torque : sequence of 3 float
        Body-axes torque, N m.
    h : float
        Duration, s (>= 0).
    body : RigidBody

    Returns
    -------
    tuple of 7 float
        The state at the end, quaternion renormalised.
    """
    t1, t2, t3 = torque
    return _integrator(body)(tuple(state), float(t1), float(t2), float(t3), float(h))


def propagate(state: State, u: Sequence[float], torque_dist: Sequence[float], dt: float,
              body: RigidBody) -> State:
    """Propagate ``(q, w)`` over one communication step under duty-cycle valve commands.

    Parameters
    ----------
    state : tuple of 7 float
        ``(e1, e2, e3, eta, w_x, w_y, w_z)`` at the start of the step.
    u : sequence of 3 float
        Valve commands; clipped to [-1, 1]; valve ``i`` is open for ``|u_i| dt`` from the start.
    torque_dist : sequence of 3 float
        Disturbance torque in body axes, constant over the step, N m.
    dt : float
        Step, s.
    body : RigidBody

    Returns
    -------
    tuple of 7 float
        The state at the end of the step.
    """
    rk4 = _integrator(body)
    T_q = body.T_q
    d1, d2, d3 = torque_dist
    u = (_clip(u[0]), _clip(u[1]), _clip(u[2]))
    for h, s1, s2, s3 in valve_schedule(u, dt):
        if h > 0.0:
            state = rk4(state, T_q * s1 + d1, T_q * s2 + d2, T_q * s3 + d3, h)
    return state


class AttitudePlant:
    """The table's true motion: state, valve bookkeeping and the step.

    Parameters
    ----------
    body : RigidBody
    angles0 : sequence of 3 float
        Initial 1-2-3 Euler angles ``(phi, theta, psi)``, rad.
    w0 : sequence of 3 float
        Initial body rate, rad/s.

    Attributes
    ----------
    state : tuple of 7 float
        ``(e1, e2, e3, eta, w_x, w_y, w_z)`` now.
    valve_time : list of 3 float
        Cumulative valve-open time per axis since the start, s.
    torque_avg : tuple of 3 float
        Control torque averaged over the last step, N m (``T_q u`` with ``u`` clipped).
    """

    def __init__(self, body: RigidBody, angles0: Sequence[float] = (0.0, 0.0, 0.0),
                 w0: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.body = body
        q0 = euler123_to_quaternion(np.array([float(a) for a in angles0]))
        self.state: State = (float(q0[0]), float(q0[1]), float(q0[2]), float(q0[3]),
                             float(w0[0]), float(w0[1]), float(w0[2]))
        self.valve_time = [0.0, 0.0, 0.0]
        self.torque_avg = (0.0, 0.0, 0.0)
        self._rk4 = _integrator(body)

    def __getstate__(self) -> dict:
        # the integrator is a closure (not picklable): saved states rebuild it from the body
        state = self.__dict__.copy()
        del state["_rk4"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._rk4 = _integrator(self.body)

    def step(self, u: Sequence[float], torque_dist: Sequence[float], dt: float,
             torque_scale: float = 1.0) -> State:
        """Advance one step of ``dt`` seconds; see :func:`propagate`. Returns the new state.

        ``torque_scale`` multiplies ``T_q`` over the step (a tank's falling pressure,
        :mod:`.gas`); 1.0 leaves it exactly as it is.
        """
        ux, uy, uz = _clip(u[0]), _clip(u[1]), _clip(u[2])
        T_q = self.body.T_q * torque_scale
        d1, d2, d3 = torque_dist
        state = self.state
        rk4 = self._rk4
        for h, s1, s2, s3 in valve_schedule((ux, uy, uz), dt):
            if h > 0.0:
                state = rk4(state, T_q * s1 + d1, T_q * s2 + d2, T_q * s3 + d3, h)
        self.state = state
        vt = self.valve_time
        vt[0] += abs(ux) * dt
        vt[1] += abs(uy) * dt
        vt[2] += abs(uz) * dt
        self.torque_avg = (T_q * ux, T_q * uy, T_q * uz)
        return state
