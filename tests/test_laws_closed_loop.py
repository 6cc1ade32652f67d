"""Each law's controller FMU in the closed loop, the plant's gas outputs, and the trade study (issue #20).

The chapter-6 manoeuvre of orchestrator/scenarios/law_*.toml through our master and FMUs,
scored with the definitions of orchestrator.summary.pointing_metrics (docs/laws.md).
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import load_scenario

pytestmark = pytest.mark.integration

SCENARIOS = Path(__file__).resolve().parents[1] / "orchestrator" / "scenarios"
AXES = ("x", "y", "z")
ANGLES = ("phi", "theta", "psi")


def _run(scenario, fmu_dir):
    from orchestrator.experiment import build_system
    from orchestrator.master import simulate

    system, options = build_system(scenario, fmu_dir)
    return simulate(system, options, outputs=["plant.*", "controller.*"]).as_dict()


def _pointing(data):
    from orchestrator.summary import pointing_metrics, wrapped_difference

    err = wrapped_difference(np.column_stack([data[f"plant.{a}"] for a in ANGLES]), np.zeros((1, 3)))
    return pointing_metrics(np.asarray(data["time"]), err, math.radians(1.0))


@pytest.fixture(scope="module")
def chapter6_bang_bang(built_fmus, fmu_dir):
    return _run(load_scenario(SCENARIOS / "chapter6_fkeq.toml"), fmu_dir)


@pytest.mark.parametrize("law", ["pwm_pd", "pwpf", "time_optimal"])
def test_each_law_settles_the_chapter_6_manoeuvre(law, built_fmus, fmu_dir, chapter6_bang_bang):
    scenario = load_scenario(SCENARIOS / f"law_{law}.toml")
    assert scenario.parameters["controller.law"] == law
    data = _run(scenario, fmu_dir)
    pm = _pointing(data)
    assert pm["settling_time_s"] is not None and pm["settling_time_s"] < 30.0, \
        f"{law}: all three errors inside the 1 deg band before 30 s (document: a little over 30 s)"
    assert pm["max_error_deg"] < 1.2, f"{law}: no error above 1.2 deg after the entry (bang-bang: 1.04)"
    u = np.column_stack([data[f"controller.u_{a}"] for a in AXES])
    assert np.all(np.abs(u) <= 1.0), "duty cycles in [-1, 1]"
    assert np.any((np.abs(u) > 0.0) & (np.abs(u) < 1.0)), f"{law}: fractional duty cycles used"
    from fmus.plant.gas import ValveGas

    flow = ValveGas.from_parameters(0.0445).mass_flow
    for a in AXES:
        assert data[f"plant.gas_{a}"][-1] == pytest.approx(flow * data[f"plant.valve_time_{a}"][-1], rel=1e-12), \
            f"{law}, axis {a}: the plant's gas = mass flow x valve-open time"
    gas, base = data["plant.gas_total"][-1], chapter6_bang_bang["plant.gas_total"][-1]
    assert gas < 0.7 * base, f"{law}: {1e3 * gas:.2f} g, at least 30 % less than bang-bang's {1e3 * base:.2f} g"


def test_plant_gas_outputs_are_mass_flow_times_valve_time(chapter6_bang_bang):
    from fmus.plant.gas import ValveGas

    flow = ValveGas.from_parameters(0.0445).mass_flow
    data = chapter6_bang_bang
    for a in AXES:
        assert data[f"plant.gas_{a}"][-1] == pytest.approx(flow * data[f"plant.valve_time_{a}"][-1], rel=1e-12)
    total = sum(data[f"plant.gas_{a}"] for a in AXES)
    assert np.allclose(data["plant.gas_total"], total, rtol=1e-14, atol=0.0), "gas_total = gas_x + gas_y + gas_z"
    assert np.all(data["plant.tank_pressure"] == 301325.0) and np.all(data["plant.valve_torque"] == 0.0445), \
        "no tank: constant supply and torque"


def test_tank_blowdown_lowers_the_torque_in_the_loop(built_fmus, fmu_dir, chapter6_bang_bang):
    from fmus.plant.gas import R_AIR

    data = _run(load_scenario(SCENARIOS / "tank_blowdown.toml"), fmu_dir)
    p, torque = data["plant.tank_pressure"], data["plant.valve_torque"]
    assert np.all(np.diff(p) <= 0.0) and p[-1] < 0.7 * p[0], "the pressure only falls, by more than 30 % in 60 s"
    assert torque[-1] < 0.6 * 0.0445, "and the valve torque with it"
    drawn = (p[0] - p[-1]) * 0.020 / (R_AIR * 293.15)
    assert data["plant.gas_total"][-1] == pytest.approx(drawn, rel=1e-9), "gas used = mass the tank lost"
    # the torque applied over each step is the valve torque published at its start
    u = data["controller.u_x"][:-1]
    on = np.abs(u) > 0
    assert np.allclose(data["plant.torque_x"][1:][on], (torque[:-1] * u)[on], rtol=1e-14, atol=0.0)
    assert _pointing(data)["settling_time_s"] is not None, "bang-bang still enters the band"


def test_firings_count_valve_openings():
    from orchestrator.summary import valve_firings

    u = np.array([[0.0], [0.5], [0.5], [1.0], [1.0], [0.3], [-1.0], [-1.0], [0.0], [-0.2]])
    # openings: 0.5 (from 0), 0.5 (it closed half-way through the step before), 1.0 (closed before),
    # not the second 1.0 nor 0.3 (open at the end of the step before), -1.0 (the other valve), -0.2 (from 0)
    assert valve_firings(u) == [5], "a duty cycle rising from 0 within a step counts one"
    bang = np.array([[0.0], [1.0], [1.0], [-1.0], [0.0], [1.0]])
    assert valve_firings(bang) == [3], "bang-bang: becomes non-zero or changes sign"


def test_pointing_metrics_definitions():
    from orchestrator.summary import pointing_metrics

    t = np.arange(6) * 1.0
    band = math.radians(1.0)
    e = np.radians(np.array([[3.0, 0, 0], [0.5, 2.0, 0], [0.5, 0.5, 0.5], [1.1, 0, 0], [0.6, 0.8, 0], [0, 0, 0]]))
    pm = pointing_metrics(t, e, band)
    assert pm["settling_time_s"] == 2.0, "first entry of all three"
    assert pm["settled_to_end_s"] == 4.0, "inside to the end from t = 4 s"
    assert pm["max_error_deg"] == pytest.approx(1.1, abs=1e-12), "largest |e_i| from the entry on"
    rms = math.sqrt((0.75 + 1.21 + 1.0 + 0.0) / 4.0)
    assert pm["pointing_error_deg"] == pytest.approx(rms, abs=1e-12), "RMS of the error norm from the entry on"


def test_trade_study_writes_its_table_and_plot(built_fmus, fmu_dir, tmp_path):
    from orchestrator.trade_study import MANOEUVRES, TUNINGS, run_trade_study

    tunings = [t for t in TUNINGS if (t.law, t.name) in (("bang_bang", "document"), ("pwpf", "default"))]
    doc = run_trade_study(tmp_path, seeds=1, tunings=tunings, manoeuvres=[MANOEUVRES[2]], fmu_dir=fmu_dir)
    with (tmp_path / "trade_study.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2, "one row per law, tuning and run"
    for col in ("law", "seed", "settling_time_s", "pointing_error_deg", "firings", "gas_kg"):
        assert col in rows[0], f"column {col}"
    assert {r["law"] for r in rows} == {"bang_bang", "pwpf"}
    assert (tmp_path / "trade_study.png").stat().st_size > 10_000
    assert doc["goal"]["per_tuning"] == {}, "the goal is checked on the chapter-6 manoeuvre only (not run here)"
    again = run_trade_study(tmp_path / "again", seeds=1, tunings=tunings, manoeuvres=[MANOEUVRES[2]], fmu_dir=fmu_dir)
    assert (tmp_path / "again" / "trade_study.csv").read_text() == (tmp_path / "trade_study.csv").read_text(), \
        "same seeds, same numbers"
    assert again["means"] == doc["means"]


def test_cli_trade_study_refuses_no_seeds_in_one_line(tmp_path, capsys):
    from orchestrator.cli import main

    code = main(["trade-study", "--seeds", "0", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err == "airbearing: error: --seeds 0: at least 1 seed is needed\n"


def test_run_trade_study_names_a_wrong_argument(tmp_path):
    """seeds = "2" was "'<' not supported between instances of 'str' and 'int'", a tuning given as a tuple
    failed inside the first run, out_dir None at the end; each is now named before anything runs."""
    from orchestrator.trade_study import MANOEUVRES, TUNINGS, run_trade_study

    for kwargs, message in ((dict(seeds="2"), r"--seeds '2': a whole number of seeds is needed"),
                            (dict(tunings=[("bang_bang", "document")]), r"tunings must be a non-empty sequence of Tuning"),
                            (dict(tunings=[]), r"tunings must be a non-empty sequence of Tuning"),
                            (dict(manoeuvres="chapter6"), r"manoeuvres must be a non-empty sequence of Manoeuvre")):
        with pytest.raises(ValueError, match=message):
            run_trade_study(tmp_path / "t", **{"seeds": 1, "tunings": TUNINGS[:1], "manoeuvres": MANOEUVRES[:1],
                                               **kwargs})
    with pytest.raises(ValueError, match=r"out_dir must be a folder's path \(str or Path\), not NoneType"):
        run_trade_study(None, seeds=1)
    assert not (tmp_path / "t").exists()


def test_the_trade_study_runs_a_controller_of_ones_own_through_its_mapping(built_fmus, fmu_dir, tmp_path, capsys):
    """A lab's own controller in the trade study (it could compare only our laws): a saturated PD whose
    names are not the interface's, with its name-mapping file, scored beside bang-bang on the same seed;
    its firings come from its commands read through the mapping, and trade_study.json says what ran.
    The command line refuses a mapping without its controller, one of our labels, and a missing file."""
    import json

    from renamed_controller import build_renamed_pd

    from orchestrator.cli import main
    from orchestrator.scenario import ScenarioError
    from orchestrator.trade_study import MANOEUVRES, TUNINGS, Tuning, run_trade_study

    fmu, names = build_renamed_pd(tmp_path, "OtTradeStudyPD")
    mine = Tuning("lab_pd", "saturated", {"controller.gain_angle": 0.5}, fmu=str(fmu), mapping=str(names))
    doc = run_trade_study(tmp_path / "t", seeds=1, tunings=[TUNINGS[0], mine], manoeuvres=[MANOEUVRES[2]],
                          fmu_dir=fmu_dir)
    rows = {r["law"]: r for r in doc["means"]}
    assert set(rows) == {"bang_bang", "lab_pd"}
    assert rows["lab_pd"]["firings"] > 0 and rows["lab_pd"]["gas_kg"] > 0.0
    assert rows["lab_pd"]["firings"] != rows["bang_bang"]["firings"]
    written = json.loads((tmp_path / "t" / "trade_study.json").read_text())
    assert written["tunings"][1] == {"law": "lab_pd", "tuning": "saturated", "parameters": {"controller.gain_angle": 0.5},
                                     "fmu": str(fmu), "mapping": str(names)}
    unmapped = Tuning("lab_pd", "no mapping", fmu=str(fmu))
    with pytest.raises(ScenarioError, match=rf"^controller lab_pd \({re.escape(str(fmu))}\): component 'controller' "
                                            r"\(OtTradeStudyPD\), the replacement, has none of the connected variables "
                                            r".*; in the trade study its name-mapping file is --mapping lab_pd=names.toml"):
        run_trade_study(tmp_path / "unmapped", seeds=1, tunings=[TUNINGS[0], unmapped], manoeuvres=[MANOEUVRES[2]],
                        fmu_dir=fmu_dir)
    assert not (tmp_path / "unmapped").exists()  # refused before any run
    with pytest.raises(ValueError, match=r"tunings hold bang_bang document twice"):
        run_trade_study(tmp_path / "u", seeds=1, tunings=[TUNINGS[0], TUNINGS[0]], manoeuvres=[MANOEUVRES[2]])
    for argv, message in (
            (["--mapping", f"other={names}"], "--mapping other=...: no --controller other=PATH.fmu to map"),
            (["--controller", f"pwpf={fmu}"], "--controller pwpf=...: pwpf is one of our laws' labels"),
            (["--controller", f"lab={tmp_path / 'none.fmu'}"], f"--controller lab={tmp_path / 'none.fmu'}: no such FMU")):
        code = main(["trade-study", "--seeds", "1", "--out", str(tmp_path / "cli"), *argv])
        err = capsys.readouterr().err
        assert code in (1, 2) and err.startswith(f"airbearing: error: {message}"), err
    assert not (tmp_path / "cli").exists()


def test_cli_simulate_a_law_scenario_records_gas_in_the_summary(built_fmus, fmu_dir, tmp_path, capsys):
    import json

    from orchestrator.cli import main

    code = main(["simulate", str(SCENARIOS / "law_pwpf.toml"), "--stop-time", "5", "--no-plots", "--out",
                 str(tmp_path), "--fmu-dir", str(fmu_dir)])
    capsys.readouterr()
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["parameters"]["controller.law"] == "pwpf"
    assert summary["metrics"]["gas_kg"] > 0.0, "gas_kg in summary.json"


@pytest.mark.parametrize("law", ["pwpf", "time_optimal"])
def test_stateful_law_in_the_loop_applies_the_commands_its_state_was_advanced_with(law, built_fmus, fmu_dir):
    """The commands recorded (and applied by the plant) are the core's replayed on the inputs the
    controller was given, state and all: doStep holds the outputs it advanced the state with."""
    from orchestrator.experiment import build_system
    from orchestrator.master import simulate
    from fmus.controller.laws import make_law

    scenario = load_scenario(SCENARIOS / f"law_{law}.toml").with_overrides(stop_time=20.0)
    system, options = build_system(scenario, fmu_dir)
    inputs = [f"controller.{n}" for n in ("phi", "theta", "psi", "w_x", "w_y", "w_z")]
    data = simulate(system, options, outputs=inputs + [f"controller.u_{a}" for a in AXES]).as_dict()
    params = {k.split(".", 1)[1]: v for k, v in scenario.parameters.items() if k.startswith("controller.")}
    from fmus.controller.slave import BangBangController

    defaults = BangBangController(instance_name="defaults", resources=".", visible=False)
    values = {n: params.get(n, getattr(defaults, n)) for n in
              ("k_p", "k_d", "k_db", "w_lim", "T_q", "J_max", "k_u", "t_on_min", "sample_time", "pwpf_K_m", "pwpf_tau",
               "pwpf_U_on", "pwpf_U_off", "alpha_scale", "w_db", "rate_gain", "J_xx", "J_yy", "J_zz")}
    core = make_law(law, values)
    state = core.initial_state()
    mismatches = 0
    for k in range(len(data["time"])):
        row = [float(data[c][k]) for c in inputs]
        u, state = core.command(row[0:3], row[3:6], (0.0, 0.0, 0.0), state)
        mismatches += u != tuple(float(data[f"controller.u_{a}"][k]) for a in AXES)
    assert mismatches == 0, f"{law}: {mismatches} of {len(data['time'])} recorded commands differ from the core's"
