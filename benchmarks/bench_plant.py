"""Speed and accuracy of the plant core per 0.05 s communication step.

Run ``python benchmarks/bench_plant.py``. Prints microseconds per step (best of several
repeats, ``time.perf_counter``) for the dynamics alone and for dynamics + sensors (what the
FMU's doStep computes, without pythonfmu's own overhead), under bang-bang commands (one
segment per step) and under three different fractional duty cycles (four segments per step);
then the largest error of a step against scipy's ``solve_ivp`` DOP853 at rtol = atol = 1e-12
over random states and commands.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from fmus.attitude import euler123_of_quaternion
from fmus.plant.dynamics import AttitudePlant, RigidBody, propagate, rigid_body_derivatives, valve_schedule
from fmus.plant.sensors import SensorModel, SensorParameters

DT = 0.05
N_STEPS = 4000
REPEATS = 5

SCENARIO_ANGLES = (math.radians(-50.0), math.radians(28.0), math.radians(40.0))
SCENARIO_RATES = (math.radians(-3.0), math.radians(1.5), math.radians(5.0))


def _time_per_step(body: RigidBody, commands: list[tuple[float, float, float]], with_sensors: bool) -> float:
    best = math.inf
    for _ in range(REPEATS):
        plant = AttitudePlant(body, SCENARIO_ANGLES, SCENARIO_RATES)
        sensors = SensorModel(SensorParameters(), seed=1)
        dist = (0.0, 0.0, 0.0)
        n = len(commands)
        t0 = time.perf_counter()
        for k in range(N_STEPS):
            state = plant.step(commands[k % n], dist, DT)
            if with_sensors:
                euler123_of_quaternion(state[0], state[1], state[2], state[3])
                sensors.read(state, DT)
        best = min(best, (time.perf_counter() - t0) / N_STEPS)
    return best * 1e6


def _reference_step(state, u, dist, dt, body: RigidBody) -> np.ndarray:
    y = np.array(state, dtype=float)
    for h, s1, s2, s3 in valve_schedule(u, dt):
        torque = np.array([body.T_q * s1 + dist[0], body.T_q * s2 + dist[1], body.T_q * s3 + dist[2]])

        def f(t, x):
            dq, dw = rigid_body_derivatives(x[:4], x[4:], torque, body)
            return np.concatenate([dq, dw])

        y = solve_ivp(f, (0.0, h), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    return y


def _accuracy(body: RigidBody, n_cases: int = 300) -> float:
    """Largest ``|x - x_ref| / (1 + |x_ref|)`` over components and random cases."""
    rng = np.random.default_rng(2024)
    worst = 0.0
    for _ in range(n_cases):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        w = rng.uniform(-0.5, 0.5, 3)
        u = tuple(float(x) for x in rng.choice([-1.0, 0.0, 1.0, *rng.uniform(-1, 1, 3)], 3))
        dist = tuple(float(x) for x in rng.uniform(-0.01, 0.01, 3))
        state = tuple(float(x) for x in (*q, *w))
        ours = np.array(propagate(state, u, dist, DT, body))
        ref = _reference_step(state, u, dist, DT, body)
        ref[:4] /= np.linalg.norm(ref[:4])
        worst = max(worst, float(np.max(np.abs(ours - ref) / (1.0 + np.abs(ref)))))
    return worst


def main() -> None:
    scenario = RigidBody.from_parameters(2.21, 1.91, 2.17, 0.0, 0.0, 0.0, 0.0445)
    full = RigidBody.from_parameters(2.21, 1.91, 2.17, 0.05, -0.03, 0.04, 0.0445)
    bang = [(1.0, -1.0, 0.0), (0.0, 1.0, -1.0), (-1.0, 0.0, 1.0), (0.0, 0.0, 0.0)]
    pwm = [(0.3, -0.7, 0.45), (-0.2, 0.55, -0.9), (0.65, -0.1, 0.35)]
    print(f"plant step of {DT} s, best of {REPEATS} x {N_STEPS} steps (us per step)")
    for label, body in (("diagonal J", scenario), ("full J", full)):
        for cmd_label, commands in (("bang-bang, 1 segment", bang), ("3 duty cycles, 4 segments", pwm)):
            dyn = _time_per_step(body, commands, with_sensors=False)
            tot = _time_per_step(body, commands, with_sensors=True)
            print(f"  {label:10s} {cmd_label:26s} dynamics {dyn:6.1f} us   dynamics + sensors {tot:6.1f} us")
    print("accuracy of one step against solve_ivp DOP853 rtol = atol = 1e-12 (300 random cases, |w| <= 0.87 rad/s)")
    print(f"  full J: max |x - x_ref| / (1 + |x_ref|) = {_accuracy(full):.2e}")


if __name__ == "__main__":
    main()
