"""The estimator core: one filter, one measurement mode, samples in, outputs out (no FMI).

:class:`AttitudeEstimator` owns what the FMU publishes: the measurement mode (``euler``,
``accmag`` by TRIAD, ``vectors``), the handling of missing samples (a non-finite gyro reading
is replaced by the last good one, a non-finite or unusable measurement skips the update; both
counted), and the outputs of each sample (:class:`EstimatorOutputs`, whose Euler angles,
sigmas and angle residuals are computed only when read).

Timing (docs/timing.md): the estimate at ``t`` is ``x(t|t)``, the prior at ``t`` updated with
the sample at ``t``. The loop is split in two calls:

- :meth:`AttitudeEstimator.update` makes the measurement update at the current time from the
  prior and returns the outputs. Called again before :meth:`~AttitudeEstimator.propagate`
  (another sample for the same time, as a host that sets its inputs twice), it starts again
  from the same prior: the prior is kept until the propagation.
- :meth:`AttitudeEstimator.propagate` goes to ``t + h`` with the gyro reading of the update
  (or the held good one), and makes that the new prior.

:meth:`AttitudeEstimator.step` is both for one sample (bench replays, benchmarks); the
arithmetic is the same floating-point operations in the same order however the calls are
made, so the FMU, the bench and the benchmarks give the same numbers bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

from ..errors import require_choice
from .ekf import AttitudeFilter, FilterConfig, VectorModel
from .mekf import MultiplicativeFilter
from .measurements import euler_from_accmag, euler_residual_from_vectors

__all__ = ["MEASUREMENTS", "Sample", "EstimatorOutputs", "AttitudeEstimator", "make_filter"]

#: measurement modes: the Euler angles, the TRIAD angles of accelerometer and magnetometer, or the two directions
MEASUREMENTS = ("euler", "accmag", "vectors")


class Sample(NamedTuple):
    """The sensor readings at one time.

    Attributes
    ----------
    gyro : sequence of 3 float
        Gyro reading ``w_g`` in rad/s (non-finite: the last good reading is held).
    euler : sequence of 3 float, optional
        Measured 1-2-3 Euler angles in rad (``euler`` mode).
    acc : sequence of 3 float, optional
        Specific force in body axes, g (``accmag`` and ``vectors``).
    mag : sequence of 3 float, optional
        Magnetic field in body axes, in the unit of ``m_ref`` (``accmag`` and ``vectors``).

    A measurement that is missing (None) or not finite skips the update.
    """

    gyro: tuple
    euler: Optional[tuple] = None
    acc: Optional[tuple] = None
    mag: Optional[tuple] = None


class EstimatorOutputs:
    """Everything the FMU publishes for one sample: the estimate ``x(t|t)`` and its by-products.

    Attributes
    ----------
    q : tuple of 4 float
        Quaternion estimate (NED -> body, scalar last).
    w_hat : tuple of 3 float
        Corrected rate ``S_g w_g - b`` (rad/s) with the gyro reading used for the propagation.
    b : tuple of 3 float
        Bias estimate (rad/s; ``b_cal`` for FKEq).
    update_made : bool
        False when the measurement was missing or not finite (update skipped).
    skipped_updates, held_gyro_samples : int
        Counts up to and including this sample.
    vector_residual : tuple of 6 float
        ``vectors``: ``[f/|f|, m/|m|] - h(x-)`` (zeros otherwise or when skipped).
    heading_residual : float
        ``vectors``: declination minus the azimuth of the measured field through the prior, rad.
    nis : float
        ``r^T S^-1 r`` of the update (NaN if skipped).
    P : ndarray
        Covariance of ``x(t|t)`` (the filter's own state or error state).

    The Euler angles :attr:`euler`, their one-sigma :attr:`sigma` (2.39) and the residual
    :attr:`residual` shown as angles are computed when first read.
    """

    __slots__ = ("q", "w_hat", "b", "update_made", "skipped_updates", "held_gyro_samples", "vector_residual",
                 "heading_residual", "nis", "P", "_derive", "_derived", "_residual", "_residual_args")

    def __init__(self, q, w_hat, b, update_made, skipped_updates, held_gyro_samples, vector_residual,
                 heading_residual, nis, P, derive, residual, residual_args) -> None:
        self.q = q
        self.w_hat = w_hat
        self.b = b
        self.update_made = update_made
        self.skipped_updates = skipped_updates
        self.held_gyro_samples = held_gyro_samples
        self.vector_residual = vector_residual
        self.heading_residual = heading_residual
        self.nis = nis
        self.P = P
        self._derive = derive
        self._derived = None
        self._residual = residual
        self._residual_args = residual_args

    @property
    def euler(self) -> tuple[float, float, float]:
        """1-2-3 Euler angles of :attr:`q`, rad."""
        if self._derived is None:
            self._derived = self._derive(self.q, self.P)
        return self._derived[0]

    @property
    def sigma(self) -> tuple[float, float, float]:
        """One-sigma of the Euler angles from ``P_a = H_q P_q H_q^T`` (2.39), rad."""
        if self._derived is None:
            self._derived = self._derive(self.q, self.P)
        return self._derived[1]

    @property
    def residual(self) -> tuple[float, float, float]:
        """Residual of the update as angles, rad (zeros if skipped).

        ``euler``/``accmag``: ``wrap(y - h(x-))``; ``vectors``: the TRIAD angles of the sample
        minus those of the prior.
        """
        if self._residual_args is not None:
            self._residual = euler_residual_from_vectors(*self._residual_args)
            self._residual_args = None
        return self._residual


def make_filter(config: FilterConfig, q0=None, euler0=None, b0=None, vectors: VectorModel | None = None):
    """The filter of ``config.variant``: :class:`AttitudeFilter` (FKEq, FKEqb) or
    :class:`MultiplicativeFilter` (MEKF), with the same arguments."""
    cls = MultiplicativeFilter if config.variant == "MEKF" else AttitudeFilter
    return cls(config, q0=q0, euler0=euler0, b0=b0, vectors=vectors)


_ZERO3 = (0.0, 0.0, 0.0)
_ZERO6 = (0.0,) * 6
_isfinite = math.isfinite


class AttitudeEstimator:
    """A filter with its measurement mode, fed one :class:`Sample` at a time.

    Parameters
    ----------
    config : FilterConfig
    measurement : str
        ``euler`` (the sample's Euler angles), ``accmag`` (TRIAD of its accelerometer and
        magnetometer against ``vectors.m_ref``) or ``vectors`` (the two directions).
    q0, euler0, b0
        Initial estimate (see :class:`AttitudeFilter`).
    vectors : VectorModel, optional
        Reference field and the ``vectors`` options (default :class:`VectorModel`); ``accmag``
        uses its ``m_ref``.

    Raises
    ------
    ParameterError
        For an unknown measurement mode, or those of :class:`AttitudeFilter`.
    """

    def __init__(self, config: FilterConfig, measurement: str = "euler", q0=None, euler0=None, b0=None,
                 vectors: VectorModel | None = None) -> None:
        require_choice("measurement", measurement, MEASUREMENTS)
        self.measurement = measurement
        self.vectors = vectors if vectors is not None else VectorModel()
        self.filter = make_filter(config, q0=q0, euler0=euler0, b0=b0, vectors=self.vectors)
        self._m_ref = self.vectors.m_ref
        self._derive = self.filter.euler_and_sigma
        self.skipped_updates = 0
        self.held_gyro_samples = 0
        self._last_gyro = _ZERO3
        # the prior kept until the propagation: (filter state, counters, last good gyro) or None
        self._prior = None
        self._gyro = None  # gyro reading of the last update (used by the propagation)
        self.last: EstimatorOutputs | None = None

    # -- the loop ---------------------------------------------------------------------------
    def update(self, sample: Sample, t: float | None = None) -> EstimatorOutputs:
        """The measurement update at the current time from the prior: the estimate ``x(t|t)``.

        Parameters
        ----------
        sample : Sample
            The readings at ``t`` (the ones the mode needs).
        t : float, optional
            The time, for error messages.

        Returns
        -------
        EstimatorOutputs

        Raises
        ------
        CovarianceError
            If the update leaves the covariance not finite or not positive.
        """
        try:  # (before anything changes; free when it does not raise)
            gx, gy, gz = sample.gyro
            g = (float(gx), float(gy), float(gz))
        except (TypeError, ValueError):
            raise ValueError(f"sample.gyro = {sample.gyro!r}: a Sample needs the three gyro rates in rad/s "
                             "(NaN for a missing reading, which holds the last good one)") from None
        f = self.filter
        prior = self._prior
        if prior is None:
            state = f.state()
            self._prior = (state, self.skipped_updates, self.held_gyro_samples, self._last_gyro)
        else:  # another sample for the same time: start again from the prior
            state, self.skipped_updates, self.held_gyro_samples, self._last_gyro = prior
            f.restore(state)
        if _isfinite(g[0]) and _isfinite(g[1]) and _isfinite(g[2]):
            self._last_gyro = g
        else:
            self.held_gyro_samples += 1
            g = self._last_gyro
        self._gyro = g
        residual_args = None
        if self.measurement == "vectors":
            acc, mag = sample.acc, sample.mag
            made = f.update_vectors_sample(acc, mag, t)
            if made:
                vr, hr, residual = f.vector_residual, f.heading_residual, None
                # the prior's quaternion, the readings (floats) and m_ref, for the angles computed when read:
                # what the filter keeps for its own residual (EstimateAccess), not converted twice
                residual_args = f._residual_args
            else:
                vr, hr, residual = _ZERO6, 0.0, _ZERO3
        else:
            made = f.update_sample(self._angles(sample), t)
            vr, hr, residual = _ZERO6, 0.0, f.residual
        if not made:
            self.skipped_updates += 1
        out = EstimatorOutputs(f.quaternion(), f.corrected_rate(g), f.bias(), made, self.skipped_updates,
                               self.held_gyro_samples, vr, hr, f.nis, f.P, self._derive, residual, residual_args)
        self.last = out
        return out

    def _angles(self, sample: Sample):
        if self.measurement == "euler":
            return sample.euler
        acc, mag = sample.acc, sample.mag
        if acc is None or mag is None:
            return None
        fb = tuple(float(v) for v in acc)
        mb = tuple(float(v) for v in mag)
        if not all(math.isfinite(v) for v in fb + mb):
            return None
        try:
            return tuple(euler_from_accmag(fb, mb, self._m_ref).tolist())
        except ValueError:  # zero or parallel readings: no attitude from this sample
            return None

    def propagate(self, h: float, t: float | None = None) -> None:
        """Go to ``t + h`` with the gyro reading of the last update (or the held good one).

        Parameters
        ----------
        h : float
            Step in s (> 0).
        t : float, optional
            Time at the start of the step, for error messages.

        Raises
        ------
        RuntimeError
            If no update was made since the last propagation (there is no ``x(t|t)``).
        ValueError
            If ``h`` is not > 0.
        CovarianceError, FloatingPointError
            From the filter's propagation.
        """
        if self._prior is None:
            raise RuntimeError("propagate() needs an update() at the current time first")
        if not h > 0.0:
            raise ValueError(f"the step {h} s is not > 0")
        self.filter.propagate(self._gyro, h, t)
        self._prior = None

    def step(self, sample: Sample, h: float, t: float | None = None) -> EstimatorOutputs:
        """One sample: :meth:`update` at ``t``, then :meth:`propagate` to ``t + h``; the outputs at ``t``."""
        out = self.update(sample, t)
        self.propagate(h, t)
        return out

    @property
    def updated(self) -> bool:
        """Whether the update at the current time has been made (no propagation since)."""
        return self._prior is not None

