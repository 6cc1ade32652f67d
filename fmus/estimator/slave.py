"""FMU slave ``AttitudeEKF``: a thin FMI layer over :mod:`.core` (variables as INTERFACE.md).

Direct feedthrough (docs/timing.md). The outputs at ``t`` are ``x(t|t)``: the prior at ``t``
updated with the inputs present at ``t``. Setting an input (``inputs_set``) marks the
estimate out of date; the first get of an output after that makes the update
(:meth:`AttitudeEstimator.update`, from the same prior however often the inputs are set
before the step); the Euler angles, their sigmas and the angle residuals are computed only
when read. ``doStep(t, h)`` makes the update if it is not made yet for the present inputs,
then propagates to ``t + h`` with the gyro sample at ``t``. After initialisation a get
shows the initial estimate updated with the inputs present then. The model description
lists, for each output, the inputs it depends on.
"""

from __future__ import annotations

import functools
import math
import operator

from pythonfmu.enums import Fmi2Status

from ..errors import ParameterError, require_choice, require_finite
from ..fmi_base import ComponentSlave
from .core import MEASUREMENTS, AttitudeEstimator, EstimatorOutputs, Sample
from .ekf import DEFAULT_B_CAL, DEFAULT_S_G, Q_NOISE_MODES, VARIANTS, FilterConfig, VectorModel
from .measurements import DEFAULT_M_REF, MAG_MODES
from .tunings import TUNINGS

_AXES = ("x", "y", "z")
_ANGLES = ("phi", "theta", "psi")
_GYRO = tuple(f"gyro_{a}" for a in _AXES)
#: the inputs the estimate depends on: the mode is a parameter, so the union of all modes' inputs
_ESTIMATE_INPUTS = _GYRO + tuple(f"meas_{n}" for n in _ANGLES) + tuple(f"acc_{a}" for a in _AXES) \
    + tuple(f"mag_{a}" for a in _AXES)
#: the values of those inputs, from the instance dictionary: gyro, Euler angles, accelerometer, magnetometer
_INPUT_VALUES = operator.itemgetter(*_ESTIMATE_INPUTS)
#: Chapter-6 initial attitude (SPEC.md section 6), rad
DEFAULT_EULER0 = tuple(math.radians(v) for v in (-50.0, 28.0, 40.0))


class AttitudeEKF(ComponentSlave):
    """Extended Kalman filter of the attitude quaternion (FKEq), quaternion and gyro bias (FKEqb), or the
    multiplicative EKF of attitude and bias (MEKF)."""

    author = "airbearing project"
    description = (
        "Attitude EKF of the air-bearing table: FKEq (quaternion), FKEqb (quaternion and gyro bias) or MEKF "
        "(multiplicative EKF: attitude-error and bias error states, bias as a random walk or Gauss-Markov, optional "
        "rest detection), "
        "gyro model w = S_g w_g - b, measurement the 1-2-3 Euler angles (euler: the meas_* inputs; accmag: "
        "TRIAD of acc_* (gravity first) and mag_* against m_ref; vectors: the directions acc/|acc| and "
        "mag/|mag| themselves against C(q) [0,0,-1] and C(q) m_ref/|m_ref|, sigmas R_sigma_1 (accelerometer) and "
        "R_sigma_3 (magnetometer, or its heading with mag_mode=heading); for vectors res_phi/theta/psi show the "
        "residual as angles, TRIAD angles of the sample minus those of the prior, and res_acc_*, res_mag_*, "
        "res_heading the residual itself). Direct feedthrough: the outputs at t are the estimate x(t|t), the "
        "prior at t updated with the inputs set at t (computed when first read), with its sigmas (2.39) and "
        "residual; doStep(t, h) makes that update if not made yet and propagates to t+h with the gyro sample "
        "at t. After initialisation the outputs show the initial estimate updated with the inputs then. A NaN or "
        "infinite measurement skips the update (counted in skipped_updates); a non-finite gyro reading is "
        "replaced by the last good one (counted in held_gyro_samples). A covariance that stops being "
        "finite or positive fails the step naming the time. FKEqb starts from the bias b0_* (default 0, "
        "the document's case 1; set b0_* = b_cal_* for its case 2)."
    )

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._estimator: AttitudeEstimator | None = None
        self._out: EstimatorOutputs | None = None  # x(t|t) for the present inputs, None when out of date
        self._output_attributes = True  # the outputs are attributes (start values now; _invalidate drops them)
        self._t = 0.0  # the current communication point
        self._warned_at: float | None = None  # time of the last "update skipped" warning
        for axis in _AXES:
            self.add_input(f"gyro_{axis}", 0.0, "rad/s", f"gyro reading w_g about body {axis}")
        for name in _ANGLES:
            self.add_input(f"meas_{name}", 0.0, "rad", f"measured Euler angle {name} (1-2-3), used by measurement=euler")
        for axis, start in zip(_AXES, (0.0, 0.0, -1.0)):
            self.add_input(f"acc_{axis}", start, "g", f"accelerometer specific force along body {axis} (accmag)")
        for axis, start in zip(_AXES, DEFAULT_M_REF):
            self.add_input(f"mag_{axis}", start, "nT", f"magnetometer reading along body {axis} (accmag)")

        for i in range(1, 5):
            self.add_output(f"q_hat_{i}", "1", f"estimated quaternion component {i} (scalar last: 4 is eta)",
                            start=1.0 if i == 4 else 0.0, depends_on=_ESTIMATE_INPUTS)
        for name in _ANGLES:
            self.add_output(f"{name}_hat", "rad", f"estimated Euler angle {name} (1-2-3) at the current sample",
                            depends_on=_ESTIMATE_INPUTS)
        for axis in _AXES:
            self.add_output(f"w_hat_{axis}", "rad/s", f"corrected rate S_g w_g - b_hat about body {axis}",
                            depends_on=_ESTIMATE_INPUTS)
        for axis in _AXES:
            self.add_output(f"b_hat_{axis}", "rad/s", f"estimated gyro bias about {axis} (b_cal for FKEq)",
                            depends_on=_ESTIMATE_INPUTS)
        for name in _ANGLES:
            self.add_output(f"sigma_{name}", "rad", f"one-sigma of {name} from P_a = H_q P_q H_q^T (2.39)",
                            depends_on=_ESTIMATE_INPUTS)
        for name in _ANGLES:
            self.add_output(f"res_{name}", "rad", f"residual wrap(y - h(x-)) of {name} at the last update (0 if skipped); "
                            "vectors: TRIAD angle of the sample minus the prior's", depends_on=_ESTIMATE_INPUTS)
        for axis in _AXES:
            self.add_output(f"res_acc_{axis}", "1", f"vectors: accelerometer direction residual f/|f| - C(q-) [0,0,-1], "
                            f"body {axis} (0 otherwise)", depends_on=_ESTIMATE_INPUTS)
        for axis in _AXES:
            self.add_output(f"res_mag_{axis}", "1", f"vectors: magnetometer direction residual m/|m| - C(q-) m_ref/|m_ref|, "
                            f"body {axis} (0 otherwise)", depends_on=_ESTIMATE_INPUTS)
        self.add_output("res_heading", "rad", "vectors: declination minus the azimuth of the measured field through the "
                        "prior (the magnetometer residual of mag_mode=heading; 0 otherwise)", depends_on=_ESTIMATE_INPUTS)
        self.add_output("skipped_updates", None, "number of samples whose measurement was not finite (update skipped)",
                        kind="Integer", depends_on=_ESTIMATE_INPUTS)
        self.add_output("held_gyro_samples", None,
                        "number of samples whose gyro reading was not finite (last good reading held)", kind="Integer",
                        depends_on=_GYRO)
        self.add_output("update_skipped", None, "1 if the update at the current sample was skipped, else 0",
                        kind="Integer", depends_on=_ESTIMATE_INPUTS)

        self.add_parameter("variant", "FKEq", None, "filter: FKEq (quaternion, 4 states), FKEqb (quaternion and "
                           "gyro bias, 7 states) or MEKF (multiplicative EKF: unit quaternion and bias, 6 error "
                           "states: attitude error, bias)", kind="String")
        self.add_parameter("bias_model", "walk", None, "MEKF: gyro-bias model, walk (random walk) or markov "
                           "(first-order Gauss-Markov about b0_*, time constant bias_tau)", kind="String")
        self.add_parameter("bias_tau", 1000.0, "s", "MEKF, bias_model=markov: time constant of the bias")
        self.add_parameter("rest_rate", 0.0, "rad/s", "MEKF: rest detection, largest corrected rate (averaged over "
                           "rest_samples and of the sample) of a table at rest; at rest a zero-rate pseudo-measurement "
                           "updates the bias (0 = off)")
        self.add_parameter("rest_samples", 100.0, "1", "MEKF: samples over which the rate of rest_rate is averaged")
        self.add_parameter("rest_sigma", 1e-3, "rad/s", "MEKF: sigma of the zero-rate pseudo-measurement")
        self.add_parameter("rest_acc", 0.05, "g", "MEKF, vectors: largest | |acc| - 1 g | of a sample at rest")
        self.add_parameter("heading_decoupled", 0, None, "MEKF, mag_mode=heading: 1 = the magnetometer's gain "
                           "projected on the vertical (it turns the heading only and leaves the bias); 0 = the "
                           "Kalman gain", kind="Integer")
        self.add_parameter("gyro_scale_sigma", 0.0, "1", "MEKF: relative gyro scale-factor uncertainty, an angle "
                           "noise (s |w|)^2 dt added to the attitude variance (0 = off)")
        self.add_parameter("acc_lp_samples", 1.0, "1", "MEKF, vectors: the accelerometer direction low-passed in the "
                           "reference frame over this many samples before the update (1 = off)")
        self.add_parameter("acc_lp_filter", "direction", None, "MEKF, vectors, acc_lp_samples > 1: direction (the "
                           "unit direction, first order), vector (the specific force, first order), butterworth "
                           "(the specific force, second-order Butterworth, time constant acc_lp_samples samples), each "
                           "in the reference frame through the prior, or strapdown (the Butterworth in the gyro-only "
                           "strapdown frame)",
                           kind="String")
        self.add_parameter("mag_ref_samples", 0.0, "1", "MEKF, vectors, mag_dev_weight > 0: the reference magnitude "
                           "and dip of the field deviation follow the measured field over this many samples (0 = "
                           "fixed, m_ref)")
        self.add_parameter("mag_gate_norm", 0.0, "1", "MEKF, vectors: magnetic-disturbance gate, the relative "
                           "deviation of the averaged field magnitude (mag_dev_samples) from the reference beyond "
                           "which the magnetometer is rejected (0 = off)")
        self.add_parameter("mag_gate_dip", 0.17453292519943295, "rad", "MEKF, mag_gate_norm > 0: the deviation of "
                           "the averaged dip beyond which the magnetometer is rejected")
        self.add_parameter("mag_gate_samples", 0.0, "1", "MEKF, mag_gate_norm > 0: the rejection's time limit in "
                           "samples; a longer disturbance is taken as the new field (0 = no limit)")
        self.add_parameter("mag_dev_deadband", 0.0, "1", "MEKF, vectors, mag_dev_weight > 0: dead zone of the "
                           "weighting, the part of the averaged relative magnitude deviation it ignores: the variance "
                           "grows with max(0, |dn| - mag_dev_deadband)^2 (0 = off)")
        self.add_parameter("mag_dev_deadband_dip", 0.0, "rad", "MEKF, vectors, mag_dev_weight > 0: dead zone of the "
                           "weighting for the averaged dip deviation: max(0, |dd| - mag_dev_deadband_dip)^2 (0 = off)")
        self.add_parameter("mag_innovation_gate", 0.0, "1", "MEKF, vectors, mag_mode=heading: soft innovation gate "
                           "of the heading residual in sigmas of its predicted variance; a residual beyond it raises "
                           "the magnetometer's variance until it sits on the gate (0 = off)")
        self.add_parameter("measurement", "euler", None, "euler (meas_* inputs), accmag (angles from acc_* and "
                           "mag_* by TRIAD) or vectors (the two directions as the measurement)", kind="String")
        self.add_parameter("mag_mode", "full", None, "vectors: full (the magnetometer direction, 3 components) or "
                           "heading (its heading only: the magnetometer cannot tilt the estimate)", kind="String")
        self.add_parameter("acc_norm_weight", 0.0, "rad", "vectors: adaptive accelerometer noise, added sigma per g of "
                           "| |acc| - 1 g | (rad/g; 0 = off)")
        self.add_parameter("mag_dev_weight", 0.0, "rad", "vectors: adaptive magnetometer noise, added sigma per unit of "
                           "the averaged deviation of the field's magnitude (relative) and dip (rad) from m_ref (0 = off)")
        self.add_parameter("mag_dev_samples", 1.0, "1", "vectors: samples over which the field deviation of "
                           "mag_dev_weight is averaged (exponential moving average, >= 1)")
        self.add_parameter("tuning", "document", None, "preset of the sigmas: " + ", ".join(TUNINGS)
                           + " (document = tables 5.1 and 5.11)", kind="String")
        self.add_parameter("q_noise", "density", None, "density: Qd = G Q G^T dt (2.33); step: Qd = G Q G^T per step",
                           kind="String")
        self.add_parameter("joseph", 1, None, "1: Joseph-form covariance update; 0: P+ = (I - K H) P-", kind="Integer")
        for i in range(1, 8):
            unit = "1" if i <= 4 else "rad/s"
            what = (f"quaternion component {i} (MEKF: attitude error about {_AXES[i - 1]}, rad)" if i <= 3 else
                    "quaternion component 4 (not used by MEKF)" if i == 4 else f"bias {_AXES[i - 5]} (FKEqb, MEKF)")
            self.add_parameter(f"P0_sigma_{i}", 0.0, unit, f"initial sigma of {what}; 0 = from the preset")
        for i in range(1, 7):
            what = (f"FKEq quaternion component {i} / FKEqb gyro noise {_AXES[i - 1]}" if i <= 3 else
                    ("FKEq eta / FKEqb bias walk x" if i == 4 else f"FKEqb bias walk {_AXES[i - 4]}"))
            self.add_parameter(f"Q_sigma_{i}", 0.0, "1",
                               f"process-noise sigma: {what}; per step (q_noise=step) or per sqrt(s) "
                               "(density: gyro rad/sqrt(s), bias rad/s/sqrt(s)); 0 = from the preset")
        for i, name in enumerate(_ANGLES, start=1):
            self.add_parameter(f"R_sigma_{i}", 0.0, "rad", f"measurement-noise sigma of {name}; 0 = from the preset"
                               + {1: " (vectors: of each accelerometer direction component)",
                                  2: " (not used by vectors)",
                                  3: " (vectors: of each magnetometer direction component, or of the heading)"}[i])
        for name, value in zip(_ANGLES, DEFAULT_EULER0):
            self.add_parameter(f"{name}0", value, "rad", f"initial estimate of {name} (1-2-3)")
        for axis in _AXES:
            self.add_parameter(f"b0_{axis}", 0.0, "rad/s", f"initial bias estimate about {axis} (FKEqb)")
        for i in range(3):
            for j in range(3):
                self.add_parameter(f"S_g_{i + 1}{j + 1}", DEFAULT_S_G[i][j], "1",
                                   f"gyro scale-factor/misalignment matrix element ({i + 1}, {j + 1}) (4.4)")
        for axis, value in zip(_AXES, DEFAULT_B_CAL):
            self.add_parameter(f"b_cal_{axis}", value, "rad/s", f"calibrated gyro bias about {axis} (4.5)")
        for axis, value in zip("ned", DEFAULT_M_REF):
            self.add_parameter(f"m_ref_{axis}", value, "nT", f"reference magnetic field, NED component {axis} "
                               "(accmag, vectors)")

        self._starts = {name: self.__dict__[name] for name in _OUTPUT_NAMES}  # shown before initialisation

    # -- life cycle ----------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time, tolerance) -> None:
        self._t = float(start_time)

    def initialize_component(self) -> None:
        self._estimator = estimator_from_parameters(_Parameters(self))
        self._invalidate()  # from now on the outputs are the estimate (also when no value was set before)

    def _invalidate(self) -> None:
        """The outputs are out of date: forget them (the next get makes the update, :meth:`_current`)."""
        d = self.__dict__
        d["_out"] = None
        if d["_output_attributes"]:  # stored by a read through the attributes (__getattr__)
            d["_output_attributes"] = False
            pop = d.pop
            for name in _OUTPUT_NAMES:
                pop(name, None)

    inputs_set = _invalidate  # every set of an input (one call less per set)

    def __getattr__(self, name: str):
        # called only for an attribute that is not there: an output forgotten by _invalidate (pythonfmu's
        # own getters read the outputs as attributes; fmi_base's fast get_real goes through _value_getter)
        lazy = _LAZY.get(name)
        if lazy is None and name not in _EAGER_SET:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        d = self.__dict__
        out = self._current()
        if out is None:
            return d["_starts"][name]
        if not d["_output_attributes"]:  # the cheap outputs as plain attributes, for the next reads
            d["_output_attributes"] = True
            d.update(zip(_EAGER, (*out.q, *out.w_hat, *out.b, *out.vector_residual, out.heading_residual,
                                  out.skipped_updates, out.held_gyro_samples, 0 if out.update_made else 1)))
        if lazy is None:
            return d[name]
        value = d[name] = lazy(out)
        return value

    def _value_getter(self, names: tuple, cast):
        """The fast get of outputs: the values straight from the core's outputs (:meth:`_current`), only the
        groups asked for computed; the start values before initialisation."""
        if not all(name in _OUTPUT_PART for name in names):
            return super()._value_getter(names, cast)
        parts = tuple(dict.fromkeys(_OUTPUT_PART[name][0] for name in names))
        offset, at = {}, 0
        for part in parts:
            offset[part] = at
            at += _PART_SIZE[part]
        index = [offset[_OUTPUT_PART[name][0]] + _OUTPUT_PART[name][1] for name in names]
        fetch = tuple(_PARTS[part] for part in parts)

        def starts(slave):  # before initialisation
            values = slave.__dict__["_starts"]
            return [cast(values[name]) for name in names]

        if index == list(range(at)):  # whole parts in their order (a host that asks for every output of a group)
            pick = None
        else:
            pick = operator.itemgetter(*index) if len(index) > 1 else (lambda flat, i=index[0]: (flat[i],))

        # Python floats already (EstimatorOutputs) asked for as Reals in their order: no cast, no pick
        as_they_are = cast is float and pick is None and all(part in _FLOAT_PARTS for part in parts)

        def getter(slave):
            out = slave._current()
            if out is None:
                return starts(slave)
            flat = []
            for part in fetch:
                flat += part(out)
            if as_they_are:
                return flat
            return list(map(cast, flat if pick is None else pick(flat)))
        return getter

    def _set_fmu_state(self, state: dict) -> None:
        self._invalidate()  # the saved state brings its own outputs (or none, if they were out of date)
        super()._set_fmu_state(state)

    def _current(self) -> EstimatorOutputs | None:
        """``x(t|t)`` for the present inputs (the update made now if out of date); None before initialisation."""
        d = self.__dict__
        out = d["_out"]
        if out is None:
            est = d["_estimator"]
            if est is None:
                return None
            t = d["_t"]
            v = _INPUT_VALUES(d)
            out = est.update(Sample(v[0:3], v[3:6], v[6:9], v[9:12]), t)
            d["_out"] = out
            if not out.update_made and d["_warned_at"] != t:
                d["_warned_at"] = t
                self.log(f"{self.instance_name}: t = {t:.6g} s: measurement not finite, update skipped",
                         Fmi2Status.warning)
        return out

    def step_component(self, current_time: float, step_size: float) -> None:
        if not step_size > 0.0:
            raise ValueError(f"the communication step {step_size} s is not > 0")
        d = self.__dict__
        d["_t"] = float(current_time)
        if d["_out"] is None:  # the update at current_time, if not made yet for the present inputs
            self._current()
        d["_estimator"].propagate(step_size, current_time)
        self._invalidate()
        self._t = current_time + step_size


class _Parameters:
    """The slave's parameters as a read-only mapping (name -> value)."""

    def __init__(self, slave) -> None:
        self._slave = slave

    def __getitem__(self, name: str):
        return getattr(self._slave, name)


def estimator_from_parameters(values) -> AttitudeEstimator:
    """The estimator core the FMU runs for these parameter values.

    Parameters
    ----------
    values : mapping
        Parameter name (as the FMU's) -> value, every parameter of :func:`parameter_starts`.

    Raises
    ------
    ParameterError
        Naming the first value out of range.
    """
    get = values.__getitem__
    measurement = get("measurement")
    require_choice("variant", get("variant"), VARIANTS)
    require_choice("measurement", measurement, MEASUREMENTS)
    require_choice("mag_mode", get("mag_mode"), MAG_MODES)
    require_choice("tuning", get("tuning"), TUNINGS)
    require_choice("q_noise", get("q_noise"), Q_NOISE_MODES)
    for name in ("joseph", "heading_decoupled"):
        if get(name) not in (0, 1):
            raise ParameterError(name, get(name), "0 or 1")
    S_g = tuple(tuple(get(f"S_g_{i}{j}") for j in (1, 2, 3)) for i in (1, 2, 3))
    config = FilterConfig.from_tuning(
        variant=get("variant"), tuning=get("tuning"), q_noise=get("q_noise"),
        P0_sigma=[get(f"P0_sigma_{i}") for i in range(1, 8)],
        Q_sigma=[get(f"Q_sigma_{i}") for i in range(1, 7)],
        R_sigma=[get(f"R_sigma_{i}") for i in range(1, 4)],
        joseph=bool(get("joseph")), S_g=S_g,
        b_cal=[get(f"b_cal_{a}") for a in _AXES], bias_model=get("bias_model"), bias_tau=get("bias_tau"),
        rest_rate=get("rest_rate"), rest_samples=get("rest_samples"), rest_sigma=get("rest_sigma"),
        rest_acc=get("rest_acc"), heading_decoupled=bool(get("heading_decoupled")),
        gyro_scale_sigma=get("gyro_scale_sigma"), acc_lp_samples=get("acc_lp_samples"),
        acc_lp_filter=get("acc_lp_filter"), mag_ref_samples=get("mag_ref_samples"),
        mag_gate_norm=get("mag_gate_norm"), mag_gate_dip=get("mag_gate_dip"), mag_gate_samples=get("mag_gate_samples"),
        mag_dev_deadband=get("mag_dev_deadband"), mag_dev_deadband_dip=get("mag_dev_deadband_dip"),
        mag_innovation_gate=get("mag_innovation_gate"))
    euler0 = [require_finite(f"{name}0", get(f"{name}0")) for name in _ANGLES]
    b0 = [get(f"b0_{a}") for a in _AXES]
    m_ref = tuple(require_finite(f"m_ref_{a}", get(f"m_ref_{a}")) for a in "ned")
    if get("measurement") in ("accmag", "vectors"):
        n2 = sum(v * v for v in m_ref)
        horizontal = math.hypot(m_ref[0], m_ref[1])
        if not horizontal > 1e-6 * math.sqrt(n2):
            raise ParameterError("m_ref_n", m_ref[0], "such that m_ref is not vertical (m_ref_n, m_ref_e not both 0): "
                                 "a vertical field gives no heading")
    vectors = None  # euler: the reference field is not used
    if get("measurement") == "vectors":
        vectors = VectorModel(m_ref=m_ref, mag_mode=get("mag_mode"), acc_norm_weight=get("acc_norm_weight"),
                              mag_dev_weight=get("mag_dev_weight"), mag_dev_samples=get("mag_dev_samples"))
    else:
        # the vectors-only weights are unused here, but a value no mode accepts is refused in every mode (a
        # value set for a later switch to vectors would otherwise pass silently)
        VectorModel(mag_mode=get("mag_mode"), acc_norm_weight=get("acc_norm_weight"),
                    mag_dev_weight=get("mag_dev_weight"), mag_dev_samples=get("mag_dev_samples"))
        if get("measurement") == "accmag":
            vectors = VectorModel(m_ref=m_ref)
    return AttitudeEstimator(config, measurement, euler0=euler0, b0=b0, vectors=vectors)


def parameter_starts() -> dict:
    """The FMU's parameters with their start values (name -> value; a new dict each call)."""
    return dict(_parameter_starts())


@functools.lru_cache(maxsize=1)
def _parameter_starts() -> tuple:
    from pythonfmu import Fmi2Causality

    slave = AttitudeEKF(instance_name="parameter_starts")
    return tuple((v.name, getattr(slave, v.name)) for v in slave.vars.values()
                 if v.causality == Fmi2Causality.parameter)

# The outputs (docs/timing.md). Setting an input or stepping forgets them (_invalidate); the
# first read of one makes the update (__getattr__, called only for a missing attribute) and
# stores the cheap ones as plain attributes, so that every further read, by pythonfmu's getters
# or fmi_base's fast get_real, is a plain attribute read. The Euler angles, sigmas and angle
# residuals are computed only when read (_LAZY). Before initialisation the start values show.
_EAGER = (tuple(f"q_hat_{i}" for i in range(1, 5)) + tuple(f"w_hat_{a}" for a in _AXES)
          + tuple(f"b_hat_{a}" for a in _AXES) + tuple(f"res_acc_{a}" for a in _AXES)
          + tuple(f"res_mag_{a}" for a in _AXES) + ("res_heading", "skipped_updates", "held_gyro_samples",
                                                     "update_skipped"))
_EAGER_SET = frozenset(_EAGER)


def _lazy_outputs() -> dict:
    table = {}
    for i, a in enumerate(_ANGLES):
        table[f"{a}_hat"] = lambda o, i=i: o.euler[i]
        table[f"sigma_{a}"] = lambda o, i=i: o.sigma[i]
        table[f"res_{a}"] = lambda o, i=i: o.residual[i]
    return table


_LAZY = _lazy_outputs()
_OUTPUT_NAMES = _EAGER + tuple(_LAZY)

# The fast get (_value_getter): each output is element i of a part of the outputs, a part computed
# (the lazy ones) only if some output asked for is in it.
_PARTS = {
    "q": lambda o: o.q, "euler": lambda o: o.euler, "w_hat": lambda o: o.w_hat, "b": lambda o: o.b,
    "sigma": lambda o: o.sigma, "residual": lambda o: o.residual, "vector_residual": lambda o: o.vector_residual,
    "heading": lambda o: (o.heading_residual,),
    "counts": lambda o: (o.skipped_updates, o.held_gyro_samples, 0 if o.update_made else 1),
}
#: the parts that EstimatorOutputs holds as Python floats (a get of Reals needs no cast)
_FLOAT_PARTS = frozenset(("q", "w_hat", "b", "vector_residual", "heading"))
_OUTPUT_PART = {
    **{f"q_hat_{i}": ("q", i - 1) for i in range(1, 5)},
    **{f"{a}_hat": ("euler", i) for i, a in enumerate(_ANGLES)},
    **{f"w_hat_{a}": ("w_hat", i) for i, a in enumerate(_AXES)},
    **{f"b_hat_{a}": ("b", i) for i, a in enumerate(_AXES)},
    **{f"sigma_{a}": ("sigma", i) for i, a in enumerate(_ANGLES)},
    **{f"res_{a}": ("residual", i) for i, a in enumerate(_ANGLES)},
    **{f"res_acc_{a}": ("vector_residual", i) for i, a in enumerate(_AXES)},
    **{f"res_mag_{a}": ("vector_residual", 3 + i) for i, a in enumerate(_AXES)},
    "res_heading": ("heading", 0),
    "skipped_updates": ("counts", 0), "held_gyro_samples": ("counts", 1), "update_skipped": ("counts", 2),
}
_PART_SIZE = {"q": 4, "euler": 3, "w_hat": 3, "b": 3, "sigma": 3, "residual": 3, "vector_residual": 6, "heading": 1,
              "counts": 3}
