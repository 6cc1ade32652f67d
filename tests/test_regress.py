"""Regression cases (orchestrator/regress_case.py, orchestrator/regress.py, `airbearing regress`).

The built-in cases themselves run as pytest items of their case files
(``orchestrator/regression/regress_*.toml``) through our plugin. Here: the case-file
reader; the stored baselines' format (read and written back, byte for byte); and, through
the command, a case written from scratch in a temporary folder: no baseline is an error
that says how to make one, ``--update`` makes it, it passes, a changed parameter fails
with one line per failing check, the JUnit XML holds that failure, ``--update`` lists what
changed and it passes again.
"""

from __future__ import annotations

import gzip
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.regress import (CaseRun, SIGNAL_TOLERANCE, builtin_cases, default_baseline_dir, read_baseline,
                                  write_baseline)
from orchestrator.regress_case import CaseFileError, Tolerance, load_case, name_matches

# -- case files ----------------------------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_smallest_case_file_compares_everything_with_the_default_policy(tmp_path):
    case = load_case(_write(tmp_path / "lab" / "regress_first.toml", 'scenario = "loop.toml"\n'))
    assert case.name == "first"
    assert case.scenario == (tmp_path / "lab" / "loop.toml").resolve()
    assert case.baseline_paths == (tmp_path / "lab" / "first.json", tmp_path / "lab" / "first.csv.gz")
    assert case.compares_metric("estimation_error.rms_all_deg[0]")
    assert case.compares_signal("plant.phi") and not case.compares_signal("time")
    assert case.metric_tolerance("valve_firings[2]") == Tolerance(0.0, 0.0, "count: exact")
    assert case.metric_tolerance("settling_time_s").abs == 1e-6
    assert case.metric_tolerance("final_variance_rad2[0]") == Tolerance(1e-16, 1e-6, "variance: 1e-6 rel + 1e-16")
    assert case.metric_tolerance("final_error_deg[1]") == Tolerance(1e-9, 1e-6, "1e-6 rel + 1e-9")
    # another system's generic figures: its row count is a count, its end a time on the grid
    assert case.metric_tolerance("rows") == Tolerance(0.0, 0.0, "count: exact")
    assert case.metric_tolerance("end_time_s").label == "grid time: 1e-6 s"
    rule = case.signal_rule("plant.phi")
    assert (rule.tolerance, rule.every, rule.window) == (SIGNAL_TOLERANCE, 20, None)


def test_case_file_fields(tmp_path):
    case = load_case(_write(tmp_path / "regress_full.toml", """
scenario = "scenarios/loop.toml"
description = "everything set"
stop_time = 3.0
seed = 4
set = { "plant.J_xx" = 2.5, "plant.phi0" = "-10 deg" }
replace = { plant = "fmus/Other.fmu", estimator = "builtin:c-plant" }
[metrics]
compare = ["final_error_deg", "settling_time_s"]
ignore = ["final_error_deg[2]"]
tolerance = { "final_error_deg[*]" = { rel = 1e-3 }, "settling_time_s" = { abs = 0.05 } }
[signals]
compare = ["plant.*"]
ignore = ["plant.q_*"]
every = 10
abs = 1e-7
tolerance = { "plant.w_*" = { abs = 1e-6, rel = 1e-3, every = 5, window = [1.0, 2.5] } }
"""))
    assert case.overrides == {"stop_time": 3.0, "seed": 4}
    assert case.parameters == {"plant.J_xx": 2.5, "plant.phi0": pytest.approx(np.radians(-10.0), rel=1e-15)}
    assert case.replace == {"plant": str((tmp_path / "fmus" / "Other.fmu").resolve()), "estimator": "builtin:c-plant"}
    assert [case.compares_metric(k) for k in ("final_error_deg[0]", "final_error_deg[2]", "settling_time_s",
                                              "valve_firings[0]")] == [True, False, True, False]
    assert case.metric_tolerance("final_error_deg[0]") == Tolerance(0.0, 1e-3)
    assert case.metric_tolerance("settling_time_s") == Tolerance(0.05, 0.0)
    assert case.metric_tolerance("valve_firings[0]").label == "count: exact"  # no rule: the policy
    assert [case.compares_signal(c) for c in ("plant.phi", "plant.q_1", "estimator.phi_hat")] == [True, False, False]
    assert case.signal_rule("plant.phi").tolerance == Tolerance(1e-7, 0.0) and case.signal_rule("plant.phi").every == 10
    w = case.signal_rule("plant.w_x")
    assert (w.tolerance, w.every, w.window) == (Tolerance(1e-6, 1e-3), 5, (1.0, 2.5))


def test_name_patterns_treat_brackets_literally_and_match_prefixes():
    assert name_matches("final_error_deg[2]", ["final_error_deg[2]"])
    assert not name_matches("final_error_deg[1]", ["final_error_deg[2]"])
    assert name_matches("final_error_deg[1]", ["final_error_deg"])
    assert name_matches("estimation_error.rms_all_deg[0]", ["estimation_error"])
    assert not name_matches("estimation_error_x", ["estimation_error"])
    assert name_matches("plant.w_x", ["plant.w_*"]) and not name_matches("plant.phi", ["plant.w_*"])


@pytest.mark.parametrize("text, message", [
    ('', "needs scenario = \"path/to/scenario.toml\" (or an .ssp file), relative to the case file"),
    ('scenario = "a.toml"\nstop = 3\n', "unknown key(s) stop in the file; known: description, mapping, metrics, "
     "replace, scenario, seed, set, signals, step, stop_time"),
    ('scenario = "a.fmu"\n', "scenario = 'a.fmu' must be a .toml scenario or an .ssp file"),
    ('scenario = "a.toml"\n[signals]\nabs = -1\n', "signals.abs = -1 must be a finite number >= 0"),
    ('scenario = "a.toml"\n[signals]\ntolerance = { "plant.phi" = { window = [5, 1] } }\n',
     "signals.tolerance.'plant.phi'.window = [5, 1] must be [start, stop] in s with start <= stop"),
    ('scenario = "a.toml"\n[signals]\nevery = 0\n', "signals.every = 0 must be an integer >= 1"),
    ('scenario = "a.toml"\n[metrics]\ntolerance = { "x" = { abso = 1 } }\n',
     "unknown key(s) abso in metrics.tolerance.'x'; known: abs, rel"),
    ('scenario = "a.toml"\nset = { J_xx = 2 }\n', "set: parameter 'J_xx' must be written 'component.variable'"),
])
def test_case_file_errors_name_file_and_key(tmp_path, text, message):
    path = _write(tmp_path / "regress_bad.toml", text)
    with pytest.raises(CaseFileError) as info:
        load_case(path)
    assert str(info.value) == f"case file {path}: {message}"


def test_missing_case_file_is_one_clean_line(tmp_path, capsys):
    assert main(["regress", str(tmp_path / "regress_none.toml")]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"airbearing: error: no case file or folder {tmp_path / 'regress_none.toml'} (built-in "
                          "cases: bench_yaw_rotation, chapter6_fkeq")
    assert "Traceback" not in err and len(err.splitlines()) == 1


def test_two_cases_sharing_one_baseline_are_refused(tmp_path, capsys):
    a = _write(tmp_path / "a" / "regress_same.toml", 'scenario = "s.toml"\n')
    b = _write(tmp_path / "b" / "regress_same.toml", 'scenario = "s.toml"\n')
    assert main(["regress", str(a), str(b), "--baselines", str(tmp_path / "store")]) == 1
    assert capsys.readouterr().err.strip() == (f"airbearing: error: case files {a.resolve()} and {b} would share the "
                                               f"baseline {tmp_path / 'store' / 'same.json'}; rename one")


def test_builtin_cases_are_case_files_beside_their_baselines():
    cases = builtin_cases()
    assert [c.name for c in cases] == ["bench_yaw_rotation", "chapter6_fkeq", "chapter6_fkeqb",
                                       "deadband_limit_cycle", "law_pwm_pd", "law_pwpf", "law_time_optimal",
                                       "swapped_c_plant", "tank_blowdown"]
    for case in cases:
        assert case.path.parent == default_baseline_dir() and case.scenario.is_file()
        assert all(p.is_file() for p in case.baseline_paths), case.name


@pytest.mark.parametrize("case", builtin_cases(), ids=lambda c: c.name)
def test_stored_baselines_read_and_write_back_byte_for_byte(case, tmp_path):
    """The reader and writer keep the stored format: values read and written again are the same bytes."""
    from dataclasses import replace

    base = read_baseline(case)
    time = base.signals["plant.phi"][0]
    signals = {"time": time, **{c: v for c, (t, v) in base.signals.items()}}
    assert all(np.array_equal(t, time) for t, _ in base.signals.values())
    again = replace(case, signal_default=replace(case.signal_default, every=1)).with_baseline_dir(tmp_path)
    write_baseline(again, CaseRun(base.doc["metrics"], signals, {"versions": base.doc["versions"],
                                  "components": {n: {"model": m} for n, m in base.doc["components"].items()}}))
    json_path, csv_path = again.baseline_paths
    assert csv_path.read_bytes() == case.baseline_paths[1].read_bytes()
    doc = json.loads(json_path.read_text())
    assert doc["metrics"] == base.doc["metrics"] and doc["tolerances"] == base.doc["tolerances"]
    assert list(doc["metrics"]) == list(base.doc["metrics"])


def test_the_plugin_is_registered(pytestconfig):
    """Without it the built-in cases would silently not run (re-install: pip install -e .)."""
    assert pytestconfig.pluginmanager.has_plugin("airbearing")


def test_the_plugin_imports_nothing_heavy():
    code = ("import sys; import orchestrator.pytest_plugin; "
            "print(sorted(m for m in ('numpy', 'fmpy', 'scipy', 'orchestrator.regress', "
            "'orchestrator.regress_case', 'orchestrator.master') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# -- a lab's case, end to end --------------------------------------------------------------------

SCENARIO = """\
# a short closed loop written from scratch: 3 s from a small attitude error
name = "lab-short"
system = "reference"
stop_time = 3.0
step = 0.05
order = ["estimator", "controller", "plant"]
seed = 7
seed_parameters = ["plant.seed"]
outputs = ["plant.*", "estimator.*", "controller.*"]

[parameters]
"plant.J_xx" = 2.21
"plant.phi0" = "-10 deg"
"plant.theta0" = "5 deg"
"plant.psi0" = "8 deg"
"plant.w0_z" = "2 deg/s"
"estimator.phi0" = "-10 deg"
"estimator.theta0" = "5 deg"
"estimator.psi0" = "8 deg"
"""


@pytest.fixture
def lab(tmp_path) -> Path:
    """A lab repository: a scenario and the smallest case file."""
    _write(tmp_path / "scenarios" / "short.toml", SCENARIO)
    _write(tmp_path / "cases" / "regress_short.toml", 'scenario = "../scenarios/short.toml"\n')
    return tmp_path


@pytest.mark.integration
def test_user_case_baselined_passes_fails_after_a_parameter_change_and_passes_after_update(
        lab, built_fmus, fmu_dir, capsys):
    case_file = lab / "cases" / "regress_short.toml"
    run = ["regress", str(case_file), "--fmu-dir", str(fmu_dir)]

    assert main(run) == 1
    out = capsys.readouterr().out
    assert f"short: no baseline {lab / 'cases' / 'short.json'}; run `airbearing regress {case_file} --update`" in out

    assert main(run + ["--update"]) == 0
    out = capsys.readouterr().out
    assert "short: 1 change(s)" in out and "new baseline (" in out
    assert (lab / "cases" / "short.json").is_file() and (lab / "cases" / "short.csv.gz").is_file()
    doc = json.loads((lab / "cases" / "short.json").read_text())
    assert doc["case"] == "short" and doc["scenario"] == "../scenarios/short.toml"
    assert doc["metrics"]["valve_firings[0]"] >= 1
    assert len(doc["trajectory"]["columns"]) == 67  # time and every recorded signal (the plant's gas outputs included)

    assert main(run) == 0
    assert capsys.readouterr().out.splitlines()[-1].endswith("all passed")

    scenario = lab / "scenarios" / "short.toml"
    scenario.write_text(SCENARIO.replace('"plant.J_xx" = 2.21', '"plant.J_xx" = 2.5'))
    junit = lab / "reports" / "regress.xml"
    assert main(run + ["--junit-xml", str(junit)]) == 1
    out = capsys.readouterr().out
    lines = [line.strip() for line in out.splitlines() if line.startswith("  ")]
    assert lines and len(lines) == len(set(lines)), "each failing check printed once"
    phi = [line for line in lines if line.startswith("short: signal plant.phi at t = ")]
    assert len(phi) == 1
    assert re.fullmatch(r"short: signal plant\.phi at t = [0-9.]+ s: baseline -?[0-9.e-]+, now -?[0-9.e-]+, "
                        r"difference [-+][0-9.e-]+, tolerance 1e-8 abs", phi[0]), phi[0]
    assert re.fullmatch(r"short: metric final_error_deg\[0\]: baseline -?[0-9.]+, now -?[0-9.]+, "
                        r"difference [-+][0-9.e-]+, tolerance 1e-6 rel \+ 1e-9", lines[0]), lines[0]
    assert not any("valve_firings" in line for line in lines)  # the same firings: within tolerance
    assert out.splitlines()[-1].endswith("FAILED: short")

    root = ET.parse(junit).getroot()
    (testcase,) = root.iter("testcase")
    assert testcase.get("name") == "short" and testcase.get("file") == str(case_file)
    (failure,) = testcase.iter("failure")
    assert failure.get("message") == lines[0]
    assert failure.text.splitlines() == lines
    assert root.get("failures") == "1" and root.get("tests") == "1"

    assert main(run + ["--update"]) == 0
    out = capsys.readouterr().out
    assert "metric final_error_deg[0]: -13.7" in out and "beyond tolerance" in out
    assert "signal plant.phi: largest change " in out
    assert main(run + ["--junit-xml", str(junit)]) == 0
    capsys.readouterr()
    assert not list(ET.parse(junit).getroot().iter("failure"))


@pytest.mark.integration
def test_signal_decimation_window_and_baselines_folder(lab, built_fmus, fmu_dir, capsys):
    """Per-signal ``every`` leaves empty cells; a difference outside a signal's window passes."""
    case_file = _write(lab / "cases" / "regress_short.toml", """
scenario = "../scenarios/short.toml"
[metrics]
compare = []
[signals]
compare = ["plant.phi", "plant.w_x"]
tolerance = { "plant.w_x" = { every = 5, window = [0.0, 2.0] } }
""")
    store = lab / "baselines"
    run = ["regress", str(lab / "cases"), "--baselines", str(store), "--fmu-dir", str(fmu_dir)]
    assert main(run + ["--update"]) == 0
    capsys.readouterr()
    assert not (lab / "cases" / "short.json").exists()
    rows = gzip.decompress((store / "short.csv.gz").read_bytes()).decode().splitlines()
    assert rows[0] == "time,plant.phi,plant.w_x" and len(rows) == 1 + 13  # t = 0, 0.25, ..., 3.0
    assert rows[2].split(",")[0] == "0.25" and rows[2].split(",")[1] == ""  # phi only every 20th row

    def perturb(time: str, delta: float) -> None:
        out = [rows[0]]
        for r in rows[1:]:
            cells = r.split(",")
            if cells[0] == time:
                cells[2] = repr(float(cells[2]) + delta)
            out.append(",".join(cells))
        (store / "short.csv.gz").write_bytes(gzip.compress(("\n".join(out) + "\n").encode()))

    perturb("2.5", 1e-3)  # outside the window of plant.w_x
    assert main(run) == 0
    capsys.readouterr()
    perturb("1.75", 1e-3)
    assert main(run) == 1
    (line,) = [x.strip() for x in capsys.readouterr().out.splitlines() if x.startswith("  ")]
    assert line.startswith("short: signal plant.w_x at t = 1.75 s: baseline ")
    assert "difference -0.001, tolerance 1e-8 abs in [0, 2] s" in line
    assert case_file.is_file()


@pytest.mark.integration
def test_a_compare_pattern_that_matches_nothing_is_an_error_not_a_silent_pass(lab, built_fmus, fmu_dir, capsys):
    case_file = _write(lab / "cases" / "regress_short.toml",
                       'scenario = "../scenarios/short.toml"\n[signals]\ncompare = ["plant.phy"]\n')
    assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 1
    out = capsys.readouterr().out
    assert ("short: baseline kept: signals.compare pattern 'plant.phy' matches nothing the run has (signals: "
            "plant.q_1, plant.q_2, plant.q_3, plant.q_4, plant.phi, plant.theta, plant.psi, plant.w_x, ...)") in out
    assert not (lab / "cases" / "short.json").exists()


@pytest.mark.integration
def test_a_signal_window_outside_the_run_is_an_error_not_a_silent_pass(lab, built_fmus, fmu_dir, capsys):
    """A window past the run's end (a window in ms, a shortened stop time) compared no row and passed."""
    case_file = lab / "cases" / "regress_short.toml"
    for text, what in (("[signals]\nwindow = [10.0, 20.0]\n", "signals.window = [10, 20] s"),
                       ('[signals]\ntolerance = { "plant.w_*" = { abs = 1e-6, window = [100.0, 200.0] } }\n',
                        "signals.tolerance 'plant.w_*' window = [100, 200] s")):
        _write(case_file, 'scenario = "../scenarios/short.toml"\n' + text)
        assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 1
        out = capsys.readouterr().out
        assert f"short: baseline kept: {what} holds no row of the run (0 .. " in out, out
        assert not (lab / "cases" / "short.json").exists()
    _write(case_file, 'scenario = "../scenarios/short.toml"\n[signals]\nwindow = [0.5, 20.0]\n')  # overlapping: fine
    assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 0


def test_a_case_whose_scenario_is_missing_says_so_before_asking_for_a_baseline(lab, capsys):
    """No baseline and no scenario: the report names the missing scenario (it said "run --update", which then
    failed on the scenario)."""
    case_file = _write(lab / "cases" / "regress_gone.toml", 'scenario = "../scenarios/gone.toml"\n')
    assert main(["regress", str(case_file)]) == 1
    out = capsys.readouterr().out
    assert "gone: its scenario " in out and "gone.toml does not exist (and there is no baseline yet)" in out
    assert "--update" not in out


@pytest.mark.integration
def test_case_with_a_swapped_fmu_relative_to_the_case_file(lab, built_fmus, fmu_dir, capsys):
    from orchestrator.regress import builtin_fmu

    fmu = lab / "fmus" / "AirBearingPlantC.fmu"
    fmu.parent.mkdir()
    shutil.copy(builtin_fmu("c-plant", fmu_dir), fmu)
    _write(lab / "cases" / "regress_c_plant.toml",
           'scenario = "../scenarios/short.toml"\nreplace = { plant = "../fmus/AirBearingPlantC.fmu" }\n')
    run = ["regress", str(lab / "cases"), "--fmu-dir", str(fmu_dir)]
    assert main(run + ["--update"]) == 0
    out = capsys.readouterr().out
    assert "c_plant: 1 change(s)" in out and "short: 1 change(s)" in out
    assert json.loads((lab / "cases" / "c_plant.json").read_text())["components"]["plant"] == "AirBearingPlantC"
    assert json.loads((lab / "cases" / "short.json").read_text())["components"]["plant"] == "AirBearingPlant"
    assert main(run) == 0
    assert re.fullmatch(r"regress: 2 case\(s\), [0-9]+ checks, all passed", capsys.readouterr().out.splitlines()[-1])


@pytest.mark.integration
def test_case_naming_an_ssp_runs_the_same_numbers_as_its_scenario(lab, built_fmus, fmu_dir, capsys):
    """The SSP exported from a scenario, named by a case, gives the scenario's baseline bit for bit."""
    assert main(["export-ssp", str(lab / "short.ssp"), str(lab / "scenarios" / "short.toml"),
                 "--fmu-dir", str(fmu_dir)]) == 0
    _write(lab / "cases" / "regress_via_ssp.toml", 'scenario = "../short.ssp"\n')
    _write(lab / "cases" / "regress_seeded.toml", 'scenario = "../short.ssp"\nseed = 3\n')
    run = ["regress", str(lab / "cases" / "regress_short.toml"), str(lab / "cases" / "regress_via_ssp.toml"),
           "--update", "--fmu-dir", str(fmu_dir)]
    assert main(run) == 0
    capsys.readouterr()
    cases = lab / "cases"
    assert (cases / "via_ssp.csv.gz").read_bytes() == (cases / "short.csv.gz").read_bytes()
    assert json.loads((cases / "via_ssp.json").read_text())["metrics"] == \
        json.loads((cases / "short.json").read_text())["metrics"]
    # a case's seed reaches the SSP's seed parameter, as simulate's --seed does: other noise, another baseline
    assert main(["regress", str(cases / "regress_seeded.toml"), "--update", "--fmu-dir", str(fmu_dir)]) == 0
    assert (cases / "seeded.csv.gz").read_bytes() != (cases / "via_ssp.csv.gz").read_bytes()
    assert json.loads((cases / "seeded.json").read_text())["metrics"] != \
        json.loads((cases / "via_ssp.json").read_text())["metrics"]


@pytest.mark.integration
def test_a_tolerance_or_ignore_pattern_that_matches_nothing_is_an_error_not_a_silent_pass(lab, built_fmus, fmu_dir,
                                                                                          capsys):
    """A typo in a tolerance or ignore pattern loosened or dropped nothing, and the case passed."""
    case_file = lab / "cases" / "regress_short.toml"
    for text, what in (('[metrics]\ntolerance = { "settling_tim_s" = { abs = 0.05 } }\n',
                        "metrics.tolerance pattern 'settling_tim_s'"),
                       ('[signals]\ntolerance = { "plant.phy" = { abs = 1e-3 } }\n', "signals.tolerance pattern 'plant.phy'"),
                       ('[signals]\nignore = ["plant.nosuch"]\n', "signals.ignore pattern 'plant.nosuch'"),
                       ('[metrics]\nignore = ["gas_kgg"]\n', "metrics.ignore pattern 'gas_kgg'")):
        _write(case_file, 'scenario = "../scenarios/short.toml"\n' + text)
        assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 1
        out = capsys.readouterr().out
        assert f"short: baseline kept: {what} matches nothing the run has" in out, out
        assert not (lab / "cases" / "short.json").exists()
    _write(case_file, 'scenario = "../scenarios/short.toml"\n[signals]\ntolerance = { "plant.w_*" = { abs = 1e-3 } }\n')
    assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 0


@pytest.mark.integration
def test_a_case_that_cannot_run_is_reported_and_the_others_still_run(lab, built_fmus, fmu_dir, capsys, tmp_path):
    """One case naming a missing scenario, one with a seed out of range: each is a failed case in the report
    and the JUnit file, and the good case before and after them is still run and reported."""
    cases = lab / "cases"
    _write(cases / "regress_missing.toml", 'scenario = "nosuch.toml"\n')
    _write(cases / "regress_negative_seed.toml", 'scenario = "../scenarios/short.toml"\nseed = -5\n')
    assert main(["regress", str(cases / "regress_short.toml"), "--update", "--fmu-dir", str(fmu_dir)]) == 0
    capsys.readouterr()
    junit = tmp_path / "r.xml"
    # --update: each case is run (without it, a case with no baseline only says to make one)
    assert main(["regress", str(cases / "regress_missing.toml"), str(cases / "regress_short.toml"),
                 str(cases / "regress_negative_seed.toml"), "--update", "--junit-xml", str(junit),
                 "--fmu-dir", str(fmu_dir)]) == 1
    out = capsys.readouterr().out
    assert f"missing: baseline kept: scenario file {cases / 'nosuch.toml'} does not exist" in out, out
    assert re.search(r"^short: unchanged$", out, re.M), out
    assert "negative_seed: baseline kept: seed = -5 must be a whole number from 0 to 2147483647" in out
    assert "regress: baselines written for 1 case(s)" in out
    xml = junit.read_text()
    assert xml.count("<testcase") == 3 and xml.count("<error") == 2


def test_find_cases_takes_one_path_as_one_path(lab):
    """``find_cases("cases")`` searched for the folders "c", "a", ... (and "/" walked the file system)."""
    from orchestrator.regress_case import find_cases

    assert [c.name for c in find_cases(lab / "cases")] == [c.name for c in find_cases([lab / "cases"])]
    assert [c.name for c in find_cases(str(lab / "cases"))] == [c.name for c in find_cases([lab / "cases"])]


def test_select_cases_and_the_case_readers_take_one_path_and_name_a_wrong_argument(lab):
    """select_cases("cases") looked for "c", "a", ... as find_cases had ("no case file or folder c"); a
    None or a number was "expected str, bytes or os.PathLike object" (load_case, find_cases, select_cases),
    run_case(None) "'NoneType' object has no attribute 'scenario'". One path is one; the rest is named."""
    from orchestrator.regress import run_case, select_cases
    from orchestrator.regress_case import CaseFileError, find_cases, load_case

    assert [c.name for c in select_cases(str(lab / "cases"))] == [c.name for c in find_cases([lab / "cases"])]
    assert [c.name for c in select_cases("chapter6_fkeq")] == ["chapter6_fkeq"]
    assert len(select_cases()) == len(select_cases([])) > 1  # no path: the built-in cases
    for call, name in ((lambda: select_cases([1]), "select_cases"), (lambda: find_cases(None), "find_cases"),
                       (lambda: find_cases([lab / "cases", None]), "find_cases")):
        with pytest.raises(CaseFileError, match=rf"^{name} needs case files', folders' or built-in cases' names"):
            call()
    with pytest.raises(CaseFileError, match=r"load_case needs a case file's path \(str or Path\), not NoneType"):
        load_case(None)
    with pytest.raises(TypeError, match=r"run_case takes a RegressionCase, not NoneType"):
        run_case(None)


def test_regress_and_run_scenario_take_what_a_caller_would_pass(lab, built_fmus, fmu_dir, tmp_path):
    """regress(["case.toml"]) was "'str' object has no attribute 'baseline_paths'"; run_scenario of a
    scenario file's path was "'str' object has no attribute 'mapping'": the path is read, the str named."""
    from orchestrator.experiment import run_scenario
    from orchestrator.regress import regress

    with pytest.raises(TypeError, match=r"regress takes RegressionCase objects, not str .*select_cases\(paths\)"):
        regress([str(lab / "cases" / "regress_short.toml")])
    outcome = run_scenario(str(lab / "scenarios" / "short.toml"), tmp_path / "run", fmu_dir=fmu_dir, plots=False)
    assert outcome.error is None and (tmp_path / "run" / "results.csv").is_file()
    with pytest.raises(TypeError, match=r"run_scenario needs a Scenario .* not int"):
        run_scenario(5, tmp_path / "run")


@pytest.mark.integration
def test_a_case_that_compares_nothing_is_an_error_not_a_silent_pass(lab, built_fmus, fmu_dir, capsys):
    """A window inside the run that falls between the compared rows (every 20th of a 20-Hz run: t = 0, 1, 2 s;
    window [1.1, 1.9]) compared no row and passed after the physics changed; so did a case whose compare
    lists select nothing, and one whose ``every`` leaves the first row alone (the initial values). These are now
    refused, naming the fix; the JUnit report of such a run is valid XML
    even when a case's lines hold control characters."""
    import xml.etree.ElementTree as ET

    case_file = lab / "cases" / "regress_short.toml"
    for text, says in (('[metrics]\ncompare = []\n[signals]\nevery = 20\nwindow = [1.1, 1.9]\n',
                        "its window [1.1, 1.9] s holds none of the rows compared (every 20th: t = 0, 1, ... s)"),
                       ('[metrics]\ncompare = []\n[signals]\ncompare = []\n',
                        "the case compares no metric and no signal"),
                       # every 100th of the 61 rows of a 3-s run at 20 Hz: the initial values alone
                       ('[metrics]\ncompare = []\n[signals]\nevery = 100\n',
                        "every 100th of the run's 61 rows is its first row only (t = 0 s, the initial value)")):
        _write(case_file, 'scenario = "../scenarios/short.toml"\n' + text)
        assert main(["regress", str(case_file), "--update", "--fmu-dir", str(fmu_dir)]) == 1
        out = capsys.readouterr().out
        assert says in out, out
        assert not (lab / "cases" / "short.json").exists()
    from orchestrator.regress import CaseReport, junit_xml, select_cases

    case = select_cases([str(case_file)])[0]
    text = junit_xml([CaseReport(case, error="the run failed: FMU says: bad\x01chars\x1b[31m")])
    root = ET.fromstring(text.split("\n", 1)[1])
    assert root.find("testsuite/testcase/error").get("message").endswith("bad\\x01chars\\x1b[31m")


@pytest.mark.integration
@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stopped_regress_reports_the_cases_done_and_blames_no_fmu(lab, built_fmus, fmu_dir, sig, code):
    """Ctrl-C during regress was an FMU failure ("fmi2GetReal failed: KeyboardInterrupt"), the other cases ran
    on and the exit status was 1; SIGTERM ended it with no report. Now it stops the running case between two
    steps, reports the cases done (and the stopped one as such), writes the JUnit report, names the cases
    not run and exits 130 or 143."""
    import signal
    import subprocess
    import sys
    import threading
    import xml.etree.ElementTree as ET

    cases = lab / "cases"
    _write(cases / "regress_a.toml", 'scenario = "../scenarios/short.toml"\n')
    _write(cases / "regress_b.toml", 'scenario = "../scenarios/short.toml"\nstop_time = 3000.0\n')
    _write(cases / "regress_c.toml", 'scenario = "../scenarios/short.toml"\n')
    (cases / "regress_short.toml").unlink()
    junit = lab / "report.xml"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "regress", str(cases), "--update",
                             "--fmu-dir", str(fmu_dir), "--junit-xml", str(junit)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    err: list = []
    in_b = threading.Event()

    def read_stderr() -> None:
        for line in proc.stderr:
            err.append(line)
            if line.startswith("running b"):
                in_b.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert in_b.wait(120), "".join(err)
        import time

        time.sleep(1.0)  # into its run
        proc.send_signal(getattr(signal, sig))
        proc.wait(120)
        reader.join(30)
        out = proc.stdout.read()
    finally:
        proc.kill()
    stderr = "".join(err)
    assert proc.returncode == code, stderr
    assert "fmi2" not in stderr + out and "Traceback" not in stderr
    name = "Ctrl-C" if sig == "SIGINT" else "SIGTERM"
    assert f"b: baseline kept: stopped by {name}: the run was stopped" in out
    assert f"airbearing: stopped by {name}: regress stopped in case b; 1 case(s) not run" in stderr
    assert (cases / "a.json").is_file() and not (cases / "b.json").exists() and not (cases / "c.json").exists()
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("tests") == "2" and suite.get("errors") == "1"
    assert [tc.get("name") for tc in suite.findall("testcase")] == ["a", "b"]


def test_a_bad_case_file_replaces_an_earlier_junit_report_and_same_named_cases_are_told_apart(lab, capsys,
                                                                                               monkeypatch):
    """A case file that cannot be read stops regress before any case: the JUnit file of an earlier run stayed
    in place, and a CI server showed its results as this run's. It is now a report of one error naming the
    file. Two cases of one name in different folders had the same classname and name in the report; they now
    carry their folders."""
    import xml.etree.ElementTree as ET

    from orchestrator.regress import CaseReport, junit_xml, select_cases

    junit = lab / "report.xml"
    junit.write_text("<testsuites><testsuite name='old' tests='5'/></testsuites>")
    _write(lab / "cases" / "regress_typo.toml", 'scenario = "../scenarios/short.toml"\ndescripton = "x"\n')
    assert main(["regress", str(lab / "cases"), "--junit-xml", str(junit)]) == 1
    assert "unknown key(s) descripton" in capsys.readouterr().err
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("errors") == "1" and suite.find("testcase").get("name") == "regress_typo.toml"
    assert "no case was run" in suite.find("testcase/error").text
    (lab / "cases" / "regress_typo.toml").unlink()
    for sub in ("a", "b"):
        _write(lab / "nest" / sub / "regress_same.toml", 'scenario = "../../scenarios/short.toml"\n')
    monkeypatch.chdir(lab)
    cases = select_cases([str(lab / "nest")])
    root = ET.fromstring(junit_xml([CaseReport(c) for c in cases]).split("\n", 1)[1])
    assert [tc.get("classname") for tc in root.iter("testcase")] == ["airbearing.regress.nest.a",
                                                                     "airbearing.regress.nest.b"]
    alone = ET.fromstring(junit_xml([CaseReport(cases[0])]).split("\n", 1)[1])
    assert [tc.get("classname") for tc in alone.iter("testcase")] == ["airbearing.regress"]  # unchanged when unique


def test_two_updates_of_one_baseline_at_once_the_second_is_refused(lab, capsys):
    """Two regress --update runs writing one baseline at once: the last writer won and both said they wrote
    it. While one holds the baseline, the other's case fails naming it, and its baseline is left alone."""
    from orchestrator.regress import _baseline_lock, select_cases

    case_file = lab / "cases" / "regress_short.toml"
    (case,) = select_cases([str(case_file)])
    with _baseline_lock(case):  # another regress --update is writing it
        assert main(["regress", str(case_file), "--update"]) == 1
    out = capsys.readouterr().out
    assert f"short: baseline kept: its baseline {case.baseline_paths[0]} is being written by another regress " \
           "--update (pid " in out
    assert not case.baseline_paths[0].exists()


@pytest.mark.integration
def test_rows_changed_for_every_signal_is_one_line_not_one_per_signal(lab, built_fmus, fmu_dir, capsys):
    """A run on other rows than its baseline's (here a stop time shortened in the case; a hand-edited time
    column does the same) had one failed check per signal, 66 lines of one cause: the signals whose rows
    differ the same way are one check naming how many and the first of them."""
    case_file = lab / "cases" / "regress_short.toml"
    run = ["regress", str(case_file), "--fmu-dir", str(fmu_dir)]
    assert main(run + ["--update"]) == 0
    capsys.readouterr()
    _write(case_file, 'scenario = "../scenarios/short.toml"\nstop_time = 2.0\n')
    assert main(run) == 1
    lines = [line.strip() for line in capsys.readouterr().out.splitlines() if line.startswith("  ")]
    rows = [line for line in lines if "not the same rows" in line]
    assert len(rows) == 1, rows
    assert rows[0] == ("short: signal 66 signals (plant.q_1, plant.q_2, plant.q_3, plant.q_4, ...): baseline 4 rows, "
                       "now 3 rows, tolerance 1e-8 abs (not the same rows (every 20th, 0.0 .. 2.0 s); run --update if "
                       "the change is meant)")
