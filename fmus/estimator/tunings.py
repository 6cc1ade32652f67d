"""Named tunings of the attitude EKF: square roots of the diagonals of ``P0``, ``Q``, ``R``.

A preset gives, per filter variant, the sigmas in the FMU's order:

- ``P0_sigma``: FKEq ``[e1, e2, e3, eta]`` (4); FKEqb ``[e1, e2, e3, eta, b_x, b_y, b_z]``
  (7; quaternion components are dimensionless, bias in rad/s);
- ``Q_sigma``: FKEq the quaternion noise ``[e1, e2, e3, eta]`` with ``G = I4`` (4); FKEqb the
  gyro noise ``x, y, z`` and the bias random walk ``x, y, z`` with
  ``G = [[-0.5 Xi(q), 0], [0, I3]]`` (6);
- ``R_sigma``: Euler-angle noise ``[phi, theta, psi]`` in rad (3).

How ``Q`` is used depends on the filter's ``q_noise``: ``step`` adds ``G Q G^T`` per step (the
sigmas are then per step: rad for the gyro-noise angle, rad/s for the bias increment),
``density`` adds ``G Q G^T dt`` (2.33; the sigmas are then densities: rad/sqrt(s) for the
gyro noise, the angle random walk, and rad/s/sqrt(s) for the bias random walk).

Presets
-------
``document``
    Tables 5.1 (FKEq) and 5.11 (FKEqb) of the document, as SPEC.md section 5 reads them.
    The document does not say whether its ``Q`` is per step or a density.
``bias``
    Designed here for estimating the gyro bias with FKEqb (and a matched FKEq), for the
    chapter-6 sensors at 20 Hz (gyro sigma ``mu = 0.322 deg/s`` per sample, Euler-angle
    sigma ``nu = (0.046, 0.046, 0.013) deg``), in the ``density`` reading:

    * gyro noise: the angle random walk of a 20 Hz gyro of sigma ``mu`` per sample held over
      the step, ``mu sqrt(dt) = 5.62e-3 rad/s * sqrt(0.05 s) = 1.257e-3 rad/sqrt(s)``; the
      document's 0.005 is four times that, so its filter believes the gyro less than it
      deserves and learns the bias slowly;
    * bias random walk ``2e-6 rad/s/sqrt(s)``: small enough that over 120 s it adds
      ``2.2e-5 rad/s``, a fifth of the ``~1.1e-4 rad/s`` that the angle random walk leaves
      on a 120 s bias estimate (``mu sqrt(dt) / sqrt(T)``), large enough to follow a slow
      drift instead of freezing the estimate;
    * initial bias sigma ``3.5e-3 rad/s`` (0.2 deg/s): covers a MEMS turn-on bias of the order
      of 0.1 deg/s from a zero start at 2 sigma; the document's ``1e-4 rad/s`` (0.006 deg/s)
      puts a 0.1 deg/s bias at 17 sigma, where the filter cannot reach it (its chapter-6
      finding that the bias did not converge);
    * initial quaternion sigma 0.01 per component (1.1 deg per axis), as table 5.1, equal on
      all four so that the attitude part is isotropic;
    * ``R`` the chapter-6 Euler-angle noise ``nu`` (the document's 0.001 rad is about 1.25
      and 4.4 times it).

    For FKEq the quaternion noise is ``0.5 mu sqrt(dt)`` per component, the image of the same
    angle random walk through ``dq = 0.5 Xi(q) dtheta``.
``recorded``
    For recorded MEMS data at a few hundred Hz with the bias from the still interval
    (the bench mode, orchestrator/bench.py), in the ``density`` reading; one tuning for all
    three BROAD trials (Laidig et al. 2021), from the coordinate search of
    ``benchmarks/broad_accuracy.py --tune`` over FKEqb with ``vectors`` (criterion: the lowest
    mean total RMSE over the three, as BROAD picks one parameter set for all trials; ladders
    ARW 1e-4..3e-3, R_acc 0.02..0.5, R_mag 0.05..2, bias walk 1e-6..1e-4):

    * gyro noise ``RECORDED_ARW = 3e-4`` rad/sqrt(s): three times the white noise of the
      recordings' gyros (about 1.7e-3 rad/s per sample at 285.7 Hz, i.e. 1e-4 rad/sqrt(s)),
      for the scale-factor, misalignment and timing errors that act as rate-proportional noise;
    * bias random walk ``RECORDED_BIAS_WALK = 1e-5`` rad/s/sqrt(s) and an initial bias sigma
      ``RECORDED_B0 = 2e-3`` rad/s around the still-interval mean;
    * ``R``: accelerometer direction ``RECORDED_R_ACC = 0.05`` rad, magnetometer
      ``RECORDED_R_MAG = 0.05`` rad (per unit-vector component, or of the heading with
      ``mag_mode = heading``; for ``accmag`` the same numbers are the Euler-angle sigmas
      phi, theta / psi): far above the sensor noise (a few mrad), because what dominates is
      the specific force of the motion and the indoor field's disturbance.
``gated``
    The ``recorded`` preset changed for FKEqb with ``vectors``, ``mag_mode = heading`` and the
    field-deviation weighting of the magnetometer (:class:`fmus.estimator.ekf.VectorModel`
    ``mag_dev_weight = GATED_MAG_DEV_WEIGHT = 2`` rad per unit deviation, averaged over
    ``mag_dev_samples = GATED_MAG_DEV_SAMPLES = 500`` samples, 1.75 s at 285.7 Hz; the preset
    holds only the sigmas, those two options are the caller's). Chosen on the same three
    BROAD trials (issue #9: below Madgwick's total RMSE on every trial) by hand-driven
    searches around ``recorded`` (criterion: the largest margin below Madgwick on the worst
    trial); not validated on other recordings. In the BROAD trials the field where the
    motion takes place differs from the field at the still start (magnitude about +7 %,
    dip -2 to -4 deg, azimuth -2 to -4 deg seen through the truth), so a magnetometer
    believed as at rest pulls the heading off; with the weighting it is believed less while
    the field deviates, and the heading is carried by the gyro, which then needs:

    * the bias frozen at the still-interval mean: initial bias sigma ``1e-5`` rad/s and bias
      walk ``1e-8`` rad/s/sqrt(s) (a learned bias absorbed the field's pull: trial 10 went
      from about 1.3 to 3.4 deg with the ``recorded`` bias sigmas, R_acc 0.03); FKEqb then
      behaves as FKEq with the calibrated bias;
    * gyro noise ``3e-4`` rad/sqrt(s) as ``recorded``;
    * ``R``: accelerometer ``0.035`` rad, magnetometer heading ``0.03`` rad (the rest value,
      inflated by the weighting). The accelerometer sigma is a compromise between trial 01
      (rotations; smaller is better, 0.025 gives 1.50 deg) and trial 10 (translations;
      larger is better, 0.05 gives 0.99 deg): a tilt error becomes a heading error through
      the field's steep dip (about ``tan 71 deg = 3`` times) and the result is sensitive to it.

    FKEq: the same, with the quaternion noise ``0.5 * 3e-4`` per component.
``broad``
    The ``gated`` preset with the accelerometer believed more and the magnetometer less, for
    the MEKF with the specific force low-passed in the strapdown frame (``acc_lp_filter =
    strapdown``, 2 s) and the decoupled heading, the bench default (orchestrator/bench.py):
    chosen on all 21 BROAD trials by ``benchmarks/broad_accuracy.py --tune`` (docs/bench.md,
    with the leave-trials-out scores). ``R``: accelerometer ``BROAD_R_ACC = 0.003`` rad (the
    low-pass, not the sigma, now keeps the motion's specific force out: the filter follows the
    low-passed direction almost fully, as VQF does), magnetometer heading ``BROAD_R_MAG = 0.1``
    rad (the indoor field pulls less; the gyro carries the heading between). ``P0``, ``Q``: as
    ``gated`` but the bias, initial sigma ``BROAD_B0 = 5e-4`` rad/s and walk ``BROAD_BIAS_WALK =
    1e-7`` rad/s/sqrt(s), so that the rest detection the bench default has on (``rest_rate =
    0.02`` rad/s) can refine it (with the bias frozen the mean of the 21 trials is 0.0006 deg
    higher: a tie; the selection took this one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import testbed
from ..errors import ParameterError

__all__ = ["TuningSigmas", "TUNINGS", "tuning_sigmas", "mekf_sigmas", "CHAPTER6_MU", "CHAPTER6_NU", "CHAPTER6_DT",
           "RECORDED_ARW", "RECORDED_BIAS_WALK", "RECORDED_B0", "RECORDED_R_ACC", "RECORDED_R_MAG",
           "GATED_R_ACC", "GATED_R_MAG", "GATED_B0", "GATED_BIAS_WALK", "GATED_MAG_DEV_WEIGHT", "GATED_MAG_DEV_SAMPLES",
           "BROAD_R_ACC", "BROAD_R_MAG", "BROAD_B0", "BROAD_BIAS_WALK"]

_DEG = math.pi / 180.0

#: The chapter-6 sensor noise (SPEC.md section 6) and step
CHAPTER6_MU = testbed.MU
CHAPTER6_NU = testbed.NU
CHAPTER6_DT = 0.05


@dataclass(frozen=True)
class TuningSigmas:
    """Square roots of the diagonals of ``P0, Q, R`` for one variant.

    Attributes
    ----------
    P0_sigma : tuple of float
        4 (FKEq) or 7 (FKEqb) values.
    Q_sigma : tuple of float
        4 (FKEq) or 6 (FKEqb) values.
    R_sigma : tuple of float
        3 values, rad.
    """

    P0_sigma: tuple[float, ...]
    Q_sigma: tuple[float, ...]
    R_sigma: tuple[float, ...]


_ARW = CHAPTER6_MU[0] * math.sqrt(CHAPTER6_DT)  # rad/sqrt(s)

#: The ``recorded`` preset (see the module docstring)
RECORDED_ARW = 3e-4
RECORDED_BIAS_WALK = 1e-5
RECORDED_B0 = 2e-3
RECORDED_R_ACC = 0.05
RECORDED_R_MAG = 0.05

#: The ``gated`` preset (see the module docstring) and the vector-model options it was chosen with
GATED_R_ACC = 0.035
GATED_R_MAG = 0.03
GATED_B0 = 1e-5
GATED_BIAS_WALK = 1e-8
GATED_MAG_DEV_WEIGHT = 2.0
GATED_MAG_DEV_SAMPLES = 500.0

#: The ``broad`` preset (see the module docstring)
BROAD_R_ACC = 0.003
BROAD_R_MAG = 0.1
BROAD_B0 = 5e-4
BROAD_BIAS_WALK = 1e-7

#: preset name -> variant -> sigmas
TUNINGS: dict[str, dict[str, TuningSigmas]] = {
    "document": {
        "FKEq": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01),
                             Q_sigma=(0.002, 0.002, 0.002, 0.00002),
                             R_sigma=(0.001, 0.001, 0.001)),
        "FKEqb": TuningSigmas(P0_sigma=(0.003, 0.003, 0.003, 0.001, 0.0001, 0.0001, 0.0001),
                              Q_sigma=(0.005, 0.005, 0.005, 0.000002, 0.000002, 0.000002),
                              R_sigma=(0.001, 0.001, 0.001)),
    },
    "bias": {
        "FKEq": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01),
                             Q_sigma=(0.5 * _ARW,) * 4,
                             R_sigma=CHAPTER6_NU),
        "FKEqb": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01, 0.2 * _DEG, 0.2 * _DEG, 0.2 * _DEG),
                              Q_sigma=(_ARW, _ARW, _ARW, 2e-6, 2e-6, 2e-6),
                              R_sigma=CHAPTER6_NU),
    },
    "recorded": {
        "FKEq": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01),
                             Q_sigma=(0.5 * RECORDED_ARW,) * 4,
                             R_sigma=(RECORDED_R_ACC, RECORDED_R_ACC, RECORDED_R_MAG)),
        "FKEqb": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01, RECORDED_B0, RECORDED_B0, RECORDED_B0),
                              Q_sigma=(RECORDED_ARW,) * 3 + (RECORDED_BIAS_WALK,) * 3,
                              R_sigma=(RECORDED_R_ACC, RECORDED_R_ACC, RECORDED_R_MAG)),
    },
    "gated": {
        "FKEq": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01),
                             Q_sigma=(0.5 * RECORDED_ARW,) * 4,
                             R_sigma=(GATED_R_ACC, GATED_R_ACC, GATED_R_MAG)),
        "FKEqb": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01, GATED_B0, GATED_B0, GATED_B0),
                              Q_sigma=(RECORDED_ARW,) * 3 + (GATED_BIAS_WALK,) * 3,
                              R_sigma=(GATED_R_ACC, GATED_R_ACC, GATED_R_MAG)),
    },
    "broad": {
        "FKEq": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01),
                             Q_sigma=(0.5 * RECORDED_ARW,) * 4,
                             R_sigma=(BROAD_R_ACC, BROAD_R_ACC, BROAD_R_MAG)),
        "FKEqb": TuningSigmas(P0_sigma=(0.01, 0.01, 0.01, 0.01, BROAD_B0, BROAD_B0, BROAD_B0),
                              Q_sigma=(RECORDED_ARW,) * 3 + (BROAD_BIAS_WALK,) * 3,
                              R_sigma=(BROAD_R_ACC, BROAD_R_ACC, BROAD_R_MAG)),
    },
}


def tuning_sigmas(tuning: str, variant: str) -> TuningSigmas:
    """The sigmas of a named preset for one variant.

    Parameters
    ----------
    tuning : str
        A key of :data:`TUNINGS` (``document``, ``bias``, ``recorded``, ``gated``, ``broad``).
    variant : str
        ``FKEq``, ``FKEqb`` or ``MEKF`` (a preset without its own MEKF entry gives
        :func:`mekf_sigmas` of its FKEqb entry).

    Raises
    ------
    ParameterError
        Naming ``tuning`` or ``variant`` if unknown.
    """
    if tuning not in TUNINGS:
        raise ParameterError("tuning", tuning, "one of " + ", ".join(TUNINGS))
    table = TUNINGS[tuning]
    if variant == "MEKF" and "MEKF" not in table:
        return mekf_sigmas(table["FKEqb"])
    if variant not in table:
        known = list(table) + (["MEKF"] if "MEKF" not in table else [])  # (the MEKF's sigmas come from FKEqb's)
        raise ParameterError("variant", variant, "one of " + ", ".join(known))
    return table[variant]


def mekf_sigmas(fkeqb: TuningSigmas) -> TuningSigmas:
    """The MEKF's sigmas for the same beliefs as an FKEqb preset.

    The attitude error is ``dtheta = 2 Xi(q)^T dq``, so a quaternion-component sigma ``s``
    stands for an attitude sigma ``2 s`` per axis: ``P0_sigma = [2 s1, 2 s2, 2 s3, s4, b...]``
    (the fourth kept for the FMU's layout, unused). ``Q`` (gyro noise and bias walk) and ``R``
    mean the same in both filters and are taken as they are.
    """
    p = fkeqb.P0_sigma
    return TuningSigmas(P0_sigma=(2.0 * p[0], 2.0 * p[1], 2.0 * p[2]) + tuple(p[3:]),
                        Q_sigma=fkeqb.Q_sigma, R_sigma=fkeqb.R_sigma)
