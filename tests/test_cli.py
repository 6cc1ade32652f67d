"""The ``airbearing`` command end to end on the reference loop (short runs)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.results import read_csv

pytestmark = pytest.mark.integration


@pytest.fixture
def run(built_fmus, fmu_dir, capsys):
    """Call the command with the session's FMU folder; return (exit code, stdout, stderr)."""

    def call(*argv: str) -> tuple[int, str, str]:
        argv = list(argv)
        if argv and argv[0] in ("simulate", "export-ssp"):
            argv += ["--fmu-dir", str(fmu_dir)]
        code = main(argv)
        out, err = capsys.readouterr()
        return code, out, err

    return call


def test_simulate_writes_results_summary_and_plots(run, tmp_path):
    code, out, err = run("simulate", "--stop-time", "3", "--out", str(tmp_path))
    assert code == 0, err
    data = read_csv(tmp_path / "results.csv")
    assert list(data)[0] == "time"
    assert len(data["time"]) == 61
    assert {"plant.phi", "estimator.phi_hat", "controller.u_x"} <= set(data)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "ok"
    assert summary["algorithm"] == "gauss-seidel"
    assert summary["order"] == ["estimator", "controller", "plant"]
    assert summary["seed"] == 1
    assert summary["estimator"]["q_noise"] == "step"
    assert {"python", "numpy", "fmpy", "pythonfmu"} <= set(summary["versions"])
    assert {"angles.png", "phase_plane.png", "residuals.png"} <= set(summary["plots"])
    for name in summary["plots"]:
        assert (tmp_path / name).stat().st_size > 10_000


def test_chapter6_rerun_is_bit_identical(run, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run("simulate", "--out", str(a), "--no-plots")[0] == 0
    assert run("simulate", "--out", str(b), "--no-plots")[0] == 0
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()


def test_another_seed_gives_other_noise(run, tmp_path):
    assert run("simulate", "--stop-time", "1", "--out", str(tmp_path / "a"), "--no-plots")[0] == 0
    assert run("simulate", "--stop-time", "1", "--seed", "2", "--out", str(tmp_path / "b"), "--no-plots")[0] == 0
    a = read_csv(tmp_path / "a" / "results.csv")["plant.gyro_x"]
    b = read_csv(tmp_path / "b" / "results.csv")["plant.gyro_x"]
    assert not np.array_equal(a, b)


def test_a_seed_that_no_parameter_takes_is_said_to_be_unused(run, tmp_path):
    """--set plant.seed=5 on the chapter-6 scenario (seed 1): the run uses 5, and its first line says
    the scenario's seed went nowhere instead of "seed 1"."""
    code, out, err = run("simulate", "--stop-time", "1", "--set", "plant.seed=5", "--out", str(tmp_path / "a"),
                         "--no-plots")
    assert code == 0, err
    assert out.splitlines()[0].endswith("seed 1 unused (plant.seed = 5 given its own value)"), out
    assert run("simulate", "--stop-time", "1", "--seed", "5", "--out", str(tmp_path / "b"), "--no-plots")[0] == 0
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()


def test_export_ssp_reads_back_and_runs_to_the_same_results(run, tmp_path):
    ssp = tmp_path / "loop.ssp"
    code, out, err = run("export-ssp", str(ssp))
    assert code == 0, err
    scenario = tmp_path / "from_ssp.toml"
    source = Path(__file__).resolve().parents[1] / "orchestrator" / "scenarios" / "chapter6_fkeq.toml"
    text = source.read_text().replace('system = "reference"', f'system = "{ssp}"')
    scenario.write_text(text)
    assert run("simulate", "--stop-time", "5", "--out", str(tmp_path / "ref"), "--no-plots")[0] == 0
    code, out, err = run("simulate", str(scenario), "--stop-time", "5", "--out", str(tmp_path / "ssp"), "--no-plots")
    assert code == 0, err
    assert (tmp_path / "ref" / "results.csv").read_bytes() == (tmp_path / "ssp" / "results.csv").read_bytes()


def test_jacobi_is_recorded_in_the_summary(run, tmp_path):
    assert run("simulate", "--stop-time", "1", "--algorithm", "jacobi", "--out", str(tmp_path), "--no-plots")[0] == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["algorithm"] == "jacobi"


# -- errors a person can act on: one line, exit 1, results so far on disk ---------------------

def test_missing_replacement_fmu(run, tmp_path):
    code, out, err = run("simulate", "--replace", f"plant={tmp_path / 'nope.fmu'}", "--out", str(tmp_path))
    assert code == 1
    assert err.count("\n") == 1
    assert "airbearing: error:" in err and "'plant'" in err and "nope.fmu does not exist" in err


def test_misspelt_parameter_suggests_the_close_name(run, tmp_path):
    code, out, err = run("simulate", "--set", "controller.k_bd=0.5deg", "--out", str(tmp_path))
    assert code == 1
    assert "k_bd" in err and "k_db" in err
    assert err.count("\n") == 1


def test_unphysical_parameter_names_it_and_keeps_the_summary(run, tmp_path):
    code, out, err = run("simulate", "--set", "plant.T_q=-1", "--out", str(tmp_path), "--no-plots")
    assert code == 1
    assert "T_q" in err and "plant" in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["error_component"] == "plant"
    assert summary["rows"] == 0 and summary["last_time_s"] is None, "it failed before the first row"
    assert (tmp_path / "results.csv").exists()


@pytest.fixture(scope="module")
def nan_controller(tmp_path_factory) -> Path:
    import sys

    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "fmus_for_tests" / "ot_nan_controller.py"
    fmu = Path(FmuBuilder.build_FMU(script, dest=tmp_path_factory.mktemp("nan"), project_files=[]))
    sys.modules.pop(script.stem, None)
    return fmu


def _scenario_without(tmp_path: Path, component: str) -> Path:
    """The chapter-6 scenario less the parameters of one component (a replacement may lack them)."""
    source = Path(__file__).resolve().parents[1] / "orchestrator" / "scenarios" / "chapter6_fkeq.toml"
    lines = [ln for ln in source.read_text().splitlines() if not ln.startswith(f'"{component}.')]
    path = tmp_path / f"without_{component}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_replacement_lacking_a_scenario_parameter_is_named(run, tmp_path, nan_controller):
    code, out, err = run("simulate", "--replace", f"controller={nan_controller}", "--out", str(tmp_path))
    assert code == 1
    assert err == "airbearing: error: component 'controller' (OtNanController) has no variable 'k_p'\n"


def test_nan_from_a_swapped_component_names_component_variable_and_time(run, tmp_path, nan_controller):
    scenario = _scenario_without(tmp_path, "controller")
    code, out, err = run("simulate", str(scenario), "--replace", f"controller={nan_controller}", "--stop-time", "5",
                         "--out", str(tmp_path), "--no-plots")
    assert code == 1
    assert err.splitlines()[0] == "airbearing: error: component 'controller': output u_x is nan at t = 1.05 s"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["error_component"] == "controller" and summary["error_variable"] == "u_x"
    rows = read_csv(tmp_path / "results.csv")["time"]
    assert rows[-1] == pytest.approx(1.0)  # every complete row before the failure is on disk


def test_bad_scenario_file_is_one_line(run, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('stop_tme = 10\n')
    code, out, err = run("simulate", str(bad))
    assert code == 1
    assert "stop_tme" in err and err.count("\n") == 1


def test_validate_reports_no_problems(run, built_fmus):
    code, out, err = run("validate", str(built_fmus["estimator"]))
    assert code == 0 and "no problems" in out


def test_a_build_folder_holding_a_users_fmu_of_the_same_name_is_not_overwritten(tmp_path, fmu_dir, built_fmus,
                                                                                capsys):
    """--fmu-dir naming a folder where a user keeps their own controller as BangBangController.fmu: the build
    overwrote it silently with ours, and the run was of the built-in controller. It is now refused, naming
    the file; our own FMUs copied there (no .sha stamp beside them) are recognised and rebuilt or kept."""
    import shutil

    from orchestrator.cli import main

    folder = tmp_path / "mine"
    folder.mkdir()
    theirs = Path(__file__).parent.parent.parent / "shared" / "data" / "reference-fmus" / "Stair.fmu"
    if not theirs.is_file():
        pytest.skip("the Reference FMUs are not at hand")
    shutil.copyfile(theirs, folder / "BangBangController.fmu")
    before = (folder / "BangBangController.fmu").read_bytes()
    assert main(["simulate", "--fmu-dir", str(folder), "--stop-time", "1", "--out", str(tmp_path / "o"),
                 "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert f"{folder / 'BangBangController.fmu'} was not built here" in err and "give another build folder" in err
    assert (folder / "BangBangController.fmu").read_bytes() == before
    ours = tmp_path / "copied"
    ours.mkdir()
    for fmu in built_fmus.values():
        shutil.copyfile(fmu, ours / fmu.name)
    assert main(["simulate", "--fmu-dir", str(ours), "--stop-time", "1", "--out", str(tmp_path / "o2"),
                 "--no-plots"]) == 0
