"""Pulse-width pulse-frequency (PWPF) modulator driven by a PD law (issue #20).

The modulator of the attitude-control literature (Wie, *Space Vehicle Dynamics and
Control*, section on PWPF; Krovel, 2005): a first-order filter and a Schmitt trigger in a
loop. With input ``r`` (the PD demand, a duty-cycle-like number) and trigger output
``y`` in {-1, 0, +1}::

    tau f' = K_m (r - y) - f                                    filter
    y: 0 -> sgn(f)   when |f| >= U_on                           Schmitt trigger
       y -> 0        when y f <= U_off   (U_off < U_on)

The filter is integrated exactly (it is linear between switches). Sampled at the
communication step ``h``: the trigger is looked at once at the start of each step, so a
pulse always starts there; it ends when ``y f`` falls to ``U_off``, at any time in the
step, and is stretched to the valve's minimum on-time ``t_on_min`` if shorter. The
pulse's length in the step is the duty cycle the plant applies from the start of the
step, and the filter is fed back exactly that pulse. The input is the bang-bang law's
switching function scaled by ``k_u`` with its dead band (``r = 0`` inside ``|e| <= k_db``)::

    r_i = -k_u (k_p e_i + k_d w_i)     (0 inside the dead band)

Static characteristic (constant ``r > 0`` and a continuous trigger): the filter rises
from ``U_off`` to ``U_on`` with the valve off and falls back with it on::

    T_off = tau ln((K_m r - U_off) / (K_m r - U_on))                     K_m r > U_on
    T_on  = tau ln((U_on - K_m (r - 1)) / (U_off - K_m (r - 1)))         K_m (r - 1) < U_off
    duty  = T_on / (T_on + T_off)

no pulse at all for ``K_m r <= U_on`` (the dead zone) and always on for
``K_m (r - 1) >= U_off``; :func:`static_duty_cycle` evaluates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..attitude import wrap_angle
from ..errors import ParameterError, require_nonnegative, require_positive
from .law import DEFAULT_K_D, DEFAULT_K_DB, DEFAULT_K_P, require_pd_gains
from .pwm import DEFAULT_SAMPLE_TIME, DEFAULT_T_ON_MIN, pd_input, require_valve_timing

__all__ = ["PwpfParameters", "PwpfAxisState", "pwpf_step", "pwpf_input", "pwpf_command", "static_duty_cycle",
           "DEFAULT_K_M", "DEFAULT_TAU", "DEFAULT_U_ON", "DEFAULT_U_OFF", "DEFAULT_PWPF_K_U"]

#: Filter gain (1), time constant (s), trigger thresholds (1): within the ranges Krovel
#: (2005) recommends (K_m 2-6, tau 0.1-1 s, U_on > 0.3, U_off < U_on)
DEFAULT_K_M = 4.0
DEFAULT_TAU = 0.5
DEFAULT_U_ON = 0.45
DEFAULT_U_OFF = 0.15
#: PD demand per rad of switching function (1/rad)
DEFAULT_PWPF_K_U = 100.0


@dataclass(frozen=True)
class PwpfParameters:
    """Validated parameters of the PWPF law.

    Attributes
    ----------
    k_p, k_d : float
        PD gains of the switching function (1, s).
    k_u : float
        Modulator input per rad of switching function (1/rad).
    k_db : float
        Dead band half-width (rad): the input is 0 inside it.
    K_m : float
        Filter gain (1).
    tau : float
        Filter time constant (s).
    U_on, U_off : float
        Trigger on and off thresholds (1), ``0 <= U_off < U_on``.
    t_on_min : float
        Minimum valve on-time (s).
    sample_time : float
        Step of the sampled trigger (s).
    """

    k_p: float = DEFAULT_K_P
    k_d: float = DEFAULT_K_D
    k_u: float = DEFAULT_PWPF_K_U
    k_db: float = DEFAULT_K_DB
    K_m: float = DEFAULT_K_M
    tau: float = DEFAULT_TAU
    U_on: float = DEFAULT_U_ON
    U_off: float = DEFAULT_U_OFF
    t_on_min: float = DEFAULT_T_ON_MIN
    sample_time: float = DEFAULT_SAMPLE_TIME

    @classmethod
    def from_parameters(cls, k_p: float, k_d: float, k_u: float, k_db: float, K_m: float, tau: float,
                        U_on: float, U_off: float, t_on_min: float, sample_time: float) -> "PwpfParameters":
        """Check the FMU's parameters.

        Raises
        ------
        ParameterError
            Naming the first parameter out of range.
        """
        k_p, k_d = require_pd_gains(k_p, k_d)
        k_u = require_positive("k_u", k_u)
        k_db = require_nonnegative("k_db", k_db)
        K_m = require_positive("pwpf_K_m", K_m)
        tau = require_positive("pwpf_tau", tau)
        U_on = require_positive("pwpf_U_on", U_on)
        U_off = require_nonnegative("pwpf_U_off", U_off)
        if not U_off < U_on:
            raise ParameterError("pwpf_U_off", U_off, f"< pwpf_U_on = {U_on!r} (a Schmitt trigger needs hysteresis)")
        if not U_on < K_m:
            raise ParameterError("pwpf_U_on", U_on, f"< pwpf_K_m = {K_m!r} (else no input in [-1, 1] fires)")
        t_on_min, sample_time = require_valve_timing(t_on_min, sample_time)
        return cls(k_p=k_p, k_d=k_d, k_u=k_u, k_db=k_db, K_m=K_m, tau=tau, U_on=U_on, U_off=U_off,
                   t_on_min=t_on_min, sample_time=sample_time)


#: per axis: (filter output f, trigger output y in {-1, 0, +1})
PwpfAxisState = tuple


def _relax(f: float, target: float, t: float, tau: float) -> float:
    """The filter's value after ``t`` seconds towards ``target`` (exact)."""
    return target + (f - target) * math.exp(-t / tau)


def pwpf_step(r: float, state: PwpfAxisState, h: float, p: PwpfParameters) -> tuple[float, PwpfAxisState]:
    """One sampled step of the modulator with input ``r`` held over ``h``.

    Parameters
    ----------
    r : float
        Modulator input (1).
    state : tuple (f, y)
        Filter output and trigger output at the start of the step.
    h : float
        Step (s).
    p : PwpfParameters

    Returns
    -------
    duty : float
        Signed duty cycle in [-1, 1]: the valve is open for ``|duty| h`` from the start.
    state : tuple (f, y)
        At the end of the step.
    """
    f, y = state
    # the trigger, looked at the start of the step: off first, then on
    if y != 0.0 and y * f <= p.U_off:
        y = 0.0
    if y == 0.0 and abs(f) >= p.U_on:
        y = 1.0 if f > 0.0 else -1.0
    if y == 0.0:
        return 0.0, (_relax(f, p.K_m * r, h, p.tau), 0.0)
    target = p.K_m * (r - y)
    x0, xg = y * f, y * target  # y f falls from x0 towards xg while on
    if xg >= p.U_off:
        t_off = math.inf
    else:
        t_off = p.tau * math.log((x0 - xg) / (p.U_off - xg))
    t_off = max(t_off, p.t_on_min)
    if t_off >= h:
        return y, (_relax(f, target, h, p.tau), y)
    f_off = _relax(f, target, t_off, p.tau)
    return y * t_off / h, (_relax(f_off, p.K_m * r, h - t_off, p.tau), 0.0)


def pwpf_input(error: float, rate: float, p: PwpfParameters) -> float:
    """The modulator's input ``-k_u (k_p e + k_d w)``, 0 inside the dead band (rad, rad/s in)."""
    return pd_input(error, rate, p.k_p, p.k_d, p.k_u, p.k_db)


def pwpf_command(angles, rates, reference, state, p: PwpfParameters):
    """Duty cycles of the three axes and the modulator state after the step.

    Parameters
    ----------
    angles, reference : sequence of 3 float
        rad.
    rates : sequence of 3 float
        rad/s.
    state : tuple of 3 (f, y)
        Per axis, at the start of the step.
    p : PwpfParameters

    Returns
    -------
    u : tuple of 3 float
    state : tuple of 3 (f, y)
    """
    u, new = [], []
    for a, w, a_r, s in zip(angles, rates, reference, state):
        d, s = pwpf_step(pwpf_input(wrap_angle(a - a_r), w, p), s, p.sample_time, p)
        u.append(d)
        new.append(s)
    return (u[0], u[1], u[2]), (new[0], new[1], new[2])


def static_duty_cycle(r: float, K_m: float, tau: float, U_on: float, U_off: float) -> float:
    """Closed-form duty cycle of the continuous PWPF modulator for a constant input ``r``.

    Odd in ``r``; 0 in the dead zone ``K_m |r| <= U_on``, 1 in saturation
    ``K_m (|r| - 1) >= U_off``. ``tau`` cancels from the ratio but is kept for clarity.
    """
    sign = 1.0 if r >= 0.0 else -1.0
    r = abs(r)
    if K_m * r <= U_on:
        return 0.0
    g = K_m * (r - 1.0)
    if g >= U_off:
        return sign
    t_off = tau * math.log((K_m * r - U_off) / (K_m * r - U_on))
    t_on = tau * math.log((U_on - g) / (U_off - g))
    return sign * t_on / (t_on + t_off)
