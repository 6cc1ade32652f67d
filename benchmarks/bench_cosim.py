"""Speed of the 60-s chapter-6 run: (a) the model cores in one process without FMI,
(b) the master with the three FMUs. Prints CPU times, real-time factors and b/a.

(a) is the loop the three FMUs run, through the cores' public API, and computes every
value the master records (``tests/test_bench_cosim.py`` checks it against the master bit
for bit). Goals (issue #14, this 2-core machine): (b) at least 700 x faster than real time
with FMU loading excluded; b/a at most 1.15; loading the three FMUs under 0.5 s (wall).

Run: ``.venv/bin/python benchmarks/bench_cosim.py [--repeat 5] [--split]``. Each figure is
the best of the repeats, a and b interleaved (the machine is shared; the best is the least
disturbed). ``--split`` adds b/a split into master, slave layer and runtime
(``bench_runtime.py``'s method).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmus.attitude import euler123_of_quaternion  # noqa: E402
from fmus.controller.laws import make_law  # noqa: E402
from fmus.estimator.core import AttitudeEstimator, Sample  # noqa: E402
from fmus.estimator.ekf import FilterConfig  # noqa: E402
from fmus.plant.dynamics import AttitudePlant, RigidBody  # noqa: E402
from fmus.plant.gas import GasAccount, ValveGas  # noqa: E402
from fmus.plant.sensors import SensorModel, SensorParameters  # noqa: E402

STOP, STEP = 60.0, 0.05
#: the clock of the figures: CPU time of this process (the loops are single-threaded; other processes on
#: the shared machine then disturb them less than they disturb the wall clock)
CLOCK = time.process_time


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
    (for the test that this loop is the FMUs' bit for bit). Returns the CPU time of the loop in s.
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
    start = CLOCK()
    s = plant.state
    euler = euler123_of_quaternion(s[0], s[1], s[2], s[3])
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
        euler = euler123_of_quaternion(s[0], s[1], s[2], s[3])
        r = sensors.read(s, STEP)
    return CLOCK() - start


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


def run_master(on_mark=None) -> tuple[float, float]:
    """CPU time of the stepping (first to last row) and wall time of loading up to the first row.

    ``on_mark(which)``, if given, is called at the first (``"first"``) and last (``"last"``) row.
    """
    from orchestrator.experiment import build_system
    from orchestrator.master import simulate
    from orchestrator.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path("FKEq"))
    marks: dict[str, tuple[float, float]] = {}
    start = time.perf_counter()
    system, options = build_system(scenario)  # reads the three model descriptions

    def observer(k: int, n: int, t: float) -> None:
        if k == 0 or k == n:
            which = "first" if k == 0 else "last"
            marks[which] = (CLOCK(), time.perf_counter())
            if on_mark is not None:
                on_mark(which)

    simulate(system, options, outputs=scenario.outputs, observer=observer)
    return marks["last"][0] - marks["first"][0], marks["first"][1] - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--split", action="store_true",
                        help="also split b/a into master, slave layer and runtime (builds and times the runtime's "
                             "C-host probe first: needs gcc; bench_runtime.py)")
    args = parser.parse_args()
    from fmus.build import ensure_built

    ensure_built()
    # interleaved, best of each: on a shared machine the best is the least disturbed
    a_runs, runs = [], []
    for _ in range(args.repeat):
        a_runs.append(run_cores())
        runs.append(run_master())
    a = min(a_runs)
    b = min(r[0] for r in runs)
    load = min(r[1] for r in runs)
    steps = int(round(STOP / STEP))
    print(f"chapter-6 run, {STOP:.0f} s at {1 / STEP:.0f} Hz ({steps} steps), CPU time, best of {args.repeat} "
          f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores):")
    print(f"(a) cores in one process, no FMI: {a * 1e3:8.1f} ms  {STOP / a:7.0f} x real time  "
          f"{a / steps * 1e6:6.1f} us/step")
    print(f"(b) master with the three FMUs:   {b * 1e3:8.1f} ms  {STOP / b:7.0f} x real time  "
          f"{b / steps * 1e6:6.1f} us/step   (goal >= 700 x)")
    print(f"b/a = {b / a:.2f} (goal <= 1.15)")
    print(f"loading the three FMUs (model descriptions, extraction, instantiation, initialisation), wall: "
          f"{load * 1e3:.0f} ms (target < 500 ms)")
    if args.split:
        from bench_runtime import print_split, runtime_cost_ns

        print_split(max(2, args.repeat), runtime_cost_ns())
    return 0


if __name__ == "__main__":
    sys.exit(main())
