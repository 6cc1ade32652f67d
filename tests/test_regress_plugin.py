"""The pytest plugin in a lab's own project (pytester): case files collected, selected, updated, failed.

A temporary project holds a scenario, two case files named ``regress_*.toml``, one more
named by a pattern set in its ``pytest.ini``, a bad one and an ordinary test. Without
baselines the cases fail saying how to make them, and the bad file is a one-line collection
error; ``pytest --airbearing-update`` writes the baselines and lists them, which pass in
the next (fresh) pytest process; after a parameter change, ``pytest -k`` runs only the
chosen case, whose failure shows each failing check once, a line each, in the terminal and
in pytest's JUnit XML. (Rewriting a baseline after a change: tests/test_regress.py.)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

pytest_plugins = ["pytester"]

pytestmark = pytest.mark.integration

SCENARIO = """\
name = "lab-plugin"
system = "reference"
stop_time = 1.5
step = 0.05
order = ["estimator", "controller", "plant"]
seed = 5
seed_parameters = ["plant.seed"]
outputs = ["plant.*", "estimator.*", "controller.*"]

[parameters]
"plant.J_yy" = 1.91
"plant.phi0" = "4 deg"
"plant.theta0" = "-6 deg"
"estimator.phi0" = "4 deg"
"estimator.theta0" = "-6 deg"
"""


@pytest.fixture
def lab(pytester: pytest.Pytester, built_fmus, fmu_dir):
    files = {"scenarios/loop.toml": SCENARIO,
             "cases/regress_alpha.toml": 'scenario = "../scenarios/loop.toml"\n',
             "cases/regress_beta.toml": 'scenario = "../scenarios/loop.toml"\nset = { "plant.theta0" = "-5 deg" }\n'
                                        '[signals]\ncompare = ["plant.*"]\n',
             "cases/gamma.case.toml": 'scenario = "../scenarios/loop.toml"\n[metrics]\ncompare = []\n'}
    for name, text in files.items():
        (pytester.path / name).parent.mkdir(exist_ok=True)
        (pytester.path / name).write_text(text)
    pytester.makefile(".ini", pytest="[pytest]\nairbearing_case_files = regress_*.toml *.case.toml\n")
    pytester.makepyfile(test_ordinary="def test_ordinary():\n    assert 1 + 1 == 2\n")
    # the "=" form: a separate path argument would take part in finding the rootdir
    return pytester, [f"--airbearing-fmu-dir={fmu_dir}", "-p", "no:cacheprovider"]


def test_plugin_collects_updates_selects_and_reports_case_files(lab, monkeypatch):
    pytester, opts = lab
    # on a CI server (CI set) pytest prints whole failure messages in its short summary too,
    # which would count every failing check twice below
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("BUILD_NUMBER", raising=False)
    bad = pytester.path / "cases" / "regress_bad.toml"
    bad.write_text('scenario = "../scenarios/loop.toml"\nstop = 1\n')
    first = pytester.runpytest_subprocess("-v", "--continue-on-collection-errors", *opts)
    first.assert_outcomes(passed=1, failed=3, errors=1)  # no baselines yet; a bad case file
    first.stdout.fnmatch_lines_random([
        "cases/gamma.case.toml::gamma.case FAILED*", "cases/regress_alpha.toml::alpha FAILED*",
        "cases/regress_beta.toml::beta FAILED*", "test_ordinary.py::test_ordinary PASSED*",
        "*alpha: no baseline *alpha.json; run `airbearing regress *regress_alpha.toml --update` "
        "(or pytest --airbearing-update) to create it*",
        "*case file *regress_bad.toml: unknown key(s) stop in the file; known: *"])
    assert "Traceback" not in first.stdout.str()
    bad.unlink()

    update = pytester.runpytest_subprocess("--airbearing-update", *opts)
    update.assert_outcomes(passed=4)
    update.stdout.fnmatch_lines(["*airbearing baselines written*", "cases/regress_alpha.toml::alpha",
                                 "  new baseline (* metrics, 66 signals)"])  # 66: every recorded output (gas included)
    cases = pytester.path / "cases"
    assert (cases / "beta.csv.gz").is_file() and (cases / "gamma.case.json").is_file()
    pytester.runpytest_subprocess(*opts).assert_outcomes(passed=4)

    changed_scenario = SCENARIO.replace('"plant.J_yy" = 1.91', '"plant.J_yy" = 2.3')
    (pytester.path / "scenarios" / "loop.toml").write_text(changed_scenario)
    changed = pytester.runpytest_subprocess("-k", "beta", "--junitxml=report.xml", *opts)
    changed.assert_outcomes(failed=1, deselected=3)
    failing = [line for line in changed.outlines if line.startswith("beta: ")]
    assert failing and len(failing) == len(set(failing))
    assert any(line.startswith("beta: signal plant.theta at t = ") and line.endswith(", tolerance 1e-8 abs")
               for line in failing)
    assert any(line.startswith("beta: metric valve_open_time_s[0]: baseline ") for line in failing)
    assert not any(line.startswith("beta: signal estimator.") for line in failing)  # beta compares plant.* only
    assert "Traceback" not in changed.stdout.str()

    (testcase,) = ET.parse(pytester.path / "report.xml").getroot().iter("testcase")
    assert testcase.get("name") == "beta"
    (failure,) = testcase.iter("failure")
    assert [line for line in failure.text.splitlines() if line.startswith("beta: ")] == failing


def test_a_labs_mistakes_are_one_line_each(lab, monkeypatch, tmp_path):
    """Found by trying the plugin as a lab would: two case files of one name sharing a baselines folder
    (the second's baseline silently overwrote the first's), a case file that is not UTF-8, an empty signal
    rule, --airbearing-fmu-dir naming a file and a hand-edited baseline each get one line (were
    tracebacks or a silent pass), and --airbearing-update writes a damaged baseline again."""
    import json

    pytester, opts = lab
    monkeypatch.delenv("CI", raising=False)
    (pytester.path / "other").mkdir()
    (pytester.path / "other" / "regress_alpha.toml").write_text('scenario = "../scenarios/loop.toml"\nstop_time = 1.0\n')
    shared = f"--airbearing-baselines={tmp_path / 'baselines'}"
    result = pytester.runpytest("cases/regress_alpha.toml", "other/regress_alpha.toml", shared, *opts)
    assert result.ret != 0
    result.stdout.fnmatch_lines(["*case files *regress_alpha.toml and *regress_alpha.toml would share the baseline "
                                 "*alpha.json; rename one*"])
    (pytester.path / "cases" / "regress_latin.toml").write_bytes(b'scenario = "../scenarios/loop.toml"\n'
                                                                 b'description = "caf\xe9"\n')
    (pytester.path / "cases" / "regress_empty_rule.toml").write_text(
        'scenario = "../scenarios/loop.toml"\n[signals]\ntolerance = { "plant.phi" = {} }\n')
    result = pytester.runpytest("cases/regress_latin.toml", "cases/regress_empty_rule.toml", *opts)
    result.stdout.fnmatch_lines(["*case file *regress_latin.toml is not UTF-8 text: save it as UTF-8*"])
    result.stdout.fnmatch_lines(["*signals.tolerance.'plant.phi' is empty: give abs, rel, every and/or window*"])
    assert "Traceback" not in result.stdout.str() and "UnicodeDecodeError" not in result.stdout.str()
    afile = tmp_path / "afile"
    afile.write_text("x")
    result = pytester.runpytest("cases/regress_alpha.toml", f"--airbearing-fmu-dir={afile}", "-p", "no:cacheprovider")
    assert result.ret != 0
    result.stderr.fnmatch_lines([f"*--airbearing-fmu-dir {afile} is a file; it names a folder*"])
    # a baseline edited by hand, then written again by --airbearing-update
    assert pytester.runpytest("cases/regress_alpha.toml", "--airbearing-update", *opts).ret == 0
    doc_path = pytester.path / "cases" / "alpha.json"
    doc = json.loads(doc_path.read_text())
    key = next(k for k, v in doc["metrics"].items() if isinstance(v, float))
    doc["metrics"][key] = [1, 2]
    doc_path.write_text(json.dumps(doc))
    result = pytester.runpytest("cases/regress_alpha.toml", *opts)
    assert result.ret != 0
    result.stdout.fnmatch_lines([f"*alpha.json: metric {key} is [[]1, 2[]], not a number or a string (edited by "
                                 "hand?); run --update to write it again*"])
    assert "TypeError" not in result.stdout.str()
    assert pytester.runpytest("cases/regress_alpha.toml", "--airbearing-update", *opts).ret == 0
    assert pytester.runpytest("cases/regress_alpha.toml", *opts).ret == 0


def test_the_plugin_isolates_and_bounds_the_cases_as_regress_does(lab):
    """--airbearing-isolate and --airbearing-step-timeout reach each case (as airbearing regress --isolate
    --step-timeout: an FMU that crashes or hangs fails its own case); bad values are one line."""
    pytester, opts = lab
    assert pytester.runpytest("cases/regress_alpha.toml", "--airbearing-update", *opts).ret == 0
    result = pytester.runpytest("cases/regress_alpha.toml", "--airbearing-isolate=all",
                                "--airbearing-step-timeout=60", *opts)
    result.assert_outcomes(passed=1)
    result = pytester.runpytest("cases/regress_alpha.toml", "--airbearing-step-timeout=-1", *opts)
    assert result.ret != 0
    result.stderr.fnmatch_lines(["*--airbearing-step-timeout -1.0 must be a positive number of seconds*"])
    result = pytester.runpytest("cases/regress_alpha.toml", "--airbearing-isolate=nosuch", *opts)
    assert result.ret != 0 and "nosuch" in result.stdout.str()
