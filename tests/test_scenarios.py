"""A user's own scenarios: seeds that cannot be forgotten, keys and types checked, the estimator's start.

Written as a new user would hit them: a scenario from scratch (no ``seed_parameters``),
a misspelt key, a wrong type, a seed too large for the FMU, only the plant's start set.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.results import read_csv
from orchestrator.scenario import KEYS, ScenarioError, keys_table, load_scenario

pytestmark = pytest.mark.integration

DOCS = Path(__file__).resolve().parents[1] / "docs"

FROM_SCRATCH = """
name = "scratch"
stop_time = 2.0
[parameters]
"plant.phi0" = "10 deg"
"plant.theta0" = "-5 deg"
"plant.psi0" = "20 deg"
"""


@pytest.fixture
def run(built_fmus, fmu_dir, capsys):
    def call(*argv: str) -> tuple[int, str, str]:
        argv = list(argv)
        if argv and argv[0] in ("simulate", "scenario"):
            argv += ["--fmu-dir", str(fmu_dir)]
        code = main(argv)
        out, err = capsys.readouterr()
        return code, out, err

    return call


def _scratch(tmp_path: Path, text: str = FROM_SCRATCH) -> Path:
    path = tmp_path / "scratch.toml"
    path.write_text(text)
    return path


def test_a_scenario_from_scratch_gets_its_seed_into_the_plant(run, tmp_path):
    path = _scratch(tmp_path)
    for seed in ("5", "6"):
        code, out, err = run("simulate", str(path), "--seed", seed, "--out", str(tmp_path / seed), "--no-plots")
        assert code == 0, err
    a, b = (read_csv(tmp_path / s / "results.csv")["plant.meas_phi"] for s in ("5", "6"))
    assert not np.array_equal(a, b), "two seeds, two noise streams"
    summary = json.loads((tmp_path / "5" / "summary.json").read_text())
    assert summary["seed"] == 5 and summary["seeds"] == {"plant.seed": 5}


def test_the_estimator_starts_where_the_plant_does_unless_given(run, tmp_path):
    path = _scratch(tmp_path)
    code, out, err = run("simulate", str(path), "--out", str(tmp_path / "a"), "--no-plots")
    assert code == 0, err
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["estimator_initial_attitude"]["source"] == "plant"
    np.testing.assert_allclose(summary["estimator_initial_attitude"]["euler_deg"], [10.0, -5.0, 20.0])
    rows = read_csv(tmp_path / "a" / "results.csv")
    assert abs(math.degrees(rows["estimator.phi_hat"][0] - rows["plant.phi"][0])) < 0.5
    # given explicitly: kept, and the summary says so
    given = _scratch(tmp_path, FROM_SCRATCH + '"estimator.phi0" = "0 deg"\n')
    code, out, err = run("simulate", str(given), "--out", str(tmp_path / "b"), "--no-plots")
    assert code == 0, err
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["estimator_initial_attitude"]["source"] == "given"
    assert summary["estimator_initial_attitude"]["euler_deg"][0] == 0.0


def test_two_components_with_seeds_never_share_one(built_fmus):
    from orchestrator.master import System
    from orchestrator.seeds import assign_seeds, derived_seed

    system = System()
    system.add_component("plant", built_fmus["plant"])
    system.add_component("plant2", built_fmus["plant"])
    seeds = assign_seeds(system, 7)
    assert seeds == {"plant.seed": 7, "plant2.seed": derived_seed(7, "plant2.seed")}
    assert seeds["plant2.seed"] != 7
    assert assign_seeds(system, 8)["plant2.seed"] != seeds["plant2.seed"]


def test_a_seed_with_nothing_to_receive_it_is_refused(built_fmus):
    from orchestrator.master import System
    from orchestrator.seeds import SeedError, assign_seeds

    system = System()
    system.add_component("controller", built_fmus["controller"])
    with pytest.raises(SeedError, match=r"seed 3 has nothing to receive it: .* seed_parameters"):
        assign_seeds(system, 3)
    assert assign_seeds(system, None) == {}


def test_a_seed_parameter_given_its_own_value_keeps_it(built_fmus, fmu_dir):
    """--set plant.seed=5 (or a scenario's plant.seed) wins over the scenario's seed, which used to
    overwrite it silently; the other seed parameters still follow the scenario's seed."""
    from orchestrator.experiment import resolve_system
    from orchestrator.scenario import Scenario

    base = Scenario(name="s", seed=1, stop_time=1.0)
    given = resolve_system(base.with_overrides(cli_parameters={"plant.seed": 5}), fmu_dir)
    assert given.system.component("plant").parameters["seed"] == 5 and given.origins["plant.seed"] == "--set"
    assert "plant.seed" not in given.seeds
    seeded = resolve_system(base, fmu_dir)
    assert seeded.system.component("plant").parameters["seed"] == 1 and seeded.origins["plant.seed"] == "seed"


@pytest.mark.parametrize("seed", [str(2**32 + 1), str(2**80), "-1"])
def test_seeds_outside_an_fmi_integer_are_refused(run, tmp_path, seed):
    code, out, err = run("simulate", str(_scratch(tmp_path)), "--seed", seed, "--out", str(tmp_path / "o"))
    assert code == 1
    assert err.startswith("airbearing: error: seed") and "2147483647" in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "results.csv").exists()


@pytest.mark.parametrize("line, message", [
    ("seed = 1.5", r"seed = 1.5 must be a whole number"),
    ("stop_time = true", r"stop_time = True must be a number of seconds"),
    ("step = [0.05]", r"step = \[0.05\] must be a number of seconds"),
    ('parameters = "plant.J_xx = 2"', r"parameters must be a table"),
    ('stop_tme = 10', r"unknown key\(s\) stop_tme \(did you mean stop_time\?\)"),
    ('algorithm = 3', r"algorithm = 3 must be a string"),
    ("steady_after = -5", r"steady_after = -5.0 must be a finite number of seconds, not before start_time"),
    ('name = "../elsewhere"', r"name = '../elsewhere' must be a plain name, without '/'"),
    ('name = ""', r"name = '' must be a plain name"),
    ('[parameters.plant]\nJ_xx = [1, 2]', r"parameters.plant.J_xx = \[1, 2\] must be a number or a string"),
])
def test_wrong_keys_and_types_name_the_key(tmp_path, line, message):
    path = tmp_path / "bad.toml"
    path.write_text(line + "\n")
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


@pytest.mark.parametrize("field, value, message", [
    ("stop_time", "a", r"scenario stop_time = 'a' must be a number of seconds"),
    ("outputs", "plant.*", r"scenario outputs = 'plant.\*' must be a list of strings"),
    ("order", "plant", r"scenario order = 'plant' must be a list of strings \(or None\)"),
    ("convert", "plant.u_x", r"scenario convert = 'plant.u_x' must be a list of strings"),
    ("parameters", [1], r"scenario parameters = \[1\] must be a dict keyed by strings"),
    ("replace", ["plant"], r"scenario replace = \['plant'\] must be a dict"),
    ("name", 3, r"scenario name = 3 must be a string"),
])
def test_a_scenario_made_in_python_is_checked_as_a_file_is(tmp_path, field, value, message):
    """A Scenario made in Python with an entry of the wrong type: an outputs string was read letter by
    letter (the run then failed inside), an order string too, convert named 'p', 'l', 'a', ..., a list
    for parameters was "'list' object has no attribute 'items'", a name 3 ran. run_scenario now checks it
    (Scenario.validate) before anything is built or written."""
    from orchestrator.experiment import run_scenario
    from orchestrator.scenario import Scenario

    with pytest.raises(ScenarioError, match=message):
        run_scenario(Scenario(stop_time=1.0).with_overrides(**{field: value}), tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ScenarioError, match=r"load_scenario needs a scenario file's path \(str or Path\), not NoneType"):
        load_scenario(None)


def test_parameters_per_component_equal_the_dotted_names(tmp_path):
    """[parameters.plant] J_xx = 1, plant.J_xx = 1 under [parameters] and "plant.J_xx" = 1: one scenario."""
    forms = ['[parameters]\n"plant.J_xx" = 1.5\n"controller.k_db" = "2 deg"\n',
             '[parameters]\nplant.J_xx = 1.5\ncontroller.k_db = "2 deg"\n',
             '[parameters.plant]\nJ_xx = 1.5\n[parameters.controller]\nk_db = "2 deg"\n']
    loaded = []
    for k, text in enumerate(forms):
        (tmp_path / f"s{k}.toml").write_text(text)
        loaded.append(load_scenario(tmp_path / f"s{k}.toml").parameters)
    assert loaded[0] == loaded[1] == loaded[2] == {"plant.J_xx": 1.5, "controller.k_db": math.radians(2.0)}


def test_docs_list_every_scenario_key():
    """docs/scenarios.md holds the table made from the code's KEYS, so the two cannot drift."""
    text = (DOCS / "scenarios.md").read_text()
    assert keys_table() in text
    import dataclasses

    from orchestrator.scenario import Scenario

    fields = {f.name for f in dataclasses.fields(Scenario)} - {"base_dir", "cli_parameters"}
    assert fields == {k.name for k in KEYS}, "every Scenario field is a documented key"


def test_shipped_scenarios_load(tmp_path):
    for path in sorted((Path(__file__).resolve().parents[1] / "orchestrator" / "scenarios").glob("*.toml")):
        load_scenario(path)


def test_short_run_has_no_nan_window(run, tmp_path):
    """--stop-time 20 is before the steady window of 35 s: the window's figures are absent, not NaN."""
    code, out, err = run("simulate", "--stop-time", "20", "--out", str(tmp_path), "--no-plots")
    assert code == 0, err
    assert not re.search(r"\bnan\b", out.lower())
    assert re.search(r"steady_after", (tmp_path / "summary.json").read_text())


def test_scenario_show_against_a_hand_checked_scenario(run, tmp_path):
    path = _scratch(tmp_path, "seed = 4\n" + FROM_SCRATCH + '"controller.k_p" = 0.2\n')
    code, out, err = run("scenario", "show", str(path), "--set", "controller.k_db=0.5deg", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert (r["step_s"], r["stop_time_s"], r["algorithm"]) == (0.05, 2.0, "gauss-seidel")
    assert r["order"] == ["estimator", "controller", "plant"]
    assert r["seeds"] == {"plant.seed": 4}
    ctrl = r["components"]["controller"]["parameters"]
    assert ctrl["k_p"] == {"value": 0.2, "origin": "scenario", "unit": "1"}
    assert ctrl["k_db"]["origin"] == "--set" and ctrl["k_db"]["value"] == pytest.approx(math.radians(0.5))
    assert ctrl["k_d"]["origin"] == "FMU default" and ctrl["k_d"]["value"] == 0.805
    est = r["components"]["estimator"]["parameters"]
    assert est["phi0"]["origin"] == "estimator_initial = plant"
    assert est["phi0"]["value"] == pytest.approx(math.radians(10.0))
    assert r["components"]["plant"]["parameters"]["seed"] == {"value": 4, "origin": "seed", "unit": ""}
    assert "controller.u_x -> plant.u_x" in r["connections"] and len(r["connections"]) == 21
    code, text, err = run("scenario", "show", str(path))
    assert code == 0 and "k_p = 0.2  [scenario]" in text and "seed 4: plant.seed = 4" in text


def _keys(d: dict, prefix: str = "") -> set:
    out = set()
    for k, v in d.items():
        out.add(prefix + k)
        if isinstance(v, dict):
            out |= _keys(v, prefix + k + ".")
    return out


def test_every_metric_of_a_run_is_defined_in_docs_metrics(run, tmp_path):
    code, out, err = run("simulate", "--stop-time", "40", "--out", str(tmp_path), "--no-plots")
    assert code == 0, err
    metrics = json.loads((tmp_path / "summary.json").read_text())["metrics"]
    text = (DOCS / "metrics.md").read_text()
    undocumented = sorted(k for k in _keys(metrics) if f"`{k}`" not in text and not any(
        f"`{k}.{sub}`" in text for sub in ("mean_deg", "rms_all_deg")))
    assert undocumented == []
