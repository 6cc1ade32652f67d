"""The slaves' fast value access gives what pythonfmu's own per-variable getters give.

fmi_base's ``get_real``/``get_integer`` build one getter per tuple of value references
(``ComponentSlave._value_getter``); the estimator's reads its core's outputs directly and
computes only the parts asked for. pythonfmu's ``Fmi2Slave.get_real`` reads the attributes
one by one (what a stock pythonfmu binary calls): both must agree bit for bit, in every
state of the life cycle and for any subset and order of the outputs.
"""

from __future__ import annotations

import math

import pytest
from pythonfmu import Fmi2Causality, Fmi2Slave, Integer, Real

from fmus.controller.slave import BangBangController
from fmus.estimator.slave import AttitudeEKF
from fmus.plant.slave import AirBearingPlant


def _refs(slave, kind, causality):
    return [vr for vr, v in slave.vars.items() if isinstance(v, kind) and v.causality == causality]


def _same(fast, slow):
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow):
        assert type(a) is type(b)
        assert a == b or (math.isnan(a) and math.isnan(b))


def _check_all(slave):
    for kind, fast, slow in ((Real, slave.get_real, lambda v: Fmi2Slave.get_real(slave, v)),
                             (Integer, slave.get_integer, lambda v: Fmi2Slave.get_integer(slave, v))):
        refs = _refs(slave, kind, Fmi2Causality.output)
        if not refs:
            continue
        for vrs in (refs, refs[::-1], refs[:1], refs[-3:], refs[::2]):
            _same(fast(vrs), slow(vrs))


def _set_inputs(slave, k):
    refs = _refs(slave, Real, Fmi2Causality.input)
    slave.set_real(refs, [0.01 * (k + 1) * ((i % 3) - 1) + (-1.0 if slave.vars[vr].name == "acc_z" else 0.0)
                          for i, vr in enumerate(refs)])


@pytest.mark.parametrize("cls", [AttitudeEKF, AirBearingPlant, BangBangController])
def test_fast_get_equals_pythonfmus_getters(cls):
    slave = cls(instance_name="fast")
    _check_all(slave)  # the start values
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    _check_all(slave)
    for k in range(5):
        _set_inputs(slave, k)
        _check_all(slave)
        _set_inputs(slave, k + 1)  # set again before the step: the estimate from the same prior
        # read one group through the attributes first (pythonfmu's path), then all through the fast one
        Fmi2Slave.get_real(slave, _refs(slave, Real, Fmi2Causality.output)[:2])
        _check_all(slave)
        assert slave.do_step(0.05 * k, 0.05)
        _check_all(slave)


def test_estimator_fast_get_computes_only_what_is_asked(monkeypatch):
    from fmus.estimator import core

    slave = AttitudeEKF(instance_name="lazy")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    _set_inputs(slave, 0)
    derived = []
    real = core.EstimatorOutputs.euler

    monkeypatch.setattr(core.EstimatorOutputs, "euler", property(lambda o: derived.append(1) or real.fget(o)))
    names = {v.name: vr for vr, v in slave.vars.items()}
    slave.get_real([names["q_hat_1"], names["w_hat_x"]])
    assert derived == []
    slave.get_real([names["psi_hat"]])
    assert derived == [1]


@pytest.mark.parametrize("variant, measurement, mag_mode", [("FKEq", "euler", "full"), ("FKEqb", "vectors", "full"),
                                                            ("MEKF", "vectors", "heading"), ("MEKF", "vectors", "full")])
def test_estimator_whole_parts_are_python_floats_without_a_cast(variant, measurement, mag_mode):
    """The outputs asked for as whole groups in their order (the bench's: the quaternion, the bias, the
    rate, the vector residuals, the heading residual) are handed over without a cast: every value is a
    Python float, and the same as pythonfmu's own getters give, before and after initialisation and
    after a step."""
    slave = AttitudeEKF(instance_name="parts")
    slave.variant, slave.measurement, slave.mag_mode = variant, measurement, mag_mode
    names = {v.name: vr for vr, v in slave.vars.items()}
    bench = [names[n] for n in [f"q_hat_{i}" for i in range(1, 5)] + [f"b_hat_{a}" for a in "xyz"]
             + [f"w_hat_{a}" for a in "xyz"] + [f"res_acc_{a}" for a in "xyz"] + [f"res_mag_{a}" for a in "xyz"]
             + ["res_heading"]]

    def check():
        fast = slave.get_real(bench)
        assert all(type(v) is float for v in fast)
        _same(fast, Fmi2Slave.get_real(slave, bench))

    check()
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    for k in range(3):
        _set_inputs(slave, k)
        check()
        assert slave.do_step(0.05 * k, 0.05)
        check()
