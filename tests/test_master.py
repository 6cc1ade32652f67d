"""Tests of the co-simulation master (orchestrator.master) on tiny pythonfmu test FMUs."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import (AlgebraicLoopError, ConnectionError_, CosimError, FmuLoadError,
                                 NonFiniteOutputError, OrderError, SspError, StepError, SystemDefinitionError,
                                 UnknownVariableError)
from orchestrator.master import SimulationOptions, System, derive_order, simulate
from orchestrator.results import read_csv

pytestmark = pytest.mark.integration

_SOURCES = Path(__file__).parent / "fmus_for_tests"
_SCRIPTS = {"source": "ot_source.py", "gain": "ot_gain.py", "gain_rad": "ot_gain_rad.py", "faulty": "ot_faulty.py"}


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> dict[str, Path]:
    """Build the test FMUs once per session: ``{"source": Path, "gain": ..., "gain_rad": ..., "faulty": ...}``."""
    from pythonfmu.builder import FmuBuilder

    dest = tmp_path_factory.mktemp("test_fmus")
    out = {}
    for key, script in _SCRIPTS.items():
        out[key] = Path(FmuBuilder.build_FMU(_SOURCES / script, dest=dest, project_files=[]))
        sys.modules.pop(Path(script).stem, None)
    return out


@pytest.fixture
def instances(monkeypatch):
    """Count fmi2Instantiate and fmi2FreeInstance calls made through fmpy."""
    from fmpy.fmi2 import FMU2Slave

    counts = {"instantiated": 0, "freed": 0}
    orig_inst = FMU2Slave.instantiate
    orig_load = FMU2Slave._loadFunctions

    def instantiate(self, *args, **kwargs):
        orig_inst(self, *args, **kwargs)
        counts["instantiated"] += 1

    def load(self):
        orig_load(self)
        raw = self._functions["fmi2FreeInstance"]

        def free(c):
            counts["freed"] += 1
            return raw(c)
        self._functions["fmi2FreeInstance"] = free

    monkeypatch.setattr(FMU2Slave, "instantiate", instantiate)
    monkeypatch.setattr(FMU2Slave, "_loadFunctions", load)
    return counts


def chain(fmus) -> System:
    system = System()
    system.add_component("source", fmus["source"])
    system.add_component("gain", fmus["gain"])
    system.connect("source.y", "gain.u")
    return system


# -- algorithms and rows -----------------------------------------------------------------------

def test_chain_jacobi_has_one_step_delay(test_fmus):
    r = simulate(chain(test_fmus), SimulationOptions(stop_time=1.0, step=0.1, algorithm="jacobi"),
                 outputs=["source.y", "gain.y"])
    assert len(r.time) == 11
    assert r.time[0] == 0.0 and r.time[-1] == 1.0
    np.testing.assert_array_equal(r.time, 0.0 + np.arange(11) * 0.1)
    np.testing.assert_array_equal(r["gain.y"][1:], r["source.y"][:-1])  # one step of delay per link
    assert r.algorithm == "jacobi"


def test_chain_gauss_seidel_has_no_delay(test_fmus):
    r = simulate(chain(test_fmus), SimulationOptions(stop_time=1.0, step=0.1), outputs=["source.y", "gain.y"])
    np.testing.assert_array_equal(r["gain.y"], r["source.y"])
    # y(t_k) = t_k, computed by the FMU as t_{k-1} + h (so equal to the grid's t0 + k h to rounding)
    np.testing.assert_allclose(r["source.y"], r.time, rtol=0, atol=1e-15)
    assert r.order == ["source", "gain"]


def test_rerun_is_bit_identical_and_csv_matches(test_fmus, tmp_path):
    system = chain(test_fmus)
    opts = SimulationOptions(stop_time=2.0, step=0.05, flush_every=7)
    a = simulate(system, opts, csv_path=tmp_path / "a.csv")
    b = simulate(system, opts, csv_path=tmp_path / "b.csv")
    assert a.data.tobytes() == b.data.tobytes()
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    back = read_csv(tmp_path / "a.csv")
    assert list(back) == a.columns
    assert list(back)[0] == "time"
    for name in a.columns:
        np.testing.assert_array_equal(back[name], a[name])


def test_parameters_of_every_type_and_overrides(test_fmus):
    system = System()
    system.add_component("source", test_fmus["source"],
                         parameters={"offset": 2.0, "n0": 10, "enabled": True, "label": "x"})
    system.set_parameters({"source.enabled": False, "source.n0": 3})
    r = simulate(system, SimulationOptions(stop_time=0.5, step=0.1), outputs=["source.*"])
    assert r.columns == ["time", "source.y", "source.n", "source.flag"]
    np.testing.assert_allclose(r["source.y"], r.time + 2.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r["source.n"], 3.0)
    np.testing.assert_array_equal(r["source.flag"], 1.0)
    assert r.units["source.y"] == "s"


def test_parameter_of_wrong_type_is_refused(test_fmus):
    system = System()
    with pytest.raises(UnknownVariableError, match=r"source.n0 is Integer; 1.5 \(float\) does not fit"):
        system.add_component("source", test_fmus["source"], parameters={"n0": 1.5})


def test_integer_to_real_needs_convert(test_fmus):
    system = chain(test_fmus)
    system.add_component("g2", test_fmus["gain"])
    with pytest.raises(ConnectionError_, match=r"type mismatch, source.n is Integer and g2.u is Real; "
                                               r"mark the connection as converting .*convert=True"):
        system.connect("source.n", "g2.u")
    system.connect("source.n", "g2.u", convert=True)
    system.connect("source.flag", "g2.ub")
    r = simulate(system, SimulationOptions(stop_time=0.3, step=0.1), outputs=["source.n", "g2.y", "g2.yb"])
    np.testing.assert_array_equal(r["g2.y"], r["source.n"])


def test_two_instances_of_one_fmu(test_fmus, instances):
    system = chain(test_fmus)
    system.add_component("gain2", test_fmus["gain"], parameters={"k": 3.0})
    system.connect("gain.y", "gain2.u")
    r = simulate(system, SimulationOptions(stop_time=1.0, step=0.1), outputs=["gain.y", "gain2.y"])
    np.testing.assert_allclose(r["gain2.y"], 3.0 * r["gain.y"], rtol=1e-15)
    assert instances == {"instantiated": 3, "freed": 3}


def test_replace_fmu_and_observer(test_fmus):
    system = chain(test_fmus)
    system.replace_fmu("gain", test_fmus["faulty"])  # same u/y interface, mode "none" passes through
    seen = []
    r = simulate(system, SimulationOptions(stop_time=0.3, step=0.1), outputs=["gain.y"],
                 observer=lambda k, n, t: seen.append((k, n, t)))
    assert [s[0] for s in seen] == [0, 1, 2, 3] and seen[-1][1] == 3
    assert r.as_dict()["gain.y"].shape == (4,)


def test_closed_loop_order_and_derived_order(test_fmus):
    system = System()
    for name in ("estimator", "controller", "plant"):
        system.add_component(name, test_fmus["gain"])
    system.connect("plant.y", "estimator.u")
    system.connect("estimator.y", "controller.u")
    system.connect("controller.y", "plant.u")
    with pytest.raises(AlgebraicLoopError, match=r"cycle with no feedback connection to break it: "
                                                 r"estimator -> controller -> plant -> estimator"):
        derive_order(system)
    # a given order is accepted as is: the estimator reads the plant of the previous step
    r = simulate(system, SimulationOptions(stop_time=0.2, step=0.1, order=("estimator", "controller", "plant")))
    assert r.order == ["estimator", "controller", "plant"]


# -- errors ------------------------------------------------------------------------------

def test_missing_fmu(tmp_path):
    with pytest.raises(FmuLoadError, match=r"component 'plant': FMU file .*nothing.fmu does not exist"):
        System().add_component("plant", tmp_path / "nothing.fmu")


def test_corrupt_fmu(tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"this is not a zip" * 10)
    with pytest.raises(FmuLoadError, match=r"component 'plant': .*bad.fmu is not an FMU \(not a zip archive\)"):
        System().add_component("plant", bad)
    import zipfile
    with zipfile.ZipFile(tmp_path / "garbage.fmu", "w") as z:
        z.writestr("modelDescription.xml", "<<< garbage")
    with pytest.raises(FmuLoadError, match=r"the model description of .*garbage.fmu is not valid XML"):
        System().add_component("plant", tmp_path / "garbage.fmu")


def test_unknown_variable_suggests(test_fmus):
    system = chain(test_fmus)
    with pytest.raises(UnknownVariableError, match=r"component 'source' \(OtSource\) has no variable 'ofset'; "
                                                   r"did you mean offset\?"):
        system.set_parameter("source.ofset", 1.0)
    with pytest.raises(UnknownVariableError, match=r"has no variable 'yy'; did you mean y"):
        system.connect("source.yy", "gain.u")
    with pytest.raises(UnknownVariableError, match=r"did you mean y"):
        simulate(system, SimulationOptions(stop_time=0.1, step=0.1), outputs=["gain.yy"])


def test_input_connected_twice(test_fmus):
    system = chain(test_fmus)
    system.add_component("g2", test_fmus["gain"])
    with pytest.raises(ConnectionError_, match=r"cannot connect g2.y -> gain.u: input gain.u is already "
                                               r"connected to source.y") as info:
        system.connect("g2.y", "gain.u")
    assert (info.value.component, info.value.variable) == ("gain", "u")


def test_output_to_output_and_input_to_input(test_fmus):
    system = chain(test_fmus)
    with pytest.raises(ConnectionError_, match=r"gain.y is an output, not an input"):
        system.connect("source.y", "gain.y")
    with pytest.raises(ConnectionError_, match=r"gain.u is a input, not an output|gain.u is a input"):
        system.connect("gain.u", "source.y")


def test_type_mismatch(test_fmus):
    system = chain(test_fmus)
    with pytest.raises(ConnectionError_, match=r"type mismatch, source.y is Real and gain.ui is Integer, and "
                                               r"that conversion is not offered"):
        system.connect("source.y", "gain.ui", convert=True)


def test_unit_mismatch(test_fmus):
    system = chain(test_fmus)
    system.add_component("rad", test_fmus["gain_rad"])
    with pytest.raises(ConnectionError_, match=r"unit mismatch, source.y is in 's' and rad.u in 'rad'"):
        system.connect("source.y", "rad.u")


def test_impossible_order_names_cycle(test_fmus, tmp_path):
    system = System()
    for name in ("a", "b", "c"):
        system.add_component(name, test_fmus["gain"])
    system.connect("a.y", "b.u")
    system.connect("b.y", "c.u")
    system.connect("c.y", "a.u", feedback=True)
    assert derive_order(system) == ["a", "b", "c"]
    with pytest.raises(OrderError, match=r"execution order b, a, c makes b read a.y of the previous step, but the "
                                         r"cycle a -> b -> c -> a is already broken by the feedback connection "
                                         r"c.y -> a.u; step a before b"):
        simulate(system, SimulationOptions(stop_time=0.1, step=0.1, order=("b", "a", "c")),
                 csv_path=tmp_path / "never.csv")
    assert not (tmp_path / "never.csv").exists()  # refused before anything ran
    with pytest.raises(OrderError, match=r"execution order c, a, b makes c read b.y of the previous step, but the "
                                         r"cycle b -> c -> a -> b is already broken"):
        simulate(system, SimulationOptions(stop_time=0.1, step=0.1, order=("c", "a", "b")))


def test_feedback_connection_forward_in_order(test_fmus):
    """A feedthrough connection marked feedback must be backward in a given order; from an output that
    depends on no input (source.y) the mark constrains nothing: the reader sees the value of t_k."""
    system = System()
    system.add_component("source", test_fmus["source"])
    system.add_component("gain", test_fmus["gain"])
    system.add_component("gain2", test_fmus["gain"])
    system.connect("source.y", "gain.u", feedback=True)
    system.connect("gain.y", "gain2.u", feedback=True)
    with pytest.raises(OrderError, match=r"steps gain before gain2, so gain.y -> gain2.u would carry this step's "
                                         r"value, but the connection is marked feedback"):
        simulate(system, SimulationOptions(stop_time=0.1, step=0.1, order=("source", "gain", "gain2")))
    r = simulate(system, SimulationOptions(stop_time=0.3, step=0.1, order=("gain2", "gain", "source")),
                 outputs=["source.y", "gain.y", "gain2.y"])
    # source is read only backward, but its output depends on no input: gain sees its exact value of t_k
    np.testing.assert_array_equal(r["gain.y"], r["source.y"])
    np.testing.assert_allclose(r["source.y"], r.time, rtol=0, atol=1e-15)
    # gain2 comes before gain: it sees gain's output as it was with gain's inputs of the previous step
    np.testing.assert_array_equal(r["gain2.y"][1:], r["gain.y"][:-1])


def test_order_against_acyclic_chain(test_fmus):
    system = chain(test_fmus)
    system.add_component("gain2", test_fmus["gain"])
    system.connect("gain.y", "gain2.u")
    with pytest.raises(OrderError, match=r"no cycle passes through gain.y -> gain2.u"):
        simulate(system, SimulationOptions(stop_time=0.1, step=0.1, order=("source", "gain2", "gain")))
    # source.y depends on no input: any order reads it exactly
    r = simulate(chain(test_fmus), SimulationOptions(stop_time=0.3, step=0.1, order=("gain", "source")))
    np.testing.assert_array_equal(r["gain.y"], r["source.y"])


def faulty_system(fmus, mode: str) -> System:
    system = chain(fmus)
    system.add_component("bad", fmus["faulty"], parameters={"mode": mode, "at_time": 0.3})
    system.connect("gain.y", "bad.u")
    return system


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_an_fmu_that_ends_the_simulation_ends_the_run_cleanly(test_fmus, tmp_path, instances, algorithm):
    """fmi2Discard with fmi2Terminated (what pythonfmu reports when do_step returns False): the run
    ends there, with a last row at the FMU's fmi2LastSuccessfulTime, as fmpy.simulate_fmu does."""
    csv = tmp_path / "run.csv"
    r = simulate(faulty_system(test_fmus, "discard"),
                 SimulationOptions(stop_time=1.0, step=0.1, algorithm=algorithm, flush_every=100), csv_path=csv)
    assert r.terminated_by == "bad"
    assert r.end_time == pytest.approx(0.3)
    np.testing.assert_allclose(r.time, [0.0, 0.1, 0.2, 0.3, 0.3])
    np.testing.assert_allclose(read_csv(csv)["time"], r.time)
    assert instances == {"instantiated": 3, "freed": 3}


def test_discard_without_termination_is_an_error(test_fmus, tmp_path, instances, monkeypatch):
    """fmi2Discard while the FMU does not say it terminated: an error that says so (pythonfmu always
    says terminated, so the status query is made to answer no here)."""
    from orchestrator import binding

    monkeypatch.setattr(binding.FmiInstance, "terminated", lambda self: None)
    csv = tmp_path / "run.csv"
    with pytest.raises(StepError, match=r"component 'bad': fmi2DoStep returned fmi2Discard at t = 0.3 s without "
                                        r"terminating the simulation .*: FMU says: cannot step at t = 0.3 s: "
                                        r"tank empty") as info:
        simulate(faulty_system(test_fmus, "discard"), SimulationOptions(stop_time=1.0, step=0.1, flush_every=100),
                 csv_path=csv)
    assert (info.value.component, info.value.status) == ("bad", 2)
    assert info.value.time == pytest.approx(0.3)
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])  # every completed row is on disk
    assert instances == {"instantiated": 3, "freed": 3}


_FATAL_SCRIPT = """
import json, os, sys
from fmpy.fmi2 import FMU2Slave
from orchestrator.errors import StepError
from orchestrator.master import SimulationOptions, System, simulate
counts = {"instantiated": 0, "freed": 0}
orig_inst, orig_load = FMU2Slave.instantiate, FMU2Slave._loadFunctions
def instantiate(self, *a, **k):
    orig_inst(self, *a, **k); counts["instantiated"] += 1
def load(self):
    orig_load(self); raw = self._functions["fmi2FreeInstance"]
    def free(c):
        counts["freed"] += 1; return raw(c)
    self._functions["fmi2FreeInstance"] = free
FMU2Slave.instantiate, FMU2Slave._loadFunctions = instantiate, load
source, gain, faulty, csv = sys.argv[1:5]
system = System()
system.add_component("source", source)
system.add_component("gain", gain)
system.connect("source.y", "gain.u")
system.add_component("bad", faulty, parameters={"mode": "fatal", "at_time": 0.3})
system.connect("gain.y", "bad.u")
try:
    simulate(system, SimulationOptions(stop_time=1.0, step=0.1), csv_path=csv)
    out = {"error": None}
except StepError as exc:
    out = {"error": str(exc), "status": exc.status, "component": exc.component, "time": exc.time}
out.update(counts)
print(json.dumps(out), flush=True)
os._exit(0)  # pythonfmu 0.7 can crash at interpreter exit after a Python exception in an FMU
"""


def test_fatal(test_fmus, tmp_path):
    """An FMU raising a Python exception: fmi2Fatal, its logged message, partial CSV, instances freed.

    Run in a subprocess: after a Python exception inside a pythonfmu 0.7 FMU the process
    may crash later, at garbage collection, in pythonfmu's library (not the master's doing).
    """
    import json
    import subprocess

    csv = tmp_path / "run.csv"
    proc = subprocess.run([sys.executable, "-c", _FATAL_SCRIPT, str(test_fmus["source"]), str(test_fmus["gain"]),
                           str(test_fmus["faulty"]), str(csv)], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).parent.parent)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["error"].startswith("component 'bad': fmi2DoStep returned fmi2Fatal at t = 0.3 s: FMU says: "
                                   "exploded at t = 0.3 s")
    assert (out["status"], out["component"]) == (4, "bad")
    assert out["time"] == pytest.approx(0.3)
    assert "\n" not in out["error"]
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])  # the row of 0.3 came before the step
    assert (out["instantiated"], out["freed"]) == (3, 3)


def test_nan_output(test_fmus, tmp_path, instances):
    csv = tmp_path / "run.csv"
    with pytest.raises(NonFiniteOutputError, match=r"component 'bad': output y is nan at t = 0.4 s") as info:
        simulate(faulty_system(test_fmus, "nan"), SimulationOptions(stop_time=1.0, step=0.1), csv_path=csv)
    assert (info.value.component, info.value.variable) == ("bad", "y")
    assert info.value.time == pytest.approx(0.4)
    data = read_csv(csv)
    np.testing.assert_allclose(data["time"], [0.0, 0.1, 0.2, 0.3])
    assert np.isfinite(data["bad.y"]).all()
    assert instances == {"instantiated": 3, "freed": 3}


def test_a_component_marked_nonfinite_ok_passes_its_nan_on(test_fmus):
    """A recording's missing samples are data: marked so, its NaN reach the readers and the rows."""
    system = faulty_system(test_fmus, "nan")
    system.components["bad"].nonfinite_ok = True
    r = simulate(system, SimulationOptions(stop_time=1.0, step=0.1), outputs=["gain.y", "bad.y"])
    assert np.isnan(r["bad.y"][4:]).all() and np.isfinite(r["bad.y"][:4]).all()  # row 4: after doStep(0.3)
    assert np.isfinite(r["gain.y"]).all()


def test_signal_table_drives_an_fmu_as_a_source_fmu_would(test_fmus, tmp_path):
    """A table sampled on the grid gives the gain the same input, row for row, as the source FMU it
    replaces; sample and hold between its own time stamps; NaN passed on; refused by SSP."""
    from orchestrator.master import SignalTable
    from orchestrator.ssp import write_ssp

    options = SimulationOptions(stop_time=1.0, step=0.1)
    ref = simulate(chain(test_fmus), options, outputs=["source.y", "gain.y"])
    table = System()
    table.add_table("source", ref.time, {"y": ref["source.y"]})
    table.add_component("gain", test_fmus["gain"])
    table.connect("source.y", "gain.u")
    assert isinstance(table.components["source"], SignalTable)
    for algorithm in ("gauss-seidel", "jacobi"):
        opts = SimulationOptions(stop_time=1.0, step=0.1, algorithm=algorithm)
        ref = simulate(chain(test_fmus), opts, outputs=["source.y", "gain.y"])
        r = simulate(table, opts, outputs=["source.y", "gain.y"])
        np.testing.assert_array_equal(r["source.y"], ref["source.y"])
        np.testing.assert_array_equal(r["gain.y"], ref["gain.y"])
        assert r.final["source.y"] == ref["source.y"][-1]

    coarse = System()  # samples every 0.25 s, held; one NaN sample passed on
    coarse.add_table("source", [0.0, 0.25, 0.5, 0.75], {"y": [1.0, 2.0, math.nan, 4.0]})
    coarse.add_component("gain", test_fmus["gain"])
    coarse.connect("source.y", "gain.u")
    r = simulate(coarse, options, outputs=["source.y"])
    np.testing.assert_array_equal(r["source.y"], [1, 1, 1, 2, 2, math.nan, math.nan, math.nan, 4, 4, 4])
    with pytest.raises(SspError, match="signal table"):
        write_ssp(coarse, tmp_path / "x.ssp", options)


def test_signal_table_refuses_bad_data():
    system = System()
    with pytest.raises(ValueError, match="strictly increasing"):
        system.add_table("t", [0.0, 0.0, 1.0], {"y": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="3 values"):
        system.add_table("t", [0.0, 0.5, 1.0], {"y": [1.0, 2.0]})
    assert "t" not in system.components
    system.add_table("t", [0.0, 0.5, 1.0], {"y": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="already in the system"):
        system.add_table("t", [0.0], {"y": [1.0]})
    with pytest.raises(ValueError, match="signal table, not an FMU"):
        system.replace_fmu("t", "any.fmu")


def test_errors_are_cosim_errors_on_builtins():
    assert issubclass(StepError, CosimError) and issubclass(CosimError, RuntimeError)
    assert issubclass(UnknownVariableError, KeyError)


def test_options_refuse_bad_grid():
    with pytest.raises(ValueError, match="not a whole number of steps"):
        SimulationOptions(stop_time=1.0, step=0.3)
    with pytest.raises(TypeError):
        SimulationOptions(stop_time=1.0, stepsize=0.1)  # unknown keyword refused


def test_final_values_hold_every_output_as_of_the_last_row(test_fmus):
    """``result.final``: all outputs of all components, recorded or not, equal to the last row where recorded."""
    from fmpy import read_model_description

    r = simulate(chain(test_fmus), SimulationOptions(stop_time=1.0, step=0.1), outputs=["gain.y"])
    expected = {f"{c}.{v.name}" for c in ("source", "gain")
                for v in read_model_description(str(test_fmus[c])).modelVariables
                if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")}
    assert set(r.final) == expected and "source.y" in expected
    assert r.final["gain.y"] == r["gain.y"][-1]
    assert isinstance(r.final["source.y"], float) and np.isfinite(r.final["source.y"])


def test_instance_pool_reuses_instances_bit_for_bit(test_fmus, built_fmus, instances):
    """Our FMUs are kept and reset (bit for bit as fresh); FMUs of another runtime (the test FMUs, built
    with pythonfmu's own) are instantiated afresh every run, as their reset is not ours to trust."""
    from orchestrator.master import InstancePool

    def ours():
        system = System()
        system.add_component("plant", built_fmus["plant"], parameters={"seed": 3})
        system.add_component("controller", built_fmus["controller"])
        system.connect("plant.meas_phi", "controller.phi")
        return system

    options = SimulationOptions(stop_time=1.0, step=0.1)
    for make, counts, created in ((ours, (2, 2), 4), (lambda: chain(test_fmus), (4, 0), 6)):
        before = dict(instances)
        fresh = simulate(make(), options)
        pool = InstancePool()
        try:
            first = simulate(make(), options, pool=pool)
            second = simulate(make(), options, pool=pool)
        finally:
            pool.close()
        assert (pool.loads, pool.resets) == counts
        np.testing.assert_array_equal(first.data, fresh.data)
        np.testing.assert_array_equal(second.data, fresh.data)
        # ours: 2 for the fresh run, 2 kept by the pool; theirs: 2 for each of the three runs
        assert instances["instantiated"] - before["instantiated"] == instances["freed"] - before["freed"] == created


def test_record_every_and_the_row_bound(test_fmus):
    """record_every keeps every N-th row and the last; a run past max_rows is refused before it starts."""
    from orchestrator.execution import OptionsError

    full = simulate(chain(test_fmus), SimulationOptions(stop_time=1.0, step=0.1), outputs=["gain.y"])
    thin = simulate(chain(test_fmus), SimulationOptions(stop_time=1.0, step=0.1, record_every=3), outputs=["gain.y"])
    np.testing.assert_array_equal(thin.time, full.time[[0, 3, 6, 9, 10]])
    np.testing.assert_array_equal(thin["gain.y"], full["gain.y"][[0, 3, 6, 9, 10]])
    with pytest.raises(OptionsError, match=r"would record 100000002 rows .* more than max_rows = 5000000; record "
                                           r"fewer \(record_every, --record-every N\) or raise max_rows"):
        SimulationOptions(stop_time=1e7, step=0.1)
    with pytest.raises(OptionsError, match="more steps than a run can count"):
        SimulationOptions(stop_time=1e308, step=0.05)
    with pytest.raises(OptionsError, match="must be a number of seconds"):
        SimulationOptions(stop_time=True)
    SimulationOptions(stop_time=1e7, step=0.1, record_every=100)  # 100 001 rows: fine


def test_options_refuse_values_a_python_caller_gets_wrong():
    """Found by trying the API: a truthy string taken as a flag ("no" switched the finiteness check on),
    an order given as one string (read letter by letter), a step timeout as text (a TypeError deep
    inside); numpy numbers are numbers."""
    from orchestrator.execution import OptionsError

    for kwargs, message in ((dict(check_finite="no"), r"check_finite = 'no' must be True or False"),
                            (dict(fmu_logging="false"), r"fmu_logging = 'false' must be True or False"),
                            (dict(order="plant"), r"order = 'plant' must be a sequence of component names"),
                            (dict(step_timeout="5"), r"step_timeout = '5' must be a number of seconds")):
        with pytest.raises(OptionsError, match=message):
            SimulationOptions(stop_time=1.0, step=0.1, **kwargs)
    assert SimulationOptions(stop_time=np.float64(1.0), step=np.float64(0.1)).n_steps == 10


def test_simulate_names_what_it_was_given_instead_of_a_system(tmp_path):
    """simulate(None, ...) was "'NoneType' object has no attribute 'components'"."""
    with pytest.raises(TypeError, match=r"simulate needs a System, not NoneType"):
        simulate(None, SimulationOptions(stop_time=1.0, step=0.1))
    with pytest.raises(TypeError, match=r"simulate needs a System, not str: .*read_ssp"):
        simulate("sys.ssp", SimulationOptions(stop_time=1.0, step=0.1))


def test_building_a_system_refuses_values_a_python_caller_gets_wrong(test_fmus):
    """Found by trying the API: a truthy string taken as a flag (nonfinite_ok = "no" let NaN through,
    isolate = "no" forked a worker), and bare errors from deep inside: "argument of type 'int' is not
    iterable" (a number as a name), "'list' object has no attribute 'items'" (parameters or columns as a
    list), "'int' object has no attribute 'partition'" (a number as a connection's end), "could not
    convert string to float" (a table's column of text). Each is now one line naming what was wrong."""
    fmu = test_fmus["source"]
    cases = [
        (lambda s: s.add_component(1, fmu), SystemDefinitionError, r"component name 1 must be a non-empty string"),
        (lambda s: s.add_component("a", None), FmuLoadError, r"component 'a': the FMU's path must be a file name"),
        (lambda s: s.add_component("a", fmu, parameters=[("offset", 1.0)]), SystemDefinitionError,
         r"component 'a': parameters must be a mapping .* not list"),
        (lambda s: s.add_component("a", fmu, nonfinite_ok="no"), SystemDefinitionError,
         r"component 'a': nonfinite_ok = 'no' is not allowed: it must be True or False"),
        (lambda s: s.add_component("a", fmu, isolate="no"), SystemDefinitionError, r"isolate = 'no' is not allowed"),
        (lambda s: s.add_table("t", [0.0, 1.0], [1.0, 2.0]), SystemDefinitionError,
         r"table 't': columns must be a mapping .* not list"),
        (lambda s: s.add_table("t", "abc", {"x": [1.0]}), SystemDefinitionError, r"table 't': the time stamps must be"),
        (lambda s: s.add_table("t", [0.0, 1.0], {"x": ["a", "b"]}), SystemDefinitionError,
         r"table 't': column 'x' must hold numbers"),
        (lambda s: s.add_table("t", [0.0, 1.0], {"x": [1.0, 2.0]}, units=["m"]), SystemDefinitionError,
         r"table 't': units must be a mapping"),
        (lambda s: s.add_table("t", [0.0, 1.0], {"x": [1.0, 2.0]}, nonfinite_ok="no"), SystemDefinitionError,
         r"table 't': nonfinite_ok = 'no'"),
        (lambda s: s.set_parameters(["source.offset"]), SystemDefinitionError, r"set_parameters: values must be a mapping"),
        (lambda s: s.connect(1, "gain.u"), UnknownVariableError, r"1 \(int\) is not a name"),
        (lambda s: s.connect("source.y", "gain.u", feedback="no"), SystemDefinitionError,
         r"connection source.y -> gain.u: feedback = 'no' is not allowed"),
    ]
    for make, error, message in cases:
        system = System()
        system.add_component("source", fmu)
        system.add_component("gain", test_fmus["gain"])
        with pytest.raises(error, match=message):
            make(system)
        assert set(system.components) == {"source", "gain"} and system.connections == []  # nothing half-added
    with pytest.raises(UnknownVariableError, match=r"1 \(int\) is not a name"):
        simulate(chain(test_fmus), SimulationOptions(stop_time=0.2, step=0.1), outputs=[1])
    system = System()
    system.add_component("a", fmu, nonfinite_ok=np.bool_(True))  # numpy's booleans are flags
    system.add_table("t", np.arange(2.0), {"x": np.arange(2.0)})
    assert system.components["a"].nonfinite_ok is True
