"""Bench mode: the attitude EKF on recorded IMU data, with self-alignment and accuracy measures.

The recording's gyro, accelerometer and magnetometer samples feed the ``AttitudeEKF`` FMU,
stepped by the master on the recording's own sample period (Gauss-Seidel, the source
first). The estimator is direct feedthrough (docs/timing.md): with sample ``k`` set as its
inputs at ``t_k``, its outputs are ``x(t_k|t_k)``; its ``doStep(t_k)`` then propagates with
the gyro sample ``k``. The source is, by default
(``source="table"``), a signal table in the master (:meth:`orchestrator.master.System.add_table`,
component ``recording``: no FMI calls for it), or (``source="fmu"``) the ``RecordingPlayer``
FMU (:mod:`fmus.player`, component ``player``: every component an FMU, as another tool
would run the replay); both show the same samples, so the estimates are the same bit for
bit. Before the run the recording is
read here too: for the self-alignment (:mod:`fmus.estimator.alignment`) that sets the
estimator's initial attitude, bias and reference field, and afterwards for the error
measures against its reference attitude.

Conventions and error measures
------------------------------
Our estimate is the NED -> body quaternion, scalar last. It is written into ``results.csv``
also in the recording's own convention (``bench.q_w .. bench.q_z``; for BROAD scalar first,
IMU-to-ENU) by :func:`fmus.player.recording.ours_to_reference_quaternion`. The error
measures are BROAD's (Laidig et al. 2021, ``broad_utils.py``): with both quaternions in the
recording's body -> reference convention, ``e = q_est (x) q_true^-1`` (the error expressed
in the reference frame), total ``2 acos|e_w|``, heading ``2 atan|e_z / e_w|``, inclination
``2 acos sqrt(e_w^2 + e_z^2)``, as RMS in degrees over the samples where ``movement`` is 1
(NaN samples of the reference skipped). For a NED reference the vertical axis is also the
third one, so the same formulas hold.

Heading reference. Our magnetometer-referenced heading is relative to magnetic north (the
still interval defines the field; declination 0 unless the recording declares
``mag_reference``). BROAD's optical ENU frame was aligned to magnetic north when the data
were converted: its example code compares 9-D filters with the truth directly, with no
heading offset estimated or removed, and the field seen through ``opt_quat`` points north
within a few degrees (``magnetic_north_check`` gives the figure per trial). We therefore
remove no heading offset either, as the benchmark does.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from fmus.estimator.alignment import Alignment, self_align
from fmus.estimator.ekf import FilterConfig
from fmus.estimator.tunings import GATED_MAG_DEV_SAMPLES, GATED_MAG_DEV_WEIGHT
from fmus.player.recording import (G0, Recording, hamilton_product, ours_to_reference_quaternion,
                                   read_recording)

from .experiment import json_ready, versions
from .master import SimulationOptions, System, simulate
from .results import CsvWriter
from fmus.errors import AirbearingError, is_flag, is_number, is_path

__all__ = ["BROAD_CITATION", "BenchOptions", "BenchOutcome", "error_angles", "error_rmse", "estimator_parameters",
           "bench_system", "run_bench", "run_core", "align_recording", "fed_gyro", "gyro_timing", "GYRO_TIMINGS",
           "reference_field_report", "FIELD_NORM_TOLERANCE", "FIELD_DIP_TOLERANCE_DEG",
           "magnetic_north_check", "BenchError", "check_estimator_parameters", "sample_rate_check", "uniform_grid",
           "JITTER_TOLERANCE", "unaligned_start_report", "magnetometer_check", "MAG_NORM_RANGE_NT",
           "MIN_SAMPLE_RATE_HZ", "MAX_SAMPLE_RATE_HZ", "plot_bench", "sample_counts", "adapted_sigmas", "DEFAULT_TIMES_S",
           "RECORDING_PRESETS", "BROAD_RATE_HZ"]

BROAD_CITATION = ("D. Laidig, M. Caruso, A. Cereatti, T. Seel, \"BROAD - A Benchmark for Robust Inertial Orientation "
                  "Estimation\", Data 6(7):72, 2021, doi:10.3390/data6070072 (data CC BY 4.0)")
_DEG = 180.0 / math.pi
_AXES = ("x", "y", "z")


class BenchError(AirbearingError, ValueError):
    """A bench run that cannot be made (bad options, or a recording unusable for them).

    ``parameter`` and ``value`` name the estimator parameter refused, when that is the cause
    (:func:`check_estimator_parameters`), so that a command line can name its own option.
    """

    def __init__(self, message: str, parameter: Optional[str] = None, value: object = None,
                 allowed: Optional[str] = None) -> None:
        super().__init__(message)
        self.parameter, self.value, self.allowed = parameter, value, allowed


def check_estimator_parameters(params: dict) -> None:
    """Build the estimator core from a run's FMU parameters in-process: a value out of range is refused
    before the run, as one :class:`BenchError` naming the parameter, not as the FMU's failed
    initialisation (the same rules: :func:`fmus.estimator.slave.estimator_from_parameters`)."""
    from fmus.errors import ParameterError
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts

    try:
        estimator_from_parameters({**parameter_starts(), **params})
    except ParameterError as exc:
        raise BenchError(f"estimator {exc}", parameter=exc.name, value=exc.value, allowed=exc.allowed) from None


#: which step a gyro sample drives (:class:`BenchOptions` ``gyro_timing``)
GYRO_TIMINGS = ("auto", "start", "end")

#: BROAD's sample rate (Hz): the rate at which the BROAD-tuned presets and the bench's default times were chosen
BROAD_RATE_HZ = 2000.0 / 7.0
#: the bench's default times (s) of the options given in samples (None in :class:`BenchOptions`); at BROAD's
#: rate 500, 100 and 571 samples, the counts they were chosen as (``GATED_MAG_DEV_SAMPLES`` for the first)
DEFAULT_TIMES_S = {"mag_dev_samples": GATED_MAG_DEV_SAMPLES / BROAD_RATE_HZ, "rest_samples": 0.35,
                   "acc_lp_samples": 2.0}
#: the presets tuned on BROAD recordings (their sigmas are fusion weights chosen at BROAD's rate, not a
#: sensor's noise): carried to another recording by :func:`adapted_sigmas`
RECORDING_PRESETS = ("recorded", "gated", "broad")
#: the rest detection's zero-rate sigma (rad/s) when not given (``BenchOptions.rest_sigma = None``): the estimator's
#: own, chosen with the BROAD presets (raised for a gyro noisier than they assume: :func:`adapted_sigmas`)
DEFAULT_REST_SIGMA = FilterConfig.rest_sigma

#: the files :func:`run_bench` writes into its folder
BENCH_OUTPUTS = ("results.csv", "summary.json", "attitude_error.png", "quaternion.png", "bias.png", "residuals.png")

#: what feeds the estimator -> the component's name
SOURCES = {"table": "recording", "fmu": "player"}
_SENSOR_UNITS = {"gyro": "rad/s", "acc": "g", "mag": "nT"}


@dataclass(frozen=True)
class BenchOptions:
    """How a recording is processed.

    Attributes
    ----------
    variant, measurement, tuning, q_noise, mag_mode : str
        The estimator's parameters (INTERFACE.md); ``measurement`` accmag or vectors (a
        recording has no Euler-angle sensor).
    acc_norm_weight : float
        vectors: adaptive accelerometer noise, rad per g of ``| |f| - 1 g |`` (0 = off).
    mag_dev_weight, mag_dev_samples : float
        vectors: adaptive magnetometer noise for a field that deviates from the alignment's
        (:class:`fmus.estimator.ekf.VectorModel`; weight 0 = off). ``mag_dev_samples``,
        ``rest_samples`` and ``acc_lp_samples`` are counts of samples; None (their default) is
        the bench's default time in seconds (:data:`DEFAULT_TIMES_S`: 1.75 s, 0.35 s, 2 s) at the
        recording's rate, in whole samples (500, 100 and 571 at BROAD's 285.7 Hz, where they
        were chosen).
    align : bool
        Self-alignment from the still interval at the start (else the initial attitude is
        the recording's reference at its first valid sample, or zero without one).
    bias_from_still : bool
        Use the mean gyro of the still interval as FKEqb's initial bias and FKEq's
        calibrated bias (else zero).
    still_window_s, gyro_std_max, acc_std_max, min_still_s, max_still_s
        Still-interval detection (:func:`fmus.estimator.alignment.detect_still_interval`;
        rad/s and g).
    record_all : bool
        Record every estimator output (slower: the Euler angles, sigmas and angle residuals
        are then computed at every sample).
    source : str
        ``table`` (default) or ``fmu``: what feeds the estimator (see the module docstring).
    bias_model, bias_tau, rest_rate, rest_samples, rest_sigma, rest_acc, heading_decoupled, gyro_scale_sigma,
    acc_lp_samples, acc_lp_filter, mag_ref_samples, mag_gate_norm, mag_gate_dip, mag_gate_samples,
    mag_dev_deadband, mag_dev_deadband_dip, mag_innovation_gate
        MEKF: the bias model, the rest detection, the decoupled heading, the gyro scale-factor noise,
        the accelerometer's low-pass, the field reference, the magnetic-disturbance gate (off by
        default: ``mag_gate_norm = 0``), the dead zone of the field weighting (off by default:
        both 0) and the soft innovation gate of the heading (off by default: 0;
        :class:`fmus.estimator.ekf.FilterConfig`).
    adapt_preset : bool
        Carry a preset tuned on BROAD (:data:`RECORDING_PRESETS`) to the recording
        (:func:`adapted_sigmas`): its measurement sigmas scaled by ``sqrt(f / 285.7 Hz)`` (``f``
        the recording's rate), so that its corrections keep the time constants they were chosen
        with, and its gyro noise raised to the still interval's white noise when the recording's
        gyro is noisier (the MEKF's strapdown low-pass, its time not given, then shortened, and
        its rest detection's zero-rate sigma, ``rest_sigma = None``, raised to that gyro's noise a
        sample). No change at BROAD's rate and noise (default True).
    gyro_timing : str
        :data:`GYRO_TIMINGS`: ``start`` (the gyro sample stamped ``t_k`` drives the step
        ``[t_k, t_k+1)``, the estimator's zero-order hold), ``end`` (the sample stamped ``t_k``
        is the rate over ``(t_k-1, t_k]``, as VQF integrates it: it drives the step that ends
        at ``t_k``, so the source shows it at ``t_k-1``) or ``auto`` (default: the recording's
        ``gyro_timing`` header key if it has one, else ``end`` for a BROAD ``.mat``, whose
        authors' filter integrates it so, ``start`` for any other; :func:`gyro_timing`). Either way the attitude at ``t_k`` depends on no sample stamped
        after ``t_k``; with ``end`` the published ``w_hat`` at ``t_k`` is the rate of the
        sample stamped ``t_k+1``. ``end`` needs ``source = table``.

    Raises
    ------
    BenchError
        When made, for an option of the wrong type (a number that is not one, a flag that is not True or
        False), naming it; the values themselves are checked before a run (:func:`run_bench`).
    """

    # defaults: the one MEKF set chosen on all 21 BROAD trials (docs/bench.md; benchmarks/broad_accuracy.py --tune)
    variant: str = "MEKF"
    measurement: str = "vectors"
    tuning: str = "broad"
    q_noise: str = "density"
    mag_mode: str = "heading"
    acc_norm_weight: float = 0.0
    mag_dev_weight: float = GATED_MAG_DEV_WEIGHT
    mag_dev_samples: Optional[float] = None  # DEFAULT_TIMES_S: 1.75 s (GATED_MAG_DEV_SAMPLES at BROAD's rate)
    align: bool = True
    bias_from_still: bool = True
    still_window_s: float = 0.5
    gyro_std_max: float = 0.01
    acc_std_max: float = 0.02
    min_still_s: float = 1.0
    max_still_s: Optional[float] = None
    record_all: bool = False
    source: str = "table"
    bias_model: str = "walk"
    bias_tau: float = 1000.0
    rest_rate: float = 0.02
    rest_samples: Optional[float] = None  # DEFAULT_TIMES_S: 0.35 s (100 samples at BROAD's rate)
    rest_sigma: Optional[float] = None  # DEFAULT_REST_SIGMA (1e-3 rad/s), or raised by adapt_preset
    rest_acc: float = 0.05
    heading_decoupled: bool = True
    gyro_scale_sigma: float = 0.0
    acc_lp_samples: Optional[float] = None  # DEFAULT_TIMES_S: 2 s (571 samples at BROAD's rate)
    acc_lp_filter: str = "strapdown"
    mag_ref_samples: float = 0.0
    mag_gate_norm: float = 0.0
    mag_gate_dip: float = 0.17453292519943295  # 10 deg
    mag_gate_samples: float = 0.0
    mag_dev_deadband: float = 0.0
    mag_dev_deadband_dip: float = 0.0
    mag_innovation_gate: float = 0.0
    gyro_timing: str = "auto"
    adapt_preset: bool = True

    def __post_init__(self) -> None:
        # the types first, named as given: a string for a number was "could not convert string to float: 'a'"
        # later, and align = "no" (a string, so true) ran the self-alignment
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "bool" and not is_flag(value):
                raise BenchError(f"bench option {f.name} = {value!r} is not allowed: it must be True or False",
                                 f.name, value, "True or False")
            if f.type in ("float", "Optional[float]") and not (
                    is_number(value) or (value is None and f.type == "Optional[float]")):
                allowed = "a number" + (" (or None)" if f.type == "Optional[float]" else "")
                raise BenchError(f"bench option {f.name} = {value!r} is not allowed: it must be {allowed}", f.name,
                                 value, allowed)
        if self.source not in SOURCES:
            raise BenchError(f"source {self.source!r}: choose one of {', '.join(SOURCES)}")
        if self.gyro_timing not in GYRO_TIMINGS:
            raise BenchError(f"gyro_timing {self.gyro_timing!r}: choose one of {', '.join(GYRO_TIMINGS)}")
        if self.gyro_timing == "end" and self.source != "table":
            raise BenchError("gyro_timing 'end' shifts the gyro column by one sample, which the RecordingPlayer FMU "
                             "does not do: use source 'table'")
        if self.measurement not in ("accmag", "vectors"):
            raise BenchError(f"measurement {self.measurement!r}: a recording has accelerometer and magnetometer "
                             "readings, choose accmag or vectors")


# -- error measures ---------------------------------------------------------------------------

def error_angles(q_est, q_true) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total, heading and inclination error (rad) of body -> reference quaternions ``(w, x, y, z)``.

    ``e = q_est (x) q_true^-1`` (Hamilton), normalised; ``2 acos|e_w|``, ``2 atan|e_z/e_w|``,
    ``2 acos sqrt(e_w^2 + e_z^2)``. NaN rows give NaN.
    """
    q_est = np.asarray(q_est, dtype=float)
    q_true = np.asarray(q_true, dtype=float)
    q_est = q_est / np.linalg.norm(q_est, axis=-1, keepdims=True)
    q_true = q_true / np.linalg.norm(q_true, axis=-1, keepdims=True)
    e = hamilton_product(q_est, q_true * np.array([1.0, -1.0, -1.0, -1.0]))
    e = e / np.linalg.norm(e, axis=-1, keepdims=True)
    w, z = e[..., 0], e[..., 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        total = 2.0 * np.arccos(np.clip(np.abs(w), 0.0, 1.0))
        heading = 2.0 * np.arctan(np.abs(z / w))
        inclination = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))
    return total, heading, inclination


def error_rmse(q_est, q_true, movement=None) -> dict:
    """RMS of :func:`error_angles` in degrees over ``movement`` (all if None), NaN samples skipped.

    Returns
    -------
    dict
        ``total_rmse_deg``, ``heading_rmse_deg``, ``inclination_rmse_deg``, ``samples``.
    """
    total, heading, inclination = error_angles(q_est, q_true)
    sel = np.ones(len(total), dtype=bool) if movement is None else np.asarray(movement, dtype=bool)
    sel = sel & np.isfinite(total)
    if not np.any(sel):
        return {"total_rmse_deg": None, "heading_rmse_deg": None, "inclination_rmse_deg": None, "samples": 0}

    def rms(x):
        return float(math.degrees(math.sqrt(float(np.mean(x[sel] ** 2)))))
    return {"total_rmse_deg": rms(total), "heading_rmse_deg": rms(heading), "inclination_rmse_deg": rms(inclination),
            "samples": int(sel.sum())}


def magnetic_north_check(rec: Recording, movement_only: bool = False) -> Optional[dict]:
    """Where the measured field points in the recording's reference frame (through its reference attitude).

    Returns the mean azimuth of the horizontal field from the reference north (deg; 0 when the
    reference frame is aligned with magnetic north) and its spread, or None without a reference.
    """
    if rec.q_ref is None:
        return None
    ok = np.all(np.isfinite(rec.q_ref), axis=1)
    if rec.movement is not None and movement_only:
        ok &= rec.movement
    q = rec.q_ref[ok]
    m = rec.mag[ok]
    # m_ned = C(q)^T m_body with our quaternion: rotate by the Hamilton body -> NED quaternion
    qh = np.column_stack((q[:, 3], q[:, :3]))
    mq = np.column_stack((np.zeros(len(m)), m))
    conj = qh * np.array([1.0, -1.0, -1.0, -1.0])
    m_ned = hamilton_product(hamilton_product(qh, mq), conj)[:, 1:]
    az = np.degrees(np.arctan2(m_ned[:, 1], m_ned[:, 0]))
    mean = float(np.degrees(math.atan2(np.mean(np.sin(np.radians(az))), np.mean(np.cos(np.radians(az))))))
    return {"field_azimuth_mean_deg": mean, "field_azimuth_std_deg": float(np.std(az)), "samples": int(ok.sum())}


# -- set-up ---------------------------------------------------------------------------------------

def align_recording(rec: Recording, options: BenchOptions) -> tuple[Optional[Alignment], dict]:
    """Self-alignment of a recording (or the fallback initial attitude) and what to report of it."""
    timing = rec.timing()
    if options.align:
        from fmus.estimator.alignment import AlignmentError

        # named as given (still_window_s was reported as the function's window_s; min_still_s -1 was taken)
        for name, zero_ok, allowed in (("still_window_s", False, "a finite number > 0"),
                                       ("gyro_std_max", False, "a finite number > 0"),
                                       ("acc_std_max", False, "a finite number > 0"),
                                       ("min_still_s", True, "a finite number >= 0"),
                                       ("max_still_s", False, "a finite number > 0 (or None)")):
            value = getattr(options, name)
            if value is None and name == "max_still_s":
                continue
            number = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not (number and (value >= 0.0 if zero_ok else value > 0.0)):
                raise BenchError(f"bench option {name} = {value!r} is not allowed: it must be {allowed}", name, value,
                                 allowed)

        try:
            al = self_align(rec.gyro, rec.acc, rec.mag, timing["sample_rate_hz"],
                            window_s=options.still_window_s, gyro_std_max=options.gyro_std_max,
                            acc_std_max=options.acc_std_max, min_duration_s=options.min_still_s,
                            max_duration_s=options.max_still_s)
        except AlignmentError as exc:
            keys = ", ".join(f"'# {sensor}_unit: {unit}'" for sensor, unit in exc.units)
            unit = f" (a CSV recording may declare it instead: {keys})" if keys else ""
            start = ("the recording's reference attitude" if rec.q_ref is not None else
                     "the identity attitude: this recording has no reference, so record a still second at its start "
                     "if you can")
            raise BenchError(f"{rec.source}: {exc}{unit}; run without self-alignment (--no-align) to start from "
                             f"{start}") from None
        if rec.mag_reference_nT is not None:
            # the recording declares its field: keep the sensor's own dip and magnitude, take its azimuth
            d = math.atan2(rec.mag_reference_nT[1], rec.mag_reference_nT[0])
            al = self_align(rec.gyro, rec.acc, rec.mag, timing["sample_rate_hz"], declination=d, still=al.still)
        report = {"still_interval_s": al.still.duration_s, "still_samples": al.still.stop - al.still.start,
                  "still_gyro_std_rad_s": list(al.still.gyro_std), "still_acc_std_g": list(al.still.acc_std),
                  "initial_euler_deg": [v * _DEG for v in al.euler0], "initial_q": list(al.q0),
                  "gyro_bias_deg_s": [v * _DEG for v in al.gyro_bias], "m_ref_ned_nT": list(al.m_ref),
                  "field_dip_deg": al.dip * _DEG, "declination_deg": al.declination * _DEG}
        return al, report
    return None, {"still_interval_s": None}


def gyro_timing(rec: Recording, options: BenchOptions) -> str:
    """``start`` or ``end``: the options' ``gyro_timing``, ``auto`` resolved for the recording.

    Raises
    ------
    BenchError
        For ``end`` (given or resolved) with ``source = fmu``.
    """
    timing = options.gyro_timing
    if timing == "auto":
        declared = str(rec.meta.get("gyro_timing", "")).strip()
        if declared in ("start", "end"):
            timing = declared
        else:
            timing = "end" if "BROAD" in str(rec.meta.get("format", "")) else "start"
    if timing == "end" and options.source != "table":
        raise BenchError(f"{rec.source}: gyro timing 'end' shifts the gyro column by one sample, which the "
                         "RecordingPlayer FMU does not do: use source 'table' or gyro_timing 'start'")
    return timing


#: how far (a fraction of the step) a time stamp may lie from the uniform grid fitted to the stamps for the bench to
#: replay the samples on that grid (a logger's jitter, or stamps rounded to a few digits)
JITTER_TOLERANCE = 0.25


def uniform_grid(rec: Recording, source: str = "table") -> tuple[Recording, dict]:
    """The recording with uniform time stamps, and its timing (:meth:`Recording.timing`).

    Stamps uniform already: the recording as it is. Stamps off a uniform grid by jitter or
    rounding only (every step within half and one and a half of the median step, every stamp
    within :data:`JITTER_TOLERANCE` of a step from the least-squares grid ``t0 + k h``): the
    samples on that grid (``source = "table"``; the timing's ``regridded`` is True and
    ``jitter_s`` the largest distance). A fixed-rate sensor's samples are uniform; a logger's
    clock adds the jitter. A missing or repeated sample is not jitter: a fixed-step replay would
    misplace every later sample, so :class:`BenchError` names the first such step.
    """
    timing = rec.timing()
    if timing["uniform"]:
        return rec, timing
    t = np.asarray(rec.time, dtype=float)
    d = np.diff(t)
    h0 = timing["period_s"]
    odd = np.flatnonzero((d > 1.5 * h0) | (d < 0.5 * h0))
    k = np.arange(len(t), dtype=float)
    slope, intercept = np.polyfit(k, t - t[0], 1)  # from the first stamp: UNIX time stamps would ill-condition it
    intercept += t[0]
    jitter = float(np.max(np.abs(t - (intercept + slope * k))))
    if odd.size or not jitter <= JITTER_TOLERANCE * slope:
        levels = np.unique(np.round(d, 12))  # the step values (to a ps)
        if (odd.size and len(levels) <= 3 and float(levels[0]) > 0.0 and jitter <= 0.5 * slope
                and odd.size > 0.05 * d.size and abs(slope - h0) > 0.05 * h0):
            # a few step values, often the long one, around a mean step that is not the median, and no drift: a clock
            # that rounds the stamps (833 Hz stamped in whole ms: 1, 1, 1, 1, 2 ms), not a lost sample (one long step)
            where = (f"the steps are {', '.join(f'{x:.3g}' for x in levels)} s around a mean "
                     f"step of {slope:.4g} s: a clock that rounds the stamps to about {float(levels[0]):.3g} s, too "
                     "coarse for this rate; give stamps of a finer resolution, or resample the recording to a "
                     "uniform rate")
        elif odd.size:
            j = int(odd[0])
            where = (f"the step from data row {j + 1} (t = {t[j]:.6g} s) to row {j + 2} is {d[j]:.3g} s where the "
                     f"median step is {h0:.3g} s: a sample missing or repeated; a missing sample is a row of nan "
                     "(data, not a fault)")
        else:
            where = (f"the stamps drift up to {jitter:.3g} s from a uniform grid ({jitter / slope:.2g} of a step, more "
                     f"than jitter's {JITTER_TOLERANCE:g}): resample the recording to a uniform rate")
        raise BenchError(f"{rec.source}: the time stamps are not uniform: {where}")
    if source != "table":
        raise BenchError(f"{rec.source}: the time stamps are jittered (up to {jitter:.3g} s from a uniform grid); the "
                         "RecordingPlayer FMU replays them as they are: use source 'table' (the default), which "
                         "replays the samples on the uniform grid")
    grid = dataclasses.replace(rec, time=intercept + slope * k)
    out = grid.timing()
    out.update({"regridded": True, "jitter_s": jitter, "stamped_median_step_s": h0})
    return grid, out


def fed_gyro(rec: Recording, options: BenchOptions) -> np.ndarray:
    """The gyro samples as the estimator sees them, row ``k`` at ``t_k`` (:class:`BenchOptions` ``gyro_timing``).

    ``start``: the recording's; ``end``: advanced by one sample (row ``k`` is the sample stamped
    ``t_k+1``, which drives the step ``[t_k, t_k+1)``; the last row repeats the last sample).
    """
    if gyro_timing(rec, options) == "end":
        return np.vstack((rec.gyro[1:], rec.gyro[-1:]))
    return rec.gyro


#: The magnetometer disagrees with the reference field when its magnitude (median over the recording, or the
#: still interval's against a field the recording declares) departs by more than this fraction ...
#: how far from 1 g the accelerometer's magnitude at rest may be before :func:`accelerometer_check` warns
ACC_NORM_TOLERANCE = 0.1
FIELD_NORM_TOLERANCE = 0.10
#: ... or, against a declared field, its dip at rest by more than this (deg)
FIELD_DIP_TOLERANCE_DEG = 5.0


def reference_field_report(rec: Recording, al: Alignment) -> tuple[dict, list[str]]:
    """Where the reference field (declination, dip, norm) comes from, and warnings where the magnetometer disagrees.

    The declination is the recording's (``mag_reference``) if it declares a field, else 0
    (magnetic north); dip and norm are always those the magnetometer reads during the still
    interval (:func:`fmus.estimator.alignment.self_align`). Warnings: the median magnitude of
    the field over the recording departs from the reference's by more than
    :data:`FIELD_NORM_TOLERANCE`; a declared field's dip or magnitude departs from the still
    interval's by more than :data:`FIELD_DIP_TOLERANCE_DEG` or :data:`FIELD_NORM_TOLERANCE`.

    Returns
    -------
    report : dict
        ``declination_deg``, ``dip_deg``, ``norm_nT``, ``source`` (per quantity: ``recording``
        or ``alignment``), ``median_norm_over_recording_nT`` and, for a declared field, its
        ``declared_dip_deg`` and ``declared_norm_nT``.
    warnings : list of str
        One line each, naming the quantity, both values and what to do.
    """
    m = np.asarray(al.m_ref, dtype=float)
    norm = float(np.linalg.norm(m))
    declared = rec.mag_reference_nT is not None
    report = {"declination_deg": al.declination * _DEG, "dip_deg": al.dip * _DEG, "norm_nT": norm,
              "source": {"declination": "recording" if declared else "alignment (magnetic north: 0)",
                         "dip": "alignment", "norm": "alignment"}}
    warnings: list[str] = []
    norms = np.linalg.norm(rec.mag, axis=1)
    norms = norms[np.isfinite(norms)]
    median = float(np.median(norms)) if norms.size else math.nan
    report["median_norm_over_recording_nT"] = median
    if math.isfinite(median) and abs(median / norm - 1.0) > FIELD_NORM_TOLERANCE:
        warnings.append(f"magnetometer: the field's magnitude over the recording (median {median:.0f} nT) differs from "
                        f"the reference's ({norm:.0f} nT, still interval) by {median / norm - 1.0:+.0%}: a magnet or "
                        "iron near the sensor; keep the field-deviation weighting on (mag_dev_weight) or calibrate "
                        "the magnetometer")
    if declared:
        d = np.asarray(rec.mag_reference_nT, dtype=float)
        d_norm = float(np.linalg.norm(d))
        d_dip = math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))
        report["declared_dip_deg"], report["declared_norm_nT"] = d_dip, d_norm
        if abs(d_dip - report["dip_deg"]) > FIELD_DIP_TOLERANCE_DEG or abs(norm / d_norm - 1.0) > FIELD_NORM_TOLERANCE:
            warnings.append(f"magnetometer: at rest it reads dip {report['dip_deg']:.1f} deg and {norm:.0f} nT where "
                            f"the recording's mag_reference declares dip {d_dip:.1f} deg and {d_norm:.0f} nT; its "
                            "declination is used, dip and magnitude are the sensor's: check mag_reference and the "
                            "magnetometer's calibration")
    return report, warnings


#: below this sample rate (Hz) the bench warns: an IMU records at 10 Hz or more, a slower clock is most likely
#: a time column in milliseconds or microseconds read as seconds
MIN_SAMPLE_RATE_HZ = 5.0
#: above this the time stamps are refused (a clock in another unit than declared)
MAX_SAMPLE_RATE_HZ = 100_000.0


def sample_rate_check(rec: Recording) -> list[str]:
    """A warning when the recording's sample rate is below :data:`MIN_SAMPLE_RATE_HZ`; above
    :data:`MAX_SAMPLE_RATE_HZ` a :class:`BenchError` (no IMU records that fast: stamps in another unit).

    The estimator integrates the gyro over each step, so a clock read 1000 times too slow (a
    logger's milliseconds as seconds) turns every sample into a rotation 1000 times too large,
    and runs without another complaint. The hint names the header key that declares the unit
    (``time_unit``) unless the recording declares one.
    """
    timing = rec.timing()
    rate = timing["sample_rate_hz"]
    declared = (rec.meta or {}).get("time_unit")
    if rate > MAX_SAMPLE_RATE_HZ:  # not an IMU's clock: refused before the alignment fails for want of 1 s of data
        raise BenchError(f"{rec.source}: {rate:.3g} Hz, a sample every {timing['period_s']:.3g} s, where an IMU "
                         "records at a few kHz at most: " + (
                             f"its time_unit is {declared!r}; is that the clock's unit?" if declared else
                             "time is read in seconds; declare the clock's unit ('# time_unit: ms', us, ns)"))
    if not rate < MIN_SAMPLE_RATE_HZ:
        return []
    hint = (f" its time_unit is {declared!r};" if declared else
            " time is read in seconds: a time column in milliseconds or microseconds needs the header key "
            "'# time_unit: ms' (or us, ns) in a CSV recording;")
    return [f"recording: {rate:.3g} Hz, a sample every {timing['period_s']:.3g} s, where an IMU records at 10 Hz or "
            f"more:{hint} the estimator integrates the gyro over each step"]


def _median_magnitude(samples: np.ndarray, al: Optional[Alignment]) -> Optional[float]:
    """The median magnitude of a sensor's finite samples over the still interval (the whole recording without
    one), or None if there is none."""
    part = samples[al.still.start:al.still.stop] if al is not None else samples
    norms = np.linalg.norm(part, axis=1)
    norms = norms[np.isfinite(norms)]
    return float(np.median(norms)) if norms.size else None


def accelerometer_check(rec: Recording, al: Optional[Alignment]) -> list[str]:
    """A warning when the accelerometer at rest does not read 1 g (within :data:`ACC_NORM_TOLERANCE`).

    At rest a specific-force sensor reads gravity, 1 g. The directions the filter uses do not
    depend on the unit, but the rest detection (``|f|`` within ``rest_acc`` of 1 g) and the
    accelerometer weighting (``acc_norm_weight``) do: a recording in m/s^2 read as g never looks
    at rest. Over the still interval (the whole recording without one, median).
    """
    g = _median_magnitude(rec.acc, al)
    if g is None or abs(g - 1.0) <= ACC_NORM_TOLERANCE:
        return []
    hint = (" it looks like m/s^2: declare '# acc_unit: m/s^2' in a CSV recording or divide by 9.80665;"
            if abs(g / G0 - 1.0) <= ACC_NORM_TOLERANCE else " check acc_unit and the accelerometer's calibration;")
    where = "at rest" if al is not None else "over the recording"
    return [f"accelerometer: {where} it reads {g:.4g} g (median magnitude) where gravity is 1 g:{hint} the rest "
            "detection and the accelerometer weighting compare the magnitude with 1 g"]


#: the magnetometer's magnitude at rest (nT) outside which :func:`magnetometer_check` warns: the Earth's field is
#: 22 000 to 67 000 nT at the surface, a building's steel moves it by tens of percent, not by factors of ten
MAG_NORM_RANGE_NT = (5000.0, 200000.0)
#: the units a CSV's ``mag_unit`` names, in nT (the hint of :func:`magnetometer_check`)
_MAG_UNIT_HINTS = (("uT", 1000.0), ("mG", 100.0), ("G", 1e5))


def magnetometer_check(rec: Recording, al: Optional[Alignment]) -> list[str]:
    """A warning when the magnetometer's magnitude at rest is no Earth's field (:data:`MAG_NORM_RANGE_NT`).

    The directions the filter uses do not depend on the unit, but a field declared in nT
    (``mag_reference``) and the readings must agree, and a reading of 41 "nT" is a sensor in uT
    read as nT. The hint names the unit that brings the magnitude into the range. Over the
    still interval (the whole recording without one, median).
    """
    b = _median_magnitude(rec.mag, al)
    low, high = MAG_NORM_RANGE_NT
    if b is None or low <= b <= high:
        return []
    fits = [unit for unit, nT in _MAG_UNIT_HINTS if low <= b * nT <= high]
    hint = (f" it looks like {fits[0]}: declare '# mag_unit: {fits[0]}' in a CSV recording;" if fits else
            " check mag_unit and the magnetometer's calibration;")
    where = "at rest" if al is not None else "over the recording"
    return [f"magnetometer: {where} it reads {b:.4g} nT (median magnitude) where the Earth's field is "
            f"{low:.0f} to {high:.0f} nT:{hint} a declared mag_reference and the readings must be in one unit"]


#: how far beyond the gyro's white noise a window of :func:`gyro_scale_check` must turn to be used
MOTION_SIGMAS = 5.0


def white_noise(samples) -> np.ndarray:
    """Each column's white noise, robust to the signal: ``1.4826 median |diff| / sqrt(2)`` over the
    sample-to-sample differences of finite rows (``inf`` for a column with fewer than two)."""
    x = np.asarray(samples, dtype=float)
    x = x.reshape(len(x), -1)
    diffs = np.diff(x, axis=0)
    diffs = diffs[np.all(np.isfinite(diffs), axis=1)]
    return 1.4826 * np.median(np.abs(diffs), axis=0) / math.sqrt(2.0) if len(diffs) else np.full(x.shape[1], math.inf)


def gyro_scale_check(rec: Recording, window_s: float = 0.05, max_angle: float = 0.3) -> dict:
    """Whether the gyro turns the measured directions as much as they turn (a gyro in the wrong unit).

    Over windows of ``window_s`` the gyro's rotation ``theta = sum w h`` (windows under
    ``max_angle`` rad, where the first order holds) predicts the change of a body-frame direction
    ``u``: ``du = -theta x u``; only windows that turn more than :data:`MOTION_SIGMAS` times the
    gyro's white noise (from its sample-to-sample differences) are used, so that a still table's
    gyro noise, which no direction follows, does not pull the slope to 0. The accelerometer's direction (samples within 5 % of 1 g) and the
    magnetometer's (within 5 % of its median magnitude) give the measured change; the least-squares
    slope of measured on predicted is the gyro's scale as the vectors see it: 1 for a gyro in
    rad/s (0.81-1.05 on the 21 BROAD trials), about 1/57 for one in deg/s read as rad/s (-0.02 to
    0.11 there, as noisy as the few short windows it leaves), about 57 for one in rad/s read as
    deg/s. Without enough motion (the slope's standard error above 0.2, or above a fifth of the
    slope beyond 1) there is no verdict.

    Returns
    -------
    dict
        ``scale`` (or None), ``standard_error``, ``windows`` and ``warnings`` (a list of at most
        one line: the scale and what to check).
    """
    h = rec.timing()["period_s"]
    L = max(int(round(window_s / h)), 1)
    n = (len(rec) - 1) // L
    cs = np.vstack((np.zeros(3), np.cumsum(rec.gyro * h, axis=0)))
    k0 = np.arange(n) * L
    k1 = k0 + L
    theta = cs[k1] - cs[k0]
    # the gyro's white noise (robust, from its sample-to-sample differences) over a window: only windows
    # that turn well beyond it are used, or a still table's noise, which the directions do not follow,
    # would pull the slope to 0 (errors in the predictor)
    white = white_noise(rec.gyro)
    with np.errstate(over="ignore"):  # a corrupt reading of 1e200 rad/s: no window (the replay names it)
        turned = np.linalg.norm(theta, axis=1)  # NaN where a gyro sample is missing: no window
    usable = (turned < max_angle) & (turned > MOTION_SIGMAS * float(np.linalg.norm(white)) * h * math.sqrt(L))
    preds, changes, per_axis, frames = [], [], [], []
    for vec, reference in ((rec.acc, 1.0), (rec.mag, None)):  # the magnetometer against its median magnitude
        with np.errstate(over="ignore"):
            norms = np.linalg.norm(vec, axis=1)
        if reference is None:
            reference = np.nanmedian(norms) if np.any(np.isfinite(norms)) else math.nan
        with np.errstate(invalid="ignore", divide="ignore"):
            u = vec / norms[:, None]
        keep = np.abs(norms / reference - 1.0) < 0.05  # False where not finite
        ok = usable & keep[k0] & keep[k1]
        preds.append(-np.cross(theta[ok], u[k0][ok]))
        changes.append(u[k1][ok] - u[k0][ok])
        # the same prediction axis by axis: -theta_i (e_i x u), whose sum over i is -theta x u
        per_axis.append(np.stack([-np.cross(theta[ok] * e, u[k0][ok]) for e in np.eye(3)], axis=-1))
        frames.append(_axis_fit(per_axis[-1].reshape(-1, 3), changes[-1].reshape(-1)))
    p, d = np.vstack(preds), np.vstack(changes)
    den = float(np.sum(p * p))
    out = {"scale": None, "standard_error": None, "axis_scales": None, "windows": int(len(p)), "warnings": []}
    if den <= 0.0 or len(p) < 3:
        return out
    scale = float(np.sum(d * p)) / den
    residual = d - scale * p
    se = math.sqrt(float(np.sum(residual * residual)) / max(residual.size - 1, 1) / den)
    out["standard_error"] = se
    if se > 0.2 * max(1.0, abs(scale)):
        return out
    out["scale"] = scale
    combined = _axis_fit(np.vstack(per_axis).reshape(-1, 3), d.reshape(-1))
    if combined is not None and np.all(combined[1] < 0.2):  # every axis known (else no verdict on the axes)
        out["axis_scales"] = [float(x) for x in combined[0]]
    else:
        combined = None
    other_axes = _sensor_axes_warning(*frames)
    flipped = None if other_axes else _flipped_gyro_axes(combined, frames)
    if other_axes:
        out["warnings"].append(other_axes)
    elif flipped:
        out["warnings"].append(flipped)
    elif scale < -0.25 or scale + 3.0 * se < 0.0:  # the other way round (clearly below 0): not a unit, an axis
        out["warnings"].append(f"gyro: the accelerometer's and magnetometer's directions turn {scale:.3g} times as "
                               "much as the gyro says: the other way round, as with a gyro axis of the wrong sign, "
                               "swapped axes (another handedness) or the sensors in other axes than the gyro; check "
                               "the gyro columns' signs and order against the accelerometer's and magnetometer's")
    elif abs(scale) < 0.005:
        out["warnings"].append(f"gyro: the accelerometer's and magnetometer's directions turn while the gyro shows "
                               f"almost no rotation ({scale:.3g} times as much): a frozen or constant gyro column, "
                               "or the wrong columns; check the gyro data")
    elif scale < 0.25:
        out["warnings"].append(f"gyro: the accelerometer's and magnetometer's directions turn {scale:.3g} times as "
                               "much as the gyro says (1 for a gyro in rad/s, 0.017 for one in deg/s read as rad/s): "
                               "if the gyro is in deg/s, declare '# gyro_unit: deg/s' in a CSV recording or convert it "
                               "to rad/s")
    elif scale > 4.0:
        out["warnings"].append(f"gyro: the accelerometer's and magnetometer's directions turn {scale:.3g} times as "
                               "much as the gyro says (57 for a gyro in rad/s read as deg/s): check gyro_unit, or "
                               "whether the gyro saturates (its range is exceeded while the table turns)")
    return out


def _axis_fit(A: np.ndarray, b: np.ndarray) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The least-squares scales of the three gyro axes and their standard errors (``A`` the predicted
    changes of the directions by each axis, a column each; ``b`` the measured changes); None without
    enough windows. An axis a direction hardly turns about (the vertical, for the accelerometer of a
    level table) has a large standard error: no verdict on it."""
    if len(b) < 30:
        return None
    N = A.T @ A
    if not np.all(np.isfinite(N)) or np.linalg.cond(N) > 1e14:
        return None
    scales = np.linalg.solve(N, A.T @ b)
    residual = b - A @ scales
    se = np.sqrt(float(residual @ residual) / max(len(b) - 3, 1) * np.diagonal(np.linalg.inv(N)))
    return scales, se


def _clearly_negative(scales: np.ndarray, se: np.ndarray) -> np.ndarray:
    """The axes of an :func:`_axis_fit` clearly of the other sign: below -0.25 and three standard errors below 0."""
    return (scales < -0.25) & (scales + 3.0 * se < 0.0)


def _agrees(fit) -> Optional[bool]:
    """Whether one sensor's directions turn as the gyro says, axis by axis (:func:`_axis_fit`), given at
    least two axes known to 0.2: True when each known one is within 0.5 of 1, False when one is clearly
    (three standard errors) outside 0.25-2; None otherwise (no verdict)."""
    if fit is None:
        return None
    scales, se = fit
    known = se < 0.2
    if known.sum() < 2:  # one axis alone (a direction that turns about one axis only): no verdict
        return None
    if np.any(known & ((scales + 3.0 * se < 0.25) | (scales - 3.0 * se > 2.0))):
        return False
    if np.all(np.abs(scales[known] - 1.0) < 0.5):
        return True
    return None


def _sensor_axes_warning(acc_fit, mag_fit) -> Optional[str]:
    """A warning when one of the accelerometer and magnetometer turns as the gyro says, axis by axis, and
    the other does not (:func:`_agrees`): that sensor's axes are not the gyro's (a flipped gyro axis turns
    both the other way)."""
    verdicts = {"accelerometer": _agrees(acc_fit), "magnetometer": _agrees(mag_fit)}
    odd = [name for name, v in verdicts.items() if v is False]
    if len(odd) != 1 or True not in verdicts.values():
        return None
    name = odd[0]
    scales, se = acc_fit if name == "accelerometer" else mag_fit
    good = mag_fit if name == "accelerometer" else acc_fit
    known = se < 0.2
    negative = known & _clearly_negative(scales, se)
    if negative.sum() == 1 and np.all(np.abs(scales[known & ~negative] - 1.0) < 0.5):
        # one axis the other way, the rest as the gyro says: a sensor's own axes (mirrored, or turned by a
        # half turn) give two; a gyro column of the wrong sign gives one, about an axis the other sensor's
        # direction may not see (the vertical, for the accelerometer): the gyro's check decides
        return None
    shown = ", ".join(f"{a} {v:.2f}" if e < 0.2 else f"{a} (not seen)" for a, v, e in zip(_AXES, scales, se))
    other = ", ".join(f"{v:.2f}" for v, e in zip(*good) if e < 0.2)
    col = "acc" if name == "accelerometer" else "mag"
    return (f"{name}: about the gyro's axes its directions turn {shown} times what the gyro says, where the "
            f"{'magnetometer' if name == 'accelerometer' else 'accelerometer'}'s turn as it says ({other}): the "
            f"{name}'s axes are not the gyro's (axes of its own, as many IMUs' magnetometers have, or a column of "
            f"the wrong sign); map the {col}_x, {col}_y, {col}_z columns onto the gyro's axes")


def _flipped_gyro_axes(fit, fits) -> Optional[str]:
    """:func:`gyro_scale_check` axis by axis: from the scales of the three gyro axes fitted on both
    directions (:func:`_axis_fit`, every axis known; None: no verdict), the warning when one or two axes
    are clearly of the other sign than the rest (a gyro column of the wrong sign: the single scale then
    reads as a gyro in another unit, or as nothing wrong) and neither sensor alone (``fits``) turns that
    axis as the gyro says, else None."""
    if fit is None:
        return None
    scales, se = fit
    negative = [int(i) for i in np.flatnonzero(_clearly_negative(scales, se))]
    positive = [int(i) for i in np.flatnonzero(_clearly_negative(-scales, se))]  # clearly of the gyro's sign
    if not negative or not positive or len(negative) + len(positive) < 3:
        return None
    for sensor in fits:
        if sensor is None:
            continue
        known = sensor[1] < 0.2
        # a flipped gyro axis turns both directions the other way about it: neither may say +1 there, and
        # each sensor sees every axis it sees at +-1 (a sensor with axes of its own shows other values)
        if any(known[i] and sensor[0][i] - 3.0 * sensor[1][i] > 0.25 for i in negative) or \
                np.any(known & (np.abs(np.abs(sensor[0]) - 1.0) > 0.5)):
            return None
    named = " and ".join(f"gyro_{_AXES[i]}" for i in negative)
    others = ", ".join(f"{_AXES[i]} {scales[i]:.2f}" for i in positive)
    two = len(negative) > 1
    return (f"gyro: {named} turn{'' if two else 's'} the accelerometer's and magnetometer's directions the other way "
            f"({', '.join(f'{scales[i]:.2f} +- {se[i]:.2f}' for i in negative)} times what "
            f"{'they say' if two else 'it says'}, where {others}): {'gyro axes' if two else 'a gyro axis'} of the "
            f"wrong sign; negate the {named} column{'s' if two else ''} (or check the gyro columns' order against "
            "the accelerometer's and magnetometer's)")


def alignment_check(rec: Recording, al: Optional[Alignment], limit_deg: float = 5.0) -> list[str]:
    """A warning when the self-alignment's initial tilt disagrees with the recording's reference over the still
    interval by more than ``limit_deg`` (inclination, which the declination of north cannot explain): an
    accelerometer that reads gravity instead of specific force, a sensor axis of the wrong sign, or a reference
    in another convention than the header says gave 49-180 deg of error and no warning."""
    if al is None or rec.q_ref is None:
        return []
    still = rec.q_ref[al.still.start:al.still.stop]
    rows = np.flatnonzero(np.all(np.isfinite(still), axis=1))
    if not rows.size:
        return []
    q_ref = ours_to_reference_quaternion(still[rows[0]], rec.frame, "body-to-reference")
    q_al = ours_to_reference_quaternion(np.asarray(al.q0, dtype=float), rec.frame, "body-to-reference")
    inclination = float(error_angles(q_al[None, :], q_ref[None, :])[2][0]) * _DEG
    if not inclination > limit_deg:
        return []
    return [f"self-alignment: the initial tilt is {inclination:.1f} deg from the recording's reference over the still "
            f"interval (t = {float(rec.time[al.still.start + int(rows[0])]):.3g} s): the accelerometer's sign or axes "
            "(it reads specific force, +1 g up at rest, not gravity), or the reference's convention (frame, "
            "quaternion), disagree with the other sensors; check them"]


#: a rate no MEMS gyro reads (rad/s; about 4000 deg/s, twice the largest common range): a corrupt sample
GYRO_IMPLAUSIBLE = 70.0


def gyro_range_check(rec: Recording, min_flat: int = 5, flat_fraction: float = 1e-3) -> list[str]:
    """Warnings for a gyro that saturates or holds corrupt samples, which no other check sees (the estimate is
    wrong while it lasts, silently: trial 07 clipped at 500 deg/s gave 85.7 deg of error instead of 1.74).

    An axis *saturates* when at least ``min_flat`` samples, and ``flat_fraction`` of them, sit at its largest
    magnitude, and that is well above its noise (20 times it, and 0.05 rad/s: a flat top at the sensor's range;
    real motion is not flat there, and a still table's quantised noise is not a range); a sample beyond
    :data:`GYRO_IMPLAUSIBLE` rad/s is *corrupt* (no MEMS gyro reads it).
    """
    out = []
    g = np.asarray(rec.gyro, dtype=float)
    for j, axis in enumerate("xyz"):
        col = g[:, j]
        finite = np.isfinite(col)
        if not finite.any():
            continue
        mag = np.abs(col[finite])
        top = float(mag.max())
        if top > GYRO_IMPLAUSIBLE:
            row = int(np.flatnonzero(finite)[int(np.argmax(mag))])
            out.append(f"gyro_{axis}: {col[row]:.3g} rad/s in data row {row + 1}, beyond any MEMS gyro's range "
                       f"({GYRO_IMPLAUSIBLE:g} rad/s): a corrupt sample? The estimate turns with it; replace such "
                       "samples with nan (a missing sample, held over) or check the gyro_unit")
            continue
        at_top = int(np.count_nonzero(mag >= top * (1.0 - 1e-12))) if top > 0.0 else 0
        noise = float(white_noise(col[finite])[0]) if mag.size > 1 else 0.0
        # a flat top well above the noise (a still table's coarse quantisation repeats its few levels: not a range)
        if top > max(20.0 * noise, 0.05) and at_top >= max(min_flat, flat_fraction * mag.size):
            out.append(f"gyro_{axis}: {at_top} samples sit at its largest magnitude, {top:.4g} rad/s "
                       f"({math.degrees(top):.4g} deg/s): the gyro saturates there (a flat top at its range), and the "
                       "attitude is wrong while it does; use a sensor range above the table's rates")
    return out


def unaligned_start_report(rec: Recording) -> tuple[dict, list[str]]:
    """Without self-alignment (``align = False``): where the initial attitude and the reference field come
    from, as :func:`reference_field_report` says it for an aligned run, and warnings where they are not the
    recording's own (the identity attitude; the estimator's default field, the test bed's site in the
    document)."""
    from fmus.estimator.measurements import DEFAULT_M_REF

    warnings = []
    start = "the recording's reference attitude (its first finite sample)"
    if rec.q_ref is None or not np.isfinite(rec.q_ref).all(axis=1).any():
        start = "identity (no self-alignment, no reference attitude)"
        warnings.append("initial attitude: the identity, as the recording has no reference attitude and the run no "
                        "self-alignment: the estimate starts wrong by the body's attitude and must converge")
    m = rec.mag_reference_nT
    source = "recording (mag_reference)"
    if m is None:
        m = DEFAULT_M_REF
        source = "the estimator's default (the test bed's site), the recording declares none"
        warnings.append("reference field: the estimator's default (the test bed's site in the document, "
                        f"{math.hypot(*DEFAULT_M_REF):.0f} nT), as the recording declares no mag_reference and the "
                        "run has no self-alignment to measure it: declare '# mag_reference: x, y, z' in a CSV recording")
    norm = math.sqrt(sum(v * v for v in m))
    report = {"declination_deg": math.degrees(math.atan2(m[1], m[0])), "dip_deg": math.degrees(math.asin(m[2] / norm)),
              "norm_nT": norm, "source": {"declination": source, "dip": source, "norm": source},
              "initial_attitude": start}
    return report, warnings


def _initial_quaternion(rec: Recording, al: Optional[Alignment]) -> tuple:
    if al is not None:
        return al.q0
    if rec.q_ref is not None:
        ok = np.flatnonzero(np.all(np.isfinite(rec.q_ref), axis=1))
        if ok.size:
            return tuple(rec.q_ref[ok[0]].tolist())
    return (0.0, 0.0, 0.0, 1.0)


def estimator_parameters(rec: Recording, options: BenchOptions, al: Optional[Alignment]) -> dict:
    """The ``AttitudeEKF`` parameters of a bench run (identity ``S_g``: recorded gyros are not the document's)."""
    from fmus.attitude import quaternion_to_euler123
    from fmus.estimator.measurements import DEFAULT_M_REF

    euler0 = quaternion_to_euler123(np.array(_initial_quaternion(rec, al)))
    bias = al.gyro_bias if (al is not None and options.bias_from_still) else (0.0, 0.0, 0.0)
    m_ref = al.m_ref if al is not None else (rec.mag_reference_nT or DEFAULT_M_REF)
    counts = sample_counts(rec, options)
    p: dict = {"variant": options.variant, "measurement": options.measurement, "tuning": options.tuning,
               "q_noise": options.q_noise, "mag_mode": options.mag_mode,
               "acc_norm_weight": float(options.acc_norm_weight),
               "mag_dev_weight": float(options.mag_dev_weight), "mag_dev_samples": counts["mag_dev_samples"],
               "bias_model": options.bias_model, "bias_tau": float(options.bias_tau),
               "rest_rate": float(options.rest_rate), "rest_samples": counts["rest_samples"],
               "rest_sigma": float(DEFAULT_REST_SIGMA if options.rest_sigma is None else options.rest_sigma),
               "rest_acc": float(options.rest_acc),
               "heading_decoupled": int(options.heading_decoupled),
               "gyro_scale_sigma": float(options.gyro_scale_sigma),
               "acc_lp_samples": counts["acc_lp_samples"], "acc_lp_filter": options.acc_lp_filter,
               "mag_ref_samples": float(options.mag_ref_samples), "mag_gate_norm": float(options.mag_gate_norm),
               "mag_gate_dip": float(options.mag_gate_dip), "mag_gate_samples": float(options.mag_gate_samples),
               "mag_dev_deadband": float(options.mag_dev_deadband),
               "mag_dev_deadband_dip": float(options.mag_dev_deadband_dip),
               "mag_innovation_gate": float(options.mag_innovation_gate)}
    for name, v in zip(("phi0", "theta0", "psi0"), euler0):
        p[name] = float(v)
    for axis, v in zip(_AXES, bias):
        p[f"b0_{axis}"] = float(v)
        p[f"b_cal_{axis}"] = float(v)
    for i in range(1, 4):
        for j in range(1, 4):
            p[f"S_g_{i}{j}"] = 1.0 if i == j else 0.0
    for axis, v in zip("ned", m_ref):
        p[f"m_ref_{axis}"] = float(v)
    if options.adapt_preset:
        adapted = adapted_sigmas(rec, options, al)
        for name in ("R_sigma", "Q_sigma"):
            for i, v in enumerate(adapted[name] or (), start=1):
                p[f"{name}_{i}"] = float(v)
        if adapted["acc_lp_samples"] is not None:
            p["acc_lp_samples"] = adapted["acc_lp_samples"]
        if adapted["rest_sigma"] is not None:
            p["rest_sigma"] = adapted["rest_sigma"]
    return p


def _sigmas_used(params: dict) -> dict:
    """The P0, Q and R sigmas the estimator runs with (its configuration, as the FMU builds it from ``params``)."""
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts

    config = estimator_from_parameters({**parameter_starts(), **params}).filter.config
    return {name: list(getattr(config, name)) for name in ("P0_sigma", "Q_sigma", "R_sigma")}


def _adaptation_report(rec: Recording, options: BenchOptions, al: Optional[Alignment]) -> dict:
    """What :func:`adapted_sigmas` and :func:`sample_counts` made of the options, for summary.json."""
    h = rec.timing()["period_s"]
    counts = sample_counts(rec, options)
    report: dict = {"sample_counts_from_seconds": {name: {"seconds": seconds, "samples": counts[name]}
                                                   for name, seconds in DEFAULT_TIMES_S.items()
                                                   if getattr(options, name) is None},
                    "adapt_preset": bool(options.adapt_preset)}
    if options.adapt_preset:
        a = adapted_sigmas(rec, options, al)
        report.update({"preset_tuned_on_broad": a["preset"], "rate_scale_of_R": a["rate_scale"],
                       "R_sigma_scaled": a["rate_scale"] != 1.0, "still_gyro_arw_rad_sqrt_s": a["gyro_arw"],
                       "gyro_noise_raised": a["Q_sigma"] is not None, "broad_rate_hz": BROAD_RATE_HZ,
                       "recording_rate_hz": 1.0 / h, "acc_lp_shortened": a["acc_lp_samples"] is not None,
                       "rest_sigma_raised": a["rest_sigma"] is not None,
                       "mag_sigma_divided_by": a["mag_sigma_ratio"]})
        if a["acc_lp_samples"] is not None:
            report["acc_lp_samples_used"] = a["acc_lp_samples"]
        if a["rest_sigma"] is not None:
            report["rest_sigma_used"] = a["rest_sigma"]
    return report


def sample_counts(rec: Recording, options: BenchOptions) -> dict:
    """``mag_dev_samples``, ``rest_samples`` and ``acc_lp_samples`` of a run: the options' counts, or (None)
    :data:`DEFAULT_TIMES_S` at the recording's period, rounded to whole samples (at least one)."""
    h = rec.timing()["period_s"]
    out = {}
    for name, seconds in DEFAULT_TIMES_S.items():
        value = getattr(options, name)
        out[name] = float(value) if value is not None else float(max(round(seconds / h), 1))
    return out


def adapted_sigmas(rec: Recording, options: BenchOptions, al: Optional[Alignment]) -> dict:
    """How a BROAD-tuned preset (:data:`RECORDING_PRESETS`) is carried to a recording (``adapt_preset``).

    - ``R_sigma``: the preset's three measurement sigmas times ``sqrt(f / f_BROAD)``. A Kalman
      filter's correction of a random walk of density ``q`` by a measurement of sigma ``R``
      made ``f`` times a second has the time constant ``R / sqrt(q f)``; the scaling keeps
      the preset's time constants (as a complementary filter's, such as VQF's, are set in
      seconds). None at BROAD's rate (within 1e-6), so BROAD runs are unchanged.
    - ``Q_sigma``: the gyro's noise density raised to the still interval's white noise,
      ``max(std over the axes) sqrt(h)`` (rad/sqrt(s)), when that is larger than the preset's
      (``q_noise = density``; FKEq's four quaternion sigmas are half of it): a preset never
      believes a gyro quieter than the recording shows. None when not larger (BROAD's gyros:
      at most 1.5e-4 against the presets' 3e-4) or without a still interval.
    - ``acc_lp_samples``: with that gyro raised, the MEKF's strapdown low-pass (``acc_lp_filter =
      strapdown``, its time not given: :data:`DEFAULT_TIMES_S`' 2 s) shortened by the square of
      the ratio, ``T (q_preset / q_still)^2``, in whole samples (at least one). The low-passed
      specific force is seen in a frame integrated from the gyro alone, which wanders by the
      gyro's angle random walk ``q sqrt(T)`` over the filter's time: the shorter time keeps that
      wander at what the preset was tuned for. None otherwise (every BROAD trial).
    - ``rest_sigma``: with that gyro raised, the MEKF's zero-rate sigma of the rest detection
      (``rest_rate > 0``, its sigma not given: :data:`DEFAULT_REST_SIGMA`) raised to the still
      interval's white noise a sample, ``max std`` (rad/s), when that is larger. The zero-rate
      pseudo-measurement is the gyro sample itself: believed more than its own noise, the rest
      intervals make the bias surer than their samples can (after the still start, a bias
      error of the samples' mean held as if it were exact). None otherwise (every BROAD trial).
    - ``R_sigma``'s third sigma (the magnetometer's: the heading with ``mag_mode = heading``, psi
      for ``accmag``): with that gyro raised by the ratio ``k = q_still / q_preset``, also divided
      by ``k``, for the rule of the strapdown low-pass above. The raised gyro noise alone shortens
      the heading's time constant ``R / sqrt(q f)`` by ``k``; the gyro's wander over it, ``q
      sqrt(tau)``, would still grow by ``sqrt(k)``; with ``R / k`` the time constant is ``tau /
      k^2`` and that wander is what the preset was tuned for (``mag_sigma_ratio``: ``k``, or
      None: unchanged; every BROAD trial).

    Returns
    -------
    dict
        ``R_sigma`` and ``Q_sigma`` (tuples as the FMU's ``R_sigma_*``/``Q_sigma_*``, 0 = the
        preset's; or None: unchanged), ``acc_lp_samples`` (a count, or None: unchanged), ``rest_sigma``
        (rad/s, or None: unchanged),
        ``rate_scale``, ``gyro_arw`` (the measured density, or None), ``mag_sigma_ratio`` (``k``, or
        None) and ``preset``: whether the preset is one of :data:`RECORDING_PRESETS`.
    """
    from fmus.estimator.tunings import tuning_sigmas

    out = {"preset": options.tuning in RECORDING_PRESETS, "R_sigma": None, "Q_sigma": None, "acc_lp_samples": None,
           "rest_sigma": None, "rate_scale": 1.0, "gyro_arw": None, "mag_sigma_ratio": None}
    if not out["preset"]:
        return out
    sig = tuning_sigmas(options.tuning, options.variant)
    h = rec.timing()["period_s"]
    ratio = 1.0 / (h * BROAD_RATE_HZ)
    if abs(ratio - 1.0) > 1e-6:
        out["rate_scale"] = math.sqrt(ratio)
        out["R_sigma"] = tuple(r * out["rate_scale"] for r in sig.R_sigma)
    if al is not None and options.q_noise == "density":
        white = max(al.still.gyro_std)  # the still gyro's white noise a sample, rad/s
        arw = white * math.sqrt(h)
        out["gyro_arw"] = arw
        if options.variant == "FKEq":
            if 0.5 * arw > max(sig.Q_sigma[:4]):
                out["Q_sigma"] = (0.5 * arw,) * 4
                out["mag_sigma_ratio"] = 0.5 * arw / max(sig.Q_sigma[:4])
        elif arw > max(sig.Q_sigma[:3]):
            out["Q_sigma"] = (arw,) * 3
            out["mag_sigma_ratio"] = arw / max(sig.Q_sigma[:3])
            if options.variant == "MEKF" and options.acc_lp_filter == "strapdown" and options.acc_lp_samples is None:
                seconds = DEFAULT_TIMES_S["acc_lp_samples"] * (max(sig.Q_sigma[:3]) / arw) ** 2
                out["acc_lp_samples"] = float(max(round(seconds / h), 1))
            if (options.variant == "MEKF" and options.rest_rate > 0.0 and options.rest_sigma is None
                    and white > DEFAULT_REST_SIGMA):
                out["rest_sigma"] = float(white)
        if out["mag_sigma_ratio"] is not None:
            r_acc_1, r_acc_2, r_mag = out["R_sigma"] or sig.R_sigma
            out["R_sigma"] = (r_acc_1, r_acc_2, r_mag / out["mag_sigma_ratio"])
    return out


def bench_system(recording: Path, parameters: dict, fmu_dir: Optional[Path] = None, source: str = "fmu",
                 rec: Optional[Recording] = None, gyro: Optional[np.ndarray] = None) -> System:
    """Source -> estimator, the gyro, accelerometer and magnetometer connected.

    ``source`` ``"fmu"``: the RecordingPlayer FMU reads ``recording`` (component ``player``);
    ``"table"``: the samples of ``rec`` (read from ``recording`` if not given) as a signal
    table (component ``recording``; ``gyro``, if given, replaces the recording's gyro
    columns: :func:`fed_gyro`). Either passes missing samples (NaN) on: the estimator
    holds the gyro or skips the update and counts them, so they are data, not a fault.
    """
    from fmus.build import ensure_built

    name = SOURCES[source]
    paths = ensure_built(fmu_dir, components=("player", "estimator") if source == "fmu" else ("estimator",))
    system = System()
    if source == "fmu":
        system.add_component(name, paths["player"], parameters={"path": str(Path(recording).resolve())},
                             nonfinite_ok=True)
    else:
        rec = rec if rec is not None else read_recording(recording)
        data = {"gyro": rec.gyro if gyro is None else gyro, "acc": rec.acc, "mag": rec.mag}
        columns = {f"{sensor}_{axis}": data[sensor][:, i] for sensor in _SENSOR_UNITS for i, axis in enumerate(_AXES)}
        system.add_table(name, rec.time, columns, units={c: _SENSOR_UNITS[c.split("_")[0]] for c in columns},
                         nonfinite_ok=True, description=f"recording {Path(str(recording)).name}")
    system.add_component("estimator", paths["estimator"], parameters=parameters)
    for sensor in _SENSOR_UNITS:
        for axis in _AXES:
            system.connect(f"{name}.{sensor}_{axis}", f"estimator.{sensor}_{axis}")
    return system


# -- running --------------------------------------------------------------------------------------

@dataclass
class BenchOutcome:
    """What :func:`run_bench` produced."""

    summary: dict
    out_dir: Path
    columns: dict = field(repr=False)
    plots: list = field(default_factory=list)


def _recorded_outputs(options: BenchOptions) -> list[str]:
    src = SOURCES[options.source]
    if options.record_all:
        return [f"{src}.*", "estimator.*"]
    names = [f"{src}.{s}_{a}" for s in ("gyro", "acc", "mag") for a in _AXES]
    names += [f"estimator.q_hat_{i}" for i in range(1, 5)]
    names += [f"estimator.b_hat_{a}" for a in _AXES] + [f"estimator.w_hat_{a}" for a in _AXES]
    if options.measurement == "vectors":
        names += [f"estimator.res_acc_{a}" for a in _AXES] + [f"estimator.res_mag_{a}" for a in _AXES]
        names += ["estimator.res_heading"]
    else:
        names += ["estimator.res_phi", "estimator.res_theta", "estimator.res_psi"]
    # the skipped-update count comes from the estimator's counter at the end (result.final),
    # not from a per-sample Integer column: one FMI call a sample less
    return names


def run_bench(recording, out_dir, options: BenchOptions = BenchOptions(), fmu_dir: Optional[Path] = None,
              plots: bool = True, observer=None) -> BenchOutcome:
    """Replay a recording through the estimator FMU; write ``results.csv``, ``summary.json`` and plots.

    Parameters
    ----------
    recording : path
        The project's CSV format or a BROAD ``.mat``.
    out_dir : path
    options : BenchOptions
    fmu_dir : path, optional
        Build folder of the FMUs.
    plots : bool
    observer : callable, optional
        ``observer(k, n_steps, t_k)`` after each sample (progress; see :func:`orchestrator.master.simulate`).

    Returns
    -------
    BenchOutcome

    Raises
    ------
    RecordingError, BenchError, CosimError, ParameterError
        After a replay that failed, ``summary.json`` says so (``status = failed``, ``error``),
        and the rows replayed before the failure are in ``results.csv`` (``rows`` and
        ``last_time_s`` in the summary; the exception's ``rows_kept`` is ``(rows, path)``;
        ``status = interrupted`` for a KeyboardInterrupt); the files an earlier run
        left in ``out_dir`` are removed first, so none is taken for this run's.
    """
    if not is_path(recording):
        raise BenchError(f"run_bench needs the recording's path (str or Path), not {type(recording).__name__}")
    if not isinstance(options, BenchOptions):
        raise TypeError(f"run_bench's options must be a BenchOptions (orchestrator.bench.BenchOptions(...)), not "
                        f"{type(options).__name__}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise BenchError(f"{out_dir} is a file: the bench writes its results into a folder; name a folder")
    for name in BENCH_OUTPUTS:  # the recording itself must not be one of the files the bench replaces
        if (out_dir / name).resolve() == Path(recording).resolve():
            raise BenchError(f"the recording {recording} is {out_dir / name}, a file the bench writes in {out_dir}: "
                             "give another --out (or rename the recording)")
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in BENCH_OUTPUTS:  # the folder holds one run: nothing of an earlier one beside ours
        (out_dir / name).unlink(missing_ok=True)
    start = time.perf_counter()
    rec, timing = uniform_grid(read_recording(recording), options.source)
    rate_warnings = sample_rate_check(rec)  # (a clock far too fast is refused here, before the alignment)
    al, align_report = align_recording(rec, options)
    field_report, field_warnings = reference_field_report(rec, al) if al is not None else unaligned_start_report(rec)
    gyro_check = gyro_scale_check(rec)
    field_warnings = (list((rec.meta or {}).get("_header_warnings", [])) + rate_warnings
                      + accelerometer_check(rec, al) + magnetometer_check(rec, al)
                      + gyro_range_check(rec) + alignment_check(rec, al) + gyro_check["warnings"] + field_warnings)
    params = estimator_parameters(rec, options, al)
    h = timing["period_s"]
    n = len(rec)

    def write_failed(exc: Exception, kept: Optional[dict] = None) -> None:
        failed = {"status": "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                  "error": str(exc) or type(exc).__name__, "recording": str(recording), "samples": n, "timing": timing,
                  "estimator": {k: v for k, v in params.items() if not k.startswith(("S_g_", "b_cal_"))},
                  "alignment": align_report, "versions": versions()}
        if kept:  # the rows replayed before the failure, with the error columns over them
            rows = len(kept["time"])
            _write_results(out_dir / "results.csv", _bench_columns(kept, rec))
            failed |= {"rows": rows, "last_time_s": float(kept["time"][-1]),
                       "results_csv": str(out_dir / "results.csv")}
            exc.rows_kept = (rows, out_dir / "results.csv")
        (out_dir / "summary.json").write_text(json.dumps(json_ready(failed), indent=2) + "\n")

    try:
        check_estimator_parameters(params)
    except BenchError as exc:
        write_failed(exc)
        raise
    system = bench_system(Path(recording), params, fmu_dir, options.source, rec, fed_gyro(rec, options))
    sim_options = SimulationOptions(stop_time=float(rec.time[0]) + (n - 1) * h, start_time=float(rec.time[0]),
                                    step=h, order=(SOURCES[options.source], "estimator"))
    prepared = time.perf_counter()
    kept = _RowsKept()
    try:
        result = simulate(system, sim_options, outputs=_recorded_outputs(options), observer=observer, sinks=(kept,))
    except (AirbearingError, KeyboardInterrupt) as exc:  # (Ctrl-C too: the rows so far and the summary are kept)
        write_failed(exc, kept.columns())
        raise
    replay_s = time.perf_counter() - prepared
    columns = _bench_columns(result.as_dict(), rec)
    summary: dict = {
        "status": "ok",
        "recording": str(recording),
        "format": rec.meta.get("format", "airbearing CSV"),
        "samples": n,
        "timing": timing,
        "units": dict((rec.meta or {}).get("_units", {})),
        "convention": {"frame": rec.frame, "quaternion": rec.quaternion,
                       "bench.q columns": "the estimate in the recording's convention, scalar first"},
        "estimator": {k: params[k] for k in ("variant", "measurement", "tuning", "q_noise", "mag_mode",
                                             "acc_norm_weight", "mag_dev_weight", "mag_dev_samples", "bias_model",
                                             "bias_tau", "rest_rate", "rest_samples", "rest_sigma", "rest_acc",
                                             "heading_decoupled", "gyro_scale_sigma", "acc_lp_samples",
                                             "acc_lp_filter", "mag_ref_samples", "mag_gate_norm", "mag_gate_dip",
                                             "mag_gate_samples", "mag_dev_deadband", "mag_dev_deadband_dip",
                                             "mag_innovation_gate")}
        | {"gyro_timing": gyro_timing(rec, options)} | _sigmas_used(params)
        # what the run's variant and measurement do not use is not reported as used
        | _not_used(params),
        "preset_adapted": _adaptation_report(rec, options, al),
        "alignment": align_report,
        "reference_field": field_report,
        "warnings": field_warnings,
        "gyro_scale_check": {k: v for k, v in gyro_check.items() if k != "warnings"},
        "algorithm": f"gauss-seidel, order {SOURCES[options.source]}, estimator; step = the recording's period",
        "source": ("signal table in the master (component recording)" if options.source == "table"
                   else "RecordingPlayer FMU (component player)"),
        "replay_wall_time_s": replay_s,
        "samples_per_second": n / replay_s if replay_s > 0 else None,
        "skipped_updates": int(result.final["estimator.skipped_updates"]),
        "held_gyro_samples": int(result.final["estimator.held_gyro_samples"]),
    }
    if rec.q_ref is not None:
        q_est, q_true = _body_to_reference(columns, rec)
        summary["accuracy"] = error_rmse(q_est, q_true, rec.movement)
        summary["accuracy"]["over"] = "movement samples" if rec.movement is not None else "all samples"
        summary["accuracy"]["heading_offset_removed"] = False
        if not summary["accuracy"].get("samples"):
            summary["warnings"].append("accuracy: no sample has both a reference attitude and movement = 1, so "
                                       "there are no error figures; check the movement column and q_ref")
        summary["magnetic_north_check"] = magnetic_north_check(rec)
    if "BROAD" in summary["format"]:
        summary["data_citation"] = BROAD_CITATION
    _write_results(out_dir / "results.csv", columns)
    made: list = []
    if plots:
        made = plot_bench(columns, out_dir)
    summary["plots"] = [p.name for p in made]
    summary["results_csv"] = str(out_dir / "results.csv")
    summary["total_wall_time_s"] = time.perf_counter() - start


    summary["versions"] = versions()
    (out_dir / "summary.json").write_text(json.dumps(json_ready(summary), indent=2) + "\n")
    return BenchOutcome(summary, out_dir, columns, made)



class _RowsKept:
    """A sink of :func:`orchestrator.master.simulate`: the rows as the run goes, so that a failed replay keeps them."""

    def __init__(self) -> None:
        self._chunks: list = []

    def add(self, columns) -> None:
        self._chunks.append(dict(columns))

    def columns(self) -> Optional[dict]:
        """The rows given so far as columns (None if none was)."""
        if not self._chunks:
            return None
        return {name: np.concatenate([c[name] for c in self._chunks]) for name in self._chunks[0]}


def _bench_columns(columns: dict, rec: Recording) -> dict:
    """The replay's columns with the bench's own: the estimate in the recording's convention (``bench.q_*``) and,
    with a reference, the reference and the error angles (``bench.q_ref_*``, ``bench.err_*_deg``), over the rows
    given (all of the recording's, or those replayed before a failure)."""
    columns = dict(columns)
    rows = len(columns["time"])
    q_est = np.column_stack([columns[f"estimator.q_hat_{i}"] for i in range(1, 5)])
    q_rec = ours_to_reference_quaternion(q_est, rec.frame, rec.quaternion)
    for j, c in enumerate("wxyz"):
        columns[f"bench.q_{c}"] = q_rec[:, j]
    if rec.q_ref is not None:
        q_true = ours_to_reference_quaternion(rec.q_ref[:rows], rec.frame, rec.quaternion)
        for j, c in enumerate("wxyz"):
            columns[f"bench.q_ref_{c}"] = q_true[:, j]
        total, heading, inclination = error_angles(*_body_to_reference(columns, rec))
        columns["bench.err_total_deg"] = total * _DEG
        columns["bench.err_heading_deg"] = heading * _DEG
        columns["bench.err_inclination_deg"] = inclination * _DEG
    return columns


#: estimator parameters only the vectors measurement uses (the field and accelerometer weighting, its MEKF options)
_VECTORS_ONLY = ("mag_mode", "acc_norm_weight", "mag_dev_weight", "mag_dev_samples", "acc_lp_samples", "acc_lp_filter",
                 "mag_ref_samples", "mag_gate_norm", "mag_gate_dip", "mag_gate_samples", "mag_dev_deadband",
                 "mag_dev_deadband_dip", "mag_innovation_gate", "heading_decoupled", "rest_acc")
#: estimator parameters only the MEKF uses (fmus.estimator.ekf.FilterConfig)
_MEKF_ONLY = ("bias_model", "bias_tau", "rest_rate", "rest_samples", "rest_sigma", "rest_acc", "heading_decoupled",
              "gyro_scale_sigma", "acc_lp_samples", "acc_lp_filter", "mag_ref_samples", "mag_gate_norm", "mag_gate_dip",
              "mag_gate_samples", "mag_dev_deadband", "mag_dev_deadband_dip", "mag_innovation_gate")


def _not_used(params: dict) -> dict:
    """The estimator parameters the run's variant or measurement leaves unused, each ``"not used (why; X given)"``:
    summary.json records what was really used (under accmag, mag_dev_weight 5 and 0 give the same run)."""
    out = {}
    for name in _VECTORS_ONLY:
        if params["measurement"] != "vectors" and name in params:
            out[name] = f"not used ({params['measurement']} measurement; {params[name]} given)"
    for name in _MEKF_ONLY:
        if params["variant"] != "MEKF" and name in params and name not in out:
            out[name] = f"not used ({params['variant']}: an MEKF parameter; {params[name]} given)"
    return out


def _body_to_reference(columns: dict, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """The estimate and the reference over the rows of ``columns`` as body -> reference quaternions in the
    recording's frame, what :func:`error_angles` splits into heading and inclination (the reference's
    vertical); a ``reference-to-body`` recording's own quaternions are the inverses of these."""
    rows = len(columns["time"])
    q_est = np.column_stack([columns[f"estimator.q_hat_{i}"] for i in range(1, 5)])
    return (ours_to_reference_quaternion(q_est, rec.frame, "body-to-reference"),
            ours_to_reference_quaternion(rec.q_ref[:rows], rec.frame, "body-to-reference"))


def _write_results(path: Path, columns: dict) -> None:
    names = list(columns)
    with CsvWriter(path, names) as writer:
        writer.write_rows(np.column_stack([columns[c] for c in names]))


# -- plots ------------------------------------------------------------------------------------------

def plot_bench(columns: dict, out_dir: Path) -> list[Path]:
    """Attitude error, bias and residual plots of a bench run (those its columns allow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import plot_bias, save_figure

    out_dir = Path(out_dir)
    t = columns["time"]
    made = []
    if "bench.err_total_deg" in columns:
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
        fig.suptitle("Attitude error against the reference (BROAD measures)")
        for ax, key, label in zip(axes, ("total", "heading", "inclination"), ("total", "heading", "inclination")):
            ax.plot(t, columns[f"bench.err_{key}_deg"], lw=0.6)
            ax.set_ylabel(f"{label} [deg]")
            ax.grid(True, alpha=0.3)
        axes[-1].set_xlabel("time [s]")
        made.append(save_figure(fig, out_dir / "attitude_error.png"))
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    fig.suptitle("Estimate (recording's convention) and reference")
    for ax, c in zip(axes, "wxyz"):
        ax.plot(t, columns[f"bench.q_{c}"], lw=0.8, label=f"q_{c} estimate")
        if f"bench.q_ref_{c}" in columns:
            ax.plot(t, columns[f"bench.q_ref_{c}"], "--", lw=0.8, label=f"q_{c} reference")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    made.append(save_figure(fig, out_dir / "quaternion.png"))
    p = plot_bias(columns, out_dir)
    if p is not None:
        made.append(p)
    if "estimator.res_acc_x" in columns:
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
        fig.suptitle("Vector residuals (unit-vector components) and heading residual")
        for a in _AXES:
            axes[0].plot(t, columns[f"estimator.res_acc_{a}"], lw=0.5, label=f"acc {a}")
            axes[1].plot(t, columns[f"estimator.res_mag_{a}"], lw=0.5, label=f"mag {a}")
        axes[2].plot(t, np.degrees(columns["estimator.res_heading"]), lw=0.5, label="heading [deg]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize=7)
        axes[-1].set_xlabel("time [s]")
        made.append(save_figure(fig, out_dir / "residuals.png"))
    return made


# -- the same filter without FMUs, and the comparison filters ------------------------------------------

def run_core(rec: Recording, options: BenchOptions, al: Optional[Alignment] = None,
             R_sigma=None, Q_sigma=None, P0_sigma=None) -> np.ndarray:
    """The estimator core over a recording, as the FMU runs it (bit for bit): the quaternions ``x(t_k|t_k)``.

    The core's public loop (:meth:`fmus.estimator.core.AttitudeEstimator.step`) on sample ``k``
    at ``t_k = t_0 + k h``, with the FMU's parameters for these options
    (:func:`estimator_parameters`); ``R_sigma``, ``Q_sigma``, ``P0_sigma`` override the preset's
    sigmas (0 = the preset's) for tuning searches.

    Returns
    -------
    ndarray (N, 4)
        Our convention (NED -> body, scalar last).
    """
    from fmus.estimator.core import Sample
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts

    rec, _ = uniform_grid(rec)  # as run_bench replays it (the recording itself when its stamps are uniform)
    p = {**parameter_starts(), **estimator_parameters(rec, options, al)}
    for name, values in (("R_sigma", R_sigma), ("Q_sigma", Q_sigma), ("P0_sigma", P0_sigma)):
        for i, v in enumerate(values or (), start=1):
            if v:  # 0 keeps the run's own (the preset's, or the preset carried to the recording)
                p[f"{name}_{i}"] = float(v)
    est = estimator_from_parameters(p)
    h = rec.timing()["period_s"]
    n = len(rec)
    t0 = float(rec.time[0])
    gyro, acc, mag = fed_gyro(rec, options).tolist(), rec.acc.tolist(), rec.mag.tolist()
    out = np.empty((n, 4))
    step = est.step
    for k in range(n):
        out[k] = step(Sample(gyro[k], None, acc[k], mag[k]), h, t0 + k * h).q
    return out


