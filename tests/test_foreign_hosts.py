"""Our FMUs in two co-simulation tools that are not Python, started with an empty environment.

* **libcosim's C API** (``libcosimc``, shipped inside the libcosimpy wheel without a header):
  ``tests/c_host/cosim_host.c`` declares the few functions it calls, runs the three FMUs
  side by side (unconnected, constant inputs) in one execution for 10 s at 50 ms, and prints
  every Real output after every step with ``%.17g``. libcosim counts time in integer
  nanoseconds and passes ``t_k = double(k * 50 000 000) / 1e9`` and
  ``h_k = t_(k+1) - t_k`` (docs/interop.md); fmpy here makes the same calls, so the numbers
  are compared bit for bit.
* **Ecos** (``ecos``, the command-line tool inside the ``ecospy`` wheel; needs Debian's
  ``libtbb12``): ``ecos simulate`` runs each FMU alone (start values) for 10 s at 50 ms and
  writes a CSV with six decimals, compared with fmpy to that precision; and the SSP of the
  reference loop (``airbearing export-ssp``), which must run and exit cleanly.

* **fmusim** (the Reference FMUs' simulator, built by hand as docs/interop.md says) and the **FMU
  Compliance Checker**: each FMU alone for 10 s at 50 ms, compared with fmpy to the digits the
  tool prints; skipped where the tool is not installed (CI).

Each host is started with ``env -i PATH=/usr/bin:/bin`` and must exit with status 0 in 20
of 20 runs. Either tool missing skips its tests with the reason.
"""

from __future__ import annotations

import csv
import os
import shutil
import stat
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

EMPTY_ENV = {"PATH": "/usr/bin:/bin"}
RUNS = 20
STEP_NS = 50_000_000
N_STEPS = 200  # 10 s
SOURCE = Path(__file__).parent / "c_host" / "cosim_host.c"

#: Real start values per FMU for the libcosim run (parameters and inputs)
INITIAL = {
    "plant": {"u_x": 0.3, "u_y": -1.0, "u_z": 1.0, "w0_x": 0.02},
    "controller": {"phi": 0.2, "theta": -0.1, "psi": 0.05, "w_z": -0.02},
    "estimator": {"gyro_x": 0.01, "gyro_y": -0.02, "meas_phi": 0.1, "meas_psi": 0.2},
}


def real_outputs(md) -> list:
    return [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def fmpy_run(fmu: Path, tmp: Path, start: dict, times: list[float]) -> np.ndarray:
    """Rows after each step at the given communication points (``times[k]`` to ``times[k+1]``)."""
    md = read_model_description(str(fmu))
    unzip = extract(str(fmu), unzipdir=str(tmp))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="reference")
    slave.instantiate()
    if start:
        slave.setReal([vr[n] for n in start], list(start.values()))
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    outs = [v.valueReference for v in real_outputs(md)]
    rows = [list(slave.getReal(outs))]
    for k in range(len(times) - 1):
        slave.doStep(times[k], times[k + 1] - times[k])
        rows.append(list(slave.getReal(outs)))
    slave.terminate()
    slave.fmi2FreeInstance(slave.component)
    return np.array(rows)


# -- libcosim's C API --------------------------------------------------------------------

@pytest.fixture(scope="module")
def cosim_host(tmp_path_factory) -> Path:
    libcosimpy = pytest.importorskip("libcosimpy", reason="libcosimpy (which ships libcosimc) is not installed")
    lib = Path(libcosimpy.__file__).parent / "libcosimc" / "libcosimc.so"
    if not lib.is_file():
        pytest.skip(f"libcosimc is not in the libcosimpy wheel at {lib}")
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    out = tmp_path_factory.mktemp("cosim_host") / "cosim_host"
    proc = subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", str(SOURCE), "-o", str(out),
                           str(lib), f"-Wl,-rpath,{lib.parent}"], capture_output=True, text=True)
    assert proc.returncode == 0, f"gcc failed:\n{proc.stderr}"
    return out


def test_libcosim_c_api_runs_the_three_fmus_bit_identical_to_fmpy(cosim_host, built_fmus, tmp_path):
    args = [str(cosim_host), str(STEP_NS), str(N_STEPS)]
    columns = {}
    for component, fmu in built_fmus.items():
        md = read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        args += ["-s", str(fmu), component]
        for name, value in INITIAL[component].items():
            args += ["-r", f"{vr[name]}={value!r}"]
        outs = real_outputs(md)
        args += ["-o", ",".join(str(v.valueReference) for v in outs)]
        columns[component] = [v.name for v in outs]
    times = [(k * STEP_NS) / 1e9 for k in range(N_STEPS + 1)]  # libcosim's conversion of integer ns
    failures, outputs = [], set()
    for run in range(RUNS):
        proc = subprocess.run(args, env=dict(EMPTY_ENV), capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            failures.append(f"run {run}: exit status {proc.returncode}: {proc.stderr[-800:]}")
        outputs.add(proc.stdout)
    assert not failures, f"{len(failures)} of {RUNS} runs failed:\n" + "\n".join(failures)
    assert len(outputs) == 1, "the 20 runs printed different numbers"
    lines = outputs.pop().strip().splitlines()
    data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    assert data.shape[0] == N_STEPS
    assert np.array_equal(data[:, 0], np.array(times[1:]))
    col = 1
    for component, fmu in built_fmus.items():
        reference = fmpy_run(fmu, tmp_path / component, INITIAL[component], times)[1:]
        for j, name in enumerate(columns[component]):
            got = data[:, col + j]
            assert np.array_equal(got, reference[:, j]), (
                f"{component}.{name}: libcosim and fmpy differ, largest |difference| "
                f"{np.max(np.abs(got - reference[:, j]))}")
        col += len(columns[component])


# -- Ecos --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ecos(tmp_path_factory) -> Path:
    """The ecos executable of the ecospy wheel (copied and made executable: the wheel drops the mode)."""
    try:
        import ecospy
    except ImportError:
        pytest.skip("ecospy is not installed (pip install ecospy): no Ecos command-line tool")
    except OSError as exc:  # the wheel's library loads libtbb at import (a machine without Debian's libtbb12)
        pytest.skip(f"ecospy does not load ({exc}): apt-get install libtbb12")
    binary = Path(ecospy.__file__).parent / "binaries" / "ecos"
    if not binary.is_file():
        pytest.skip(f"the ecospy wheel has no Linux ecos binary at {binary}")
    exe = tmp_path_factory.mktemp("ecos") / "ecos"
    shutil.copy2(binary, exe)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    proc = subprocess.run([str(exe), "--version"], env=dict(EMPTY_ENV), capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"ecos does not start ({proc.stderr.strip()[:200]}): apt-get install libtbb12")
    return exe


def run_ecos(ecos: Path, path: Path, workdir: Path) -> dict[str, np.ndarray]:
    """One `ecos simulate` run: CSV column name -> values (numbers as floats, strings as text)."""
    workdir.mkdir(parents=True, exist_ok=True)
    for old in workdir.glob("*.csv"):
        old.unlink()
    proc = subprocess.run([str(ecos), "simulate", "--path", str(path), "--stopTime", "10", "--stepSize", "0.05",
                           "--noParallel"], cwd=workdir, env=dict(EMPTY_ENV), capture_output=True, text=True,
                          timeout=300)
    if proc.returncode != 0:
        raise AssertionError(f"ecos exit status {proc.returncode}: {proc.stderr[-800:]}{proc.stdout[-800:]}")
    (csv_file,) = workdir.glob("*.csv")
    with open(csv_file) as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    out = {}
    for j, name in enumerate(rows[0]):
        column = [row[j] for row in rows[1:]]
        try:
            out[name] = np.array([float(x) for x in column])
        except ValueError:
            out[name] = np.array(column)
    return out


@pytest.mark.parametrize("component", ["plant", "controller", "estimator"])
def test_ecos_runs_each_fmu_like_fmpy(ecos, built_fmus, component, tmp_path):
    fmu = built_fmus[component]
    md = read_model_description(str(fmu))
    outs = [v.name for v in real_outputs(md)]
    results = [run_ecos(ecos, fmu, tmp_path / f"run{run}") for run in range(RUNS)]
    data = results[0]
    assert all(all(np.array_equal(r[c], data[c]) for c in data) for r in results), \
        "the 20 runs wrote different numbers"
    k = np.rint(data["time"] / 0.05).astype(int)
    assert np.array_equal(k, np.arange(len(k))) and len(k) >= N_STEPS, "one row per step from t = 0"
    reference = fmpy_run(fmu, tmp_path / "fmpy", {}, [i * 0.05 for i in range(len(k))])
    for j, name in enumerate(outs):
        got = data[f"instance::{name}[REAL]"]
        worst = np.max(np.abs(got - reference[:, j]))
        # ecos prints six decimals: agreement to that precision (half a unit of the last digit)
        assert worst <= 5.0000001e-7 + 1e-15 * np.max(np.abs(reference[:, j])), (
            f"{component}.{name}: ecos and fmpy differ by {worst}")


def test_ecos_runs_the_reference_ssp(ecos, built_fmus, tmp_path):
    """The SSP of the chapter-6 loop: loads, runs 10 s at 50 ms, exits 0 in 20 of 20 runs, the
    same numbers every time; the plant's first row (its initial state, from the SSV) matches
    fmpy's with the same parameters."""
    from orchestrator.cli import main

    ssp = tmp_path / "reference.ssp"
    assert main(["export-ssp", str(ssp), "--fmu-dir", str(Path(built_fmus["plant"]).parent)]) == 0
    results = [run_ecos(ecos, ssp, tmp_path / f"run{run}") for run in range(RUNS)]
    data = results[0]
    assert all(all(np.array_equal(r[c], data[c]) for c in data) for r in results), \
        "the 20 runs wrote different numbers"
    assert len(data["time"]) >= N_STEPS
    assert all(np.all(np.isfinite(v)) for v in data.values() if v.dtype.kind == "f")
    phi = data["plant::phi[REAL]"]
    assert abs(phi[0] - np.radians(-50.0)) < 5.1e-7, "the SSV's initial attitude was applied"
    assert np.max(np.abs(phi - phi[0])) > 0.1, "the loop moved the plant"


# -- the FMU Compliance Checker (built by hand: it is on no registry) --------------------

@pytest.fixture(scope="module")
def fmu_checker() -> Path:
    """``fmuCheck.linux64``: from $AIRBEARING_FMU_CHECKER or PATH; CI has none (the test skips)."""
    path = os.environ.get("AIRBEARING_FMU_CHECKER") or shutil.which("fmuCheck.linux64")
    if not path or not Path(path).is_file():
        pytest.skip("the FMU Compliance Checker is not installed (set AIRBEARING_FMU_CHECKER to fmuCheck.linux64; "
                    "docs/interop.md says how it was built)")
    return Path(path)


@pytest.mark.parametrize("component", ["plant", "controller", "estimator"])
def test_compliance_checker_runs_each_fmu_like_fmpy(fmu_checker, built_fmus, component, tmp_path):
    """``fmuCheck.linux64 -h 0.05 -s 10``: no error or warning, exit 0 in 20 of 20 runs, its
    CSV (printed with %.16E, which round-trips a double) equal to fmpy's making the checker's
    calls: ``t`` accumulated, ``h = 0.05`` and the last step cut to end at 10 s."""
    fmu = built_fmus[component]
    out, texts = tmp_path / "out.csv", set()
    for run in range(RUNS):
        proc = subprocess.run([str(fmu_checker), "-h", "0.05", "-s", "10", "-t", str(tmp_path), "-o", str(out),
                               str(fmu)], env=dict(EMPTY_ENV), capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"run {run}: exit status {proc.returncode}: {proc.stderr[-800:]}"
        assert "0 warning(s) and error(s)" in proc.stderr + proc.stdout
        texts.add(out.read_text())
    assert len(texts) == 1, "the 20 runs wrote different numbers"
    rows = list(csv.reader(texts.pop().splitlines()))
    header, data = rows[0], np.array([[float(x) for x in row] for row in rows[1:]])
    md = read_model_description(str(fmu))
    outs = [v.name for v in real_outputs(md)]
    times = list(data[:, 0])
    assert len(times) == N_STEPS + 1 and times[-1] == 10.0
    # fmpy_run steps with h = times[k+1] - times[k]; the checker's h is 0.05 but for the last step
    reference = _checker_reference(fmu, tmp_path / "fmpy", times)
    for j, name in enumerate(outs):
        got = data[:, header.index(name)]
        assert np.array_equal(got, reference[:, j]), (
            f"{component}.{name}: checker and fmpy differ by {np.max(np.abs(got - reference[:, j]))}")


def _checker_reference(fmu: Path, tmp: Path, times: list[float]) -> np.ndarray:
    md = read_model_description(str(fmu))
    unzip = extract(str(fmu), unzipdir=str(tmp))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="reference")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    outs = [v.valueReference for v in real_outputs(md)]
    rows = [list(slave.getReal(outs))]
    for k in range(len(times) - 1):
        h = 0.05 if k < len(times) - 2 else times[-1] - times[k]
        slave.doStep(times[k], h)
        rows.append(list(slave.getReal(outs)))
    slave.terminate()
    slave.fmi2FreeInstance(slave.component)
    return np.array(rows)


# -- fmusim (the Reference FMUs' simulator; built by hand: it is on no registry) -------------

@pytest.fixture(scope="module")
def fmusim() -> Path:
    """``fmusim``: from $AIRBEARING_FMUSIM or PATH; CI has none (the test skips)."""
    path = os.environ.get("AIRBEARING_FMUSIM") or shutil.which("fmusim")
    if not path or not Path(path).is_file():
        pytest.skip("fmusim is not installed (set AIRBEARING_FMUSIM to it; docs/interop.md says how it was built)")
    return Path(path)


@pytest.mark.parametrize("component", ["plant", "controller", "estimator"])
def test_fmusim_runs_each_fmu_like_fmpy(fmusim, built_fmus, component, tmp_path):
    """``fmusim --interface-type cs --stop-time 10 --output-interval 0.05``: exit 0 in 20 of 20
    runs, the same text every time, and each Real output equal to fmpy's making fmusim's calls
    (``t_k = k * 0.05``, ``h_k = t_(k+1) - t_k``) as fmusim prints it (``%.16g``)."""
    fmu = built_fmus[component]
    out, texts = tmp_path / "out.csv", set()
    for run in range(RUNS):
        proc = subprocess.run([str(fmusim), "--interface-type", "cs", "--stop-time", "10", "--output-interval",
                               "0.05", "--output-file", str(out), str(fmu)], env=dict(EMPTY_ENV),
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"run {run}: exit status {proc.returncode}: {proc.stderr[-800:]}"
        texts.add(out.read_text())
    assert len(texts) == 1, "the 20 runs wrote different numbers"
    rows = list(csv.reader(texts.pop().splitlines()))
    header, body = rows[0], rows[1:]
    times = [k * 0.05 for k in range(N_STEPS + 1)]
    assert [float(row[0]) for row in body] == [float(f"{t:.16g}") for t in times], "one row per step from t = 0"
    md = read_model_description(str(fmu))
    reference = fmpy_run(fmu, tmp_path / "fmpy", {}, times)
    for j, variable in enumerate(real_outputs(md)):
        got = [row[header.index(variable.name)] for row in body]
        want = [f"{x:.16g}" for x in reference[:, j]]
        differ = [t for t, g, w in zip(times, got, want) if g != w]
        assert not differ, f"{component}.{variable.name}: fmusim and fmpy differ first at t = {differ[0]}"


def test_a_python_host_without_numpy_is_told_which_python_to_install_it_in(built_fmus, tmp_path):
    """In a Python host the FMU runs in the host's own interpreter, whatever the FMU recorded: a host Python
    without numpy got "No module named 'numpy'" alone, and the user looked at the FMU's recorded Python. The
    message now says which interpreter to install it in."""
    import shutil

    from fmpy import extract, read_model_description

    host_python = shutil.which("python3", path="/usr/bin")
    if host_python is None:
        pytest.skip("no /usr/bin/python3")
    probe = subprocess.run([host_python, "-I", "-c", "import sys, numpy; print(sys.version_info[:2])"],
                           capture_output=True, text=True)
    version = subprocess.run([host_python, "-I", "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                             capture_output=True, text=True).stdout.strip()
    if probe.returncode == 0 or version != "%d.%d" % sys.version_info[:2]:
        pytest.skip("/usr/bin/python3 has numpy, or is another version than the FMUs were built for")
    md = read_model_description(str(built_fmus["controller"]))
    unzip = extract(str(built_fmus["controller"]), unzipdir=str(tmp_path / "c"))
    host = tmp_path / "host.py"
    host.write_text(
        "import ctypes as C, sys\n"
        "d, model, guid = sys.argv[1:4]\n"
        "lib = C.CDLL(f'{d}/binaries/linux64/{model}.so')\n"
        "LOG = C.CFUNCTYPE(None, C.c_void_p, C.c_char_p, C.c_int, C.c_char_p, C.c_char_p)\n"
        "log = LOG(lambda env, name, st, cat, msg: print(msg.decode(), flush=True))\n"
        "class CB(C.Structure):\n"
        "    _fields_ = [('logger', LOG), ('alloc', C.c_void_p), ('free', C.c_void_p), ('step', C.c_void_p),\n"
        "                ('env', C.c_void_p)]\n"
        "libc = C.CDLL(None)\n"
        "cb = CB(log, C.cast(libc.calloc, C.c_void_p), C.cast(libc.free, C.c_void_p), None, None)\n"
        "lib.fmi2Instantiate.restype = C.c_void_p\n"
        "lib.fmi2Instantiate.argtypes = [C.c_char_p, C.c_int, C.c_char_p, C.c_char_p, C.POINTER(CB), C.c_int,\n"
        "                                C.c_int]\n"
        "c = lib.fmi2Instantiate(b'c', 1, guid.encode(), f'file://{d}/resources'.encode(), C.byref(cb), 0, 0)\n"
        "print('instance', bool(c))\n")
    proc = subprocess.run([host_python, "-I", str(host), unzip, md.coSimulation.modelIdentifier, md.guid],
                          capture_output=True, text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert "instance False" in proc.stdout, proc.stdout + proc.stderr
    assert "No module named 'numpy'" in proc.stdout
    assert ("in a Python host the FMU runs in the host's own interpreter, whatever the FMU recorded: install the "
            "package in the Python that runs the host") in proc.stdout
