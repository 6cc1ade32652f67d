"""Minimum-time manoeuvre of a double integrator with bounded torque, with a dead band (issue #20).

Per axis, ``e`` the wrapped angle error, ``w`` the rate and ``alpha = T_q / J_ii`` the
largest angular acceleration. The time-optimal law of ``e'' = alpha u``, ``|u| <= 1``,
switches once, on the curve ``e = -w|w| / (2 alpha)``::

    u = -sgn(e + w|w| / (2 alpha))

Sampled at 20 Hz with noisy rates, that law chatters: a braking step overshoots the curve,
the state falls inside it and the law accelerates again, and near the origin the sign
flips with the gyro's noise (0.32 deg/s, against the last rates of a manoeuvre of a few
hundredths of a deg/s). Our rule (the predecessor work the document cites is not available):

1. **A rate observer.** The law does not use the raw rate: ``w_hat`` is predicted with the
   law's own torque impulse (``alpha_true d h`` per step, exact for a rigid body with no
   disturbance) and corrected by ``rate_gain (w - w_hat)`` at each sample: the gyro noise
   is divided by ``sqrt((2 - g) / g)`` (4.4 for ``g = 0.1``) with no lag on the
   manoeuvre's own accelerations.
2. **Switch one sample early.** Moving towards the reference (``w e < 0``), the law brakes
   when one more accelerating step would put the state beyond the switching curve of the
   planned acceleration ``alpha`` (the sampled-data form of the curve).
3. **Brake on the parabola through the state, latched.** The constant deceleration that
   stops exactly at the reference is ``a = w^2 / (2 |e|)``; once braking the law brakes
   with the duty cycle ``a / alpha_true`` (at most 1, and at most what removes the rest of
   the rate) and never accelerates again in that approach. Braking at ``a`` keeps ``a``
   constant, so the state rides its own parabola to the reference, with no switching
   between full torques. The latch ends when the rate is removed or the reference passed.
4. **Dead band.** Inside ``|e| <= k_db`` nothing accelerates, and a braking starts only for
   a rate ``|w_hat| > w_db`` (so noise near the origin starts none). A demand shorter than
   the valve's minimum on-time is dropped (a braking waits for ``a`` to grow).
5. **Outside the dead band, not approaching** (``w e >= 0``): full torque towards the
   reference (this brakes an outward motion, then accelerates).

``alpha = alpha_scale T_q / J_ii``: ``alpha_scale < 1`` plans with less torque than the
valves give, a margin for the rate error, a falling tank pressure or an inertia larger
than thought; the latched braking absorbs the surplus with a duty cycle below 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import testbed
from ..attitude import wrap_angle
from ..errors import ParameterError, require_nonnegative, require_positive
from .law import DEFAULT_K_DB, DEFAULT_T_Q
from .pwm import DEFAULT_SAMPLE_TIME, DEFAULT_T_ON_MIN, require_valve_timing

__all__ = ["TimeOptimalParameters", "switching_curve", "time_optimal_axis", "time_optimal_command",
           "DEFAULT_W_DB", "DEFAULT_INERTIA_DIAGONAL", "INITIAL_AXIS_STATE"]

#: Rate dead band: inside the dead band no braking starts below it, rad/s (about twice the
#: observer's rate noise for the chapter-6 gyro, 0.32 deg/s x 0.23)
DEFAULT_W_DB = math.radians(0.15)
#: (J_xx, J_yy, J_zz) of chapter 6, kg m2
DEFAULT_INERTIA_DIAGONAL = testbed.INERTIA[:3]


@dataclass(frozen=True)
class TimeOptimalParameters:
    """Validated parameters of the time-optimal law.

    Attributes
    ----------
    alpha : tuple of 3 float
        Planned angular acceleration per axis, ``alpha_scale T_q / J_ii`` (rad/s^2).
    alpha_true : tuple of 3 float
        ``T_q / J_ii`` (rad/s^2): a braking duty cycle is ``a / alpha_true``.
    k_db : float
        Dead band (rad).
    w_db : float
        Rate dead band (rad/s): inside the dead band no braking starts below it.
    rate_gain : float
        Gain of the rate observer, in (0, 1] (1: the raw rate).
    t_on_min, sample_time : float
        s.
    """

    alpha: tuple = tuple(DEFAULT_T_Q / j for j in DEFAULT_INERTIA_DIAGONAL)
    alpha_true: tuple = tuple(DEFAULT_T_Q / j for j in DEFAULT_INERTIA_DIAGONAL)
    k_db: float = DEFAULT_K_DB
    w_db: float = DEFAULT_W_DB
    rate_gain: float = 0.1
    t_on_min: float = DEFAULT_T_ON_MIN
    sample_time: float = DEFAULT_SAMPLE_TIME

    @classmethod
    def from_parameters(cls, T_q: float, J_diagonal, alpha_scale: float, k_db: float, w_db: float,
                        rate_gain: float, t_on_min: float, sample_time: float) -> "TimeOptimalParameters":
        """Check the FMU's parameters.

        Raises
        ------
        ParameterError
            Naming the first parameter out of range.
        """
        T_q = require_positive("T_q", T_q)
        J = [require_positive(n, v) for n, v in zip(("J_xx", "J_yy", "J_zz"), J_diagonal)]
        alpha_scale = require_positive("alpha_scale", alpha_scale)
        if alpha_scale > 1.0:
            raise ParameterError("alpha_scale", alpha_scale, "<= 1 (the valves cannot give more than T_q)")
        k_db = require_nonnegative("k_db", k_db)
        w_db = require_nonnegative("w_db", w_db)
        rate_gain = require_positive("rate_gain", rate_gain)
        if rate_gain > 1.0:
            raise ParameterError("rate_gain", rate_gain, "<= 1 (1 takes the measured rate as it is)")
        t_on_min, sample_time = require_valve_timing(t_on_min, sample_time)
        true = tuple(T_q / j for j in J)
        return cls(alpha=tuple(alpha_scale * a for a in true), alpha_true=true, k_db=k_db, w_db=w_db,
                   rate_gain=rate_gain, t_on_min=t_on_min, sample_time=sample_time)


def switching_curve(rate: float, alpha: float) -> float:
    """The error on the time-optimal switching curve for a rate, ``-w|w| / (2 alpha)`` (rad)."""
    return -rate * abs(rate) / (2.0 * alpha)


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def time_optimal_axis(error: float, rate: float, state: tuple, alpha: float, alpha_true: float,
                      p: TimeOptimalParameters) -> tuple[float, tuple]:
    """Duty cycle of one axis and its state after the step.

    Parameters
    ----------
    error : float
        Wrapped angle error (rad).
    rate : float
        Measured rate (rad/s).
    state : tuple (braking, w_hat)
        The braking latch and the observer's rate predicted for this sample (NaN before
        the first sample: the first measurement is taken as it is).
    alpha, alpha_true : float
        Planned and true angular acceleration of the axis (rad/s^2).
    p : TimeOptimalParameters

    Returns
    -------
    duty : float
    state : tuple (braking, w_hat at the next sample)
    """
    braking, w_hat = state
    w = rate if math.isnan(w_hat) else w_hat + p.rate_gain * (rate - w_hat)
    h = p.sample_time
    inside = not abs(error) > p.k_db
    d = 0.0
    if braking and not w * error < 0.0:
        braking = False  # the rate is removed or the reference passed
    if not braking and w * error < 0.0 and (not inside or abs(w) > p.w_db):
        # would one more accelerating step put the state beyond the curve (or past the reference)?
        s = -_sgn(error)
        e1 = error + w * h + 0.5 * s * alpha_true * h * h
        w1 = w + s * alpha_true * h
        braking = not (e1 * w1 < 0.0) or w1 * w1 / (2.0 * abs(e1)) >= alpha
    if braking:
        a_req = w * w / (2.0 * abs(error)) if error != 0.0 else math.inf
        duty = min(1.0, a_req / alpha_true, abs(w) / (alpha_true * h))
        if duty * h >= p.t_on_min:
            d = -_sgn(w) * duty
    elif not inside:
        d = -_sgn(error)
    w_next = w + d * alpha_true * h
    if braking and not abs(w_next) > 1e-12:
        braking = False
    return d, (braking, w_next)


def time_optimal_command(angles, rates, reference, state, p: TimeOptimalParameters):
    """Duty cycles of the three axes and the per-axis states after the step.

    Parameters
    ----------
    angles, reference : sequence of 3 float
        rad.
    rates : sequence of 3 float
        rad/s.
    state : tuple of 3 (braking, w_hat)
        At the start of the step (see :func:`time_optimal_axis`).
    p : TimeOptimalParameters

    Returns
    -------
    u : tuple of 3 float
    state : tuple of 3 (braking, w_hat)
    """
    u, new = [], []
    for a, w, a_r, s, al, at in zip(angles, rates, reference, state, p.alpha, p.alpha_true):
        d, s = time_optimal_axis(wrap_angle(a - a_r), w, s, al, at, p)
        u.append(d)
        new.append(s)
    return (u[0], u[1], u[2]), (new[0], new[1], new[2])


#: the state of an axis before the first sample
INITIAL_AXIS_STATE = (False, math.nan)
