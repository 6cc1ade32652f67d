"""The FMU runtime (fmus/runtime) in a Python host: errors, FMU state, reset, several FMUs.

The probe slave ``tests/fmus_for_tests/rt_probe.py`` is built with our runtime; the
project's FMUs come from the session build (``built_fmus``, also our runtime). fmpy is the
host; its logger callback is replaced by one that records the messages.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.integration

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,  # noqa: E402
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2LastSuccessfulTime, fmi2Terminated)

FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL = range(5)
_HERE = Path(__file__).parent


class Recorder:
    """fmi2CallbackFunctions whose logger appends (status, category, message) to ``messages``."""

    def __init__(self) -> None:
        self.messages: list[tuple[int, str, str]] = []
        libc = ctypes.CDLL(None)

        def log(env, instance, status, category, message):
            self.messages.append((status, (category or b"").decode(), (message or b"").decode()))

        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(libc.calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(libc.free)

    def text(self) -> str:
        return "\n".join(m for _, _, m in self.messages)


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory) -> Path:
    from fmus.runtime import build_script_fmu

    return build_script_fmu(_HERE / "fmus_for_tests" / "rt_probe.py", tmp_path_factory.mktemp("probe"))


def open_fmu(fmu: Path, tmp_path: Path, name: str = "probe"):
    md = read_model_description(str(fmu))
    unzip = extract(str(fmu), unzipdir=str(tmp_path / name))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return slave, vr


def start(slave, vr, recorder, fail="none", fail_at=0.0):
    slave.instantiate(callbacks=recorder.callbacks, loggingOn=True)
    slave.setReal([vr["fail_at"]], [fail_at])
    slave.setString([vr["fail"]], [fail])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()


def status_of(call, *args) -> int:
    try:
        call(*args)
    except FMICallException as exc:
        return exc.status
    return FMI2_OK


def test_probe_runs_and_passes_values(probe_fmu, tmp_path):
    slave, vr = open_fmu(probe_fmu, tmp_path)
    rec = Recorder()
    start(slave, vr, rec)
    assert list(slave.getReal(list(range(20)))) == [float(i) for i in range(20)]
    slave.setReal([vr["u3"]], [2.5])
    assert list(slave.getReal([vr["u3"], vr["y5"]])) == [2.5, 5.0]
    slave.doStep(0.0, 0.25)
    assert slave.getRealStatus(fmi2LastSuccessfulTime) == 0.25
    assert slave.getString([vr["fail"]]) == [b"none"]
    slave.terminate()
    slave.freeInstance()


@pytest.mark.parametrize("where", ["do_step", "get_real", "set_real"])
def test_exception_returns_fmi2error_with_the_message(probe_fmu, tmp_path, where):
    """A Python exception gives fmi2Error (not fmi2Fatal) with the message in the host's log;
    afterwards stepping and setting are refused with fmi2Error, reading still works, and
    fmi2Reset brings the instance back (FMI 2.0, section 2.1.3)."""
    slave, vr = open_fmu(probe_fmu, tmp_path)
    rec = Recorder()
    start(slave, vr, rec, fail=where, fail_at=0.5)
    slave.doStep(0.0, 0.5)  # fine: time was 0
    calls = {"do_step": (slave.doStep, 0.5, 0.5), "get_real": (slave.getReal, list(range(20))),
             "set_real": (slave.setReal, [vr["u0"]], [1.0])}
    assert status_of(*calls[where]) == FMI2_ERROR
    fn = {"do_step": "fmi2DoStep", "get_real": "fmi2GetReal", "set_real": "fmi2SetReal"}[where]
    errors = [m for s, _, m in rec.messages if s == FMI2_ERROR]
    assert f"probe: {fn} failed: RuntimeError: probe failure in {where}" in errors, rec.text()
    assert "probe about to fail in " + where in rec.text()  # the slave's own log message came first
    # the standard's error state: no stepping or setting, reading is allowed
    rec.messages.clear()
    assert status_of(slave.doStep, 0.5, 0.5) == FMI2_ERROR
    assert "fmi2DoStep is not allowed after an error: call fmi2SetFMUstate, fmi2Reset or fmi2FreeInstance" \
        in rec.text()
    assert status_of(slave.setReal, [vr["u0"]], [1.0]) == FMI2_ERROR
    if where != "get_real":  # reading is allowed (the probe's get_real itself still fails otherwise)
        assert list(slave.getReal([vr["y1"]])) == [1.0]
    # fmi2Reset: a new slave object, initialisation works again
    slave.reset()
    assert list(slave.getReal([vr["fail_at"]])) == [0.0]  # a new slave object: start values again
    slave.setString([vr["fail"]], ["none"])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 0.5)
    slave.doStep(0.5, 0.5)
    assert slave.getRealStatus(fmi2LastSuccessfulTime) == 1.0
    slave.terminate()
    slave.freeInstance()


def test_after_an_error_a_saved_state_restores_the_instance(probe_fmu, tmp_path):
    slave, vr = open_fmu(probe_fmu, tmp_path)
    rec = Recorder()
    start(slave, vr, rec, fail="do_step", fail_at=1.0)
    slave.doStep(0.0, 0.5)
    saved = slave.getFMUstate()
    slave.doStep(0.5, 0.5)
    assert status_of(slave.doStep, 1.0, 0.5) == FMI2_ERROR
    slave.setFMUstate(saved)  # back to t = 0.5, stepping allowed again
    assert list(slave.getReal([vr["time"]])) == [0.5]
    slave.doStep(0.5, 0.25)
    assert list(slave.getReal([vr["time"]])) == [0.75]
    slave.freeFMUstate(saved)
    slave.terminate()
    slave.freeInstance()


def test_exception_in_serialisation_is_fmi2error_and_the_instance_survives(probe_fmu, tmp_path):
    slave, vr = open_fmu(probe_fmu, tmp_path)
    rec = Recorder()
    start(slave, vr, rec, fail="to_bytes")
    state = slave.getFMUstate()
    assert status_of(slave.serializeFMUstate, state) == FMI2_ERROR
    assert "RuntimeError: probe failure in to_bytes" in rec.text()
    slave.freeFMUstate(state)
    slave.reset()
    slave.freeInstance()


def test_exception_at_initialisation_is_fmi2error(probe_fmu, tmp_path):
    slave, vr = open_fmu(probe_fmu, tmp_path)
    rec = Recorder()
    slave.instantiate(callbacks=rec.callbacks, loggingOn=False)
    slave.setString([vr["fail"]], ["exit_initialization_mode"])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    assert status_of(slave.exitInitializationMode) == FMI2_ERROR
    # with logging off, errors still reach the host (and the warning does not)
    assert [s for s, _, _ in rec.messages] == [FMI2_ERROR]
    assert "exit_initialization_mode" in rec.text()
    slave.freeInstance()


def test_state_serialises_into_a_fresh_instance(probe_fmu, tmp_path):
    slave, vr = open_fmu(probe_fmu, tmp_path, "a")
    rec = Recorder()
    start(slave, vr, rec)
    slave.setReal([vr["u7"]], [3.25])
    slave.doStep(0.0, 0.125)
    blob = slave.serializeFMUstate(slave.getFMUstate())
    other, _ = open_fmu(probe_fmu, tmp_path, "b")
    start(other, vr, Recorder())
    other.setFMUstate(other.deSerializeFMUstate(blob))
    assert list(other.getReal([vr["u7"], vr["time"]])) == [3.25, 0.125]
    for s in (slave, other):
        s.terminate()
        s.freeInstance()


def test_discard_sets_the_terminated_status(tmp_path):
    from fmus.runtime import build_script_fmu

    fmu = build_script_fmu(_HERE / "fmus_for_tests" / "ot_faulty.py", tmp_path / "faulty")
    slave, vr = open_fmu(fmu, tmp_path, "faulty")
    rec = Recorder()
    slave.instantiate(callbacks=rec.callbacks, loggingOn=True)
    slave.setString([vr["mode"]], ["discard"])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 0.5)
    slave.doStep(0.5, 0.5)
    assert status_of(slave.doStep, 1.0, 0.5) == FMI2_DISCARD
    assert slave.getBooleanStatus(fmi2Terminated) is True or slave.getBooleanStatus(fmi2Terminated) == 1
    assert slave.getRealStatus(fmi2LastSuccessfulTime) == 1.0
    assert "tank empty" in rec.text()
    slave.terminate()  # allowed after fmi2Discard
    slave.freeInstance()


def test_our_fmus_and_a_stock_pythonfmu_fmu_in_one_process(built_fmus, tmp_path):
    """Two of our FMUs (two plant instances and the controller) and a stock pythonfmu FMU in
    one process share the host's interpreter; the two plant instances agree bit for bit; the
    plant's reset gives the same run again."""
    from pythonfmu.builder import FmuBuilder

    stock = Path(FmuBuilder.build_FMU(_HERE / "fmus_for_tests" / "ot_gain.py", dest=tmp_path / "stock",
                                      project_files=[]))
    gain, gvr = open_fmu(stock, tmp_path, "gain")
    gain.instantiate()
    gain.setupExperiment(startTime=0.0)
    gain.enterInitializationMode()
    gain.exitInitializationMode()

    plants = [open_fmu(built_fmus["plant"], tmp_path, f"plant{i}") for i in range(2)]
    controller, cvr = open_fmu(built_fmus["controller"], tmp_path, "controller")
    pvr = plants[0][1]
    q = [pvr[f"q_{k}"] for k in range(1, 5)] + [pvr["w_x"], pvr["w_y"], pvr["w_z"]]
    for p, _ in plants:
        p.instantiate()
    controller.instantiate()

    def run(steps=40):
        for p, _ in plants:
            p.setupExperiment(startTime=0.0)
            p.enterInitializationMode()
            p.exitInitializationMode()
        controller.setupExperiment(startTime=0.0)
        controller.enterInitializationMode()
        controller.exitInitializationMode()
        rows = []
        for k in range(steps):
            att = plants[0][0].getReal([pvr["phi"], pvr["theta"], pvr["psi"], pvr["w_x"], pvr["w_y"], pvr["w_z"]])
            controller.setReal([cvr[n] for n in ("phi", "theta", "psi", "w_x", "w_y", "w_z")], list(att))
            u = controller.getReal([cvr["u_x"], cvr["u_y"], cvr["u_z"]])
            for p, _ in plants:
                p.setReal([pvr["u_x"], pvr["u_y"], pvr["u_z"]], list(u))
                p.doStep(k * 0.05, 0.05)
            controller.doStep(k * 0.05, 0.05)
            gain.doStep(k * 0.05, 0.05)
            a, b = (np.array(p.getReal(q)) for p, _ in plants)
            assert np.array_equal(a, b), f"the two plant instances differ at step {k}"
            rows.append(a)
        return np.array(rows)

    first = run()
    for p, _ in plants:
        p.reset()
    controller.reset()
    second = run()
    assert np.array_equal(first, second), "a run after fmi2Reset differs from the first"
    assert abs(first[-1, 4] - first[0, 4]) > 0  # the loop moved the plant
    for s in (*[p for p, _ in plants], controller, gain):
        s.terminate()
        s.fmi2FreeInstance(s.component)


def test_calls_fmi_does_not_allow_are_refused_and_the_instance_goes_on(built_fmus, tmp_path):
    """FMI 2.0's state machine and variable rules (sections 2.2.7, 4.2.4), on the controller: a step before
    initialisation or after fmi2Terminate, a step of 0 or NaN seconds, an output set, a fixed parameter set in
    step mode (it was read back but not used) and a value reference of no variable are each fmi2Error with a
    line naming the call and the fix; none puts the instance in the error state, and the refused parameter
    keeps the value the law was built with."""
    recorder = Recorder()
    slave, vr = open_fmu(built_fmus["controller"], tmp_path, "c")
    slave.instantiate(callbacks=recorder.callbacks, loggingOn=True)

    def refused(call, *args, says: str) -> None:
        recorder.messages.clear()
        assert status_of(call, *args) == FMI2_ERROR
        errors = [m for s, _, m in recorder.messages if s == FMI2_ERROR]
        assert len(errors) == 1 and says in errors[0], recorder.messages
        assert "Traceback" not in recorder.text()

    refused(slave.doStep, 0.0, 0.05, says="c: fmi2DoStep is not allowed in the instantiated state: call "
                                          "fmi2EnterInitializationMode and fmi2ExitInitializationMode first")
    refused(slave.exitInitializationMode, says="fmi2ExitInitializationMode is not allowed in the instantiated "
                                               "state: call fmi2EnterInitializationMode first")
    refused(slave.setReal, [vr["u_x"]], [1.0], says="c: fmi2SetReal: u_x is an output of BangBangController; "
                                                    "it cannot be set")
    slave.setReal([vr["k_db"]], [0.02])  # a parameter before initialisation: allowed
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    refused(slave.setupExperiment, 0.0, says="fmi2SetupExperiment is not allowed in initialization mode")
    slave.exitInitializationMode()
    refused(slave.enterInitializationMode, says="fmi2EnterInitializationMode is not allowed in step mode")
    refused(slave.setReal, [vr["k_db"]], [10.0],
            says="c: fmi2SetReal: k_db is a fixed parameter of BangBangController: set it before "
                 "fmi2ExitInitializationMode (after fmi2Reset to change it for a new run)")
    refused(slave.setString, [vr["law"]], ["pwm_pd"], says="fmi2SetString: law is a fixed parameter")
    refused(slave.getReal, [9999], says="c: fmi2GetReal: value reference 9999 is not a variable of BangBangController")
    refused(slave.doStep, 0.0, 0.0, says="fmi2DoStep: communicationStepSize 0 at currentCommunicationPoint 0: "
                                         "the step must be a finite number of seconds > 0")
    refused(slave.doStep, 0.0, float("nan"), says="communicationStepSize nan")
    assert slave.getReal([vr["k_db"]]) == [0.02] and slave.getString([vr["law"]]) == [b"bang_bang"]
    slave.setReal([vr["phi"]], [-0.1])  # an input in step mode: allowed
    slave.doStep(0.0, 0.05)  # the instance goes on: none of the refusals was an error state
    assert slave.getReal([vr["u_x"]]) == [1.0]
    slave.terminate()
    refused(slave.doStep, 0.05, 0.05, says="fmi2DoStep is not allowed in the terminated state: the instance was "
                                           "terminated (fmi2Reset starts it again)")
    slave.reset()
    slave.setReal([vr["k_db"]], [0.5])  # after fmi2Reset a parameter can be set again
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    assert slave.getReal([vr["k_db"]]) == [0.5]
    slave.terminate()
    slave.freeInstance()


def test_failed_instances_are_not_kept_alive_by_our_runtime(built_fmus, tmp_path):
    """pythonfmu 0.7's binary releases references once too often after an exception, so the slaves keep one
    more of each failed instance (fmus/fmi_base.py); the project's runtime does not, and keeps none: 30
    instances refused at initialisation leave nothing behind."""
    import gc
    import sys

    def alive() -> int:  # (other tests in this process may hold instances of their own)
        gc.collect()
        return sum(type(o).__name__ == "BangBangController" for o in gc.get_objects())

    def kept() -> int:  # what the FMU's own copies of fmus/fmi_base.py keep for pythonfmu's double release
        return sum(len(m._RELEASED_BY_PYTHONFMU) for name, m in list(sys.modules.items())
                   if name.startswith("airbearing_controller_") and name.endswith(".fmi_base"))

    before, kept_before = alive(), kept()
    recorder = Recorder()
    for i in range(30):  # (fmpy's freeInstance unloads the library: a new FMU2Slave each time)
        slave, vr = open_fmu(built_fmus["controller"], tmp_path, f"c{i}")
        slave.instantiate(callbacks=recorder.callbacks, loggingOn=False)
        slave.setReal([vr["k_db"]], [-1.0])
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        assert status_of(slave.exitInitializationMode) == FMI2_ERROR
        slave.freeInstance()
    assert "parameter k_db = -1.0 is not allowed" in recorder.text()
    bases = [m for name, m in sys.modules.items()  # the FMU's own copy of fmus/fmi_base.py
             if name.startswith("airbearing_controller_") and name.endswith(".fmi_base")]
    assert bases, sorted(n for n in sys.modules if n.endswith("fmi_base"))
    assert kept() == kept_before
    assert alive() <= before


def test_a_state_of_another_fmu_is_refused(built_fmus, tmp_path):
    """The estimator's serialised state deserialised into the controller and set there is fmi2Error naming
    both FMUs (the state's magic is the runtime's, shared by every FMU built with it); the controller goes on."""
    recorder = Recorder()
    est, _ = open_fmu(built_fmus["estimator"], tmp_path, "e")
    ctl, vr = open_fmu(built_fmus["controller"], tmp_path, "c")
    for slave in (est, ctl):
        slave.instantiate(callbacks=recorder.callbacks, loggingOn=True)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
    state = est.getFMUstate()
    blob = est.serializeFMUstate(state)
    foreign = ctl.deSerializeFMUstate(blob)
    recorder.messages.clear()
    assert status_of(ctl.setFMUstate, foreign) == FMI2_ERROR
    assert ("c: fmi2SetFMUstate: the state is one of AttitudeEKF, not of BangBangController: set a state into the "
            "FMU that saved it") in recorder.text()
    ctl.doStep(0.0, 0.05)  # not the error state
    assert ctl.getReal([vr["u_x"]]) == [0.0]
    for slave in (est, ctl):
        slave.terminate()
        slave.freeInstance()


def test_a_wrong_resource_location_from_the_host_is_named_as_such(built_fmus, tmp_path):
    """A host that passes a resources folder that does not exist was told "the FMU is incomplete: rebuild it";
    the FMU is fine: the message now names the host's fmuResourceLocation."""
    recorder = Recorder()
    slave, _ = open_fmu(built_fmus["controller"], tmp_path, "c")
    md = read_model_description(str(built_fmus["controller"]))
    c = slave.fmi2Instantiate(b"c", 1, md.guid.encode(), b"file:///nonexistent/resources",
                              ctypes.byref(recorder.callbacks), 0, 1)
    assert not c
    assert ("BangBangController: fmuResourceLocation file:///nonexistent/resources names a folder that does not "
            "exist: the host must give the resources folder of the FMU's extracted archive") in recorder.text()
    assert "rebuild" not in recorder.text()
    slave.freeLibrary()


def test_a_failure_the_slave_logged_has_its_traceback_once(built_fmus, tmp_path):
    """With logging on, a refused parameter logged its traceback twice at logAll (once by the slave, once by
    the runtime); the slave's line and one traceback now."""
    recorder = Recorder()
    slave, vr = open_fmu(built_fmus["controller"], tmp_path, "c")
    slave.instantiate(callbacks=recorder.callbacks, loggingOn=True)
    slave.setReal([vr["k_db"]], [-1.0])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    assert status_of(slave.exitInitializationMode) == FMI2_ERROR
    text = recorder.text()
    assert text.count("parameter k_db = -1.0 is not allowed") >= 1
    assert text.count("Traceback (most recent call last)") == 1, text
    slave.freeInstance()


def test_a_state_saved_before_initialisation_takes_the_instance_back_to_that_phase(built_fmus, tmp_path):
    """A fixed parameter is refused in step mode; set the state saved in initialisation mode and it may be set
    again there (the setters are checked for the phase the instance is in, not the one they were first made in)."""
    recorder = Recorder()
    slave, vr = open_fmu(built_fmus["controller"], tmp_path, "c")
    slave.instantiate(callbacks=recorder.callbacks, loggingOn=True)
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.setReal([vr["k_db"]], [0.02])
    early = slave.getFMUstate()
    slave.exitInitializationMode()
    assert status_of(slave.setReal, [vr["k_db"]], [0.03]) == FMI2_ERROR
    slave.setFMUstate(early)
    slave.setReal([vr["k_db"]], [0.03])  # initialisation mode again: allowed
    slave.exitInitializationMode()
    assert slave.getReal([vr["k_db"]]) == [0.03]
    assert status_of(slave.setReal, [vr["k_db"]], [0.04]) == FMI2_ERROR
    slave.freeFMUstate(early)
    slave.terminate()
    slave.freeInstance()
