"""Extended Kalman filter of the attitude quaternion (and gyro bias): FKEq and FKEqb.

The document's filters (SPEC.md section 5, equations 2.27-2.39 and 4.2-4.25), plain Python
and numpy, no FMI.

State and models
----------------
- **FKEq**: ``x = q`` (4 states). **FKEqb**: ``x = [q, b]`` (7 states), ``b`` the gyro bias
  in rad/s (constant plus random walk).
- Gyro model ``w = S_g w_g - b`` (4.2): ``S_g`` the calibrated scale-factor/misalignment
  matrix, ``b`` the calibrated bias ``b_cal`` for FKEq and the estimated bias for FKEqb.
- Kinematics ``q' = 0.5 Omega(w) q = 0.5 Xi(q) w`` (2.5); the estimate is propagated with the
  exact transition ``Phi_q = cos(|w| dt/2) I4 + sin(|w| dt/2)/|w| Omega(w)`` (2.8-2.9) at the
  corrected rate, held over the step (the same matrix as
  :func:`fmus.attitude.quaternion_transition`, written with scalars).
- Covariance: ``P- = Phi P+ Phi^T + Qd``. FKEq ``Phi = Phi_q``, ``G = I4``. FKEqb
  ``Phi = [[Phi_q, Psi], [0, I3]]`` with ``Psi = -0.5 int_0^dt Phi_q(dt - s) Xi(q(s)) ds``
  (Lefferts, Markley and Shuster 1982). For a rate constant over the step this integral is
  exact in closed form: ``Phi_q(dt - s) Xi(q(s)) = Xi(q(dt)) exp(-[w x] (dt - s))``, so::

      Psi = -0.5 Xi(q_k+1) M,   M = int_0^dt exp(-[w x] s) ds
          = dt I3 - (1 - cos(|w| dt))/|w|^2 [w x] + (|w| dt - sin(|w| dt))/|w|^3 [w x]^2

  (series in ``|w| dt`` below 1e-2). ``G = [[-0.5 Xi(q), 0], [0, I3]]`` (7x6).
- Process noise ``Qd``: ``q_noise = "step"`` adds ``G Q G^T`` once per step;
  ``q_noise = "density"`` adds ``G Q G^T dt``, the first-order value of (2.33)
  ``int Phi G Q G^T Phi^T dt``. ``G`` is evaluated at ``q_k+1``, the quaternion at the end
  of the step, which is where the gyro noise of the step has acted (the same ``Xi(q_k+1)``
  as ``Psi``). Default ``density``: it is what (2.33) writes, and it makes ``Q`` a property of
  the gyro (angle random walk, rad/sqrt(s)) independent of the sample rate.
- Measurement ``vectors`` (:meth:`AttitudeFilter.vector_update`, :class:`VectorModel`): the
  accelerometer and magnetometer directions ``y = [f/|f|, m/|m|]`` (6) against
  ``h(q) = [C(q) r1, C(q) r2] / |q|^2``, ``r1 = [0, 0, -1]``, ``r2 = m_ref/|m_ref|``, with
  ``R = diag(s_a^2 I3, s_m^2 I3)``, ``s_a = R_sigma[0]``, ``s_m = R_sigma[2]`` (rad-equivalent:
  one sigma of each component of a unit vector is the angle it stands for); or, with
  ``mag_mode = "heading"``, the accelerometer direction (3) and the heading residual of the
  magnetometer (1, sigma ``R_sigma[2]`` in rad) applied along the vertical only (see
  :mod:`.measurements`). ``R_sigma[1]`` is not used by ``vectors``. ``S`` (6x6 or 4x4) is
  inverted by LAPACK; a singular ``S`` or one whose inverse has a non-positive diagonal
  (not positive definite) fails the update.
- Measurement: the 1-2-3 Euler angles ``h(q)`` (4.10) with the analytic Jacobian ``H_q``
  (:mod:`.measurements`); FKEqb ``H = [H_q, 0]``. ``H_q q = 0``: ``h`` sees only the direction
  of ``q``.
- Update (2.34-2.36): ``K = P- H^T S^-1``, ``S = H P- H^T + R``, ``x+ = x- + K r`` with the
  residual ``r = wrap(y - h(x-))`` in (-pi, pi] (2.38). ``S^-1`` by a hand-written 3x3
  inverse (cofactors), which also checks that ``S`` is positive definite.
  Covariance by the Joseph form ``P+ = (I - K H) P- (I - K H)^T + K R K^T`` (default) or the
  short form ``P+ = (I - K H) P-`` (``joseph=False``). Joseph is the default: the quaternion
  covariance is singular along ``q`` by construction, and the Joseph form keeps ``P``
  symmetric and positive semi-definite under rounding where the short form may not; it costs
  a few microseconds a step, inside the budget (see benchmarks/bench_estimator.py).
- Renormalisation after the update: ``q <- q/|q|``, and the quaternion rows and columns of
  ``P`` are mapped by the Jacobian of the normalisation, ``N = (I4 - q q^T)/|q|``:
  ``P <- T P T^T``, ``T = blockdiag(N, I3)``. That is the first-order covariance of the
  normalised quaternion; it removes the radial (norm) variance, which is no attitude error,
  so ``P_q`` is singular along ``q`` as the theory says. Because ``H_q q = 0`` and ``Phi_q``
  maps ``q_k`` to ``q_k+1``, the radial part never feeds the attitude part anyway; the
  projection only keeps ``P`` honest. After propagation only ``q`` is renormalised (``Phi_q``
  is orthogonal: the norm changes by rounding only) and ``P`` is left as it is.
- Covariance of the Euler angles ``P_a = H_q P_q H_q^T`` (2.39) at the current estimate; the
  small-angle attitude error (body axes, ``C_est = (I - [dtheta x]) C_true``) has covariance
  ``P_theta = 4 Xi(q)^T P_q Xi(q)``, since ``dq = 0.5 Xi(q) dtheta`` and ``Xi^T Xi = I3``.

Failures
--------
A covariance that stops being finite, or whose diagonal goes negative beyond rounding
(``< -1e-12 trace``), or an innovation covariance ``S`` that is not positive definite raises
:class:`CovarianceError` naming the time (if given) and the cause.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..attitude import euler123_to_quaternion, wrap_angle
from ..errors import ParameterError, require_choice, require_finite
from .measurements import (DEFAULT_M_REF, MAG_MODES, euler_measurement_and_jacobian, euler_residual_from_vectors,
                           field_azimuth, heading_jacobian, heading_mode_model, vector_pair_model)
from .tunings import TuningSigmas, tuning_sigmas
from ..errors import AirbearingError

__all__ = [
    "VARIANTS",
    "Q_NOISE_MODES",
    "ACC_LP_FILTERS",
    "DEFAULT_S_G",
    "DEFAULT_B_CAL_DEG",
    "DEFAULT_B_CAL",
    "CovarianceError",
    "FilterConfig",
    "AttitudeFilter",
    "FilterState",
    "VectorModel",
    "attitude_error_covariance",
    "euler_and_sigma",
]

VARIANTS = ("FKEq", "FKEqb", "MEKF")
#: gyro-bias models (MEKF)
BIAS_MODELS = ("walk", "markov")
Q_NOISE_MODES = ("step", "density")
#: what the MEKF's accelerometer low-pass filters (``acc_lp_filter``)
ACC_LP_FILTERS = ("direction", "vector", "butterworth", "strapdown")

#: Calibrated gyro scale-factor and misalignment matrix (4.4), SPEC.md section 5
DEFAULT_S_G = (
    (0.999998, 0.001119, -0.001261),
    (-0.000909, 0.999999, 0.000079),
    (0.002063, 0.001298, 0.999996),
)
#: Calibrated gyro bias (4.5) in deg/s, as the document gives it
DEFAULT_B_CAL_DEG = (0.0003152282, -0.0007883985, 0.0001748655)
#: The same in rad/s
DEFAULT_B_CAL = tuple(math.radians(v) for v in DEFAULT_B_CAL_DEG)

_N_STATES = {"FKEq": 4, "FKEqb": 7, "MEKF": 7}  # MEKF: P0 in the FMU layout (attitude, unused, bias)
_N_NOISES = {"FKEq": 4, "FKEqb": 6, "MEKF": 6}


class CovarianceError(AirbearingError, FloatingPointError):
    """The filter's covariance is no longer finite or positive: the estimate is lost."""


def _sigmas(name: str, values, count: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != count:
        raise ParameterError(name, values, f"{count} values")
    for i, v in enumerate(values, start=1):
        if not (math.isfinite(v) and v >= 0.0):
            raise ParameterError(f"{name}_{i}", v, "a finite number >= 0 (a standard deviation)")
    return values


@dataclass(frozen=True)
class FilterConfig:
    """Everything that defines one filter, validated on construction.

    Attributes
    ----------
    variant : str
        ``FKEq`` (4 states) or ``FKEqb`` (7 states).
    P0_sigma : tuple of float
        Initial standard deviations: 4 (FKEq) or 7 (FKEqb); all > 0.
    Q_sigma : tuple of float
        Process-noise standard deviations: 4 (FKEq) or 6 (FKEqb); >= 0.
    R_sigma : tuple of float
        Measurement-noise standard deviations of ``phi, theta, psi`` in rad; > 0.
    q_noise : str
        ``density`` (``Qd = G Q G^T dt``, default) or ``step`` (``Qd = G Q G^T``).
    joseph : bool
        Joseph-form covariance update (default True).
    S_g : tuple of 3 tuples of 3 float
        Gyro scale-factor and misalignment matrix.
    b_cal : tuple of 3 float
        Calibrated gyro bias in rad/s (the bias of FKEq).
    bias_model : str
        MEKF: ``walk`` (random walk, default) or ``markov`` (first-order Gauss-Markov about
        the initial bias, time constant ``bias_tau``).
    bias_tau : float
        MEKF, ``markov``: time constant in s (> 0).
    rest_rate : float
        MEKF: rest detection threshold on the corrected rate, rad/s (0 = off; see
        :mod:`fmus.estimator.mekf`).
    rest_samples : float
        MEKF: averaging of the rate for the rest detection (>= 1 samples).
    rest_sigma : float
        MEKF: sigma of the zero-rate pseudo-measurement, rad/s (> 0).
    rest_acc : float
        MEKF: largest ``| |f| - 1 g |`` (g) of a sample at rest (vectors).
    heading_decoupled : bool
        MEKF, ``mag_mode = heading``: the magnetometer's gain projected on the vertical (it
        turns the heading only, and leaves the bias).
    gyro_scale_sigma : float
        MEKF: relative gyro scale-factor uncertainty, an angle noise growing with the rate
        (>= 0; 0 = off).
    acc_lp_samples : float
        MEKF, vectors: low-pass of the accelerometer direction in the reference frame over
        this many samples (>= 1; 1 = off).
    acc_lp_filter : str
        MEKF, vectors, ``acc_lp_samples > 1``: what is low-passed and how (:data:`ACC_LP_FILTERS`):
        ``direction`` (the unit direction, first order; default), ``vector`` (the specific
        force itself, first order) or ``butterworth`` (the specific force, second-order
        Butterworth of time constant ``acc_lp_samples`` samples), each in the reference frame
        seen through the prior; or ``strapdown`` (the second-order Butterworth of the specific
        force in the gyro-only strapdown frame, as VQF filters it: a measurement that does not
        depend on the estimate).
    mag_ref_samples : float
        MEKF, vectors, field-deviation weighting: the reference magnitude and dip the deviation
        is measured from follow the measured field (through the prior) over this many samples
        (exponential, >= 1), so that a field that has changed for good (another place in the
        room) is believed again once the change is older than that; 0 = the fixed reference
        (default).
    mag_gate_norm : float
        MEKF, vectors: the magnetic-disturbance gate (0 = off, default): the field is taken as
        disturbed while its averaged magnitude deviation (``mag_dev_samples``) exceeds this
        fraction of the reference's or its averaged dip deviation exceeds ``mag_gate_dip``;
        while disturbed the magnetometer is rejected (the gyro holds the heading). As VQF
        detects a disturbance (Laidig and Seel 2023: norm and dip against a reference).
    mag_gate_dip : float
        MEKF, ``mag_gate_norm > 0``: the dip deviation of a disturbed field, rad (> 0).
    mag_gate_samples : float
        MEKF, ``mag_gate_norm > 0``: the rejection's time limit in samples (0 = none): a
        disturbance that lasts longer (counted up while disturbed, down twice as fast while
        not) is taken as the new field, whose magnitude and dip become the reference.
    mag_dev_deadband : float
        MEKF, vectors, field-deviation weighting (``mag_dev_weight > 0``): the part of the
        averaged relative magnitude deviation the weighting ignores (>= 0; 0 = off, default,
        the weighting as without it): the magnetometer's variance grows with
        ``max(0, |dn| - mag_dev_deadband)^2`` instead of ``dn^2``, so a field a few percent
        stronger where the motion happens is still believed while a magnet is not.
    mag_dev_deadband_dip : float
        MEKF, as ``mag_dev_deadband`` for the averaged dip deviation, rad (>= 0; 0 = off):
        ``max(0, |dd| - mag_dev_deadband_dip)^2`` instead of ``dd^2``.
    mag_innovation_gate : float
        MEKF, vectors, ``mag_mode = heading``: a soft innovation gate of the heading residual,
        in sigmas (>= 0; 0 = off, default): a residual ``r`` beyond ``g`` sigmas of its predicted
        variance ``(C d)^T P_tt (C d) + R_mag`` raises ``R_mag`` to ``r^2 / g^2 - (C d)^T P_tt (C d)``,
        so that it sits on the gate. A field turned by a disturbance in azimuth alone, which no
        magnitude or dip test sees, moves the heading by at most ``g`` sigmas a sample, while a
        lasting heading error is still corrected, more slowly (no lock-out).

    Raises
    ------
    ParameterError
        Naming the first value out of range.
    """

    variant: str = "FKEq"
    P0_sigma: tuple[float, ...] = (0.01, 0.01, 0.01, 0.01)
    Q_sigma: tuple[float, ...] = (0.002, 0.002, 0.002, 0.00002)
    R_sigma: tuple[float, ...] = (0.001, 0.001, 0.001)
    q_noise: str = "density"
    joseph: bool = True
    S_g: tuple = DEFAULT_S_G
    b_cal: tuple[float, float, float] = DEFAULT_B_CAL
    bias_model: str = "walk"
    bias_tau: float = 1000.0
    rest_rate: float = 0.0
    rest_samples: float = 100.0
    rest_sigma: float = 1e-3
    rest_acc: float = 0.05
    heading_decoupled: bool = False
    gyro_scale_sigma: float = 0.0
    acc_lp_samples: float = 1.0
    acc_lp_filter: str = "direction"
    mag_ref_samples: float = 0.0
    mag_gate_norm: float = 0.0
    mag_gate_dip: float = 0.17453292519943295
    mag_gate_samples: float = 0.0
    mag_dev_deadband: float = 0.0
    mag_dev_deadband_dip: float = 0.0
    mag_innovation_gate: float = 0.0

    def __post_init__(self) -> None:
        require_choice("variant", self.variant, VARIANTS)
        require_choice("bias_model", self.bias_model, BIAS_MODELS)
        for name, low, what in (("bias_tau", 0.0, "> 0 s"), ("rest_sigma", 0.0, "> 0 rad/s"),
                                ("rest_acc", 0.0, "> 0 g")):
            v = require_finite(name, getattr(self, name))
            if not v > low:
                raise ParameterError(name, v, what)
            object.__setattr__(self, name, float(v))
        v = require_finite("rest_rate", self.rest_rate)
        if v < 0.0:
            raise ParameterError("rest_rate", v, ">= 0 rad/s (0 = off)")
        object.__setattr__(self, "rest_rate", float(v))
        v = require_finite("rest_samples", self.rest_samples)
        if v < 1.0:
            raise ParameterError("rest_samples", v, ">= 1 (samples)")
        object.__setattr__(self, "rest_samples", float(v))
        object.__setattr__(self, "heading_decoupled", bool(self.heading_decoupled))
        v = require_finite("gyro_scale_sigma", self.gyro_scale_sigma)
        if v < 0.0:
            raise ParameterError("gyro_scale_sigma", v, ">= 0 (relative; 0 = off)")
        object.__setattr__(self, "gyro_scale_sigma", float(v))
        v = require_finite("acc_lp_samples", self.acc_lp_samples)
        if v < 1.0:
            raise ParameterError("acc_lp_samples", v, ">= 1 (samples; 1 = off)")
        object.__setattr__(self, "acc_lp_samples", float(v))
        require_choice("acc_lp_filter", self.acc_lp_filter, ACC_LP_FILTERS)
        v = require_finite("mag_ref_samples", self.mag_ref_samples)
        if not (v == 0.0 or v >= 1.0):
            raise ParameterError("mag_ref_samples", v, "0 (the fixed reference) or >= 1 (samples)")
        object.__setattr__(self, "mag_ref_samples", float(v))
        for name, what in (("mag_gate_norm", ">= 0 (relative; 0 = off)"),
                           ("mag_gate_samples", ">= 0 (samples; 0 = none)"),
                           ("mag_dev_deadband", ">= 0 (relative; 0 = off)"),
                           ("mag_dev_deadband_dip", ">= 0 rad (0 = off)"),
                           ("mag_innovation_gate", ">= 0 sigmas (0 = off)")):
            v = require_finite(name, getattr(self, name))
            if v < 0.0:
                raise ParameterError(name, v, what)
            object.__setattr__(self, name, float(v))
        v = require_finite("mag_gate_dip", self.mag_gate_dip)
        if not v > 0.0:
            raise ParameterError("mag_gate_dip", v, "> 0 rad")
        object.__setattr__(self, "mag_gate_dip", float(v))
        require_choice("q_noise", self.q_noise, Q_NOISE_MODES)
        n, m = _N_STATES[self.variant], _N_NOISES[self.variant]
        p0 = _sigmas("P0_sigma", self.P0_sigma, n)
        for i, v in enumerate(p0, start=1):
            if not v > 0.0:
                raise ParameterError(f"P0_sigma_{i}", v, "> 0 (P0 must be positive definite)")
        object.__setattr__(self, "P0_sigma", p0)
        object.__setattr__(self, "Q_sigma", _sigmas("Q_sigma", self.Q_sigma, m))
        r = _sigmas("R_sigma", self.R_sigma, 3)
        for i, v in enumerate(r, start=1):
            if not v > 0.0:
                raise ParameterError(f"R_sigma_{i}", v, "> 0 (R must be positive definite)")
        object.__setattr__(self, "R_sigma", r)
        S = np.array(self.S_g, dtype=float)
        if S.shape != (3, 3):
            raise ParameterError("S_g", self.S_g, "a 3x3 matrix")
        for (i, j), v in np.ndenumerate(S):
            require_finite(f"S_g_{i + 1}{j + 1}", v)
        if not abs(np.linalg.det(S)) > 1e-6:
            raise ParameterError("S_g", S.tolist(), "an invertible matrix")
        object.__setattr__(self, "S_g", tuple(tuple(float(v) for v in row) for row in S))
        b = tuple(float(v) for v in self.b_cal)
        for axis, v in zip("xyz", b):
            require_finite(f"b_cal_{axis}", v)
        object.__setattr__(self, "b_cal", b)

    @property
    def n_states(self) -> int:
        """4 for FKEq, 7 for FKEqb."""
        return _N_STATES[self.variant]

    @classmethod
    def from_tuning(cls, variant: str = "FKEq", tuning: str = "document", q_noise: str = "density",
                    P0_sigma=None, Q_sigma=None, R_sigma=None, joseph: bool = True,
                    S_g=DEFAULT_S_G, b_cal=DEFAULT_B_CAL, **mekf) -> "FilterConfig":
        """A configuration from a named preset, with optional overrides.

        Parameters
        ----------
        variant, tuning, q_noise : str
            See :class:`FilterConfig` and :mod:`.tunings`.
        P0_sigma, Q_sigma, R_sigma : sequence of float, optional
            Overrides, element by element: a value 0 takes the preset's, a positive value
            replaces it; the sequences may be longer than the variant needs (the FMU passes 7,
            6 and 3 values; FKEq uses the first 4 of P0 and Q).
        joseph : bool
        S_g, b_cal
            Gyro calibration.
        **mekf
            ``bias_model``, ``bias_tau``, ``rest_rate``, ``rest_samples``, ``rest_sigma``,
            ``rest_acc``, ``heading_decoupled``, ``gyro_scale_sigma``, ``acc_lp_samples``, ``acc_lp_filter``, ``mag_ref_samples``, ``mag_gate_norm``, ``mag_gate_dip``,
            ``mag_gate_samples``, ``mag_dev_deadband``, ``mag_dev_deadband_dip``, ``mag_innovation_gate`` (MEKF; any other
            name is refused).

        Raises
        ------
        ParameterError
            Naming the unknown preset or variant, or the negative sigma.
        """
        require_choice("variant", variant, VARIANTS)
        preset: TuningSigmas = tuning_sigmas(tuning, variant)

        def merge(name: str, base: tuple[float, ...], over) -> tuple[float, ...]:
            if over is None:
                return base
            over = [float(v) for v in over]
            if len(over) < len(base):
                raise ParameterError(name, over, f"at least {len(base)} values")
            for i, o in enumerate(over, start=1):  # the unused ones too: a typo should not pass silently
                if not (math.isfinite(o) and o >= 0.0):
                    raise ParameterError(f"{name}_{i}", o, "a finite number >= 0 (0 = from the preset)")
            return tuple(o if o > 0.0 else b for b, o in zip(base, over))

        return cls(variant=variant,
                   P0_sigma=merge("P0_sigma", preset.P0_sigma, P0_sigma),
                   Q_sigma=merge("Q_sigma", preset.Q_sigma, Q_sigma),
                   R_sigma=merge("R_sigma", preset.R_sigma, R_sigma),
                   q_noise=q_noise, joseph=joseph, S_g=S_g, b_cal=b_cal, **mekf)


@dataclass(frozen=True)
class VectorModel:
    """Reference directions of the ``vectors`` measurement.

    Attributes
    ----------
    m_ref : tuple of 3 float
        Reference magnetic field in NED (any unit; only its direction is used).
    mag_mode : str
        ``full``: the magnetometer direction (3 components); ``heading``: its heading only.
    acc_norm_weight : float
        Adaptive accelerometer noise (rad per g, >= 0; 0 = off): the accelerometer direction
        sigma becomes ``sqrt(s_a^2 + (w | |f| - 1 g |)^2)``. A specific force whose magnitude
        is not 1 g carries a linear acceleration that tilts its direction by at least about
        ``| |f| - 1 g |`` rad; the accelerometer (``f`` in g) is then believed less.
    mag_dev_weight : float
        Adaptive magnetometer noise (rad per unit of field deviation, >= 0; 0 = off, the
        default, which leaves the filter exactly as without it): the magnetometer sigma
        (``R_sigma[2]``, for ``full`` and ``heading``) becomes ``sqrt(s_m^2 + (w d)^2)`` with
        ``d = sqrt(dn^2 + dd^2)``, ``dn = |m| / |m_ref| - 1`` the relative deviation of the
        field's magnitude (``m`` in the unit of ``m_ref``) and ``dd`` the deviation (rad) of its
        dip seen through the prior from the dip of ``m_ref``, both averaged over the samples
        (see ``mag_dev_samples``). An indoor field that differs from the one of the
        alignment in magnitude or inclination is usually also turned in azimuth; the
        magnetometer is then believed less, so the gyro carries the heading through it.
    mag_dev_samples : float
        Averaging of ``dn`` and ``dd`` (>= 1): an exponential moving average with weight
        ``1 / mag_dev_samples`` per sample (1 = the sample itself), which takes the
        magnetometer's own noise out of ``d``. The average starts at 0 (no deviation).

    Raises
    ------
    ParameterError
        For an unknown mode or a field with no direction (zero) or, for ``heading``, a
        vertical field; for ``full`` a field parallel to the vertical gives no heading.
    """

    m_ref: tuple[float, float, float] = DEFAULT_M_REF
    mag_mode: str = "full"
    acc_norm_weight: float = 0.0
    mag_dev_weight: float = 0.0
    mag_dev_samples: float = 1.0

    def __post_init__(self) -> None:
        require_choice("mag_mode", self.mag_mode, MAG_MODES)
        w = require_finite("acc_norm_weight", self.acc_norm_weight)
        if w < 0.0:
            raise ParameterError("acc_norm_weight", w, "a finite number >= 0 (rad per g; 0 = off)")
        object.__setattr__(self, "acc_norm_weight", w)
        w = require_finite("mag_dev_weight", self.mag_dev_weight)
        if w < 0.0:
            raise ParameterError("mag_dev_weight", w, "a finite number >= 0 (rad per unit deviation; 0 = off)")
        object.__setattr__(self, "mag_dev_weight", w)
        n = require_finite("mag_dev_samples", self.mag_dev_samples)
        if n < 1.0:
            raise ParameterError("mag_dev_samples", n, "a finite number >= 1 (samples)")
        object.__setattr__(self, "mag_dev_samples", n)
        m = tuple(float(v) for v in self.m_ref)
        if len(m) != 3:
            raise ParameterError("m_ref", self.m_ref, "3 values (NED)")
        for axis, v in zip("ned", m):
            require_finite(f"m_ref_{axis}", v)
        norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        if not math.hypot(m[0], m[1]) > 1e-6 * norm:
            raise ParameterError("m_ref_n", m[0], "such that m_ref is not vertical (m_ref_n, m_ref_e not both 0): "
                                 "a vertical field gives no heading")
        object.__setattr__(self, "m_ref", m)

    @property
    def r2(self) -> tuple[float, float, float]:
        """Unit reference field direction (NED)."""
        m = self.m_ref
        n = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        return (m[0] / n, m[1] / n, m[2] / n)

    @property
    def declination(self) -> float:
        """Azimuth of the reference field, rad (0 when the reference north is magnetic north)."""
        return math.atan2(self.m_ref[1], self.m_ref[0])


def attitude_error_covariance(q, P_q) -> np.ndarray:
    """Covariance of the small-angle attitude error from the quaternion covariance.

    With ``C_est = (I - [dtheta x]) C_true`` (body axes, as
    :func:`fmus.attitude.rotation_vector_between`), ``dq = q_est - q_true = 0.5 Xi(q) dtheta``
    to first order, and ``Xi(q)^T Xi(q) = I3``, ``Xi(q)^T q = 0`` give
    ``dtheta = 2 Xi(q)^T dq`` and ``P_theta = 4 Xi(q)^T P_q Xi(q)``; the component of ``P_q``
    along ``q`` (the norm) drops out.

    Parameters
    ----------
    q : array_like, shape (4,)
        Unit quaternion estimate.
    P_q : array_like, shape (4, 4)
        Its covariance.

    Returns
    -------
    ndarray, shape (3, 3)
        rad^2.
    """
    e1, e2, e3, eta = (float(v) for v in q)
    Xi = np.array([[eta, -e3, e2], [e3, eta, -e1], [-e2, e1, eta], [-e1, -e2, -e3]])
    return 4.0 * Xi.T @ np.asarray(P_q, dtype=float) @ Xi


def _inverse_spd3(S: np.ndarray) -> tuple[np.ndarray, bool]:
    """Inverse of a symmetric 3x3 matrix by cofactors, and whether it is positive definite."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    ok = a > 0.0 and a * d - b * b > 0.0 and det > 0.0 and math.isfinite(det)
    if not ok:
        return S, False
    r = 1.0 / det
    D = (a * f - c * c) * r
    E = (b * c - a * e) * r
    F = (a * d - b * b) * r
    A *= r
    B *= r
    C *= r
    return np.array([[A, B, C], [B, D, E], [C, E, F]]), True


def _inverse_spd4(S: list, r) -> tuple[tuple, float] | None:
    """Inverse (flat, row-major, 16) of a symmetric 4x4 matrix by Cholesky, and ``r^T S^-1 r``.

    ``S`` is a nested list (the lower triangle is read); None when a pivot is not positive
    or not finite, i.e. ``S`` is not positive definite. ``S = L L^T``, ``M = L^-1``,
    ``S^-1 = M^T M`` and ``r^T S^-1 r = |M r|^2``; in floats, cheaper than numpy's inverse
    for one small matrix.
    """
    (a11, _, _, _), (a21, a22, _, _), (a31, a32, a33, _), (a41, a42, a43, a44) = S
    return _inverse_spd4_lower(a11, a21, a22, a31, a32, a33, a41, a42, a43, a44, r)


def _inverse_spd4_lower(a11: float, a21: float, a22: float, a31: float, a32: float, a33: float, a41: float,
                        a42: float, a43: float, a44: float, r) -> tuple[tuple, float] | None:
    """:func:`_inverse_spd4` of the lower triangle given as floats, row by row (no nested list to build)."""
    if not a11 > 0.0:
        return None
    l11 = math.sqrt(a11)
    l21, l31, l41 = a21 / l11, a31 / l11, a41 / l11
    d = a22 - l21 * l21
    if not d > 0.0:
        return None
    l22 = math.sqrt(d)
    l32, l42 = (a32 - l31 * l21) / l22, (a42 - l41 * l21) / l22
    d = a33 - l31 * l31 - l32 * l32
    if not d > 0.0:
        return None
    l33 = math.sqrt(d)
    l43 = (a43 - l41 * l31 - l42 * l32) / l33
    d = a44 - l41 * l41 - l42 * l42 - l43 * l43
    if not (d > 0.0 and math.isfinite(d)):
        return None
    l44 = math.sqrt(d)
    m11, m22, m33, m44 = 1.0 / l11, 1.0 / l22, 1.0 / l33, 1.0 / l44
    m21 = -l21 * m11 * m22
    m32 = -l32 * m22 * m33
    m43 = -l43 * m33 * m44
    m31 = -(l31 * m11 + l32 * m21) * m33
    m42 = -(l42 * m22 + l43 * m32) * m44
    m41 = -(l41 * m11 + l42 * m21 + l43 * m31) * m44
    s11 = m11 * m11 + m21 * m21 + m31 * m31 + m41 * m41
    s21 = m21 * m22 + m31 * m32 + m41 * m42
    s31 = m31 * m33 + m41 * m43
    s41 = m41 * m44
    s22 = m22 * m22 + m32 * m32 + m42 * m42
    s32 = m32 * m33 + m42 * m43
    s42 = m42 * m44
    s33 = m33 * m33 + m43 * m43
    s43 = m43 * m44
    s44 = m44 * m44
    r1, r2, r3, r4 = r
    z1 = m11 * r1
    z2 = m21 * r1 + m22 * r2
    z3 = m31 * r1 + m32 * r2 + m33 * r3
    z4 = m41 * r1 + m42 * r2 + m43 * r3 + m44 * r4
    return ((s11, s21, s31, s41, s21, s22, s32, s42, s31, s32, s33, s43, s41, s42, s43, s44),
            z1 * z1 + z2 * z2 + z3 * z3 + z4 * z4)


class FilterState(NamedTuple):
    """The filter's estimate at one time (:meth:`AttitudeFilter.state`).

    Attributes
    ----------
    q : list of 4 float
    b : list of 3 float
    P : ndarray
    mag_deviation : tuple of 2 float
        The averaged field deviation of ``mag_dev_weight``.
    """

    q: list
    b: list
    P: np.ndarray
    mag_deviation: tuple


def euler_and_sigma(q, P) -> tuple[tuple, tuple]:
    """``h(q)`` and the one-sigma of the Euler angles from ``P_a = H_q P_q H_q^T`` (2.39).

    Parameters
    ----------
    q : sequence of 4 float
    P : ndarray
        The filter's covariance (its upper-left 4x4 block is used).
    """
    angles, Hl = euler_measurement_and_jacobian(q)
    H = np.array(Hl)
    d = np.diagonal(H @ P[:4, :4] @ H.T).tolist()
    return angles, (math.sqrt(max(d[0], 0.0)), math.sqrt(max(d[1], 0.0)), math.sqrt(max(d[2], 0.0)))


def rotation_terms(wx: float, wy: float, wz: float, dt: float, t: float | None = None) -> tuple:
    """The exact ``Phi_q = c I4 + s Omega(w)`` (2.8-2.9) of a rate held over ``dt``, in floats.

    Returns ``(c, s wx, s wy, s wz, |w|^2, |w|)`` (the filters' covariance propagation uses the
    norms too).

    Raises
    ------
    FloatingPointError
        If the rotation over the step is not finite (a non-finite or huge corrected rate).
    """
    wn2 = wx * wx + wy * wy + wz * wz
    wn = math.sqrt(wn2)
    half = 0.5 * dt * wn
    if not math.isfinite(half):
        where = "" if t is None else f" at t = {t:.6g} s"
        raise FloatingPointError(f"the rotation over the step{where} is not finite: corrected rate "
                                 f"|w| = {wn!r} rad/s (check the gyro input)")
    c = math.cos(half)
    if half < 1e-4:
        s = 0.5 * dt * (1.0 - half * half / 6.0)
    else:
        s = math.sin(half) / wn
    return c, s * wx, s * wy, s * wz, wn2, wn


def rotate(q, c: float, sx: float, sy: float, sz: float) -> list:
    """``Phi_q q`` renormalised (the terms of :func:`rotation_terms`)."""
    e1, e2, e3, eta = q
    n1 = c * e1 + sz * e2 - sy * e3 + sx * eta
    n2 = -sz * e1 + c * e2 + sx * e3 + sy * eta
    n3 = sy * e1 - sx * e2 + c * e3 + sz * eta
    n4 = -sx * e1 - sy * e2 - sz * e3 + c * eta
    r = 1.0 / math.sqrt(n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4)
    return [n1 * r, n2 * r, n3 * r, n4 * r]


class EstimateAccess:
    """What both filters (:class:`AttitudeFilter`, the MEKF) publish the same way: the residual
    of the last update (the angles of a vector update computed when first read), the quaternion
    and bias estimates, and the corrected rate. Needs ``_q``, ``_b``, ``_S``, ``_residual`` and
    ``_residual_args``."""

    @property
    def residual(self) -> tuple[float, float, float]:
        """Residual of the last update in rad.

        After a vector update the angles are computed when first read (TRIAD of the sample
        against the prior), so a caller that never reads them does not pay for them.
        """
        if self._residual_args is not None:
            self._residual = euler_residual_from_vectors(*self._residual_args)
            self._residual_args = None
        return self._residual

    @residual.setter
    def residual(self, value) -> None:
        self._residual = value
        self._residual_args = None

    @property
    def q(self) -> np.ndarray:
        """Quaternion estimate ``[e1, e2, e3, eta]`` (unit norm)."""
        return np.array(self._q)

    @property
    def b(self) -> np.ndarray:
        """Bias estimate in rad/s (``b_cal`` for FKEq)."""
        return np.array(self._b)

    def corrected_rate(self, gyro) -> tuple[float, float, float]:
        """``S_g w_g - b`` in rad/s for a gyro reading ``w_g`` (rad/s)."""
        s = self._S
        gx, gy, gz = gyro
        b = self._b
        return (s[0] * gx + s[1] * gy + s[2] * gz - b[0],
                s[3] * gx + s[4] * gy + s[5] * gz - b[1],
                s[6] * gx + s[7] * gy + s[8] * gz - b[2])


class AttitudeFilter(EstimateAccess):
    """The FKEq / FKEqb extended Kalman filter (one instance per run).

    Parameters
    ----------
    config : FilterConfig
    q0 : array_like, shape (4,), optional
        Initial quaternion (normalised here); default from ``euler0``.
    euler0 : array_like, shape (3,), optional
        Initial 1-2-3 Euler angles in rad, used if ``q0`` is not given (default zero).
    b0 : array_like, shape (3,), optional
        Initial bias estimate of FKEqb in rad/s (default zero, the document's case 1;
        pass ``config.b_cal`` for its case 2). Ignored by FKEq, whose bias is ``b_cal``.

    Attributes
    ----------
    vectors : VectorModel
        Reference directions of :meth:`vector_update` (default field :data:`DEFAULT_M_REF`).
    residual : tuple of 3 float
        ``wrap(y - h(x-))`` of the last update (rad); zeros before the first and after a
        skipped update. After a :meth:`vector_update` the residual shown as 1-2-3 angles:
        the TRIAD angles of the two measured vectors minus those of the prior.
    vector_residual : tuple of 6 float
        ``[f/|f|, m/|m|] - h(x-)`` of the last vector update (unit vectors; zeros otherwise).
    heading_residual : float
        Declination minus the azimuth of the measured field through the prior (rad) at the
        last vector update; the magnetometer's residual in the ``heading`` mode.
    nis : float
        ``r^T S^-1 r`` of the last update (NaN if skipped).
    w_corrected : tuple of 3 float
        The rate ``S_g w_g - b`` used by the last propagation (rad/s).

    The sample-level loop (measurement modes, missing samples, counters, the outputs of a
    sample) is :class:`fmus.estimator.core.AttitudeEstimator`'s.
    """

    def __init__(self, config: FilterConfig, q0=None, euler0=None, b0=None,
                 vectors: VectorModel | None = None) -> None:
        if config.variant not in ("FKEq", "FKEqb"):
            raise ParameterError("variant", config.variant, "FKEq or FKEqb for the additive filter "
                                 "(MEKF: fmus.estimator.mekf.MultiplicativeFilter)")
        self.config = config
        self.vectors = vectors if vectors is not None else VectorModel()
        self._r2 = self.vectors.r2
        self._declination = self.vectors.declination
        self._heading_only = self.vectors.mag_mode == "heading"
        sa2, sm2 = config.R_sigma[0] ** 2, config.R_sigma[2] ** 2
        self._R_vector_sigmas2 = (sa2, sm2)  # accelerometer and magnetometer variances (before weighting)
        self._acc_weight = self.vectors.acc_norm_weight
        self._mag_weight = self.vectors.mag_dev_weight
        self._mag_alpha = 1.0 / self.vectors.mag_dev_samples
        m = self.vectors.m_ref
        self._m_ref_norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        self._dip_ref = math.asin(max(-1.0, min(1.0, self._r2[2])))
        #: averaged relative field-magnitude and dip (rad) deviations (``mag_dev_weight``)
        self.mag_deviation = (0.0, 0.0)
        n = config.n_states
        self._n = n
        self._bias_state = config.variant == "FKEqb"
        if q0 is None:
            q0 = euler123_to_quaternion(np.zeros(3) if euler0 is None else np.asarray(euler0, dtype=float))
        q0 = [float(v) for v in q0]
        norm = math.sqrt(sum(v * v for v in q0))
        if not (norm > 0.0 and math.isfinite(norm)):
            raise ParameterError("q0", q0, "a finite non-zero quaternion")
        self._q = [v / norm for v in q0]
        if self._bias_state:
            b = (0.0, 0.0, 0.0) if b0 is None else tuple(float(v) for v in b0)
            for axis, v in zip("xyz", b):
                require_finite(f"b0_{axis}", v)
        else:
            b = config.b_cal
        self._b = list(b)
        self._S = tuple(v for row in config.S_g for v in row)
        self.P = np.diag(np.square(np.array(config.P0_sigma)))
        self._R = np.diag(np.square(np.array(config.R_sigma)))
        self._R_diag = np.square(np.array(config.R_sigma))
        qvar = np.square(np.array(config.Q_sigma))
        self._qvar_gyro = qvar[:3] if self._bias_state else None
        self._qvar_quat = None if self._bias_state else qvar
        self._qvar_bias = qvar[3:] if self._bias_state else None
        self._density = config.q_noise == "density"
        self._joseph = config.joseph
        self._T = np.eye(n)  # blockdiag(N, I3) of the last update
        self._Phi = np.eye(n)
        # (scale, FKEq's Qd or FKEqb's propagation buffers) for the last step scale
        self._Qd_cache: tuple[float, object] = (-1.0, None)
        self._residual = (0.0, 0.0, 0.0)
        self._residual_args = None
        self.vector_residual = (0.0,) * 6
        self.heading_residual = 0.0
        self.nis = math.nan
        self.w_corrected = self.corrected_rate((0.0, 0.0, 0.0))

    # -- state ---------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """State vector: ``q`` (FKEq) or ``[q, b]`` (FKEqb)."""
        return np.array(self._q + self._b) if self._bias_state else np.array(self._q)

    def quaternion(self) -> tuple[float, float, float, float]:
        """Quaternion estimate as a tuple of floats (scalar last)."""
        return tuple(self._q)

    def bias(self) -> tuple[float, float, float]:
        """Bias estimate as a tuple of floats (rad/s; ``b_cal`` for FKEq)."""
        return tuple(self._b)

    def state(self) -> "FilterState":
        """What the next update and propagation start from (see :meth:`restore`).

        The filter replaces its lists and arrays rather than changing them in place, so the
        record holds references, not copies.
        """
        return FilterState(self._q, self._b, self.P, self.mag_deviation)

    def restore(self, state: "FilterState") -> None:
        """Return to a state of :meth:`state` (an update made again from the same prior)."""
        self._q, self._b, self.P, self.mag_deviation = state

    @staticmethod
    def euler_and_sigma(q, P) -> tuple[tuple, tuple]:
        """The Euler angles of ``q`` and their one-sigma from this filter's covariance ``P``
        (:func:`euler_and_sigma`)."""
        return euler_and_sigma(q, P)

    def euler(self) -> tuple[float, float, float]:
        """Estimated 1-2-3 Euler angles ``h(q)`` in rad."""
        return euler_measurement_and_jacobian(self._q)[0]

    def euler_covariance(self) -> np.ndarray:
        """Covariance of the Euler angles ``P_a = H_q P_q H_q^T`` (2.39), rad^2, at the estimate."""
        H = np.array(euler_measurement_and_jacobian(self._q)[1])
        return H @ self.P[:4, :4] @ H.T

    def euler_sigma(self) -> tuple[float, float, float]:
        """One-sigma of the Euler angles (square roots of the diagonal of :meth:`euler_covariance`)."""
        d = np.diagonal(self.euler_covariance())
        return (math.sqrt(max(d[0], 0.0)), math.sqrt(max(d[1], 0.0)), math.sqrt(max(d[2], 0.0)))

    def attitude_error_covariance(self) -> np.ndarray:
        """``P_theta = 4 Xi(q)^T P_q Xi(q)`` (3x3, rad^2): see :func:`attitude_error_covariance`."""
        return attitude_error_covariance(self._q, self.P[:4, :4])

    def bias_sigma(self) -> np.ndarray:
        """One-sigma of the bias estimate (rad/s; zeros for FKEq, whose bias is ``b_cal``)."""
        return np.sqrt(np.diagonal(self.P)[4:]) if self._bias_state else np.zeros(3)

    def measurement_jacobian(self) -> np.ndarray:
        """``H = dh/dx`` at the estimate: ``H_q`` (3x4) for FKEq, ``[H_q, 0]`` (3x7) for FKEqb."""
        H = np.zeros((3, self._n))
        H[:, :4] = euler_measurement_and_jacobian(self._q)[1]
        return H

    @property
    def transition_matrix(self) -> np.ndarray:
        """``Phi`` of the last propagation (4x4 or 7x7; identity before the first)."""
        if self._bias_state:
            cached = self._Qd_cache[1]
            return np.eye(7) if cached is None else cached[0][:, :7].copy()
        return self._Phi.copy()

    # -- filter --------------------------------------------------------------------
    def propagate(self, gyro, dt: float, t: float | None = None) -> None:
        """Propagate state and covariance over ``dt`` with the gyro reading held.

        Parameters
        ----------
        gyro : sequence of 3 float
            Gyro reading ``w_g`` in rad/s at the start of the step (finite).
        dt : float
            Step in s (> 0).
        t : float, optional
            Time at the start of the step, for error messages.

        Raises
        ------
        CovarianceError
            If the propagated covariance is not finite or not positive.
        """
        wx, wy, wz = self.corrected_rate(gyro)
        self.w_corrected = (wx, wy, wz)
        c, sx, sy, sz, wn2, wn = rotation_terms(wx, wy, wz, dt, t)
        self._q = rotate(self._q, c, sx, sy, sz)  # q+ = Phi_q q
        e1, e2, e3, eta = self._q
        dot = np.dot
        if self._bias_state:
            x = wn * dt
            if x < 1e-2:
                x2 = x * x
                a = dt * dt * (0.5 - x2 / 24.0 + x2 * x2 / 720.0)
                bc = dt * dt * dt * (1.0 / 6.0 - x2 / 120.0 + x2 * x2 / 5040.0)
            else:
                a = (1.0 - math.cos(x)) / wn2
                bc = (x - math.sin(x)) / (wn2 * wn)
            d = dt - bc * wn2
            # M = d I3 - a [w x] + bc w w^T  (= dt I3 - a [w x] + bc [w x]^2)
            bx, by, bz = bc * wx, bc * wy, bc * wz
            m11, m12, m13 = d + bx * wx, a * wz + bx * wy, -a * wy + bx * wz
            m21, m22, m23 = -a * wz + by * wx, d + by * wy, a * wx + by * wz
            m31, m32, m33 = a * wy + bz * wx, -a * wx + bz * wy, d + bz * wz
            # Xi(q_k+1) rows: [eta, -e3, e2], [e3, eta, -e1], [-e2, e1, eta], [-e1, -e2, -e3];
            # Psi = -0.5 Xi M, written with h = -0.5 e, he = -0.5 eta
            h1, h2, h3, h4 = -0.5 * e1, -0.5 * e2, -0.5 * e3, -0.5 * eta
            # P+ = Phi P Phi^T + G Q G^T as one product [Phi G] blockdiag(P, Q) [Phi G]^T, with
            # G = [Xi(q+); 0 I3] and Q = blockdiag(0.25 s q_gyro, s q_bias): two matrix products
            # instead of five (numpy's per-call cost dominates at this size)
            M, W = self._propagation_buffers(dt if self._density else 1.0)
            M[:4, :10] = np.array((
                c, sz, -sy, sx,
                h4 * m11 - h3 * m21 + h2 * m31, h4 * m12 - h3 * m22 + h2 * m32, h4 * m13 - h3 * m23 + h2 * m33,
                eta, -e3, e2,
                -sz, c, sx, sy,
                h3 * m11 + h4 * m21 - h1 * m31, h3 * m12 + h4 * m22 - h1 * m32, h3 * m13 + h4 * m23 - h1 * m33,
                e3, eta, -e1,
                sy, -sx, c, sz,
                -h2 * m11 + h1 * m21 + h4 * m31, -h2 * m12 + h1 * m22 + h4 * m32, -h2 * m13 + h1 * m23 + h4 * m33,
                -e2, e1, eta,
                -sx, -sy, -sz, c,
                -h1 * m11 - h2 * m21 - h3 * m31, -h1 * m12 - h2 * m22 - h3 * m32, -h1 * m13 - h2 * m23 - h3 * m33,
                -e1, -e2, -e3,
            )).reshape(4, 10)
            W[:7, :7] = self.P
            P = dot(dot(M, W), M.T)
        else:
            Phi = np.array((c, sz, -sy, sx, -sz, c, sx, sy, sy, -sx, c, sz, -sx, -sy, -sz, c)).reshape(4, 4)
            self._Phi = Phi
            P = dot(dot(Phi, self.P), Phi.T) + self._quat_Qd(dt if self._density else 1.0)
        self.P = P
        self._check_covariance(t, "propagation")

    def _quat_Qd(self, scale: float) -> np.ndarray:
        cached_scale, Qd = self._Qd_cache
        if cached_scale != scale:
            Qd = np.diag(self._qvar_quat * scale)
            self._Qd_cache = (scale, Qd)
        return Qd

    def _propagation_buffers(self, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """FKEqb's ``[Phi G]`` (7x13) and ``blockdiag(P, Q)`` (13x13), ``Q`` set for ``scale``."""
        cached_scale, buffers = self._Qd_cache
        if cached_scale != scale:
            M = np.zeros((7, 13))
            M[4:, 4:7] = np.eye(3)
            M[4:, 10:] = np.eye(3)
            W = np.zeros((13, 13))
            W[7:, 7:] = np.diag(np.concatenate((0.25 * scale * self._qvar_gyro, scale * self._qvar_bias)))
            buffers = (M, W)
            self._Qd_cache = (scale, buffers)
        return buffers

    def measurement_update(self, y, t: float | None = None) -> tuple[float, float, float]:
        """Update with a measurement of the three Euler angles (2.34-2.36), then renormalise.

        Parameters
        ----------
        y : sequence of 3 float
            Measured ``(phi, theta, psi)`` in rad (finite).
        t : float, optional
            Time of the measurement, for error messages.

        Returns
        -------
        tuple of 3 float
            Residual ``wrap(y - h(x-))`` in rad.

        Raises
        ------
        CovarianceError
            If ``H P- H^T + R`` is not positive definite or the updated covariance is not
            finite or not positive.
        """
        angles, Hl = euler_measurement_and_jacobian(self._q)
        res = (wrap_angle(float(y[0]) - angles[0]), wrap_angle(float(y[1]) - angles[1]),
               wrap_angle(float(y[2]) - angles[2]))
        dot = np.dot
        H = np.array(Hl)
        P = self.P
        PHt = dot(P[:, :4], H.T)
        S = dot(H, PHt[:4]) + self._R
        Sinv, ok = _inverse_spd3(S)
        if not ok:
            raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R = {S.tolist()} "
                                  "is not positive definite")
        K = dot(PHt, Sinv)
        r = np.array(res)
        self._correct(K, H, dot(K, r).tolist(), self._R_diag, t, PHt)
        self.residual = res
        self.nis = float(dot(r, dot(Sinv, r)))
        self._check_covariance(t, "measurement update")
        return res

    def vector_update(self, f_body, m_body, t: float | None = None, angles: bool = True) -> tuple[float, float, float]:
        """Update with the accelerometer and magnetometer directions (``vectors``), then renormalise.

        Parameters
        ----------
        f_body : sequence of 3 float
            Specific force in body axes (any unit; finite, non-zero).
        m_body : sequence of 3 float
            Magnetic field in body axes (any unit; finite, non-zero).
        t : float, optional
            Time of the measurement, for error messages.
        angles : bool
            Compute the residual as angles now and return it (else zeros are returned and
            :attr:`residual` computes it when read).

        Returns
        -------
        tuple of 3 float
            The residual shown as 1-2-3 angles (see :attr:`residual`).

        Raises
        ------
        CovarianceError
            As :meth:`measurement_update`.
        ValueError
            If a vector is zero.
        """
        fx, fy, fz = (float(v) for v in f_body)
        mx, my, mz = (float(v) for v in m_body)
        nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        nm = math.sqrt(mx * mx + my * my + mz * mz)
        if not (nf > 0.0 and nm > 0.0):
            raise ValueError("the vectors measurement needs non-zero accelerometer and magnetometer readings")
        self._vector_update(fx, fy, fz, mx, my, mz, nf, nm, t)
        return self.residual if angles else (0.0, 0.0, 0.0)

    def _vector_update(self, fx: float, fy: float, fz: float, mx: float, my: float, mz: float,
                       nf: float, nm: float, t: float | None) -> None:
        """:meth:`vector_update` on checked readings (``nf``, ``nm`` their norms, > 0)."""
        q0 = self._q
        heading = self._heading_only
        if heading:
            ha, Ha, hm, azimuth, Hpsi = heading_mode_model(q0, self._r2, (mx, my, mz))
            H = np.array(Ha + Hpsi).reshape(4, 4)
            psi_res = wrap_angle(self._declination - azimuth)
        else:
            h, Hf = vector_pair_model(q0, self._r2)
            ha, hm = h[:3], h[3:]
            H = np.array(Hf).reshape(6, 4)
            psi_res = wrap_angle(self._declination - field_azimuth(q0, (mx, my, mz)))
        ya = (fx / nf - ha[0], fy / nf - ha[1], fz / nf - ha[2])
        ym = (mx / nm - hm[0], my / nm - hm[1], mz / nm - hm[2])
        r = ya + (psi_res,) if heading else ya + ym
        ra, rm = self._R_vector_sigmas2
        if self._acc_weight > 0.0:
            dev = self._acc_weight * (nf - 1.0)
            ra += dev * dev
        if self._mag_weight > 0.0:
            e1, e2, e3, eta = q0
            # down component of the field's direction in NED through the prior: third row of C^T
            md = (2.0 * (e1 * e3 - e2 * eta) * mx + 2.0 * (e2 * e3 + e1 * eta) * my
                  + (eta * eta - e1 * e1 - e2 * e2 + e3 * e3) * mz) / (nm * (e1 * e1 + e2 * e2 + e3 * e3 + eta * eta))
            a = self._mag_alpha
            dn0, dd0 = self.mag_deviation
            dn = dn0 + a * (nm / self._m_ref_norm - 1.0 - dn0)
            dd = dd0 + a * (math.asin(max(-1.0, min(1.0, md))) - self._dip_ref - dd0)
            self.mag_deviation = (dn, dd)
            rm += self._mag_weight * self._mag_weight * (dn * dn + dd * dd)
        dot = np.dot
        PHt = dot(self.P[:, :4], H.T)
        S = dot(H, PHt[:4])
        if heading:
            Sl = S.tolist()
            Sl[0][0] += ra
            Sl[1][1] += ra
            Sl[2][2] += ra
            Sl[3][3] += rm
            inverse = _inverse_spd4(Sl, r)
            if inverse is None:
                raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R is not positive definite")
            Sinv = np.array(inverse[0]).reshape(4, 4)
            self.nis = inverse[1]
            Rd = np.array((ra, ra, ra, rm))
        else:
            Rd = np.array((ra, ra, ra, rm, rm, rm))
            S += np.diag(Rd)
            try:
                Sinv = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                Sinv = None
            if Sinv is None or not (math.isfinite(Sinv.sum()) and min(Sinv.diagonal().tolist()) > 0.0):
                raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R is not positive definite")
            rv = np.array(r)
            self.nis = float(dot(rv, dot(Sinv, rv)))
        K = dot(PHt, Sinv)
        self._correct(K, H, dot(K, r).tolist(), Rd, t, PHt)
        self._residual_args = (q0, (fx, fy, fz), (mx, my, mz), self.vectors.m_ref)
        self.vector_residual = ya + ym
        self.heading_residual = psi_res
        self._check_covariance(t, "measurement update")

    def update_vectors_sample(self, f_body, m_body, t: float | None = None) -> bool:
        """:meth:`vector_update` if both readings are present, finite and non-zero; else a skipped update."""
        if f_body is not None and m_body is not None:
            fx, fy, fz = f_body
            mx, my, mz = m_body
            fx, fy, fz, mx, my, mz = float(fx), float(fy), float(fz), float(mx), float(my), float(mz)
            nf = math.sqrt(fx * fx + fy * fy + fz * fz)
            nm = math.sqrt(mx * mx + my * my + mz * mz)
            # finite norms imply finite components (a NaN or an infinity propagates into them)
            if 0.0 < nf < math.inf and 0.0 < nm < math.inf:
                self._vector_update(fx, fy, fz, mx, my, mz, nf, nm, t)
                return True
        self.residual = (0.0, 0.0, 0.0)
        self.vector_residual = (0.0,) * 6
        self.heading_residual = 0.0
        self.nis = math.nan
        return False

    def _correct(self, K: np.ndarray, H_q: np.ndarray, dx: list, R_diag: np.ndarray, t, PHt: np.ndarray) -> None:
        """Apply an update ``x+ = x- + dx`` (``dx = K r``), renormalise ``q`` and update ``P``.

        ``H_q`` is the quaternion block of the measurement Jacobian, ``R_diag`` the diagonal
        of ``R`` and ``PHt = P- H^T``. The renormalisation Jacobian ``N = (I4 - q q^T)/|q|`` is
        folded into the update: ``P+ = A P- A^T + T K R K^T T^T`` with ``T = blockdiag(N, I3)``
        and ``A = T (I - K H)`` (Joseph form), or ``T (P- - K H P-) T^T`` (short form).
        """
        dot = np.dot
        q0 = self._q
        e1, e2, e3, eta = q0[0] + dx[0], q0[1] + dx[1], q0[2] + dx[2], q0[3] + dx[3]
        if self._bias_state:
            b = self._b
            self._b = [b[0] + dx[4], b[1] + dx[5], b[2] + dx[6]]
        norm = math.sqrt(e1 * e1 + e2 * e2 + e3 * e3 + eta * eta)
        if not (norm > 0.0 and math.isfinite(norm)):
            raise CovarianceError(f"{_when(t)}the updated quaternion has norm {norm}")
        inv = 1.0 / norm
        q1, q2, q3, q4 = e1 * inv, e2 * inv, e3 * inv, eta * inv
        self._q = [q1, q2, q3, q4]
        # N in floats: cheaper than the outer product and its numpy temporaries
        n12, n13, n14 = -q1 * q2 * inv, -q1 * q3 * inv, -q1 * q4 * inv
        n23, n24, n34 = -q2 * q3 * inv, -q2 * q4 * inv, -q3 * q4 * inv
        T = self._T
        T[:4, :4] = np.array(((1.0 - q1 * q1) * inv, n12, n13, n14,
                              n12, (1.0 - q2 * q2) * inv, n23, n24,
                              n13, n23, (1.0 - q3 * q3) * inv, n34,
                              n14, n24, n34, (1.0 - q4 * q4) * inv)).reshape(4, 4)
        P = self.P
        if self._joseph:
            TK = dot(T, K)
            A = T.copy()
            A[:, :4] -= dot(TK, H_q)
            self.P = dot(dot(A, P), A.T) + dot(TK * R_diag, TK.T)
        else:
            P = P - dot(K, PHt.T)
            self.P = dot(dot(T, P), T.T)

    def _check_covariance(self, t: float | None, where: str) -> None:
        P = self.P
        if not math.isfinite(P.sum()):
            raise CovarianceError(f"{_when(t)}the covariance is not finite after the {where}")
        d = P.diagonal().tolist()
        low = min(d)
        if low < 0.0 and low < -1e-12 * sum(d):
            raise CovarianceError(f"{_when(t)}the covariance is not positive after the {where}: "
                                  f"diagonal element {d.index(low) + 1} is {low:.3g}")

    def update_sample(self, y, t: float | None = None) -> bool:
        """Measurement update if ``y`` is present and finite; otherwise a skipped update.

        Returns
        -------
        bool
            Whether the update was made. When skipped, :attr:`residual` is zero and
            :attr:`nis` NaN.
        """
        if y is not None and all(math.isfinite(float(v)) for v in y):
            self.measurement_update(y, t)
            return True
        self.residual = (0.0, 0.0, 0.0)
        self.nis = math.nan
        return False


def _when(t: float | None) -> str:
    return "" if t is None else f"at t = {t:.6g} s: "
