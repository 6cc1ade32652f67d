"""Loop analysis from the FMUs themselves (issue #18): probed controllers, identified plant and
estimator, the loop with the run's timing, the report and the command line.

The swapped controllers are small pythonfmu files in ``tests/fmus_for_tests``: a relay with a
half-degree dead band, switching slope -0.4 1/s and a 10 deg/s rate limit that computes in
``doStep`` and has no FMU state functions; a saturated PD with direct feedthrough; a
time-optimal relay whose switching curve is a parabola. Their margins are checked against
loops built by hand here with python-control from their true laws.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import control as ct

from orchestrator.analysis import analyse
from orchestrator.analysis.components import analytic_plant, compare_plant, identify_estimator, identify_plant
from orchestrator.analysis.controller_probe import identify_controller
from orchestrator.analysis.identified_loop import loop_timing
from orchestrator.analysis.linear import loop_margins, loop_transfer, steady_state_kalman
from orchestrator.analysis.results import LoopParameters

pytestmark = pytest.mark.integration

_SOURCES = Path(__file__).parent / "fmus_for_tests"
_SCENARIO = Path(__file__).resolve().parents[1] / "orchestrator" / "scenarios" / "deadband_limit_cycle.toml"
H = 0.05
J = (2.21, 1.91, 2.17)
T_Q = 0.0445
RES_ANGLE = math.radians(0.01)  # probe resolution
RES_RATE = math.radians(0.01)

RELAY = {"band": math.radians(0.5), "tau": 2.5, "omega_max": math.radians(10.0)}
PD = {"gain_angle": 6.0, "gain_rate": 30.0, "limit": 1.0}


@pytest.fixture(scope="module")
def test_controllers(tmp_path_factory) -> dict[str, Path]:
    from pythonfmu.builder import FmuBuilder

    dest = tmp_path_factory.mktemp("probe_fmus")
    out = {}
    for key, script in (("relay", "ot_relay_controller.py"), ("pd", "ot_pd_controller.py"),
                        ("parabolic", "ot_parabolic_controller.py")):
        out[key] = Path(FmuBuilder.build_FMU(_SOURCES / script, dest=dest, project_files=[]))
        sys.modules.pop(Path(script).stem, None)
    return out


def _run(tmp_path: Path, name: str, fmu_dir: Path, *, controller: Path | None = None,
         algorithm: str = "gauss-seidel", stop_time: float = 120.0) -> Path:
    """The noise-free dead-band scenario, with the controller swapped (its parameters dropped) if given."""
    from orchestrator.experiment import run_scenario
    from orchestrator.scenario import load_scenario

    text = _SCENARIO.read_text()
    if controller is not None:
        text = "\n".join(ln for ln in text.splitlines() if not ln.startswith('"controller.'))
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "\n")
    scenario = load_scenario(path).with_overrides(stop_time=stop_time, algorithm=algorithm,
                                                  replace={"controller": str(controller)} if controller else None)
    out = tmp_path / name
    outcome = run_scenario(scenario, out, fmu_dir=fmu_dir, plots=False)
    assert outcome.error is None
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory, built_fmus, fmu_dir, test_controllers) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("probe_runs")
    return {
        "builtin": _run(base, "builtin", fmu_dir),
        "jacobi": _run(base, "jacobi", fmu_dir, algorithm="jacobi"),
        "relay": _run(base, "relay", fmu_dir, controller=test_controllers["relay"]),
        "pd": _run(base, "pd", fmu_dir, controller=test_controllers["pd"]),
    }


@pytest.fixture(scope="module")
def reports(runs, tmp_path_factory) -> dict[str, dict]:
    out = {}
    for name, run in runs.items():
        out[name] = analyse(run, run / "analysis", reference=False)
    return out


# --- the controller as it behaves ------------------------------------------------------------

def test_builtin_controller_identified_within_probe_resolution(built_fmus):
    section, probe = identify_controller(built_fmus["controller"], {}, H)
    probe.session.close()
    w_lim = math.sqrt(2 * math.pi * T_Q / 2.21)
    assert section["source"] == "probed FMU" and section["model_name"] == "BangBangController"
    assert section["timing"]["same_step"] is True  # declared and measured feedthrough
    for x, e in section["identified"].items():
        assert e["kind"] == "relay"
        assert abs(e["dead_band_rad"] - math.radians(1.0)) <= RES_ANGLE
        assert e["switching_slope_per_s"] == pytest.approx(-0.140 / 0.805, rel=0.02)
        assert e["rate_limit_rad_s"] == pytest.approx(w_lim, rel=0.02)
        assert abs(e["rate_limit_rad_s"] - w_lim) <= RES_RATE
        assert e["internal_state"] is False
        assert e["probes"] < 1000  # bisection, not a dense grid


def test_swapped_relay_identified_from_what_it_does(test_controllers):
    section, probe = identify_controller(test_controllers["relay"], {}, H)
    probe.session.close()
    assert section["model_name"] == "OtRelayController"
    assert section["restore"] != "fmi2SetFMUstate"  # it has no state functions
    assert section["timing"]["feedthrough_measured"] is False
    assert section["timing"]["probe"] == "set inputs, doStep, read"
    for e in section["identified"].values():
        assert e["kind"] == "relay"
        assert abs(e["dead_band_rad"] - RELAY["band"]) <= RES_ANGLE
        assert e["switching_slope_per_s"] == pytest.approx(-1.0 / RELAY["tau"], rel=0.02)
        assert e["rate_limit_rad_s"] == pytest.approx(RELAY["omega_max"], rel=0.02)


def test_swapped_pd_identified_as_continuous_with_its_gains(test_controllers):
    section, probe = identify_controller(test_controllers["pd"], {}, H)
    probe.session.close()
    assert section["timing"]["same_step"] is True  # no dependencies attribute: "depends on all inputs"
    for e in section["identified"].values():
        assert e["kind"] == "continuous"
        assert e["gains"]["k_angle_per_rad"] == pytest.approx(PD["gain_angle"], rel=0.02)
        assert e["gains"]["k_rate_per_rad_s"] == pytest.approx(PD["gain_rate"], rel=0.02)
        assert e["saturation"] == pytest.approx(PD["limit"], rel=1e-9)
        assert e["dead_band_rad"] == 0.0
        assert e["rate_limit_rad_s"] is None
        assert e["switching_slope_per_s"] == pytest.approx(-PD["gain_angle"] / PD["gain_rate"], rel=0.02)


def test_curved_switching_curve_is_other_with_sampled_curve_and_describing_function(test_controllers):
    section, probe = identify_controller(test_controllers["parabolic"], {}, H)
    probe.session.close()
    e = section["identified"]["x"]
    assert e["kind"] == "other"
    assert e["switching_slope_per_s"] is None and e["rate_limit_rad_s"] is None
    curve = np.array(e["switching_curve"])
    true = -np.sign(curve[:, 0]) * np.sqrt(2 * 0.02 * np.abs(curve[:, 0]))  # the braking parabola
    np.testing.assert_allclose(curve[:, 1], true, atol=RES_RATE)
    df = e["describing_function"]
    N = np.array(df["N"])
    assert N.shape == (3, 8, 2)
    assert np.all(N[:, :, 0] > 0.0)  # negative feedback: in phase with -u
    # a relay's DF falls with the amplitude
    assert np.all(np.diff(np.hypot(N[0, 2:, 0], N[0, 2:, 1])) < 0.0)


# --- the plant and the estimator as they behave -------------------------------------------------

def test_plant_fmu_is_the_duty_cycle_discretisation_within_1e_6(built_fmus):
    ident = identify_plant(built_fmus["plant"], {}, H)
    ana = analytic_plant(T_Q, J, H)
    diff = compare_plant(ident, ana)
    assert max(diff.values()) <= 1e-6
    alpha = T_Q / J[0]
    # about u = 0 the angle gain per step is alpha h^2: twice the zero-order hold's alpha h^2 / 2
    assert ident["Gamma_tangent"][0, 0] == pytest.approx(alpha * H * H, rel=1e-6)
    assert ident["Gamma_pulse"][0, 0] == pytest.approx(0.5 * alpha * H * H, rel=1e-6)


def test_estimator_fmu_steady_state_gain_matches_dlqe(built_fmus):
    ident = identify_estimator(built_fmus["estimator"], {}, H)
    K = steady_state_kalman(H, q_noise="density").gain  # the FMU's default q_noise
    for a in ident["axes"].values():
        assert a["gain_K"] == pytest.approx(K, rel=1e-6)


# --- the loop as it is run ---------------------------------------------------------------------

def _late_kf(kf: ct.StateSpace) -> ct.StateSpace:
    """The filter read under Jacobi: ``a_hat_k = (1 - K) x_k + K y_k-1`` (states x, y_prev, g_prev)."""
    A = np.block([[kf.A, np.zeros((1, 2))], [np.zeros((2, 1)), np.zeros((2, 2))]])
    B = np.vstack([kf.B, np.eye(2)])
    return ct.ss(A, B, np.hstack([kf.C, kf.D]), np.zeros((1, 2)), H)


def _hand_loop(axis: int, k_angle: float, k_rate: float, *, full_pulse: bool, estimator: str,
               controller_delay: int) -> ct.StateSpace:
    """The loop by hand: duty-cycle plant, steady-state FKEq (dlqe), static law, delays of docs/timing.md."""
    alpha = T_Q / J[axis]
    P = ct.ss([[1.0, H], [0.0, 1.0]], [[alpha * H * H * (0.5 if full_pulse else 1.0)], [alpha * H]],
              np.eye(2), np.zeros((2, 1)), H)
    kf = steady_state_kalman(H, q_noise="density").system()
    z_inv = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], H)
    if estimator == "prior":  # estimate of t_k-1 at t_k (an estimator without feedthrough)
        kf = ct.series(kf, z_inv)
    elif estimator == "late":
        kf = _late_kf(kf)
    est = ct.ss(kf.A, kf.B, np.vstack([kf.C, np.zeros((1, kf.nstates))]), np.vstack([kf.D, [[0.0, 1.0]]]), H)
    L = ct.series(P, est, ct.ss([], [], [], [[k_angle, k_rate]], H))
    return ct.series(L, z_inv) if controller_delay else L


def _estimator_timing(report: dict, jacobi: bool) -> str:
    ft = report["estimator"]["axes"]["x"]["feedthrough_measured"]
    return "prior" if not ft else ("late" if jacobi else "now")


def test_relay_margins_are_those_of_its_own_law_by_hand(reports):
    rep, ref = reports["relay"], reports["builtin"]
    assert rep["controller"]["model_name"] == "OtRelayController"
    assert rep["timing"]["controller_delay_steps"] == 1  # it computes in doStep
    assert "reference_builtin" in rep and "linear" not in rep  # no built-in figures for a foreign law
    for i, x in enumerate("xyz"):
        N = 2.0 / (math.pi * RELAY["band"])
        hand = loop_margins(_hand_loop(i, N, N * RELAY["tau"], full_pulse=True,
                                       estimator=_estimator_timing(rep, False), controller_delay=1))
        got = rep["loop"][x]["loops"]["df_max"]
        assert got["phase_margin_deg"] == pytest.approx(hand["phase_margin_deg"], rel=0.02)
        assert got["gain_margin"] == pytest.approx(hand["gain_margin"], rel=0.02)
        built = ref["loop"][x]["loops"]["df_max"]
        assert abs(got["phase_margin_deg"] - built["phase_margin_deg"]) > 5.0


def test_pd_margins_are_those_of_its_own_law_by_hand(reports):
    rep = reports["pd"]
    assert rep["timing"]["controller_delay_steps"] == 0
    for i, x in enumerate("xyz"):
        hand = loop_margins(_hand_loop(i, PD["gain_angle"], PD["gain_rate"], full_pulse=False,
                                       estimator=_estimator_timing(rep, False), controller_delay=0))
        got = rep["loop"][x]["loops"]["linear"]
        assert got["phase_margin_deg"] == pytest.approx(hand["phase_margin_deg"], rel=0.02)
        assert got["gain_margin"] == pytest.approx(hand["gain_margin"], rel=0.02)
        assert got["gain_crossover_rad_s"] == pytest.approx(hand["gain_crossover_rad_s"], rel=0.02)
        assert rep["headline"][x]["kind"] == "continuous"
        assert rep["limit_cycle"]["measured_from_results"][x]["valid"] is False


def test_builtin_loop_from_its_fmus_matches_the_analytic_reference(built_fmus):
    """Without the estimator, the probed built-in loop is the analytic one at the relay's DF gains."""
    from orchestrator.analysis.identified_loop import analyse_identified_axis

    section, probe = identify_controller(built_fmus["controller"], {}, H)
    probe.session.close()
    plant = identify_plant(built_fmus["plant"], {}, H)
    timing = loop_timing("gauss-seidel", ["estimator", "controller", "plant"], section["timing"], None)
    params = LoopParameters()
    for i, x in enumerate("xyz"):
        got = analyse_identified_axis(section["identified"][x], plant, None, timing, i, e0=math.radians(50.0),
                                      duration=60.0)["loops"]["df_max"]
        ref = loop_margins(loop_transfer(params, i, gain=2.0 / (math.pi * params.k_p * params.k_db)))
        assert got["phase_margin_deg"] == pytest.approx(ref["phase_margin_deg"], rel=0.02)
        assert got["gain_margin"] == pytest.approx(ref["gain_margin"], rel=0.02)


def test_jacobi_run_carries_the_extra_delays(reports):
    gs, jac = reports["builtin"], reports["jacobi"]
    assert gs["timing"]["algorithm"] == "gauss-seidel" and gs["timing"]["controller_delay_steps"] == 0
    assert jac["timing"]["algorithm"] == "jacobi" and jac["timing"]["controller_delay_steps"] == 1
    links = {ln["link"]: ln for ln in jac["timing"]["links"]}
    assert "Jacobi" in links["controller -> plant"]["why"]
    est = _estimator_timing(jac, True)
    assert jac["timing"]["estimator_direct_path_late"] is (est == "late")
    for i, x in enumerate("xyz"):
        e = jac["controller"]["identified"][x]
        N = 2.0 / (math.pi * e["dead_band_rad"])
        tau = -1.0 / e["switching_slope_per_s"]
        hand = loop_margins(_hand_loop(i, N, N * tau, full_pulse=True, estimator=est, controller_delay=1))
        got = jac["loop"][x]["loops"]["df_max"]
        assert got["phase_margin_deg"] == pytest.approx(hand["phase_margin_deg"], rel=1e-3)
        assert got["phase_margin_deg"] < gs["loop"][x]["loops"]["df_max"]["phase_margin_deg"] - 5.0


def test_report_has_headline_markdown_and_three_axis_plots(reports, runs):
    rep = reports["relay"]
    out = runs["relay"] / "analysis"
    written = json.loads((out / "analysis.json").read_text())
    assert written["controller"]["source"] == "probed FMU"
    assert written["controller"]["fmu"].endswith("OtRelayController.fmu")
    md = (out / "analysis.md").read_text()
    assert "OtRelayController" in md and "| x | relay |" in md
    for name in ("phase_plane.png", "phase_plane_deadband.png", "bode.png", "nyquist.png"):
        assert name in rep["figures"] and (out / name).stat().st_size > 10_000
    for x in "xyz":
        h = rep["headline"][x]
        assert h["dead_band_deg"] == pytest.approx(0.5, abs=0.01)
        assert h["phase_margin_deg"] is not None and "measured_cycle" in h


def test_cli_analyses_a_results_file_and_a_csv_without_summary(runs, tmp_path, capsys):
    from orchestrator.cli import main
    from orchestrator.experiment import reference_system
    from orchestrator.ssp import write_ssp

    csv = runs["pd"] / "results.csv"
    assert main(["analyse", str(csv), "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    assert "OtSaturatedPD probed through FMI" in printed and "axis x: continuous" in printed
    # a foreign controller: the generic analysis, and one line saying the law part was skipped and why
    assert "law: controller has no 'law' parameter:" in printed and "skipped" in printed
    assert (tmp_path / "a" / "analysis.md").is_file()
    # a CSV with no summary (as libcosim writes it) and the system's SSP: Jacobi assumed, and said
    lone = tmp_path / "libcosim.csv"
    lone.write_text((runs["builtin"] / "results.csv").read_text())
    ssp = write_ssp(reference_system(), tmp_path / "loop.ssp")
    assert main(["analyse", str(lone), "--ssp", str(ssp), "--no-reference"]) == 0
    printed = capsys.readouterr().out
    assert "timing: jacobi" in printed
    report = json.loads((tmp_path / "libcosim-analysis" / "analysis.json").read_text())
    # the built-in law (bang_bang, the FMU's default): its part of the analysis, printed and drawn
    assert "law bang_bang of BangBangController" in printed and "DF on angle: no intersection" in printed
    law = report["law"]
    assert law["law"] == "bang_bang" and law["figure_title"].startswith(f"{report['run']}: law bang_bang")
    assert (tmp_path / "libcosim-analysis" / "law_phase_plane.png").stat().st_size > 20_000
    for a in law["axes"].values():
        pc, mc = a["predicted_cycle"], a["measured_cycle"]
        assert mc["valid"] and pc["period_bounds_s"][0] <= mc["period_s"] <= pc["period_bounds_s"][1]
    assert any("Jacobi" in n for n in report["notes"])
    assert report["timing"]["controller_delay_steps"] == 1


def test_unprobed_run_says_the_law_is_assumed(tmp_path):
    from orchestrator.analysis import simulate_axis

    params = LoopParameters()
    s = simulate_axis(params, 0, e0=0.02, w0=0.0, duration=30.0)
    cols = {"time": s["time"]}
    for ang, x in zip(("phi", "theta", "psi"), "xyz"):
        cols[f"plant.{ang}"], cols[f"plant.w_{x}"], cols[f"controller.u_{x}"] = s["angle"], s["rate"], s["command"]
    names = list(cols)
    np.savetxt(tmp_path / "results.csv", np.column_stack([cols[n] for n in names]), delimiter=",",
               header=",".join(names), comments="")
    report = analyse(tmp_path / "results.csv", tmp_path / "out", reference=False)
    assert report["controller"]["source"] == "not probed"
    assert "name no controller FMU" in report["controller"]["reason"]
    assert "phase_plane.png" not in report["figures"]  # no drawing of a law nobody probed


def test_missing_fmu_is_named_not_replaced(runs, tmp_path):
    summary = json.loads((runs["relay"] / "summary.json").read_text())
    summary["components"]["controller"]["fmu"] = str(tmp_path / "gone.fmu")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps(summary))
    (folder / "results.csv").write_text((runs["relay"] / "results.csv").read_text())
    report = analyse(folder, folder / "analysis", reference=False)
    gaps = [g for g in report["not_analysed"] if g["component"] == "controller"]
    assert gaps and "does not exist" in gaps[0]["why"]
    assert report["controller"]["source"] == "not probed"
    assert report["loop"] == {}


def test_a_controller_with_other_names_is_analysed_through_the_recorded_mapping(tmp_path, built_fmus, fmu_dir):
    """A user's PD controller with its own names (att_*, rate_*, cmd_*) and no *_ref inputs, run with a
    name mapping: analyse said the controller.u_x columns were missing and blamed BangBangController; it now
    reads the recorded columns and probes the FMU through the mapping summary.json records, and identifies
    the law (slope -gain_angle / gain_rate = -0.2 1/s). summary.json says the loop's k_p, k_d, k_db are the
    built-in law's defaults, not this controller's."""
    from renamed_controller import build_renamed_pd

    from orchestrator.experiment import run_scenario
    from orchestrator.scenario import load_scenario

    fmu, names = build_renamed_pd(tmp_path, "OtRenamedPD")
    scenario_text = "\n".join(ln for ln in _SCENARIO.read_text().splitlines() if not ln.startswith('"controller.'))
    path = tmp_path / "renamed.toml"
    path.write_text(scenario_text + "\n")
    scenario = load_scenario(path).with_overrides(stop_time=20.0, replace={"controller": str(fmu)},
                                                  mapping={"controller": str(names)})
    outcome = run_scenario(scenario, tmp_path / "run", fmu_dir=fmu_dir, plots=False)
    assert outcome.error is None
    recorded = outcome.summary["controller"]
    assert recorded["model"] == "OtRenamedPD" and recorded["values_from"].startswith("the built-in law's defaults")
    report = analyse(tmp_path / "run", tmp_path / "analysis", reference=False)
    assert report["source"]["mapping"]["controller.u_x"] == "controller.cmd_x"
    assert not any(n["component"] == "controller" for n in report.get("not_analysed", []))
    for x, e in report["controller"]["identified"].items():
        assert e["kind"] == "continuous"
        assert e["switching_slope_per_s"] == pytest.approx(-6.0 / 30.0, rel=0.02)


def test_a_run_of_an_ssp_is_analysed_from_the_ssp_after_its_temporary_folder_is_gone(tmp_path, built_fmus, fmu_dir,
                                                                                   monkeypatch, capsys):
    """A run of an SSP file recorded FMU paths in the archive's temporary folder, removed when the run ended:
    analyse then probed nothing (every component NOT ANALYSED) and exited 0. summary.json now records the
    SSP (system_file), and the analysis takes the FMUs from it again, from any working folder."""
    from orchestrator.cli import main

    ssp = tmp_path / "loop.ssp"
    assert main(["export-ssp", str(ssp), "--fmu-dir", str(fmu_dir), "--stop-time", "10"]) == 0
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "loop.ssp", "--out", str(tmp_path / "run"), "--no-plots"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["system_file"] == str(ssp.resolve())
    assert not any(Path(c["fmu"]).exists() for c in summary["components"].values())  # the temporary folder is gone
    capsys.readouterr()
    monkeypatch.chdir(tmp_path.parent)
    report = analyse(tmp_path / "run", tmp_path / "analysis", reference=False)
    assert report["controller"]["model_name"] == "BangBangController"
    assert all(e["kind"] == "relay" for e in report["controller"]["identified"].values())
    assert any("taken from the SSP again" in n for n in json.dumps(report).split('"'))


def test_a_controller_with_integer_valve_commands_runs_with_the_scenarios_convert(tmp_path, built_fmus, fmu_dir):
    """A user's controller whose valve commands are Integer outputs (-1, 0, 1) into the plant's Real inputs: the
    error offered a fix (convert=True) that no scenario could give; the scenario's convert key now does, and the
    run's plant inputs are the controller's integers."""
    from pythonfmu.builder import FmuBuilder

    from orchestrator.errors import ConnectionError_
    from orchestrator.experiment import run_scenario
    from orchestrator.scenario import load_scenario

    text = (_SOURCES / "ot_pd_controller.py").read_text()
    text = (text.replace("class OtSaturatedPD", "class OtIntegerPD")
            .replace("from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real",
                     "from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real")
            .replace('self.register_variable(Real(f"u_{x}", causality=Fmi2Causality.output,\n'
                     '                                        variability=Fmi2Variability.continuous,',
                     'self.register_variable(Integer(f"u_{x}", causality=Fmi2Causality.output,\n'
                     '                                        variability=Fmi2Variability.discrete,')
            .replace("return max(-self.limit, min(self.limit, v))", "return int(max(-1, min(1, round(v))))"))
    assert "Integer(f\"u_{x}\"" in text
    script = tmp_path / "ot_integer_pd.py"
    script.write_text(text)
    fmu = Path(FmuBuilder.build_FMU(script, dest=tmp_path, project_files=[]))
    sys.modules.pop("ot_integer_pd", None)
    lines = [ln for ln in _SCENARIO.read_text().splitlines() if not ln.startswith('"controller.')]
    path = tmp_path / "integer.toml"
    path.write_text("\n".join(lines) + "\n")
    scenario = load_scenario(path).with_overrides(stop_time=5.0, replace={"controller": str(fmu)})
    with pytest.raises(ConnectionError_, match=r"controller.u_x is Integer and plant.u_x is Real; .*a scenario's "
                                               r"convert = \[\"plant.u_x\""):
        run_scenario(scenario, tmp_path / "refused", fmu_dir=fmu_dir, plots=False)
    converted = scenario.with_overrides(convert=["plant.u_x", "plant.u_y", "plant.u_z"],
                                        cli_parameters={"controller.gain_angle": 500.0})  # whole commands from 1 mrad
    outcome = run_scenario(converted, tmp_path / "run", fmu_dir=fmu_dir, plots=False)
    assert outcome.error is None and outcome.summary["converted"] == ["plant.u_x", "plant.u_y", "plant.u_z"]
    u = np.asarray(outcome.result.as_dict()["controller.u_x"], dtype=float)
    assert set(np.unique(u)) <= {-1.0, 0.0, 1.0} and np.any(u != 0.0)
