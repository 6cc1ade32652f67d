"""The PWPF loop's dead-band cycle: the wall map's prediction against the controller FMU in closed loop.

Run: ``.venv/bin/python benchmarks/pwpf_cycle.py`` (about 40 s; builds the controller FMU into
``build/fmus`` if needed). For the chapter-6 PWPF tuning, per axis and for several starts, the
FMU is driven through FMI one axis at a time with the axis integrated exactly
(:func:`orchestrator.analysis.law_report.simulate_fmu_axis`, 3000 s, the second half measured:
from (40 deg, 5 deg/s) axis x leaves a neutral cycle for a stable one only after about 1000 s);
printed beside it, the stable or neutral cycle of :func:`~orchestrator.analysis.law_analysis.predict_pwpf_cycle`
nearest in period, and the difference. ``airbearing analyse`` prints the same comparison for
the run's own start.
"""

from __future__ import annotations

import math
from pathlib import Path

from fmus.build import ensure_built
from fmus.controller.laws import make_law
from orchestrator.analysis.fmi_probe import FmuSession
from orchestrator.analysis.law_analysis import predict_pwpf_cycle
from orchestrator.analysis.law_report import simulate_fmu_axis
from orchestrator.analysis.limit_cycle import measure_limit_cycle

DEG = math.pi / 180.0
PARAMETERS = {"law": "pwpf", "k_p": 0.14, "k_d": 0.805, "k_db": 1 * DEG, "k_u": 100.0, "t_on_min": 0.01,
              "sample_time": 0.05, "pwpf_K_m": 4.0, "pwpf_tau": 0.5, "pwpf_U_on": 0.45, "pwpf_U_off": 0.15}
T_Q, J, H = 0.0445, (2.21, 1.91, 2.17), 0.05
STARTS = ((-50.0, -3.0), (28.0, 1.5), (40.0, 5.0), (2.0, 0.0), (2.0, 0.3))  # deg, deg/s


def main() -> None:
    fmu = ensure_built(Path("build/fmus"), components=("controller",))["controller"]
    law = make_law("pwpf", {**{k: v for k, v in PARAMETERS.items() if k != "law"}, "w_lim": 0.0, "T_q": T_Q,
                            "J_max": 2.21})
    session = FmuSession(fmu, "controller", PARAMETERS)
    try:
        session.save()
        for axis in range(3):
            alpha = T_Q / J[axis]
            cycles = [c for c in predict_pwpf_cycle(law.params, alpha)["cycles"] if c["stable"] != "unstable"]
            listed = ", ".join(f"{c['period_s']:.2f} s ({c['stable']}, {c['kind'].split()[0]})" for c in cycles)
            print(f"axis {'xyz'[axis]}: predicted stable/neutral cycles {listed}")
            for e0, w0 in STARTS:
                s = simulate_fmu_axis(session, axis, e0 * DEG, w0 * DEG, alpha, H, 3000.0)
                m = measure_limit_cycle(s["time"], s["angle"], s["rate"], s["command"], law.params.k_db, after=1500.0)
                if not m["valid"]:
                    print(f"  start ({e0:5.1f} deg, {w0:4.1f} deg/s): no cycle measured")
                    continue
                near = min(cycles, key=lambda c: abs(c["period_s"] - m["period_s"]))
                print(f"  start ({e0:5.1f} deg, {w0:4.1f} deg/s): measured {m['period_s']:7.3f} s / "
                      f"{m['amplitude_deg']:.4f} deg, predicted {near['period_s']:7.3f} s / "
                      f"{math.degrees(near['amplitude_rad']):.4f} deg ({near['stable']}, {near['kind'].split()[0]}, "
                      f"{near['pulses_per_wall']} pulses/wall): difference "
                      f"{100 * (m['period_s'] / near['period_s'] - 1):+.3f} %")
    finally:
        session.close()


if __name__ == "__main__":
    main()
