"""Analysis of a run from its own components: which FMUs, probed how, the loop they make.

:func:`run_components` reads what a results folder says about its system
(``summary.json``: components with their FMU paths and model names, parameters, algorithm,
order, step; or an SSP file given for a CSV that has no summary, e.g. libcosim's), and
:func:`analyse_components` probes each FMU (:mod:`.controller_probe`, :mod:`.components`),
assembles the loop with the run's timing (:mod:`.identified_loop`) and compares our own
components with their analytic models. Whatever cannot be analysed is listed in
``not_analysed`` with the reason; nothing is replaced by our model silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from .components import analytic_plant, compare_plant, identify_estimator, identify_plant
from .controller_probe import ControllerProbe, ProbeOptions, command_map, identify_controller
from .fmi_probe import ProbeError
from .identified_loop import analyse_identified_axis, axis_loop, loop_timing, relay_gains
from .linear import steady_state_kalman
from .results import ANGLES, AXES

try:  # what fmpy raises when an FMI call returns an error status
    from fmpy.fmi1 import FMICallException as _FmiError
except ImportError:  # pragma: no cover - older fmpy
    _FmiError = RuntimeError

#: failures of a component under probing: reported in ``not_analysed``, never raised
_PROBE_FAILURES = (ProbeError, _FmiError, OSError)

__all__ = ["RunComponents", "run_components", "analyse_components", "OUR_MODELS"]

#: model names of our own FMUs, whose analytic models are the reference
OUR_MODELS = {"controller": "BangBangController", "plant": "AirBearingPlant", "estimator": "AttitudeEKF"}


@dataclass
class RunComponents:
    """The system of a run as far as the analysis needs it.

    Attributes
    ----------
    fmus : dict
        Component name -> FMU path (only components whose file is known).
    models : dict
        Component name -> model name as recorded.
    parameters : dict
        Component name -> {variable: value} as the run set them.
    angle_source : str or None
        The component feeding the controller's angle inputs (``"estimator"``, ``"plant"``).
    algorithm, order, step
        The run's master settings (None when not recorded).
    origin : str
        Where this was read from.
    notes : list of str
    """

    fmus: dict = field(default_factory=dict)
    models: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    angle_source: Optional[str] = None
    algorithm: Optional[str] = None
    order: Optional[list] = None
    step: Optional[float] = None
    origin: str = ""
    notes: list = field(default_factory=list)
    aliases: dict = field(default_factory=dict)  # component -> {interface name: the FMU's name} (a name mapping)


def _split_parameters(flat: Mapping[str, Any]) -> dict:
    out: dict = {}
    for key, value in (flat or {}).items():
        comp, _, var = str(key).partition(".")
        if var:
            out.setdefault(comp, {})[var] = value
    return out


def run_components(summary: Optional[Mapping[str, Any]], *, ssp: Optional[Path] = None,
                   algorithm: Optional[str] = None) -> RunComponents:
    """What the run's records say about its components (module docstring).

    Parameters
    ----------
    summary : mapping or None
        ``summary.json`` of the run.
    ssp : Path, optional
        An SSP file holding the system (for a CSV without summary, e.g. from libcosim).
    algorithm : str, optional
        Overrides the recorded algorithm (``"gauss-seidel"`` or ``"jacobi"``).

    Returns
    -------
    RunComponents
    """
    rc = RunComponents()
    gone = []
    if summary:
        system_file = summary.get("system_file")
        for name, comp in (summary.get("components") or {}).items():
            if isinstance(comp, Mapping) and comp.get("fmu"):
                if isinstance(system_file, str) and not Path(comp["fmu"]).is_file():
                    gone.append(name)  # an SSP's FMU, from the run's temporary folder: taken from the SSP again
                    continue
                rc.fmus[name] = Path(comp["fmu"])
                rc.models[name] = comp.get("model")
        rc.parameters = _split_parameters(summary.get("parameters") or {})
        for name, entry in (summary.get("mapping") or {}).items():
            if isinstance(entry, Mapping) and isinstance(entry.get("variables"), Mapping):
                rc.aliases[name] = dict(entry["variables"])
        rc.algorithm = summary.get("algorithm")
        rc.order = summary.get("order")
        step = summary.get("step_s", summary.get("step", summary.get("dt")))
        rc.step = float(step) if isinstance(step, (int, float)) else None
        rc.origin = "summary.json"
        system = summary.get("system")
        if system == "reference" or (system is None and rc.fmus):
            rc.angle_source = "estimator" if "estimator" in rc.fmus else None
        elif ssp is None and isinstance(system_file, str) and Path(system_file).is_file():
            ssp = Path(system_file)
        elif isinstance(system, str) and ssp is None and Path(system).is_file():
            ssp = Path(system)
        if gone and ssp is not None:
            rc.notes.append(f"the run's FMUs ({', '.join(gone)}) were extracted from {ssp} into a temporary "
                            "folder, since removed: taken from the SSP again")
    if ssp is not None:
        from ..ssp import read_ssp

        content = read_ssp(ssp)
        for name, comp in content.system.components.items():
            if name not in rc.fmus and getattr(comp, "path", None) is not None:
                rc.fmus[name] = Path(comp.path)
                rc.models[name] = content.system.info(name).model_name
                rc.parameters.setdefault(name, dict(comp.parameters))
        for conn in content.system.connections:
            if conn.end == f"controller.{ANGLES[0]}":
                rc.angle_source = conn.start.partition(".")[0]
        if content.options is not None:
            rc.step = rc.step or content.options.step
        rc.origin = (rc.origin + " and " if rc.origin else "") + f"SSP {ssp}"
        if not summary:
            rc.algorithm = algorithm or "jacobi"
            rc.notes.append("no summary.json: the run is taken to be libcosim's fixed-step (Jacobi) algorithm"
                            if algorithm is None else f"algorithm {algorithm} as given")
    if algorithm is not None:
        rc.algorithm = algorithm
    if rc.angle_source is None and "estimator" in rc.fmus:
        rc.angle_source = "estimator"
    return rc


def _initial_errors(results: Optional[Mapping[str, np.ndarray]]) -> list[float]:
    """|angle error| at the first row per axis (rad), 50 deg where not recorded."""
    out = []
    for a in ANGLES:
        col = None if results is None else results.get(f"plant.{a}")
        out.append(abs(float(col[0])) if col is not None and len(col) and math.isfinite(col[0]) else math.radians(50.0))
    return out


def _compare_controller(identified: dict, params: Mapping[str, Any], info: dict) -> dict:
    """Identified figures of our controller against its parameters (the run's or the FMU's defaults)."""
    from fmus.controller.law import (DEFAULT_J_MAX, DEFAULT_K_D, DEFAULT_K_DB, DEFAULT_K_P, DEFAULT_T_Q,
                                     automatic_rate_limit)

    def value(name: str, default: float) -> float:
        v = params.get(name, info.get(name))
        return float(v) if v is not None else default

    k_p, k_d, k_db = value("k_p", DEFAULT_K_P), value("k_d", DEFAULT_K_D), value("k_db", DEFAULT_K_DB)
    w_lim = value("w_lim", 0.0) or automatic_rate_limit(value("T_q", DEFAULT_T_Q), value("J_max", DEFAULT_J_MAX))
    out = {"true": {"dead_band_rad": k_db, "switching_slope_per_s": -k_p / k_d, "rate_limit_rad_s": w_lim}}
    for x, e in identified.items():
        if e["kind"] != "relay":
            out[x] = {"kind": e["kind"], "agrees": False}
            continue
        out[x] = {
            "dead_band_error_deg": math.degrees(e["dead_band_rad"] - k_db),
            "slope_relative_error": e["switching_slope_per_s"] / (-k_p / k_d) - 1.0,
            "rate_limit_relative_error": (e["rate_limit_rad_s"] / w_lim - 1.0) if e["rate_limit_rad_s"] else None,
        }
    return out


def analyse_components(rc: RunComponents, results: Optional[Mapping[str, np.ndarray]], *,
                       options: ProbeOptions = ProbeOptions(), map_limits=None) -> dict:
    """Probe the run's FMUs and analyse the loop they make.

    Parameters
    ----------
    rc : RunComponents
    results : mapping or None
        ``results.csv`` columns (for the initial errors).
    options : ProbeOptions
    map_limits : callable, optional
        ``map_limits(axis, identified_entry) -> {"full": (e0, e1, w0, w1), "zoom": ...}`` (rad,
        rad/s): the views of the command maps to draw.

    Returns
    -------
    dict
        ``controller``, ``plant``, ``estimator``, ``timing``, ``loop`` (per axis),
        ``not_analysed`` and, for drawing, ``_maps`` and ``_loops`` (not JSON; removed by
        the caller).
    """
    step = rc.step or 0.05
    out: dict = {"not_analysed": [], "origin": rc.origin, "notes": list(rc.notes)}
    if rc.step is None:
        out["notes"].append("the run's step is not recorded: 0.05 s assumed")
    # controller
    ctrl = None
    probe: Optional[ControllerProbe] = None
    if "controller" in rc.fmus:
        try:
            ctrl, probe = identify_controller(rc.fmus["controller"], rc.parameters.get("controller", {}), step,
                                              options=options, aliases=rc.aliases.get("controller"))
        except _PROBE_FAILURES as exc:
            out["not_analysed"].append({"component": "controller", "fmu": str(rc.fmus["controller"]),
                                        "what": "the control law (no map, no identified figures, no loop)",
                                        "why": str(exc)})
    else:
        out["not_analysed"].append({"component": "controller", "what": "the control law",
                                    "why": "the run's records name no controller FMU"})
    maps: dict = {}
    if probe is not None:
        try:
            if map_limits:
                for i, x in enumerate(AXES):
                    maps[x] = {view: command_map(probe, i, lim, options.map_points)
                               for view, lim in map_limits(i, ctrl["identified"][x]).items()}
            ctrl["timing"]["evaluations"] = probe.evaluations
        finally:
            probe.session.close()
        if rc.models.get("controller") == OUR_MODELS["controller"] or ctrl["model_name"] == OUR_MODELS["controller"]:
            info = {}
            try:
                from ..master import load_fmu_info

                fi = load_fmu_info(rc.fmus["controller"], "controller")
                info = {n: float(v.start) for n, v in fi.variables.items()
                        if v.causality == "parameter" and v.type == "Real" and v.start is not None}
            except Exception:  # noqa: BLE001 - the comparison is optional
                pass
            ctrl["against_parameters"] = _compare_controller(ctrl["identified"], rc.parameters.get("controller", {}), info)
    out["controller"] = ctrl
    # plant
    plant = None
    if "plant" in rc.fmus:
        U = 1.0
        if ctrl is not None:
            amps = [e["amplitude"] for e in ctrl["identified"].values() if e["kind"] == "relay"]
            U = amps[0] if amps else 1.0
        try:
            plant = identify_plant(rc.fmus["plant"], rc.parameters.get("plant", {}), step, amplitude=U)
        except _PROBE_FAILURES as exc:
            out["not_analysed"].append({"component": "plant", "fmu": str(rc.fmus["plant"]),
                                        "what": "the plant's linearisation (so no loop)", "why": str(exc)})
    else:
        out["not_analysed"].append({"component": "plant", "what": "the plant", "why": "no plant FMU recorded"})
    if plant is not None and plant["model_name"] == OUR_MODELS["plant"]:
        p = rc.parameters.get("plant", {})
        from ..master import load_fmu_info

        fi = load_fmu_info(rc.fmus["plant"], "plant")

        def pv(name: str) -> float:
            return float(p.get(name, fi.variables[name].start))

        J = (pv("J_xx"), pv("J_yy"), pv("J_zz"))
        ana = analytic_plant(pv("T_q"), J, step, plant["pulse_amplitude"])
        plant["analytic"] = {"T_q_Nm": pv("T_q"), "J_axes_kgm2": J, **ana}
        plant["relative_difference_from_analytic"] = compare_plant(plant, ana)
        plant["agrees_within_1e-6"] = all(v <= 1e-6 for v in plant["relative_difference_from_analytic"].values())
        plant["note"] = ("about u = 0 the angle gain per step is T_q h^2 / J (a duty cycle from the start of the "
                         "step), twice the zero-order-hold value; a full pulse gives the zero-order-hold T_q h^2 / (2 J)")
    out["plant"] = plant
    # estimator
    est = None
    if rc.angle_source == "estimator" and "estimator" in rc.fmus:
        eparams = rc.parameters.get("estimator", {})
        try:
            est = identify_estimator(rc.fmus["estimator"], eparams, step)
        except _PROBE_FAILURES as exc:
            out["not_analysed"].append({"component": "estimator", "fmu": str(rc.fmus["estimator"]),
                                        "what": "the estimator's steady-state response (the loop is not closed "
                                                "through it)", "why": str(exc)})
        if est is not None and not any(abs(a["b_y"]) + abs(a["feedthrough_y"]) > 1e-9 for a in est["axes"].values()):
            out["not_analysed"].append({"component": "estimator", "fmu": str(rc.fmus["estimator"]),
                                        "what": "the estimator's response to the measured angle",
                                        "why": "its estimate does not respond to meas_phi .. meas_psi (measurement "
                                               f"{eparams.get('measurement', '?')}: angles from other inputs)"})
            est = None
        if est is not None and est["model_name"] == OUR_MODELS["estimator"]:
            variant = eparams.get("variant", "FKEq")
            q_noise = eparams.get("q_noise", "density")
            tuning = eparams.get("tuning", "document")
            if variant == "FKEq" and tuning == "document" and eparams.get("measurement", "euler") == "euler":
                kf = steady_state_kalman(step, q_noise=q_noise)
                est["analytic"] = {"model": f"per-axis steady-state Kalman filter (control.dlqe), Q {q_noise}",
                                   "gain_K": kf.gain}
                est["relative_difference_of_K"] = {x: a["gain_K"] / kf.gain - 1.0 for x, a in est["axes"].items()}
            else:
                est["analytic"] = {"model": f"none for variant {variant}, tuning {tuning} (the analytic filter is "
                                            "FKEq with the document's tuning)"}
    elif rc.angle_source not in (None, "estimator"):
        out["notes"].append(f"the controller's angle comes from {rc.angle_source}: no estimator in the loop")
    out["estimator"] = est
    # timing and loop
    timing = loop_timing(rc.algorithm, rc.order, ctrl["timing"] if ctrl else None, est)
    out["timing"] = timing
    loops: dict = {}
    lin_loops: dict = {}
    if ctrl is not None and plant is not None:
        e0 = _initial_errors(results)
        for i, x in enumerate(AXES):
            entry = ctrl["identified"][x]
            loops[x] = analyse_identified_axis(entry, plant, est, timing, i, e0=e0[i])
            if entry["kind"] == "relay":
                g = relay_gains(entry, e0[i])
                if "df_max" in g:
                    lin_loops[x] = (axis_loop(plant, est, timing, i, g["df_max"][0], g["df_max"][1], gain="pulse"),
                                    "relay at its largest DF gain")
            elif entry["kind"] == "continuous":
                gg = entry["gains"]
                lin_loops[x] = (axis_loop(plant, est, timing, i, gg["k_angle_per_rad"], gg["k_rate_per_rad_s"],
                                          gain="tangent"), "linear gains")
    elif ctrl is not None:
        out["not_analysed"].append({"component": "loop", "what": "margins, poles, predicted cycles",
                                    "why": "the plant could not be linearised"})
    out["loop"] = loops
    out["_maps"] = maps
    out["_loops"] = lin_loops
    return out
