"""The AttitudeEKF FMU through fmpy: validation, bit-identity with the core, bad input and parameters."""

from __future__ import annotations

import math
from ctypes import byref

import numpy as np
import pytest

from fmus.estimator.core import AttitudeEstimator, Sample
from fmus.estimator.ekf import FilterConfig
from fmus.estimator.slave import DEFAULT_EULER0
from fmus.estimator.truth import TruthScenario, simulate_truth

pytestmark = pytest.mark.integration

DT = 0.05
_OUTPUTS = (["q_hat_1", "q_hat_2", "q_hat_3", "q_hat_4", "phi_hat", "theta_hat", "psi_hat",
             "w_hat_x", "w_hat_y", "w_hat_z", "b_hat_x", "b_hat_y", "b_hat_z",
             "sigma_phi", "sigma_theta", "sigma_psi", "res_phi", "res_theta", "res_psi"])
_COUNTERS = ["skipped_updates", "held_gyro_samples", "update_skipped"]


class _Harness:
    """One extracted FMU and one logger (kept alive for the module: ctypes must not collect it)."""

    def __init__(self, fmu_path, unzip_dir) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
        from fmpy.logging import addLoggerProxy

        self.md = read_model_description(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzipdir = extract(str(fmu_path), unzipdir=str(unzip_dir))
        self.messages: list[str] = []
        self.errors: list[str] = []  # the messages logged as fmi2Error or worse

        def logger(env, instance, status, category, message):
            self.messages.append((message or b"").decode(errors="replace"))
            if status >= 3:
                self.errors.append(self.messages[-1])

        self._logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.callbacks))  # formats the variadic message before Python sees it
        self._count = 0

    def instantiate(self) -> "_Instance":
        from fmpy.fmi2 import FMU2Slave

        self._count += 1
        fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                        modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=f"ekf{self._count}")
        fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        return _Instance(self, fmu)


class _Instance:
    """One FMU2Slave instance with access by variable name."""

    def __init__(self, harness: _Harness, fmu) -> None:
        self.vr = harness.vr
        self.fmu = fmu

    def set(self, **values):
        for name, value in values.items():
            if isinstance(value, str):
                self.fmu.setString([self.vr[name]], [value])
            elif isinstance(value, int):
                self.fmu.setInteger([self.vr[name]], [value])
            else:
                self.fmu.setReal([self.vr[name]], [float(value)])

    def initialize(self, **parameters):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(**parameters)
        self.fmu.exitInitializationMode()

    def reals(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def integers(self, names):
        return self.fmu.getInteger([self.vr[n] for n in names])


@pytest.fixture(scope="module")
def harness(estimator_fmu, tmp_path_factory) -> _Harness:
    return _Harness(estimator_fmu, tmp_path_factory.mktemp("estimator_unzipped"))


@pytest.fixture
def make_instance(harness):
    made = []

    def make():
        inst = harness.instantiate()
        made.append(inst)
        return inst

    yield make
    for inst in made:
        if getattr(inst, "failed", False):
            inst.fmu.freeInstance()
        else:
            inst.fmu.terminate()
            inst.fmu.freeInstance()


def test_estimator_fmu_validates(estimator_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(estimator_fmu)) == []


def _inputs(seed: int, n: int):
    truth = simulate_truth(TruthScenario(euler0=DEFAULT_EULER0, rate=(0.01, -0.02, 0.03),
                                         bias=(0.001, -0.0005, 0.0008), duration=(n - 1) * DT),
                           np.random.default_rng(seed))
    gyro, meas = truth.gyro.copy(), truth.meas.copy()
    meas[17, 1] = math.nan   # a lost measurement
    gyro[23, 2] = math.inf   # a bad gyro sample
    return gyro, meas


def _values(out) -> list:
    return [*out.q, *out.euler, *out.w_hat, *out.b, *out.sigma, *out.residual]


@pytest.mark.parametrize("parameters, config_kwargs", [
    ({}, dict(variant="FKEq", tuning="document", q_noise="density")),
    ({"variant": "FKEqb", "tuning": "bias", "q_noise": "step", "R_sigma_3": 0.0005, "b0_x": 0.001},
     dict(variant="FKEqb", tuning="bias", q_noise="step", R_sigma=[0.0, 0.0, 0.0005])),
    ({"variant": "MEKF", "tuning": "bias", "bias_model": "markov", "bias_tau": 50.0, "rest_rate": 0.05,
      "b0_x": 0.001}, dict(variant="MEKF", tuning="bias", bias_model="markov", bias_tau=50.0, rest_rate=0.05)),
], ids=["defaults", "FKEqb-bias-step", "MEKF-markov-rest"])
def test_fmu_outputs_are_bit_identical_to_the_core(make_instance, parameters, config_kwargs):
    """Feedthrough: set the inputs of t_k, read x(t_k|t_k), doStep; the core's update/propagate gives the same."""
    n = 200
    gyro, meas = _inputs(7, n)
    inst = make_instance()
    inst.initialize(**parameters)
    core = AttitudeEstimator(FilterConfig.from_tuning(**config_kwargs), "euler", euler0=DEFAULT_EULER0,
                             b0=(parameters.get("b0_x", 0.0), 0.0, 0.0))
    for k in range(n):
        t = k * DT
        inst.set(gyro_x=gyro[k, 0], gyro_y=gyro[k, 1], gyro_z=gyro[k, 2],
                 meas_phi=meas[k, 0], meas_theta=meas[k, 1], meas_psi=meas[k, 2])
        out = core.update(Sample(tuple(gyro[k]), tuple(meas[k])), t)
        assert inst.reals(_OUTPUTS) == _values(out), f"sample {k}"
        inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=DT)
        core.propagate(DT, t)
    assert inst.integers(_COUNTERS) == [1, 1, 0]


def test_outputs_after_initialisation_are_the_initial_estimate_updated_with_the_inputs(make_instance):
    """Feedthrough at t_0: a get after exitInitializationMode shows x(t_0|t_0) for the inputs present then."""
    from fmus.estimator.measurements import DEFAULT_M_REF

    inst = make_instance()
    y0 = (DEFAULT_EULER0[0] + 0.01, DEFAULT_EULER0[1] - 0.02, DEFAULT_EULER0[2] + 0.03)
    inst.initialize(meas_phi=y0[0], meas_theta=y0[1], meas_psi=y0[2])
    core = AttitudeEstimator(FilterConfig.from_tuning(), "euler", euler0=DEFAULT_EULER0,
                             vectors=None)
    out = core.update(Sample((0.0, 0.0, 0.0), y0, (0.0, 0.0, -1.0), DEFAULT_M_REF))
    assert inst.reals(_OUTPUTS) == _values(out)
    assert inst.reals(["res_phi"])[0] != 0.0  # an update was made (the residual of the initial estimate)


def test_setting_the_inputs_again_restarts_from_the_same_prior(make_instance):
    """Inputs set twice at one time (read in between): the outputs are those of the second set alone,
    and the step from there is the step of an instance that saw only the second set."""
    gyro, meas = _inputs(8, 30)
    a, b = make_instance(), make_instance()
    a.initialize(variant="FKEqb")
    b.initialize(variant="FKEqb")
    for k in range(6):
        good = dict(gyro_x=gyro[k, 0], gyro_y=gyro[k, 1], gyro_z=gyro[k, 2],
                    meas_phi=meas[k, 0], meas_theta=meas[k, 1], meas_psi=meas[k, 2])
        a.set(**{n: v + 0.1 for n, v in good.items()})
        first = a.reals(_OUTPUTS)
        a.set(meas_theta=math.nan)  # a skipped update in between: its count must not stay
        assert a.integers(["update_skipped"]) == [1]
        a.set(**good)
        b.set(**good)
        assert a.reals(_OUTPUTS) == b.reals(_OUTPUTS) != first, f"sample {k}"
        assert a.integers(_COUNTERS) == b.integers(_COUNTERS)
        for inst in (a, b):
            inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)


def test_dostep_makes_the_update_when_no_output_was_read(make_instance):
    """doStep(t, h) with no get since the set: the update of t is made before the propagation."""
    gyro, meas = _inputs(9, 30)
    a, b = make_instance(), make_instance()
    a.initialize()
    b.initialize()
    for k in range(20):
        good = dict(gyro_x=gyro[k, 0], gyro_y=gyro[k, 1], gyro_z=gyro[k, 2],
                    meas_phi=meas[k, 0], meas_theta=meas[k, 1], meas_psi=meas[k, 2])
        a.set(**good)
        b.set(**good)
        got = b.reals(_OUTPUTS) if k % 2 else None
        if got is not None:
            assert a.reals(_OUTPUTS) == got
        for inst in (a, b):
            inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
    assert a.reals(_OUTPUTS) == b.reals(_OUTPUTS)


def test_nan_measurement_skips_the_update_and_is_counted(harness, make_instance):
    inst = make_instance()
    inst.initialize()
    phi0, theta0, psi0 = DEFAULT_EULER0
    before = len(harness.messages)
    inst.set(meas_phi=phi0, meas_theta=math.nan, meas_psi=psi0)
    assert inst.integers(_COUNTERS) == [1, 0, 1]
    assert inst.reals(["res_phi", "res_theta", "res_psi"]) == [0.0, 0.0, 0.0]
    inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=DT)
    warnings = [m for m in harness.messages[before:] if "update skipped" in m]
    assert len(warnings) == 1, "one warning per skipped sample, however often it is read"
    inst.set(meas_theta=theta0)
    assert inst.integers(_COUNTERS) == [1, 0, 0]


def test_model_description_declares_the_feedthrough(harness):
    """Every output lists the inputs it depends on: gyro for held_gyro_samples, all twelve for the rest."""
    md = harness.md
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    assert len(inputs) == 12
    deps = {o.variable.name: {d.name for d in o.dependencies} for o in md.outputs}
    assert deps.pop("held_gyro_samples") == {"gyro_x", "gyro_y", "gyro_z"}
    assert len(deps) == 28 and all(d == inputs for d in deps.values()), deps


# -- the recorded runs of the old timing (doStep, then read), made on main before the change ------------
_REFERENCES = ["ch6_fkeq", "ch6_fkeqb", "ch6_vectors", "ch6_accmag", "broad01"]


def read_reference(name: str):
    """``(parameters, step, columns)`` of ``tests/data/estimator_reference_<name>.csv.gz``.

    Made before the feedthrough change (main at 19c9b2d): the chapter-6 runs by ``airbearing simulate``
    (FKEq; ``chapter6_fkeqb.toml``; that with ``--set estimator.measurement=vectors``,
    ``mag_mode=heading``, ``tuning=gated``; FKEq with ``measurement=accmag``), the first 300 rows;
    BROAD trial 01 by ``airbearing bench --record-all`` (the bench defaults), the first 400. Each row
    holds the estimator's inputs at ``t_k`` (the plant's outputs, or the recording's samples) and the
    estimator's outputs after its ``doStep(t_k)`` under the old timing: ``x(t_k|t_k)``. The floats
    are written with 17 significant digits (exact).
    """
    import csv
    import gzip
    import json
    from pathlib import Path

    path = Path(__file__).parent / "data" / f"estimator_reference_{name}.csv.gz"
    with gzip.open(path, "rt") as fh:
        meta = json.loads(fh.readline()[2:])
        rows = list(csv.reader(fh))
    head, body = rows[0], np.array(rows[1:], dtype=float)
    return meta["parameters"], meta["step"], {h: body[:, i] for i, h in enumerate(head)}


#: the names of the reference's columns the core loop gives, in its order
_LOOP_REALS = _OUTPUTS + ["res_acc_x", "res_acc_y", "res_acc_z", "res_mag_x", "res_mag_y", "res_mag_z", "res_heading"]


def core_loop_outputs(name: str) -> tuple[list, list]:
    """The core's public loop (update, read, propagate) over a reference's inputs, on this machine:
    per sample the floats of :data:`_LOOP_REALS` and the three counters."""
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts

    parameters, h, cols = read_reference(name)
    est = estimator_from_parameters({**parameter_starts(), **parameters})
    nan3 = (math.nan,) * 3
    reals, counters = [], []
    for k in range(len(cols["time"])):
        row = {c: float(v[k]) for c, v in cols.items()}
        s = Sample(tuple(row[f"gyro_{a}"] for a in "xyz"),
                   tuple(row[f"meas_{a}"] for a in ("phi", "theta", "psi")) if parameters.get(
                       "measurement", "euler") == "euler" else nan3,
                   tuple(row[f"acc_{a}"] for a in "xyz"), tuple(row[f"mag_{a}"] for a in "xyz"))
        out = est.update(s, row["time"])
        reals.append([*out.q, *out.euler, *out.w_hat, *out.b, *out.sigma, *out.residual, *out.vector_residual,
                      out.heading_residual])
        counters.append([out.skipped_updates, out.held_gyro_samples, 0 if out.update_made else 1])
        est.propagate(h, row["time"])
    return reals, counters


@pytest.mark.parametrize("name", _REFERENCES)
def test_feedthrough_fmu_is_the_core_loop_bit_for_bit(make_instance, name):
    """Inputs of t_k set, outputs read (x(t_k|t_k)), doStep: every output equals the core loop's on
    the same machine, bit for bit (and the core loop is the old run's: the next test).

    Some samples are read twice with other inputs first (the prior is kept), some not read before the
    step (the step makes the update)."""
    parameters, h, cols = read_reference(name)
    loop_reals, loop_counters = core_loop_outputs(name)
    inputs = [n for n in ("gyro_x", "gyro_y", "gyro_z", "meas_phi", "meas_theta", "meas_psi", "acc_x", "acc_y",
                          "acc_z", "mag_x", "mag_y", "mag_z") if np.isfinite(cols[n]).all()]
    inst = make_instance()
    inst.initialize(**parameters)
    reals = [n for n in _OUTPUTS + ["res_acc_x", "res_acc_y", "res_acc_z", "res_mag_x", "res_mag_y", "res_mag_z",
                                    "res_heading"]]
    vr_in = [inst.vr[n] for n in inputs]
    n = len(cols["time"])
    for k in range(n):
        t = float(cols["time"][k])
        if k % 7 == 3:
            inst.fmu.setReal(vr_in, [float(cols[c][k]) * 1.01 for c in inputs])
            inst.reals(reals)
        inst.fmu.setReal(vr_in, [float(cols[c][k]) for c in inputs])
        if k % 5 != 2:
            got = inst.reals(reals)
            want = loop_reals[k]
            assert got == want, f"{name}: t = {t}: " + ", ".join(
                f"{c} {g!r} != {w!r}" for c, g, w in zip(reals, got, want) if g != w)
            assert inst.integers(_COUNTERS) == loop_counters[k] == [int(cols[c][k]) for c in _COUNTERS]
        inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


@pytest.mark.parametrize("name", _REFERENCES)
def test_core_loop_reproduces_the_old_timing(name):
    """The core's public loop over the same inputs: the old run's estimate, its counters exactly and its
    floats to rounding (rtol 1e-12, atol 1e-15).

    The references were recorded on another machine: the 7x7 and 4x4 products go through OpenBLAS,
    whose kernels (chosen for the CPU) round differently, so bit for bit holds on one machine only
    (the test above). Measured on an AMD EPYC against the recording machine: FKEq and BROAD 01
    bit-identical; FKEqb, vectors, accmag differ in 192-1489 of their values, by at most 1.2e-22
    absolute on a bias of 7e-8 rad/s (1.8e-15 relative) and 4.4e-16 on a residual; a change of the
    timing shows at 1e-6 and more."""
    _, _, cols = read_reference(name)
    loop_reals, loop_counters = core_loop_outputs(name)
    want = np.column_stack([cols[c] for c in _LOOP_REALS])
    np.testing.assert_allclose(np.array(loop_reals), want, rtol=1e-12, atol=1e-15, err_msg=name)
    assert loop_counters == np.column_stack([cols[c] for c in _COUNTERS]).astype(int).tolist()


@pytest.mark.parametrize("variant", ["FKEq", "MEKF"])
def test_accmag_measurement_through_the_fmu(make_instance, variant):
    """Noise-free accelerometer and magnetometer at a fixed attitude: the estimate goes there."""
    from fmus.attitude import euler123_to_dcm
    from fmus.estimator.measurements import DEFAULT_M_REF

    true = np.array(DEFAULT_EULER0) + np.radians([2.0, -1.0, 3.0])
    C = euler123_to_dcm(true)
    f, m = C @ np.array([0.0, 0.0, -1.0]), C @ np.array(DEFAULT_M_REF)
    inst = make_instance()
    inst.initialize(measurement="accmag", variant=variant)
    inst.set(acc_x=f[0], acc_y=f[1], acc_z=f[2], mag_x=m[0], mag_y=m[1], mag_z=m[2])
    for k in range(40):
        inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
    np.testing.assert_allclose(inst.reals(["phi_hat", "theta_hat", "psi_hat"]), true, rtol=0, atol=1e-4)


@pytest.mark.parametrize("parameter, value", [
    ("variant", "FKEx"),
    ("measurement", "radar"),
    ("mag_mode", "tilt"),
    ("tuning", "best"),
    ("q_noise", "both"),
    ("P0_sigma_2", -0.01),
    ("Q_sigma_5", -1e-6),
    ("R_sigma_1", -1e-3),
    ("S_g_22", math.nan),
    ("bias_model", "drift"),
    ("bias_tau", -1.0),
    ("rest_rate", -0.1),
    ("heading_decoupled", 2),
    ("gyro_scale_sigma", -0.01),
    ("mag_dev_weight", -1.0),  # a vectors-only weight, refused in the default euler mode too
])
def test_bad_parameter_fails_initialisation_naming_it(harness, make_instance, parameter, value):
    from fmpy.fmi1 import FMICallException

    inst = make_instance()
    inst.failed = True
    before, errors_before = len(harness.messages), len(harness.errors)
    with pytest.raises(FMICallException, match=r"fmi2ExitInitializationMode failed"):
        inst.initialize(**{parameter: value})
    messages = harness.messages[before:]
    assert any(f"initialisation failed: parameter {parameter} = " in m for m in messages), messages
    # one error line for the host: the runtime does not repeat what the slave logged (it did: the same text twice)
    errors = harness.errors[errors_before:]
    assert len(errors) == 1 and f"parameter {parameter} = " in errors[0], errors
    # the process goes on: a fresh instance initialises and steps
    good = make_instance()
    good.initialize()
    good.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=DT)


def test_fmu_state_restores_the_outputs_of_its_time(make_instance):
    """A state saved after a get at t_k (outputs made) and one saved right after a set (outputs out of
    date): restored later, each gives the outputs of t_k, bit for bit."""
    gyro, meas = _inputs(10, 30)
    inst = make_instance()
    inst.initialize(variant="FKEqb")

    def set_k(k):
        inst.set(gyro_x=gyro[k, 0], gyro_y=gyro[k, 1], gyro_z=gyro[k, 2],
                 meas_phi=meas[k, 0], meas_theta=meas[k, 1], meas_psi=meas[k, 2])

    for k in range(5):
        set_k(k)
        inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
    set_k(5)
    stale = inst.fmu.getFMUstate()
    at_5 = inst.reals(_OUTPUTS)
    made = inst.fmu.getFMUstate()
    for k in range(5, 12):
        set_k(k)
        inst.reals(_OUTPUTS)
        inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
    assert inst.reals(_OUTPUTS) != at_5
    for state in (made, stale):
        inst.fmu.setFMUstate(state)
        assert inst.reals(_OUTPUTS) == at_5
    for state in (made, stale):
        inst.fmu.freeFMUstate(state)
