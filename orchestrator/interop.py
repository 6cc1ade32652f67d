"""Interoperability: run an SSP file in libcosim, and the environment a non-Python host needs.

Two things other tools need from us:

* **libcosim** (Open Simulation Platform, through its Python binding ``libcosimpy``):
  :func:`run_libcosim` loads an ``.ssp`` written by :func:`orchestrator.ssp.write_ssp`,
  runs it with libcosim's fixed-step (Jacobi) algorithm at the step size of the SSP's
  ``com.opensimulationplatform`` annotation, and records every Real and Integer variable
  of every component at every step with a time-series observer (and the String
  variables' last values with a last-value observer). libcosim counts time in integer
  nanoseconds; the conversion to seconds happens here, at the edge.

  Sample ``k`` of a libcosim time-series observer is taken at ``t_k = t0 + k h``: sample 0
  right after initialisation (``fmi2ExitInitializationMode``), sample ``k`` after the
  ``k``-th ``fmi2DoStep``. That is exactly what row ``k`` of our master holds under
  ``algorithm="jacobi"`` (every component's outputs of its previous ``doStep``), so the
  two line up row by row with no shift.

* **Non-Python hosts** (a C or C++ simulator on Linux): a pythonfmu FMU's binary embeds
  a Python interpreter. :func:`host_environment` says which ``libpython`` to preload and
  which ``PYTHONHOME``/``PYTHONPATH`` let that interpreter find the standard library and
  the site-packages holding numpy (and the rest of what our FMUs import).
  ``airbearing host-env`` prints it.
"""

from __future__ import annotations

import ctypes
import math
import os
import site
import sys
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .errors import CosimError

__all__ = ["LibcosimError", "LibcosimResult", "run_libcosim", "run_libcosim_isolated", "HostEnvironment", "host_environment",
           "find_libpython", "NS_PER_S"]

PathLike = Union[str, Path]
NS_PER_S = 1_000_000_000


class LibcosimError(CosimError):
    """libcosim could not load or run a system (the message carries libcosim's own)."""


# -- libcosim -----------------------------------------------------------------------------------

@dataclass
class LibcosimResult:
    """What :func:`run_libcosim` recorded.

    Attributes
    ----------
    time_ns : ndarray of int64
        Sample times in ns as libcosim reports them (``t0 + k h``).
    time : ndarray of float
        The same in s (``time_ns / 1e9``).
    step_numbers : ndarray of int64
        libcosim's step number of each sample (``0 .. N``).
    columns : dict
        ``"component.variable"`` -> ndarray, one value per sample (Real and Integer).
    strings : dict
        ``"component.variable"`` -> last value of each String variable.
    causality : dict
        ``"component.variable"`` -> ``"input"``, ``"output"``, ``"parameter"``, ...
    step_ns : int
        The base step size libcosim used, in ns.
    """

    time_ns: np.ndarray
    time: np.ndarray
    step_numbers: np.ndarray
    columns: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)
    causality: dict = field(default_factory=dict)
    step_ns: int = 0

    def outputs(self) -> dict[str, np.ndarray]:
        """The output columns only (what our master records)."""
        return {k: v for k, v in self.columns.items() if self.causality.get(k) == "output"}


_CAUSALITY = {0: "input", 1: "parameter", 2: "output", 3: "calculatedParameter", 4: "local", 5: "independent"}


def _import_libcosimpy():
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise LibcosimError(f"libcosimpy is not installed ({exc}); pip install 'libcosimpy>=0.0.6'") from exc
    return CosimExecution, CosimObserver


def _samples(observer, slave: int, ref: int, n: int, integer: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All ``n`` samples of one variable, straight from libcosimc.

    libcosimpy 0.0.6's ``time_series_real_samples`` trims its result by counting step
    numbers equal to 0, so it drops one sample whenever step 0 is among them; this calls
    the C function and trusts the count it returns.
    """
    from libcosimpy._internal import libcosimc, wrap_function

    c_type = ctypes.c_int if integer else ctypes.c_double
    name = "cosim_observer_slave_get_integer_samples" if integer else "cosim_observer_slave_get_real_samples"
    values = (c_type * n)()
    steps = (ctypes.c_int64 * n)()
    times = (ctypes.c_int64 * n)()
    func = wrap_function(libcosimc(), name, restype=ctypes.c_int64,
                         argtypes=[ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_int64, ctypes.c_size_t,
                                   c_type * n, ctypes.c_int64 * n, ctypes.c_int64 * n])
    got = func(ctypes.cast(observer.ptr(), ctypes.c_void_p), slave, ref, 0, n, values, steps, times)
    if got < 0:
        raise LibcosimError(f"libcosim returned no samples for slave {slave}, reference {ref}: {_last_error()}")
    return (np.frombuffer(values, dtype=np.int32 if integer else np.float64)[:got].copy(),
            np.frombuffer(steps, dtype=np.int64)[:got].copy(), np.frombuffer(times, dtype=np.int64)[:got].copy())


def _last_error() -> str:
    try:
        from libcosimpy._internal import get_last_error_message

        return get_last_error_message()
    except Exception:  # pragma: no cover - only reached when libcosimc itself is broken
        return "(no message)"


def _refused_component(ssp: Path, components: list, log_level) -> Optional[tuple[str, str, list[str]]]:
    """The first ``(name, source, errors)`` of an SSP archive's components that libcosim cannot load alone
    (each FMU unpacked and given to ``cosim_local_slave_create``; ``errors``: the error lines its FMI
    Library logged for it, which libcosim passes on at its ``info`` level only; ``log_level``, the level
    to return to): libcosim's error for the whole file names none."""
    import tempfile
    import zipfile

    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    with tempfile.TemporaryDirectory(prefix="airbearing_probe_") as tmp, zipfile.ZipFile(ssp) as archive:
        for i, (name, source) in enumerate(components):
            fmu = Path(tmp) / str(i) / Path(source).name
            fmu.parent.mkdir()
            fmu.write_bytes(archive.read(source))
            log = Path(tmp) / f"{i}.log"
            sys.stdout.flush()
            sys.stderr.flush()
            saved = os.dup(1), os.dup(2)  # libcosim's console log: this probe's lines apart
            try:
                with open(log, "w") as handle:
                    os.dup2(handle.fileno(), 1)
                    os.dup2(handle.fileno(), 2)
                    log_output_level(CosimLogLevel.INFO)
                    slave = CosimLocalSlave(str(fmu), name or f"component{i}")
                    loaded = bool(slave.ptr())
                    del slave
            finally:
                log_output_level(log_level)
                for fd, copy in zip((1, 2), saved):
                    os.dup2(copy, fd)
                    os.close(copy)
            if not loaded:
                errors = [line.split("]", 1)[-1].strip() for line in _log_errors(log.read_text(errors="replace"))]
                return name, source, list(dict.fromkeys(e for e in errors if e))
    return None


def _step_ns_of(ssp: Path) -> Optional[int]:
    """The ``osp:FixedStepAlgorithm baseStepSize`` of an SSP, converted as libcosim does (truncation)."""

    from .ssp import NS

    from .archives import parse_xml, read_member

    text = (ssp / "SystemStructure.ssd").read_bytes() if ssp.is_dir() else read_member(ssp, "SystemStructure.ssd")
    node = parse_xml(text, f"{ssp}: SystemStructure.ssd").find(f".//{{{NS['osp']}}}FixedStepAlgorithm")
    if node is None or node.get("baseStepSize") is None:
        return None
    return int(float(node.get("baseStepSize")) * NS_PER_S)  # std::chrono::duration_cast truncates


def run_libcosim(ssp_path: PathLike, stop_time: float, step: Optional[float] = None,
                 log_level: str = "warning") -> LibcosimResult:
    """Run an SSP file in libcosim's fixed-step algorithm and record every variable at every step.

    Parameters
    ----------
    ssp_path : path
        The ``.ssp`` archive (or a folder holding ``SystemStructure.ssd``).
    stop_time : float
        Stop time in s (libcosim ignores the SSP's ``stopTime``).
    step : float, optional
        Step size in s; default the SSP's ``osp:FixedStepAlgorithm baseStepSize``.
    log_level : str
        libcosim's console log level (``trace`` .. ``fatal``; it is global to the process).

    Returns
    -------
    LibcosimResult
        ``N + 1`` samples ``t_0 .. t_N`` with ``N = (stop - t0) / h``.

    Raises
    ------
    LibcosimError
        If libcosim cannot load the file or a step fails.
    """
    CosimExecution, CosimObserver = _import_libcosimpy()
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    try:
        log_output_level(CosimLogLevel[log_level.upper()])
    except KeyError:
        raise LibcosimError(f"log_level {log_level!r}: choose one of "
                         + ", ".join(m.name.lower() for m in CosimLogLevel)) from None
    path = Path(ssp_path).resolve()
    if not path.exists():
        raise LibcosimError(f"SSP file {path} does not exist")
    if not (math.isfinite(stop_time) and 0.0 < stop_time < 1e9):
        raise LibcosimError(f"stop time {stop_time!r} s must be a finite number of seconds > 0 (and below 1e9)")
    if step is not None and not (math.isfinite(step) and 1e-9 <= step <= stop_time):
        raise LibcosimError(f"step {step!r} s must be a finite number of seconds from 1 ns to the stop time "
                            f"{stop_time:g} s")
    components: list = []
    if path.is_file():
        from .ssp import check_ssp_sources

        components = check_ssp_sources(path)  # libcosim would load a source outside the archive
    step_ns = int(round(step * NS_PER_S)) if step is not None else _step_ns_of(path)
    if step_ns is None or step_ns <= 0:
        raise LibcosimError(f"{path} has no osp:FixedStepAlgorithm baseStepSize and no step was given")
    try:
        execution = (CosimExecution.from_ssp_file(str(path)) if step is None
                     else CosimExecution.from_ssp_file(str(path), step_size=step_ns))
    except AssertionError as exc:
        reason = _last_error()
        refused = _refused_component(path, components, CosimLogLevel[log_level.upper()])
        if refused is None:
            raise LibcosimError(f"libcosim cannot load {path}: {reason}") from exc
        name, source, errors = refused
        said = "; ".join(errors[:3]) + (f" (and {len(errors) - 3} more)" if len(errors) > 3 else "")
        raise LibcosimError(f"libcosim cannot load {path}: its FMI Library refuses component {name!r} ({source})"
                            + (f": {said}" if said else "")) from exc
    start_ns = int(execution.status().current_time)
    stop_ns = int(round(stop_time * NS_PER_S))
    n_steps = (stop_ns - start_ns) // step_ns
    if n_steps < 1 or start_ns + n_steps * step_ns != stop_ns:
        raise LibcosimError(f"stop time {stop_time} s is not a whole number of {step_ns} ns steps from "
                            f"{start_ns} ns")
    # a buffer for every sample: the default observer keeps only the last 10 000 of each variable
    series = CosimObserver.create_time_series(buffer_size=n_steps + 1)
    last = CosimObserver.create_last_value()
    if not (execution.add_observer(series) and execution.add_observer(last)):
        raise LibcosimError(f"libcosim refused an observer: {_last_error()}")

    from libcosimpy.CosimEnums import CosimVariableType

    observed: list[tuple[str, int, int, bool]] = []  # (name, slave, reference, integer)
    strings: list[tuple[str, int, int]] = []
    causality: dict[str, str] = {}
    for info in execution.slave_infos():
        comp = info.name.decode()
        for v in execution.slave_variables(info.index):
            name = f"{comp}.{v.name.decode()}"
            causality[name] = _CAUSALITY.get(v.causality, str(v.causality))
            if v.type in (CosimVariableType.REAL.value, CosimVariableType.INTEGER.value):
                integer = v.type == CosimVariableType.INTEGER.value
                kind = CosimVariableType.INTEGER if integer else CosimVariableType.REAL
                if not series.start_time_series(info.index, v.reference, kind):
                    raise LibcosimError(f"libcosim cannot observe {name}: {_last_error()}")
                observed.append((name, info.index, v.reference, integer))
            elif v.type == CosimVariableType.STRING.value:
                strings.append((name, info.index, v.reference))
    if not execution.step(n_steps):
        status = execution.status()
        raise LibcosimError(f"libcosim failed at t = {status.current_time / NS_PER_S:.6g} s: {_last_error()}",
                            time=status.current_time / NS_PER_S)
    n = n_steps + 1
    columns: dict[str, np.ndarray] = {}
    time_ns = steps = None
    for name, slave, ref, integer in observed:
        values, s, t = _samples(series, slave, ref, n, integer)
        if len(values) != n:
            raise LibcosimError(f"libcosim recorded {len(values)} samples of {name}, expected {n}")
        if time_ns is None:
            time_ns, steps = t, s
        elif not (np.array_equal(t, time_ns) and np.array_equal(s, steps)):
            raise LibcosimError(f"the samples of {name} are not on the same time grid as the others")
        columns[name] = values
    string_values = {}
    for name, slave, ref in strings:
        value = last.last_string_values(slave, [ref])
        string_values[name] = (value[0].decode() if isinstance(value[0], bytes) else value[0]) if value else None
    if time_ns is None:
        time_ns = start_ns + step_ns * np.arange(n, dtype=np.int64)
        steps = np.arange(n, dtype=np.int64)
    del execution  # frees the slaves (fmi2Terminate, fmi2FreeInstance) now, not at interpreter exit
    return LibcosimResult(time_ns, time_ns / NS_PER_S, steps, columns, string_values, causality, step_ns)


def _libcosim_child(args: tuple, result_path: str, log_path: str) -> None:
    """In a child process: :func:`run_libcosim` with the process's output into ``log_path`` and the result
    (or the LibcosimError's message) pickled into ``result_path``."""
    import pickle

    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(log, 1)  # libcosim's console log and the FMUs' messages, written by C++ to the file descriptors
    os.dup2(log, 2)
    from fmus.errors import AirbearingError

    try:
        outcome = ("ok", run_libcosim(*args))
    except AirbearingError as exc:  # the file's or the FMUs' fault, said in one line (a bug: the traceback, logged)
        outcome = ("error", str(exc), getattr(exc, "time", None))
    with open(result_path, "wb") as handle:
        pickle.dump(outcome, handle)
    sys.stdout.flush()
    sys.stderr.flush()


def _log_errors(text: str) -> list[str]:
    """The error and fatal lines of libcosim's console log, without their time stamp and thread."""
    out = []
    for line in text.splitlines():
        for level in ("[error]", "[fatal]"):
            if level in line:
                out.append(line.split(level, 1)[1].strip())
    return out


def run_libcosim_isolated(ssp_path: PathLike, stop_time: float, step: Optional[float] = None,
                          log_level: str = "warning") -> tuple[LibcosimResult, str]:
    """:func:`run_libcosim` in a child process: the result and libcosim's console log.

    libcosim 0.10 (libcosimpy 0.0.6) ends its process with ``std::terminate`` (SIGABRT) when
    an FMU fails while the execution initialises, so that a Python host would die with it;
    in a child, that failure becomes a :class:`LibcosimError` naming the FMU's message.

    Raises
    ------
    LibcosimError
        What :func:`run_libcosim` raises, and a child that ended without a result (its signal
        and the error lines of libcosim's log).
    """
    import glob
    import multiprocessing
    import pickle
    import shutil
    import signal
    import tempfile

    extracted = os.path.join(tempfile.gettempdir(), "libcosim_*")  # libcosim's own unpacked FMUs
    before = set(glob.glob(extracted))
    with tempfile.TemporaryDirectory(prefix="airbearing_libcosim_") as tmp:
        result_path, log_path = os.path.join(tmp, "result.pickle"), os.path.join(tmp, "log.txt")
        child = multiprocessing.get_context("spawn").Process(
            target=_libcosim_child, args=((str(ssp_path), stop_time, step, log_level), result_path, log_path))
        child.start()
        child.join()
        log = Path(log_path).read_text(errors="replace") if os.path.exists(log_path) else ""
        if os.path.exists(result_path) and child.exitcode == 0:
            with open(result_path, "rb") as handle:
                outcome = pickle.load(handle)
            if outcome[0] == "error":
                raise LibcosimError(outcome[1], time=outcome[2])
            return outcome[1], log
    for folder in set(glob.glob(extracted)) - before:  # an aborted libcosim leaves them behind
        shutil.rmtree(folder, ignore_errors=True)
    code = child.exitcode
    how = (f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0 else
           f"ended with status {code}")
    errors = _log_errors(log) or [line for line in log.splitlines() if line.strip()][-1:]
    raise LibcosimError(f"libcosim {how} running {ssp_path}"
                        + (f": {errors[0].strip()}" if errors else " (its log is empty)"))


# -- non-Python hosts ----------------------------------------------------------------------------

def find_libpython() -> Optional[Path]:
    """The shared ``libpython`` of the running interpreter (``None`` for a static build);
    the runtime's own search (:func:`fmus.runtime.find_libpython`)."""
    from fmus.runtime import find_libpython as _find

    return _find()


@dataclass(frozen=True)
class HostEnvironment:
    """The environment a non-Python host process needs to run our pythonfmu FMUs.

    Attributes
    ----------
    variables : dict
        Environment variables to set (``LD_PRELOAD``, ``PYTHONHOME``, ``PYTHONPATH``).
    libpython : Path or None
        The shared libpython to preload.
    python : str
        The interpreter these belong to (``sys.executable``).
    notes : tuple of str
        Why each is needed; printed as comments.
    """

    variables: dict
    libpython: Optional[Path]
    python: str
    notes: tuple = ()

    def apply(self, base: Optional[dict] = None) -> dict:
        """``base`` (default ``os.environ``) with these variables set; ``LD_PRELOAD`` is prepended."""
        env = dict(os.environ if base is None else base)
        for key, value in self.variables.items():
            if key == "LD_PRELOAD" and env.get(key):
                value = f"{value} {env[key]}"
            env[key] = value
        return env

    def as_shell(self) -> str:
        """``export NAME=value`` lines (POSIX shell), with the notes as comments."""
        import shlex

        lines = [f"# environment for a non-Python host running pythonfmu FMUs with {self.python}"]
        lines += [f"# {n}" for n in self.notes]
        lines += [f"export {k}={shlex.quote(v)}" for k, v in self.variables.items()]
        return "\n".join(lines)


def host_environment() -> HostEnvironment:
    """What a C or C++ host on Linux needs to run our FMUs with this installation's Python.

    * ``LD_PRELOAD`` = the shared libpython: pythonfmu's binary calls the Python C API but
      is not linked against libpython (``ldd`` lists only the C/C++ runtime), so ``dlopen``
      of the FMU binary fails with ``undefined symbol: _Py_NoneStruct``; numpy's extension
      modules also expect libpython's symbols in the global namespace. (A host that can
      ``dlopen(libpython, RTLD_NOW | RTLD_GLOBAL)`` before the FMU needs no preload.)
    * ``PYTHONHOME`` = ``sys.base_prefix``: the embedded interpreter derives its prefix from
      the host's executable, finds no Python there and falls back to the first ``python3``
      on ``PATH``. On a machine where that is another installation (e.g. Debian's
      ``/usr/bin/python3`` while libpython is pyenv's) it mixes that one's standard library
      with this libpython and instantiation fails (seen: ``No module named 'math'``).
    * ``PYTHONPATH`` = the site-packages of this environment: a virtual environment is only
      recognised through ``pyvenv.cfg`` next to ``sys.executable``, which a host does not
      have, so without it the interpreter sees only the base installation's site-packages
      (no numpy, or another numpy than the one fmpy runs the FMUs with here).

    Returns
    -------
    HostEnvironment

    Raises
    ------
    CosimError
        If this Python has no shared libpython (a statically linked build cannot host
        pythonfmu FMUs in another process).
    """
    lib = find_libpython()
    if lib is None:
        raise CosimError(f"{sys.executable} has no shared libpython (Py_ENABLE_SHARED="
                         f"{sysconfig.get_config_var('Py_ENABLE_SHARED')}); a non-Python host cannot load "
                         "pythonfmu FMUs with it")
    paths = [p for p in site.getsitepackages() if os.path.isdir(p)]
    numpy_site = str(Path(np.__file__).resolve().parent.parent)
    if numpy_site not in paths:
        paths.insert(0, numpy_site)
    variables = {
        "LD_PRELOAD": str(lib),
        "PYTHONHOME": sys.base_prefix,
        "PYTHONPATH": os.pathsep.join(dict.fromkeys(paths)),
    }
    notes = (
        f"LD_PRELOAD: the shared libpython ({lib.name}); pythonfmu's binary needs its symbols global",
        f"PYTHONHOME: where the standard library of Python {sys.version.split()[0]} is",
        "PYTHONPATH: the site-packages holding numpy and the other packages the FMUs import",
    )
    return HostEnvironment(variables, lib, sys.executable, notes)
