"""Our FMUs in a non-Python host with nothing set in the environment (issues #7 and #14).

``tests/c_host/fmu_host.c`` is compiled with gcc against the FMI 2.0 headers fmpy ships
(``fmpy/c-code``). It dlopens an FMU's binary from the extracted FMU and runs it for 10 s
(200 steps of 50 ms) with fixed inputs, printing every Real output with ``%.17g`` (which
round-trips a double), then frees the instance, dlcloses the library and returns from
``main`` (an ordinary exit, destructors and all). The host runs with the environment
``PATH=/usr/bin:/bin`` and nothing else (``env -i``): the FMU's runtime finds its Python
from what the build recorded in ``resources/airbearing_runtime.cfg``.

The same sequence through fmpy in this process must give the same numbers bit for bit:
both run the same Python code with the same numpy on the same inputs (the host computes
``t_k = k h`` as fmpy's caller here does); there is no tolerance to state.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the runtime is built for Linux hosts")]

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

H = 0.05
N_STEPS = 200  # 10 s
EMPTY_ENV = {"PATH": "/usr/bin:/bin"}
SOURCE = Path(__file__).parent / "c_host" / "fmu_host.c"
RUNS = 20  # the acceptance figure of issue #14: exit status 0 in 20 of 20 runs

#: per FMU: Real inputs held constant (set before initialisation and every step), Real and Integer parameters
CASES = {
    "plant": dict(inputs={"u_x": 0.3, "u_y": -1.0, "u_z": 1.0},
                  reals={"w0_x": 0.02, "w0_y": -0.01, "w0_z": 0.015}, ints={"seed": 5}),
    "controller": dict(inputs={"phi": 0.2, "theta": -0.1, "psi": 0.05, "w_x": 0.01, "w_y": 0.0, "w_z": -0.02},
                       reals={}, ints={}),
    "estimator": dict(inputs={"gyro_x": 0.01, "gyro_y": -0.02, "gyro_z": 0.005, "meas_phi": 0.1,
                              "meas_theta": -0.05, "meas_psi": 0.2},
                      reals={}, ints={}),
}


@pytest.fixture(scope="module")
def host_binary(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    include = Path(fmpy.__file__).parent / "c-code"
    out = tmp_path_factory.mktemp("c_host") / "fmu_host"
    proc = subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{include}", str(SOURCE),
                           "-o", str(out), "-ldl"], capture_output=True, text=True)
    assert proc.returncode == 0, f"gcc failed:\n{proc.stderr}"
    return out


@pytest.fixture(scope="module")
def unzipped(built_fmus, tmp_path_factory):
    """component -> (model description, extraction folder)."""
    out = {}
    for component, fmu in built_fmus.items():
        md = read_model_description(str(fmu))
        out[component] = md, Path(extract(str(fmu), unzipdir=str(tmp_path_factory.mktemp(f"{component}_unzipped"))))
    return out


def host_args(host: Path, md, unzip: Path, case: dict, outputs: list[str], extra=()) -> list[str]:
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [str(host), str(unzip), md.coSimulation.modelIdentifier, md.guid, repr(H), str(N_STEPS)]
    for name, value in case["reals"].items():
        args += ["-r", f"{vr[name]}={value!r}"]
    for name, value in case["ints"].items():
        args += ["-i", f"{vr[name]}={value}"]
    for name, value in case["inputs"].items():
        args += ["-u", f"{vr[name]}={value!r}"]
    args += ["-o", ",".join(str(vr[n]) for n in outputs), *extra]
    return args


def real_outputs(md) -> list[str]:
    return [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def parse_blocks(text: str) -> list[np.ndarray]:
    """The CSV blocks the host printed (one per run of the library), each as an array."""
    blocks, rows = [], None
    for line in text.strip().splitlines():
        if line.startswith("time"):
            rows = []
            blocks.append(rows)
        else:
            rows.append([float(x) for x in line.split(",")])
    return [np.array(b) for b in blocks]


def fmpy_run(md, unzip: Path, case: dict, outputs: list[str]) -> np.ndarray:
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="fmpy_reference")
    fmu.instantiate()
    inputs = case["inputs"]
    if case["reals"]:
        fmu.setReal([vr[n] for n in case["reals"]], list(case["reals"].values()))
    if case["ints"]:
        fmu.setInteger([vr[n] for n in case["ints"]], list(case["ints"].values()))
    fmu.setReal([vr[n] for n in inputs], list(inputs.values()))
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    out_vrs = [vr[n] for n in outputs]
    rows = [[0.0] + list(fmu.getReal(out_vrs))]
    for k in range(N_STEPS):
        fmu.setReal([vr[n] for n in inputs], list(inputs.values()))
        fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        rows.append([(k + 1) * H] + list(fmu.getReal(out_vrs)))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(rows)


def assert_identical(host: np.ndarray, reference: np.ndarray, outputs: list[str], what: str) -> None:
    assert host.shape == reference.shape, f"{what}: {host.shape} rows x columns, fmpy {reference.shape}"
    assert np.array_equal(host[:, 0], reference[:, 0]), f"{what}: time grid differs"
    for j, name in enumerate(outputs, start=1):
        assert np.array_equal(host[:, j], reference[:, j], equal_nan=True), (
            f"{what}: {name} differs from fmpy, largest |difference| {np.nanmax(np.abs(host[:, j] - reference[:, j]))}")


@pytest.mark.parametrize("component", list(CASES))
def test_c_host_runs_the_fmu_from_an_empty_environment(host_binary, unzipped, component):
    """Loads, runs 10 s at 0.05 s, agrees with fmpy bit for bit, exits 0 in 20 of 20 runs."""
    md, unzip = unzipped[component]
    outputs = real_outputs(md)
    case = CASES[component]
    reference = fmpy_run(md, unzip, case, outputs)
    failures = []
    for run in range(RUNS):
        proc = subprocess.run(host_args(host_binary, md, unzip, case, outputs), env=dict(EMPTY_ENV),
                              capture_output=True, text=True, timeout=120)
        if proc.returncode != 0:
            failures.append(f"run {run}: exit status {proc.returncode}: {proc.stderr[-800:]}")
            continue
        (host,) = parse_blocks(proc.stdout)
        assert_identical(host, reference, outputs, f"{component}, run {run}")
    assert not failures, f"{len(failures)} of {RUNS} runs failed:\n" + "\n".join(failures)
    if component == "controller":  # the inputs are held: a full command on every axis, all the time
        assert np.all(np.abs(reference[:, 1:]) == 1.0)
    else:  # the run did something: outputs moved over the 10 s
        assert np.any(reference[-1, 1:] != reference[0, 1:])


def test_c_host_runs_three_instances_and_reloads_the_library(host_binary, unzipped):
    """Three instances of the estimator side by side give the same outputs; after dlclose and
    a second dlopen in the same process the run is repeated bit for bit; the exit is clean."""
    md, unzip = unzipped["estimator"]
    outputs = real_outputs(md)
    case = CASES["estimator"]
    proc = subprocess.run(host_args(host_binary, md, unzip, case, outputs, extra=("-k", "3", "-L")),
                          env=dict(EMPTY_ENV), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"exit status {proc.returncode}:\n{proc.stderr[-2000:]}"
    first, second = parse_blocks(proc.stdout)
    reference = fmpy_run(md, unzip, case, outputs)
    assert_identical(first, reference, outputs, "before the reload")
    assert_identical(second, reference, outputs, "after the reload")


def test_c_host_reports_a_missing_python_in_one_line(host_binary, unzipped, tmp_path):
    """An override naming a libpython that does not exist: fmi2Instantiate fails with a message
    naming the library, where the setting came from and the fix."""
    md, unzip = unzipped["controller"]
    override = tmp_path / "fmu-python.cfg"
    override.write_text("version = 3.11\nlibpython = /nonexistent/libpython3.11.so.1.0\nhome = /nonexistent\n")
    env = dict(EMPTY_ENV, AIRBEARING_FMU_PYTHON=str(override))
    proc = subprocess.run(host_args(host_binary, md, unzip, CASES["controller"], ["u_x"]), env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert (f"BangBangController: cannot load the Python library /nonexistent/libpython3.11.so.1.0 named in "
            f"{override}") in proc.stderr
    assert "AIRBEARING_FMU_PYTHON" in proc.stderr


def test_override_replaces_the_recorded_python(host_binary, unzipped, tmp_path):
    """An FMU whose recorded libpython is gone runs once the override names a good one, from
    $AIRBEARING_FMU_PYTHON or from the per-user file under $XDG_CONFIG_HOME."""
    from fmus.runtime import CONFIG_NAME, config_text, current_python, read_config

    md, unzip = unzipped["controller"]
    broken = tmp_path / "broken"
    shutil.copytree(unzip, broken)
    cfg = broken / "resources" / CONFIG_NAME
    recorded = read_config(cfg.read_text())
    cfg.write_text(cfg.read_text().replace(recorded["libpython"][0], "/gone/libpython3.11.so.1.0"))
    args = host_args(host_binary, md, broken, CASES["controller"], ["u_x"])
    proc = subprocess.run(args, env=dict(EMPTY_ENV), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "cannot load the Python library /gone/libpython3.11.so.1.0" in proc.stderr

    good = config_text(current_python())
    explicit = tmp_path / "python.cfg"
    explicit.write_text(good)
    proc = subprocess.run(args, env=dict(EMPTY_ENV, AIRBEARING_FMU_PYTHON=str(explicit)), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-1500:]
    per_user = tmp_path / "xdg" / "airbearing" / "fmu-python.cfg"
    per_user.parent.mkdir(parents=True)
    per_user.write_text(good)
    proc = subprocess.run(args, env=dict(EMPTY_ENV, XDG_CONFIG_HOME=str(tmp_path / "xdg")), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert parse_blocks(proc.stdout)[0].shape == (N_STEPS + 1, 2)


def test_host_env_is_a_diagnostic(built_fmus, tmp_path, capsys, monkeypatch):
    """``airbearing host-env FMU`` prints what the FMU will use and checks it; a missing
    override is reported with exit status 1."""
    from orchestrator.cli import main

    from fmus.runtime import current_python

    fmu = str(built_fmus["plant"])
    monkeypatch.delenv("AIRBEARING_FMU_PYTHON", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "no-config"))
    assert main(["host-env", fmu]) == 0
    out = capsys.readouterr().out
    target = current_python()
    assert f"libpython  {target.libpython}  [ok]" in out
    assert f"home       {target.home}  [ok]" in out
    assert "[ok, numpy found]" in out
    monkeypatch.setenv("AIRBEARING_FMU_PYTHON", str(tmp_path / "missing.cfg"))
    assert main(["host-env", fmu]) == 1
    captured = capsys.readouterr()
    assert f"override {tmp_path / 'missing.cfg'} (missing" in captured.out
    assert "missing: install it, or name another Python in $AIRBEARING_FMU_PYTHON" in captured.err.replace("\n", " ")


def test_binaries_rebuild_from_the_fmus_sources(host_binary, unzipped, tmp_path):
    """The gcc commands of the FMU's sources/README.txt rebuild both libraries from sources/
    alone; the rebuilt FMU runs like the shipped one."""
    md, unzip = unzipped["plant"]
    copy = tmp_path / "rebuilt"
    shutil.copytree(unzip, copy)
    for lib in (copy / "binaries" / "linux64").iterdir():
        lib.unlink()
    readme = (copy / "sources" / "README.txt").read_text().replace("\\\n", " ")
    commands = [line.strip() for line in readme.splitlines() if line.strip().startswith("gcc ")]
    assert len(commands) == 2
    env = dict(EMPTY_ENV, PATH=f"{Path(sys.executable).parent}:/usr/bin:/bin")
    for command in commands:
        proc = subprocess.run(["/bin/sh", "-c", command], cwd=copy / "sources", env=env, capture_output=True,
                              text=True)
        assert proc.returncode == 0, f"{command}\n{proc.stderr}"
    outputs = real_outputs(md)
    runs = []
    for folder in (unzip, copy):
        proc = subprocess.run(host_args(host_binary, md, folder, CASES["plant"], outputs), env=dict(EMPTY_ENV),
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-1500:]
        runs.append(parse_blocks(proc.stdout)[0])
    assert np.array_equal(runs[0], runs[1])


def test_a_python_of_another_version_is_refused_naming_both(host_binary, unzipped, tmp_path):
    """The bridge is compiled for one Python version: an override naming this libpython under
    another version number is refused before the bridge is loaded, with both versions named (the
    override's version line is checked against the FMU's record; it used to replace it, so that an
    override naming a Python 3.12 was loaded under a bridge built for 3.11)."""
    from fmus.runtime import config_text, current_python

    md, unzip = unzipped["controller"]
    target = current_python()
    override = tmp_path / "python.cfg"
    override.write_text(config_text(target).replace(f"version = {target.version}", "version = 3.99"))
    proc = subprocess.run(host_args(host_binary, md, unzip, CASES["controller"], ["u_x"]),
                          env=dict(EMPTY_ENV, AIRBEARING_FMU_PYTHON=str(override)), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1
    assert (f"BangBangController: override {override} names Python 3.99, but this FMU's runtime was built for "
            f"Python {target.version}: name a Python {target.version} there") in proc.stderr


def test_a_record_of_another_python_version_is_refused_naming_both(host_binary, unzipped, tmp_path):
    """The FMU's own record naming another Python version than the libpython it names (an FMU built for
    3.10, whose libpython is now 3.11): the loader compares the running Python's version with the record's
    before loading the bridge, and refuses it in one line naming both and the record."""
    import shutil

    from fmus.runtime import CONFIG_NAME, current_python

    md, unzip = unzipped["controller"]
    copy = tmp_path / "controller"
    shutil.copytree(unzip, copy)
    record = copy / "resources" / CONFIG_NAME
    running = current_python().version
    text = record.read_text()
    assert f"version = {running}" in text
    record.write_text(text.replace(f"version = {running}", "version = 3.10"))
    proc = subprocess.run(host_args(host_binary, md, copy, CASES["controller"], ["u_x"]), env=dict(EMPTY_ENV),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert (f"BangBangController: the process runs Python {running}" in proc.stderr
            and f"but this FMU's runtime was built for Python 3.10 ({record}): run it with that Python, or rebuild "
                "the FMU with this one" in proc.stderr), proc.stderr[-800:]


def test_a_python_exception_is_fmi2error_with_its_message_in_a_c_host(host_binary, tmp_path):
    """In a host without Python: the probe slave raises in do_step from t = 0.5 s; the host's
    fmi2DoStep gets fmi2Error (3, not fmi2Fatal) and its logger the exception's message;
    the steps before were fine."""
    from fmus.runtime import build_script_fmu

    fmu = build_script_fmu(Path(__file__).parent / "fmus_for_tests" / "rt_probe.py", tmp_path / "probe")
    md = read_model_description(str(fmu))
    unzip = Path(extract(str(fmu), unzipdir=str(tmp_path / "unzipped")))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [str(host_binary), str(unzip), md.coSimulation.modelIdentifier, md.guid, "0.25", "4",
            "-r", f"{vr['fail_at']}=0.5", "-s", f"{vr['fail']}=do_step", "-o", str(vr["time"])]
    proc = subprocess.run(args, env=dict(EMPTY_ENV), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "fmu_host: fmi2DoStep returned status 3" in proc.stderr
    assert "host0: fmi2DoStep failed: RuntimeError: probe failure in do_step" in proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "0.5,0.5"  # two steps, then the failure


def test_host_env_and_the_loader_refuse_the_same_overrides(built_fmus, host_binary, unzipped, tmp_path, capsys,
                                                           monkeypatch):
    """An override file the loader refuses (a line that is not key = value), or one naming a Python of another
    version than the bridge was compiled for, was reported "[ok]" by host-env (and the second was loaded:
    Python 3.12 under a bridge built for 3.11); both are now refused by host-env in one line, exit 1, in the
    loader's words, and the loader refuses the second too (it checked the version against the override's)."""
    from orchestrator.cli import main

    from fmus.runtime import current_python

    fmu = str(built_fmus["plant"])
    target = current_python()
    garbage = tmp_path / "garbage.cfg"
    garbage.write_text("this is not a config\n")
    monkeypatch.setenv("AIRBEARING_FMU_PYTHON", str(garbage))
    assert main(["host-env", fmu]) == 1
    err = capsys.readouterr().err
    assert f"override {garbage}, line 1: expected key = value: the FMU will refuse to load" in err
    other = tmp_path / "other.cfg"
    other.write_text(f"version = 3.99\nlibpython = {target.libpython}\nhome = {target.home}\n")
    monkeypatch.setenv("AIRBEARING_FMU_PYTHON", str(other))
    assert main(["host-env", fmu]) == 1
    err = capsys.readouterr().err
    assert (f"override {other} names Python 3.99, but this FMU's runtime was built for Python {target.version}: "
            "the FMU will refuse to load") in err
    # the loader, in a host of its own (no Python in the process): refused, naming both versions
    md, unzip = unzipped["controller"]
    args = host_args(host_binary, md, unzip, CASES["controller"], ["u_x"])
    proc = subprocess.run(args, env=dict(EMPTY_ENV, AIRBEARING_FMU_PYTHON=str(other)), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode != 0 and (f"override {other} names Python 3.99, but this FMU's runtime was built for "
                                     f"Python {target.version}") in proc.stderr, proc.stderr[-1500:]
