"""Slaves: what the execution steps. One protocol, two kinds (an FMU instance, a signal table).

Every slave goes through the same life cycle, in this order (docs/timing.md says what
the values mean at each point):

========================  ==========================================================
``load()``                extract and load the FMU (or take an instance from a pool)
``instantiate(logging)``  ``fmi2Instantiate`` (or ``fmi2Reset`` of a pooled one)
``apply_parameters(t0)``  the start values of the component
``bind(outputs, inputs)`` the buffers of the exposed outputs and the connected inputs
``enter_init(t0)``        ``fmi2SetupExperiment``, ``fmi2EnterInitializationMode``
``write(t)``              copy the links into the input buffers and set them
``exit_init(t0)``         ``fmi2ExitInitializationMode``
``read(t)``               get the exposed outputs into their buffers
``step(t, h)``            ``fmi2DoStep``; returns None, or the last successful time if
                          the FMU ended the simulation (``fmi2Discard`` + terminated)
``final_values(t)``       every numeric output once, after the run
``close()``               terminate and free (or give back to the pool), delete files
========================  ==========================================================

A slave is built completely by its constructor and :meth:`Slave.bind`; nothing outside
sets its attributes. Failures raise :class:`~orchestrator.errors.StepError` naming the
component, the call and the time, with the FMU's own messages.
"""

from __future__ import annotations

import bisect
import ctypes
import math
from collections import deque
from typing import Optional

import numpy as np

from .archives import remove_folder, temporary_folder
from .binding import CTYPES, FMI2_DISCARD, FMI2_PENDING, FMI2_WARNING, STATUS_NAMES, FmiInstance
from .errors import FmuLoadError, NonFiniteOutputError, StepError
from .model_description import NUMERIC, FmuInfo, Variable
from .system import Component, SignalTable

__all__ = ["Buffer", "Slave", "FmuSlave", "TableSlave", "InstancePool", "Link", "make_slave", "nothing"]


class Buffer:
    """Value references and values of one numeric type, preallocated for raw fmi2Get*/fmi2Set* calls."""

    __slots__ = ("names", "vrs", "values", "n")

    def __init__(self, type_: str, variables: list[Variable]) -> None:
        self.names = [v.name for v in variables]
        self.n = len(variables)
        self.vrs = (ctypes.c_uint * self.n)(*[v.vr for v in variables])
        self.values = (CTYPES[type_] * self.n)()


class Link:
    """One connection as buffers: ``dst.values[di] <- src.values[si]`` (``kind`` says how).

    ``kind`` is ``"copy"`` (same C type), ``"convert"`` (int -> double), ``"bool"``
    (Integer -> Boolean as ``!= 0``) or ``"string"`` (String -> String, through lists).
    """

    __slots__ = ("dst", "di", "src", "si", "kind")

    def __init__(self, dst, di: int, src, si: int, kind: str) -> None:
        self.dst, self.di, self.src, self.si, self.kind = dst, di, src, si, kind


class InstancePool:
    """FMU instances kept alive between runs and reused with ``fmi2Reset`` (campaigns); only this
    project's FMUs, whose reset is tested (another tool's are instantiated afresh every run).

    Pass one to :func:`~orchestrator.execution.simulate`: each slave takes an idle instance
    of the same FMU file and instance name if the pool has one (``fmi2Reset`` instead of
    extracting, loading and instantiating again) and, after a run that succeeded, is
    terminated and given back instead of freed. After a failed run the instances are freed
    as usual. Not thread-safe: use one pool per thread or worker process.

    Attributes
    ----------
    loads, resets : int
        How many instances were created and how many reused.
    """

    def __init__(self) -> None:
        self._idle: dict[tuple, deque] = {}
        self.loads = 0
        self.resets = 0

    @staticmethod
    def key(name: str, info: FmuInfo) -> tuple:
        st = info.path.stat()
        return (name, str(info.path), st.st_mtime_ns, info.guid)

    def take(self, key: tuple) -> Optional[FmiInstance]:
        """An idle instance for ``key``, or None."""
        idle = self._idle.get(key)
        return idle.popleft() if idle else None

    def give(self, key: tuple, instance: FmiInstance) -> None:
        """Keep a terminated instance for a later run."""
        self._idle.setdefault(key, deque()).append(instance)

    def close(self) -> None:
        """Free every idle instance and delete its files."""
        for idle in self._idle.values():
            while idle:
                instance = idle.popleft()
                try:
                    instance.free_only()
                finally:
                    remove_folder(instance.unzipdir)
        self._idle.clear()


class Slave:
    """The protocol every slave implements (see the module docstring); also the shared buffer logic.

    Attributes
    ----------
    name : str
    info : FmuInfo
    outputs, inputs : dict
        Numeric type -> :class:`Buffer` of the exposed outputs / connected inputs.
    string_outputs, string_inputs : list of Variable
        String variables exposed / connected (read and set through lists).
    feedthrough : bool
        Some exposed output depends on a connected input: read again after a write.
    watched : bool
        Its steps run in the master's process and cannot be interrupted: the execution
        watches them against ``step_timeout`` (an isolated slave bounds its own calls).
    """

    watched = False

    def __init__(self, comp: Component, info: FmuInfo) -> None:
        self.comp = comp
        self.name = comp.name
        self.info = info
        self.outputs: dict[str, Buffer] = {}
        self.inputs: dict[str, Buffer] = {}
        self.string_outputs: list[Variable] = []
        self.string_inputs: list[Variable] = []
        self.string_values: list = []       # current String outputs
        self.string_in_values: list = []    # String inputs to set
        self.links: list[Link] = []
        self.feedthrough = False
        self.failed_status = 0

    # -- building (called once, by the execution's plan) ------------------------------------
    def bind(self, outputs: list[Variable], inputs: list[Variable]) -> None:
        """Allocate the buffers of the exposed outputs and the connected inputs (in that order per type)."""
        by_type: dict[str, list] = {t: [] for t in NUMERIC}
        for v in outputs:
            if v.type == "String":
                self.string_outputs.append(v)
            else:
                by_type[v.buffer_type].append(v)
        self.outputs = {t: Buffer(t, vs) for t, vs in by_type.items() if vs}
        self.string_values = [""] * len(self.string_outputs)
        by_type = {t: [] for t in NUMERIC}
        for v in inputs:
            if v.type == "String":
                self.string_inputs.append(v)
            else:
                by_type[v.buffer_type].append(v)
        self.inputs = {t: Buffer(t, vs) for t, vs in by_type.items() if vs}
        self.string_in_values = [""] * len(self.string_inputs)
        connected = {v.name for v in inputs}
        self.feedthrough = False
        if connected:
            for v in outputs:
                deps = self.info.inputs_of(v.name)
                if deps is None or connected.intersection(deps):
                    self.feedthrough = True
                    break

    def location(self, v: Variable) -> tuple:
        """Where an exposed output's value lives: ``(values, index)`` (a list for a String)."""
        if v.type == "String":
            return self.string_values, [s.name for s in self.string_outputs].index(v.name)
        buf = self.outputs[v.buffer_type]
        return buf.values, buf.names.index(v.name)

    def input_location(self, v: Variable) -> tuple:
        if v.type == "String":
            return self.string_in_values, [s.name for s in self.string_inputs].index(v.name)
        buf = self.inputs[v.buffer_type]
        return buf.values, buf.names.index(v.name)

    def add_link(self, link: Link) -> None:
        self.links.append(link)

    def prepare(self, check_finite: bool, step: float) -> None:
        """Build :meth:`read` and :meth:`write` for the buffers and links as bound (after :meth:`bind`)."""
        self.read = self._make_reader(check_finite and not self.comp.nonfinite_ok, step)
        self.write = self._make_writer()

    # -- the protocol (overridden) -----------------------------------------------------------
    def load(self) -> None:
        raise NotImplementedError

    def instantiate(self, logging_on: bool) -> None:
        raise NotImplementedError

    def apply_parameters(self, t0: float) -> None:
        raise NotImplementedError

    def enter_init(self, t0: float) -> None:
        raise NotImplementedError

    def exit_init(self, t0: float) -> None:
        raise NotImplementedError

    def step(self, t: float, h: float) -> Optional[float]:
        raise NotImplementedError

    def final_values(self, t: float) -> dict:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None) -> StepError:
        raise NotImplementedError

    # the raw calls of reading and writing (an FMU's; a table has none)
    def _get_calls(self) -> tuple:
        return ()

    def _set_calls(self) -> tuple:
        return ()

    def _get_strings(self, t: float) -> None:
        pass

    def _set_strings(self, t: float) -> None:
        pass

    # -- reading and writing -----------------------------------------------------------------
    def _make_reader(self, check: bool, step: float):
        """``read(t)``: every exposed output with one raw call per type, then the finiteness check."""
        calls = self._get_calls()
        real = self.outputs.get("Real")
        real_np = np.ctypeslib.as_array(real.values) if real is not None else None
        # the finiteness check: one sum per step (a NaN or an infinity makes it non-finite);
        # summing a memoryview of the buffer is cheaper than a numpy reduction
        real_mv = memoryview(real.values).cast("B").cast("d") if real is not None else None
        isfinite = math.isfinite
        name = self.name
        checked = check and real is not None
        strings = bool(self.string_outputs)
        get_strings = self._get_strings

        def nonfinite(t: float):
            bad = np.flatnonzero(~np.isfinite(real_np))
            if not len(bad):
                return  # all finite: the sum overflowed
            bad = int(bad[0])
            var = real.names[bad]
            raise NonFiniteOutputError(f"component {name!r}: output {var} is {float(real_np[bad])!r} at t = {t:.6g} s",
                                       component=name, variable=var, time=t)

        if not calls and not strings and not checked:
            return nothing  # a signal table that may show NaN: its values are in place after its step
        if len(calls) == 1 and not strings:
            f, c, vrs, n, values, typ = calls[0]

            def read(t: float) -> None:
                status = f(c, vrs, n, values)
                if status > 1:
                    raise self.fail(f"fmi2Get{typ}", status, t)
                if checked and not isfinite(sum(real_mv)):
                    nonfinite(t)
            return read

        def read(t: float) -> None:
            for f, c, vrs, n, values, typ in calls:
                status = f(c, vrs, n, values)
                if status > 1:
                    raise self.fail(f"fmi2Get{typ}", status, t)
            if strings:
                get_strings(t)
            if checked and not isfinite(sum(real_mv)):
                nonfinite(t)
        return read

    def _make_writer(self):
        """``write(t)``: copy the links into the input buffers and set them with raw calls."""
        # links between buffers of the same C type in runs of consecutive indices are copied
        # as one block each (a memoryview slice assignment: a copy of the bytes without a ctypes
        # call); the others value by value
        blocks, singles, strings = [], [], []
        run = None
        for link in self.links:
            if link.kind == "string":
                strings.append((link.dst, link.di, link.src, link.si))
                continue
            if link.kind != "copy":
                singles.append((link.dst, link.di, link.src, link.si, link.kind == "bool"))
                continue
            dst, di, src, si = link.dst, link.di, link.src, link.si
            if run is not None and run[0] is dst and run[2] is src and di == run[1] + run[4] and si == run[3] + run[4]:
                run[4] += 1
                continue
            run = [dst, di, src, si, 1]
            blocks.append(run)
        moves = tuple((_typed_view(dst), slice(di, di + n), _typed_view(src)[si:si + n])
                      for dst, di, src, si, n in blocks)
        singles = tuple(singles)
        strings = tuple(strings)
        calls = self._set_calls()
        set_strings = self._set_strings

        if not moves and not singles and not strings and not calls:
            return nothing  # no inputs (a signal table)
        if len(calls) == 1 and not singles and not strings:
            f, c, vrs, n, values, typ = calls[0]

            def write(t: float) -> None:
                for dst, where, src in moves:
                    dst[where] = src
                status = f(c, vrs, n, values)
                if status > 1:
                    raise self.fail(f"fmi2Set{typ}", status, t)
            return write

        def write(t: float) -> None:
            for dst, where, src in moves:
                dst[where] = src
            for dst, di, src, si, to_bool in singles:
                dst[di] = (1 if src[si] else 0) if to_bool else src[si]
            for f, c, vrs, n, values, typ in calls:
                status = f(c, vrs, n, values)
                if status > 1:
                    raise self.fail(f"fmi2Set{typ}", status, t)
            if strings:
                for dst, di, src, si in strings:
                    dst[di] = src[si]
                set_strings(t)
        return write


def nothing(t: float) -> None:
    """The read or write of a slave that has nothing to read or write (the loop need not call it)."""


def _typed_view(values) -> memoryview:
    """A memoryview of a ctypes array of doubles or ints with that element format (its slices copy bytes)."""
    return memoryview(values).cast("B").cast(_FORMATS[values._type_])


_FORMATS = {ctypes.c_double: "d", ctypes.c_int: "i"}


class FmuSlave(Slave):
    """One FMU instance, called through :class:`~orchestrator.binding.FmiInstance`."""

    watched = True

    def __init__(self, comp: Component, info: FmuInfo, pool: Optional[InstancePool] = None) -> None:
        super().__init__(comp, info)
        self.pool = pool
        self.instance: Optional[FmiInstance] = None
        self.instantiated = False
        self.reused = False
        self.c = None

    @property
    def log(self) -> deque:
        return self.instance.log if self.instance is not None else deque()

    # -- life cycle ----------------------------------------------------------------------------
    def load(self) -> None:
        if self.pool is not None:
            instance = self.pool.take(InstancePool.key(self.name, self.info))
            if instance is not None:
                self.instance, self.reused = instance, True
                return
            self.pool.loads += 1
        unzipdir = temporary_folder(f"cosim_{self.name}_")
        try:
            self.instance = FmiInstance.load(self.info.path, unzipdir, self.info.guid, self.info.model_identifier,
                                             self.name)
        except Exception as exc:
            remove_folder(unzipdir)
            raise FmuLoadError(f"component {self.name!r}: cannot load {self.info.path}: {exc}",
                               component=self.name) from exc

    def instantiate(self, logging_on: bool) -> None:
        if self.reused:
            self.instantiated = True
            self.pool.resets += 1
            status = self.instance.reuse()
            self.c = self.instance.c
            if status > FMI2_WARNING:
                raise self.fail("fmi2Reset", status, 0.0)
            return
        try:
            self.instance.instantiate(logging_on)
        except Exception as exc:
            raise FmuLoadError(self._message(f"component {self.name!r}: cannot instantiate {self.info.path}: {exc}"),
                               component=self.name) from exc
        self.instantiated = True
        self.c = self.instance.c

    def apply_parameters(self, t0: float) -> None:
        for name, value in self.comp.parameters.items():
            v = self.info.variables[name]
            try:
                self.instance.set_values(v.type, [v.vr], [value])
            except Exception as exc:
                status = getattr(exc, "status", 3)
                raise self.fail(f"setting parameter {name} = {value!r}", status, t0, variable=name) from exc

    def enter_init(self, t0: float) -> None:
        self._check(self.instance.setup_experiment(t0), "fmi2SetupExperiment", t0)
        self._check(self.instance.enter_initialization_mode(), "fmi2EnterInitializationMode", t0)

    def exit_init(self, t0: float) -> None:
        self._check(self.instance.exit_initialization_mode(), "fmi2ExitInitializationMode", t0)

    def prepare(self, check_finite: bool, step: float) -> None:
        super().prepare(check_finite, step)
        self.step = self._make_stepper()

    def _make_stepper(self):
        """``step(t, h)``: ``fmi2DoStep`` with the function and the instance bound once (see :meth:`step`)."""
        do_step, c, after = self.instance.do_step, self.c, self._stepped

        def step(t: float, h: float) -> Optional[float]:
            status = do_step(c, t, h, 1)
            return None if status <= FMI2_WARNING else after(status, t)
        return step

    def step(self, t: float, h: float) -> Optional[float]:
        return self._stepped(self.instance.do_step(self.c, t, h, 1), t)

    def _stepped(self, status: int, t: float) -> Optional[float]:
        """What a step's status means: None, the last successful time of an FMU that ended the run, or raise."""
        if status <= FMI2_WARNING:
            return None
        if status == FMI2_DISCARD:
            last = self.instance.terminated()
            if last is not None:
                return last
            raise self.fail("fmi2DoStep", status, t, detail="without terminating the simulation (the FMU could "
                            "not complete the step; this master does not retry it with a smaller one)")
        if status == FMI2_PENDING:
            raise self.fail("fmi2DoStep", status, t, detail="(an asynchronous step; this master does not support "
                            "canRunAsynchronuously FMUs)")
        raise self.fail("fmi2DoStep", status, t)

    def final_values(self, t: float) -> dict:
        """Every Real, Integer, Boolean and Enumeration output, one raw get per type."""
        out = {}
        for type_ in NUMERIC:
            names = [v for v in self.info.variables.values() if v.causality == "output" and v.buffer_type == type_
                     and v.type != "String"]
            if not names:
                continue
            buf = Buffer(type_, names)
            status = self.instance.get[type_](self.c, buf.vrs, buf.n, buf.values)
            if status > 1:
                raise self.fail(f"fmi2Get{type_}", status, t)
            cast = bool if type_ == "Boolean" else (int if type_ == "Integer" else float)
            out.update((name, cast(value)) for name, value in zip(buf.names, buf.values))
        return out

    def close(self) -> None:
        """Terminate and free (or give back to the pool after a good run), delete the extracted files."""
        instance = self.instance
        if instance is None:
            return
        if self.pool is not None and self.instantiated and self.failed_status <= 1 and self._resettable():
            if instance.terminate() <= 1:
                self.pool.give(InstancePool.key(self.name, self.info), instance)
                self.instance, self.instantiated = None, False
                return
        try:
            if self.instantiated:
                self.instantiated = False
                instance.free()
        finally:
            self.instance = None
            remove_folder(instance.unzipdir)

    def _resettable(self) -> bool:
        """Whether the instance may be kept for ``fmi2Reset``: only this project's FMUs, whose reset is tested.
        Another tool's may not reset all its state (the Reference FMUs' Stair.fmu ends its second run at
        t = 0.2 s after fmi2Reset), so theirs are freed and instantiated again for every run."""
        from .isolation import built_by_this_project

        return built_by_this_project(self.info)

    # -- raw calls -------------------------------------------------------------------------------
    def _get_calls(self) -> tuple:
        return self.instance.buffer_calls("get", self.outputs)

    def _set_calls(self) -> tuple:
        return self.instance.buffer_calls("set", self.inputs)

    def _get_strings(self, t: float) -> None:
        try:
            self.string_values[:] = self.instance.get_strings([v.vr for v in self.string_outputs])
        except Exception as exc:
            raise self.fail("fmi2GetString", getattr(exc, "status", 3), t) from exc

    def _set_strings(self, t: float) -> None:
        try:
            self.instance.set_strings([v.vr for v in self.string_inputs], self.string_in_values)
        except Exception as exc:
            raise self.fail("fmi2SetString", getattr(exc, "status", 3), t) from exc

    def _check(self, status: int, what: str, t: float) -> None:
        if status > 1:
            raise self.fail(what, status, t)

    # -- messages ------------------------------------------------------------------------------
    def fmu_messages(self) -> list[str]:
        return self.instance.messages() if self.instance is not None else []

    def _message(self, text: str) -> str:
        msgs = self.fmu_messages()
        return text + (": FMU says: " + " | ".join(msgs) if msgs else "")

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None,
             detail: str = "") -> StepError:
        self.failed_status = max(self.failed_status, status)
        label = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"status {status}"
        text = f"component {self.name!r}: {what} returned fmi2{label.capitalize()} at t = {t:.6g} s"
        if detail:
            text += " " + detail
        return StepError(self._message(text), component=self.name, variable=variable, time=t, status=status,
                         fmu_messages=self.fmu_messages())


class TableSlave(Slave):
    """A :class:`SignalTable` in a slave's place: no FMU. Its outputs at ``t`` are the latest sample at
    or before ``t``; ``step(t, h)`` moves them to ``t + h`` (one copy of a prepared row's bytes)."""

    def __init__(self, comp: SignalTable) -> None:
        super().__init__(comp, comp.info)
        self._time = comp.time.tolist()
        self._k = -1
        self._cap = _time_tolerance_cap(comp.time)
        self._rows = None

    def load(self) -> None:
        pass

    def instantiate(self, logging_on: bool) -> None:  # noqa: ARG002
        pass

    def apply_parameters(self, t0: float) -> None:
        pass

    def enter_init(self, t0: float) -> None:
        buf = self.outputs.get("Real")
        if buf is not None:
            cols = [list(self.info.variables).index(n) for n in buf.names]
            self._rows = np.ascontiguousarray(self.comp.values[:, cols], dtype=float)
            # the rows and the buffer as flat memoryviews of doubles: showing row k is a slice copy of its bytes
            self._src = memoryview(self._rows).cast("B").cast("d")
            self._dst = _typed_view(buf.values)
            self._width = buf.n
        self._show = self._make_show()
        self._show(t0)

    def exit_init(self, t0: float) -> None:
        pass

    def prepare(self, check_finite: bool, step: float) -> None:
        super().prepare(check_finite, step)
        self._step = step

    def step(self, t: float, h: float) -> Optional[float]:
        self._show(t + h)
        return None

    def _make_show(self):
        """``show(t)``: show the latest sample at or before ``t`` (the next one is tried first), with the
        table and the buffers bound once (it runs at every step)."""
        time, n_rows, cap, bisect_right = self._time, len(self._time), self._cap, bisect.bisect_right
        copy = self._rows is not None
        src, dst, n = (self._src, self._dst, self._width) if copy else (None, None, 0)

        def show(t: float) -> None:
            limit = t + min(1e-9 * max(1.0, abs(t)), cap)
            k = self._k + 1
            if not (0 < k < n_rows and time[k] <= limit and (k + 1 == n_rows or time[k + 1] > limit)):
                k = max(bisect_right(time, limit) - 1, 0)
            self._k = k
            if copy:
                dst[:] = src[k * n:k * n + n]
        return show

    def final_values(self, t: float) -> dict:  # noqa: ARG002
        return dict(zip(self.info.variables, self.comp.values[max(self._k, 0)].tolist()))

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None) -> StepError:
        return StepError(f"component {self.name!r}: {what} failed at t = {t:.6g} s", component=self.name,
                         variable=variable, time=t, status=status)

    def close(self) -> None:
        pass


def _time_tolerance_cap(time) -> float:
    """The most a time may pass a sample's stamp by and still be taken as at it: a quarter of the shortest
    step of the stamps. The rounding allowance ``1e-9 |t|`` alone would be a second at ``t = 1e9`` s (UNIX
    time stamps), fifty samples of a 50-Hz recording."""
    d = np.diff(np.asarray(time, dtype=float))
    return 0.25 * float(d.min()) if d.size else math.inf


def make_slave(comp: Component, info: FmuInfo, pool: Optional[InstancePool],
               step_timeout: Optional[float] = None) -> Slave:
    """The slave for a component: a :class:`TableSlave` for a signal table, an
    :class:`~orchestrator.isolation.IsolatedSlave` for a component marked ``isolate`` (its
    calls bounded by ``step_timeout`` in s), else an :class:`FmuSlave`."""
    if isinstance(comp, SignalTable):
        return TableSlave(comp)
    if comp.isolate:
        from .isolation import IsolatedSlave

        return IsolatedSlave(comp, info, pool, step_timeout)
    return FmuSlave(comp, info, pool)
