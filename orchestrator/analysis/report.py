"""The headline of an analysis and its Markdown report (``analysis.md``).

:func:`headline` picks, per axis, the figures a person reads first from the full report
(margins, crossover, closed-loop poles, predicted and measured limit cycle);
:func:`markdown` writes them with the identified controller, the timing assumed, the
agreement of our components with their analytic models and what could not be analysed.
Degrees for people, SI in ``analysis.json``.
"""

from __future__ import annotations

import math
from typing import Optional

from .results import AXES

__all__ = ["headline", "markdown", "headline_lines"]


def _deg(x: Optional[float], digits: int = 3) -> str:
    return "-" if x is None else f"{math.degrees(x):.{digits}g}"


def _num(x, fmt: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return format(x, fmt)


def headline(report: dict) -> dict:
    """Per-axis headline figures (JSON-ready) from the full report."""
    out: dict = {}
    loop = report.get("loop") or {}
    ctrl = report.get("controller") or {}
    measured = (report.get("limit_cycle") or {}).get("measured_from_results") or {}
    ref = (report.get("linear") or {}).get("loops") or {}
    for x in AXES:
        h: dict = {}
        ident = (ctrl.get("identified") or {}).get(x)
        if ident:
            h["kind"] = ident["kind"]
            h["dead_band_deg"] = math.degrees(ident["dead_band_rad"]) if ident.get("dead_band_rad") is not None else None
            h["switching_slope_per_s"] = ident.get("switching_slope_per_s")
            h["rate_limit_deg_s"] = math.degrees(ident["rate_limit_rad_s"]) if ident.get("rate_limit_rad_s") else None
        la = loop.get(x)
        if la and la.get("loops"):
            name = "df_max" if "df_max" in la["loops"] else next(iter(la["loops"]))
            m = la["loops"][name]
            h["linear_equivalent"] = name
            h["gain_margin"] = m.get("gain_margin")
            h["phase_margin_deg"] = m.get("phase_margin_deg")
            h["gain_crossover_rad_s"] = m.get("gain_crossover_rad_s")
            h["closed_loop_poles_z"] = m.get("closed_loop_poles_z")
            h["stable"] = m.get("stable")
            sim = la.get("simulated_limit_cycle") or {}
            if sim.get("valid"):
                h["predicted_cycle"] = {"period_s": sim["period_s"], "amplitude_deg": sim["amplitude_deg"],
                                        "by": "the identified loop simulated noise-free with the run's delays"}
            sl = la.get("switching_line_prediction")
            if sl:
                h["switching_line_cycle"] = {"period_s": sl["period_s"], "amplitude_deg": sl["amplitude_deg"]}
            df = la.get("describing_function") or {}
            if df.get("verdict"):
                h["describing_function"] = df["verdict"]
        elif la and la.get("harmonic_balance"):
            hb = la["harmonic_balance"]
            h["linear_equivalent"] = "none (kind other): measured describing function"
            if hb["verdict"].startswith("a cycle"):
                h["predicted_cycle"] = {"period_s": 2.0 * math.pi / hb["omega_rad_s"], "amplitude_deg": hb["amplitude_deg"],
                                        "by": f"harmonic balance on the measured describing function (coarse grid, "
                                              f"|1 + N G| = {hb['min_residual']:.2g})"}
            h["describing_function"] = hb["verdict"]
        elif x in ref:
            m = ref[x].get("df_max", {}).get("filter_density") or ref[x].get("unit", {}).get("no_filter", {})
            h["linear_equivalent"] = "reference: built-in law from its parameters (not probed)"
            h["gain_margin"] = m.get("gain_margin")
            h["phase_margin_deg"] = m.get("phase_margin_deg")
            h["gain_crossover_rad_s"] = m.get("gain_crossover_rad_s")
            h["closed_loop_poles_z"] = m.get("closed_loop_poles_z")
            h["stable"] = m.get("stable")
        mm = measured.get(x)
        if mm and mm.get("valid"):
            h["measured_cycle"] = {"period_s": mm["period_s"], "amplitude_deg": mm["amplitude_deg"]}
        elif mm is not None:
            h["measured_cycle"] = {"note": mm.get("note", "not measured")}
        out[x] = h
    return out


def _poles(p) -> str:
    if not p:
        return "-"
    return ", ".join(f"{abs(complex(*z)):.4f}" + (f"∠{math.degrees(math.atan2(z[1], z[0])):.2f}°" if abs(z[1]) > 1e-12
                                                  else "") for z in p)


def headline_lines(report: dict) -> list[str]:
    """The headline as lines of text (what ``airbearing analyse`` prints)."""
    lines = []
    ctrl = report.get("controller") or {}
    src = (f"controller {ctrl.get('model_name')} probed through FMI ({ctrl.get('fmu')})"
           if ctrl.get("source") == "probed FMU" else f"controller not probed: {ctrl.get('reason', '?')}")
    lines.append(f"{report.get('run', '?')}: {src}")
    t = report.get("timing") or {}
    if t:
        lines.append(f"timing: {t.get('algorithm')}" + (" (assumed)" if t.get("algorithm_assumed") else "")
                     + f", controller delay {t.get('controller_delay_steps')} step(s), estimator direct path "
                     + ("late" if t.get("estimator_direct_path_late") else "in step"))
    for x, h in (report.get("headline") or {}).items():
        parts = [f"axis {x}:"]
        if "kind" in h:
            parts.append(f"{h['kind']}, dead band {_num(h.get('dead_band_deg'), '.4g')} deg, slope "
                         f"{_num(h.get('switching_slope_per_s'), '.4g')} 1/s, rate limit {_num(h.get('rate_limit_deg_s'), '.4g')} deg/s;")
        parts.append(f"GM {_num(h.get('gain_margin'))}, PM {_num(h.get('phase_margin_deg'), '.4g')} deg, crossover "
                     f"{_num(h.get('gain_crossover_rad_s'))} rad/s, |poles z| {_poles(h.get('closed_loop_poles_z'))};")
        pc, mc = h.get("predicted_cycle"), h.get("measured_cycle")
        parts.append("cycle predicted " + (f"{pc['period_s']:.3g} s / {pc['amplitude_deg']:.3g} deg" if pc else "-")
                     + ", measured " + (f"{mc['period_s']:.3g} s / {mc['amplitude_deg']:.3g} deg"
                                        if mc and "period_s" in mc else (mc or {}).get("note", "-")))
        lines.append(" ".join(parts))
    p = report.get("plant") or {}
    if p.get("relative_difference_from_analytic"):
        worst = max(p["relative_difference_from_analytic"].values())
        lines.append(f"plant {p['model_name']} (FMU) against the analytic duty-cycle model: largest relative difference "
                     f"{worst:.2g} ({'within' if worst <= 1e-6 else 'NOT within'} 1e-6)")
    elif p:
        lines.append(f"plant {p['model_name']}: linearised from its FMU (foreign: no analytic model to compare)")
    e = report.get("estimator") or {}
    if e.get("relative_difference_of_K"):
        worst = max(abs(v) for v in e["relative_difference_of_K"].values())
        lines.append(f"estimator {e['model_name']} (FMU) steady-state gain K = {e['axes']['x']['gain_K']:.6g} against "
                     f"dlqe {e['analytic']['gain_K']:.6g}: largest relative difference {worst:.2g}")
    for item in report.get("not_analysed") or []:
        lines.append(f"NOT ANALYSED: {item['component']}: {item['what']}: {item['why']}")
    return lines


def markdown(report: dict) -> str:
    """``analysis.md``: the headline table, the identified controller, timing, components, gaps."""
    run = report.get("run", "?")
    L = [f"# Loop analysis: {run}", ""]
    src = report.get("source", {})
    L.append(f"Results: `{src.get('path', 'none (chapter-6 defaults)')}`.")
    ctrl = report.get("controller") or {}
    if ctrl.get("source") == "probed FMU":
        L.append(f"Controller: **{ctrl['model_name']}**, probed through FMI (`{ctrl['fmu']}`), "
                 f"{ctrl['timing']['probe']}; state restored by {ctrl['restore']}; "
                 f"resolution {ctrl['resolution']['angle_deg']:.3g} deg, {ctrl['resolution']['rate_deg_s']:.3g} deg/s.")
    else:
        L.append(f"Controller: not probed ({ctrl.get('reason', '?')}); the figures below are the built-in law's "
                 "from its parameters, which may not be the run's controller.")
    L += ["", "## Headline per axis", "",
          "| axis | law | dead band [deg] | slope [1/s] | rate limit [deg/s] | linear equivalent | GM | PM [deg] | "
          "crossover [rad/s] | closed-loop poles, abs(z) | predicted cycle | measured cycle |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x, h in (report.get("headline") or {}).items():
        pc, mc = h.get("predicted_cycle"), h.get("measured_cycle")
        L.append("| " + " | ".join([
            x, h.get("kind", "built-in (assumed)"), _num(h.get("dead_band_deg")), _num(h.get("switching_slope_per_s")),
            _num(h.get("rate_limit_deg_s")), str(h.get("linear_equivalent", "-")), _num(h.get("gain_margin")),
            _num(h.get("phase_margin_deg")), _num(h.get("gain_crossover_rad_s")), _poles(h.get("closed_loop_poles_z")),
            f"{pc['period_s']:.3g} s, {pc['amplitude_deg']:.3g} deg" if pc else "-",
            f"{mc['period_s']:.3g} s, {mc['amplitude_deg']:.3g} deg" if mc and "period_s" in mc else "-"]) + " |")
    t = report.get("timing")
    if t:
        L += ["", "## Timing assumed", "", f"Algorithm **{t['algorithm']}**"
              + (" (assumed: not recorded)" if t.get("algorithm_assumed") else f" ({t['algorithm_source']})")
              + (f", order {', '.join(t['order'])}" if t.get("order") else "") + "."]
        for link in t["links"]:
            delay = link.get("delay_steps", "late" if link.get("direct_path_late") else 0)
            L.append(f"- {link['link']}: {delay}: {link['why']}")
    comp = []
    p = report.get("plant")
    if p and p.get("relative_difference_from_analytic"):
        d = p["relative_difference_from_analytic"]
        comp.append(f"- plant {p['model_name']}: FMU against the analytic duty-cycle discretisation, largest relative "
                    f"difference Phi {d['Phi']:.2g}, Gamma (about u = 0) {d['Gamma_tangent']:.2g}, Gamma (full pulse) "
                    f"{d['Gamma_pulse']:.2g}: " + ("agree within 1e-6" if p.get("agrees_within_1e-6") else "DIFFER"))
    elif p:
        comp.append(f"- plant {p['model_name']}: linearised from its FMU (no analytic model of a foreign plant)")
    e = report.get("estimator")
    if e:
        rel = e.get("relative_difference_of_K")
        ks = ", ".join(f"{x} {a['gain_K']:.6g}" for x, a in e["axes"].items())
        comp.append(f"- estimator {e['model_name']}: steady-state gain K from its FMU {ks}"
                    + (f"; analytic {e['analytic']['gain_K']:.6g}, largest relative difference "
                       f"{max(abs(v) for v in rel.values()):.2g}" if rel else f"; {e.get('analytic', {}).get('model', '')}"))
    c = ctrl.get("against_parameters")
    if c:
        for x in AXES:
            cx = c.get(x, {})
            if "dead_band_error_deg" in cx:
                comp.append(f"- controller axis {x}: identified minus parameters: dead band {cx['dead_band_error_deg']:+.4f} deg, "
                            f"slope {100 * cx['slope_relative_error']:+.3f} %, rate limit "
                            + (f"{100 * cx['rate_limit_relative_error']:+.3f} %" if cx["rate_limit_relative_error"] is not None else "-"))
    if comp:
        L += ["", "## Our components against their analytic models", ""] + comp
    if report.get("law") is not None:
        L += ["", "## The law", ""] + [f"- {ln.strip()}" for ln in law_lines(report)]
    gaps = report.get("not_analysed") or []
    if gaps:
        L += ["", "## Not analysed", ""] + [f"- **{g['component']}**: {g['what']}: {g['why']}" for g in gaps]
    notes = report.get("notes") or []
    if notes:
        L += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    L += ["", "Figures: " + ", ".join(f"`{f}`" for f in report.get("figures", [])), ""]
    return "\n".join(L)


def law_lines(report: dict) -> list[str]:
    """The law part as lines of text: per axis the prediction beside the FMU loop's measured cycle."""
    law = report.get("law") or {}
    if not law.get("law") or "axes" not in law:
        return [f"law: {law.get('note', 'not analysed')}"]
    lines = [f"law {law['law']} of {law.get('model_name')}: switching curves from its parameters; closed loop of the "
             f"FMU, noise-free, {law['fmu_loop']['duration_s']:.0f} s per axis"]
    if law.get("note"):
        lines.append(f"  note: {law['note']}")
    for x, a in law["axes"].items():
        parts = [f"  axis {x}:"]
        gain = a.get("equivalent_linear_gain")
        if gain:
            m = gain["margins"]
            parts.append(f"linear inside saturation (duty {gain['duty_per_rad']:.4g}/rad, {gain['duty_per_rad_s']:.4g} "
                         f"s/rad; wn {gain['natural_frequency_rad_s']:.3g} rad/s, zeta {_num(gain['damping'], '.3g')}; "
                         f"GM {_num(m.get('gain_margin'))}, PM {_num(m.get('phase_margin_deg'), '.4g')} deg);")
        for key, verdict in (a.get("describing_function") or {}).items():
            parts.append(f"DF {key.replace('_', ' ')}: {verdict.split(':')[0]};")
        pc, mc, diff = a.get("predicted_cycle"), a.get("measured_cycle") or {}, a.get("difference")
        pred = (f"{pc['period_s']:.4g} s / {pc['amplitude_deg']:.4g} deg" if pc and "period_s" in pc else "none")
        if pc and pc.get("period_bounds_s"):
            pred += f" (period {pc['period_bounds_s'][0]:.3g}-{pc['period_bounds_s'][1]:.3g} s)"
        meas = (f"{mc['period_s']:.4g} s / {mc['amplitude_deg']:.4g} deg, {mc['firings_per_minute']:.3g} firings/min"
                if mc.get("valid") else "no cycle (" + mc.get("note", "") + ")")
        if mc.get("valid") and not mc.get("settled", True):
            meas += " NOT SETTLED (" + mc["note"] + ")"
        parts.append(f"cycle predicted {pred}, measured {meas}")
        if diff:
            parts.append(f"(difference {diff['period_s']:+.3g} s = {100 * diff['period_relative']:+.2g} %, "
                         f"{diff['amplitude_deg']:+.2g} deg)")
        lines.append(" ".join(parts))
    return lines
