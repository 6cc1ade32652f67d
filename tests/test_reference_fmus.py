"""The master on FMUs we did not write: the Modelica Reference FMUs (FMI 2.0, co-simulation).

Each FMU alone must give the rows ``fmpy.simulate_fmu(..., fmi_type="CoSimulation",
output_interval=h)`` gives with the same step, time labels and values bit for bit, over
its default experiment (docs/timing.md). The FMUs are read from
``../shared/data/reference-fmus/``; the tests skip with a message when it is absent.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.master import SimulationOptions, System, simulate
from orchestrator.model_description import load_fmu_info

REF = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference-fmus"
pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not REF.is_dir(), reason=f"the Reference FMUs are not at {REF}")]

#: name -> communication step: the default experiment's, else fmpy's automatic interval (stop / 500)
STEPS = {"Dahlquist": 0.1, "VanDerPol": 0.01, "BouncingBall": 0.01, "Stair": 0.2, "Feedthrough": 0.004,
         "Resource": 0.002}


def _experiment(name: str) -> tuple[float, float, float]:
    info = load_fmu_info(REF / f"{name}.fmu")
    exp = info.default_experiment
    return exp.get("start_time", 0.0), exp["stop_time"], STEPS[name]


def _fmpy(name: str, h: float, stop: float, **kwargs) -> np.ndarray:
    import fmpy

    return fmpy.simulate_fmu(str(REF / f"{name}.fmu"), fmi_type="CoSimulation", output_interval=h,
                             stop_time=stop, **kwargs)


@pytest.mark.parametrize("name", list(STEPS))
def test_alone_equals_fmpy_row_for_row(name):
    t0, stop, h = _experiment(name)
    ref = _fmpy(name, h, stop)
    system = System()
    system.add_component("m", REF / f"{name}.fmu")
    r = simulate(system, SimulationOptions(stop_time=stop, start_time=t0, step=h))
    assert len(r.time) == len(ref), f"{name}: {len(r.time)} rows, fmpy {len(ref)}"
    assert r.time.tobytes() == np.asarray(ref["time"], dtype=float).tobytes(), f"{name}: time labels differ"
    for col in ref.dtype.names[1:]:
        ours = r[f"m.{col}"]
        theirs = np.asarray(ref[col], dtype=float)
        assert ours.tobytes() == theirs.tobytes(), f"{name}.{col} differs from fmpy"


def test_stair_ends_itself_and_the_run_ends_there():
    """Stair returns fmi2Discard with fmi2Terminated: a clean end with the last row at its last successful time."""
    t0, stop, h = _experiment("Stair")
    system = System()
    system.add_component("stair", REF / "Stair.fmu")
    r = simulate(system, SimulationOptions(stop_time=stop, step=h))
    assert r.terminated_by == "stair"
    assert r.end_time == pytest.approx(9.0) and r.time[-1] == r.end_time and stop == 10.0
    assert r["stair.counter"][-1] == _fmpy("Stair", h, stop)["counter"][-1]


def test_dahlquist_row_zero_is_the_initial_value():
    """The issue's symptom: x(0) = 1 under t = 0, x(h) = exp-like decay under t = h (no row labelled early)."""
    system = System()
    system.add_component("d", REF / "Dahlquist.fmu")
    r = simulate(system, SimulationOptions(stop_time=1.0, step=0.1))
    assert r["d.x"][0] == 1.0
    assert r["d.x"][1] == pytest.approx(0.9)  # the FMU's fixed-step forward Euler: 1 - h
    assert len(r.time) == 11  # no doStep beyond the stop time


def _feedthrough_pair(table: bool) -> System:
    """Feedthrough ``a`` (inputs of every type set as start values, the Real driven by a ramp) connected,
    output to input for all six types, to Feedthrough ``b``."""
    system = System()
    if table:
        t = np.arange(0, 51) * 0.01
        system.add_table("ramp", t, {"y": 1.0 + t * 10.0})
    system.add_component("a", REF / "Feedthrough.fmu", parameters={
        "Float64_discrete_input": 2.5, "Int32_input": 7, "Boolean_input": True, "String_input": "hello, \"world\"",
        "Enumeration_input": 2})
    system.add_component("b", REF / "Feedthrough.fmu")
    if table:
        system.connect("ramp.y", "a.Float64_continuous_input")
    for kind in ("Float64_continuous", "Float64_discrete", "Int32", "Boolean", "String", "Enumeration"):
        system.connect(f"a.{kind}_output", f"b.{kind}_input")
    return system


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_feedthrough_every_type_connected(algorithm, tmp_path):
    system = _feedthrough_pair(table=True)
    csv = tmp_path / "results.csv"
    r = simulate(system, SimulationOptions(stop_time=0.5, step=0.01, algorithm=algorithm), csv_path=csv)
    ramp = r["ramp.y"]
    if algorithm == "gauss-seidel":
        # feedthrough resolved in order: no delay through either FMU
        np.testing.assert_array_equal(r["a.Float64_continuous_output"], ramp)
        np.testing.assert_array_equal(r["b.Float64_continuous_output"], ramp)
    else:
        # Jacobi (libcosim's): every feedthrough link carries the writer's value of its previous inputs
        np.testing.assert_array_equal(r["a.Float64_continuous_output"][1:], ramp[:-1])
        np.testing.assert_array_equal(r["b.Float64_continuous_output"][2:], ramp[:-2])
    last = {k: r[f"b.{k}"][-1] for k in ("Float64_discrete_output", "Int32_output", "Boolean_output",
                                          "Enumeration_output", "String_output")}
    assert last == {"Float64_discrete_output": 2.5, "Int32_output": 7, "Boolean_output": 1.0,
                    "Enumeration_output": 2, "String_output": "hello, \"world\""}
    # the results file holds the String column as quoted CSV text, after the numeric columns
    from orchestrator.results import read_csv

    back = read_csv(csv)
    header = csv.read_text().splitlines()[0].split(",")
    assert header[0] == "time" and header[-2:] == ["a.String_output", "b.String_output"]
    assert list(back["b.String_output"][-3:]) == ["hello, \"world\""] * 3
    np.testing.assert_array_equal(back["b.Enumeration_output"], r["b.Enumeration_output"])


def test_resource_from_an_ssp_equals_fmpy(tmp_path):
    """Resource reads a file of its resources/ folder; written to SSP and read back, it still equals fmpy."""
    from orchestrator.ssp import read_ssp, write_ssp

    t0, stop, h = _experiment("Resource")
    system = System()
    system.add_component("res", REF / "Resource.fmu")
    options = SimulationOptions(stop_time=stop, step=h)
    path = write_ssp(system, tmp_path / "resource.ssp", options)
    back = read_ssp(path, tmp_path / "x")
    r = simulate(back.system, back.options)
    ref = _fmpy("Resource", h, stop)
    assert r.time.tobytes() == np.asarray(ref["time"], dtype=float).tobytes()
    np.testing.assert_array_equal(r["res.y"], ref["y"])
    assert r["res.y"][0] == ord("a")  # the first byte of resources/y.txt


def test_a_system_of_them_runs_the_same_in_libcosim(tmp_path):
    """Dahlquist, VanDerPol, BouncingBall and Resource exported to one SSP: libcosim equals our master.

    (Feedthrough, the one Reference FMU with inputs, cannot be loaded by libcosim: its FMI
    Library refuses the model description, whose ``dependencies`` and ``dependenciesKind``
    lists differ in length.)
    """
    pytest.importorskip("libcosimpy")
    from orchestrator.interop import run_libcosim
    from orchestrator.ssp import write_ssp

    system = System()
    for name in ("Dahlquist", "VanDerPol", "BouncingBall", "Resource"):
        system.add_component(name.lower(), REF / f"{name}.fmu")
    options = SimulationOptions(stop_time=2.0, step=0.01, algorithm="jacobi")
    ours = simulate(system, options)
    path = write_ssp(system, tmp_path / "ref.ssp", options)
    theirs = run_libcosim(path, stop_time=2.0)
    np.testing.assert_allclose(theirs.time, ours.time, rtol=0, atol=1e-12)  # libcosim's time is integer ns
    for col in ("dahlquist.x", "vanderpol.x0", "vanderpol.x1", "bouncingball.h", "bouncingball.v", "resource.y"):
        np.testing.assert_array_equal(theirs.columns[col], ours[col], err_msg=col)


@pytest.mark.slow
def test_libcosim_keeps_every_sample_of_a_long_run(tmp_path):
    """More than libcosim's default 10 000-sample observer buffer: every sample is kept."""
    pytest.importorskip("libcosimpy")
    from orchestrator.interop import run_libcosim
    from orchestrator.ssp import write_ssp

    system = System()
    system.add_component("d", REF / "Dahlquist.fmu")
    options = SimulationOptions(stop_time=1201.0, step=0.1, algorithm="jacobi")
    path = write_ssp(system, tmp_path / "long.ssp", options)
    theirs = run_libcosim(path, stop_time=1201.0)
    assert len(theirs.time) == 12011 == len(theirs.columns["d.x"])
    ours = simulate(system, options)
    np.testing.assert_array_equal(theirs.columns["d.x"], ours["d.x"])


def test_simulate_command_runs_an_ssp_of_fmus_that_are_not_ours(tmp_path):
    """``airbearing simulate SYSTEM.ssp``: its own experiment, a generic summary and plots, the end by Stair."""
    import json
    import subprocess
    import sys

    from orchestrator.ssp import write_ssp

    system = System()
    system.add_component("ball", REF / "BouncingBall.fmu")
    system.add_component("stair", REF / "Stair.fmu")
    path = write_ssp(system, tmp_path / "two.ssp", SimulationOptions(stop_time=10.0, step=0.01))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "simulate", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ended at t = 9 s by stair" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["kind"] == "generic system" and summary["controller"] is None
    assert summary["terminated_by"] == "stair" and summary["end_time_s"] == pytest.approx(9.0)
    assert summary["metrics"]["signals"]["stair.counter"]["last"] == 10.0
    assert sorted(summary["plots"]) == ["outputs_ball.png", "outputs_stair.png"]
    ref = _fmpy("BouncingBall", 0.01, 9.0)
    from orchestrator.results import read_csv

    rows = read_csv(out / "results.csv")
    np.testing.assert_array_equal(rows["ball.h"][:len(ref)], ref["h"])


def test_a_regression_case_on_a_system_of_fmus_that_are_not_ours(tmp_path):
    """A lab's own system test on a system that is not our loop (two Feedthroughs, String outputs among
    them): its metrics are the run's generic figures, its String outputs are left out of the signals
    (they were a ValueError traceback, and the loop metrics a TypeError), and a changed input fails it."""
    from orchestrator.cli import main
    from orchestrator.master import SimulationOptions
    from orchestrator.ssp import write_ssp

    write_ssp(_feedthrough_pair(False), tmp_path / "pair.ssp", SimulationOptions(stop_time=0.2, step=0.004))
    case = tmp_path / "regress_pair.toml"
    case.write_text('scenario = "pair.ssp"\n')
    assert main(["regress", str(case), "--update"]) == 0
    doc = (tmp_path / "pair.json").read_text()
    assert "b.String_output" in doc and "settling_time_s" not in doc
    assert main(["regress", str(case)]) == 0
    case.write_text('scenario = "pair.ssp"\nset = { "a.Float64_discrete_input" = 3.5 }\n')
    assert main(["regress", str(case)]) == 1
    case.write_text('scenario = "pair.ssp"\n[signals]\ncompare = ["b.String_output"]\n')
    assert main(["regress", str(case)]) == 1


def test_a_component_fed_back_to_itself_through_its_feedthrough_is_an_algebraic_loop():
    """Feedthrough's output connected to its own input: no order resolves it, and it was run silently (the
    input's start value lost); refused naming the connection, unless designated feedback (then the
    previous step's value), and run under Jacobi, where every input is the previous step's."""
    from orchestrator.errors import AlgebraicLoopError

    def loop(feedback=False):
        system = System()
        system.add_component("f", REF / "Feedthrough.fmu")
        system.connect("f.Int32_output", "f.Int32_input", feedback=feedback)
        return system

    with pytest.raises(AlgebraicLoopError, match=r"f.Int32_output -> f.Int32_input connects component 'f' to itself"):
        simulate(loop(), SimulationOptions(stop_time=0.2, step=0.1))
    assert len(simulate(loop(feedback=True), SimulationOptions(stop_time=0.2, step=0.1))["f.Int32_output"]) == 3
    assert len(simulate(loop(), SimulationOptions(stop_time=0.2, step=0.1, algorithm="jacobi"))["f.Int32_output"]) == 3


def test_a_pool_reuses_only_our_fmus_so_another_tools_reset_cannot_shorten_a_run():
    """Stair.fmu after fmi2Reset ends its run at t = 0.2 s (as under fmpy): a pooled second run ended
    there, silently (campaigns reuse instances by default). Another tool's FMU is instantiated afresh."""
    from orchestrator.master import InstancePool

    pool = InstancePool()
    system = System()
    system.add_component("a", REF / "Stair.fmu")
    options = SimulationOptions(stop_time=12.0, step=0.5)
    first, second = (simulate(system, options, pool=pool) for _ in range(2))
    assert second.time[-1] == first.time[-1] == 9.0
    assert (pool.loads, pool.resets) == (2, 0)
    pool.close()
