"""Gas accounting of fmus.plant.gas: the orifice, the gas integral, the blow-down tank (issue #20)."""

from __future__ import annotations

import math
import re

import pytest

from fmus.controller.laws import make_law
from fmus.errors import ParameterError
from fmus.plant.dynamics import AttitudePlant, RigidBody
from fmus.plant.gas import (DEFAULT_P_AMBIENT, DEFAULT_P_SUPPLY, DEFAULT_T_GAS, GAMMA_AIR, R_AIR, GasAccount, ValveGas,
                            orifice_flow)

T_Q = 0.0445
VALVE = ValveGas.from_parameters(T_Q)
LAW_PARAMS = dict(k_p=0.140, k_d=0.805, k_db=math.radians(1.0), w_lim=0.0, T_q=T_Q, J_max=2.21, k_u=100.0,
                  t_on_min=0.01, sample_time=0.05, pwpf_K_m=4.0, pwpf_tau=0.5, pwpf_U_on=0.45, pwpf_U_off=0.15,
                  alpha_scale=0.8, w_db=math.radians(0.15), rate_gain=0.1, J_xx=2.21, J_yy=1.91, J_zz=2.17)


def test_choked_orifice_by_hand():
    # 2 bar gauge = 301 325 Pa, 293.15 K: sqrt(1.4 / (287.05 * 293.15)) = 4.07891e-3 s/m,
    # (2/2.4)^3 = 0.578704: flux = 301325 * 4.07891e-3 * 0.578704 = 711.27 kg/(s m2)
    flux, thrust = orifice_flow(DEFAULT_P_SUPPLY, DEFAULT_T_GAS, DEFAULT_P_AMBIENT)
    assert flux == pytest.approx(711.27, rel=1e-4), "choked mass flux"
    # exit velocity sqrt(2 1.4 R T / 2.4) = 313.33 m/s; exit pressure 0.528282 p = 159 185 Pa
    assert thrust == pytest.approx(711.27 * 313.33 + (0.528282 * DEFAULT_P_SUPPLY - DEFAULT_P_AMBIENT), rel=1e-4)


def test_orifice_is_continuous_at_the_critical_ratio_and_stops_at_ambient():
    x_crit = (2.0 / (GAMMA_AIR + 1.0)) ** (GAMMA_AIR / (GAMMA_AIR - 1.0))
    p = DEFAULT_P_AMBIENT / x_crit
    below, above = orifice_flow(p * (1 - 1e-9), 293.15, DEFAULT_P_AMBIENT), orifice_flow(p * (1 + 1e-9), 293.15,
                                                                                         DEFAULT_P_AMBIENT)
    assert below[0] == pytest.approx(above[0], rel=1e-6) and below[1] == pytest.approx(above[1], rel=1e-6), \
        "subsonic and choked branches meet at p_ambient / p = 0.528"
    assert orifice_flow(DEFAULT_P_AMBIENT, 293.15, DEFAULT_P_AMBIENT) == (0.0, 0.0), "no flow at ambient"


def test_valve_is_sized_to_the_documents_torque():
    flow, torque = VALVE.at_pressure(VALVE.p_supply)
    assert torque == pytest.approx(T_Q, rel=1e-14), "T_q at the supply pressure"
    assert flow == VALVE.mass_flow
    assert VALVE.orifice_diameter == pytest.approx(0.820e-3, rel=1e-3), "0.82 mm for 0.148 N at 2 bar gauge"
    assert VALVE.mass_flow == pytest.approx(3.758e-4, rel=1e-3), "0.376 g/s per open valve"


def test_supply_not_above_ambient_is_refused():
    with pytest.raises(ParameterError, match=re.escape("parameter gas_p_supply = 100000.0 is not allowed: it must be "
                                                       "> gas_p_ambient = 101325.0 Pa")):
        ValveGas.from_parameters(T_Q, p_supply=1.0e5)


def _closed_loop(law: str, n: int = 600, tank: float = 0.0):
    """Noise-free cores: the chapter-6 start, plant and law, truth fed back; the gas account beside."""
    body = RigidBody.from_parameters(T_q=T_Q)
    plant = AttitudePlant(body, tuple(math.radians(a) for a in (-50.0, 28.0, 40.0)),
                          tuple(math.radians(w) for w in (-3.0, 1.5, 5.0)))
    gas = GasAccount(VALVE, tank) if tank else GasAccount(VALVE)
    controller = make_law(law, LAW_PARAMS)
    state = controller.initial_state()
    from fmus.attitude import euler123_of_quaternion

    duties = []
    for _ in range(n):
        s = plant.state
        u, state = controller.command(euler123_of_quaternion(*s[:4]), s[4:], (0.0, 0.0, 0.0), state)
        duties.append(u)
        plant.step(u, (0.0, 0.0, 0.0), 0.05, gas.torque_scale)
        gas.draw(u, 0.05)
    return plant, gas, duties


@pytest.mark.parametrize("law", ["bang_bang", "pwm_pd", "pwpf", "time_optimal"])
def test_gas_is_mass_flow_times_valve_open_time_for_every_law(law):
    plant, gas, duties = _closed_loop(law)
    fractional = sum(1 for u in duties for x in u if 0.0 < abs(x) < 1.0)
    if law != "bang_bang":
        assert fractional > 0, f"{law}: its duty cycles include fractions of a step"
    for i in range(3):
        assert plant.valve_time[i] > 0.0
        assert gas.gas[i] == pytest.approx(VALVE.mass_flow * plant.valve_time[i], rel=1e-12), \
            f"{law}, axis {i}: gas = mass flow x valve-open time"
    assert gas.total == pytest.approx(sum(gas.gas), rel=1e-15)


def test_without_tank_the_torque_scale_is_exactly_one():
    assert GasAccount(VALVE).torque_scale == 1.0, "so the default plant is unchanged bit for bit"


def test_tank_blow_down_conserves_mass_and_lowers_the_torque():
    volume = 0.02
    plant, gas, duties = _closed_loop("bang_bang", tank=volume)
    m0 = DEFAULT_P_SUPPLY * volume / (R_AIR * DEFAULT_T_GAS)
    assert gas.total == pytest.approx(m0 - gas.tank_mass, rel=1e-12), "gas drawn = mass the tank lost (pV = mRT)"
    assert gas.pressure < DEFAULT_P_SUPPLY and gas.torque < T_Q, "pressure and torque fall"
    assert gas.torque == pytest.approx(VALVE.at_pressure(gas.pressure)[1], rel=1e-15)


def test_tank_one_valve_open_follows_the_held_pressure_recursion():
    """Choked, one valve always open: m' = c p, so with the pressure held over each step
    p_k = p_0 (1 - c R T h / V)^k, close to the continuous p_0 exp(-c R T t / V)."""
    volume, h, n = 0.02, 0.05, 400
    gas = GasAccount(VALVE, volume)
    for _ in range(n):
        gas.draw((1.0, 0.0, 0.0), h)
    lam = VALVE.mass_flow / DEFAULT_P_SUPPLY * R_AIR * DEFAULT_T_GAS / volume
    assert gas.pressure == pytest.approx(DEFAULT_P_SUPPLY * (1.0 - lam * h) ** n, rel=1e-12), "the recursion"
    assert gas.pressure == pytest.approx(DEFAULT_P_SUPPLY * math.exp(-lam * h * n), rel=lam * h * lam * h * n), \
        "the continuous blow-down within the hold's error"


def test_tank_stops_at_ambient():
    gas = GasAccount(VALVE, 1e-5)  # 10 mL: empty after a few steps
    for _ in range(200):
        gas.draw((1.0, 1.0, 1.0), 0.05)
    assert gas.pressure == pytest.approx(DEFAULT_P_AMBIENT, rel=1e-12) and gas.torque == 0.0, "empty: no thrust"
    m_above = (DEFAULT_P_SUPPLY - DEFAULT_P_AMBIENT) * 1e-5 / (R_AIR * DEFAULT_T_GAS)
    assert gas.total == pytest.approx(m_above, rel=1e-12), "only the gas above ambient leaves"
