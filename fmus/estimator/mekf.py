"""Multiplicative (error-state) extended Kalman filter of attitude and gyro bias: ``MEKF``.

The aerospace standard for attitude (Lefferts, Markley and Shuster 1982; Markley and
Crassidis, *Fundamentals of Spacecraft Attitude Determination and Control*, 2014, ch. 6),
plain Python and numpy, no FMI. Same protocol as :class:`fmus.estimator.ekf.AttitudeFilter`
(``update_sample``, ``update_vectors_sample``, ``propagate``, ``state``/``restore``, ...), so
:class:`fmus.estimator.core.AttitudeEstimator` and the FMU run either.

State and error state
---------------------
- Estimate: the unit quaternion ``q`` (NED -> body, scalar last) and the gyro bias ``b``
  (rad/s). Gyro model ``w = S_g w_g - b`` as FKEqb.
- Error state (6): the attitude error ``dtheta`` in body axes, ``C_true = (I - [dtheta x]) C(q)``
  (``q_true = dq(dtheta) (x) q``), and ``db = b_true - b``. Its covariance ``P`` is 6x6.
- The quaternion is never updated additively: the update's ``dtheta`` is applied by the exact
  rotation ``q <- dq(dtheta) (x) q`` with ``dq = [sin(|dtheta|/2) dtheta/|dtheta|,
  cos(|dtheta|/2)]`` (unit by construction; renormalised against rounding), then the error
  is reset to zero and ``P`` is mapped by the reset Jacobian
  ``T = blockdiag(I - [dtheta/2 x], I)``: ``P <- T P T^T`` (Markley and Crassidis, 6.2;
  the first-order covariance of the error about the new estimate).

Propagation (rate held over the step)
-------------------------------------
- ``q <- Phi_q(w) q`` exactly (as FKEq/FKEqb).
- Error dynamics ``dtheta' = -[w x] dtheta - db - n_g``; bias ``db' = n_b`` (``bias_model =
  "walk"``) or ``db' = -db / tau + n_b`` (``"markov"``: first-order Gauss-Markov about the
  initial bias ``b0``, the estimate decays towards ``b0`` with time constant ``tau``).
- ``Phi = [[A, -M], [0, beta I]]``: ``A = exp(-[w x] dt) = I - (sin x/|w|) [w x] + ((1 - cos x)/|w|^2)
  [w x]^2``, ``x = |w| dt``; ``M = int_0^dt exp(-[w x] s) ds`` (the matrix of FKEqb's ``Psi``);
  ``beta = 1`` (walk) or ``exp(-dt/tau)`` (markov; ``M`` then neglects the decay within the
  step, an error of order ``dt/tau``).
- ``Qd`` (``q_noise = "density"``): the closed form for a rate-independent noise
  (Farrenkopf): ``Q_tt = (s_g^2 dt + s_b^2 dt^3 / 3) I``, ``Q_tb = -(s_b^2 dt^2 / 2) I``,
  ``Q_bb = s_b^2 dt I`` (walk) or ``s_b^2 tau/2 (1 - exp(-2 dt/tau)) I`` (markov);
  ``"step"``: ``diag(s_g^2, s_b^2)`` per step.

Measurements (analytic Jacobians, tested against finite differences)
--------------------------------------------------------------------
- ``euler``: ``h(q)`` the 1-2-3 angles; ``H = [0.5 H_q Xi(q), 0]`` (``dq = 0.5 Xi(q) dtheta``).
- ``vectors``: ``y = [f/|f|, m/|m|]``, ``h = [C r1, C r2]``; ``H = [[(C r) x], 0]`` for each
  direction (``C_true r = C r + [(C r) x] dtheta``). With ``mag_mode = "heading"`` the
  magnetometer gives the heading residual (declination minus the azimuth of the field seen
  through the prior) along the vertical only: ``H_psi = [(C d)^T, 0]``, ``d`` the down axis,
  so the magnetometer cannot tilt the estimate. With ``heading_decoupled`` the gain of that
  row is also projected on the vertical (the heading residual can neither tilt the estimate
  through the covariance's correlations nor move the bias; the Joseph form keeps ``P`` right
  for this suboptimal gain), as the complementary filters decouple heading from inclination.
- ``acc_lp_samples`` (>= 1; 1 = off): the accelerometer direction is low-passed in the
  reference frame before the update (seen through the prior; exponential, weight
  ``1 / acc_lp_samples``), and the low-passed direction, rotated back to the body, is the
  measurement: an acceleration that comes and goes (a translation back and forth, a
  vibration, the centripetal term of a rotation) averages out, gravity stays (the idea of
  VQF's inclination correction, Laidig and Seel 2023). ``acc_lp_filter`` says what is
  low-passed: ``direction`` (the above), ``vector`` (the specific force itself, first order),
  ``butterworth`` (the specific force, second-order Butterworth of time constant
  ``acc_lp_samples``, :func:`butterworth_coefficients`), each seen through the prior, or
  ``strapdown``: that Butterworth in the gyro-only strapdown frame (a quaternion propagated
  with the corrected rate only, never updated), ``C(q_g) lp(C(q_g)^T f)``: as VQF filters it,
  a measurement that depends on the data and the bias but not on the estimate, so that the
  filter can believe it almost fully without a loop through its own corrections (through the
  prior, ``R_acc = 0.003`` diverged on BROAD).
- ``gyro_scale_sigma`` (relative, 0 = off): a gyro scale-factor error ``s`` acts as an angle
  noise proportional to the rate; ``(s |w|)^2 dt`` (density; ``(s |w| dt)^2`` per step) is
  added to each attitude variance, so the filter trusts the vector measurements more while
  it turns fast.
- Adaptive noise as :class:`fmus.estimator.ekf.VectorModel` (``acc_norm_weight``,
  ``mag_dev_weight``, ``mag_dev_samples``: the accelerometer believed less when ``|f|``
  departs from 1 g, the magnetometer when the field's magnitude or dip departs from the
  reference, so the gyro carries the heading through a disturbance).
- ``mag_dev_deadband``, ``mag_dev_deadband_dip`` (0 = off): a dead zone of that weighting:
  the magnetometer's variance grows with ``max(0, |dn| - mag_dev_deadband)^2 +
  max(0, |dd| - mag_dev_deadband_dip)^2`` instead of ``dn^2 + dd^2``, so that a field a few
  percent off the reference (another spot of the room) is still believed, a magnet not.
- ``mag_ref_samples`` (0 = off): the reference magnitude and dip of that deviation follow the
  measured field (exponential over ``mag_ref_samples``), so a field that changed for good is
  believed again after a while (VQF's acceptance of a new field, Laidig and Seel 2023), while
  a short disturbance still deviates from it.
- Magnetic-disturbance gate (``mag_gate_norm > 0``; after VQF's magnetic disturbance
  rejection, Laidig and Seel 2023): the field is disturbed while its averaged magnitude
  deviates from the reference's by more than ``mag_gate_norm`` (relative) or its averaged dip
  by more than ``mag_gate_dip``; then the magnetometer's variance is set to
  ``_REJECTED_VARIANCE`` (its gain vanishes: the gyro holds the heading), and the reference
  does not follow the field (``mag_ref_samples``). A rejection longer than
  ``mag_gate_samples`` (counted up while disturbed, down twice as fast while not) ends: the
  field then seen is taken as the new reference, and believed.
- Soft innovation gate of the heading (``mag_innovation_gate = g > 0``, ``mag_mode =
  heading``): the heading residual ``r`` against its predicted variance ``s = (C d)^T P_tt
  (C d) + R_mag`` (``R_mag`` after the weighting); when ``r^2 > g^2 s``, ``R_mag`` is raised to
  ``r^2 / g^2 - (C d)^T P_tt (C d)`` so that the residual sits on the gate. The correction of
  one sample is then bounded, a field turned in azimuth alone (which the magnitude and dip
  tests cannot see) pulls the heading slowly, and a lasting error is still corrected (a soft
  gate has no lock-out). With it the magnetometer can be believed more (a smaller
  ``R_sigma_3``: a faster heading) where the field is undisturbed.
- Rest detection (``rest_rate > 0``): when the corrected rate ``|S_g w_g - b|``, averaged
  over ``rest_samples`` samples (exponential), and the sample's own are both below
  ``rest_rate`` (rad/s), and ``|f|`` is within ``rest_acc`` of 1 g, the table is taken to be
  at rest and a zero-rate pseudo-measurement ``0 = S_g w_g - b_true + n`` updates the bias
  (``H = [0, I]``, sigma ``rest_sigma`` rad/s): the bias learns from the rest intervals
  without a magnetometer or accelerometer error leaking into it.

Update (Joseph form) ``K = P H^T S^-1``, ``dx = K r``, ``P <- (I - K H) P (I - K H)^T + K R K^T``,
then the reset. ``S`` 3x3 by cofactors, 4x4 by Cholesky, 6x6 by LAPACK; one that is not
positive definite raises :class:`fmus.estimator.ekf.CovarianceError`.

Arithmetic (issue #19 point 5: each small numpy call costs about a microsecond, so they are
few): ``P H^T``, ``S``, ``K``, ``dx`` and the reset's rows in Python floats, using the structure
of ``H`` (cross products for the vector rows); the Joseph update with the reset folded in as one
product ``[T - L H, L] blockdiag(P, R) [T - L H, L]^T`` (``L = T K``); the propagation as
``Phi P Phi^T + Qd`` with ``Phi``'s first three rows written into a buffer; the heading mode's
update (the bench default) with its reset rows and ``L H_t`` written out (:meth:`_correct_heading`),
and the covariance checked from its diagonal. The same filter as before that rewrite to rounding
(``tests/mekf_reference.py``).
"""

from __future__ import annotations

import math
import operator

import numpy as np

from ..attitude import euler123_to_quaternion, wrap_angle
from ..errors import ParameterError, require_finite
from .ekf import (CovarianceError, EstimateAccess, FilterConfig, FilterState, VectorModel, _inverse_spd4_lower, _when,
                  rotate, rotation_terms)
from .measurements import _azimuth, _direction_terms, euler_measurement_and_jacobian

__all__ = ["MultiplicativeFilter", "BIAS_MODELS", "mekf_euler_and_sigma", "butterworth_coefficients"]

#: gyro-bias models of the MEKF
BIAS_MODELS = ("walk", "markov")
_dot = np.dot
_fromiter = np.fromiter
_isfinite = math.isfinite
#: the magnetometer's variance while the disturbance gate rejects it (rad^2): its gain vanishes
_REJECTED_VARIANCE = 1e12


def mekf_euler_and_sigma(q, P) -> tuple[tuple, tuple]:
    """Euler angles of ``q`` and their one-sigma from the MEKF's error covariance ``P``.

    ``P_a = H_t P_tt H_t^T`` with ``H_t = 0.5 H_q Xi(q)`` the Jacobian of the angles with
    respect to the attitude error: (2.39) written for the three-component error.
    """
    angles, Hl = euler_measurement_and_jacobian(q)
    Ht = np.dot(np.array(Hl), _xi(q)) * 0.5
    d = np.diagonal(np.dot(np.dot(Ht, P[:3, :3]), Ht.T)).tolist()
    return angles, (math.sqrt(max(d[0], 0.0)), math.sqrt(max(d[1], 0.0)), math.sqrt(max(d[2], 0.0)))


def _xi(q) -> np.ndarray:
    e1, e2, e3, eta = q
    return np.array(((eta, -e3, e2), (e3, eta, -e1), (-e2, e1, eta), (-e1, -e2, -e3)))


class MultiplicativeFilter(EstimateAccess):
    """The MEKF (six error states: attitude and gyro bias), one instance per run.

    Parameters
    ----------
    config : FilterConfig
        ``variant = "MEKF"``. ``P0_sigma``: ``[t_x, t_y, t_z, -, b_x, b_y, b_z]`` (attitude
        error in rad, the fourth unused, bias in rad/s); ``Q_sigma``: gyro noise and bias walk
        as FKEqb; ``R_sigma`` as FKEqb; ``bias_model``, ``bias_tau``, ``rest_*``.
    q0, euler0, b0, vectors
        As :class:`fmus.estimator.ekf.AttitudeFilter`.

    Attributes
    ----------
    P : ndarray (6, 6)
        Error-state covariance.
    residual, vector_residual, heading_residual, nis, mag_deviation, w_corrected
        As :class:`fmus.estimator.ekf.AttitudeFilter`.
    rest_updates : int
        Number of zero-rate pseudo-measurements made.
    mag_disturbed : bool
        Whether the disturbance gate rejected the magnetometer at the last update.
    mag_reacquired : int
        Number of times the gate took a lasting disturbance as the new field.
    """

    def __init__(self, config: FilterConfig, q0=None, euler0=None, b0=None,
                 vectors: VectorModel | None = None) -> None:
        if config.variant != "MEKF":
            raise ParameterError("variant", config.variant, "MEKF for the multiplicative filter")
        self.config = config
        self.vectors = vectors if vectors is not None else VectorModel()
        v = self.vectors
        self._r2 = v.r2
        self._declination = v.declination
        self._heading_only = v.mag_mode == "heading"
        self._R_vector_sigmas2 = (config.R_sigma[0] ** 2, config.R_sigma[2] ** 2)
        self._acc_weight = v.acc_norm_weight
        self._mag_weight = v.mag_dev_weight
        self._mag_alpha = 1.0 / v.mag_dev_samples
        m = v.m_ref
        self._m_ref_norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        self._dip_ref = math.asin(max(-1.0, min(1.0, self._r2[2])))
        # the reference of the field deviation: (norm, dip), fixed or following the field (mag_ref_samples)
        self._mag_ref_alpha = 1.0 / config.mag_ref_samples if config.mag_ref_samples > 0.0 else 0.0
        self._field_ref = (self._m_ref_norm, self._dip_ref)
        self.mag_deviation = (0.0, 0.0)
        # the dead zone of the weighting (mag_dev_deadband, mag_dev_deadband_dip; both 0 = off)
        self._dev_band = (config.mag_dev_deadband, config.mag_dev_deadband_dip)
        self._dev_banded = config.mag_dev_deadband > 0.0 or config.mag_dev_deadband_dip > 0.0
        # the soft innovation gate of the heading residual (sigmas; 0 = off)
        self._innov_gate = config.mag_innovation_gate
        # the magnetic-disturbance gate (mag_gate_norm > 0): thresholds, time limit, rejection count
        self._gate_norm = config.mag_gate_norm
        self._gate_dip = config.mag_gate_dip
        self._gate_limit = config.mag_gate_samples
        self._gate_count = 0.0
        self.mag_disturbed = False
        self.mag_reacquired = 0
        if q0 is None:
            q0 = euler123_to_quaternion(np.zeros(3) if euler0 is None else np.asarray(euler0, dtype=float))
        q0 = [float(x) for x in q0]
        norm = math.sqrt(sum(x * x for x in q0))
        if not (norm > 0.0 and math.isfinite(norm)):
            raise ParameterError("q0", q0, "a finite non-zero quaternion")
        self._q = [x / norm for x in q0]
        b = (0.0, 0.0, 0.0) if b0 is None else tuple(float(x) for x in b0)
        for axis, x in zip("xyz", b):
            require_finite(f"b0_{axis}", x)
        self._b = list(b)
        self._b0 = b
        self._S = tuple(x for row in config.S_g for x in row)
        s = config.P0_sigma
        self.P = np.diag(np.square(np.array((s[0], s[1], s[2], s[4], s[5], s[6]))))
        self._R_diag_floats = tuple(float(x) * float(x) for x in config.R_sigma)
        self._buffers: dict = {}  # blockdiag(P, R) of the Joseph product, [P; -G^T] of the short form, by m
        qv = np.square(np.array(config.Q_sigma))
        self._qg, self._qb = float(qv[0]), float(qv[3])  # isotropic (the first of each three)
        self._qg3, self._qb3 = qv[:3], qv[3:]
        self._density = config.q_noise == "density"
        self._markov = config.bias_model == "markov"
        self._tau = config.bias_tau
        self._joseph = config.joseph
        self._Qd_cache: tuple = (-1.0, None)
        self._decoupled = config.heading_decoupled
        self._acc_alpha = 1.0 / config.acc_lp_samples
        self._f_lp = None  # low-passed accelerometer direction in the reference frame (acc_lp_samples)
        self._lp_direction = config.acc_lp_filter == "direction"
        self._butter = (butterworth_coefficients(config.acc_lp_samples)
                        if config.acc_lp_filter in ("butterworth", "strapdown") and config.acc_lp_samples > 1.0 else None)
        # the gyro-only strapdown attitude (NED -> strapdown frame at the start -> body), acc_lp_filter = strapdown
        self._strapdown = self._butter is not None and config.acc_lp_filter == "strapdown"
        self._q_gyro = list(self._q)
        self._scale_var = config.gyro_scale_sigma ** 2
        self._rest_rate = config.rest_rate
        self._rest_alpha = 1.0 / config.rest_samples
        self._rest_R = config.rest_sigma ** 2
        self._rest_acc = config.rest_acc
        self._rate_avg = math.inf
        self.rest_updates = 0
        self._residual = (0.0, 0.0, 0.0)
        self._residual_args = None
        self.vector_residual = (0.0,) * 6
        self.heading_residual = 0.0
        self.nis = math.nan
        self.w_corrected = self.corrected_rate((0.0, 0.0, 0.0))

    # -- state ---------------------------------------------------------------------------------
    def quaternion(self) -> tuple:
        """Quaternion estimate as a tuple of floats."""
        return tuple(self._q)

    def bias(self) -> tuple:
        """Bias estimate as a tuple of floats (rad/s)."""
        return tuple(self._b)

    def state(self) -> FilterState:
        """What the next update and propagation start from (references: nothing is changed in place)."""
        return FilterState(self._q, self._b, self.P, (self.mag_deviation, self._rate_avg, self.rest_updates,
                                                      self._f_lp, self._q_gyro, self._field_ref,
                                                      self._gate_count, self.mag_disturbed, self.mag_reacquired))

    def restore(self, state: FilterState) -> None:
        """Return to a state of :meth:`state`."""
        self._q, self._b, self.P, extra = state
        (self.mag_deviation, self._rate_avg, self.rest_updates, self._f_lp, self._q_gyro, self._field_ref,
         self._gate_count, self.mag_disturbed, self.mag_reacquired) = extra

    euler_and_sigma = staticmethod(mekf_euler_and_sigma)

    def attitude_error_covariance(self) -> np.ndarray:
        """Covariance of the attitude error (3x3, rad^2): the attitude block of :attr:`P`."""
        return self.P[:3, :3].copy()

    def bias_sigma(self) -> np.ndarray:
        """One-sigma of the bias estimate (rad/s)."""
        return np.sqrt(np.diagonal(self.P)[3:])

    def euler(self) -> tuple[float, float, float]:
        """Estimated 1-2-3 Euler angles in rad."""
        return euler_measurement_and_jacobian(self._q)[0]

    # -- Jacobians (public for the tests) ---------------------------------------------------------
    def euler_jacobian(self, q=None) -> np.ndarray:
        """``dh/d(dtheta)`` of the Euler angles (3x3) at ``q`` (default the estimate)."""
        q = self._q if q is None else [float(x) for x in q]
        return 0.5 * np.dot(np.array(euler_measurement_and_jacobian(q)[1]), _xi(q))

    def vector_jacobian(self, q=None) -> np.ndarray:
        """``dh/d(dtheta)`` of ``[C r1, C r2]`` (6x3) at ``q``."""
        q = self._q if q is None else [float(x) for x in q]
        ha, _, hm, _ = _direction_terms(q, self._r2)
        return np.vstack((_skew(ha), _skew(hm)))

    def heading_jacobian(self, q=None) -> np.ndarray:
        """``dh/d(dtheta)`` of the heading (1x3): the body's down axis ``C d``."""
        q = self._q if q is None else [float(x) for x in q]
        ha = _direction_terms(q, self._r2)[0]
        return -np.array(ha).reshape(1, 3)

    def transition(self, w, dt: float) -> np.ndarray:
        """``Phi`` (6x6) of the error state over ``dt`` at the corrected rate ``w``."""
        Phi = np.zeros((6, 6))
        Phi[:3] = np.reshape(_transition_rows(*[float(x) for x in w], dt), (3, 6))
        Phi[3:, 3:] = np.eye(3) * (math.exp(-dt / self._tau) if self._markov else 1.0)
        return Phi

    # -- filter ----------------------------------------------------------------------------------
    def propagate(self, gyro, dt: float, t: float | None = None) -> None:
        """Propagate estimate and covariance over ``dt`` with the gyro reading held (see module)."""
        wx, wy, wz = self.corrected_rate(gyro)
        if self._rest_rate > 0.0 and self._rest_check(wx, wy, wz):
            wx, wy, wz = self.corrected_rate(gyro)
        self.w_corrected = (wx, wy, wz)
        c, sx, sy, sz, _, _ = rotation_terms(wx, wy, wz, dt, t)
        self._q = rotate(self._q, c, sx, sy, sz)
        if self._strapdown:
            self._q_gyro = rotate(self._q_gyro, c, sx, sy, sz)
        cached_dt, buffers = self._Qd_cache
        Phi, PhiT, top, Qd, beta = buffers if cached_dt == dt else self._propagation_buffers(dt)
        # Phi = [[A, -M], [0, beta I]]: its first three rows from floats, the last three fixed for this dt
        top[...] = _transition_rows(wx, wy, wz, dt)
        if self._markov:
            b0 = self._b0
            b = self._b
            self._b = [b0[0] + (b[0] - b0[0]) * beta, b0[1] + (b[1] - b0[1]) * beta, b0[2] + (b[2] - b0[2]) * beta]
        P = _dot(_dot(Phi, self.P), PhiT)
        P += Qd
        if self._scale_var > 0.0:  # gyro scale-factor error: angle noise growing with the rate
            v = self._scale_var * (wx * wx + wy * wy + wz * wz) * (dt * dt if not self._density else dt)
            P[0, 0] += v
            P[1, 1] += v
            P[2, 2] += v
        self.P = P
        self._check_covariance(t, "propagation")

    def _propagation_buffers(self, dt: float):
        """``(Phi, Phi^T, top, Qd, beta)`` for ``dt``: ``Phi`` (6x6; its last three rows ``[0, beta I]`` set), its
        transpose and a flat view of its first three rows (18; views), ``Qd`` (6x6) and ``beta``."""
        cached_dt, buffers = self._Qd_cache
        if cached_dt != dt:
            beta = math.exp(-dt / self._tau) if self._markov else 1.0
            Phi = np.zeros((6, 6))
            Phi[3:, 3:] = np.eye(3) * beta
            qg, qb = self._qg3, self._qb3
            Qd = np.zeros((6, 6))
            if self._density:
                qbb = qb * (0.5 * self._tau * (1.0 - beta * beta)) if self._markov else qb * dt
                for i in range(3):
                    Qd[i, i] = qg[i] * dt + qb[i] * dt ** 3 / 3.0
                    Qd[i, i + 3] = Qd[i + 3, i] = -qb[i] * dt * dt / 2.0
                    Qd[i + 3, i + 3] = qbb[i]
            else:
                for i in range(3):
                    Qd[i, i] = qg[i]
                    Qd[i + 3, i + 3] = qb[i]
            buffers = (Phi, Phi.T, Phi.reshape(-1)[:18], Qd, beta)
            self._Qd_cache = (dt, buffers)
        return buffers

    def _rest_check(self, wx: float, wy: float, wz: float) -> bool:
        """Zero-rate pseudo-measurement of the bias when the table is at rest (module docstring); whether made."""
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)
        avg = self._rate_avg
        avg = rate if not math.isfinite(avg) else avg + self._rest_alpha * (rate - avg)
        self._rate_avg = avg
        if not (avg < self._rest_rate and rate < self._rest_rate and self._acc_at_rest):
            return False
        # the corrected rate w = S w_g - b = w_true + db + n, w_true = 0: y = w, h = db, H = [0, I]; P H^T = P[:, 3:]
        R = self._rest_R
        p = self.P.tolist()
        p3, p4, p5 = p[3], p[4], p[5]
        inverse = _inverse_sym3(p3[3] + R, p3[4], p3[5], p4[4] + R, p4[5], p5[5] + R)
        if inverse is None:
            return False
        A, B, C, D, E, F = inverse
        K = []
        dx = []
        for row in p:
            g1, g2, g3 = row[3], row[4], row[5]
            k = (g1 * A + g2 * B + g3 * C, g1 * B + g2 * D + g3 * E, g1 * C + g2 * E + g3 * F)
            K.append(k)
            dx.append(k[0] * wx + k[1] * wy + k[2] * wz)
        # Joseph form with the reset folded in: (T - L H) P (T - L H)^T + L R L^T, L = T K, H = [0, I]
        hx, hy, hz = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
        L0, L1, L2 = _reset_rows(K, hx, hy, hz)
        (k30, k31, k32), (k40, k41, k42), (k50, k51, k52) = K[3], K[4], K[5]
        Ab = _fromiter((1.0, hz, -hy, -L0[0], -L0[1], -L0[2], *L0,
                        -hz, 1.0, hx, -L1[0], -L1[1], -L1[2], *L1,
                        hy, -hx, 1.0, -L2[0], -L2[1], -L2[2], *L2,
                        0.0, 0.0, 0.0, 1.0 - k30, -k31, -k32, k30, k31, k32,
                        0.0, 0.0, 0.0, -k40, 1.0 - k41, -k42, k40, k41, k42,
                        0.0, 0.0, 0.0, -k50, -k51, 1.0 - k52, k50, k51, k52), float, 54).reshape(6, 9)
        self.P = self._joseph_product(Ab, (R, R, R))
        self._apply(dx, None, False)
        self.rest_updates += 1
        return True

    _acc_at_rest = True  # set by each vector update from |f|

    def update_sample(self, y, t: float | None = None) -> bool:
        """Update with the Euler angles if ``y`` is present and finite; else a skipped update."""
        if y is not None and all(math.isfinite(float(x)) for x in y):
            self.measurement_update(y, t)
            return True
        self.residual = (0.0, 0.0, 0.0)
        self.nis = math.nan
        return False

    def measurement_update(self, y, t: float | None = None) -> tuple[float, float, float]:
        """Update with a measurement of the three Euler angles (rad); the residual ``wrap(y - h(q))``."""
        q = self._q
        angles, Hl = euler_measurement_and_jacobian(q)
        res = (wrap_angle(float(y[0]) - angles[0]), wrap_angle(float(y[1]) - angles[1]),
               wrap_angle(float(y[2]) - angles[2]))
        # H_t = 0.5 H_q Xi(q) (3x3), in floats
        e1, e2, e3, eta = q
        Ht = []
        for h0, h1, h2, h3 in Hl:
            Ht.append((0.5 * (h0 * eta + h1 * e3 - h2 * e2 - h3 * e1), 0.5 * (h1 * eta + h2 * e1 - h0 * e3 - h3 * e2),
                       0.5 * (h0 * e2 - h1 * e1 + h2 * eta - h3 * e3)))
        (h11, h12, h13), (h21, h22, h23), (h31, h32, h33) = Ht
        G = []  # P H^T (6x3)
        for row in self.P.tolist():
            x, y, z = row[0], row[1], row[2]
            G.append((h11 * x + h12 * y + h13 * z, h21 * x + h22 * y + h23 * z, h31 * x + h32 * y + h33 * z))
        (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = G[0], G[1], G[2]
        r1, r2, r3 = self._R_diag_floats
        s11 = h11 * x1 + h12 * x2 + h13 * x3 + r1
        s12 = h11 * y1 + h12 * y2 + h13 * y3
        s13 = h11 * z1 + h12 * z2 + h13 * z3
        s22 = h21 * y1 + h22 * y2 + h23 * y3 + r2
        s23 = h21 * z1 + h22 * z2 + h23 * z3
        s33 = h31 * z1 + h32 * z2 + h33 * z3 + r3
        inverse = _inverse_sym3(s11, s12, s13, s22, s23, s33)
        if inverse is None:
            S = [[x + 0.0 for x in row] for row in ((s11, s12, s13), (s12, s22, s23), (s13, s23, s33))]  # no -0.0
            raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R = {S} is not positive definite")
        A, B, C, D, E, F = inverse
        K = []
        for g1, g2, g3 in G:
            K.append((g1 * A + g2 * B + g3 * C, g1 * B + g2 * D + g3 * E, g1 * C + g2 * E + g3 * F))
        self._correct(K, Ht, res, self._R_diag_floats, t, _euler_lh(Ht))
        self.residual = res
        u1, u2, u3 = res
        self.nis = (u1 * (A * u1 + B * u2 + C * u3) + u2 * (B * u1 + D * u2 + E * u3)
                    + u3 * (C * u1 + E * u2 + F * u3))
        return res

    def update_vectors_sample(self, f_body, m_body, t: float | None = None) -> bool:
        """Update with the two directions if both are present, finite and non-zero; else skipped."""
        if f_body is not None and m_body is not None:
            fx, fy, fz = f_body
            mx, my, mz = m_body
            fx, fy, fz, mx, my, mz = float(fx), float(fy), float(fz), float(mx), float(my), float(mz)
            nf = math.sqrt(fx * fx + fy * fy + fz * fz)
            nm = math.sqrt(mx * mx + my * my + mz * mz)
            if 0.0 < nf < math.inf and 0.0 < nm < math.inf:
                self._vector_update(fx, fy, fz, mx, my, mz, nf, nm, t)
                return True
        self.residual = (0.0, 0.0, 0.0)
        self.vector_residual = (0.0,) * 6
        self.heading_residual = 0.0
        self.nis = math.nan
        return False

    def vector_update(self, f_body, m_body, t: float | None = None) -> tuple[float, float, float]:
        """Update with the two directions (non-zero, finite); the residual as angles."""
        if not self.update_vectors_sample(f_body, m_body, t):
            raise ValueError("the vectors measurement needs finite, non-zero accelerometer and magnetometer readings")
        return self.residual

    def _vector_update(self, fx, fy, fz, mx, my, mz, nf, nm, t) -> None:
        q0 = self._q
        ha, hm = _direction_terms(q0, self._r2, jacobian=False)
        e1, e2, e3, eta = q0
        azimuth = _azimuth(e1, e2, e3, eta, mx, my, mz)
        psi_res = wrap_angle(self._declination - azimuth)
        ux, uy, uz = fx / nf, fy / nf, fz / nf
        if self._acc_alpha < 1.0:
            # low-pass in the reference frame (seen through the prior) or the strapdown frame, back to the body
            if self._strapdown:
                e1, e2, e3, eta = self._q_gyro
            c11, c12, c13 = eta * eta + e1 * e1 - e2 * e2 - e3 * e3, 2.0 * (e1 * e2 + e3 * eta), 2.0 * (e1 * e3 - e2 * eta)
            c21, c22, c23 = 2.0 * (e1 * e2 - e3 * eta), eta * eta - e1 * e1 + e2 * e2 - e3 * e3, 2.0 * (e2 * e3 + e1 * eta)
            c31, c32, c33 = 2.0 * (e1 * e3 + e2 * eta), 2.0 * (e2 * e3 - e1 * eta), eta * eta - e1 * e1 - e2 * e2 + e3 * e3
            vx, vy, vz = (ux, uy, uz) if self._lp_direction else (fx, fy, fz)
            nx = c11 * vx + c21 * vy + c31 * vz
            ny = c12 * vx + c22 * vy + c32 * vz
            nz = c13 * vx + c23 * vy + c33 * vz
            lp = self._f_lp
            if self._butter is not None:
                lp = _butterworth_step(self._butter, lp, nx, ny, nz)
                self._f_lp = lp
            else:
                if lp is None:
                    lp = (nx, ny, nz)
                else:
                    a = self._acc_alpha
                    lp = (lp[0] + a * (nx - lp[0]), lp[1] + a * (ny - lp[1]), lp[2] + a * (nz - lp[2]))
                self._f_lp = lp
            bx = c11 * lp[0] + c12 * lp[1] + c13 * lp[2]
            by = c21 * lp[0] + c22 * lp[1] + c23 * lp[2]
            bz = c31 * lp[0] + c32 * lp[1] + c33 * lp[2]
            nb = math.sqrt(bx * bx + by * by + bz * bz)
            ux, uy, uz = bx / nb, by / nb, bz / nb
            e1, e2, e3, eta = q0
        ya = (ux - ha[0], uy - ha[1], uz - ha[2])
        ym = (mx / nm - hm[0], my / nm - hm[1], mz / nm - hm[2])
        ra, rm = self._R_vector_sigmas2
        dev_a = abs(nf - 1.0)
        self._acc_at_rest = dev_a < self._rest_acc
        if self._acc_weight > 0.0:
            d = self._acc_weight * dev_a
            ra += d * d
        if self._mag_weight > 0.0 or self._gate_norm > 0.0:
            md = (2.0 * (e1 * e3 - e2 * eta) * mx + 2.0 * (e2 * e3 + e1 * eta) * my
                  + (eta * eta - e1 * e1 - e2 * e2 + e3 * e3) * mz) / nm
            a = self._mag_alpha
            dn0, dd0 = self.mag_deviation
            dip = math.asin(max(-1.0, min(1.0, md)))
            ref_norm, ref_dip = self._field_ref
            dn = dn0 + a * (nm / ref_norm - 1.0 - dn0)
            dd = dd0 + a * (dip - ref_dip - dd0)
            self.mag_deviation = (dn, dd)
            disturbed = self._gate_norm > 0.0 and self._mag_gate(dn, dd)
            if self._mag_ref_alpha > 0.0 and not disturbed:
                b = self._mag_ref_alpha
                ref_norm, ref_dip = self._field_ref
                self._field_ref = (ref_norm + b * (nm - ref_norm), ref_dip + b * (dip - ref_dip))
            if self._mag_weight > 0.0:
                dn, dd = self.mag_deviation
                if self._dev_banded:
                    dn, dd = _beyond(dn, self._dev_band[0]), _beyond(dd, self._dev_band[1])
                rm += self._mag_weight * self._mag_weight * (dn * dn + dd * dd)
            if disturbed:
                rm = _REJECTED_VARIANCE
        a1, a2, a3 = ha
        p = self.P.tolist()
        if self._heading_only:
            # H_t rows: [(C r1) x] (3) and the down axis C d = -C r1 (1); P H^T row by row: a x p_i, -a.p_i
            G = []
            for row in p:
                x, y, z = row[0], row[1], row[2]
                G.append((a2 * z - a3 * y, a3 * x - a1 * z, a1 * y - a2 * x, -(a1 * x + a2 * y + a3 * z)))
            G0, G1, G2 = G[0], G[1], G[2]
            # S = H_t (P H^T)[:3] + R, lower triangle, column by column
            x, y, z = G0[0], G1[0], G2[0]
            s11, s21, s31, s41 = a2 * z - a3 * y + ra, a3 * x - a1 * z, a1 * y - a2 * x, -(a1 * x + a2 * y + a3 * z)
            x, y, z = G0[1], G1[1], G2[1]
            s22, s32, s42 = a3 * x - a1 * z + ra, a1 * y - a2 * x, -(a1 * x + a2 * y + a3 * z)
            x, y, z = G0[2], G1[2], G2[2]
            s33, s43 = a1 * y - a2 * x + ra, -(a1 * x + a2 * y + a3 * z)
            x, y, z = G0[3], G1[3], G2[3]
            hph = -(a1 * x + a2 * y + a3 * z)  # the heading's predicted variance without R: (C d)^T P_tt (C d)
            if self._innov_gate > 0.0 and rm < _REJECTED_VARIANCE:
                # soft innovation gate: a residual beyond the gate's sigmas inflates rm until it sits on the gate
                # (a lasting error is still corrected, slowly)
                need = psi_res * psi_res / (self._innov_gate * self._innov_gate) - hph
                if need > rm:
                    rm = need
            s44 = hph + rm
            r = ya + (psi_res,)
            inverse = _inverse_spd4_lower(s11, s21, s22, s31, s32, s33, s41, s42, s43, s44, r)
            if inverse is None:
                raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R is not positive definite")
            i11, i12, i13, i14, _, i22, i23, i24, _, _, i33, i34, _, _, _, i44 = inverse[0]
            self.nis = inverse[1]
            K = []
            for g1, g2, g3, g4 in G:
                K.append([g1 * i11 + g2 * i12 + g3 * i13 + g4 * i14, g1 * i12 + g2 * i22 + g3 * i23 + g4 * i24,
                          g1 * i13 + g2 * i23 + g3 * i33 + g4 * i34, g1 * i14 + g2 * i24 + g3 * i34 + g4 * i44])
            if self._decoupled:
                # the heading residual turns the estimate about the vertical only, and leaves the bias
                along = -a1 * K[0][3] - a2 * K[1][3] - a3 * K[2][3]
                K[0][3], K[1][3], K[2][3] = -a1 * along, -a2 * along, -a3 * along
                K[3][3] = K[4][3] = K[5][3] = 0.0
            if self._joseph:
                self._correct_heading(K, r, (ra, ra, ra, rm), t, a1, a2, a3)
            else:
                Ht = ((0.0, -a3, a2), (a3, 0.0, -a1), (-a2, a1, 0.0), (-a1, -a2, -a3))
                self._correct(K, Ht, r, (ra, ra, ra, rm), t, _heading_lh(a1, a2, a3))
        else:
            b1, b2, b3 = hm
            G = []
            for row in p:
                x, y, z = row[0], row[1], row[2]
                G.append((a2 * z - a3 * y, a3 * x - a1 * z, a1 * y - a2 * x, b2 * z - b3 * y, b3 * x - b1 * z,
                          b1 * y - b2 * x))
            G0, G1, G2 = G[0], G[1], G[2]
            S = []
            for x, y, z in zip(G0, G1, G2):  # the columns of (P H^T)[:3]: S's columns
                S.append((a2 * z - a3 * y, a3 * x - a1 * z, a1 * y - a2 * x, b2 * z - b3 * y, b3 * x - b1 * z,
                          b1 * y - b2 * x))
            S = np.array(S).T + np.diag((ra, ra, ra, rm, rm, rm))
            try:
                Sinv = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                Sinv = None
            if Sinv is None or not (math.isfinite(Sinv.sum()) and min(Sinv.diagonal().tolist()) > 0.0):
                raise CovarianceError(f"{_when(t)}the innovation covariance H P H^T + R is not positive definite")
            r = ya + ym
            rv = np.array(r)
            self.nis = float(_dot(rv, _dot(Sinv, rv)))
            K = _dot(np.array(G), Sinv).tolist()
            Ht = ((0.0, -a3, a2), (a3, 0.0, -a1), (-a2, a1, 0.0), (0.0, -b3, b2), (b3, 0.0, -b1), (-b2, b1, 0.0))
            self._correct(K, Ht, r, (ra, ra, ra, rm, rm, rm), t, _full_lh(a1, a2, a3, b1, b2, b3))
        self._residual_args = (q0, (fx, fy, fz), (mx, my, mz), self.vectors.m_ref)
        self.vector_residual = ya + ym
        self.heading_residual = psi_res

    def _mag_gate(self, dn: float, dd: float) -> bool:
        """The magnetic-disturbance gate (``mag_gate_norm > 0``): whether the field is rejected at this sample.

        Disturbed while ``|dn| > mag_gate_norm`` or ``|dd| > mag_gate_dip`` (the averaged
        deviations from the reference). The rejection count goes up by one per disturbed sample
        and down by two per undisturbed one (not below zero); when it passes
        ``mag_gate_samples`` (> 0) the disturbance is taken as the new field: the reference
        becomes the averaged measured magnitude and dip, the deviation and the count restart
        from zero, and the magnetometer is believed again.
        """
        disturbed = abs(dn) > self._gate_norm or abs(dd) > self._gate_dip
        if not disturbed:
            self._gate_count = max(self._gate_count - 2.0, 0.0)
            self.mag_disturbed = False
            return False
        self._gate_count += 1.0
        if 0.0 < self._gate_limit < self._gate_count:
            ref_norm, ref_dip = self._field_ref
            self._field_ref = (ref_norm * (1.0 + dn), ref_dip + dd)
            self.mag_deviation = (0.0, 0.0)
            self._gate_count = 0.0
            self.mag_reacquired += 1
            self.mag_disturbed = False
            return False
        self.mag_disturbed = True
        return True

    def _correct(self, K: list, Ht, r, R_diag, t, lh) -> None:
        """Covariance update (``H = [H_t, 0]``, ``m`` rows) with the reset folded in, then the reset of the estimate.

        ``K`` the gain (6 rows of ``m`` floats), ``Ht`` the rows of ``H_t`` (``m`` of 3 floats), ``r``
        the residual, ``R_diag`` the diagonal of ``R``, ``lh`` the function that gives the rows of
        ``L H_t`` for the rows of ``L``. With the reset Jacobian ``T = blockdiag(I - [dtheta/2 x], I)``
        (:meth:`_apply`) and ``L = T K`` (``T`` changes the first three rows only), the Joseph form
        ``T [(I - K H) P (I - K H)^T + K R K^T] T^T = (T - L H) P (T - L H)^T + L R L^T`` is one
        product (:meth:`_joseph_product`; valid for any gain, the decoupled heading's too); the short
        form ``T (P - K H P) T^T = [T, L] [P; -H_t P[:3]] T^T``, with ``H P`` from the rows of ``P``
        (after a suboptimal gain the short form's ``P`` is not symmetric: its rows are what it updates).
        """
        m = len(r)
        if m == 4:
            r1, r2, r3, r4 = r
            dx = [k1 * r1 + k2 * r2 + k3 * r3 + k4 * r4 for k1, k2, k3, k4 in K]
        elif m == 3:
            r1, r2, r3 = r
            dx = [k1 * r1 + k2 * r2 + k3 * r3 for k1, k2, k3 in K]
        else:
            dx = [sum(map(operator.mul, k, r)) for k in K]
        hx, hy, hz = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
        L = _reset_rows(K, hx, hy, hz) + (K[3], K[4], K[5])
        if self._joseph:
            (c0, c1, c2), (d0, d1, d2), (e0, e1, e2), u, v, w = lh(L)
            L0, L1, L2, L3, L4, L5 = L
            Ab = _fromiter((1.0 - c0, hz - c1, -hy - c2, 0.0, 0.0, 0.0, *L0,
                            -hz - d0, 1.0 - d1, hx - d2, 0.0, 0.0, 0.0, *L1,
                            hy - e0, -hx - e1, 1.0 - e2, 0.0, 0.0, 0.0, *L2,
                            -u[0], -u[1], -u[2], 1.0, 0.0, 0.0, *L3,
                            -v[0], -v[1], -v[2], 0.0, 1.0, 0.0, *L4,
                            -w[0], -w[1], -w[2], 0.0, 0.0, 1.0, *L5), float, 6 * (6 + m)).reshape(6, 6 + m)
            self.P = self._joseph_product(Ab, R_diag)
        else:
            L0, L1, L2, L3, L4, L5 = L
            B = _fromiter((1.0, hz, -hy, 0.0, 0.0, 0.0, *L0, -hz, 1.0, hx, 0.0, 0.0, 0.0, *L1,
                           hy, -hx, 1.0, 0.0, 0.0, 0.0, *L2, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, *L3,
                           0.0, 0.0, 0.0, 0.0, 1.0, 0.0, *L4, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, *L5),
                          float, 6 * (6 + m)).reshape(6, 6 + m)
            Y, Yp, Yh = self._short_buffers(m)
            P = self.P
            Yp[...] = P
            _dot(_fromiter([-x for h in Ht for x in h], float, 3 * m).reshape(m, 3), P[:3], out=Yh)
            self.P = _dot(_dot(B, Y), B[:, :6].T)
        self._apply(dx, t, False)
        self._check_covariance(t, "measurement update")

    def _correct_heading(self, K: list, r, R_diag, t, a1: float, a2: float, a3: float) -> None:
        """:meth:`_correct` (Joseph form) for the heading mode's ``H_t = [[a x]; -a^T]``, ``a = C r1``:
        the same arithmetic, its rows written out (about 4.5 of the update's 39 us a sample saved in calls
        and tuples; issue #19 point 5)."""
        r1, r2, r3, r4 = r
        (p1, p2, p3, p4), (q1, q2, q3, q4), (s1, s2, s3, s4), L3, L4, L5 = K
        u1, u2, u3, u4 = L3
        v1, v2, v3, v4 = L4
        x1, x2, x3, x4 = L5
        dx0, dx1, dx2 = p1 * r1 + p2 * r2 + p3 * r3 + p4 * r4, q1 * r1 + q2 * r2 + q3 * r3 + q4 * r4, \
            s1 * r1 + s2 * r2 + s3 * r3 + s4 * r4
        dx = [dx0, dx1, dx2, u1 * r1 + u2 * r2 + u3 * r3 + u4 * r4, v1 * r1 + v2 * r2 + v3 * r3 + v4 * r4,
              x1 * r1 + x2 * r2 + x3 * r3 + x4 * r4]
        hx, hy, hz = 0.5 * dx0, 0.5 * dx1, 0.5 * dx2
        # L = T K (_reset_rows), and the rows of L H_t (_heading_lh): (l, w) -> -(a x l) - w a
        l1, l2, l3, w0 = L0 = (p1 + hz * q1 - hy * s1, p2 + hz * q2 - hy * s2, p3 + hz * q3 - hy * s3,
                               p4 + hz * q4 - hy * s4)
        m1, m2, m3, w1 = L1 = (q1 - hz * p1 + hx * s1, q2 - hz * p2 + hx * s2, q3 - hz * p3 + hx * s3,
                               q4 - hz * p4 + hx * s4)
        n1, n2, n3, w2 = L2 = (s1 + hy * p1 - hx * q1, s2 + hy * p2 - hx * q2, s3 + hy * p3 - hx * q3,
                               s4 + hy * p4 - hx * q4)
        Ab = _fromiter((1.0 - (a3 * l2 - a2 * l3 - w0 * a1), hz - (a1 * l3 - a3 * l1 - w0 * a2),
                        -hy - (a2 * l1 - a1 * l2 - w0 * a3), 0.0, 0.0, 0.0, *L0,
                        -hz - (a3 * m2 - a2 * m3 - w1 * a1), 1.0 - (a1 * m3 - a3 * m1 - w1 * a2),
                        hx - (a2 * m1 - a1 * m2 - w1 * a3), 0.0, 0.0, 0.0, *L1,
                        hy - (a3 * n2 - a2 * n3 - w2 * a1), -hx - (a1 * n3 - a3 * n1 - w2 * a2),
                        1.0 - (a2 * n1 - a1 * n2 - w2 * a3), 0.0, 0.0, 0.0, *L2,
                        -(a3 * u2 - a2 * u3 - u4 * a1), -(a1 * u3 - a3 * u1 - u4 * a2), -(a2 * u1 - a1 * u2 - u4 * a3),
                        1.0, 0.0, 0.0, *L3,
                        -(a3 * v2 - a2 * v3 - v4 * a1), -(a1 * v3 - a3 * v1 - v4 * a2), -(a2 * v1 - a1 * v2 - v4 * a3),
                        0.0, 1.0, 0.0, *L4,
                        -(a3 * x2 - a2 * x3 - x4 * a1), -(a1 * x3 - a3 * x1 - x4 * a2), -(a2 * x1 - a1 * x2 - x4 * a3),
                        0.0, 0.0, 1.0, *L5), float, 60).reshape(6, 10)
        self.P = self._joseph_product(Ab, R_diag)
        self._apply(dx, t, False)
        self._check_covariance(t, "measurement update")

    def _joseph_product(self, Ab: np.ndarray, R_diag) -> np.ndarray:
        """``[A, L] blockdiag(P, R) [A, L]^T = A P A^T + L R L^T`` (``R`` diagonal): one product."""
        m = len(R_diag)
        buffers = self._buffers.get(m)
        if buffers is None:
            Z = np.zeros((6 + m, 6 + m))
            # Z, its P block and its R diagonal (views), and the R written there (a constant R is written once)
            buffers = self._buffers[m] = [Z, Z[:6, :6], Z.reshape(-1)[(6 + m) * 6 + 6::7 + m], None]
        Z, Zp, Zr, written = buffers
        Zp[...] = self.P
        if R_diag != written:
            Zr[...] = R_diag
            buffers[3] = R_diag
        return _dot(_dot(Ab, Z), Ab.T)

    def _short_buffers(self, m: int) -> tuple:
        """``Y = [P; -H_t P[:3]]`` ((6 + m) x 6) of the short form, and its two blocks (views)."""
        buffers = self._buffers.get(-m)
        if buffers is None:
            Y = np.zeros((6 + m, 6))
            buffers = self._buffers[-m] = (Y, Y[:6], Y[6:])
        return buffers

    def _apply(self, dx: list, t=None, reset_covariance: bool = True) -> None:
        """``q <- dq(dtheta) (x) q``, ``b <- b + db``, and (unless made by the caller) the covariance
        reset ``P <- T P T^T``, ``T = blockdiag(I - [dtheta/2 x], I)``."""
        tx, ty, tz = dx[0], dx[1], dx[2]
        b = self._b
        self._b = [b[0] + dx[3], b[1] + dx[4], b[2] + dx[5]]
        n = math.sqrt(tx * tx + ty * ty + tz * tz)
        if not math.isfinite(n):
            raise CovarianceError(f"{_when(t)}the attitude correction is not finite")
        if n > 1e-12:
            s = math.sin(0.5 * n) / n
            c = math.cos(0.5 * n)
        else:
            s, c = 0.5, 1.0
        d1, d2, d3 = s * tx, s * ty, s * tz
        e1, e2, e3, eta = self._q
        # dq (x) q with C(p (x) q) = C(p) C(q): vec = c e + eta d - d x e, scalar c eta - d.e
        n1 = c * e1 + eta * d1 - (d2 * e3 - d3 * e2)
        n2 = c * e2 + eta * d2 - (d3 * e1 - d1 * e3)
        n3 = c * e3 + eta * d3 - (d1 * e2 - d2 * e1)
        n4 = c * eta - (d1 * e1 + d2 * e2 + d3 * e3)
        inv = 1.0 / math.sqrt(n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4)
        self._q = [n1 * inv, n2 * inv, n3 * inv, n4 * inv]
        if reset_covariance:
            T = np.eye(6)
            T[:3, :3] = _reset_jacobian(dx)
            self.P = _dot(_dot(T, self.P), T.T)

    def _check_covariance(self, t, where: str) -> None:
        # P is a product F Z F^T (+ Qd): a NaN or an infinity anywhere in F or Z reaches every element of
        # its diagonal (the products are dense: NaN * 0 and inf * 0 are NaN), so the diagonal's sum tells
        # whether P is finite (tests/test_estimator_mekf.py injects one off the diagonal)
        d = self.P.diagonal().tolist()
        total = sum(d)
        if not _isfinite(total):
            raise CovarianceError(f"{_when(t)}the covariance is not finite after the {where}")
        low = min(d)
        if low < 0.0 and low < -1e-12 * total:
            raise CovarianceError(f"{_when(t)}the covariance is not positive after the {where}: "
                                  f"diagonal element {d.index(low) + 1} is {low:.3g}")


def _beyond(x: float, band: float) -> float:
    """The part of ``|x|`` beyond ``band`` (>= 0): ``max(0, |x| - band)``, the weighting's dead zone."""
    return max(0.0, abs(x) - band)


def butterworth_coefficients(tau_samples: float) -> tuple[float, float, float, float, float]:
    """``(b0, b1, b2, a1, a2)`` of the second-order Butterworth low-pass of time constant ``tau_samples``.

    Cut-off ``f_c = sqrt(2) / (2 pi tau)`` (per sample; the time constant as VQF states its
    accelerometer filter's, Laidig and Seel 2023), bilinear transform with pre-warping:
    ``C = tan(pi f_c)``, ``D = C^2 + sqrt(2) C + 1``, ``b = (C^2, 2 C^2, C^2) / D``,
    ``a = (2 (C^2 - 1), C^2 - sqrt(2) C + 1) / D``; unit gain at zero frequency.
    """
    c = math.tan(math.pi * math.sqrt(2.0) / (2.0 * math.pi * tau_samples))
    d = c * c + math.sqrt(2.0) * c + 1.0
    b0 = c * c / d
    return b0, 2.0 * b0, b0, 2.0 * (c * c - 1.0) / d, (1.0 - math.sqrt(2.0) * c + c * c) / d


def _butterworth_step(coeffs, state, x, y, z) -> tuple:
    """One step of :func:`butterworth_coefficients`' filter (transposed direct form II) on three channels.

    ``state`` is ``(y_x, y_y, y_z, s0_x, .., s1_z)`` or None (the first sample: the filter
    starts at rest on it, ``y = x``). Returns the new state; its first three are the output.
    """
    b0, b1, b2, a1, a2 = coeffs
    if state is None:
        # steady state at the input: y = x, s0 = (1 - b0) x, s1 = (b2 - a2) x
        c0, c1 = 1.0 - b0, b2 - a2
        return (x, y, z, c0 * x, c0 * y, c0 * z, c1 * x, c1 * y, c1 * z)
    _, _, _, p0x, p0y, p0z, p1x, p1y, p1z = state
    ox = b0 * x + p0x
    oy = b0 * y + p0y
    oz = b0 * z + p0z
    return (ox, oy, oz, b1 * x - a1 * ox + p1x, b1 * y - a1 * oy + p1y, b1 * z - a1 * oz + p1z,
            b2 * x - a2 * ox, b2 * y - a2 * oy, b2 * z - a2 * oz)


def _reset_jacobian(dx) -> np.ndarray:
    """``I - [dtheta/2 x]`` (3x3) of the reset by the attitude correction ``dx[:3]``."""
    hx, hy, hz = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
    return np.array(((1.0, hz, -hy), (-hz, 1.0, hx), (hy, -hx, 1.0)))


def _reset_rows(K, hx: float, hy: float, hz: float) -> tuple:
    """The first three rows of ``T K``, ``T = I - [h x]`` (``h = dtheta/2``), for the rows ``K[:3]``."""
    K0, K1, K2 = K[0], K[1], K[2]
    if len(K0) == 3:
        (a1, a2, a3), (b1, b2, b3), (c1, c2, c3) = K0, K1, K2
        return ((a1 + hz * b1 - hy * c1, a2 + hz * b2 - hy * c2, a3 + hz * b3 - hy * c3),
                (b1 - hz * a1 + hx * c1, b2 - hz * a2 + hx * c2, b3 - hz * a3 + hx * c3),
                (c1 + hy * a1 - hx * b1, c2 + hy * a2 - hx * b2, c3 + hy * a3 - hx * b3))
    if len(K0) == 4:
        (a1, a2, a3, a4), (b1, b2, b3, b4), (c1, c2, c3, c4) = K0, K1, K2
        return ((a1 + hz * b1 - hy * c1, a2 + hz * b2 - hy * c2, a3 + hz * b3 - hy * c3, a4 + hz * b4 - hy * c4),
                (b1 - hz * a1 + hx * c1, b2 - hz * a2 + hx * c2, b3 - hz * a3 + hx * c3, b4 - hz * a4 + hx * c4),
                (c1 + hy * a1 - hx * b1, c2 + hy * a2 - hx * b2, c3 + hy * a3 - hx * b3, c4 + hy * a4 - hx * b4))
    return ([a + hz * b - hy * c for a, b, c in zip(K0, K1, K2)],
            [b - hz * a + hx * c for a, b, c in zip(K0, K1, K2)],
            [c + hy * a - hx * b for a, b, c in zip(K0, K1, K2)])


def _heading_lh(a1: float, a2: float, a3: float):
    """``L -> L H_t`` for the heading mode's ``H_t = [[a x]; -a^T]``: row ``(l, w) -> -(a x l) - w a``."""
    def lh(L):
        out = []
        for v1, v2, v3, w in L:
            out.append((a3 * v2 - a2 * v3 - w * a1, a1 * v3 - a3 * v1 - w * a2, a2 * v1 - a1 * v2 - w * a3))
        return out
    return lh


def _full_lh(a1: float, a2: float, a3: float, b1: float, b2: float, b3: float):
    """``L -> L H_t`` for the two directions' ``H_t = [[a x]; [b x]]``: row ``(l, n) -> -(a x l) - (b x n)``."""
    def lh(L):
        out = []
        for v1, v2, v3, n1, n2, n3 in L:
            out.append((a3 * v2 - a2 * v3 + b3 * n2 - b2 * n3, a1 * v3 - a3 * v1 + b1 * n3 - b3 * n1,
                        a2 * v1 - a1 * v2 + b2 * n1 - b1 * n2))
        return out
    return lh


def _euler_lh(Ht):
    """``L -> L H_t`` for a dense ``H_t`` (3x3, rows)."""
    (h11, h12, h13), (h21, h22, h23), (h31, h32, h33) = Ht

    def lh(L):
        out = []
        for v1, v2, v3 in L:
            out.append((v1 * h11 + v2 * h21 + v3 * h31, v1 * h12 + v2 * h22 + v3 * h32, v1 * h13 + v2 * h23 + v3 * h33))
        return out
    return lh


def _inverse_sym3(a: float, b: float, c: float, d: float, e: float, f: float) -> tuple | None:
    """``(A, B, C, D, E, F)`` of the inverse ``[[A, B, C], [B, D, E], [C, E, F]]`` of the symmetric
    ``[[a, b, c], [b, d, e], [c, e, f]]`` by cofactors, None if it is not positive definite (as
    :func:`fmus.estimator.ekf._inverse_spd3`, in floats)."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    if not (a > 0.0 and a * d - b * b > 0.0 and det > 0.0 and math.isfinite(det)):
        return None
    r = 1.0 / det
    return A * r, B * r, C * r, (a * f - c * c) * r, (b * c - a * e) * r, (a * d - b * b) * r


def _skew(v) -> np.ndarray:
    x, y, z = v
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def _transition_rows(wx: float, wy: float, wz: float, dt: float) -> tuple:
    """The first three rows of ``Phi``, ``[A, -M]`` (18 floats, row by row).

    ``A = exp(-[w x] dt)``, ``M = int_0^dt exp(-[w x] s) ds``.
    """
    wn2 = wx * wx + wy * wy + wz * wz
    wn = math.sqrt(wn2)
    x = wn * dt
    if x < 1e-2:
        x2 = x * x
        sa = dt * (1.0 - x2 / 6.0 + x2 * x2 / 120.0)                  # sin(x)/|w|
        ca = dt * dt * (0.5 - x2 / 24.0 + x2 * x2 / 720.0)            # (1 - cos x)/|w|^2
        bc = dt * dt * dt * (1.0 / 6.0 - x2 / 120.0 + x2 * x2 / 5040.0)  # (x - sin x)/|w|^3
    else:
        sx = math.sin(x)
        sa = sx / wn
        ca = (1.0 - math.cos(x)) / wn2
        bc = (x - sx) / (wn2 * wn)
    # A = I - sa [w x] + ca [w x]^2, M = dt I - ca [w x] + bc [w x]^2, [w x]^2 = w w^T - |w|^2 I
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    return (1.0 - ca * (yy + zz), sa * wz + ca * xy, -sa * wy + ca * xz,
            -(dt - bc * (yy + zz)), -(ca * wz + bc * xy), -(-ca * wy + bc * xz),
            -sa * wz + ca * xy, 1.0 - ca * (xx + zz), sa * wx + ca * yz,
            -(-ca * wz + bc * xy), -(dt - bc * (xx + zz)), -(ca * wx + bc * yz),
            sa * wy + ca * xz, -sa * wx + ca * yz, 1.0 - ca * (xx + yy),
            -(ca * wy + bc * xz), -(-ca * wx + bc * yz), -(dt - bc * (xx + yy)))
