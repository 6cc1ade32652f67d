"""Self-alignment: the initial attitude, gyro bias and field reference from a still interval.

The document initialises its filter from the AHRS's own attitude (SPEC.md section 5); its
future work (section 8) asks for self-alignment from the accelerometer and magnetometer.
Here the recording's first samples are searched for a still interval, and over it:

- the accelerometer and magnetometer readings are averaged; TRIAD with gravity first
  (:func:`.measurements.triad_attitude`) gives the initial attitude, reference -> body, with
  the reference NED whose north is the *horizontal direction of the reference field*
  (magnetic north, unless a declination is given);
- the reference field ``m_ref`` (NED, nT) is built from what the sensor itself saw: its
  magnitude ``|m|`` and its inclination (dip) ``asin(-f.m / (|f| |m|))``, the angle between
  the measured field and the horizontal plane (frame-independent, so the indoor field the
  sensor really sees is the filter's reference, not a world model);
- the mean gyro reading is the gyro bias at rest: with ``w = S_g w_g - b`` and ``w = 0``,
  ``b = S_g mean(w_g)`` (for ``S_g = I``, the mean reading). It is the initial bias of FKEqb
  and may be used as the calibrated bias ``b_cal`` of FKEq.

Still-interval detection
------------------------
Consecutive windows of ``window_s`` from the first sample; a window is still when every
axis's standard deviation of the gyro is below ``gyro_std_max`` (rad/s) and of the
accelerometer below ``acc_std_max`` (g), and its mean gyro and mean accelerometer differ from
those of the first window by less than the same thresholds (a slow steady rotation or a slow
tilt has a small spread but a drifting mean). The still interval is the run of still windows
from the start, cut at ``max_duration_s``; it must last at least ``min_duration_s``. Missing
samples (NaN rows) are data: each window's statistics, and the interval's means, are over its
finite samples, and a window with fewer than half of them finite is not still.

numpy only, no FMI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..attitude import dcm_to_euler123, dcm_to_quaternion
from ..errors import ParameterError
from .measurements import GRAVITY_DIRECTION_REF, triad_attitude
from ..errors import AirbearingError

__all__ = ["AlignmentError", "StillInterval", "Alignment", "detect_still_interval", "self_align"]


#: standard gravity (m/s^2 in 1 g), to recognise an accelerometer written in m/s^2
_G0_M_S2 = 9.80665


class AlignmentError(AirbearingError, ValueError):
    """No usable still interval at the start of a recording.

    ``units``: the units under which the start would have been still, as ``(sensor, unit)``
    pairs (``("gyro", "deg/s")``, ``("acc", "m/s^2")``; empty when none would), for a caller
    that can say how its format declares them.
    """

    def __init__(self, message: str, units: tuple = ()) -> None:
        super().__init__(message)
        self.units = tuple(units)


@dataclass(frozen=True)
class StillInterval:
    """Samples ``[start, stop)`` found still.

    Attributes
    ----------
    start, stop : int
        Sample indices.
    duration_s : float
        ``(stop - start) / sample_rate``.
    gyro_std : tuple of 3 float
        Standard deviation of each gyro axis over the interval, rad/s.
    acc_std : tuple of 3 float
        Standard deviation of each accelerometer axis, g.
    """

    start: int
    stop: int
    duration_s: float
    gyro_std: tuple
    acc_std: tuple


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`self_align`.

    Attributes
    ----------
    still : StillInterval
    q0 : tuple of 4 float
        Initial quaternion, reference (NED) -> body, scalar last.
    euler0 : tuple of 3 float
        The same as 1-2-3 angles, rad.
    gyro_bias : tuple of 3 float
        ``S_g mean(w_g)`` over the interval, rad/s.
    m_ref : tuple of 3 float
        Reference field in NED, nT: ``|m| (cos I cos D, cos I sin D, sin I)``.
    dip : float
        Inclination ``I`` of the field, rad (positive down).
    declination : float
        ``D`` as given, rad.
    f_mean : tuple of 3 float
        Mean specific force, g.
    m_mean : tuple of 3 float
        Mean field, nT.
    """

    still: StillInterval
    q0: tuple
    euler0: tuple
    gyro_bias: tuple
    m_ref: tuple
    dip: float
    declination: float
    f_mean: tuple
    m_mean: tuple


def detect_still_interval(gyro, acc_g, sample_rate: float, window_s: float = 0.5, gyro_std_max: float = 0.01,
                          acc_std_max: float = 0.02, min_duration_s: float = 1.0,
                          max_duration_s: float | None = None) -> StillInterval:
    """The still interval at the start of a recording (see the module docstring).

    Parameters
    ----------
    gyro : array_like, shape (N, 3)
        Gyro readings, rad/s.
    acc_g : array_like, shape (N, 3)
        Accelerometer readings, g.
    sample_rate : float
        Hz.
    window_s : float
        Window length, s.
    gyro_std_max : float
        rad/s (default 0.01, about 0.6 deg/s: MEMS gyro noise at a few hundred Hz is a
        few thousandths).
    acc_std_max : float
        g (default 0.02).
    min_duration_s : float
        Shortest usable interval, s.
    max_duration_s : float, optional
        Longest interval used, s (default: all of it).

    Returns
    -------
    StillInterval

    Raises
    ------
    AlignmentError
        If the still run from the start is shorter than ``min_duration_s``.
    ParameterError
        For a non-positive rate, window or threshold.
    """
    for name, v in (("sample_rate", sample_rate), ("window_s", window_s), ("gyro_std_max", gyro_std_max),
                    ("acc_std_max", acc_std_max)):
        if not (math.isfinite(v) and v > 0.0):
            raise ParameterError(name, v, "a finite number > 0")
    gyro = np.asarray(gyro, dtype=float)
    acc = np.asarray(acc_g, dtype=float)
    L = max(int(round(window_s * sample_rate)), 2)
    n_windows = len(gyro) // L
    if max_duration_s is not None:
        n_windows = min(n_windows, max(int(max_duration_s * sample_rate) // L, 1))
    still = _still_windows(gyro, acc, L, n_windows, gyro_std_max, acc_std_max)
    stop = still * L
    duration = stop / sample_rate
    if duration < min_duration_s or stop == 0:
        hint, units = "", ()
        gyro_deg, acc_ms2 = (("gyro", "deg/s"),), (("acc", "m/s^2"),)
        # a unit is suspected only where the accelerometer's magnitude over the start says so: about 1 g as read
        # (then the gyro may be in deg/s), or about 9.81 (m/s^2); a start that moves is not still in any unit
        head = acc[:max(int(min_duration_s * sample_rate), L)]
        norms = np.linalg.norm(head[np.isfinite(head).all(axis=1)], axis=1)
        g_read = float(np.median(norms)) if norms.size else math.nan
        in_g, in_ms2 = abs(g_read - 1.0) < 0.1, abs(g_read / _G0_M_S2 - 1.0) < 0.1
        for g, a, what, suspect, plausible in (
                (np.radians(gyro), acc, "the gyro is in deg/s, convert it to rad/s (multiply by pi/180)", gyro_deg,
                 in_g),
                (gyro, acc / _G0_M_S2, "the accelerometer is in m/s^2, convert it to g (divide by 9.80665)", acc_ms2,
                 in_ms2),
                (np.radians(gyro), acc / _G0_M_S2, "the gyro is in deg/s and the accelerometer in m/s^2, convert "
                                                    "them to rad/s and g", gyro_deg + acc_ms2, in_ms2)):
            if plausible and _still_windows(g, a, L, n_windows, gyro_std_max, acc_std_max) * L / sample_rate >= \
                    max(min_duration_s, window_s):
                hint, units = f"; if {what}: so read, the start is still", suspect
                break
        if not hint and still < n_windows:  # the window that ends the still run: missing samples?
            rows = _finite_rows(gyro[stop:stop + L], acc[stop:stop + L])
            missing = 0 if isinstance(rows, slice) else int(L - rows.sum())
            if 2 * missing > L:
                hint = (f"; the window from {duration:.3g} s has {missing} of its {L} samples missing (nan): "
                        "a still interval needs at least half of each window's samples")
        raise AlignmentError(f"no still interval of at least {min_duration_s:g} s at the start of the recording "
                             f"(still for {duration:.3g} s with gyro std < {gyro_std_max:g} rad/s and accelerometer "
                             f"std < {acc_std_max:g} g per {window_s:g} s window){hint}", units)
    rows = _finite_rows(gyro[:stop], acc[:stop])
    return StillInterval(0, stop, duration, tuple(gyro[:stop][rows].std(axis=0).tolist()),
                         tuple(acc[:stop][rows].std(axis=0).tolist()))


def _finite_rows(*arrays) -> slice | np.ndarray:
    """The rows where every array is finite: all of them (a slice, so that the arithmetic is that of the whole
    arrays) or a boolean mask."""
    ok = np.logical_and.reduce([np.isfinite(a).all(axis=1) for a in arrays])
    return slice(None) if ok.all() else ok


def _finite_mean(x: np.ndarray, what: str) -> np.ndarray:
    """The mean of the finite rows of ``x`` (missing samples, NaN, are data: left out)."""
    rows = _finite_rows(x)
    if isinstance(rows, np.ndarray) and not rows.any():
        raise AlignmentError(f"the {what} has no finite sample in the still interval")
    return x[rows].mean(axis=0)


def _still_windows(gyro, acc, L: int, n_windows: int, gyro_std_max: float, acc_std_max: float) -> int:
    """How many windows of ``L`` samples from the start are still (each window's std and its mean's
    departure from the first window's below the thresholds, over its finite samples: missing samples,
    NaN, are data; a window with fewer than half of its samples finite is not still)."""
    still = 0
    g0 = a0 = None
    for w in range(n_windows):
        g = gyro[w * L:(w + 1) * L]
        a = acc[w * L:(w + 1) * L]
        rows = _finite_rows(g, a)
        if isinstance(rows, np.ndarray):
            if 2 * int(rows.sum()) < L or rows.sum() < 2:
                break
            g, a = g[rows], a[rows]
        gm, am = g.mean(axis=0), a.mean(axis=0)
        if g0 is None:
            g0, a0 = gm, am
        if (np.max(g.std(axis=0)) >= gyro_std_max or np.max(a.std(axis=0)) >= acc_std_max
                or np.max(np.abs(gm - g0)) >= gyro_std_max or np.max(np.abs(am - a0)) >= acc_std_max):
            break
        still = w + 1
    return still


def self_align(gyro, acc_g, mag_nT, sample_rate: float, declination: float = 0.0, S_g=None,
               still: StillInterval | None = None, window_s: float = 0.5, gyro_std_max: float = 0.01,
               acc_std_max: float = 0.02, min_duration_s: float = 1.0,
               max_duration_s: float | None = None) -> Alignment:
    """Initial attitude, gyro bias and field reference from the still interval at the start.

    Parameters
    ----------
    gyro, acc_g, mag_nT : array_like, shape (N, 3)
        Readings in rad/s, g and nT, body axes.
    sample_rate : float
        Hz.
    declination : float
        Azimuth of the field's horizontal direction from the reference north, rad (0: the
        reference north is magnetic north).
    S_g : array_like (3, 3), optional
        Gyro scale-factor matrix of the filter's model (default identity).
    still : StillInterval, optional
        Use this interval instead of detecting one.
    window_s, gyro_std_max, acc_std_max, min_duration_s, max_duration_s
        See :func:`detect_still_interval`.

    Returns
    -------
    Alignment

    Raises
    ------
    AlignmentError
        No still interval, or accelerometer and magnetometer (nearly) parallel in it.
    """
    gyro = np.asarray(gyro, dtype=float)
    acc = np.asarray(acc_g, dtype=float)
    mag = np.asarray(mag_nT, dtype=float)
    if still is None:
        still = detect_still_interval(gyro, acc, sample_rate, window_s, gyro_std_max, acc_std_max, min_duration_s,
                                      max_duration_s)
    sl = slice(still.start, still.stop)
    f = _finite_mean(acc[sl], "accelerometer")
    m = _finite_mean(mag[sl], "magnetometer")
    nf, nm = float(np.linalg.norm(f)), float(np.linalg.norm(m))
    if not (nf > 0.0 and nm > 0.0):
        raise AlignmentError("the mean accelerometer or magnetometer reading over the still interval is zero")
    # specific force at rest points up: the field's inclination below the horizontal is asin(-u_up . u_m)
    sin_dip = -float(f @ m) / (nf * nm)
    if abs(sin_dip) > 1.0 - 1e-9:
        raise AlignmentError("the mean accelerometer and magnetometer readings are parallel: no heading")
    dip = math.asin(sin_dip)
    cd = math.cos(dip)
    m_ref = (nm * cd * math.cos(declination), nm * cd * math.sin(declination), nm * sin_dip)
    C = triad_attitude(f, m, GRAVITY_DIRECTION_REF, m_ref)
    q0 = dcm_to_quaternion(C)
    S = np.eye(3) if S_g is None else np.asarray(S_g, dtype=float)
    bias = S @ _finite_mean(gyro[sl], "gyro")
    return Alignment(still=still, q0=tuple(q0.tolist()), euler0=tuple(dcm_to_euler123(C).tolist()),
                     gyro_bias=tuple(bias.tolist()), m_ref=m_ref, dip=dip, declination=float(declination),
                     f_mean=tuple(f.tolist()), m_mean=tuple(m.tolist()))
