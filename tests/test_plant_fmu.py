"""The AirBearingPlant FMU through fmpy: interface, bit-for-bit agreement with the core,
several instances in one process, and failures that the host survives."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from fmus.plant.dynamics import AttitudePlant, RigidBody
from fmus.attitude import euler123_of_quaternion
from fmus.plant.sensors import SensorModel, SensorParameters
from fmus.plant.slave import DEFAULT_ANGLES0, DEFAULT_W0

pytestmark = pytest.mark.integration

DT = 0.05
AXES = ("x", "y", "z")
ANGLES = ("phi", "theta", "psi")
INPUTS = [f"u_{a}" for a in AXES] + [f"T_dist_{a}" for a in AXES]
OUTPUTS = ([f"q_{k}" for k in range(1, 5)] + list(ANGLES) + [f"w_{a}" for a in AXES] + [f"gyro_{a}" for a in AXES]
           + [f"meas_{n}" for n in ANGLES] + [f"acc_{a}" for a in AXES] + [f"mag_{a}" for a in AXES]
           + [f"torque_{a}" for a in AXES] + [f"valve_time_{a}" for a in AXES])

# INTERFACE.md's plant table: name -> unit (None: no unit, an Integer)
INTERFACE_PARAMETERS = {
    **{n: "kg.m2" for n in ("J_xx", "J_yy", "J_zz", "J_xy", "J_xz", "J_yz")}, "T_q": "N.m",
    "phi0": "rad", "theta0": "rad", "psi0": "rad", "w0_x": "rad/s", "w0_y": "rad/s", "w0_z": "rad/s",
    "nu_phi": "rad", "nu_theta": "rad", "nu_psi": "rad", "mu_x": "rad/s", "mu_y": "rad/s", "mu_z": "rad/s",
    "bias_x": "rad/s", "bias_y": "rad/s", "bias_z": "rad/s", "bias_walk": "rad/s/sqrt(s)", "seed": None,
}
RAW_SENSOR_PARAMETERS = {**{f"S_g_{i}{j}": "1" for i in range(1, 4) for j in range(1, 4)},
                         "acc_sigma": "g", "mag_sigma": "nT", "m_ref_n": "nT", "m_ref_e": "nT", "m_ref_d": "nT"}
OUTPUT_UNITS = {**{f"q_{k}": "1" for k in range(1, 5)}, **{n: "rad" for n in ANGLES},
                **{f"w_{a}": "rad/s" for a in AXES}, **{f"gyro_{a}": "rad/s" for a in AXES},
                **{f"meas_{n}": "rad" for n in ANGLES}, **{f"acc_{a}": "g" for a in AXES},
                **{f"mag_{a}": "nT" for a in AXES}, **{f"torque_{a}": "N.m" for a in AXES},
                **{f"valve_time_{a}": "s" for a in AXES}}
INPUT_UNITS = {**{f"u_{a}": "1" for a in AXES}, **{f"T_dist_{a}": "N.m" for a in AXES}}
# gas accounting (issue #20, docs/gas.md)
GAS_OUTPUT_UNITS = {**{f"gas_{a}": "kg" for a in AXES}, "gas_total": "kg", "tank_pressure": "Pa",
                    "valve_torque": "N.m"}
GAS_PARAMETERS = {"gas_p_supply": "Pa", "gas_T": "K", "gas_p_ambient": "Pa", "gas_arm": "m", "tank_model": None,
                  "tank_volume": "m3", "tank_p0": "Pa"}

S_G_DOC = (0.999998, 0.001119, -0.001261, -0.000909, 0.999999, 0.000079, 0.002063, 0.001298, 0.999996)


# -- a small host ------------------------------------------------------------------------------
class Extracted:
    """A plant FMU extracted once, with its model description."""

    def __init__(self, fmu: Path, where: Path) -> None:
        from fmpy import extract, read_model_description

        self.md = read_model_description(str(fmu))
        self.dir = extract(str(fmu), unzipdir=str(where))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}


class Host:
    """One FMU instance driven through fmpy's low-level API, logging into a list."""

    def __init__(self, fmu: Extracted, name: str, parameters: dict | None = None) -> None:
        from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

        self.fmu = fmu
        self.messages: list[str] = []

        def logger(env, instance, status, category, message):
            self.messages.append(message.decode(errors="replace"))

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = callbacks  # keep the C callbacks alive as long as the instance
        self.slave = FMU2Slave(guid=fmu.md.guid, unzipDirectory=fmu.dir,
                               modelIdentifier=fmu.md.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate(callbacks=callbacks, loggingOn=True)
        self.slave.setupExperiment(startTime=0.0)
        for key, value in (parameters or {}).items():
            if fmu.types[key] == "Integer":
                self.slave.setInteger([fmu.vr[key]], [int(value)])
            else:
                self.slave.setReal([fmu.vr[key]], [float(value)])
        self.slave.enterInitializationMode()

    def initialize(self) -> None:
        self.slave.exitInitializationMode()

    def set(self, names, values) -> None:
        self.slave.setReal([self.fmu.vr[n] for n in names], [float(v) for v in values])

    def get(self, names) -> list[float]:
        return self.slave.getReal([self.fmu.vr[n] for n in names])

    def step(self, k: int) -> None:
        self.slave.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)

    def free(self) -> None:
        self.slave.freeInstance()


@pytest.fixture(scope="module")
def plant(plant_fmu, tmp_path_factory) -> Extracted:
    return Extracted(plant_fmu, tmp_path_factory.mktemp("plant_unzipped"))


def run_fmu(fmu: Extracted, name: str, parameters: dict, inputs: np.ndarray) -> np.ndarray:
    """Outputs at t_0 .. t_n (rows) of an FMU run under ``inputs[k]`` held over step k."""
    host = Host(fmu, name, parameters)
    host.initialize()
    rows = [host.get(OUTPUTS)]
    for k, row in enumerate(inputs):
        host.set(INPUTS, row)
        host.step(k)
        rows.append(host.get(OUTPUTS))
    host.slave.terminate()
    host.free()
    return np.array(rows)


def run_plain(parameters: dict, inputs: np.ndarray) -> np.ndarray:
    """The same run with the plain core, composed as the slave composes it."""
    p = dict(J_xx=2.21, J_yy=1.91, J_zz=2.17, J_xy=0.0, J_xz=0.0, J_yz=0.0, T_q=0.0445,
             phi0=DEFAULT_ANGLES0[0], theta0=DEFAULT_ANGLES0[1], psi0=DEFAULT_ANGLES0[2],
             w0_x=DEFAULT_W0[0], w0_y=DEFAULT_W0[1], w0_z=DEFAULT_W0[2], bias_x=0.0, bias_y=0.0, bias_z=0.0,
             bias_walk=0.0, seed=0, **{f"S_g_{i}{j}": float(i == j) for i in range(1, 4) for j in range(1, 4)})
    p.update(parameters)
    sensor_defaults = SensorParameters()
    body = RigidBody.from_parameters(p["J_xx"], p["J_yy"], p["J_zz"], p["J_xy"], p["J_xz"], p["J_yz"], p["T_q"])
    sensors = SensorModel(SensorParameters(
        nu=tuple(p.get(f"nu_{n}", v) for n, v in zip(ANGLES, sensor_defaults.nu)),
        mu=tuple(p.get(f"mu_{a}", v) for a, v in zip(AXES, sensor_defaults.mu)),
        bias=(p["bias_x"], p["bias_y"], p["bias_z"]), bias_walk=p["bias_walk"],
        S_g=tuple(p[f"S_g_{i}{j}"] for i in range(1, 4) for j in range(1, 4)),
        acc_sigma=p.get("acc_sigma", sensor_defaults.acc_sigma), mag_sigma=p.get("mag_sigma", sensor_defaults.mag_sigma),
        m_ref=tuple(p.get(f"m_ref_{c}", v) for c, v in zip("ned", sensor_defaults.m_ref))), p["seed"])
    model = AttitudePlant(body, (p["phi0"], p["theta0"], p["psi0"]), (p["w0_x"], p["w0_y"], p["w0_z"]))

    def outputs(dt):
        s = model.state
        r = sensors.read(s, dt)
        return [*s[:4], *euler123_of_quaternion(*s[:4]), *s[4:], *r.gyro, *r.meas_euler, *r.acc, *r.mag,
                *model.torque_avg, *model.valve_time]

    rows = [outputs(0.0)]
    for row in inputs:
        model.step(row[:3], row[3:], DT)
        rows.append(outputs(DT))
    return np.array(rows)


def random_inputs(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.choice([-1.0, 0.0, 1.0], (n, 3))
    fractional = rng.random((n, 3)) < 0.3
    u[fractional] = rng.uniform(-1.0, 1.0, fractional.sum())
    dist = rng.uniform(-1e-3, 1e-3, (n, 3))
    return np.hstack([u, dist])


NON_DEFAULT = dict(J_xx=2.0, J_yy=1.7, J_zz=2.4, J_xy=0.04, J_xz=-0.02, J_yz=0.03, T_q=0.05,
                   phi0=0.3, theta0=-0.4, psi0=2.5, w0_x=0.05, w0_y=-0.02, w0_z=0.1, bias_x=1e-3, bias_y=-2e-3,
                   bias_z=5e-4, bias_walk=1e-4, seed=17, nu_psi=1e-3, mu_y=2e-3, acc_sigma=1e-3, mag_sigma=5.0,
                   m_ref_n=20000.0, m_ref_e=-1000.0, m_ref_d=-15000.0,
                   **{f"S_g_{i}{j}": S_G_DOC[3 * (i - 1) + (j - 1)] for i in range(1, 4) for j in range(1, 4)})


# -- the model description -----------------------------------------------------------------------
def test_plant_fmu_validates(plant_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(plant_fmu)) == []


def test_variables_causalities_and_units_are_the_interface(plant):
    variables = {v.name: v for v in plant.md.modelVariables}
    expected = {**{n: ("input", u) for n, u in INPUT_UNITS.items()},
                **{n: ("output", u) for n, u in {**OUTPUT_UNITS, **GAS_OUTPUT_UNITS}.items()},
                **{n: ("parameter", u) for n, u in {**INTERFACE_PARAMETERS, **RAW_SENSOR_PARAMETERS,
                                                   **GAS_PARAMETERS}.items()}}
    assert set(variables) == set(expected)
    for name, (causality, unit) in expected.items():
        v = variables[name]
        assert (v.causality, v.unit) == (causality, unit), name
        assert v.description, name
    assert variables["seed"].type == "Integer" and variables["tank_model"].type == "Integer"
    for name in RAW_SENSOR_PARAMETERS:
        assert name.split("_")[0] in plant.md.description  # named in the FMU's description
    assert [float(variables[f"T_dist_{a}"].start) for a in AXES] == [0.0] * 3


def test_parameter_start_values_are_the_chapter_6_scenario(plant):
    start = {v.name: v.start for v in plant.md.modelVariables}
    assert [float(start[n]) for n in ("J_xx", "J_yy", "J_zz", "J_xy", "J_xz", "J_yz")] == [2.21, 1.91, 2.17, 0, 0, 0]
    assert float(start["T_q"]) == 0.0445
    assert_deg = lambda names, degs: np.testing.assert_allclose([float(start[n]) for n in names],
                                                               np.radians(degs), rtol=1e-15)
    assert_deg(("phi0", "theta0", "psi0"), (-50.0, 28.0, 40.0))
    assert_deg(("w0_x", "w0_y", "w0_z"), (-3.0, 1.5, 5.0))
    assert_deg(("nu_phi", "nu_theta", "nu_psi"), (0.046, 0.046, 0.013))
    assert_deg(("mu_x", "mu_y", "mu_z"), (0.322, 0.322, 0.322))


# -- behaviour -------------------------------------------------------------------------------
def test_initial_outputs_are_the_initial_state(plant):
    host = Host(plant, "init")
    host.initialize()
    phi, theta, psi = host.get(list(ANGLES))
    np.testing.assert_allclose((phi, theta, psi), np.radians((-50.0, 28.0, 40.0)), rtol=0, atol=1e-14)
    np.testing.assert_allclose(host.get(["w_x", "w_y", "w_z"]), DEFAULT_W0, rtol=0, atol=0)
    assert host.get([f"valve_time_{a}" for a in AXES]) == [0.0, 0.0, 0.0]
    host.free()


def test_fmu_trajectory_is_bit_identical_to_the_plain_model(plant):
    inputs = random_inputs(3, 200)
    fmu = run_fmu(plant, "bitwise", NON_DEFAULT, inputs)
    plain = run_plain(NON_DEFAULT, inputs)
    assert fmu.shape == plain.shape == (201, len(OUTPUTS))
    np.testing.assert_array_equal(fmu, plain)


def test_simulate_fmu_with_default_parameters_matches_the_plain_model(plant_fmu):
    from fmpy import simulate_fmu

    result = simulate_fmu(str(plant_fmu), start_time=0.0, stop_time=1.0, step_size=DT, output_interval=DT,
                          output=OUTPUTS)
    plain = run_plain({}, np.zeros((20, 6)))
    assert len(result) == 21
    np.testing.assert_array_equal(result["time"], np.arange(21) * DT)
    np.testing.assert_array_equal(np.column_stack([result[n] for n in OUTPUTS]), plain)


def test_two_plants_beside_a_controller_do_not_interfere(plant, controller_fmu, tmp_path):
    controller = Extracted(controller_fmu, tmp_path / "controller")
    params_a = dict(seed=1)
    params_b = dict(NON_DEFAULT, seed=2)
    inputs_b = random_inputs(8, 120)
    a = Host(plant, "plant_a", params_a)
    b = Host(plant, "plant_b", params_b)
    c = Host(controller, "controller")
    for host in (a, b, c):
        host.initialize()
    rows_a, rows_b, commands_a = [a.get(OUTPUTS)], [b.get(OUTPUTS)], []
    for k in range(len(inputs_b)):
        # Gauss-Seidel: the controller sees plant A's newest readings
        c.set(["phi", "theta", "psi", "w_x", "w_y", "w_z"],
              a.get(["meas_phi", "meas_theta", "meas_psi", "gyro_x", "gyro_y", "gyro_z"]))
        c.step(k)
        u = c.get(["u_x", "u_y", "u_z"])
        commands_a.append([*u, 0.0, 0.0, 0.0])
        a.set(INPUTS, commands_a[-1])
        a.step(k)
        b.set(INPUTS, inputs_b[k])
        b.step(k)
        rows_a.append(a.get(OUTPUTS))
        rows_b.append(b.get(OUTPUTS))
    for host in (a, b, c):
        host.free()
    commands_a = np.array(commands_a)
    assert np.any(commands_a[:, :3] != 0.0)  # the loop did fire the valves
    np.testing.assert_array_equal(np.array(rows_a), run_fmu(plant, "plant_a_alone", params_a, commands_a))
    np.testing.assert_array_equal(np.array(rows_b), run_fmu(plant, "plant_b_alone", params_b, inputs_b))
    np.testing.assert_array_equal(np.array(rows_b), run_plain(params_b, inputs_b))


@pytest.mark.parametrize(
    "parameters, name",
    [
        (dict(J_xy=3.0), "J_xy"),  # not positive definite
        (dict(J_zz=5.0), "J_zz"),  # principal moments break the triangle inequality
        (dict(T_q=0.0), "T_q"),
        (dict(nu_phi=-1e-3), "nu_phi"),
        (dict(mu_z=-1.0), "mu_z"),
        (dict(acc_sigma=-1.0), "acc_sigma"),
        (dict(J_xx=math.nan), "J_xx"),
        (dict(w0_y=math.inf), "w0_y"),
        (dict(seed=-3), "seed"),
        (dict(S_g_22=0.0, S_g_11=0.0), "S_g_11 .. S_g_33"),
    ],
)
def test_bad_parameter_fails_initialisation_with_a_message_and_the_host_goes_on(plant, parameters, name):
    from fmpy.fmi1 import FMICallException

    host = Host(plant, "bad", parameters)
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        host.initialize()
    assert any(re.search(r"bad: initialisation failed: parameter " + re.escape(name) + " = .*must be", m)
               for m in host.messages), host.messages
    host.free()
    # the process and the FMU's interpreter are fine: a good instance still runs
    good = Host(plant, "good_after_bad")
    good.initialize()
    good.step(0)
    assert math.isfinite(good.get(["psi"])[0])
    good.free()


def test_non_finite_input_fails_the_step_naming_input_and_time(plant):
    from fmpy.fmi1 import FMICallException

    host = Host(plant, "nan_input")
    host.initialize()
    host.step(0)
    host.set(["u_y"], [math.nan])
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        host.step(1)
    assert any("input u_y = nan at t = 0.05 s is not a finite number" in m for m in host.messages), host.messages
    host.free()
