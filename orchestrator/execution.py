"""The execution: options, the life cycle of a run, the two algorithms, the recording.

Life cycle of :func:`simulate` (every slave, in the execution order)::

    plan        check the system, derive or check the order, build the slaves and their
                buffers and links (orchestrator.slaves)
    load        extract and load each FMU, instantiate, apply the start values
    initialise  Gauss-Seidel: per slave enter init, write its inputs, exit init, read;
                Jacobi: all enter init, all read, all write, all exit init, all read
    loop k      t_k = t0 + k h, k = 0 .. N (docs/timing.md):
                  read      every slave's outputs after its last step (k > 0)
                  resolve   Gauss-Seidel: per slave in the order, write its inputs and,
                            if an exposed output depends on them, read again;
                            Jacobi: nothing (the row holds what the others see)
                  record    row k of the results (observer: progress)
                  write     Jacobi: every slave's inputs
                  step      every slave doStep(t_k, h) (not after the last row); an FMU
                            that ends the simulation gives one more row at its last
                            successful time and the run stops there
    close       terminate and free every instance (also after a failure), final values

Time on the communication grid is ``t_k = t0 + k h`` with integer ``k``, never
accumulated. The first row is ``t0``, the last the stop time (or the time an FMU
ended the simulation); no FMU is stepped beyond the stop time.
"""

from __future__ import annotations

import ctypes
import math
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence, Union

import numpy as np

from fmus.errors import is_flag, is_number

from .errors import CosimError, OrderError, StepTimeoutError, UnknownVariableError, suggest
from .model_description import NUMERIC, load_fmu_info
from .ordering import check_order, derive_order
from .results import open_writer
from .slaves import InstancePool, Link, Slave, make_slave, nothing
from .system import SignalTable, System, split_name

__all__ = ["SimulationOptions", "SimulationResult", "simulate", "Observer", "HangHandler", "ALGORITHMS",
           "CloseError", "OptionsError"]

PathLike = Union[str, Path]
#: progress callback ``observer(k, n_steps, t_k)`` called after row ``k`` is recorded
Observer = Callable[[int, int, float], None]
#: ``on_hang(error)``: called from a watchdog thread when an in-process step overran the step
#: timeout and has not returned (the rows so far are on disk); it may end the process
HangHandler = Callable[[StepTimeoutError], None]
ALGORITHMS = ("gauss-seidel", "jacobi")
_CASTS = {"Real": float, "Integer": int, "Boolean": bool, "Enumeration": int}


class CloseError(CosimError):
    """Terminating or freeing an FMU failed after a run that otherwise succeeded."""


class OptionsError(CosimError, ValueError):
    """A run's options that cannot be used (a step, stop time, bound or algorithm)."""


# -- options and results -------------------------------------------------------------------

@dataclass(frozen=True)
class SimulationOptions:
    """Options of a run.

    Attributes
    ----------
    stop_time : float
        Last row's time in s.
    start_time : float
        First row's time ``t0`` in s.
    step : float
        Communication step ``h`` in s; ``stop_time - start_time`` must be a whole number of steps.
    algorithm : str
        ``"gauss-seidel"`` or ``"jacobi"`` (docs/timing.md).
    order : tuple of str, optional
        Gauss-Seidel execution order (derived when ``None``; also the initialisation order).
    check_finite : bool
        Refuse NaN or infinite Real outputs (:class:`NonFiniteOutputError`).
    flush_every : int
        Rows between CSV writes (also written on every failure and at the end).
    fmu_logging : bool
        Instantiate the FMUs with logging on (their messages go into errors).
    record_every : int
        Record every ``record_every``-th row (and always the last): long runs in less memory
        and disk. The simulation itself still steps at ``step``.
    max_rows : int
        The most rows a run may record (default 5 000 000, about 40 MB per column): a run
        asking for more is refused before it starts, naming ``record_every`` and this bound.
    step_timeout : float, optional
        Seconds of wall time a slave's call may take (docs/isolation.md). An isolated FMU
        past it is killed (:class:`~orchestrator.errors.IsolatedFmuError`); an in-process
        FMU's ``fmi2DoStep`` cannot be interrupted: one that returns late raises
        :class:`~orchestrator.errors.StepTimeoutError`, and for one that does not return the
        rows so far are written and ``simulate``'s ``on_hang`` is called. None: no limit.
    """

    stop_time: float
    start_time: float = 0.0
    step: float = 0.05
    algorithm: str = "gauss-seidel"
    order: Optional[tuple] = None
    check_finite: bool = True
    flush_every: int = 200
    fmu_logging: bool = True
    record_every: int = 1
    max_rows: int = 5_000_000
    step_timeout: Optional[float] = None

    def __post_init__(self) -> None:
        for name in ("stop_time", "start_time", "step"):
            value = getattr(self, name)
            if not is_number(value):
                raise OptionsError(f"{name} = {value!r} must be a number of seconds")
        for name in ("flush_every", "record_every", "max_rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise OptionsError(f"{name} = {value!r} must be a whole number >= 1")
        for name in ("check_finite", "fmu_logging"):  # "no" is a true value: not taken for a flag
            value = getattr(self, name)
            if not is_flag(value):
                raise OptionsError(f"{name} = {value!r} must be True or False")
        if isinstance(self.order, (str, bytes)):  # "plant" would be read letter by letter
            raise OptionsError(f"order = {self.order!r} must be a sequence of component names, e.g. "
                               "('estimator', 'controller', 'plant')")
        if self.step_timeout is not None and (isinstance(self.step_timeout, bool)
                                              or not isinstance(self.step_timeout, (int, float))):
            raise OptionsError(f"step_timeout = {self.step_timeout!r} must be a number of seconds")
        if self.algorithm not in ALGORITHMS:
            raise OptionsError(f"algorithm {self.algorithm!r}: choose one of {', '.join(ALGORITHMS)}")
        if not (self.step > 0 and math.isfinite(self.step)):
            raise OptionsError(f"step {self.step!r} must be a positive, finite number of seconds")
        if not (math.isfinite(self.start_time) and math.isfinite(self.stop_time)):
            raise OptionsError(f"start_time {self.start_time!r} and stop_time {self.stop_time!r} must be finite")
        if not self.stop_time > self.start_time:
            raise OptionsError(f"stop_time {self.stop_time!r} must be after start_time {self.start_time!r}")
        steps = (self.stop_time - self.start_time) / self.step
        if not steps < 2**53:
            raise OptionsError(f"({self.stop_time!r} - {self.start_time!r}) / {self.step!r} s is more steps than a "
                               "run can count; choose a shorter run or a longer step")
        n = self.n_steps
        if abs(self.start_time + n * self.step - self.stop_time) > 1e-9 * max(1.0, abs(self.stop_time)):
            raise OptionsError(f"stop_time - start_time = {self.stop_time - self.start_time!r} s is not a whole "
                               f"number of steps of {self.step!r} s")
        rows = n // self.record_every + 2
        if rows > self.max_rows:
            raise OptionsError(f"the run would record {rows} rows ({n} steps of {self.step!r} s), more than "
                               f"max_rows = {self.max_rows}; record fewer (record_every, --record-every N) or raise "
                               "max_rows (--max-rows)")
        if self.order is not None:
            object.__setattr__(self, "order", tuple(self.order))
        if self.step_timeout is not None and not (self.step_timeout > 0 and math.isfinite(self.step_timeout)):
            raise OptionsError(f"step_timeout {self.step_timeout!r} must be a positive number of seconds")

    @property
    def n_steps(self) -> int:
        """Number of communication steps ``N``; the run has ``N + 1`` rows."""
        return int(round((self.stop_time - self.start_time) / self.step))

    def time(self, k: int) -> float:
        """Grid time ``t0 + k h``."""
        return self.start_time + k * self.step


@dataclass
class SimulationResult:
    """What a run returns.

    Attributes
    ----------
    data : numpy structured array
        One field per column: ``time`` then ``component.variable`` (String outputs as
        Python strings, the others as floats); no rows when ``simulate`` was called with
        ``keep_rows=False`` (they are in the results file).
    units : dict
        Column -> unit (``""`` where the FMU declares none).
    algorithm : str
    order : list of str
        Execution order used (Gauss-Seidel; initialisation order under Jacobi).
    options : SimulationOptions
    csv_path : Path or None
    final : dict
        ``component.variable`` -> value of every Real, Integer and Boolean output of every
        component at the end (read once after the last row, recorded or not): the
        counters and flags a caller wants once rather than as a column.
    terminated_by : str or None
        The component that ended the simulation before the stop time (``fmi2Discard``
        with ``fmi2Terminated``), else None.
    end_time : float
        Time of the last row.
    rows : int
        Rows recorded (those in ``data``, unless the run was asked not to keep them).
    """

    data: np.ndarray
    units: dict
    algorithm: str
    order: list
    options: SimulationOptions
    csv_path: Optional[Path]
    final: dict = field(default_factory=dict)
    terminated_by: Optional[str] = None
    end_time: float = float("nan")
    rows: int = 0

    @property
    def columns(self) -> list[str]:
        return list(self.data.dtype.names)

    @property
    def time(self) -> np.ndarray:
        return self.data["time"]

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.data.dtype.names:
            raise UnknownVariableError(f"the result has no column {name!r}" + suggest(name, self.data.dtype.names),
                                       variable=name)
        return self.data[name]

    def as_dict(self) -> dict[str, np.ndarray]:
        """Columns as a dict of 1-D arrays (copies)."""
        return {name: np.array(self.data[name]) for name in self.data.dtype.names}

    def to_dataframe(self):
        """The rows as a pandas DataFrame indexed by ``time`` (s), one column per ``component.variable``."""
        import pandas as pd

        return pd.DataFrame(self.as_dict()).set_index("time")


# -- the recording --------------------------------------------------------------------------

class _Recorder:
    """Fills the rows from the slaves' buffers and writes the results file as the run goes.

    Rows are kept in chunks of :attr:`CHUNK` rows (numeric columns in float arrays,
    String columns, which come after the numeric ones in the file, in lists); nothing is
    allocated for the whole run up front. Every ``flush_every`` rows (and at the end) the
    new rows go to the results file and to each sink (``sink.add(columns)``, a mapping of
    the columns of those rows); with ``keep_rows`` false the chunks already given are
    dropped, so memory does not grow with the run.
    """

    CHUNK = 4096

    def __init__(self, t0: float, h: float, numeric: list, strings: list,
                 csv_path: Optional[Path], flush_every: int, sinks: Sequence = (), keep_rows: bool = True,
                 writer_process: bool = False) -> None:
        self.t0, self.h = t0, h
        self.numeric_columns = ["time"] + [name for name, *_ in numeric]
        self.string_columns = [name for name, *_ in strings]
        self.width = len(self.numeric_columns)
        self.chunks: list[np.ndarray] = []
        self.chunk_base = 0  # chunks dropped from the front (keep_rows false)
        self.texts: list = []
        self.rows_done = 0
        self.rows_flushed = 0
        self.flush_every = flush_every
        self.writer = (open_writer(csv_path, self.numeric_columns + self.string_columns, len(self.string_columns),
                                   writer_process) if csv_path is not None else None)
        self.sinks = list(sinks)
        self.keep_rows = keep_rows
        self.streaming = self.writer is not None or bool(self.sinks) or not keep_rows
        self._copies, self._gathers = self._make_plans(numeric)
        self._chunk_view = None  # the last chunk as a flat memoryview (rows are filled through it)
        self._strings = [(values, index) for _, values, index in strings]
        self._lock = threading.Lock()  # a watchdog may flush while the loop hangs in a step

    def _make_plans(self, numeric: list) -> tuple[list, list]:
        """``(copies, gathers)``: contiguous runs of columns ``[a, b)`` from a run of a double buffer, as
        ``(a, b, view of the run)`` (a byte copy per row); the others (index arrays, or int buffers
        converted to float) as ``(array, columns, indices)`` for numpy."""
        groups: dict[int, tuple] = {}
        for j, (_, values, index) in enumerate(numeric, start=1):
            groups.setdefault(id(values), (values, []))[1].append((j, index))
        copies, gathers = [], []
        for values, pairs in groups.values():
            cols = np.array([p[0] for p in pairs])
            idxs = np.array([p[1] for p in pairs])
            if np.all(np.diff(cols) == 1) and np.all(np.diff(idxs) == 1) and values._type_ is ctypes.c_double:
                a, c = int(cols[0]), int(idxs[0])
                view = memoryview(values).cast("B").cast("d")
                copies.append((a, a + len(pairs), view[c:c + len(pairs)]))
            else:
                gathers.append((np.ctypeslib.as_array(values), cols, idxs))
        return copies, gathers

    def record(self, k: int, t: Optional[float] = None) -> None:
        """The next row, from the buffers, at grid time ``t0 + k h`` (or ``t``: the row of a terminated run)."""
        i = self.rows_done % self.CHUNK
        if i == 0:
            self.chunks.append(np.empty((self.CHUNK, self.width)))
            self._chunk_view = memoryview(self.chunks[-1]).cast("B").cast("d")
        view, at = self._chunk_view, i * self.width
        view[at] = self.t0 + k * self.h if t is None else t
        for a, b, src in self._copies:
            view[at + a:at + b] = src
        if self._gathers:
            row = self.chunks[-1][i]
            for arr, cs, ix in self._gathers:
                row[cs] = arr[ix]
        if self._strings:
            self.texts.append([values[i] for values, i in self._strings])
        self.rows_done += 1
        if self.streaming and self.rows_done - self.rows_flushed >= self.flush_every:
            self.flush()

    def _rows(self, a: int, b: int) -> np.ndarray:
        """Rows ``a`` to ``b - 1`` as one array (rows still kept)."""
        parts = []
        while a < b:
            c, i = divmod(a, self.CHUNK)
            n = min(self.CHUNK - i, b - a)
            parts.append(self.chunks[c - self.chunk_base][i:i + n])
            a += n
        return np.concatenate(parts) if len(parts) > 1 else (parts[0] if parts else np.empty((0, self.width)))

    def flush(self) -> None:
        """The rows not given yet: to the results file, then to every sink."""
        with self._lock:
            a, b = self.rows_flushed, self.rows_done
            if b == a:
                return
            rows = self._rows(a, b)
            texts = self.texts[a - self.chunk_base * self.CHUNK:b - self.chunk_base * self.CHUNK] \
                if self._strings else None
            if self.writer is not None:
                self.writer.write_rows(rows, texts)
            if self.sinks:
                columns = {name: rows[:, j] for j, name in enumerate(self.numeric_columns)}
                for j, name in enumerate(self.string_columns):
                    columns[name] = np.array([row[j] for row in texts], dtype=object)
                for sink in self.sinks:
                    sink.add(columns)
            self.rows_flushed = b
            if not self.keep_rows:
                while self.chunks and (self.chunk_base + 1) * self.CHUNK <= b:
                    self.chunks.pop(0)
                    if self._strings:
                        del self.texts[:self.CHUNK]
                    self.chunk_base += 1

    def close(self) -> None:
        if self.streaming:
            self.flush()
        if self.writer is not None:
            self.writer.close()

    def result_array(self) -> np.ndarray:
        """The rows kept, as a structured array (none with ``keep_rows`` false: they were streamed)."""
        n = self.rows_done if self.keep_rows else 0
        rows = self._rows(0, n)
        dtype = [(c, "f8") for c in self.numeric_columns] + [(c, "O") for c in self.string_columns]
        data = np.empty(n, dtype=dtype)
        for j, c in enumerate(self.numeric_columns):
            data[c] = rows[:, j]
        for j, c in enumerate(self.string_columns):
            data[c] = [row[j] for row in self.texts[:n]]
        return data


# -- the in-process step timeout -------------------------------------------------------------

class _StepWatch:
    """Watches the in-process steps against the step timeout from a daemon thread.

    The loop arms it before each watched ``fmi2DoStep`` and disarms it after; a step still
    armed past the timeout makes the thread call ``on_hang`` once with a
    :class:`StepTimeoutError` (the main thread is inside C and cannot be interrupted).
    A step that returns late raises the same error in the loop.
    """

    def __init__(self, timeout: float, on_hang: Callable[[StepTimeoutError], None]) -> None:
        self.timeout = timeout
        self.on_hang = on_hang
        self._armed: Optional[tuple] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True, name="step-watch")
        self._thread.start()

    def arm(self, name: str, t: float) -> None:
        self._armed = (name, t, _time.monotonic())

    def disarm(self) -> float:
        """End the watch of the current step; its duration in s."""
        start = self._armed[2]
        self._armed = None
        return _time.monotonic() - start

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def error(self, name: str, t: float, elapsed: Optional[float]) -> StepTimeoutError:
        if elapsed is None:
            text = (f"component {name!r}: fmi2DoStep did not return within the step timeout of {self.timeout:g} s "
                    f"at t = {t:.6g} s (an FMU in the master's process cannot be interrupted; isolate it to have "
                    "it killed)")
        else:
            text = (f"component {name!r}: fmi2DoStep took {elapsed:.3g} s at t = {t:.6g} s, more than the step "
                    f"timeout of {self.timeout:g} s")
        return StepTimeoutError(text, component=name, time=t, elapsed_s=math.nan if elapsed is None else elapsed)

    def _watch(self) -> None:
        period = max(0.001, min(0.1, self.timeout / 10))
        fired = None
        while not self._stop.wait(period):
            armed = self._armed
            if armed is None or armed is fired:
                continue
            name, t, start = armed
            if _time.monotonic() - start > self.timeout:
                fired = armed
                try:
                    self.on_hang(self.error(name, t, None))
                except Exception:  # a handler's failure must not kill the watch silently into the loop
                    pass


def _watched_step(slave: Slave, watch: _StepWatch):
    """``slave.step`` armed against the watch; raises :class:`StepTimeoutError` after a late return."""
    step, name, timeout = slave.step, slave.name, watch.timeout

    def watched(t: float, h: float) -> Optional[float]:
        watch.arm(name, t)
        try:
            last = step(t, h)
        finally:
            elapsed = watch.disarm()
        if elapsed > timeout:
            raise watch.error(name, t, elapsed)
        return last
    return watched


# -- the run --------------------------------------------------------------------------------

class _Run:
    """One run: the plan (slaves, buffers, links), then the life cycle of the module docstring."""

    def __init__(self, system: System, options: SimulationOptions, outputs: list[str],
                 csv_path: Optional[Path], pool: Optional[InstancePool],
                 on_hang: Optional[HangHandler] = None, sinks: Sequence = (), keep_rows: bool = True,
                 writer_process: bool = False) -> None:
        self.system = system
        self.options = options
        self.outputs = outputs
        self.csv_path = csv_path
        self.sinks, self.keep_rows, self.writer_process = list(sinks), keep_rows, writer_process
        self.pool = pool
        self.on_hang = on_hang
        self.slaves: dict[str, Slave] = {}
        self.watch: Optional[_StepWatch] = None

    def plan(self) -> None:
        system, options = self.system, self.options
        system.check()
        if options.order:
            self.order = check_order(system, options.order)
        elif options.algorithm == "gauss-seidel":
            self.order = derive_order(system)
        else:
            try:
                self.order = derive_order(system)
            except OrderError:
                self.order = list(system.components)
        infos = {n: system.info(n) for n in self.order}
        # exposed outputs per slave: recorded first (in column order), then connected
        exposed: dict[str, list] = {n: [] for n in self.order}
        inputs: dict[str, list] = {n: [] for n in self.order}
        recorded = [split_name(item) for item in self.outputs]
        for c, v in recorded:
            var = infos[c].variables[v]
            if var not in exposed[c]:
                exposed[c].append(var)
        for conn in system.connections:
            sv = infos[conn.start_component].variables[conn.start_variable]
            if sv not in exposed[conn.start_component]:
                exposed[conn.start_component].append(sv)
            inputs[conn.end_component].append(infos[conn.end_component].variables[conn.end_variable])
        for name in self.order:
            slave = make_slave(system.components[name], infos[name], self.pool, options.step_timeout)
            slave.bind(exposed[name], inputs[name])
            self.slaves[name] = slave
        for conn in system.connections:
            src, dst = self.slaves[conn.start_component], self.slaves[conn.end_component]
            sv = infos[conn.start_component].variables[conn.start_variable]
            ev = infos[conn.end_component].variables[conn.end_variable]
            s_values, si = src.location(sv)
            d_values, di = dst.input_location(ev)
            if sv.type == "String":
                kind = "string"
            elif ev.type == "Boolean" and sv.buffer_type == "Integer":
                kind = "bool"
            elif type(d_values)._type_ is type(s_values)._type_:
                kind = "copy"
            else:
                kind = "convert"
            dst.add_link(Link(d_values, di, s_values, si, kind))
        # the columns: numeric ones (time first), then the String ones
        self.numeric, self.strings, self.units = [], [], {"time": "s"}
        for c, v in recorded:
            var = infos[c].variables[v]
            values, index = self.slaves[c].location(var)
            (self.strings if var.type == "String" else self.numeric).append((f"{c}.{v}", values, index))
            self.units[f"{c}.{v}"] = var.unit or ""
        # under Gauss-Seidel a feedthrough slave is read after its step only if some reader
        # comes no later than it in the order (a backward connection sees the values it had
        # before its inputs of t_k were set); the others are read again after their write
        pos = {n: i for i, n in enumerate(self.order)}
        self.read_after_step = []
        for name in self.order:
            slave = self.slaves[name]
            backward = any(conn.start_component == name and pos[conn.end_component] <= pos[name]
                           for conn in system.connections)
            if options.algorithm == "jacobi" or not slave.feedthrough or backward:
                self.read_after_step.append(slave)

    def run(self, observer: Optional[Observer]) -> SimulationResult:
        opts = self.options
        t0, h, n_steps = opts.start_time, opts.step, opts.n_steps
        recorder = _Recorder(t0, h, self.numeric, self.strings, self.csv_path, opts.flush_every, self.sinks,
                             self.keep_rows, self.writer_process)
        self.recorder = recorder
        self.terminated_by, self.end_time, self.final = None, t0, {}
        close_errors = []
        order = [self.slaves[n] for n in self.order]
        if opts.step_timeout is not None and any(s.watched for s in order):
            self.watch = _StepWatch(opts.step_timeout, self._hung)
        try:
            try:
                for s in order:
                    s.load()
                for s in order:
                    s.instantiate(opts.fmu_logging)
                for s in order:
                    s.apply_parameters(t0)
                for s in order:
                    s.prepare(opts.check_finite, h)
                self._initialise(order, t0)
                self._loop(order, t0, h, n_steps, observer)
                self.final = {f"{s.name}.{k}": v for s in order for k, v in s.final_values(self.end_time).items()}
            finally:
                if self.watch is not None:
                    self.watch.stop()
                recorder.close()
        finally:
            for slave in self.slaves.values():
                try:
                    slave.close()
                except Exception as exc:  # keep freeing the others; reported below
                    close_errors.append(f"component {slave.name!r}: closing failed: {exc}")
        if close_errors:
            raise CloseError("; ".join(close_errors))
        return SimulationResult(recorder.result_array(), dict(self.units), opts.algorithm, list(self.order), opts,
                                self.csv_path, self.final, self.terminated_by, self.end_time, recorder.rows_done)

    def _hung(self, error: StepTimeoutError) -> None:
        """From the watchdog: an in-process step has not returned; the rows so far to disk, then on_hang."""
        if self.recorder.writer is not None:
            self.recorder.flush()
        if self.on_hang is not None:
            self.on_hang(error)

    def _initialise(self, order: list, t0: float) -> None:
        if self.options.algorithm == "jacobi":
            # every FMU starts from the others' initialisation-mode outputs, as libcosim's
            # fixed-step algorithm does: the order plays no part
            for s in order:
                s.enter_init(t0)
            for s in order:
                s.read(t0)
            for s in order:
                s.write(t0)
            for s in order:
                s.exit_init(t0)
            for s in order:
                s.read(t0)
        else:
            # in the execution order: each FMU starts from the newest outputs of those before it
            for s in order:
                s.enter_init(t0)
                s.write(t0)
                s.exit_init(t0)
                s.read(t0)

    def _loop(self, order: list, t0: float, h: float, n_steps: int, observer: Optional[Observer]) -> None:
        record = self.recorder.record
        every = self.options.record_every
        jacobi = self.options.algorithm == "jacobi"
        after_step = [s.read for s in self.read_after_step if s.read is not nothing]
        resolve = [(s.write, s.read if s.feedthrough else None) for s in order
                   if s.write is not nothing or s.feedthrough]
        writes = [s.write for s in order if s.write is not nothing]
        watch = self.watch
        steps = [_watched_step(s, watch) if watch is not None and s.watched else s.step for s in order]
        for k in range(n_steps + 1):
            t = t0 + k * h
            if k:
                for read in after_step:
                    read(t)
            if jacobi:
                if k % every == 0 or k == n_steps:
                    record(k)
            else:
                for write, read in resolve:
                    write(t)
                    if read is not None:
                        read(t)
                if k % every == 0 or k == n_steps:
                    record(k)
            self.end_time = t
            if observer is not None:
                observer(k, n_steps, t)
            if k == n_steps:
                break
            if jacobi:
                for write in writes:
                    write(t)
            ended = None
            for s, step in zip(order, steps):
                last = step(t, h)
                if last is not None and ended is None:
                    ended = (s.name, last)
            if ended is not None:
                # an FMU ended the simulation: one more row, at its last successful time
                self.terminated_by, t_end = ended
                for s in order:
                    s.read(t_end)
                record(k + 1, t_end)  # always recorded
                self.end_time = t_end
                return


def simulate(system: System, options: SimulationOptions, outputs: Optional[Iterable[str]] = None,
             observer: Optional[Observer] = None, csv_path: Optional[PathLike] = None,
             pool: Optional[InstancePool] = None, on_hang: Optional[HangHandler] = None,
             sinks: Sequence = (), keep_rows: bool = True, writer_process: bool = False) -> SimulationResult:
    """Run a system at a fixed communication step.

    Parameters
    ----------
    system : System
        Components and connections.
    options : SimulationOptions
        Stop time, step, algorithm, order, ...
    outputs : iterable of str, optional
        Columns as ``"component.variable"`` or ``"component.*"`` (every output of it);
        default every output of every component.
    observer : callable, optional
        ``observer(k, n_steps, t_k)`` after row ``k`` is recorded (progress).
    csv_path : path, optional
        Results file written as the run goes (``time`` first, then ``component.variable``,
        String columns last): Parquet for a ``.parquet`` suffix, else CSV
        (:mod:`orchestrator.results`); the rows done so far are on disk when a run fails.
    pool : InstancePool, optional
        Reuse instances kept from earlier runs (``fmi2Reset``) and keep this run's.
    on_hang : callable, optional
        ``on_hang(error)`` with a :class:`StepTimeoutError`, called from a watchdog thread
        when an in-process FMU's ``fmi2DoStep`` has run past ``options.step_timeout``
        without returning, after the rows so far are written to ``csv_path``. It cannot
        make the step return: a command line ends the process there (docs/isolation.md).
        If the step returns after all, the run raises the :class:`StepTimeoutError`.
    sinks : sequence, optional
        Objects given the rows as the run goes: ``sink.add(columns)`` with a mapping of
        ``time`` and every column over the rows recorded since the last call (every
        ``options.flush_every`` rows, and at the end or on failure), in order: a summary
        or plot data computed in bounded memory (:class:`~orchestrator.summary.LoopSummary`,
        :class:`~orchestrator.plots.PlotData`).
    keep_rows : bool
        Keep the rows in memory for the result's ``data``. False: the rows are only written
        and given to the sinks, memory does not grow with the run, and ``data`` is empty
        (``rows`` still counts them).
    writer_process : bool
        Format the CSV text in a process of its own (:class:`~orchestrator.results.CsvWriter`
        with ``process=True``): the same file, the ``repr`` of every value off the
        simulation's own core. Ignored for Parquet and for systems with String outputs.

    Returns
    -------
    SimulationResult
        Its ``terminated_by`` names the FMU that ended the run early, if one did.

    Raises
    ------
    CosimError
        A subclass naming component, variable and time: :class:`FmuLoadError`,
        :class:`UnknownVariableError`, :class:`ConnectionError_`, :class:`OrderError`,
        :class:`StepError` (:class:`StepTimeoutError`, :class:`IsolatedFmuError`),
        :class:`NonFiniteOutputError`, :class:`CloseError`. Every FMU instance is
        terminated and freed first (an isolated one's process ended).
    """
    if not isinstance(options, SimulationOptions):
        raise TypeError("options must be a SimulationOptions")
    if not isinstance(system, System):
        raise TypeError(f"simulate needs a System, not {type(system).__name__}: build one with System() and "
                        "add_component, or orchestrator.ssp.read_ssp(path).system for an SSP file")
    if isinstance(outputs, str):  # "plant.phi" would be read letter by letter
        outputs = [outputs]
    if csv_path is not None and Path(csv_path).is_dir():
        raise CosimError(f"csv_path {csv_path} is a folder; give the results file to write")
    if not system.components:
        raise CosimError("the system has no components")
    names = system.expand_outputs(outputs)
    run = _Run(system, options, names, Path(csv_path) if csv_path is not None else None, pool, on_hang, sinks,
               keep_rows, writer_process)
    run.plan()
    return run.run(observer)
