"""Speed of the 60-s chapter-6 run: (a) the model cores in one process without FMI,
(b) the master with the three FMUs. Prints wall times, real-time factors and b/a.

Targets (issue #5, this 2-core machine): (b) at least 400 x faster than real time with
FMU loading excluded; b/a at most 1.15; loading the three FMUs under 0.5 s.

Run: ``.venv/bin/python benchmarks/bench_cosim.py [--repeat 5]``. Each figure is the
best of the repeats (the machine is shared; the best is the least disturbed).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmus.controller.laws import make_law  # noqa: E402
from fmus.estimator.core import AttitudeEstimator, Sample  # noqa: E402
from fmus.estimator.ekf import FilterConfig  # noqa: E402
from fmus.plant.dynamics import AttitudePlant, RigidBody  # noqa: E402
from fmus.plant.gas import GasAccount, ValveGas  # noqa: E402
from fmus.plant.sensors import SensorModel, SensorParameters, euler123_of_state  # noqa: E402

STOP, STEP = 60.0, 0.05


def chapter6_parameters() -> tuple[dict, int]:
    """The chapter-6 scenario's parameter values (SI) as the master sets them (``"component.name" -> value``),
    and its seed (the plant's, as given)."""
    from orchestrator.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path("FKEq"))
    return dict(scenario.parameters), scenario.seed


def run_cores(rows: list | None = None) -> float:
    """The chapter-6 loop with the plain cores: the calls the three FMUs make, in the Gauss-Seidel order.

    Per step ``t_k = k h``: the estimator's update with the plant's sample at ``t_k`` and every output
    the master records (quaternion, Euler angles, sigmas, residual), the law's command from the
    estimate and the gyro, the estimator's propagation, then the plant's step (valves, gas) and its
    readings at ``t_k+1``. ``rows``, if given, receives per step the values the master records
    (for the test that this loop is the FMUs' bit for bit). Returns the wall time in s.
    """
    p, seed = chapter6_parameters()
    plant_p = {k[6:]: v for k, v in p.items() if k.startswith("plant.")}
    est_p = {k[10:]: v for k, v in p.items() if k.startswith("estimator.")}
    ctl_p = {k[11:]: v for k, v in p.items() if k.startswith("controller.")}
    body = RigidBody.from_parameters(plant_p["J_xx"], plant_p["J_yy"], plant_p["J_zz"], 0.0, 0.0, 0.0,
                                     plant_p["T_q"])
    plant = AttitudePlant(body, (plant_p["phi0"], plant_p["theta0"], plant_p["psi0"]),
                          (plant_p["w0_x"], plant_p["w0_y"], plant_p["w0_z"]))
    sensors = SensorModel(SensorParameters(nu=(plant_p["nu_phi"], plant_p["nu_theta"], plant_p["nu_psi"]),
                                           mu=(plant_p["mu_x"], plant_p["mu_y"], plant_p["mu_z"])), seed)
    gas = GasAccount(ValveGas.from_parameters(plant_p["T_q"]))
    config = FilterConfig.from_tuning(est_p["variant"], est_p["tuning"], est_p["q_noise"])
    estimator = AttitudeEstimator(config, est_p["measurement"],
                                  euler0=(est_p["phi0"], est_p["theta0"], est_p["psi0"]), b0=(0.0, 0.0, 0.0))
    law = make_law("bang_bang", ctl_p)  # the scenario gives every bang-bang parameter
    state = law.initial_state()
    reference = (0.0, 0.0, 0.0)
    no_disturbance = (0.0, 0.0, 0.0)
    n = int(round(STOP / STEP))
    start = time.perf_counter()
    s = plant.state
    euler = euler123_of_state(s[0], s[1], s[2], s[3])
    r = sensors.read(s, 0.0)
    for k in range(n + 1):
        t = k * STEP
        out = estimator.update(Sample(r.gyro, r.meas_euler, r.acc, r.mag), t)
        q, w_hat, b, angles, sigma, residual = out.q, out.w_hat, out.b, out.euler, out.sigma, out.residual
        u, state = law.command(angles, r.gyro, reference, state)
        if rows is not None:
            rows.append((t, *s, *euler, *r.meas_euler, *r.gyro, *r.acc, *r.mag, *plant.torque_avg,
                         *plant.valve_time, *gas.gas, gas.total, *q, *angles, *w_hat, *b, *sigma, *residual, *u))
        if k == n:
            break
        estimator.propagate(STEP, t)
        plant.step(u, no_disturbance, STEP, gas.torque_scale)
        gas.draw(u, STEP)
        s = plant.state
        euler = euler123_of_state(s[0], s[1], s[2], s[3])
        r = sensors.read(s, STEP)
    return time.perf_counter() - start


#: the master's columns in the order of a row of ``run_cores(rows)``
CORE_COLUMNS = (["time"] + [f"plant.{n}" for n in ("q_1", "q_2", "q_3", "q_4", "w_x", "w_y", "w_z", "phi", "theta",
                                                   "psi", "meas_phi", "meas_theta", "meas_psi", "gyro_x", "gyro_y",
                                                   "gyro_z", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z",
                                                   "torque_x", "torque_y", "torque_z", "valve_time_x",
                                                   "valve_time_y", "valve_time_z", "gas_x", "gas_y", "gas_z",
                                                   "gas_total")]
                + [f"estimator.{n}" for n in ("q_hat_1", "q_hat_2", "q_hat_3", "q_hat_4", "phi_hat", "theta_hat",
                                              "psi_hat", "w_hat_x", "w_hat_y", "w_hat_z", "b_hat_x", "b_hat_y",
                                              "b_hat_z", "sigma_phi", "sigma_theta", "sigma_psi", "res_phi",
                                              "res_theta", "res_psi")]
                + [f"controller.u_{a}" for a in "xyz"])


def run_master() -> tuple[float, float]:
    """Wall time of the stepping (first to last row) and of loading up to the first row."""
    from orchestrator.experiment import build_system
    from orchestrator.master import simulate
    from orchestrator.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path("FKEq"))
    marks: dict[str, float] = {}
    start = time.perf_counter()
    system, options = build_system(scenario)  # reads the three model descriptions

    def observer(k: int, n: int, t: float) -> None:
        if k == 0:
            marks["first"] = time.perf_counter()
        elif k == n:
            marks["last"] = time.perf_counter()

    simulate(system, options, outputs=scenario.outputs, observer=observer)
    return marks["last"] - marks["first"], marks["first"] - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    from fmus.build import ensure_built

    ensure_built()
    a = min(run_cores() for _ in range(args.repeat))
    runs = [run_master() for _ in range(args.repeat)]
    b = min(r[0] for r in runs)
    load = min(r[1] for r in runs)
    print(f"chapter-6 run, {STOP:.0f} s at {1 / STEP:.0f} Hz ({int(STOP / STEP)} steps), best of {args.repeat}:")
    print(f"(a) cores in one process, no FMI: {a * 1e3:8.1f} ms  {STOP / a:7.0f} x real time  "
          f"{a / (STOP / STEP) * 1e6:6.1f} us/step")
    print(f"(b) master with the three FMUs:   {b * 1e3:8.1f} ms  {STOP / b:7.0f} x real time  "
          f"{b / (STOP / STEP) * 1e6:6.1f} us/step   (target >= 400 x)")
    print(f"b/a = {b / a:.2f} (target <= 1.15)")
    print(f"loading the three FMUs (model descriptions, extraction, instantiation, initialisation): "
          f"{load * 1e3:.0f} ms (target < 500 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
