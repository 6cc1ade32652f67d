"""Position-and-velocity bang-bang law with dead band and rate limit (SPEC.md section 4).

Headrick's gas-jet law (Wertz 1978), the document's equations (2.23-2.26), per axis ``i``::

    e_i = wrap(a_i - a_ri)                      angle error, (-pi, pi]
    z_i = 1 if |e_i| > k_db else 0              dead band (2.25)
    u_i = -z_i sgn(w_i)                         if |w_i| > w_lim   (rate-limit mode)
    u_i = -z_i sgn(k_p e_i + k_d w_i)           otherwise          (2.23, 2.26)

with ``sgn(0) = 0`` and ``T = +T_q u`` on the plant, so the signs give negative feedback.
Plain Python floats: three axes do not repay numpy's call overhead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..attitude import wrap_angle
from .. import testbed
from ..errors import ParameterError, require_nonnegative, require_positive

__all__ = ["BangBangGains", "automatic_rate_limit", "switching_function", "bang_bang_command"]

#: The document's chapter-6 values (SPEC.md section 6)
DEFAULT_K_P = 0.140
DEFAULT_K_D = 0.805
DEFAULT_K_DB = math.radians(1.0)
DEFAULT_T_Q = testbed.T_Q
DEFAULT_J_MAX = max(testbed.INERTIA[:3])


def automatic_rate_limit(T_q: float, J_max: float) -> float:
    """Rate limit ``w_lim = sqrt(2 pi T_q / J_max)`` (2.24, reconstructed), in rad/s.

    The rate from which braking at ``T_q / J_max`` takes half a turn, so that the
    position loop never has to follow more than that.
    """
    return math.sqrt(2.0 * math.pi * T_q / J_max)


@dataclass(frozen=True)
class BangBangGains:
    """Validated parameters of the law.

    Attributes
    ----------
    k_p : float
        Position gain of the switching function (1).
    k_d : float
        Rate gain of the switching function (s).
    k_db : float
        Dead band half-width (rad).
    w_lim : float
        Rate-limit threshold (rad/s), already resolved from ``T_q, J_max`` if it was 0.
    """

    k_p: float = DEFAULT_K_P
    k_d: float = DEFAULT_K_D
    k_db: float = DEFAULT_K_DB
    w_lim: float = automatic_rate_limit(DEFAULT_T_Q, DEFAULT_J_MAX)

    @classmethod
    def from_parameters(cls, k_p: float, k_d: float, k_db: float, w_lim: float,
                        T_q: float, J_max: float) -> "BangBangGains":
        """Check the FMU's parameters and resolve ``w_lim = 0`` to the automatic value.

        Raises
        ------
        ParameterError
            Naming the first parameter out of range.
        """
        k_p, k_d = require_pd_gains(k_p, k_d)
        k_db = require_nonnegative("k_db", k_db)
        w_lim = require_nonnegative("w_lim", w_lim)
        T_q = require_positive("T_q", T_q)
        J_max = require_positive("J_max", J_max)
        if w_lim == 0.0:
            w_lim = automatic_rate_limit(T_q, J_max)
        return cls(k_p=k_p, k_d=k_d, k_db=k_db, w_lim=w_lim)


def require_pd_gains(k_p: float, k_d: float) -> tuple[float, float]:
    """The gains of a switching function ``k_p e + k_d w``: both ``>= 0``, not both 0.

    Raises
    ------
    ParameterError
        Naming the gain out of range.
    """
    k_p = require_nonnegative("k_p", k_p)
    k_d = require_nonnegative("k_d", k_d)
    if k_p == 0.0 and k_d == 0.0:
        raise ParameterError("k_p", k_p, "> 0 when k_d is 0 (the switching function would vanish)")
    return k_p, k_d


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def switching_function(error: float, rate: float, gains: BangBangGains) -> float:
    """``k_p e + k_d w`` for one axis (angle error in rad, rate in rad/s)."""
    return gains.k_p * error + gains.k_d * rate


def bang_bang_command(angles, rates, reference, gains: BangBangGains) -> tuple[float, float, float]:
    """Valve commands of the three axes.

    Parameters
    ----------
    angles : sequence of 3 float
        Attitude used for control ``(phi, theta, psi)`` in rad.
    rates : sequence of 3 float
        Body rates in rad/s.
    reference : sequence of 3 float
        Reference attitude in rad.
    gains : BangBangGains

    Returns
    -------
    tuple of 3 float
        Commands in {-1, 0, +1}.
    """
    out = []
    for a, w, a_r in zip(angles, rates, reference):
        error = wrap_angle(a - a_r)
        if not abs(error) > gains.k_db:
            out.append(0.0)
        elif abs(w) > gains.w_lim:
            out.append(-_sgn(w))
        else:
            out.append(-_sgn(switching_function(error, w, gains)))
    return out[0], out[1], out[2]
