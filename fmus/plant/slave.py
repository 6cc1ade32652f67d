"""FMU slave ``AirBearingPlant``: a thin FMI layer over :mod:`.dynamics` and :mod:`.sensors`.

Variables as INTERFACE.md, plus the raw-sensor parameters ``S_g_11 .. S_g_33``, ``acc_sigma``,
``mag_sigma``, ``m_ref_n m_ref_e m_ref_d``. After initialisation the outputs are the initial state
and its readings; ``doStep(t, h)`` applies the inputs present at ``t`` over ``[t, t + h)`` (the
valve duty cycles from the start of the step) and leaves the state at ``t + h`` and its readings.
"""

from __future__ import annotations

import math

from ..attitude import euler123_of_quaternion
from ..errors import ParameterError, require_finite, require_positive
from ..fmi_base import ComponentSlave
from .dynamics import DEFAULT_INERTIA, DEFAULT_T_Q, AttitudePlant, RigidBody
from .gas import (DEFAULT_ARM, DEFAULT_P_AMBIENT, DEFAULT_P_SUPPLY, DEFAULT_T_GAS, DEFAULT_TANK_VOLUME, GasAccount,
                  ValveGas)
from .sensors import (DEFAULT_ACC_SIGMA, DEFAULT_M_REF, DEFAULT_MAG_SIGMA, DEFAULT_MU, DEFAULT_NU,
                      SensorModel, SensorParameters)

_AXES = ("x", "y", "z")
_ANGLES = ("phi", "theta", "psi")
_INPUTS = ("u_x", "u_y", "u_z", "T_dist_x", "T_dist_y", "T_dist_z")

#: The document's chapter-6 initial state (table 6.2), rad and rad/s
DEFAULT_ANGLES0 = (math.radians(-50.0), math.radians(28.0), math.radians(40.0))
DEFAULT_W0 = (math.radians(-3.0), math.radians(1.5), math.radians(5.0))


class AirBearingPlant(ComponentSlave):
    """Air-bearing table: rigid-body attitude dynamics, gas valves and sensors."""

    author = "airbearing project"
    description = (
        "Rigid-body attitude of the air-bearing table: q' = 0.5 Omega(w) q, w' = J^-1 (T - w x J w) with a "
        "full inertia tensor, T = T_q u + T_dist, u_i a duty cycle (valve open for |u_i| h from the start of "
        "the step; switch times integrated exactly). Sensors at each communication point: Euler angles + "
        "N(0, nu^2); gyro S_g^-1 (w + b) + N(0, mu^2) with bias random walk bias_walk; raw-sensor parameters "
        "S_g_11..S_g_33 (gyro scale factor/misalignment, default identity), acc_sigma (g; accelerometer "
        "f = C(q) (-[0,0,1] g) + noise), mag_sigma and m_ref_n m_ref_e m_ref_d (nT, NED; magnetometer "
        "m = C(q) m_ref + noise); seeded PCG64 noise (seed). Gas (docs/gas.md): each open valve draws the mass "
        "flow of a sonic orifice sized to give T_q at gas_p_supply through the arm gas_arm (gas_x gas_y gas_z "
        "gas_total, kg); with tank_model = 1 the valves draw from an isothermal tank (tank_volume, tank_p0) whose "
        "falling pressure lowers the valve torque (valve_torque, tank_pressure)."
    )

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for axis in _AXES:
            self.add_input(f"u_{axis}", 0.0, "1",
                           f"valve command about {axis} in [-1, 1]: fraction of the step the valve is open, "
                           f"sign = torque direction")
        for axis in _AXES:
            self.add_input(f"T_dist_{axis}", 0.0, "N.m", f"external disturbance torque about body {axis}")
        for k in range(1, 5):
            self.add_output(f"q_{k}", "1", f"true attitude quaternion (reference NED -> body), component {k} "
                                           f"(scalar last: q_4 is eta)", start=1.0 if k == 4 else 0.0)
        for name in _ANGLES:
            self.add_output(name, "rad", f"true Euler angle {name}, sequence 1-2-3")
        for axis in _AXES:
            self.add_output(f"w_{axis}", "rad/s", f"true body rate about {axis}")
        for axis in _AXES:
            self.add_output(f"gyro_{axis}", "rad/s", f"gyro reading about {axis}: S_g^-1 (w + b) + noise")
        for name in _ANGLES:
            self.add_output(f"meas_{name}", "rad", f"Euler-angle sensor: true {name} plus noise (nu_{name})")
        for axis in _AXES:
            self.add_output(f"acc_{axis}", "g", f"accelerometer reading (specific force) along body {axis}")
        for axis in _AXES:
            self.add_output(f"mag_{axis}", "nT", f"magnetometer reading along body {axis}")
        for axis in _AXES:
            self.add_output(f"torque_{axis}", "N.m", f"control torque about {axis} averaged over the last step")
        for axis in _AXES:
            self.add_output(f"valve_time_{axis}", "s", f"cumulative valve-open time about {axis} (gas use)")
        for axis in _AXES:
            self.add_output(f"gas_{axis}", "kg", f"cumulative gas drawn by the valves about {axis}")
        self.add_output("gas_total", "kg", "cumulative gas drawn by all valves")
        self.add_output("tank_pressure", "Pa", "pressure the valves see (tank_model = 0: gas_p_supply)",
                        start=DEFAULT_P_SUPPLY)
        self.add_output("valve_torque", "N.m", "valve torque magnitude over the next step (T_q at gas_p_supply; "
                                               "falls with the tank pressure)", start=DEFAULT_T_Q)

        for name, value in zip(("J_xx", "J_yy", "J_zz", "J_xy", "J_xz", "J_yz"), DEFAULT_INERTIA):
            self.add_parameter(name, value, "kg.m2",
                               f"inertia tensor element {name} (body axes; J_xy etc. are the tensor's "
                               f"off-diagonal elements)")
        self.add_parameter("T_q", DEFAULT_T_Q, "N.m", "valve torque magnitude per axis")
        for name, value in zip(_ANGLES, DEFAULT_ANGLES0):
            self.add_parameter(f"{name}0", value, "rad", f"initial Euler angle {name} (1-2-3)")
        for axis, value in zip(_AXES, DEFAULT_W0):
            self.add_parameter(f"w0_{axis}", value, "rad/s", f"initial body rate about {axis}")
        for name, value in zip(_ANGLES, DEFAULT_NU):
            self.add_parameter(f"nu_{name}", value, "rad", f"noise sigma of the Euler-angle sensor, {name}")
        for axis, value in zip(_AXES, DEFAULT_MU):
            self.add_parameter(f"mu_{axis}", value, "rad/s", f"gyro noise sigma about {axis}")
        for axis in _AXES:
            self.add_parameter(f"bias_{axis}", 0.0, "rad/s", f"true gyro bias about {axis} at the start")
        self.add_parameter("bias_walk", 0.0, "rad/s/sqrt(s)", "gyro bias random-walk density (all axes)")
        self.add_parameter("seed", 0, None, "noise seed (>= 0) of the PCG64 generator", kind="Integer")
        for i in range(1, 4):
            for j in range(1, 4):
                self.add_parameter(f"S_g_{i}{j}", 1.0 if i == j else 0.0, "1",
                                   f"gyro scale-factor/misalignment matrix element ({i},{j}), w = S_g w_g - b")
        self.add_parameter("acc_sigma", DEFAULT_ACC_SIGMA, "g", "accelerometer noise sigma per axis")
        self.add_parameter("mag_sigma", DEFAULT_MAG_SIGMA, "nT", "magnetometer noise sigma per axis")
        for name, value in zip(("n", "e", "d"), DEFAULT_M_REF):
            self.add_parameter(f"m_ref_{name}", value, "nT", f"reference magnetic field, NED component {name}")
        self.add_parameter("gas_p_supply", DEFAULT_P_SUPPLY, "Pa",
                           "absolute pressure at which the valves give T_q (2 bar gauge, chapter 3)")
        self.add_parameter("gas_T", DEFAULT_T_GAS, "K", "stagnation temperature of the air (isothermal)")
        self.add_parameter("gas_p_ambient", DEFAULT_P_AMBIENT, "Pa", "ambient pressure the valves exhaust to")
        self.add_parameter("gas_arm", DEFAULT_ARM, "m",
                           "moment arm of a valve (assumption): thrust T_q / gas_arm sizes the orifice")
        self.add_parameter("tank_model", 0, None,
                           "1: valves draw from an isothermal tank (tank_volume, tank_p0), torque falls with its "
                           "pressure; 0: constant supply at gas_p_supply", kind="Integer")
        self.add_parameter("tank_volume", DEFAULT_TANK_VOLUME, "m3", "tank volume (tank_model = 1)")
        self.add_parameter("tank_p0", DEFAULT_P_SUPPLY, "Pa", "initial absolute tank pressure (tank_model = 1)")
        self._plant: AttitudePlant | None = None
        self._gas: GasAccount | None = None
        self._sensors: SensorModel | None = None

    def initialize_component(self) -> None:
        body = RigidBody.from_parameters(self.J_xx, self.J_yy, self.J_zz, self.J_xy, self.J_xz, self.J_yz,
                                         self.T_q)
        params = SensorParameters(
            nu=(self.nu_phi, self.nu_theta, self.nu_psi), mu=(self.mu_x, self.mu_y, self.mu_z),
            bias=(self.bias_x, self.bias_y, self.bias_z), bias_walk=self.bias_walk,
            S_g=tuple(getattr(self, f"S_g_{i}{j}") for i in range(1, 4) for j in range(1, 4)),
            acc_sigma=self.acc_sigma, mag_sigma=self.mag_sigma,
            m_ref=(self.m_ref_n, self.m_ref_e, self.m_ref_d))
        for name in ("phi0", "theta0", "psi0", "w0_x", "w0_y", "w0_z"):
            require_finite(name, getattr(self, name))
        self._plant = AttitudePlant(body, (self.phi0, self.theta0, self.psi0), (self.w0_x, self.w0_y, self.w0_z))
        self._sensors = SensorModel(params, self.seed)
        if self.tank_model not in (0, 1):
            raise ParameterError("tank_model", self.tank_model, "0 (constant supply) or 1 (blow-down tank)")
        valve = ValveGas.from_parameters(self.T_q, self.gas_p_supply, self.gas_T, self.gas_p_ambient, self.gas_arm)
        if self.tank_model == 1:
            tank_volume = require_positive("tank_volume", self.tank_volume)
            self._gas = GasAccount(valve, tank_volume, self.tank_p0)
        else:
            self._gas = GasAccount(valve)
        self._publish(0.0)

    def step_component(self, current_time: float, step_size: float) -> None:
        for name in _INPUTS:
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"input {name} = {value!r} at t = {current_time:.6g} s is not a finite number")
        gas = self._gas
        self._plant.step((self.u_x, self.u_y, self.u_z), (self.T_dist_x, self.T_dist_y, self.T_dist_z),
                         step_size, gas.torque_scale)
        gas.draw((self.u_x, self.u_y, self.u_z), step_size)
        self._publish(step_size)

    def _publish(self, dt_since_last: float) -> None:
        plant = self._plant
        state = plant.state
        self.q_1, self.q_2, self.q_3, self.q_4, self.w_x, self.w_y, self.w_z = state
        self.phi, self.theta, self.psi = euler123_of_quaternion(state[0], state[1], state[2], state[3])
        r = self._sensors.read(state, dt_since_last)
        self.meas_phi, self.meas_theta, self.meas_psi = r.meas_euler
        self.gyro_x, self.gyro_y, self.gyro_z = r.gyro
        self.acc_x, self.acc_y, self.acc_z = r.acc
        self.mag_x, self.mag_y, self.mag_z = r.mag
        self.torque_x, self.torque_y, self.torque_z = plant.torque_avg
        self.valve_time_x, self.valve_time_y, self.valve_time_z = plant.valve_time
        gas = self._gas
        self.gas_x, self.gas_y, self.gas_z = gas.gas
        self.gas_total = gas.total
        self.tank_pressure = gas.pressure
        self.valve_torque = gas.torque
