"""The analysis of each control law (issue #20 point 4): switching curves, describing functions and
linear gains on hand-computed cases, the PWPF's predicted cycle against the FMU's closed loop, and
``airbearing analyse`` on every law and on a controller without a ``law`` parameter."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fmus.controller.laws import make_law
from fmus.controller.pwm import pwm_pd_duty
from fmus.controller.time_optimal import time_optimal_axis
from orchestrator.analysis.law_analysis import (early_braking_error, predict_pwpf_cycle, pwm_equivalent_loop,
                                                relay_df, saturation_df, saturation_verdict, switching_curves)
from orchestrator.analysis.law_report import read_law

DEG = math.pi / 180.0
H = 0.05
T_Q = 0.0445
J = (2.21, 1.91, 2.17)
_ROOT = Path(__file__).resolve().parents[1]

_DEFAULTS = {"k_p": 0.14, "k_d": 0.805, "k_db": 1 * DEG, "w_lim": 0.0, "T_q": T_Q, "J_max": 2.21, "k_u": 100.0,
             "t_on_min": 0.01, "sample_time": H, "pwpf_K_m": 4.0, "pwpf_tau": 0.5, "pwpf_U_on": 0.45,
             "pwpf_U_off": 0.15, "alpha_scale": 0.8, "w_db": 0.15 * DEG, "rate_gain": 0.1, "J_xx": J[0], "J_yy": J[1],
             "J_zz": J[2]}


def _law(name: str, **changes):
    return make_law(name, {**_DEFAULTS, **changes})


def _curve(curves, word: str):
    return next(c for c in curves if word in c.label)


# --- switching curves ---------------------------------------------------------------------------

def test_bang_bang_switching_line_rate_limit_and_dead_band():
    law = _law("bang_bang", w_lim=2 * DEG)
    curves = switching_curves(law, 0, 60 * DEG, 10 * DEG)
    line = _curve(curves, "switching line")
    ok = np.isfinite(line.e) & (np.abs(line.w) < 2 * DEG)
    assert np.allclose(line.w[ok], -(0.14 / 0.805) * line.e[ok], rtol=1e-12, atol=0.0)
    assert np.nanmin(np.abs(line.e)) > 1 * DEG  # only outside the dead band
    assert np.nanmax(np.abs(_curve(curves, "rate limit").w)) == pytest.approx(2 * DEG, rel=1e-15)
    assert set(np.abs(_curve(curves, "dead band").e[np.isfinite(_curve(curves, "dead band").e)])) == {1 * DEG}


def test_pwm_pd_saturation_and_minimum_on_time_lines_bound_the_duty_cycle():
    law = _law("pwm_pd")
    curves = switching_curves(law, 0, 10 * DEG, 5 * DEG)
    g = law.gains
    for word, level in (("saturation", 1.0), ("minimum on-time", g.duty_min)):
        c = _curve(curves, word)
        k = np.flatnonzero(np.isfinite(c.e) & (c.e > 3 * DEG))[0]
        e, w = float(c.e[k]), float(c.w[k])
        assert abs(g.k_u * (g.k_p * e + g.k_d * w)) == pytest.approx(level, rel=1e-9)
        # the law's own duty cycle: at the level just beyond and just inside (1e-4 rad/s either side)
        beyond, inside = abs(pwm_pd_duty(e, w + 1e-4, g)), abs(pwm_pd_duty(e, w - 1e-4, g))
        if word == "saturation":
            assert beyond == 1.0 and inside < 1.0
        else:
            assert inside == 0.0 and beyond > 0.0


def test_pwpf_on_and_always_on_lines_are_the_static_characteristic_thresholds():
    law = _law("pwpf")
    p = law.params
    curves = switching_curves(law, 0, 10 * DEG, 5 * DEG)
    for word, r in (("pulses start", 0.45 / 4.0), ("always on", 1.0 + 0.15 / 4.0)):
        c = _curve(curves, word)
        ok = np.isfinite(c.e)
        s = p.k_p * c.e[ok] + p.k_d * c.w[ok]
        assert np.allclose(np.abs(s), r / 100.0, rtol=1e-9)


def test_time_optimal_curve_and_early_braking_boundary_agree_with_the_law():
    law = _law("time_optimal")
    p = law.params
    alpha, alpha_true = p.alpha[0], p.alpha_true[0]
    assert alpha == pytest.approx(0.8 * T_Q / J[0], rel=1e-15)
    curve = _curve(switching_curves(law, 0, 60 * DEG, 5 * DEG), "alpha)")
    k = 100
    assert curve.e[k] == pytest.approx(curve.w[k] ** 2 / (2 * alpha), rel=1e-12)  # e = -w|w|/(2 alpha), w < 0
    # the law brakes just inside the one-step-early boundary and accelerates just outside it
    w = -2.0 * DEG
    e_b = early_braking_error(w, alpha, alpha_true, H)
    hand = (2.0 * DEG + alpha_true * H) ** 2 / (2 * alpha) + 2.0 * DEG * H + 0.5 * alpha_true * H ** 2
    assert e_b == pytest.approx(hand, rel=1e-15)
    d_in, _ = time_optimal_axis(e_b * (1 - 1e-6), w, (False, w), alpha, alpha_true, p)
    d_out, _ = time_optimal_axis(e_b * (1 + 1e-6), w, (False, w), alpha, alpha_true, p)
    assert d_out == -1.0  # full torque towards the reference
    assert d_in > 0.0  # braking (against the negative rate)


# --- describing functions and linear gains -------------------------------------------------------

def _numeric_df(A: float, U: float, on: float, off: float, n: int) -> complex:
    """First harmonic of the relay's output for x = A sin(t), by quadrature over one period."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    x = A * np.sin(t)
    y = np.zeros(n)
    state = 0.0
    for _ in range(2):  # the second period is periodic
        for k in range(n):
            if (state > 0.0 and x[k] <= off) or (state < 0.0 and x[k] >= -off):
                state = 0.0
            if state == 0.0 and abs(x[k]) >= on:
                state = math.copysign(U, x[k])
            y[k] = state
    return complex(2.0 / n * np.sum(y * np.sin(t)), 2.0 / n * np.sum(y * np.cos(t))) / A


@pytest.mark.parametrize("A, on, off", [(1.0, 0.0, 0.0), (2.0, 0.5, 0.5), (2.0, 0.8, 0.3), (1.5, 0.4, -0.4)],
                         ids=["ideal", "dead_zone", "dead_zone_hysteresis", "pure_hysteresis"])
def test_relay_describing_function_closed_form_matches_quadrature(A, on, off):
    closed = relay_df(A, 1.0, on, off)
    numeric = _numeric_df(A, 1.0, on, off, n=20_000)
    assert abs(closed - numeric) < 2e-3  # quadrature on 20 000 points: switching instants to 3e-4 rad
    if on == off == 0.0:
        assert closed == pytest.approx(4.0 / (math.pi * A), rel=1e-15)


def test_saturation_describing_function_hand_value():
    assert saturation_df(0.5, 1.0) == 1.0
    assert saturation_df(2.0, 1.0) == pytest.approx(1.0 / 3.0 + math.sqrt(3.0) / (2.0 * math.pi), rel=1e-14)


def test_pwm_pd_equivalent_loop_has_the_hand_computed_poles_and_no_predicted_cycle():
    law = _law("pwm_pd")
    g = law.gains
    alpha = T_Q / J[0]
    L = pwm_equivalent_loop(law, alpha, H)
    import control as ct

    A = np.array([[1.0, H], [0.0, 1.0]]) - np.array([[alpha * H * H], [alpha * H]]) @ np.array(
        [[g.k_u * g.k_p, g.k_u * g.k_d]])
    assert np.allclose(np.sort_complex(ct.feedback(L, 1).poles()), np.sort_complex(np.linalg.eigvals(A)), atol=1e-12)
    assert not saturation_verdict(L)["predicted"]
    # fifty times the gains: the sampled loop crosses the negative real axis left of -1 (unstable, GM < 1)
    hot = pwm_equivalent_loop(_law("pwm_pd", k_u=5000.0), alpha, H)
    v = saturation_verdict(hot)
    assert v["predicted"] and min(c[1] for c in v["real_axis_crossings"]) < -1.0


def test_law_read_from_parameters_or_skipped_with_a_note():
    law, sec = read_law({**_DEFAULTS, "law": "bang_bang"}, {"law": "pwpf", "pwpf_tau": 0.3})
    assert sec["law"] == "pwpf" and law.params.tau == 0.3  # the run's value wins
    law, sec = read_law({"gain_angle": 6.0}, {})
    assert law is None and "no 'law' parameter" in sec["note"] and "skipped" in sec["note"]
    law, sec = read_law({**_DEFAULTS, "law": "fuzzy"}, {})
    assert law is None and "'fuzzy' is not one of" in sec["note"]


# --- the PWPF cycle, predicted and measured on the FMU --------------------------------------------

@pytest.mark.integration
def test_pwpf_cycle_predicted_by_the_wall_map_matches_the_fmu_loop(controller_fmu):
    """Period within 0.2 % and amplitude within 0.005 deg of the nearest stable or neutral predicted cycle.

    The measured period is the mean spacing of upward zero crossings on the 0.05 s grid over the
    second half of 1000 s (about 8 cycles: each crossing is late by less than one step, so the
    mean is within ~h / 8 = 0.006 s); the prediction averages the wall map over 8 sample phases
    where the real cycle has its own sequence of phases (seen: below 0.03 %). A wrong pulse count
    per wall or a wrong filter or plant model moves the period by more than 10 % (the predicted
    cycles of one axis lie 10-60 % apart), so 0.2 % (0.1 s) separates the two. The amplitude is
    quantised by the last sample outside: w h < 0.005 deg at these speeds.
    """
    from orchestrator.analysis.fmi_probe import FmuSession
    from orchestrator.analysis.law_report import simulate_fmu_axis
    from orchestrator.analysis.limit_cycle import measure_limit_cycle

    params = {k: v for k, v in _DEFAULTS.items()}
    law = make_law("pwpf", params)
    session = FmuSession(controller_fmu, "controller", {**params, "law": "pwpf"})
    try:
        session.save()
        starts = [(-50 * DEG, -3 * DEG), (28 * DEG, 1.5 * DEG), (40 * DEG, 5 * DEG)]
        for i, (e0, w0) in enumerate(starts):
            alpha = T_Q / J[i]
            s = simulate_fmu_axis(session, i, e0, w0, alpha, H, 1000.0)
            m = measure_limit_cycle(s["time"], s["angle"], s["rate"], s["command"], law.params.k_db, after=500.0)
            assert m["valid"]
            cycles = [c for c in predict_pwpf_cycle(law.params, alpha)["cycles"] if c["stable"] != "unstable"]
            near = min(cycles, key=lambda c: abs(c["period_s"] - m["period_s"]))
            assert m["period_s"] == pytest.approx(near["period_s"], rel=2e-3)
            assert m["amplitude_deg"] == pytest.approx(math.degrees(near["amplitude_rad"]), abs=5e-3)
    finally:
        session.close()


# --- the command line on every law -------------------------------------------------------------------

@pytest.fixture(scope="module")
def law_runs(tmp_path_factory, built_fmus, fmu_dir) -> dict[str, Path]:
    """The chapter-6 manoeuvre under each law, 20 s (the FMU loop of the analysis runs its own 1000 s)."""
    from orchestrator.experiment import run_scenario
    from orchestrator.scenario import load_scenario

    base = tmp_path_factory.mktemp("law_runs")
    out = {}
    for law, name in (("pwm_pd", "law_pwm_pd"), ("pwpf", "law_pwpf"), ("time_optimal", "law_time_optimal")):
        scenario = load_scenario(_ROOT / "orchestrator" / "scenarios" / f"{name}.toml").with_overrides(stop_time=20.0)
        outcome = run_scenario(scenario, base / law, fmu_dir=fmu_dir, plots=False)
        assert outcome.error is None
        out[law] = base / law
    return out


@pytest.mark.integration
@pytest.mark.parametrize("law", ["pwm_pd", "pwpf", "time_optimal"])
def test_cli_analyses_each_law(law, law_runs, tmp_path, capsys):
    """The CLI on bang_bang is checked in test_analysis_probe.py (its runs are already there)."""
    from orchestrator.cli import main

    out = tmp_path / "a"
    assert main(["analyse", str(law_runs[law]), "--out", str(out), "--no-reference"]) == 0
    printed = capsys.readouterr().out
    assert f"law {law} of BangBangController" in printed
    report = json.loads((out / "analysis.json").read_text())
    section = report["law"]
    assert section["law"] == law and set(section["axes"]) == {"x", "y", "z"}
    assert "law_phase_plane.png" in report["figures"] and (out / "law_phase_plane.png").stat().st_size > 20_000
    assert section["figure_title"].startswith(f"{report['run']}: law {law}")
    for x, a in section["axes"].items():
        assert "describing_function" in a and "measured_cycle" in a
    if law == "pwpf":
        assert (out / "pwpf_static.png").is_file()
        for a in section["axes"].values():
            assert abs(a["difference"]["period_relative"]) < 2e-3  # test above for the tolerance
        assert "difference" in printed
    if law == "pwm_pd":
        assert all("no limit cycle predicted" in a["describing_function"]["saturation_and_dead_zone"]
                   for a in section["axes"].values())


@pytest.mark.integration
def test_controller_without_law_parameter_gets_a_one_line_note(tmp_path, built_fmus):
    from pythonfmu.builder import FmuBuilder

    from orchestrator.analysis.law_report import analyse_law

    fmu = Path(FmuBuilder.build_FMU(Path(__file__).parent / "fmus_for_tests" / "ot_pd_controller.py", dest=tmp_path,
                                    project_files=[]))
    sys.modules.pop("ot_pd_controller", None)
    section, loops = analyse_law(fmu, None, None, {}, step=H, initial_states=[(0.0, 0.0)] * 3)
    assert loops == {} and section["law"] is None and section["model_name"] == "OtSaturatedPD"
    assert "no 'law' parameter" in section["note"] and "\n" not in section["note"]
