"""The law-specific part of ``airbearing analyse`` (issue #20 point 4).

:func:`analyse_law` reads the analysed controller FMU's ``law`` parameter and that law's
parameters (the model description's start values, overridden by the run's), builds the law
with :func:`fmus.controller.laws.make_law` and adds to the generic probe analysis:

- the law's switching curves (:func:`.law_analysis.switching_curves`) drawn with the
  closed loop of the FMU as built: the controller FMU driven through FMI, one axis at a
  time from the run's initial error and rate, the axis integrated exactly with the
  acceleration ``alpha`` of the probed plant (noise-free, no estimator), and the run's
  recorded trajectory;
- per law, the describing function or equivalent linear gain and its prediction
  (bang-bang: the relay's describing functions and the switching-line cycle; pwm_pd: the
  linear loop inside the saturation and the saturation's describing function; pwpf: the
  static characteristic and the wall-map cycle; time_optimal: none applies, said so),
  beside the cycle measured on that FMU loop.

A controller without a ``law`` parameter, or with a law this analysis does not know, gets a
one-line note saying what was skipped and why; the generic probe analysis stands.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from fmus.controller.law import DEFAULT_T_Q
from fmus.controller.laws import LAWS, BangBangLaw, PwmPdLaw, PwpfLaw, TimeOptimalLaw, make_law
from fmus.errors import ParameterError

from .fmi_probe import FmuSession
from .law_analysis import (double_integrator_step, predict_pwpf_cycle, pwm_equivalent_loop, pwpf_static_characteristic,
                           saturation_verdict, switching_curves)
from .limit_cycle import describing_function_analysis, measure_limit_cycle, switching_line_prediction
from .linear import loop_margins
from .results import ANGLES, AXES, LoopParameters

__all__ = ["LAW_SKIPPED_PARTS", "read_law", "simulate_fmu_axis", "analyse_law", "law_figure_title",
           "plot_law_phase_planes"]

#: what a controller the analysis does not know loses
LAW_SKIPPED_PARTS = "the law's switching curves, describing function / linear gain and predicted cycle"

#: a measured cycle whose mean periods in the last two quarters differ by more than this fraction is "not settled"
SETTLED_SPREAD = 0.02

#: the FMU closed loop used for the measured cycle (s): several cycles after the transient
FMU_LOOP_DURATION = 1000.0


def read_law(md_parameters: Mapping[str, Any], run_parameters: Mapping[str, Any]):
    """The law of a controller FMU from its parameters, or why there is none.

    Parameters
    ----------
    md_parameters : mapping
        The FMU's parameters with their start values (name -> value).
    run_parameters : mapping
        The values the run set (they win).

    Returns
    -------
    (ControlLaw or None, dict)
        The law and ``{"law": name, "parameters": {...}}``, or None and ``{"law": None,
        "note": one line}``.
    """
    values = {**dict(md_parameters), **dict(run_parameters)}
    if "law" not in values:
        return None, {"law": None, "note": f"controller has no 'law' parameter: {LAW_SKIPPED_PARTS} skipped; "
                                           "the generic probe analysis above stands"}
    name = str(values["law"])
    if name not in LAWS:
        return None, {"law": name, "note": f"law {name!r} is not one of {', '.join(LAWS)}: {LAW_SKIPPED_PARTS} "
                                           "skipped; the generic probe analysis above stands"}
    try:
        law = make_law(name, {k: float(v) for k, v in values.items() if k != "law" and isinstance(v, (int, float))})
    except KeyError as exc:
        return None, {"law": name, "note": f"controller lacks parameter {exc.args[0]} of law {name}: "
                                           f"{LAW_SKIPPED_PARTS} skipped"}
    except ParameterError as exc:
        return None, {"law": name, "note": f"{exc}: {LAW_SKIPPED_PARTS} skipped"}
    used = {k: values[k] for k in sorted(values) if k != "law" and isinstance(values[k], (int, float))}
    return law, {"law": name, "parameters": used}


def simulate_fmu_axis(session: FmuSession, axis: int, e0: float, w0: float, alpha: float, h: float,
                      duration: float) -> dict:
    """The controller FMU in a noise-free single-axis loop, the axis integrated exactly.

    At each ``t_k = t0 + k h`` the angle and rate inputs of ``axis`` are set (all others
    held at 0), ``u`` read and ``fmi2DoStep(t_k, h)`` made; the duty cycle is applied from
    the start of the step (:func:`.law_analysis.double_integrator_step`). The session is
    restored to its saved state first (so every axis starts from the same controller state).

    Returns
    -------
    dict
        ``time``, ``angle``, ``rate``, ``command`` arrays (s, rad, rad/s, 1).
    """
    session.restore()
    n = int(round(duration / h))
    names = [ANGLES[axis], f"w_{AXES[axis]}"]
    out_name = [f"u_{AXES[axis]}"]
    t0 = session.start_time
    e_arr, w_arr, u_arr = np.empty(n), np.empty(n), np.empty(n)
    e, w = float(e0), float(w0)
    for k in range(n):
        session.set({names[0]: e, names[1]: w})
        d = session.get(out_name)[0]
        session.step(t0 + k * h, h)
        e_arr[k], w_arr[k], u_arr[k] = e, w, d
        e, w = double_integrator_step(e, w, d, alpha, h)
    return {"time": t0 + h * np.arange(n), "angle": e_arr, "rate": w_arr, "command": u_arr}


def _alphas(plant: dict, h: float) -> list[float]:
    """``alpha`` per axis from the probed plant: a full pulse changes the rate by ``alpha U h`` per ``U``."""
    gp = np.asarray(plant["Gamma_pulse"], dtype=float)
    return [float(gp[3 + i, i]) / h for i in range(3)]


def _nearest(cycles: Sequence[dict], period: float) -> Optional[dict]:
    stable = [c for c in cycles if c["stable"] != "unstable"]
    return min(stable, key=lambda c: abs(c["period_s"] - period)) if stable else None


def _measure_settled(s: Mapping[str, np.ndarray], k_db: float, duration: float) -> dict:
    """The cycle of the second half of an FMU loop, and whether its two quarters agree (``settled``)."""
    t0 = s["time"][0]
    meas = measure_limit_cycle(s["time"], s["angle"], s["rate"], s["command"], k_db, after=t0 + 0.5 * duration)
    if not meas.get("valid"):
        return meas
    cut = int(np.searchsorted(s["time"], t0 + 0.75 * duration))
    quarters = [measure_limit_cycle(*(s[k][:cut] for k in ("time", "angle", "rate", "command")), k_db,
                                    after=t0 + 0.5 * duration),
                measure_limit_cycle(s["time"], s["angle"], s["rate"], s["command"], k_db, after=t0 + 0.75 * duration)]
    if all(q.get("valid") for q in quarters):
        p3, p4 = quarters[0]["period_s"], quarters[1]["period_s"]
        meas["settled"] = bool(abs(p4 - p3) <= SETTLED_SPREAD * meas["period_s"])
        if not meas["settled"]:
            meas["note"] = (f"mean period {p3:.4g} s in the third quarter, {p4:.4g} s in the fourth: the loop is "
                            "still changing cycle, the comparison is of a transient")
    return meas


def _law_predictions(law, axis: int, alpha: float, h: float, delay: int, T_q: float, J: float) -> dict:
    """The describing function / linear gain of one axis and what it predicts."""
    if isinstance(law, BangBangLaw):
        g = law.gains
        inertia = tuple(tuple(J if r == c else 0.0 for c in range(3)) for r in range(3))
        params = LoopParameters(k_p=g.k_p, k_d=g.k_d, k_db=g.k_db, T_q=T_q, J=inertia, dt=h, w_lim=g.w_lim)
        df = describing_function_analysis(params, axis, n_amplitudes=60)
        sl = switching_line_prediction(params, axis)
        return {"describing_function": {k: df[k]["verdict"] for k in ("on_angle", "on_switching_function")},
                "predicted_cycle": {"by": "switching-line cap (docs/analysis.md of issue #18)",
                                    "period_s": sl["period_s"], "amplitude_deg": sl["amplitude_deg"],
                                    "period_bounds_s": sl["period_bounds_s"], "regime": sl["regime"]}}
    if isinstance(law, PwmPdLaw):
        g = law.gains
        L = pwm_equivalent_loop(law, alpha, h, delay)
        v = saturation_verdict(L)
        return {"equivalent_linear_gain": {
                    "duty_per_rad": g.k_u * g.k_p, "duty_per_rad_s": g.k_u * g.k_d,
                    "torque_per_rad_Nm": T_q * g.k_u * g.k_p, "torque_per_rad_s_Nms": T_q * g.k_u * g.k_d,
                    "natural_frequency_rad_s": math.sqrt(alpha * g.k_u * g.k_p),
                    "damping": g.k_d * math.sqrt(alpha * g.k_u) / (2.0 * math.sqrt(g.k_p)) if g.k_p > 0 else None,
                    "valid_for": f"|k_p e + k_d w| <= 1/k_u = {math.degrees(1.0 / g.k_u):.4g} deg, |e| > k_db",
                    "delay_steps": delay, "margins": loop_margins(L)},
                "describing_function": {"saturation_and_dead_zone": v["verdict"]},
                "real_axis_crossings": v["real_axis_crossings"],
                "predicted_cycle": None if not v["predicted"] else {"by": "saturation describing function"}}
    if isinstance(law, PwpfLaw):
        pred = predict_pwpf_cycle(law.params, alpha)
        return {"describing_function": {"pwpf": "not used: the modulator has its own state (filter and trigger); the "
                                                "cycle is predicted by the wall map instead"},
                "wall_map": {"cycles": [{**c, "amplitude_deg": math.degrees(c["amplitude_rad"]),
                                         "speed_deg_s": math.degrees(c["speed_rad_s"])} for c in pred["cycles"]],
                             "assumptions": pred["assumptions"]},
                "predicted_cycle": None}
    if isinstance(law, TimeOptimalLaw):
        return {"describing_function": {"time_optimal": "not applicable: the switching curve is quadratic in the rate "
                                                        "and the law has state (braking latch, rate observer); no "
                                                        "relay or linear equivalent describes it"},
                "predicted_cycle": None}
    raise TypeError(law)


def analyse_law(fmu: Path, plant: Optional[dict], timing: Optional[dict], run_parameters: Mapping[str, Any], *,
                step: float, initial_states: Sequence[tuple[float, float]], duration: float = FMU_LOOP_DURATION,
                progress=None) -> tuple[dict, dict]:
    """The law section of ``analysis.json`` and, for drawing, the FMU loop's trajectories.

    Parameters
    ----------
    fmu : Path
        The run's controller FMU.
    plant : dict or None
        The probed plant (its ``Gamma_pulse`` gives ``alpha``).
    timing : dict or None
        The loop timing (``controller_delay_steps``).
    run_parameters : mapping
        The controller's parameters as the run set them.
    step : float
        Communication step (s).
    initial_states : sequence of 3 (e0, w0)
        Where each axis' FMU loop starts (rad, rad/s).
    duration : float
        Length of each FMU loop (s).
    progress : callable, optional
        Called with a short text before each axis' loop.

    Returns
    -------
    (dict, dict)
        The section (JSON-ready apart from numpy arrays) and per axis the FMU loop.
    """
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    declared = {v.name: (float(v.start) if v.type == "Real" and v.start is not None else v.start)
                for v in md.modelVariables if v.causality == "parameter"}
    law, section = read_law(declared, run_parameters)
    section = {"model_name": md.modelName, "fmu": str(Path(fmu).resolve()), **section}
    if law is None:
        return section, {}
    if plant is None:
        section.update(law=None, note=f"the plant was not probed (no alpha): {LAW_SKIPPED_PARTS} skipped")
        return section, {}
    h = float(step)
    alphas = _alphas(plant, h)
    alpha_source = "the probed plant's pulse response (Gamma_pulse / h)"
    delay = int((timing or {}).get("controller_delay_steps") or 0)
    # T_q only scales the reported torque gains (the predictions need alpha): our plant's, else the law's
    T_q = float((plant.get("analytic") or {}).get("T_q_Nm") or run_parameters.get("T_q") or declared.get("T_q")
                or DEFAULT_T_Q)
    session = FmuSession(Path(fmu), "controller", dict(run_parameters))
    loops: dict = {}
    try:
        session.set({n: 0.0 for n in ANGLES + tuple(f"w_{x}" for x in AXES) + tuple(f"{a}_ref" for a in ANGLES)})
        session.save()
        for i, x in enumerate(AXES):
            if progress:
                progress(f"law {law.name}: closed loop of the FMU, axis {x}")
            loops[x] = simulate_fmu_axis(session, i, *initial_states[i], alphas[i], h, duration)
    finally:
        session.close()
    k_db = _dead_band(law)
    section.update({"alpha_rad_s2": alphas, "alpha_source": alpha_source, "step_s": h,
                    "fmu_loop": {"what": "the controller FMU driven through FMI, one axis at a time, the axis "
                                         "integrated exactly with alpha (noise-free, no estimator)",
                                 "duration_s": duration,
                                 "initial_states": [[math.degrees(e), math.degrees(w)] for e, w in initial_states],
                                 "initial_states_unit": "deg, deg/s"},
                    "axes": {}})
    if isinstance(law, PwpfLaw):
        section["static_characteristic"] = pwpf_static_characteristic(law.params)
    for i, x in enumerate(AXES):
        J = T_q / alphas[i]
        entry = _law_predictions(law, i, alphas[i], h, delay, T_q, J)
        s = loops[x]
        meas = _measure_settled(s, k_db, duration)
        entry["measured_cycle"] = meas
        if isinstance(law, PwpfLaw) and meas.get("valid"):
            near = _nearest(entry["wall_map"]["cycles"], meas["period_s"])
            if near is not None:
                entry["predicted_cycle"] = {"by": "wall map: of the stable or neutral cycles predicted, the one "
                                                  "nearest the measured period",
                                            "period_s": near["period_s"], "amplitude_deg": near["amplitude_deg"],
                                            "pulses_per_wall": near["pulses_per_wall"]}
        pc = entry.get("predicted_cycle")
        if pc and meas.get("valid") and "period_s" in pc:
            entry["difference"] = {"period_s": meas["period_s"] - pc["period_s"],
                                   "period_relative": meas["period_s"] / pc["period_s"] - 1.0,
                                   "amplitude_deg": meas["amplitude_deg"] - pc["amplitude_deg"]}
        section["axes"][x] = entry
    return section, loops


def _dead_band(law) -> float:
    if isinstance(law, BangBangLaw):
        return law.gains.k_db
    if isinstance(law, PwmPdLaw):
        return law.gains.k_db
    return law.params.k_db


def law_figure_title(run: str, law: str, model: str) -> str:
    """Title of ``law_phase_plane.png``: the run first."""
    return f"{run}: law {law} of {model}, switching curves from its parameters, closed loop of the FMU"


def plot_law_phase_planes(section: dict, loops: Mapping[str, dict], out_dir: Path, *, title: str,
                          trajectory: Optional[Mapping[str, np.ndarray]] = None) -> list[str]:
    """``law_phase_plane.png`` (full view and dead-band zoom per axis) and, for the PWPF, ``pwpf_static.png``.

    Returns
    -------
    list of str
        File names written.
    """
    from . import _plt, save_figure

    plt = _plt()
    law = make_law(section["law"], section["parameters"])
    k_db = _dead_band(law)
    fig, axes = plt.subplots(2, 3, figsize=(17, 10))
    styles = {"switch": dict(color="C3", lw=1.4), "saturation": dict(color="C1", lw=1.0, ls="--"),
              "on_off": dict(color="C2", lw=1.0, ls=":"), "dead_band": dict(color="0.4", lw=0.8, ls="-.")}
    for i, x in enumerate(AXES):
        s = loops[x]
        e_all, w_all = s["angle"], s["rate"]
        if trajectory is not None:
            e_all = np.concatenate([e_all, np.asarray(trajectory[f"plant.{ANGLES[i]}"], dtype=float)])
            w_all = np.concatenate([w_all, np.asarray(trajectory[f"plant.w_{x}"], dtype=float)])
        e_max = max(float(np.nanmax(np.abs(e_all))), 3.0 * k_db)
        w_max = max(float(np.nanmax(np.abs(w_all))), 1e-3)
        tail = s["time"] >= 0.5 * s["time"][-1]
        wz = max(float(np.max(np.abs(s["rate"][tail]))) if tail.any() else 0.0, 1e-4)
        views = ((0, 1.1 * e_max, 1.25 * w_max), (1, 1.8 * k_db, 3.0 * wz))
        for row, em, wm in views:
            ax = axes[row, i]
            for c in switching_curves(law, i, 2.0 * em, 2.0 * wm):
                ax.plot(np.degrees(c.e), np.degrees(c.w), label=c.label, **styles[c.kind])
            if trajectory is not None:
                ax.plot(np.degrees(trajectory[f"plant.{ANGLES[i]}"]), np.degrees(trajectory[f"plant.w_{x}"]),
                        color="0.6", lw=0.6, label="run (results.csv)")
            ax.plot(np.degrees(s["angle"]), np.degrees(s["rate"]), color="C0", lw=0.8,
                    label="FMU loop (noise-free, exact axis)")
            ax.set_xlim(-math.degrees(em), math.degrees(em))
            ax.set_ylim(-math.degrees(wm), math.degrees(wm))
            ax.set_xlabel(f"{ANGLES[i]} error [deg]")
            ax.set_ylabel(f"w_{x} [deg/s]")
            ax.set_title(f"axis {x}" + (" - dead band" if row else ""))
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    save_figure(fig, out_dir / "law_phase_plane.png")
    written = ["law_phase_plane.png"]
    if isinstance(law, PwpfLaw):
        sc = section["static_characteristic"]
        fig, ax = plt.subplots(figsize=(7, 5))
        ax.plot(sc["r"], sc["duty"], color="C0")
        ax.axvline(sc["dead_zone_r"], color="C2", ls=":", label="U_on / K_m")
        ax.axvline(sc["saturation_r"], color="C1", ls="--", label="1 + U_off / K_m")
        ax.set_xlabel("constant modulator input r")
        ax.set_ylabel("duty cycle")
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_title(title.split(":")[0] + f": PWPF static characteristic (closed form) of {section['model_name']}")
        save_figure(fig, out_dir / "pwpf_static.png")
        written.append("pwpf_static.png")
    return written
