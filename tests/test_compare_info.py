"""``airbearing compare`` and ``airbearing info``, as a user runs them."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from orchestrator.cli import main

pytestmark = pytest.mark.integration


@pytest.fixture
def run(built_fmus, fmu_dir, capsys):
    def call(*argv: str) -> tuple[int, str, str]:
        argv = list(argv)
        if argv and argv[0] == "simulate":
            argv += ["--fmu-dir", str(fmu_dir)]
        code = main(argv)
        out, err = capsys.readouterr()
        return code, out, err

    return call


def test_compare_two_runs_that_differ_in_one_parameter(run, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run("simulate", "--stop-time", "10", "--out", str(a), "--no-plots")[0] == 0
    assert run("simulate", "--stop-time", "10", "--set", "controller.k_p=0.3", "--out", str(b), "--no-plots")[0] == 0
    code, out, err = run("compare", str(a), str(b), "--out", str(tmp_path / "cmp"))
    assert code == 0, err
    rows = {r["signal"]: r for r in csv.DictReader(open(tmp_path / "cmp" / "differences.csv"))}
    # the same start and noise: nothing differs at t = 0, the commands and then the angles do later
    assert float(rows["controller.u_x"]["max_abs_diff"]) == 2.0  # -1 against +1 somewhere
    assert float(rows["plant.phi"]["max_abs_diff"]) > 1e-4 and float(rows["plant.phi"]["at_time_s"]) > 0.0
    assert rows["plant.phi"]["run"] == "b" and rows["plant.phi"]["interpolated"] == "False"
    code, same, err = run("compare", str(a), str(a))
    assert code == 0 and "reference: 1:a" in same  # the same folder twice: labels numbered
    table = [line for line in same.splitlines()[2:] if line.strip()]
    assert table and all(float(line.split()[2]) == 0.0 for line in table), "a run against itself: no difference"
    assert sorted(p.name for p in (tmp_path / "cmp").glob("*.png")) == ["compare_angles.png", "compare_commands.png",
                                                                       "compare_rates.png"]


def test_compare_notes_runs_that_are_not_of_the_same_thing(run, tmp_path):
    """A bench replay beside a closed-loop simulation share signal names (estimator.q_hat_1, ...) but not their
    meaning; replays of two recordings neither: compare says so (from the runs' summary.json) and still
    compares. Two simulations of the same components, one parameter apart, get no such note; nor do files
    without a summary (another tool's)."""
    def write(folder: Path, summary: dict) -> Path:
        folder.mkdir()
        (folder / "results.csv").write_text("time,estimator.q_hat_1\n0,1\n0.05,0.5\n")
        (folder / "summary.json").write_text(json.dumps(summary))
        return folder

    sim = write(tmp_path / "sim", {"scenario": "chapter6", "components": {"plant": {}, "estimator": {}}})
    sim2 = write(tmp_path / "sim2", {"scenario": "other", "components": {"plant": {}, "estimator": {}}})
    bench = write(tmp_path / "bench", {"recording": "/data/trial_01.csv", "status": "ok"})
    bench2 = write(tmp_path / "bench2", {"recording": "/data/trial_02.csv", "status": "ok"})
    code, out, err = run("compare", str(sim), str(bench))
    assert code == 0, err
    assert ("note: bench is a bench replay of trial_01.csv, the reference sim a simulation of estimator, plant: "
            "the signals share names, not meaning") in out
    assert "estimator.q_hat_1" in out
    code, out, _ = run("compare", str(bench), str(bench2))
    assert code == 0 and "note: bench2 is a bench replay of trial_02.csv, the reference bench a bench replay of " \
        "trial_01.csv" in out
    for pair in ((sim, sim2), (bench, bench)):
        code, out, _ = run("compare", *map(str, pair))
        assert code == 0 and "note:" not in out
    (bench / "summary.json").unlink()
    code, out, _ = run("compare", str(sim), str(bench))
    assert code == 0 and "note:" not in out

def test_compare_refuses_a_missing_run(run, tmp_path):
    code, out, err = run("compare", str(tmp_path / "nothing"), str(tmp_path / "nothing2"))
    assert code == 1 and "is neither a results folder" in err and err.count("\n") == 1


@pytest.mark.parametrize("component", ["plant", "controller", "estimator"])
def test_info_on_our_fmus(run, built_fmus, component):
    code, out, err = run("info", str(built_fmus[component]), "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["fmi_version"] == "2.0" and r["validation"] == []
    names = {v["name"]: v for v in r["variables"]}
    assert all(v["unit"] or v["type"] != "Real" for v in r["variables"])
    outputs = [v for v in r["variables"] if v["causality"] == "output"]
    if component == "plant":
        assert all(v["depends_on"] == [] for v in outputs), "the plant's outputs depend on no input"
    if component == "controller":
        assert len(names["u_x"]["depends_on"]) == 9
    assert r["capabilities"]["canGetAndSetFMUstate"]


def test_info_on_the_c_plant(run, tmp_path):
    from foreign.build_c_plant import build_c_plant

    fmu = build_c_plant(tmp_path)
    code, out, err = run("info", str(fmu))
    assert code == 0, err
    assert "generated by" in out and "validation: no problems found" in out
    assert "seed" in out


def test_compare_reads_libcosim_csv_output(run, tmp_path, fmu_dir):
    """Our Jacobi run against libcosim's CSV of the same SSP: they agree to the rounding of libcosim's
    integer-nanosecond clock (bit for bit at a binary-exact step, tests/test_libcosim.py)."""
    pytest.importorskip("libcosimpy")
    ssp = tmp_path / "loop.ssp"
    assert main(["export-ssp", str(ssp), "--fmu-dir", str(fmu_dir)]) == 0
    ours = tmp_path / "ours"
    assert run("simulate", str(ssp), "--stop-time", "2", "--algorithm", "jacobi", "--seed", "1", "--out", str(ours),
               "--no-plots")[0] == 0
    lc = tmp_path / "libcosim"
    assert run("cosim-libcosim", str(ssp), "--stop-time", "2", "--out", str(lc))[0] == 0
    code, out, err = run("compare", str(ours), str(lc), "--signal", "plant.phi,plant.w_z,controller.u_x")
    assert code == 0, err
    lines = [line.split() for line in out.splitlines()[2:]]
    assert len(lines) == 3 and all(float(cols[2]) < 1e-12 for cols in lines), out


def test_every_plot_of_a_run_names_scenario_algorithm_and_seed(tmp_path, monkeypatch):
    """plot_loop's figures carry the run's label in their title (what save_figure writes)."""
    from orchestrator import plots

    titles = []
    real = plots.save_figure

    def spy(fig, path, run=None):
        out = real(fig, path, run)
        titles.append(fig._suptitle.get_text() if fig._suptitle is not None else "")
        return out

    monkeypatch.setattr(plots, "save_figure", spy)
    import numpy as np

    t = np.arange(0, 2.0, 0.05)
    cols = {"time": t}
    for a in ("phi", "theta", "psi"):
        cols[f"plant.{a}"] = 0.01 * t
        cols[f"estimator.{a}_hat"] = 0.01 * t
        cols[f"estimator.sigma_{a}"] = 0.001 + 0 * t
    for x in "xyz":
        cols[f"plant.w_{x}"] = 0 * t
        cols[f"controller.u_{x}"] = np.sign(np.sin(t))
    made = plots.plot_loop(cols, tmp_path, k_p=0.14, k_d=0.805, dead_band=0.017, title="my-run (jacobi, seed 7)")
    assert len(made) >= 5 and len(titles) == len(made)
    assert all(title.startswith("my-run (jacobi, seed 7): ") for title in titles), titles


def test_compare_reads_a_regression_baseline_csv_gz(run, tmp_path):
    """A regression baseline's signals are a .csv.gz: compare said "'utf-8' codec can't decode byte 0x8b"; it now
    reads them as the CSV they hold."""
    import gzip

    text = "time,plant.phi\n0,0.5\n1,0.25\n"
    (tmp_path / "base.csv.gz").write_bytes(gzip.compress(text.encode()))
    (tmp_path / "now.csv").write_text(text.replace("0.25", "0.3"))
    code, out, err = run("compare", str(tmp_path / "base.csv.gz"), str(tmp_path / "now.csv"))
    assert code == 0, err
    assert "plant.phi" in out and "0.05" in out


def test_load_and_compare_name_a_wrong_argument():
    """load_run(None) was "expected str, bytes or os.PathLike object, not NoneType", compare_runs("ab")
    "'str' object has no attribute 'time'"."""
    from orchestrator.compare import CompareError, compare_runs, load_run

    with pytest.raises(CompareError, match=r"load_run needs a results folder's or file's path \(str or Path\), not "
                                           r"NoneType"):
        load_run(None)
    with pytest.raises(CompareError, match=r"compare_runs needs runs \(orchestrator.compare.load_run\(path\)\), not str"):
        compare_runs("ab")
