"""Tests of FMU isolation (orchestrator.isolation, docs/isolation.md) and of the step timeout.

Every test that starts processes bounds them in time (a step timeout, a subprocess
timeout) and checks that no worker process is left behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import (IsolatedFmuError, NonFiniteOutputError, StepError, StepTimeoutError,
                                 UnknownComponentError)
from orchestrator.isolation import apply_isolation, default_isolation
from orchestrator.master import InstancePool, SimulationOptions, System, simulate
from orchestrator.results import read_csv

pytestmark = pytest.mark.integration

_SOURCES = Path(__file__).parent / "fmus_for_tests"
_SCRIPTS = {"source": "ot_source.py", "gain": "ot_gain.py", "faulty": "ot_faulty.py", "crash": "ot_crash.py"}
_ROOT = Path(__file__).parent.parent


@pytest.fixture(scope="session")
def iso_fmus(tmp_path_factory) -> dict[str, Path]:
    """The test FMUs of these tests, built once: source, gain, faulty, crash."""
    from pythonfmu.builder import FmuBuilder

    dest = tmp_path_factory.mktemp("iso_fmus")
    out = {}
    for key, script in _SCRIPTS.items():
        out[key] = Path(FmuBuilder.build_FMU(_SOURCES / script, dest=dest, project_files=[]))
        sys.modules.pop(Path(script).stem, None)
    return out


def _workers() -> list[int]:
    """Pids of this machine's isolation workers whose parent is this process."""
    me, found = os.getpid(), []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if b"orchestrator.isolation_worker" in cmd and int(fields[1]) == me and fields[0] != "Z":
            found.append(int(pid))
    return found


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


@pytest.fixture(autouse=True)
def no_workers_left():
    yield
    assert _workers() == [], "an isolation worker outlived its run"


def chain(fmus, isolate: bool) -> System:
    system = System()
    system.add_component("source", fmus["source"], isolate=isolate)
    system.add_component("gain", fmus["gain"], parameters={"k": 2.5}, isolate=isolate)
    system.connect("source.y", "gain.u")
    system.connect("source.n", "gain.ui")
    system.connect("source.flag", "gain.ub")
    return system


def with_failing(fmus, isolate: bool, key: str, mode: str, **parameters) -> System:
    system = chain(fmus, False)
    system.add_component("bad", fmus[key], parameters={"mode": mode, "at_time": 0.3, **parameters}, isolate=isolate)
    system.connect("gain.y", "bad.u")
    return system


# -- the same numbers --------------------------------------------------------------------------

@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_isolated_chain_is_bit_identical(iso_fmus, tmp_path, algorithm):
    """Real, Integer and Boolean links through isolated slaves: the same rows, CSV and final values."""
    opts = SimulationOptions(stop_time=1.0, step=0.1, algorithm=algorithm, step_timeout=30.0)
    a = simulate(chain(iso_fmus, False), opts, csv_path=tmp_path / "a.csv")
    b = simulate(chain(iso_fmus, True), opts, csv_path=tmp_path / "b.csv")
    assert a.columns == b.columns
    assert a.data.tobytes() == b.data.tobytes()
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert a.final == b.final
    np.testing.assert_array_equal(b["gain.y"], 2.5 * b["source.y"] if algorithm == "gauss-seidel"
                                  else np.r_[0.0, 2.5 * b["source.y"][:-1]])


def test_a_string_variable_is_read_through_the_channel(iso_fmus, tmp_path):
    """String values do not live in the shared block: they travel pickled beside the wake-up byte."""
    opts = SimulationOptions(stop_time=0.3, step=0.1)
    results = []
    for isolate in (False, True):
        system = System()
        system.add_component("source", iso_fmus["source"], parameters={"label": "s-é"}, isolate=isolate)
        results.append(simulate(system, opts, outputs=["source.y", "source.label"],
                                csv_path=tmp_path / f"{isolate}.csv"))
    assert list(results[0]["source.label"]) == list(results[1]["source.label"]) == ["s-é"] * 4
    assert results[0]["source.y"].tobytes() == results[1]["source.y"].tobytes()
    assert (tmp_path / "False.csv").read_bytes() == (tmp_path / "True.csv").read_bytes()


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_reference_loop_is_bit_identical_isolated(fmu_dir, algorithm):
    """Our three FMUs on the chapter-6 scenario for 3 s: every column equal bit for bit."""
    from orchestrator.experiment import resolve_system
    from orchestrator.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path("FKEq")).with_overrides(stop_time=3.0, algorithm=algorithm)
    runs = []
    for isolate in (None, "all"):
        resolved = resolve_system(scenario, fmu_dir)
        assert apply_isolation(resolved.system, isolate) == ([] if isolate is None
                                                             else ["plant", "estimator", "controller"])
        runs.append(simulate(resolved.system, resolved.options))
    a, b = runs
    assert a.columns == b.columns and len(a.columns) > 30
    assert len(a.time) == 3.0 / scenario.step + 1
    assert a.data.tobytes() == b.data.tobytes()
    assert a.final == b.final


def test_pool_keeps_workers_and_resets_bit_for_bit(iso_fmus):
    """With an InstancePool the worker and its instance serve the next run (fmi2Reset in the worker)."""
    pool = InstancePool()
    opts = SimulationOptions(stop_time=0.5, step=0.1)
    try:
        first = simulate(chain(iso_fmus, True), opts, pool=pool)
        kept = sorted(_workers())
        assert len(kept) == 2
        second = simulate(chain(iso_fmus, True), opts, pool=pool)
        assert sorted(_workers()) == kept
        assert (pool.loads, pool.resets) == (2, 2)
        assert first.data.tobytes() == second.data.tobytes()
    finally:
        pool.close()
    assert _workers() == []


# -- what an FMU's failure becomes -------------------------------------------------------------

@pytest.mark.parametrize("mode, how, status, sig", [
    ("exit", "exited with status 3", 3, None),
    ("segfault", "killed by signal 11, SIGSEGV", None, "SIGSEGV"),
])
def test_a_dying_fmu_is_an_error_naming_component_call_time_and_cause(iso_fmus, tmp_path, mode, how, status, sig):
    csv = tmp_path / "run.csv"
    system = with_failing(iso_fmus, True, "crash", mode)
    with pytest.raises(IsolatedFmuError) as info:
        simulate(system, SimulationOptions(stop_time=1.0, step=0.1, flush_every=100), csv_path=csv)
    err = info.value
    assert str(err) == f"component 'bad': the FMU's process died during fmi2DoStep at t = 0.3 s ({how})"
    assert (err.component, err.call, err.cause, err.exit_status, err.signal) == ("bad", "fmi2DoStep", "died",
                                                                                status, sig)
    assert err.time == pytest.approx(0.3)
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])  # every completed row is on disk


def test_an_isolated_hang_is_killed_after_the_step_timeout(iso_fmus, tmp_path):
    csv = tmp_path / "run.csv"
    system = with_failing(iso_fmus, True, "crash", "hang")
    start = time.monotonic()
    with pytest.raises(IsolatedFmuError) as info:
        simulate(system, SimulationOptions(stop_time=1.0, step=0.1, step_timeout=0.5), csv_path=csv)
    elapsed = time.monotonic() - start
    assert str(info.value) == ("component 'bad': fmi2DoStep did not return within the step timeout of 0.5 s at "
                               "t = 0.3 s (its process was killed)")
    assert (info.value.cause, info.value.signal) == ("timeout", "SIGKILL")
    assert elapsed < 20.0  # the worker start (~1 s) plus the timeout, not the FMU's hour
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])


def test_fmu_errors_come_back_as_they_would_in_process(iso_fmus, tmp_path):
    """fmi2Fatal from a Python exception, with the FMU's message: the same text as in the master's
    process (tests/test_master.py::test_fatal), and no subprocess needed to survive pythonfmu."""
    csv = tmp_path / "run.csv"
    with pytest.raises(StepError) as info:
        simulate(with_failing(iso_fmus, True, "faulty", "fatal"), SimulationOptions(stop_time=1.0, step=0.1),
                 csv_path=csv)
    assert type(info.value) is StepError
    assert str(info.value).startswith("component 'bad': fmi2DoStep returned fmi2Fatal at t = 0.3 s: FMU says: "
                                      "exploded at t = 0.3 s")
    assert (info.value.component, info.value.status) == ("bad", 4)
    assert info.value.fmu_messages and "exploded at t = 0.3 s" in info.value.fmu_messages[0]
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_nan_output_and_termination_are_the_same_isolated(iso_fmus, tmp_path, algorithm):
    """The finiteness check runs in the worker; under Jacobi the outputs come with the step and the
    error waits for the master's read, so both processes fail at the same row with the same text."""
    opts = SimulationOptions(stop_time=1.0, step=0.1, algorithm=algorithm)
    errors, rows = [], []
    for isolate in (False, True):
        csv = tmp_path / f"nan-{isolate}.csv"
        with pytest.raises(NonFiniteOutputError) as info:
            simulate(with_failing(iso_fmus, isolate, "faulty", "nan"), opts, csv_path=csv)
        errors.append((str(info.value), info.value.component, info.value.variable, info.value.time))
        rows.append(csv.read_bytes())
    assert errors[0] == errors[1]
    assert errors[0][0] == "component 'bad': output y is nan at t = 0.4 s"
    assert rows[0] == rows[1]
    ended = [simulate(with_failing(iso_fmus, isolate, "faulty", "discard"), opts) for isolate in (False, True)]
    assert ended[1].terminated_by == "bad"
    assert ended[0].data.tobytes() == ended[1].data.tobytes()


# -- the in-process step timeout -----------------------------------------------------------------

def test_an_in_process_step_that_returns_late_raises(iso_fmus, tmp_path):
    csv = tmp_path / "run.csv"
    system = with_failing(iso_fmus, False, "crash", "slow", delay=0.6)
    with pytest.raises(StepTimeoutError) as info:
        simulate(system, SimulationOptions(stop_time=1.0, step=0.1, step_timeout=0.2), csv_path=csv)
    assert str(info.value).startswith("component 'bad': fmi2DoStep took 0.")
    assert str(info.value).endswith("s at t = 0.3 s, more than the step timeout of 0.2 s")
    assert 0.6 <= info.value.elapsed_s < 5.0
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])


_HANG_SCRIPT = """
import json, os, sys
from orchestrator.master import SimulationOptions, System, simulate
source, crash, csv = sys.argv[1:4]
system = System()
system.add_component("source", source)
system.add_component("bad", crash, parameters={"mode": "hang", "at_time": 0.3})
system.connect("source.y", "bad.u")
def on_hang(error):
    print(json.dumps({"error": str(error), "component": error.component, "time": error.time}), flush=True)
    os._exit(1)
simulate(system, SimulationOptions(stop_time=1.0, step=0.1, step_timeout=0.5, flush_every=100), csv_path=csv,
         on_hang=on_hang)
print("returned", flush=True)
"""


def test_an_in_process_hang_writes_the_rows_and_calls_on_hang(iso_fmus, tmp_path):
    """The FMU sleeps for an hour in C-called code: the watchdog writes the rows and calls on_hang
    (which ends the process, as the command line does)."""
    csv = tmp_path / "run.csv"
    proc = subprocess.run([sys.executable, "-c", _HANG_SCRIPT, str(iso_fmus["source"]), str(iso_fmus["crash"]),
                           str(csv)], capture_output=True, text=True, timeout=60, cwd=_ROOT)
    assert proc.returncode == 1, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["error"] == ("component 'bad': fmi2DoStep did not return within the step timeout of 0.5 s at "
                            "t = 0.3 s (an FMU in the master's process cannot be interrupted; isolate it to have "
                            "it killed)")
    assert (out["component"], out["time"]) == ("bad", pytest.approx(0.3))
    np.testing.assert_allclose(read_csv(csv)["time"], [0.0, 0.1, 0.2, 0.3])


def test_step_timeout_must_be_positive():
    with pytest.raises(ValueError, match=r"step_timeout 0.0 must be a positive number of seconds"):
        SimulationOptions(stop_time=1.0, step=0.1, step_timeout=0.0)


# -- no orphans ----------------------------------------------------------------------------------

_MASTER_SCRIPT = """
import sys
from orchestrator.master import SimulationOptions, System, simulate
source, crash = sys.argv[1:3]
system = System()
system.add_component("source", source)
system.add_component("bad", crash, parameters={"mode": "hang", "at_time": 0.3}, isolate=True)
system.connect("source.y", "bad.u")
def observer(k, n, t):
    if k == 3:
        print("hanging", flush=True)
simulate(system, SimulationOptions(stop_time=1.0, step=0.1), observer=observer)
"""


def test_a_worker_leaves_when_its_master_is_killed(iso_fmus):
    """The master is SIGKILLed while its isolated FMU hangs (no timeout): the worker goes too."""
    master = subprocess.Popen([sys.executable, "-c", _MASTER_SCRIPT, str(iso_fmus["source"]),
                               str(iso_fmus["crash"])], stdout=subprocess.PIPE, text=True, cwd=_ROOT)
    try:
        assert master.stdout.readline().strip() == "hanging"
        time.sleep(0.3)
        workers = [int(p) for p in os.listdir("/proc") if p.isdigit() and _parent(int(p)) == master.pid]
        assert len(workers) == 1
        folder = Path(Path(f"/proc/{workers[0]}/cmdline").read_bytes().split(b"\0")[-2].decode())
        assert folder.name.startswith("cosim_isolated_bad_") and folder.is_dir()
        master.send_signal(signal.SIGKILL)
        master.wait(10)
        deadline = time.monotonic() + 10.0
        while not _gone(workers[0]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _gone(workers[0])
        assert not folder.exists()  # the extracted FMU went with the worker
    finally:
        if master.poll() is None:
            master.kill()
            master.wait(10)
        master.stdout.close()


def _parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


# -- choosing what to isolate --------------------------------------------------------------------

def test_apply_isolation_names_all_default_and_refusals(iso_fmus, built_fmus):
    system = chain(iso_fmus, False)
    system.add_component("plant", built_fmus["plant"])
    system.add_table("table", [0.0, 1.0], {"x": [0.0, 1.0]})
    # the test FMUs are not ours (their author is "orchestrator tests"); our plant is
    assert default_isolation(system) == ["source", "gain"]
    with pytest.raises(UnknownComponentError, match=r"cannot isolate 'gian': the system has no such component; "
                                                    r"did you mean gain\?"):
        apply_isolation(system, "gian")
    with pytest.raises(ValueError, match=r"cannot isolate 'table': it is a signal table, not an FMU"):
        apply_isolation(system, ["table"])
    assert not any(c.isolate for c in system.components.values())
    assert apply_isolation(system, "gain, plant") == ["gain", "plant"]
    assert apply_isolation(system, "all") == ["source", "gain", "plant"]
    assert [n for n, c in system.components.items() if c.isolate] == ["source", "gain", "plant"]


def test_cli_isolated_run_matches_and_an_isolated_hang_ends_cleanly(iso_fmus, fmu_dir, tmp_path):
    """``simulate --isolate all`` gives the same results.csv; an SSP system with a hanging FMU ends
    with status 1, an error line naming it, and the rows and summary written (isolated or not)."""
    from orchestrator.cli import main
    from orchestrator.ssp import write_ssp

    base = ["simulate", "--stop-time", "1", "--no-plots", "--fmu-dir", str(fmu_dir)]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--isolate", "all", "--step-timeout", "30"]) == 0
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert (summary["isolated"], summary["step_timeout_s"]) == (["plant", "estimator", "controller"], 30.0)

    system = System()
    system.add_component("source", iso_fmus["source"])
    system.add_component("bad", iso_fmus["crash"], parameters={"mode": "hang", "at_time": 0.3})
    system.connect("source.y", "bad.u")
    ssp = write_ssp(system, tmp_path / "hang.ssp", SimulationOptions(stop_time=1.0, step=0.1), name="hang")
    for isolate, ending in ((["--isolate", "bad"], "(its process was killed)"),
                            ([], "(an FMU in the master's process cannot be interrupted; isolate it to have it "
                                 "killed)")):
        out = tmp_path / f"hang{len(isolate)}"
        temp = tmp_path / f"tmp{len(isolate)}"
        temp.mkdir()
        proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "simulate", str(ssp), "--step-timeout",
                               "0.5", "--out", str(out), "--no-plots", *isolate], capture_output=True, text=True,
                              timeout=60, cwd=_ROOT, env={**os.environ, "TMPDIR": str(temp)})
        assert proc.returncode == 1
        assert list(temp.iterdir()) == [], "the extraction folders are left behind"
        line = ("airbearing: error: component 'bad': fmi2DoStep did not return within the step timeout of 0.5 s "
                f"at t = 0.3 s {ending}")
        assert line in proc.stderr.splitlines()
        summary = json.loads((out / "summary.json").read_text())
        assert (summary["status"], summary["error_component"]) == ("failed", "bad")
        assert summary["error"] == line.removeprefix("airbearing: error: ")
        np.testing.assert_allclose(read_csv(out / "results.csv")["time"], [0.0, 0.1, 0.2, 0.3])


def test_a_campaign_run_whose_isolated_fmu_dies_is_recorded_and_the_next_runs_go_on(iso_fmus, fmu_dir):
    """orchestrator.campaign.execute_run as a campaign worker calls it (pool reused): the dead
    worker's run is a failed row with the cause; the runs after it start a new worker and succeed."""
    from orchestrator.campaign import RunSpec
    from orchestrator.campaign.runner import RECORDED, Blueprint, Job, _pool, execute_run
    from orchestrator.experiment import reference_system
    from orchestrator.reference_loop import REFERENCE_ORDER

    system = reference_system(fmu_dir)
    system.add_component("bad", iso_fmus["crash"], parameters={"at_time": 0.5}, isolate=True)
    options = SimulationOptions(stop_time=2.0, step=0.05, order=tuple(REFERENCE_ORDER) + ("bad",))
    paths = {str(c.path): str(c.path) for c in system.components.values()}  # hash = path, in this process
    job = Job(Blueprint.of(system, paths), options, (), tuple(RECORDED), (0.0, 0.0, 0.0), 1.0, True)
    try:
        rows = [execute_run(job, RunSpec(i, 7, {"bad.mode": mode}), paths)
                for i, mode in enumerate(["none", "segfault", "none"])]
    finally:
        _pool().close()
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert rows[1]["error"] == ("IsolatedFmuError: component 'bad': the FMU's process died during fmi2DoStep at "
                                "t = 0.5 s (killed by signal 11, SIGSEGV)")
    # the same seed (it reaches plant.seed): runs 0 and 2 are the same run, the second in a new worker
    metrics = [k for k in rows[0] if not k.startswith("_") and k not in ("run", "seed")]
    assert len(metrics) > 20 and rows[2]["valve_firings"] is not None
    assert {k: rows[0][k] for k in metrics} == {k: rows[2][k] for k in metrics}


def test_a_failed_read_after_a_step_waits_for_the_other_steps(iso_fmus):
    """Under Jacobi 'bad' gets its outputs with its step; its NaN must not be reported before
    'dies' has stepped, since in the master's process every step comes before those reads."""
    system = with_failing(iso_fmus, True, "faulty", "nan")
    system.add_component("dies", iso_fmus["crash"], parameters={"mode": "exit", "at_time": 0.3}, isolate=True)
    system.connect("gain.y", "dies.u")
    opts = SimulationOptions(stop_time=1.0, step=0.1, algorithm="jacobi", order=("source", "gain", "bad", "dies"))
    with pytest.raises(IsolatedFmuError, match=r"component 'dies': the FMU's process died during fmi2DoStep at "
                                               r"t = 0.3 s \(exited with status 3\)"):
        simulate(system, opts)


def _processes_under(folder: Path) -> list[int]:
    """Pids of live processes whose command line names ``folder`` (the isolation workers of a run
    whose TMPDIR it is: their own folder is their last argument)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if str(folder).encode() in cmd and state != "Z":
            found.append(int(pid))
    return found


@pytest.mark.parametrize("how, status", [("SIGINT to the group", 130), ("SIGTERM", 143)])
def test_an_isolated_run_stopped_by_a_signal_leaves_no_process_and_no_file(fmu_dir, tmp_path, how, status):
    """Ctrl-C (SIGINT to the whole process group, which the workers ignore) or SIGTERM to the
    master in the middle of ``simulate --isolate all``: the run ends as interrupted with its status,
    every worker ends with it, and nothing is left in its TMPDIR. While it runs, each worker's
    shared block is an anonymous memfd (no name in /dev/shm or on disk to leave behind)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "simulate", "--stop-time", "3000",
                             "--isolate", "all", "--no-plots", "--fmu-dir", str(fmu_dir), "--out", str(out)],
                            cwd=_ROOT, env=dict(os.environ, TMPDIR=str(tmp)), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _processes_under(tmp)
            if len(workers) == 3 and (out / "results.csv").exists():
                break
            time.sleep(0.1)
        assert len(workers) == 3, proc.stderr.read() if proc.poll() is not None else workers
        time.sleep(0.5)  # into the steps
        maps = [Path(f"/proc/{pid}/maps").read_text() for pid in workers]
        assert all("/memfd:airbearing-isolated-" in m for m in maps)
        if how == "SIGTERM":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == status, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["isolated"] == ["plant", "estimator", "controller"]
    deadline = time.monotonic() + 10.0
    while _processes_under(tmp) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _processes_under(tmp) == []
    assert sorted(p.name for p in tmp.iterdir()) == []


def test_regress_isolates_a_case_whose_fmu_hangs_or_crashes_and_runs_the_others(iso_fmus, tmp_path):
    """regress had no timeout and no isolation: a case whose FMU hangs blocked it for ever, and one whose FMU
    crashes the process ended it with no report. With --isolate default --step-timeout 5, the hanging and the
    crashing FMU (another tool's) each fail their own case with one line, the good case passes, the JUnit
    report holds all three, and no worker outlives the command."""
    import xml.etree.ElementTree as ET

    from orchestrator.master import SimulationOptions
    from orchestrator.ssp import write_ssp

    write_ssp(with_failing(iso_fmus, False, "crash", "none"), tmp_path / "chain.ssp",
              SimulationOptions(stop_time=1.0, step=0.1), name="chain")
    names = ("crash", "good", "hang")
    for name in names:  # the baselines of the good chain first
        (tmp_path / f"regress_{name}.toml").write_text('scenario = "chain.ssp"\n')
    base = [sys.executable, "-m", "orchestrator.cli", "regress", str(tmp_path)]
    proc = subprocess.run(base + ["--update"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name, mode in (("crash", "segfault"), ("hang", "hang")):
        (tmp_path / f"regress_{name}.toml").write_text(f'scenario = "chain.ssp"\nset = {{ "bad.mode" = "{mode}" }}\n')
    junit = tmp_path / "report.xml"
    proc = subprocess.run(base + ["--isolate", "default", "--step-timeout", "5", "--junit-xml", str(junit)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "pass good" in proc.stdout
    assert "component 'bad': fmi2DoStep did not return within the step timeout of 5 s" in proc.stdout
    assert "FAIL crash" in proc.stdout and "FAIL hang" in proc.stdout and "Traceback" not in proc.stderr
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("tests") == "3"
    assert _workers() == []
