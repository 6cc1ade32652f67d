"""PD law with pulse-width modulation (PWM) of the valves within each step (issue #20).

Per axis ``i``, with the bang-bang law's switching function ``s_i = k_p e_i + k_d w_i``
(:mod:`.law`) and its dead band::

    e_i = wrap(a_i - a_ri)
    d_i = 0                                      if |e_i| <= k_db    (dead band, as (2.25))
    d_i = -sat(k_u s_i)                          otherwise, sat = clip to [-1, 1]
    d_i = 0                                      if 0 < |d_i| < t_on_min / h   (minimum on-time)

``d_i`` is a duty cycle: the plant opens the valve for ``|d_i| h`` from the start of the
step (SPEC.md section 3). Inside the saturation the loop is linear, a PD torque
``T = -T_q k_u (k_p e + k_d w)``: natural frequency ``sqrt(T_q k_u k_p / J)``, damping
``k_d sqrt(T_q k_u / J) / (2 sqrt(k_p))``. A demand shorter than the valve's minimum
on-time (its minimum impulse bit ``T_q t_on_min``) is dropped, not rounded up: the dead
zone ``|s_i| < t_on_min / (h k_u)`` is the price of a valve that cannot open for less. As
``k_u`` grows the law tends to the bang-bang law without rate limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..attitude import wrap_angle
from ..errors import ParameterError, require_nonnegative, require_positive
from .law import DEFAULT_K_D, DEFAULT_K_DB, DEFAULT_K_P, require_pd_gains

__all__ = ["PwmPdGains", "pd_input", "require_valve_timing", "pwm_pd_duty", "pwm_pd_command", "DEFAULT_K_U", "DEFAULT_T_ON_MIN", "DEFAULT_SAMPLE_TIME"]

#: Duty cycle per rad of switching function (1/rad): saturates at |s| = 1/k_u = 0.57 deg
DEFAULT_K_U = 100.0
#: Minimum on-time of a valve, s (assumption: no valve data; typical of small solenoid valves)
DEFAULT_T_ON_MIN = 0.010
#: The communication step the duty cycles refer to, s (the document's 20 Hz)
DEFAULT_SAMPLE_TIME = 0.05


@dataclass(frozen=True)
class PwmPdGains:
    """Validated parameters of the PWM-PD law.

    Attributes
    ----------
    k_p : float
        Position gain (1).
    k_d : float
        Rate gain (s).
    k_u : float
        Duty cycle per rad of switching function (1/rad).
    k_db : float
        Dead band half-width (rad).
    t_on_min : float
        Minimum valve on-time (s).
    sample_time : float
        Step the duty cycles refer to (s).
    """

    k_p: float = DEFAULT_K_P
    k_d: float = DEFAULT_K_D
    k_u: float = DEFAULT_K_U
    k_db: float = DEFAULT_K_DB
    t_on_min: float = DEFAULT_T_ON_MIN
    sample_time: float = DEFAULT_SAMPLE_TIME

    @classmethod
    def from_parameters(cls, k_p: float, k_d: float, k_u: float, k_db: float, t_on_min: float,
                        sample_time: float) -> "PwmPdGains":
        """Check the FMU's parameters.

        Raises
        ------
        ParameterError
            Naming the first parameter out of range.
        """
        k_p, k_d = require_pd_gains(k_p, k_d)
        k_u = require_positive("k_u", k_u)
        k_db = require_nonnegative("k_db", k_db)
        t_on_min, sample_time = require_valve_timing(t_on_min, sample_time)
        return cls(k_p=k_p, k_d=k_d, k_u=k_u, k_db=k_db, t_on_min=t_on_min, sample_time=sample_time)

    @property
    def duty_min(self) -> float:
        """Smallest duty cycle the valve can give, ``t_on_min / sample_time``."""
        return self.t_on_min / self.sample_time


def require_valve_timing(t_on_min: float, sample_time: float) -> tuple[float, float]:
    """The valve's minimum on-time (``>= 0``) and the control sample time (``> 0``), the first below
    the second (a pulse law cannot fire shorter than the valve opens, or longer than a step).

    Raises
    ------
    ParameterError
        Naming the value out of range.
    """
    sample_time = require_positive("sample_time", sample_time)
    t_on_min = require_nonnegative("t_on_min", t_on_min)
    if not t_on_min < sample_time:
        raise ParameterError("t_on_min", t_on_min, f"< sample_time = {sample_time!r} s")
    return t_on_min, sample_time


def pd_input(error: float, rate: float, k_p: float, k_d: float, k_u: float, k_db: float) -> float:
    """The PD command ``-k_u (k_p e + k_d w)`` of one axis, 0 inside the dead band ``|e| <= k_db``
    (rad, rad/s in): what the PWM law saturates and the PWPF modulator filters."""
    if not abs(error) > k_db:
        return 0.0
    return -k_u * (k_p * error + k_d * rate)


def pwm_pd_duty(error: float, rate: float, gains: PwmPdGains) -> float:
    """The duty cycle of one axis (error in rad, already wrapped; rate in rad/s)."""
    d = pd_input(error, rate, gains.k_p, gains.k_d, gains.k_u, gains.k_db)
    d = 1.0 if d > 1.0 else (-1.0 if d < -1.0 else d)
    if abs(d) < gains.duty_min:
        return 0.0
    return d


def pwm_pd_command(angles, rates, reference, gains: PwmPdGains) -> tuple[float, float, float]:
    """Duty cycles of the three axes (angles, reference in rad; rates in rad/s), each in [-1, 1]."""
    return tuple(pwm_pd_duty(wrap_angle(a - a_r), w, gains) for a, w, a_r in zip(angles, rates, reference))
