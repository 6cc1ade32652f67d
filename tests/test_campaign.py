"""Monte Carlo campaigns (orchestrator/campaign.py): the design, Dask execution, failures.

The design tests need no FMU. The integration tests run short (5 s) chapter-6 campaigns:
the per-run table is the same byte for byte with 1 and 2 Dask workers and with and without
instance reuse, and runs with a bad parameter are recorded as failures while the others
complete.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from orchestrator.campaign import CampaignError, make_design, parse_vary, run_campaign
from orchestrator.scenario import default_scenario_path, load_scenario

SCENARIO = load_scenario(default_scenario_path("FKEq"))
DEG = math.pi / 180.0


# -- the design -------------------------------------------------------------------------------

def test_seed_variation_gives_base_plus_index():
    design = make_design(SCENARIO, [parse_vary("seed=100")], runs=4)
    assert [s.seed for s in design] == [100, 101, 102, 103]
    assert [s.seed for s in make_design(SCENARIO, [parse_vary("seed")], runs=2)] == [1, 2]  # scenario seed 1


def test_spread_with_units_is_linspace_over_the_runs():
    design = make_design(SCENARIO, [parse_vary("controller.k_db=0.5deg:2deg")], runs=4)
    np.testing.assert_allclose([s.parameters["controller.k_db"] for s in design],
                               np.linspace(0.5, 2.0, 4) * DEG, rtol=1e-15)


def test_grid_is_a_full_factorial_with_replicates():
    design = make_design(SCENARIO, [parse_vary("controller.k_db=1deg:2deg:2"), parse_vary("controller.k_p=0.1,0.2"),
                                    parse_vary("seed")], runs=3, grid=True)
    assert len(design) == 12
    points = {(s.parameters["controller.k_db"], s.parameters["controller.k_p"]) for s in design}
    assert len(points) == 4
    assert [s.seed for s in design] == list(range(1, 13))


def test_runs_that_would_be_identical_are_refused_and_a_list_alone_runs_once_per_value():
    """A forgotten --vary seed silently gave identical runs: --runs 4 over a list of two values ran each twice
    (the same parameters and seed, bit for bit), as did --grid --runs 2; the statistics were taken over the
    copies. Such a design is refused, naming the two runs and the fix; a design of lists alone, with no
    --runs, runs once per value (it ran 10 runs, five of each)."""
    k_db = parse_vary("controller.k_db=0.01,0.02")
    with pytest.raises(CampaignError, match=r"runs 0 and 2 of the campaign would be identical \(the same "
                                            r"parameters and seed 1: --runs 4 with a list of 2 value\(s\).*"
                                            r"add --vary seed"):
        make_design(SCENARIO, [k_db], runs=4)
    with pytest.raises(CampaignError, match=r"runs 0 and 1 .* identical .* --runs 2 per grid point"):
        make_design(SCENARIO, [k_db], runs=2, grid=True)
    assert [s.parameters["controller.k_db"] for s in make_design(SCENARIO, [k_db])] == [0.01, 0.02]
    assert len(make_design(SCENARIO, [k_db, parse_vary("seed")], runs=4)) == 4  # the seed differs: fine
    assert len(make_design(SCENARIO, [parse_vary("controller.k_p=0.1,0.2,0.3"), k_db])) == 3  # the longest list


def test_grid_refuses_a_spread_without_a_count():
    with pytest.raises(CampaignError, match=r"--grid needs the number of points: write a:b:n instead of"):
        make_design(SCENARIO, [parse_vary("controller.k_db=1deg:2deg")], grid=True)


def test_random_draws_are_reproducible_and_independent_of_other_variations():
    a = make_design(SCENARIO, [parse_vary("plant.T_q=uniform(0.04,0.05)")], runs=50, campaign_seed=7)
    b = make_design(SCENARIO, [parse_vary("plant.J_zz=normal(2.17,0.01)"), parse_vary("plant.T_q=uniform(0.04,0.05)")],
                    runs=50, campaign_seed=7)
    values = [s.parameters["plant.T_q"] for s in a]
    assert values == [s.parameters["plant.T_q"] for s in b]
    assert min(values) >= 0.04 and max(values) < 0.05
    c = make_design(SCENARIO, [parse_vary("plant.T_q=uniform(0.04,0.05)")], runs=50, campaign_seed=8)
    assert values != [s.parameters["plant.T_q"] for s in c]


def test_list_repeats_and_keeps_strings():
    """A list shorter than the runs repeats (with the seed varied, so that no two runs are the same run)."""
    design = make_design(SCENARIO, [parse_vary("estimator.variant=FKEq,FKEqb"), parse_vary("seed")], runs=3)
    assert [s.parameters["estimator.variant"] for s in design] == ["FKEq", "FKEqb", "FKEq"]
    assert [s.seed for s in design] == [1, 2, 3]


@pytest.mark.parametrize("spec, message", [
    ("k_db=1", "must be 'seed' or COMPONENT.VARIABLE=VALUES"),
    ("controller.k_db=uniform(2,1)", "uniform(a, b) needs b > a"),
    ("controller.k_db=1deg:x", "'x' is not a number"),
    ("plant.J_xx=nan:3", "'nan' is not a finite number: a range or a distribution needs finite numbers"),
    ("plant.J_xx=uniform(1,inf)", "'inf' is not a finite number"),
    ("plant.J_xx=linspace(1,nan,3)", "'nan' is not a finite number"),
])
def test_bad_vary_is_refused(spec, message):
    with pytest.raises(CampaignError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_vary(spec)


# -- execution --------------------------------------------------------------------------------

SHORT = 5.0  # s


@pytest.mark.integration
def test_table_does_not_depend_on_workers_or_reuse(built_fmus, fmu_dir, tmp_path):
    variations = [parse_vary("seed"), parse_vary("controller.k_db=0.5deg:2deg")]
    design = make_design(SCENARIO, variations, runs=20)
    tables = {}
    for label, workers, reuse in (("w1", 1, True), ("w2", 2, True), ("serial-fresh", 0, False)):
        result = run_campaign(SCENARIO, design, tmp_path / label, workers=workers, fmu_dir=fmu_dir,
                              stop_time=SHORT, reuse=reuse, plots=label == "w2")
        assert result.summary["ok"] == 20
        tables[label] = (tmp_path / label / "runs.csv").read_bytes()
    assert tables["w1"] == tables["w2"] == tables["serial-fresh"]
    table = pd.read_parquet(tmp_path / "w2" / "runs.parquet")
    assert list(table["run"]) == list(range(20)) and list(table["seed"]) == list(range(1, 21))
    assert table["valve_open_time_s"].notna().all() and table["est_error_rms_deg"].notna().all()
    summary = json.loads((tmp_path / "w2" / "campaign.json").read_text())
    stats = summary["statistics"]["valve_open_time_s"]
    assert stats["n"] == 20 and stats["p5"] <= stats["p50"] <= stats["p95"]
    assert stats["mean"] == pytest.approx(table["valve_open_time_s"].mean(), rel=1e-12)
    for stem in ("settling_time", "gas_use", "estimation_error"):
        assert (tmp_path / "w2" / f"dispersion_{stem}.png").stat().st_size > 0


@pytest.mark.integration
def test_failed_runs_are_recorded_and_the_rest_complete(built_fmus, fmu_dir, tmp_path):
    design = make_design(SCENARIO, [parse_vary("seed"), parse_vary("controller.k_db=1deg,-1,1deg,1deg")], runs=8)
    result = run_campaign(SCENARIO, design, tmp_path, workers=2, fmu_dir=fmu_dir, stop_time=SHORT, plots=False)
    table = pd.read_csv(tmp_path / "runs.csv")
    assert list(table["run"]) == list(range(8))
    failed = table[table["status"] == "failed"]
    assert list(failed["run"]) == [1, 5]
    assert failed["error"].str.contains("component 'controller'").all()
    ok = table[table["status"] == "ok"]
    assert len(ok) == 6 and ok["valve_open_time_s"].notna().all() and ok["error"].isna().all()
    assert result.summary["failed"] == 2 and [f["run"] for f in result.summary["failures"]] == [1, 5]
    # the runs after a failure on the same worker are those of a fresh campaign without the failures
    clean = make_design(SCENARIO, [parse_vary("seed")], runs=8)
    ref = run_campaign(SCENARIO, clean, tmp_path / "ref", workers=0, fmu_dir=fmu_dir, stop_time=SHORT,
                       plots=False).table
    for i in ok["run"]:
        assert ok.loc[ok["run"] == i, "valve_open_time_s"].item() == ref.loc[i, "valve_open_time_s"]


@pytest.mark.integration
def test_unknown_parameter_stops_the_campaign_before_it_starts(built_fmus, fmu_dir, tmp_path):
    from orchestrator.errors import UnknownVariableError

    design = make_design(SCENARIO, [parse_vary("controller.k_dbb=1,2")], runs=2)
    with pytest.raises(UnknownVariableError, match="has no variable 'k_dbb'; did you mean k_db"):
        run_campaign(SCENARIO, design, tmp_path, workers=0, fmu_dir=fmu_dir, stop_time=SHORT)


# -- streaming, resume, the command -----------------------------------------------------------

@pytest.mark.integration
def test_resume_runs_only_missing_and_failed_runs_and_gives_the_same_table(built_fmus, fmu_dir, tmp_path):
    from orchestrator.campaign.journal import JOURNAL_NAME

    design = make_design(SCENARIO, [parse_vary("seed"), parse_vary("controller.k_db=0.5deg:2deg")], runs=6)
    seen = []
    whole = run_campaign(SCENARIO, design, tmp_path / "whole", workers=0, fmu_dir=fmu_dir, stop_time=SHORT,
                         plots=False, progress=lambda done, total, row: seen.append((done, total, row["run"])))
    assert seen == [(k + 1, 6, k) for k in range(6)] and whole.executed == 6
    # a campaign cut short: the header, runs 0, 2 and 3 done, run 2 failed, run 4's line cut by the crash
    lines = (tmp_path / "whole" / JOURNAL_NAME).read_text().splitlines()
    failed2 = json.loads(lines[3])
    failed2.update(status="failed", error="StepError: made up")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / JOURNAL_NAME).write_text("\n".join([lines[0], lines[1], json.dumps(failed2), lines[4]]) + "\n"
                                    + lines[5][:40])
    ran = []
    resumed = run_campaign(SCENARIO, design, cut, workers=0, fmu_dir=fmu_dir, stop_time=SHORT, plots=False,
                           resume=True, progress=lambda done, total, row: ran.append(row["run"]))
    assert ran == [1, 2, 4, 5] and resumed.executed == 4 and resumed.ok == 6
    assert resumed.summary["execution"]["kept_from_journal"] == 2
    for name in ("runs.csv", "runs.parquet"):
        assert (cut / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    # nothing left to do: a second resume runs nothing and writes the same table
    again = run_campaign(SCENARIO, design, cut, workers=0, fmu_dir=fmu_dir, stop_time=SHORT, plots=False, resume=True)
    assert again.executed == 0 and (cut / "runs.csv").read_bytes() == (tmp_path / "whole" / "runs.csv").read_bytes()


@pytest.mark.integration
def test_resume_refuses_the_journal_of_another_campaign(built_fmus, fmu_dir, tmp_path):
    design = make_design(SCENARIO, [parse_vary("seed")], runs=2)
    run_campaign(SCENARIO, design, tmp_path, workers=0, fmu_dir=fmu_dir, stop_time=SHORT, plots=False)
    other = make_design(SCENARIO, [parse_vary("seed=50")], runs=2)
    with pytest.raises(CampaignError, match=r"holds another campaign than the one asked to resume \(it differs "
                                            r"in: design\); use a new --out, or run it again without --resume"):
        run_campaign(SCENARIO, other, tmp_path, workers=0, fmu_dir=fmu_dir, stop_time=SHORT, plots=False, resume=True)


@pytest.mark.integration
def test_the_command_exits_1_on_failed_runs_unless_allowed(built_fmus, fmu_dir, tmp_path, capsys):
    from orchestrator.cli import main

    args = ["campaign", str(default_scenario_path("FKEq")), "--runs", "2", "--vary", "controller.k_db=1deg,-1",
            "--workers", "0", "--stop-time", "2", "--no-plots", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path)]
    assert main(args) == 1
    out, err = capsys.readouterr()
    assert "2 runs, 1 ok, 1 failed" in out and "run 1 failed:" in out
    assert err.strip().splitlines()[-1].startswith("airbearing: error: 1 of 2 runs failed (first: run 1: ")
    assert err.strip().endswith("run them again with --resume or accept them with --allow-failures")
    assert main(args + ["--allow-failures"]) == 0


def test_a_worker_without_the_right_versions_is_told_what_is_missing():
    from orchestrator.campaign.shipping import check_environment

    assert check_environment({"airbearing": "==0.1.0", "numpy": ">=1.26"}, ("orchestrator.campaign.runner",)) is None
    problem = check_environment({"airbearing": "==9.9", "no-such-dist": ">=1", "numpy": "<1"}, ("no_such_module",))
    assert problem.startswith("the worker's Python (")
    for part in ("airbearing is 0.1.0, need airbearing==9.9", "no-such-dist is not installed (need no-such-dist>=1)",
                 "need numpy<1", "cannot import no_such_module (ModuleNotFoundError",
                 "pip install 'airbearing==9.9'"):
        assert part in problem, part


def test_a_scheduler_that_does_not_answer_is_one_line(built_fmus, fmu_dir, tmp_path, capsys, monkeypatch):
    """A closed port: exit 1 with one line naming the address and the fix, no traceback, after the timeout."""
    import socket

    from orchestrator.campaign import execute
    from orchestrator.cli import main

    with socket.socket() as s:  # a port nobody listens on: bound, then closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setattr(execute, "SCHEDULER_TIMEOUT", "1s")
    code = main(["campaign", "--runs", "2", "--vary", "seed", "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--stop-time", "0.5", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("airbearing: error: ")]
    assert len(lines) == 1 and f"--scheduler tcp://127.0.0.1:{port}: no Dask scheduler answered within 1s" in lines[0]


def test_design_size_is_checked_before_anything_is_built():
    """10**8 runs, a grid of 10**12 points, a:b:n with n = 10**9 and seeds past int32: refused at once."""
    from orchestrator.campaign.design import MAX_RUNS

    scenario = load_scenario(default_scenario_path("FKEq"))
    with pytest.raises(CampaignError, match=r"the campaign has 100000000 runs, more than it holds \(--max-runs"):
        make_design(scenario, [], runs=10**8)
    grid = [parse_vary("plant.J_xx=1:2:1000000", max_points=10**6), parse_vary("plant.J_yy=1:2:1000000", 10**6)]
    with pytest.raises(CampaignError, match=r"has 1000000000000 runs"):
        make_design(scenario, grid, grid=True, max_runs=10**6)
    with pytest.raises(CampaignError, match=r"1000000000 points are more than a campaign holds"):
        parse_vary("plant.J_xx=linspace(1, 2, 1000000000)")
    with pytest.raises(CampaignError, match=r"reaches seed 2147483648, past the largest FMI Integer"):
        make_design(scenario, [parse_vary("seed=2147483647")], runs=2)
    assert len(make_design(scenario, [], runs=MAX_RUNS + 1, max_runs=MAX_RUNS + 1)) == MAX_RUNS + 1


@pytest.mark.integration
def test_vary_seed_with_every_seed_parameter_of_its_own_is_refused(built_fmus, fmu_dir, tmp_path):
    """The runs would all draw plant.seed's one stream: refused with the fix, once the system's seed parameters
    are known (the design alone refused it whenever any seed parameter had a value, even with another, such as
    a user's controller.seed, left to vary)."""
    from orchestrator.campaign.execute import prepare_job

    scenario = load_scenario(default_scenario_path("FKEq")).with_overrides(cli_parameters={"plant.seed": 4})
    design = make_design(scenario, [parse_vary("seed")], runs=3)
    with pytest.raises(CampaignError, match=r"--vary seed varies the run's seed, but every seed parameter "
                                            r"\(plant.seed\) has a value of its own"):
        prepare_job(scenario, fmu_dir, 1.0, True, design)
    assert len(make_design(scenario, [], runs=3)) == 3


@pytest.mark.integration
def test_a_varied_seed_parameter_is_what_each_run_uses_even_when_the_scenario_has_a_seed(built_fmus, fmu_dir,
                                                                                          tmp_path):
    """``--vary plant.seed=...`` on a scenario with ``seed = 1``: each run draws its own plant.seed (they
    were all run with the scenario's seed, identical, while runs.csv listed the varied values); and a
    seed parameter the scenario gives a value of its own keeps it in every run, as in a single run."""
    assert SCENARIO.seed is not None
    design = make_design(SCENARIO, [parse_vary("plant.seed=1,5")], runs=2)
    table = run_campaign(SCENARIO, design, tmp_path / "varied", workers=0, fmu_dir=fmu_dir, stop_time=SHORT,
                         plots=False).table
    assert list(table["plant.seed"]) == [1, 5]
    assert table.loc[0, "est_error_rms_deg"] != table.loc[1, "est_error_rms_deg"]
    # run 1 (plant.seed = 5) is the campaign of the scenario seeded 5
    five = SCENARIO.with_overrides(seed=5)
    ref = run_campaign(five, make_design(five, [], runs=1), tmp_path / "five", workers=0, fmu_dir=fmu_dir,
                       stop_time=SHORT, plots=False).table
    assert table.loc[1, "est_error_rms_deg"] == ref.loc[0, "est_error_rms_deg"]
    # plant.seed given by the scenario: every run keeps it, whatever the run's seed
    own = SCENARIO.with_overrides(cli_parameters={"plant.seed": 5})
    # (two runs that differ in a parameter the euler measurement leaves unused: the same run twice is refused)
    kept = run_campaign(own, make_design(own, [parse_vary("estimator.mag_dev_weight=1,2")], runs=2), tmp_path / "own",
                        workers=0, fmu_dir=fmu_dir, stop_time=SHORT, plots=False).table
    assert list(kept["est_error_rms_deg"]) == [ref.loc[0, "est_error_rms_deg"]] * 2


def test_statistics_of_a_metric_no_run_could_compute():
    """A controller with other output names has no valve firings: its Int64 column holds pd.NA in every run,
    and the statistics raised a TypeError after every run had finished (campaign.json was not written)."""
    import pandas as pd

    from orchestrator.campaign.report import statistics

    table = pd.DataFrame({"status": ["ok", "ok", "ok"], "valve_firings": pd.array([None, None, None], dtype="Int64"),
                          "settling_time_s": [1.0, None, 3.0]})
    stats = statistics(table, ["valve_firings", "settling_time_s"])
    assert stats["valve_firings"] == {"n": 0}
    assert stats["settling_time_s"]["n"] == 2 and stats["settling_time_s"]["mean"] == 2.0
    table["valve_firings"] = pd.array([4, None, 6], dtype="Int64")
    assert statistics(table, ["valve_firings"])["valve_firings"]["mean"] == 5.0


def test_the_campaign_api_names_a_wrong_argument(tmp_path):
    """Found by trying the API: parse_vary(None) and a design of strings were AttributeErrors, runs = "3" a
    TypeError from a comparison, workers = "2" another; grid = "no" and plots = "no" were taken as true and a
    campaign_seed of text ran. Each is one line naming the argument; nothing is written."""
    from orchestrator.campaign import CampaignError, make_design, parse_vary, run_campaign

    v = parse_vary("plant.T_q=0.04:0.05:3")
    design = make_design(SCENARIO, [v])
    for call, message in (
            (lambda: parse_vary(None), r"a --vary specification is a string such as"),
            (lambda: make_design(SCENARIO, v), r"variations must be a sequence of Variation: put the one in a list"),
            (lambda: make_design(SCENARIO, ["plant.T_q=0.04:0.05:3"]), r"parse_vary\(spec\) makes one"),
            (lambda: make_design(SCENARIO, [v], runs="3"), r"runs = '3' must be a whole number"),
            (lambda: make_design(SCENARIO, [v], runs=2.5), r"runs = 2.5 must be a whole number"),
            (lambda: make_design(SCENARIO, [v], grid="no"), r"grid = 'no' is not allowed: it must be True or False"),
            (lambda: make_design(SCENARIO, [v], campaign_seed="x"), r"campaign_seed = 'x' must be a whole number"),
            (lambda: run_campaign(SCENARIO, design, None, workers=0), r"out_dir must be a folder's path"),
            (lambda: run_campaign(SCENARIO, design, tmp_path / "c", workers="2"), r"workers = '2' must be a whole"),
            (lambda: run_campaign(SCENARIO, design, tmp_path / "c", workers=0, plots="no"),
             r"plots = 'no' is not allowed"),
            (lambda: run_campaign(SCENARIO, ["run"], tmp_path / "c", workers=0), r"design must be a list of RunSpec"),
            (lambda: run_campaign(SCENARIO, design, tmp_path / "c", workers=0, trajectories=1),
             r"trajectories = 1 must be a folder's path or URL")):
        with pytest.raises(CampaignError, match=message):
            call()
    with pytest.raises(TypeError, match=r"make_design needs a Scenario"):
        make_design(None, [v])
    with pytest.raises(TypeError, match=r"run_campaign needs a Scenario"):
        run_campaign(None, design, tmp_path / "c", workers=0)
    assert not (tmp_path / "c").exists()
    assert len(make_design(SCENARIO, [v, parse_vary("seed")], runs=np.int64(2), grid=np.bool_(True))) == 6  # numpy's


def test_a_campaign_runs_a_replacement_through_its_name_mapping(built_fmus, fmu_dir, tmp_path):
    """A replacement controller whose names differ (a saturated PD with att_roll ..., rate_x ..., cmd_x ...
    and gains gain_angle, gain_rate) and its name-mapping file: a campaign refused it ("campaigns do not
    support name-mapping files yet"). Now --vary and the scenario's parameters are written with the
    interface's names and set under the replacement's (a varied gain changes the run), and the metrics read
    the commands under the interface's names (the valve firings come from controller.u_*)."""
    import dataclasses

    from renamed_controller import build_renamed_pd

    fmu, names = build_renamed_pd(tmp_path, "OtRenamedCampaignPD", gains=True)
    scenario = dataclasses.replace(
        SCENARIO, parameters={k: v for k, v in SCENARIO.parameters.items()
                              if not k.startswith("controller.") or k in ("controller.k_p", "controller.k_d")},
        replace={"controller": str(fmu)}, mapping={"controller": str(names)})
    design = make_design(scenario, [parse_vary("controller.k_p=2,20")])
    result = run_campaign(scenario, design, tmp_path / "c", workers=0, fmu_dir=fmu_dir, stop_time=10.0, plots=False)
    table = result.table
    assert list(table["status"]) == ["ok", "ok"], list(table["error"])
    assert list(table["controller.k_p"]) == [2.0, 20.0]
    assert table["valve_firings"].notna().all() and (table["valve_firings"] > 0).all()
    assert table["valve_open_time_s"].iloc[0] != table["valve_open_time_s"].iloc[1]  # the gain reached the FMU
