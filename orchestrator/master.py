"""A fixed-step co-simulation master on fmpy.

The master knows FMUs and connections, not our models. Its parts follow libcosim:

* the **system** (:class:`System`, :class:`Component`, :class:`Connection`): what is
  simulated, checked against the FMUs' model descriptions as it is built;
* the **slave** (:class:`_Slave`): one FMU instance with preallocated ctypes buffers for
  its inputs and outputs, called through the raw FMI functions;
* the **algorithm**: Gauss-Seidel or Jacobi, fixed communication step;
* the **observer**: the recorder that fills the result buffer and writes the CSV as the
  run goes, and an optional progress callback;
* the **execution** (:func:`simulate`): the life cycle load, instantiate, set parameters,
  initialise, step, terminate, free, with every instance freed even when a run fails.

Besides FMUs a system may hold **signal tables** (:meth:`System.add_table`): recorded
signals shown as a component's Real outputs, sample and hold on the table's own time
stamps, to drive FMUs from data (as fmpy's ``simulate_fmu(input=...)`` does) without an FMU
and its per-step FMI calls. A table is data, not a model: it is connected, ordered and
recorded like an FMU, but it is not written to SSP.

Time on the communication grid is ``t_k = t0 + k h`` with integer ``k``.

Gauss-Seidel execution order
----------------------------
Under Gauss-Seidel the components step one after the other in an *execution order*; a
component reads the newest outputs of the components before it (same step) and the
previous step's outputs of the components after it (one step delay). A connection whose
reader steps no later than its writer is called *backward*.

* A connection may be designated ``feedback=True``: the place where a cycle is broken.
* Without a given order, the order is the topological sort of the connection graph after
  removing the feedback connections (ties keep the order in which the components were
  added). A cycle left is refused with :class:`AlgebraicLoopError`, naming the cycle.
* A given order must name every component once. It is refused (:class:`OrderError`) when
  a backward connection is not forced by a cycle: a connection that is neither designated
  feedback nor on a cycle of the non-feedback connections (the message names the cycle
  through it that a feedback connection already breaks, or says none passes), or when a
  designated feedback connection is forward in the order (the designation says one step
  delay, the order says none). So in the closed loop estimator -> controller -> plant ->
  estimator, the order estimator, controller, plant is accepted as is, and the estimator
  reads the plant's outputs of the previous step.

What a row holds
----------------
A row at ``t_k`` holds, for every connection, the value its reader used for the step
from ``t_k``, and for every component all its recorded variables taken at the same moment.

* **Jacobi**: all outputs are read at ``t_k`` before any component steps; each
  component's outputs in the row are those of its previous ``doStep`` (at ``t_0``, of
  initialisation). Every link adds one step of delay. Initialisation is Jacobi too: every
  FMU gets the others' initialisation-mode outputs before any leaves initialisation (as
  libcosim does), so the order plays no part.
* **Gauss-Seidel**: a component *with a reader later in the order, or with no reader at
  all*, is recorded right after its ``doStep(t_k, h)`` (a sample-and-hold component such as
  the estimator or the controller: the estimate made at ``t_k``, the command held over
  ``[t_k, t_k+1)``). A component read only through backward connections (the plant closing
  the loop) is recorded before its ``doStep(t_k, h)``: its state at ``t_k``. This can be
  forced per component with ``Component.record`` (``"after-step"`` or ``"before-step"``;
  e.g. an open-loop continuous plant that nothing reads should be ``"before-step"``).
  For the last row (the stop time) the after-step components make one more ``doStep``
  from the stop time so that their values for it exist; the others do not step.

The first row is ``t_0`` and the last is the stop time; a run has ``N + 1`` rows with
``N = (stop - t0) / h``.
"""

from __future__ import annotations

import bisect
import ctypes
import math
import shutil
import tempfile
import zipfile
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from .errors import (AlgebraicLoopError, ConnectionError_, CosimError, FmuLoadError, NonFiniteOutputError,
                     OrderError, StepError, UnknownComponentError, UnknownVariableError, suggest)
from .results import CsvWriter

__all__ = ["System", "Component", "SignalTable", "Connection", "SimulationOptions", "SimulationResult", "simulate", "InstancePool",
           "derive_order", "check_order", "Observer", "ALGORITHMS"]

PathLike = Union[str, Path]
Value = Union[float, int, bool, str]
#: progress callback ``observer(k, n_steps, t_k)`` called after row ``k`` is recorded
Observer = Callable[[int, int, float], None]
ALGORITHMS = ("gauss-seidel", "jacobi")
_RECORD_MODES = ("auto", "after-step", "before-step")
_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
_NUMERIC = ("Real", "Integer", "Boolean")
# (from type, to type) allowed with convert=True
_CONVERSIONS = {("Integer", "Real"), ("Boolean", "Real"), ("Boolean", "Integer"), ("Integer", "Boolean")}


# -- model descriptions ---------------------------------------------------------------------

@dataclass(frozen=True)
class _Variable:
    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: Optional[str]
    start: Optional[str]
    description: Optional[str]


@dataclass(frozen=True)
class _FmuInfo:
    path: Path
    model_name: str
    fmi_version: str
    guid: str
    model_identifier: str
    variables: dict  # name -> _Variable
    default_step: Optional[float]
    description: Any  # the fmpy ModelDescription

    def variable(self, component: str, name: str) -> _Variable:
        var = self.variables.get(name)
        if var is None:
            raise UnknownVariableError(
                f"component {component!r} ({self.model_name}) has no variable {name!r}"
                + suggest(name, self.variables), component=component, variable=name)
        return var


_INFO_CACHE: dict = {}


def load_fmu_info(path: PathLike, component: str = "?") -> _FmuInfo:
    """Read and check an FMU's model description (cached by path, size and modification time).

    Raises
    ------
    FmuLoadError
        If the file is missing, not a zip, has no valid model description, or is not a
        co-simulation FMU of FMI 2.0.
    """
    from fmpy.model_description import read_model_description

    path = Path(path).resolve()
    if not path.is_file():
        raise FmuLoadError(f"component {component!r}: FMU file {path} does not exist", component=component)
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key in _INFO_CACHE:
        return _INFO_CACHE[key]
    if not zipfile.is_zipfile(path):
        raise FmuLoadError(f"component {component!r}: {path} is not an FMU (not a zip archive)",
                           component=component)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise FmuLoadError(f"component {component!r}: cannot read the model description of {path}: {exc}",
                           component=component) from exc
    if md.fmiVersion != "2.0":
        raise FmuLoadError(f"component {component!r}: {path} is an FMI {md.fmiVersion} FMU; "
                           "this master runs FMI 2.0 co-simulation FMUs", component=component)
    if md.coSimulation is None:
        raise FmuLoadError(f"component {component!r}: {path} has no co-simulation interface",
                           component=component)
    variables = {}
    for v in md.modelVariables:
        unit = v.unit
        if unit is None and v.declaredType is not None:
            unit = getattr(v.declaredType, "unit", None)
        variables[v.name] = _Variable(v.name, int(v.valueReference), v.type, v.causality, v.variability,
                                      unit, v.start, v.description)
    step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
    info = _FmuInfo(path, md.modelName, md.fmiVersion, md.guid, md.coSimulation.modelIdentifier, variables,
                    float(step) if step else None, md)
    _INFO_CACHE[key] = info
    return info


# -- the system -----------------------------------------------------------------------------

@dataclass
class Component:
    """One FMU instance of a system.

    Attributes
    ----------
    name : str
        Instance name, unique in the system (also the FMI instance name).
    path : Path
        The ``.fmu`` file.
    parameters : dict
        Start values by variable name (Real, Integer, Boolean or String), set after
        instantiation and before initialisation.
    record : str
        ``"auto"``, ``"after-step"`` or ``"before-step"``: when a Gauss-Seidel row reads
        this component (see the module docstring).
    nonfinite_ok : bool
        Its Real outputs may be NaN or infinite and are passed on as they are (a recording's
        missing samples); the others' are refused when ``check_finite`` is on. Not written
        to SSP.
    """

    name: str
    path: Path
    parameters: dict = field(default_factory=dict)
    record: str = "auto"
    nonfinite_ok: bool = False


@dataclass
class SignalTable(Component):
    """Recorded signals as the Real outputs of a component without an FMU (:meth:`System.add_table`).

    ``doStep(t)`` shows the latest sample at or before ``t`` (within ``1e-9 |t|``), held until
    the next step; before the first sample the first, after the last the last.

    Attributes
    ----------
    time : ndarray (N,)
        Strictly increasing time stamps in s.
    values : ndarray (N, m)
        One column per output, in the order of ``info.variables``.
    info : _FmuInfo
        The outputs as variables (``Real``, causality ``output``), as an FMU's would be.
    """

    time: Any = None
    values: Any = None
    info: Any = None


@dataclass(frozen=True)
class Connection:
    """An output-to-input connection ``start_component.start_variable -> end_component.end_variable``.

    Attributes
    ----------
    convert : bool
        Allow a type conversion (Integer or Boolean to Real, Boolean to Integer, Integer
        to Boolean as ``!= 0``).
    feedback : bool
        Designates where a cycle is broken under Gauss-Seidel: the reader gets the
        previous step's value.
    """

    start_component: str
    start_variable: str
    end_component: str
    end_variable: str
    convert: bool = False
    feedback: bool = False

    @property
    def start(self) -> str:
        return f"{self.start_component}.{self.start_variable}"

    @property
    def end(self) -> str:
        return f"{self.end_component}.{self.end_variable}"

    def __str__(self) -> str:
        return f"{self.start} -> {self.end}"


def _split(name: str) -> tuple[str, str]:
    comp, dot, var = name.partition(".")
    if not dot or not comp or not var:
        raise UnknownVariableError(f"{name!r} is not of the form 'component.variable'", variable=name)
    return comp, var


class System:
    """Components and connections, checked against the FMUs' model descriptions as they are added.

    Examples
    --------
    >>> system = System()
    >>> system.add_component("source", "OtSource.fmu", parameters={"offset": 1.0})
    >>> system.add_component("gain", "OtGain.fmu")
    >>> system.connect("source.y", "gain.u")
    """

    def __init__(self) -> None:
        self.components: dict[str, Component] = {}
        self.connections: list[Connection] = []
        #: free-form metadata kept by SSP round trips (e.g. the default experiment)
        self.default_experiment: dict[str, float] = {}

    # -- building ----------------------------------------------------------------------
    def add_component(self, name: str, path: PathLike, parameters: Optional[Mapping[str, Value]] = None,
                      record: str = "auto", nonfinite_ok: bool = False) -> Component:
        """Add an FMU instance.

        Parameters
        ----------
        name : str
            Instance name (no dots).
        path : path
            The ``.fmu`` file; read at once (missing or corrupt files raise here).
        parameters : mapping, optional
            Start values by variable name.
        record : str
            ``"auto"``, ``"after-step"`` or ``"before-step"`` (Gauss-Seidel rows).
        nonfinite_ok : bool
            Pass its NaN or infinite Real outputs on instead of stopping the run (see
            :class:`Component`).

        Raises
        ------
        FmuLoadError, UnknownVariableError, ValueError
        """
        if not name or "." in name:
            raise ValueError(f"component name {name!r} must be non-empty and contain no '.'")
        if name in self.components:
            raise ValueError(f"component {name!r} is already in the system")
        if record not in _RECORD_MODES:
            raise ValueError(f"record={record!r} for component {name!r}: choose one of {', '.join(_RECORD_MODES)}")
        info = load_fmu_info(path, name)
        comp = Component(name, info.path, {}, record, bool(nonfinite_ok))
        self.components[name] = comp
        try:
            for var, value in (parameters or {}).items():
                self._set_parameter(comp, info, var, value)
        except Exception:
            del self.components[name]
            raise
        return comp

    def add_table(self, name: str, time, columns: Mapping[str, Any], units: Optional[Mapping[str, str]] = None,
                  nonfinite_ok: bool = True, description: str = "") -> SignalTable:
        """Add a signal table: ``columns`` as Real outputs sampled at ``time`` (see :class:`SignalTable`).

        Parameters
        ----------
        name : str
            Component name (no dots).
        time : array_like (N,)
            Strictly increasing, finite time stamps in s.
        columns : mapping
            Output name -> values (N,).
        units : mapping, optional
            Output name -> unit (checked against the inputs it is connected to).
        nonfinite_ok : bool
            Pass NaN or infinite samples on (missing samples of a recording; default) instead
            of stopping the run at the first.
        description : str
            Shown as its model name in messages.

        Raises
        ------
        ValueError
            For a bad name, time stamps or column.
        """
        if not name or "." in name:
            raise ValueError(f"component name {name!r} must be non-empty and contain no '.'")
        if name in self.components:
            raise ValueError(f"component {name!r} is already in the system")
        t = np.asarray(time, dtype=float)
        if t.ndim != 1 or len(t) == 0 or not np.isfinite(t).all() or np.any(np.diff(t) <= 0.0):
            raise ValueError(f"table {name!r}: the time stamps must be a non-empty, finite, strictly increasing "
                             "1-D sequence")
        if not columns:
            raise ValueError(f"table {name!r} has no columns")
        units = dict(units or {})
        variables, data = {}, []
        for j, (col, values) in enumerate(columns.items()):
            v = np.asarray(values, dtype=float)
            if not col or "." in col or v.shape != t.shape:
                raise ValueError(f"table {name!r}: column {col!r} must be named without '.' and have "
                                 f"{len(t)} values (has shape {v.shape})")
            variables[col] = _Variable(col, j, "Real", "output", "discrete", units.get(col), None, None)
            data.append(v)
        info = _FmuInfo(None, description or f"signal table {name}", "table", "", "", variables, None, None)
        comp = SignalTable(name, None, {}, "auto", bool(nonfinite_ok), t, np.column_stack(data), info)
        self.components[name] = comp
        return comp

    def set_parameter(self, name: str, value: Value) -> None:
        """Set one start value by ``"component.variable"``."""
        comp_name, var = _split(name)
        comp = self.component(comp_name)
        self._set_parameter(comp, self.info(comp_name), var, value)

    def set_parameters(self, values: Mapping[str, Value]) -> None:
        """Set start values by ``"component.variable"`` (scenario-level overrides)."""
        for name, value in values.items():
            self.set_parameter(name, value)

    def replace_fmu(self, name: str, path: PathLike) -> None:
        """Swap a component's FMU; parameters and connections are checked again against the new one."""
        comp = self.component(name)
        if isinstance(comp, SignalTable):
            raise ValueError(f"component {name!r} is a signal table, not an FMU: remove it and add the FMU instead")
        info = load_fmu_info(path, name)
        for var, value in comp.parameters.items():
            _check_value(name, info.variable(name, var), value)
        old = comp.path
        comp.path = info.path
        try:
            for conn in self.connections:
                if name in (conn.start_component, conn.end_component):
                    self._check_connection(conn, ignore=conn)
        except Exception:
            comp.path = old
            raise

    def connect(self, start: str, end: str, *, convert: bool = False, feedback: bool = False) -> Connection:
        """Connect an output ``"component.variable"`` to an input ``"component.variable"``.

        Parameters
        ----------
        start, end : str
            Output and input, as ``"component.variable"``.
        convert : bool
            Allow a type conversion (see :class:`Connection`).
        feedback : bool
            Designate this connection as where a Gauss-Seidel cycle is broken.

        Raises
        ------
        UnknownComponentError, UnknownVariableError, ConnectionError_
        """
        sc, sv = _split(start)
        ec, ev = _split(end)
        conn = Connection(sc, sv, ec, ev, bool(convert), bool(feedback))
        self._check_connection(conn)
        self.connections.append(conn)
        return conn

    # -- queries -----------------------------------------------------------------------
    def component(self, name: str) -> Component:
        """The component called ``name`` (:class:`UnknownComponentError` with suggestions)."""
        try:
            return self.components[name]
        except KeyError:
            raise UnknownComponentError(f"the system has no component {name!r}" + suggest(name, self.components),
                                        component=name) from None

    def info(self, name: str) -> _FmuInfo:
        """The model description of a component's FMU (a table's outputs for a :class:`SignalTable`)."""
        comp = self.component(name)
        return comp.info if isinstance(comp, SignalTable) else load_fmu_info(comp.path, name)

    def variable(self, name: str) -> _Variable:
        """A variable by ``"component.variable"``."""
        comp, var = _split(name)
        return self.info(comp).variable(comp, var)

    def outputs_of(self, name: str) -> list[str]:
        """All numeric outputs of a component as ``"component.variable"``."""
        info = self.info(name)
        return [f"{name}.{v.name}" for v in info.variables.values()
                if v.causality == "output" and v.type in _NUMERIC]

    def expand_outputs(self, outputs: Optional[Iterable[str]]) -> list[str]:
        """Expand ``"component.*"`` and check names; ``None`` means every output of every component."""
        if outputs is None:
            outputs = [f"{c}.*" for c in self.components]
        names: list[str] = []
        for item in outputs:
            comp, var = _split(item)
            if var == "*":
                self.component(comp)
                names += self.outputs_of(comp)
            else:
                v = self.variable(item)
                if v.type not in _NUMERIC:
                    raise UnknownVariableError(f"{item} is a {v.type}; only Real, Integer and Boolean "
                                               "variables can be recorded", component=comp, variable=var)
                names.append(item)
        return list(dict.fromkeys(names))

    def check(self) -> None:
        """Check every component, parameter and connection again (e.g. after FMU files changed)."""
        for comp in self.components.values():
            info = self.info(comp.name)
            for var, value in comp.parameters.items():
                _check_value(comp.name, info.variable(comp.name, var), value)
        for conn in self.connections:
            self._check_connection(conn, ignore=conn)

    # -- internals ---------------------------------------------------------------------
    def _set_parameter(self, comp: Component, info: _FmuInfo, var: str, value: Value) -> None:
        v = info.variable(comp.name, var)
        if v.causality not in ("parameter", "input"):
            raise UnknownVariableError(f"{comp.name}.{var} is a {v.causality} variable; only parameters and "
                                       "inputs take a start value", component=comp.name, variable=var)
        if v.variability == "constant":
            raise UnknownVariableError(f"{comp.name}.{var} is a constant", component=comp.name, variable=var)
        comp.parameters[var] = _check_value(comp.name, v, value)

    def _check_connection(self, conn: Connection, ignore: Optional[Connection] = None) -> None:
        si = self.info(conn.start_component)
        ei = self.info(conn.end_component)
        sv = si.variable(conn.start_component, conn.start_variable)
        ev = ei.variable(conn.end_component, conn.end_variable)
        where = dict(component=conn.end_component, variable=conn.end_variable)
        if sv.causality != "output":
            raise ConnectionError_(f"cannot connect {conn}: {conn.start} is a {sv.causality}, not an output "
                                   "(a connection goes from an output to an input)", **where)
        if ev.causality != "input":
            raise ConnectionError_(f"cannot connect {conn}: {conn.end} is a{'n' if ev.causality[0] in 'aeiou' else ''}"
                                   f" {ev.causality}, not an input (a connection goes from an output to an input)",
                                   **where)
        for other in self.connections:
            if other is not ignore and other.end == conn.end:
                raise ConnectionError_(f"cannot connect {conn}: input {conn.end} is already connected "
                                       f"to {other.start}", **where)
        if sv.type not in _NUMERIC or ev.type not in _NUMERIC:
            raise ConnectionError_(f"cannot connect {conn}: only Real, Integer and Boolean variables can be "
                                   f"connected ({conn.start} is {sv.type}, {conn.end} is {ev.type})", **where)
        if sv.type != ev.type:
            if (sv.type, ev.type) not in _CONVERSIONS:
                raise ConnectionError_(f"cannot connect {conn}: type mismatch, {conn.start} is {sv.type} and "
                                       f"{conn.end} is {ev.type}, and that conversion is not offered", **where)
            if not conn.convert:
                raise ConnectionError_(f"cannot connect {conn}: type mismatch, {conn.start} is {sv.type} and "
                                       f"{conn.end} is {ev.type}; pass convert=True to convert explicitly",
                                       **where)
        if sv.unit and ev.unit and sv.unit != ev.unit:
            raise ConnectionError_(f"cannot connect {conn}: unit mismatch, {conn.start} is in {sv.unit!r} and "
                                   f"{conn.end} in {ev.unit!r}", **where)


def _check_value(component: str, v: _Variable, value: Value) -> Value:
    where = dict(component=component, variable=v.name)
    bad = f"{component}.{v.name} is {v.type}; {value!r} ({type(value).__name__}) does not fit"
    if v.type == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise UnknownVariableError(bad, **where)
        return float(value)
    if v.type in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            if isinstance(value, (float, np.floating)) and float(value).is_integer():
                return int(value)
            raise UnknownVariableError(bad, **where)
        return int(value)
    if v.type == "Boolean":
        if not isinstance(value, (bool, np.bool_)):
            raise UnknownVariableError(bad, **where)
        return bool(value)
    if v.type == "String":
        if not isinstance(value, str):
            raise UnknownVariableError(bad, **where)
        return value
    raise UnknownVariableError(f"{component}.{v.name} has type {v.type}, which cannot be set", **where)


# -- execution order --------------------------------------------------------------------------

def _edges(system: System, with_feedback: bool) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in system.components}
    for c in system.connections:
        if c.start_component != c.end_component and (with_feedback or not c.feedback):
            graph[c.start_component].add(c.end_component)
    return graph


def _path(graph: dict[str, set[str]], src: str, dst: str, names: Sequence[str]) -> Optional[list[str]]:
    """Shortest path src -> dst (breadth first, deterministic)."""
    rank = {n: i for i, n in enumerate(names)}
    prev: dict[str, Optional[str]] = {src: None}
    queue = deque([src])
    while queue:
        node = queue.popleft()
        if node == dst:
            out = [node]
            while prev[out[-1]] is not None:
                out.append(prev[out[-1]])
            return out[::-1]
        for nxt in sorted(graph[node], key=rank.__getitem__):
            if nxt not in prev:
                prev[nxt] = node
                queue.append(nxt)
    return None


def derive_order(system: System) -> list[str]:
    """Topological order of the connection graph without the feedback connections.

    Ties keep the order in which components were added.

    Raises
    ------
    AlgebraicLoopError
        If a cycle remains, naming it.
    """
    names = list(system.components)
    graph = _edges(system, with_feedback=False)
    indeg = {n: 0 for n in names}
    for src in names:
        for dst in graph[src]:
            indeg[dst] += 1
    order: list[str] = []
    ready = [n for n in names if indeg[n] == 0]
    rank = {n: i for i, n in enumerate(names)}
    while ready:
        ready.sort(key=rank.__getitem__)
        node = ready.pop(0)
        order.append(node)
        for dst in graph[node]:
            indeg[dst] -= 1
            if indeg[dst] == 0:
                ready.append(dst)
    if len(order) < len(names):
        left = [n for n in names if n not in order]
        cycle = None
        for a in left:
            for b in sorted(graph[a] & set(left), key=rank.__getitem__):
                cycle = _path(graph, b, a, names)
                if cycle:
                    cycle = [a] + cycle
                    break
            if cycle:
                break
        text = " -> ".join(cycle) if cycle else ", ".join(left)
        raise AlgebraicLoopError(
            f"the connections form a cycle with no feedback connection to break it: {text}; mark one of its "
            "connections with connect(..., feedback=True) or give an execution order",
            component=cycle[0] if cycle else None)
    return order


def check_order(system: System, order: Sequence[str]) -> list[str]:
    """Check a given Gauss-Seidel execution order against the rule of the module docstring.

    Returns
    -------
    list of str
        The order.

    Raises
    ------
    OrderError
        Naming the connection and the cycle that make the order impossible.
    """
    names = list(system.components)
    order = list(order)
    for name in order:
        if name not in system.components:
            raise OrderError(f"execution order names {name!r}, which is not a component"
                             + suggest(name, names), component=name)
    dup = [n for n in dict.fromkeys(order) if order.count(n) > 1]
    if dup:
        raise OrderError(f"execution order names {', '.join(dup)} more than once", component=dup[0])
    missing = [n for n in names if n not in order]
    if missing:
        raise OrderError(f"execution order {', '.join(order)} leaves out {', '.join(missing)}",
                         component=missing[0])
    pos = {n: i for i, n in enumerate(order)}
    full = _edges(system, with_feedback=True)
    cut = _edges(system, with_feedback=False)
    shown = ", ".join(order)
    for c in system.connections:
        w, r = c.start_component, c.end_component
        if w == r:
            continue
        where = dict(component=r, variable=c.end_variable)
        if pos[r] > pos[w]:
            if c.feedback:
                raise OrderError(f"execution order {shown} steps {w} before {r}, so {c} would carry this step's "
                                 f"value, but the connection is marked feedback (one step delay); step {r} before "
                                 f"{w} or drop feedback=True", **where)
            continue
        if c.feedback:
            continue
        if _path(cut, r, w, names) is not None:
            continue  # on a cycle that must be broken somewhere: the order breaks it here
        cycle = _path(full, r, w, names)
        if cycle is not None:
            cyc = " -> ".join([w] + cycle)
            breaks = [str(f) for f in system.connections if f.feedback and f.start_component in cycle + [w]
                      and f.end_component in cycle + [w]]
            raise OrderError(
                f"execution order {shown} makes {r} read {c.start} of the previous step, but the cycle {cyc} is "
                f"already broken by the feedback connection {', '.join(breaks)}; step {w} before {r}", **where)
        raise OrderError(f"execution order {shown} makes {r} read {c.start} of the previous step, but no cycle "
                         f"passes through {c}, so nothing forces that delay; step {w} before {r}", **where)
    return order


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
        ``"gauss-seidel"`` or ``"jacobi"``.
    order : tuple of str, optional
        Gauss-Seidel execution order (derived when ``None``; also the initialisation order).
    check_finite : bool
        Refuse NaN or infinite Real outputs (:class:`NonFiniteOutputError`).
    flush_every : int
        Rows between CSV writes (also written on every failure and at the end).
    fmu_logging : bool
        Instantiate the FMUs with logging on (their messages go into errors).
    """

    stop_time: float
    start_time: float = 0.0
    step: float = 0.05
    algorithm: str = "gauss-seidel"
    order: Optional[tuple] = None
    check_finite: bool = True
    flush_every: int = 200
    fmu_logging: bool = True

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {self.algorithm!r}: choose one of {', '.join(ALGORITHMS)}")
        if not (self.step > 0 and math.isfinite(self.step)):
            raise ValueError(f"step {self.step!r} must be a positive number of seconds")
        if not self.stop_time > self.start_time:
            raise ValueError(f"stop_time {self.stop_time!r} must be after start_time {self.start_time!r}")
        n = self.n_steps
        if abs(self.start_time + n * self.step - self.stop_time) > 1e-9 * max(1.0, abs(self.stop_time)):
            raise ValueError(f"stop_time - start_time = {self.stop_time - self.start_time!r} s is not a whole "
                             f"number of steps of {self.step!r} s")
        if self.order is not None:
            object.__setattr__(self, "order", tuple(self.order))
        if self.flush_every < 1:
            raise ValueError("flush_every must be at least 1")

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
        One field per column: ``time`` then ``component.variable``.
    units : dict
        Column -> unit (``""`` where the FMU declares none).
    algorithm : str
    order : list of str
        Execution order used (Gauss-Seidel; initialisation order under Jacobi).
    options : SimulationOptions
    csv_path : Path or None
    final : dict
        ``component.variable`` -> value of every Real, Integer and Boolean output of every
        component at the stop time (read once after the last step, recorded or not): the
        counters and flags a caller wants once rather than as a column.
    """

    data: np.ndarray
    units: dict
    algorithm: str
    order: list
    options: SimulationOptions
    csv_path: Optional[Path]
    final: dict = field(default_factory=dict)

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


# -- the slave ------------------------------------------------------------------------------

_KEEP_ALIVE: list = []  # logger callbacks handed to FMUs
_LOG_ROUTES: dict = {}  # instance name -> message log of the slave with that name
_CTYPE = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}


class _Buffer:
    """Value references and values of one type, preallocated for raw fmi2Get*/fmi2Set* calls."""

    __slots__ = ("names", "vrs", "values", "n")

    def __init__(self, type_: str, variables: list[_Variable]) -> None:
        self.names = [v.name for v in variables]
        self.n = len(variables)
        self.vrs = (ctypes.c_uint * self.n)(*[v.vr for v in variables])
        self.values = (_CTYPE[type_] * self.n)()


class InstancePool:
    """FMU instances kept alive between runs and reused with ``fmi2Reset`` (campaigns).

    Pass one to :func:`simulate`: each slave takes an idle instance of the same FMU file
    and instance name if the pool has one (``fmi2Reset`` instead of extracting, loading
    and instantiating again) and, after a run that succeeded, is terminated and given
    back instead of freed. After a failed run the instances are freed as usual. Not
    thread-safe: use one pool per thread or worker process.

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
    def key(name: str, info: "_FmuInfo") -> tuple:
        st = Path(info.path).stat()
        return (name, str(info.path), st.st_mtime_ns, info.guid)

    def take(self, key: tuple):
        """An idle ``(fmu, unzipdir, log)`` for ``key``, or None."""
        idle = self._idle.get(key)
        return idle.popleft() if idle else None

    def give(self, key: tuple, item) -> None:
        """Keep a terminated instance for a later run."""
        self._idle.setdefault(key, deque()).append(item)

    def close(self) -> None:
        """Free every idle instance and delete its files."""
        for idle in self._idle.values():
            while idle:
                fmu, unzipdir, _ = idle.popleft()
                try:
                    fmu._functions["fmi2FreeInstance"](fmu.component)
                finally:
                    shutil.rmtree(unzipdir, ignore_errors=True)
        self._idle.clear()


class _Slave:
    """One FMU instance: load, instantiate, buffers, raw calls with status checks."""

    def __init__(self, comp: Component, info: _FmuInfo) -> None:
        self.name = comp.name
        self.comp = comp
        self.info = info
        self.fmu = None
        self.unzipdir: Optional[str] = None
        self.instantiated = False
        self.failed_status = 0  # worst status returned
        self.log: deque = deque(maxlen=200)
        self.after_step = True
        self.outputs: dict[str, _Buffer] = {}
        self.inputs: dict[str, _Buffer] = {}
        self.links: list = []      # (dst_array, di, src_array, si)
        self.bool_links: list = []  # Integer -> Boolean
        self.pool: Optional[InstancePool] = None
        self.reused = False  # this run's instance came from the pool

    # life cycle
    def load(self) -> None:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave

        if self.pool is not None:
            item = self.pool.take(InstancePool.key(self.name, self.info))
            if item is not None:
                self.fmu, self.unzipdir, self.log = item
                self.log.clear()
                self.reused = True
                return
            self.pool.loads += 1
        self.unzipdir = tempfile.mkdtemp(prefix=f"cosim_{self.name}_")
        try:
            extract(str(self.info.path), self.unzipdir)
            self.fmu = FMU2Slave(guid=self.info.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=self.info.model_identifier, instanceName=self.name)
        except Exception as exc:
            raise FmuLoadError(f"component {self.name!r}: cannot load {self.info.path}: {exc}",
                               component=self.name) from exc

    def instantiate(self, logging_on: bool) -> None:
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy import calloc, free

        if self.reused:
            _LOG_ROUTES[self.name] = self.log
            self.instantiated = True
            self._bind()
            self.pool.resets += 1
            self._raw(self.fmu._functions["fmi2Reset"], "fmi2Reset", 0.0)
            return

        log = self.log
        # fmpy's logger proxy (which formats the variadic message) keeps one callback for
        # the whole process, the last one added: every instance's messages reach it, so it
        # routes them by instance name to the slave they belong to.
        _LOG_ROUTES[self.name] = log

        def logger(env, instance, status, category, message):  # noqa: ARG001
            try:
                name = (instance or b"").decode("utf-8", "replace")
                _LOG_ROUTES.get(name, log).append((int(status), (category or b"").decode("utf-8", "replace"),
                                                   (message or b"").decode("utf-8", "replace")))
            except Exception:  # a logger must never raise into C
                pass

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # the proxy only formats printf arguments
            pass
        # kept for the life of the process: pythonfmu may call the logger after
        # fmi2FreeInstance (when the slave's Python object is garbage collected)
        _KEEP_ALIVE.append((cb, logger))
        try:
            self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        except Exception as exc:
            raise FmuLoadError(self._message(f"component {self.name!r}: cannot instantiate {self.info.path}: {exc}"),
                               component=self.name) from exc
        self.instantiated = True
        self._bind()

    def _bind(self) -> None:
        f = self.fmu._functions
        self.c = self.fmu.component
        self.get = {"Real": f["fmi2GetReal"], "Integer": f["fmi2GetInteger"], "Boolean": f["fmi2GetBoolean"]}
        self.set = {"Real": f["fmi2SetReal"], "Integer": f["fmi2SetInteger"], "Boolean": f["fmi2SetBoolean"]}
        self.dostep = f["fmi2DoStep"]

    def _message(self, text: str) -> str:
        msgs = self.fmu_messages()
        return text + (": FMU says: " + " | ".join(msgs) if msgs else "")

    def fmu_messages(self) -> list[str]:
        """The FMU's error/warning messages, else its last message (no tracebacks)."""
        picked = [m for s, cat, m in self.log if s >= 1 and cat != "logAll" and m.strip()]
        # pythonfmu adds a generic line to every Python exception; keep it only if it is all there is
        specific = [m for m in picked if not m.startswith("Fatal py exception encountered")]
        picked = specific or picked
        if not picked:
            picked = [m for s, cat, m in self.log if cat != "logAll" and m.strip()][-1:]
        return [" ".join(m.split()) for m in picked[-3:]]

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None) -> StepError:
        self.failed_status = max(self.failed_status, status)
        label = _STATUS[status] if 0 <= status < len(_STATUS) else f"status {status}"
        return StepError(self._message(f"component {self.name!r}: {what} returned fmi2{label.capitalize()} "
                                       f"at t = {t:.6g} s"),
                         component=self.name, variable=variable, time=t, status=status,
                         fmu_messages=self.fmu_messages())

    def _raw(self, func, what: str, t: float, *args) -> None:
        status = func(self.c, *args)
        if status > 1:
            raise self.fail(what, status, t)

    def final_values(self, t: float) -> dict:
        """Every Real, Integer and Boolean output, one raw get per type (after the run: the values of
        the last row for a component recorded after its step, else after its last step)."""
        out = {}
        for type_ in _NUMERIC:
            names = [v for v in self.info.variables.values() if v.causality == "output" and v.type == type_]
            if not names:
                continue
            buf = _Buffer(type_, names)
            status = self.get[type_](self.c, buf.vrs, buf.n, buf.values)
            if status > 1:
                raise self.fail(f"fmi2Get{type_}", status, t)
            cast = bool if type_ == "Boolean" else (int if type_ == "Integer" else float)
            out.update((name, cast(value)) for name, value in zip(buf.names, buf.values))
        return out

    def apply_parameters(self, t0: float) -> None:
        for name, value in self.comp.parameters.items():
            v = self.info.variables[name]
            try:
                if v.type == "Real":
                    self.fmu.setReal([v.vr], [value])
                elif v.type in ("Integer", "Enumeration"):
                    self.fmu.setInteger([v.vr], [value])
                elif v.type == "Boolean":
                    self.fmu.setBoolean([v.vr], [value])
                else:
                    self.fmu.setString([v.vr], [value])
            except Exception as exc:
                status = getattr(exc, "status", 3)
                err = self.fail(f"setting parameter {name} = {value!r}", status, t0, variable=name)
                err.variable = name
                raise err from exc

    def setup(self, t0: float) -> None:
        self._raw(self.fmu._functions["fmi2SetupExperiment"], "fmi2SetupExperiment", t0, 0, 0.0, t0, 0, 0.0)
        self._raw(self.fmu._functions["fmi2EnterInitializationMode"], "fmi2EnterInitializationMode", t0)

    def exit_init(self, t0: float) -> None:
        self._raw(self.fmu._functions["fmi2ExitInitializationMode"], "fmi2ExitInitializationMode", t0)

    #: unload the shared library after freeing the instance. Off: pythonfmu's library
    #: embeds Python, and objects it created can outlive the instance (garbage collected
    #: later, which crashes once the code is unmapped). Loaded libraries cost a little memory.
    unload_library = False

    def _unload(self) -> None:
        if self.unload_library:
            self.fmu.freeLibrary()

    def close(self) -> None:
        """Terminate, free, delete the extracted files.

        fmi2Terminate is called even after fmi2Error or fmi2Fatal (FMI 2.0 would allow only
        fmi2FreeInstance): pythonfmu needs it to release the Python state of the instance,
        and without it the process crashes later when that state is garbage collected.
        Its status is ignored here.
        """
        if self.pool is not None and self.instantiated and self.failed_status <= 1:
            # a run that went well: terminate and keep the instance for the next run
            if self.fmu._functions["fmi2Terminate"](self.fmu.component) <= 1:
                self.pool.give(InstancePool.key(self.name, self.info), (self.fmu, self.unzipdir, self.log))
                self.fmu, self.unzipdir, self.instantiated = None, None, False
                return
        try:
            if self.instantiated:
                try:
                    self.fmu._functions["fmi2Terminate"](self.fmu.component)
                finally:
                    self.fmu._functions["fmi2FreeInstance"](self.fmu.component)
                    self.instantiated = False
                    self._unload()
            elif self.fmu is not None:
                self._unload()
        finally:
            self.fmu = None
            if self.unzipdir:
                shutil.rmtree(self.unzipdir, ignore_errors=True)
                self.unzipdir = None


class _TableSlave:
    """A :class:`SignalTable` in a slave's place: no FMU; ``dostep(t)`` copies the sample at ``t``
    into its output buffer (one memmove of a row prepared for the exposed columns)."""

    def __init__(self, comp: SignalTable) -> None:
        self.comp = comp
        self.name = comp.name
        self.info = comp.info
        self.outputs: dict[str, _Buffer] = {}
        self.inputs: dict[str, _Buffer] = {}
        self.links: list = []
        self.bool_links: list = []
        self.pool = None
        self.c = None
        self.get = None  # no raw getters: see _Run._reader
        self.set: dict = {}
        self.failed_status = 0
        self._time = comp.time.tolist()
        self._k = -1
        self._rows = None

    def load(self) -> None:
        pass

    def instantiate(self, logging_on: bool) -> None:  # noqa: ARG002
        pass

    def apply_parameters(self, t0: float) -> None:
        pass

    def setup(self, t0: float) -> None:
        buf = self.outputs.get("Real")
        if buf is not None:
            cols = [list(self.info.variables).index(n) for n in buf.names]
            self._rows = np.ascontiguousarray(self.comp.values[:, cols])
            self._dst = ctypes.addressof(buf.values)
            self._nbytes = 8 * buf.n
        self.dostep(None, t0, 0.0, 1)

    def exit_init(self, t0: float) -> None:
        pass

    def dostep(self, c, t: float, h: float, flag: int) -> int:  # noqa: ARG002
        """Show the latest sample at or before ``t`` (the next one is tried first)."""
        time = self._time
        limit = t + 1e-9 * max(1.0, abs(t))
        k = self._k + 1
        if not (0 < k < len(time) and time[k] <= limit and (k + 1 == len(time) or time[k + 1] > limit)):
            k = max(bisect.bisect_right(time, limit) - 1, 0)
        self._k = k
        if self._rows is not None:
            ctypes.memmove(self._dst, self._rows.ctypes.data + k * self._nbytes, self._nbytes)
        return 0

    def final_values(self, t: float) -> dict:  # noqa: ARG002
        return dict(zip(self.info.variables, self.comp.values[max(self._k, 0)].tolist()))

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None) -> StepError:
        return StepError(f"component {self.name!r}: {what} failed at t = {t:.6g} s", component=self.name,
                         variable=variable, time=t, status=status)

    def close(self) -> None:
        pass


# -- the execution ----------------------------------------------------------------------------

class _Run:
    """One run: builds the slaves and buffers, then steps them."""

    def __init__(self, system: System, options: SimulationOptions, outputs: list[str],
                 csv_path: Optional[Path], pool: Optional[InstancePool] = None) -> None:
        self.pool = pool
        self.system = system
        self.options = options
        self.outputs = outputs
        self.csv_path = csv_path
        self.slaves: dict[str, _Slave] = {}
        self.final: dict = {}

    def plan(self) -> None:
        system, options = self.system, self.options
        system.check()
        if options.algorithm == "gauss-seidel":
            self.order = check_order(system, options.order) if options.order else derive_order(system)
        else:
            if options.order:
                self.order = check_order(system, options.order)
            else:
                try:
                    self.order = derive_order(system)
                except OrderError:
                    self.order = list(system.components)
        for name in self.order:
            comp = system.components[name]
            self.slaves[name] = slave = (_TableSlave(comp) if isinstance(comp, SignalTable)
                                         else _Slave(comp, load_fmu_info(comp.path, name)))
            slave.pool = self.pool

        # which variables each slave exposes, by type: recorded first (in column order), then connected
        per: dict[str, dict[str, list[_Variable]]] = {n: {t: [] for t in _NUMERIC} for n in self.order}
        self.columns = ["time"]
        self.units = {"time": "s"}
        for item in self.outputs:
            comp, var = _split(item)
            v = self.slaves[comp].info.variables[var]
            per[comp][v.type].append(v)
        # columns grouped by component (in output order) so each component fills contiguous slices
        col_order: list[tuple[str, str]] = []
        for item in self.outputs:
            col_order.append(_split(item))
        self.columns += [f"{c}.{v}" for c, v in col_order]
        for c, v in col_order:
            self.units[f"{c}.{v}"] = self.slaves[c].info.variables[v].unit or ""
        n_recorded = {n: {t: len(per[n][t]) for t in _NUMERIC} for n in self.order}
        ins: dict[str, dict[str, list[_Variable]]] = {n: {t: [] for t in _NUMERIC} for n in self.order}
        for conn in system.connections:
            sv = self.slaves[conn.start_component].info.variables[conn.start_variable]
            if sv not in per[conn.start_component][sv.type]:
                per[conn.start_component][sv.type].append(sv)
            ev = self.slaves[conn.end_component].info.variables[conn.end_variable]
            ins[conn.end_component][ev.type].append(ev)
        for name, slave in self.slaves.items():
            slave.outputs = {t: _Buffer(t, per[name][t]) for t in _NUMERIC if per[name][t]}
            slave.inputs = {t: _Buffer(t, ins[name][t]) for t in _NUMERIC if ins[name][t]}
            slave.n_recorded = n_recorded[name]
        # map each recorded column to (slave, type, index)
        self.col_src = []
        for c, v in col_order:
            var = self.slaves[c].info.variables[v]
            idx = self.slaves[c].outputs[var.type].names.index(v)
            self.col_src.append((c, var.type, idx))
        # links
        for conn in system.connections:
            src = self.slaves[conn.start_component]
            dst = self.slaves[conn.end_component]
            sv = src.info.variables[conn.start_variable]
            ev = dst.info.variables[conn.end_variable]
            sb, db = src.outputs[sv.type], dst.inputs[ev.type]
            link = (db.values, db.names.index(ev.name), sb.values, sb.names.index(sv.name))
            (dst.bool_links if (sv.type, ev.type) == ("Integer", "Boolean") else dst.links).append(link)
        # when each slave is recorded under Gauss-Seidel
        pos = {n: i for i, n in enumerate(self.order)}
        for name, slave in self.slaves.items():
            readers = [c.end_component for c in system.connections if c.start_component == name]
            if options.algorithm == "jacobi":
                slave.after_step = False
            elif slave.comp.record != "auto":
                slave.after_step = slave.comp.record == "after-step"
            else:
                slave.after_step = not readers or any(pos[r] > pos[name] for r in readers)

    def _recorder(self):
        """Per slave: a function copying its recorded outputs into row k of the buffer."""
        n_rows = self.options.n_steps + 1
        self.buf = np.full((n_rows, len(self.columns)), np.nan)
        self.buf[:, 0] = self.options.start_time + np.arange(n_rows) * self.options.step
        # contiguous runs per slave and type: column j <- values[idx]
        groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
        for j, (c, t, idx) in enumerate(self.col_src, start=1):
            groups.setdefault((c, t), []).append((j, idx))
        buf = self.buf
        for slave in self.slaves.values():
            plans = []
            for t in _NUMERIC:
                pairs = groups.get((slave.name, t))
                if not pairs:
                    continue
                cols = np.array([p[0] for p in pairs])
                idxs = np.array([p[1] for p in pairs])
                arr = np.ctypeslib.as_array(slave.outputs[t].values)
                if np.all(np.diff(cols) == 1) and np.all(np.diff(idxs) == 1):
                    plans.append((arr, slice(int(cols[0]), int(cols[-1]) + 1), slice(int(idxs[0]), int(idxs[-1]) + 1)))
                else:
                    plans.append((arr, cols, idxs))
            slave.record_plans = plans

        def make(plans):
            if not plans:
                return lambda k: None
            if len(plans) == 1:
                arr, cs, ix = plans[0]

                def rec1(k):
                    buf[k, cs] = arr[ix]
                return rec1

            def rec(k):
                row = buf[k]
                for arr, cs, ix in plans:
                    row[cs] = arr[ix]
            return rec

        for slave in self.slaves.values():
            slave.record = make(slave.record_plans)

    def _reader(self, slave: _Slave):
        """Function reading all of a slave's exposed outputs with one raw call per type."""
        # a table's dostep fills its buffer itself: nothing to get, only the finiteness check
        calls = () if slave.get is None else tuple((slave.get[t], b.vrs, b.n, b.values, t)
                                                   for t, b in slave.outputs.items())
        c = slave.c
        check = self.options.check_finite and not slave.comp.nonfinite_ok
        real = slave.outputs.get("Real")
        real_np = np.ctypeslib.as_array(real.values) if real is not None else None
        # the finiteness check: one sum per step (a NaN or an infinity makes it non-finite);
        # summing a memoryview of the buffer is cheaper than a numpy reduction
        real_mv = memoryview(real.values).cast("B").cast("d") if real is not None else None
        isfinite = math.isfinite

        def nonfinite(t: float, after: bool):
            bad = np.flatnonzero(~np.isfinite(real_np))
            if not len(bad):
                return  # all finite: the sum overflowed
            bad = int(bad[0])
            var = real.names[bad]
            when = (f"after the step from t = {t - self.options.step:.6g} s to t = {t:.6g} s" if after
                    else f"at t = {t:.6g} s")
            raise NonFiniteOutputError(
                f"component {slave.name!r}: output {var} is {float(real_np[bad])!r} {when}",
                component=slave.name, variable=var, time=t)

        if len(calls) == 1:
            f, vrs, n, values, typ = calls[0]
            checked = check and real is not None

            def read(t: float, after: bool):
                status = f(c, vrs, n, values)
                if status > 1:
                    raise slave.fail(f"fmi2Get{typ}", status, t)
                if checked and not isfinite(sum(real_mv)):
                    nonfinite(t, after)
            return read

        def read(t: float, after: bool):
            for f, vrs, n, values, typ in calls:
                status = f(c, vrs, n, values)
                if status > 1:
                    raise slave.fail(f"fmi2Get{typ}", status, t)
            if check and real_mv is not None and not isfinite(sum(real_mv)):
                nonfinite(t, after)
        return read

    def _writer(self, slave: _Slave):
        """Function copying the links into a slave's input buffers and setting them with raw calls."""
        # links between buffers of the same C type in runs of consecutive indices are copied
        # as one block each (memmove); the others value by value (Integer -> Real converts)
        blocks, links = [], []
        run = None
        for dst, di, src, si in slave.links:
            if type(dst)._type_ is not type(src)._type_:
                links.append((dst, di, src, si))
                continue
            if run is not None and run[0] is dst and run[2] is src and di == run[1] + run[4] and si == run[3] + run[4]:
                run[4] += 1
                continue
            run = [dst, di, src, si, 1]
            blocks.append(run)
        size = {id(dst): ctypes.sizeof(type(dst)._type_) for dst, *_ in slave.links}
        moves = tuple((ctypes.addressof(dst) + di * size[id(dst)], ctypes.addressof(src) + si * size[id(dst)],
                       n * size[id(dst)]) for dst, di, src, si, n in blocks)
        links = tuple(links)
        blinks = tuple(slave.bool_links)
        calls = tuple((slave.set[t], b.vrs, b.n, b.values, t) for t, b in slave.inputs.items())
        c = slave.c
        memmove = ctypes.memmove

        def write(t: float):
            for dst, src, nbytes in moves:
                memmove(dst, src, nbytes)
            for dst, di, src, si in links:
                dst[di] = src[si]
            for dst, di, src, si in blinks:
                dst[di] = 1 if src[si] else 0
            for f, vrs, n, values, typ in calls:
                status = f(c, vrs, n, values)
                if status > 1:
                    raise slave.fail(f"fmi2Set{typ}", status, t)
        write.blocks = blocks  # the buffers whose addresses the moves use
        return write

    def run(self, observer: Optional[Observer]) -> SimulationResult:
        opts = self.options
        t0, h, n_steps = opts.start_time, opts.step, opts.n_steps
        writer = CsvWriter(self.csv_path, self.columns) if self.csv_path is not None else None
        self.rows_done = 0
        try:
            try:
                for slave in self.slaves.values():
                    slave.load()
                for slave in self.slaves.values():
                    slave.instantiate(opts.fmu_logging)
                for slave in self.slaves.values():
                    slave.apply_parameters(t0)
                self._recorder()
                order = [self.slaves[n] for n in self.order]
                for s in order:
                    s.read = self._reader(s)
                    s.write = self._writer(s)
                if opts.algorithm == "jacobi":
                    # every FMU starts from the others' initialisation-mode outputs, as
                    # libcosim's fixed-step algorithm does: the order plays no part
                    for s in order:
                        s.setup(t0)
                    for s in order:
                        s.read(t0, False)
                    for s in order:
                        s.write(t0)
                    for s in order:
                        s.exit_init(t0)
                    for s in order:
                        s.read(t0, False)
                else:
                    # initialisation in the execution order: each FMU starts from the newest
                    # outputs of those before it
                    for s in order:
                        s.setup(t0)
                        s.write(t0)
                        s.exit_init(t0)
                        s.read(t0, False)
                self._loop(order, t0, h, n_steps, observer, writer)
                self.final = {f"{s.name}.{k}": v for s in order for k, v in s.final_values(t0 + n_steps * h).items()}
            finally:
                if writer is not None:
                    writer.write_rows(self.buf[writer.rows_written:self.rows_done]
                                      if hasattr(self, "buf") else np.empty((0, len(self.columns))))
                    writer.close()
        finally:
            errors = []
            for slave in self.slaves.values():
                try:
                    slave.close()
                except Exception as exc:  # keep freeing the others
                    errors.append(exc)
        data = np.empty(n_steps + 1, dtype=[(c, "f8") for c in self.columns])
        for j, c in enumerate(self.columns):
            data[c] = self.buf[:, j]
        return SimulationResult(data, dict(self.units), opts.algorithm, list(self.order), opts, self.csv_path,
                                self.final)

    def _loop(self, order, t0, h, n_steps, observer, writer) -> None:
        flush_every = self.options.flush_every
        buf = self.buf
        jacobi = self.options.algorithm == "jacobi"
        steps = [(s.write, s.read, s.record, s.after_step, s.dostep, s.c, s) for s in order]
        for k in range(n_steps + 1):
            t = t0 + k * h
            last = k == n_steps
            if jacobi:
                for s in order:
                    s.record(k)
                if not last:
                    for s in order:
                        s.write(t)
                    t1 = t0 + (k + 1) * h
                    for write, read, record, after, dostep, c, s in steps:
                        status = dostep(c, t, h, 1)
                        if status > 1:
                            raise s.fail("fmi2DoStep", status, t)
                    for s in order:
                        s.read(t1, True)
            else:
                t1 = t0 + (k + 1) * h
                for write, read, record, after, dostep, c, s in steps:
                    if after:
                        write(t)
                        status = dostep(c, t, h, 1)
                        if status > 1:
                            raise s.fail("fmi2DoStep", status, t)
                        read(t1, True)
                        record(k)
                    else:
                        record(k)
                        if last:
                            continue
                        write(t)
                        status = dostep(c, t, h, 1)
                        if status > 1:
                            raise s.fail("fmi2DoStep", status, t)
                        read(t1, True)
            self.rows_done = k + 1
            if writer is not None and self.rows_done - writer.rows_written >= flush_every:
                writer.write_rows(buf[writer.rows_written:self.rows_done])
            if observer is not None:
                observer(k, n_steps, t)


def simulate(system: System, options: SimulationOptions, outputs: Optional[Iterable[str]] = None,
             observer: Optional[Observer] = None, csv_path: Optional[PathLike] = None,
             pool: Optional[InstancePool] = None) -> SimulationResult:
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
        CSV written as the run goes (``time`` first, then ``component.variable``); the rows
        done so far are on disk when a run fails.
    pool : InstancePool, optional
        Reuse instances kept from earlier runs (``fmi2Reset``) and keep this run's.

    Returns
    -------
    SimulationResult

    Raises
    ------
    CosimError
        A subclass naming component, variable and time: :class:`FmuLoadError`,
        :class:`UnknownVariableError`, :class:`ConnectionError_`, :class:`OrderError`,
        :class:`StepError`, :class:`NonFiniteOutputError`. Every FMU instance is
        terminated and freed first.
    """
    if not isinstance(options, SimulationOptions):
        raise TypeError("options must be a SimulationOptions")
    if not system.components:
        raise CosimError("the system has no components")
    names = system.expand_outputs(outputs)
    run = _Run(system, options, names, Path(csv_path) if csv_path is not None else None, pool)
    run.plan()
    return run.run(observer)
