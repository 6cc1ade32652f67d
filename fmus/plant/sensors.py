"""Sensors of the table (SPEC.md section 3): the document's Euler-angle sensor and raw AHRS data.

At a sample time ``t_k`` every reading is of the true state at ``t_k``:

- Euler-angle "sensor" (the document's simplification, chapter 4.3):
  ``meas = wrap(a + nu * n)``, ``a`` the true 1-2-3 angles;
- gyro: ``w_g = S_g^-1 (w + b) + mu * n`` (consistent with the estimator's ``w = S_g w_g - b``,
  4.2); with the defaults ``S_g = I``, ``b = 0`` it is the document's ``w + mu * n``. The bias
  follows a random walk ``b_k = b_{k-1} + bias_walk sqrt(t_k - t_{k-1}) n``;
- accelerometer (specific force, g): ``f = C(q) (-g_ref) + acc_sigma * n``, ``g_ref = [0, 0, 1]`` g
  in NED, so at rest and level it reads ``[0, 0, -1]``;
- magnetometer (nT): ``m = C(q) m_ref + mag_sigma * n``.

``n`` are independent standard normal numbers from ``numpy.random.Generator(PCG64(seed))``. Each
sample draws one fixed-length block of :data:`NOISE_BLOCK` numbers in one call (Euler angles,
gyro, accelerometer, magnetometer, bias walk; three each, in that order), whatever the sigmas,
so the stream, and every reading, is bit-identical on a rerun with the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .. import testbed
from ..attitude import euler123_of_quaternion, wrap_angle
from ..errors import ParameterError, require_finite, require_nonnegative

__all__ = [
    "NOISE_BLOCK",
    "DEFAULT_NU",
    "DEFAULT_MU",
    "DEFAULT_ACC_SIGMA",
    "DEFAULT_MAG_SIGMA",
    "DEFAULT_M_REF",
    "SensorParameters",
    "SensorReadings",
    "SensorModel",
]

#: Standard normal numbers drawn per sample
NOISE_BLOCK = 15
#: Euler-angle sensor sigmas (phi, theta, psi) of chapter 6, rad
DEFAULT_NU = testbed.NU
#: Gyro noise sigma per axis of chapter 6, rad/s
DEFAULT_MU = testbed.MU
#: Accelerometer noise sigma, g (matches nu about x and y)
DEFAULT_ACC_SIGMA = 8e-4
#: Magnetometer noise sigma, nT (matches nu about z)
DEFAULT_MAG_SIGMA = 4.0
#: Reference magnetic field near the site, NED, nT (about 23 100 nT, inclination -38 deg, declination -22 deg)
DEFAULT_M_REF = testbed.M_REF


@dataclass(frozen=True)
class SensorParameters:
    """Validated sensor parameters (SI; accelerometer in g, magnetometer in nT).

    Attributes
    ----------
    nu : tuple of 3 float
        Euler-angle sensor sigmas (phi, theta, psi), rad.
    mu : tuple of 3 float
        Gyro noise sigmas, rad/s.
    bias : tuple of 3 float
        True gyro bias at the start, rad/s.
    bias_walk : float
        Bias random-walk density, rad/s/sqrt(s).
    S_g : tuple of 9 float
        Gyro scale-factor and misalignment matrix, row-major (``w = S_g w_g - b``).
    acc_sigma : float
        Accelerometer noise sigma, g.
    mag_sigma : float
        Magnetometer noise sigma, nT.
    m_ref : tuple of 3 float
        Reference magnetic field in NED, nT.
    """

    nu: tuple = DEFAULT_NU
    mu: tuple = DEFAULT_MU
    bias: tuple = (0.0, 0.0, 0.0)
    bias_walk: float = 0.0
    S_g: tuple = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    acc_sigma: float = DEFAULT_ACC_SIGMA
    mag_sigma: float = DEFAULT_MAG_SIGMA
    m_ref: tuple = DEFAULT_M_REF

    def __post_init__(self) -> None:
        for name, values in (("nu", ("nu_phi", "nu_theta", "nu_psi")), ("mu", ("mu_x", "mu_y", "mu_z"))):
            for label, v in zip(values, getattr(self, name)):
                require_nonnegative(label, v)
        for label, v in zip(("bias_x", "bias_y", "bias_z"), self.bias):
            require_finite(label, v)
        require_nonnegative("bias_walk", self.bias_walk)
        require_nonnegative("acc_sigma", self.acc_sigma)
        require_nonnegative("mag_sigma", self.mag_sigma)
        for label, v in zip(("m_ref_n", "m_ref_e", "m_ref_d"), self.m_ref):
            require_finite(label, v)
        for k, v in enumerate(self.S_g):
            require_finite(f"S_g_{k // 3 + 1}{k % 3 + 1}", v)
        S = np.array(self.S_g, dtype=float).reshape(3, 3)
        if not np.linalg.cond(S) < 1e8:
            raise ParameterError("S_g_11 .. S_g_33", tuple(self.S_g),
                                 "an invertible, well-conditioned matrix (condition number < 1e8)")


class SensorReadings(NamedTuple):
    """One sample of every sensor (floats)."""

    meas_euler: tuple  #: (phi, theta, psi) measured, rad
    gyro: tuple        #: body rate reading, rad/s
    acc: tuple         #: specific force, body axes, g
    mag: tuple         #: magnetic field, body axes, nT
    bias: tuple        #: true gyro bias at this sample, rad/s


class SensorModel:
    """Seeded noisy sensors of the true state.

    Parameters
    ----------
    params : SensorParameters
    seed : int
        Seed (>= 0) of the ``PCG64`` generator.
    """

    def __init__(self, params: SensorParameters, seed: int) -> None:
        if int(seed) != seed or seed < 0:
            raise ParameterError("seed", seed, "an integer >= 0")
        self.params = params
        self._rng = np.random.Generator(np.random.PCG64(int(seed)))
        self._S_g_inv = tuple(float(x) for x in np.linalg.inv(np.array(params.S_g, dtype=float).reshape(3, 3)).ravel())
        self.bias = tuple(float(b) for b in params.bias)

    def read(self, state: Sequence[float], dt_since_last: float = 0.0) -> SensorReadings:
        """Sample every sensor at the true state.

        Parameters
        ----------
        state : sequence of 7 float
            ``(e1, e2, e3, eta, w_x, w_y, w_z)`` now.
        dt_since_last : float
            Time since the previous sample, s (0 for the first); the bias walks over it
            before this sample is taken.

        Returns
        -------
        SensorReadings
        """
        p = self.params
        (n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11, n12, n13, n14) = \
            self._rng.standard_normal(NOISE_BLOCK).tolist()
        b1, b2, b3 = self.bias
        if dt_since_last > 0.0 and p.bias_walk > 0.0:
            k = p.bias_walk * math.sqrt(dt_since_last)
            b1 += k * n12
            b2 += k * n13
            b3 += k * n14
            self.bias = (b1, b2, b3)
        e1, e2, e3, eta, w1, w2, w3 = state
        phi, theta, psi = euler123_of_quaternion(e1, e2, e3, eta)
        nu1, nu2, nu3 = p.nu
        meas = (wrap_angle(phi + nu1 * n0), wrap_angle(theta + nu2 * n1), wrap_angle(psi + nu3 * n2))

        s11, s12, s13, s21, s22, s23, s31, s32, s33 = self._S_g_inv
        v1, v2, v3 = w1 + b1, w2 + b2, w3 + b3
        mu1, mu2, mu3 = p.mu
        gyro = (s11 * v1 + s12 * v2 + s13 * v3 + mu1 * n3,
                s21 * v1 + s22 * v2 + s23 * v3 + mu2 * n4,
                s31 * v1 + s32 * v2 + s33 * v3 + mu3 * n5)

        # attitude matrix C(q) (2.10), reference (NED) -> body
        ee, ff, gg, hh = e1 * e1, e2 * e2, e3 * e3, eta * eta
        c11 = hh + ee - ff - gg
        c12 = 2.0 * (e1 * e2 + e3 * eta)
        c13 = 2.0 * (e1 * e3 - e2 * eta)
        c21 = 2.0 * (e1 * e2 - e3 * eta)
        c22 = hh - ee + ff - gg
        c23 = 2.0 * (e2 * e3 + e1 * eta)
        c31 = 2.0 * (e1 * e3 + e2 * eta)
        c32 = 2.0 * (e2 * e3 - e1 * eta)
        c33 = hh - ee - ff + gg
        sa = p.acc_sigma
        # f = C (-g_ref), g_ref = [0, 0, 1] g: minus the third column of C
        acc = (-c13 + sa * n6, -c23 + sa * n7, -c33 + sa * n8)
        m1, m2, m3 = p.m_ref
        sm = p.mag_sigma
        mag = (c11 * m1 + c12 * m2 + c13 * m3 + sm * n9,
               c21 * m1 + c22 * m2 + c23 * m3 + sm * n10,
               c31 * m1 + c32 * m2 + c33 * m3 + sm * n11)
        return SensorReadings(meas, gyro, acc, mag, (b1, b2, b3))
