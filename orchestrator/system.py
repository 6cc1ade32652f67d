"""The system: components (FMU instances and signal tables) and their connections.

A :class:`System` is checked against the FMUs' model descriptions as it is built: every
parameter against its variable's type, every connection for causality, type and unit.
It holds no FMU instance; :func:`orchestrator.execution.simulate` runs it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Union

import numpy as np

from fmus.errors import is_flag

from .errors import ConnectionError_, ParameterValueError, SystemDefinitionError, UnknownComponentError, UnknownVariableError, suggest
from .model_description import RECORDABLE, FmuInfo, Variable, load_fmu_info

__all__ = ["System", "Component", "SignalTable", "Connection", "split_name"]

PathLike = Union[str, Path]
Value = Union[float, int, bool, str]
# (from type, to type) allowed with convert=True
_CONVERSIONS = {("Integer", "Real"), ("Boolean", "Real"), ("Boolean", "Integer"), ("Integer", "Boolean"),
                ("Enumeration", "Integer"), ("Integer", "Enumeration"), ("Enumeration", "Real")}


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
    nonfinite_ok : bool
        Its Real outputs may be NaN or infinite and are passed on as they are (a recording's
        missing samples); the others' are refused when ``check_finite`` is on. Not written
        to SSP.
    isolate : bool
        Run its FMU in a worker process of its own (docs/isolation.md): a crash, an
        ``os._exit`` or a hang in it becomes an :class:`~orchestrator.errors.IsolatedFmuError`
        naming it, the call and the time. Results are the same bit for bit. Not written to SSP.
    """

    name: str
    path: Path
    parameters: dict = field(default_factory=dict)
    nonfinite_ok: bool = False
    isolate: bool = False


@dataclass
class SignalTable(Component):
    """Recorded signals as the Real outputs of a component without an FMU (:meth:`System.add_table`).

    ``doStep(t)`` shows the latest sample at or before ``t`` (within ``1e-9 |t|``, at most a quarter of the
    shortest step), held until
    the next step; before the first sample the first, after the last the last.

    Attributes
    ----------
    time : ndarray (N,)
        Strictly increasing time stamps in s.
    values : ndarray (N, m)
        One column per output, in the order of ``info.variables``.
    info : FmuInfo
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


def split_name(name: str) -> tuple[str, str]:
    if not isinstance(name, str):
        raise UnknownVariableError(f"{name!r} ({type(name).__name__}) is not a name: give a string of the form "
                                   "'component.variable'", variable=str(name))
    comp, dot, var = name.partition(".")
    if not dot or not comp or not var:
        raise UnknownVariableError(f"{name!r} is not of the form 'component.variable'", variable=name)
    return comp, var


def _check_new_name(name: object, components: Mapping[str, Component]) -> None:
    """A new component's name: a non-empty string without '.', not in the system yet."""
    if not isinstance(name, str) or not name or "." in name:
        raise SystemDefinitionError(f"component name {name!r} must be a non-empty string and contain no '.'")
    if name in components:
        raise SystemDefinitionError(f"component {name!r} is already in the system")


def _check_flags(where: str, **flags: object) -> None:
    """True or False only: a string such as 'no' would be true."""
    for option, value in flags.items():
        if not is_flag(value):
            raise SystemDefinitionError(f"{where}: {option} = {value!r} is not allowed: it must be True or False")


def _check_mapping(where: str, option: str, value: object, what: str) -> None:
    if value is not None and not isinstance(value, Mapping):
        raise SystemDefinitionError(f"{where}: {option} must be a mapping of {what} (a dict), not "
                                    f"{type(value).__name__}")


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
                      nonfinite_ok: bool = False, isolate: bool = False) -> Component:
        """Add an FMU instance.

        Parameters
        ----------
        name : str
            Instance name (no dots).
        path : path
            The ``.fmu`` file; read at once (missing or corrupt files raise here).
        parameters : mapping, optional
            Start values by variable name.
        nonfinite_ok : bool
            Pass its NaN or infinite Real outputs on instead of stopping the run (see
            :class:`Component`).
        isolate : bool
            Run its FMU in a worker process of its own (see :class:`Component`).

        Raises
        ------
        FmuLoadError, UnknownVariableError, ValueError
        """
        _check_new_name(name, self.components)
        _check_flags(f"component {name!r}", nonfinite_ok=nonfinite_ok, isolate=isolate)
        _check_mapping(f"component {name!r}", "parameters", parameters, "variable names to start values")
        info = load_fmu_info(path, name)
        comp = Component(name, info.path, {}, bool(nonfinite_ok), bool(isolate))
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
        _check_new_name(name, self.components)
        _check_flags(f"table {name!r}", nonfinite_ok=nonfinite_ok)
        _check_mapping(f"table {name!r}", "columns", columns, "output names to values")
        _check_mapping(f"table {name!r}", "units", units, "output names to units")
        try:
            t = np.asarray(time, dtype=float)
        except (TypeError, ValueError):
            t = np.empty((0, 0))  # refused below, naming the time stamps
        if t.ndim != 1 or len(t) == 0 or not np.isfinite(t).all() or np.any(np.diff(t) <= 0.0):
            raise SystemDefinitionError(f"table {name!r}: the time stamps must be a non-empty, finite, strictly increasing "
                             "1-D sequence")
        if not columns:
            raise SystemDefinitionError(f"table {name!r} has no columns")
        units = dict(units or {})
        variables, data = {}, []
        for j, (col, values) in enumerate(columns.items()):
            try:
                v = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                raise SystemDefinitionError(f"table {name!r}: column {col!r} must hold numbers "
                                            f"({str(values)[:40]!r} does not)") from None
            if not isinstance(col, str) or not col or "." in col or v.shape != t.shape:
                raise SystemDefinitionError(f"table {name!r}: column {col!r} must be named without '.' and have "
                                 f"{len(t)} values (has shape {v.shape})")
            variables[col] = Variable(col, j, "Real", "output", "discrete", units.get(col), None, None)
            data.append(v)
        info = FmuInfo(None, description or f"signal table {name}", "table", "", "", variables, None, None,
                       {col: () for col in variables})
        comp = SignalTable(name, None, {}, bool(nonfinite_ok), time=t, values=np.column_stack(data), info=info)
        self.components[name] = comp
        return comp

    def set_parameter(self, name: str, value: Value) -> None:
        """Set one start value by ``"component.variable"``."""
        comp_name, var = split_name(name)
        comp = self.component(comp_name)
        self._set_parameter(comp, self.info(comp_name), var, value)

    def set_parameters(self, values: Mapping[str, Value]) -> None:
        """Set start values by ``"component.variable"`` (scenario-level overrides)."""
        _check_mapping("set_parameters", "values", values, "'component.variable' names to start values")
        for name, value in values.items():
            self.set_parameter(name, value)

    def replace_fmu(self, name: str, path: PathLike) -> None:
        """Swap a component's FMU; parameters and connections are checked again against the new one."""
        comp = self.component(name)
        if isinstance(comp, SignalTable):
            raise SystemDefinitionError(f"component {name!r} is a signal table, not an FMU: remove it and add the FMU instead")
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
        sc, sv = split_name(start)
        ec, ev = split_name(end)
        _check_flags(f"connection {start} -> {end}", convert=convert, feedback=feedback)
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

    def info(self, name: str) -> FmuInfo:
        """The model description of a component's FMU (a table's outputs for a :class:`SignalTable`)."""
        comp = self.component(name)
        return comp.info if isinstance(comp, SignalTable) else load_fmu_info(comp.path, name)

    def variable(self, name: str) -> Variable:
        """A variable by ``"component.variable"``."""
        comp, var = split_name(name)
        return self.info(comp).variable(comp, var)

    def outputs_of(self, name: str) -> list[str]:
        """All numeric outputs of a component as ``"component.variable"``."""
        info = self.info(name)
        return [f"{name}.{v.name}" for v in info.variables.values()
                if v.causality == "output" and v.type in RECORDABLE]

    def expand_outputs(self, outputs: Optional[Iterable[str]]) -> list[str]:
        """Expand ``"component.*"`` and check names; ``None`` means every output of every component."""
        if outputs is None:
            outputs = [f"{c}.*" for c in self.components]
        names: list[str] = []
        for item in outputs:
            comp, var = split_name(item)
            if var == "*":
                self.component(comp)
                names += self.outputs_of(comp)
            else:
                v = self.variable(item)
                if v.type not in RECORDABLE:
                    raise UnknownVariableError(f"{item} is a {v.type}; only Real, Integer, Boolean, Enumeration "
                                               "and String variables can be recorded", component=comp, variable=var)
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
    def _set_parameter(self, comp: Component, info: FmuInfo, var: str, value: Value) -> None:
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
        if sv.type not in RECORDABLE or ev.type not in RECORDABLE:
            raise ConnectionError_(f"cannot connect {conn}: only Real, Integer, Boolean, Enumeration and String "
                                   "variables can be "
                                   f"connected ({conn.start} is {sv.type}, {conn.end} is {ev.type})", **where)
        if sv.type != ev.type:
            if (sv.type, ev.type) not in _CONVERSIONS:
                raise ConnectionError_(f"cannot connect {conn}: type mismatch, {conn.start} is {sv.type} and "
                                       f"{conn.end} is {ev.type}, and that conversion is not offered", **where)
            if not conn.convert:
                raise ConnectionError_(f"cannot connect {conn}: type mismatch, {conn.start} is {sv.type} and "
                                       f"{conn.end} is {ev.type}; mark the connection as converting to convert explicitly "
                                       f"(a scenario's convert = [\"{conn.end}\", ...]; System.connect(..., "
                                       "convert=True); in an SSP, a cosim:Connection with convert=\"true\" in its "
                                       "org.airbearing.cosim annotation)",
                                       **where)
        if sv.unit and ev.unit and sv.unit != ev.unit:
            raise ConnectionError_(f"cannot connect {conn}: unit mismatch, {conn.start} is in {sv.unit!r} and "
                                   f"{conn.end} in {ev.unit!r}", **where)


_INT32 = (-2**31, 2**31 - 1)


def _check_range(component: str, v: Variable, value: float) -> None:
    """The variable's declared ``min``/``max`` (model description), when it has them."""
    for bound, ok in ((v.min, lambda b: value >= b), (v.max, lambda b: value <= b)):
        if bound in (None, ""):
            continue
        try:
            b = float(bound)
        except ValueError:
            continue
        if not ok(b):
            raise ParameterValueError(f"{component}.{v.name} = {value!r} is outside the range the FMU declares "
                                      f"({v.min if v.min not in (None, '') else '-inf'} .. "
                                      f"{v.max if v.max not in (None, '') else 'inf'})",
                                      component=component, variable=v.name)


_NUMBER_FIRST = re.compile(r"^\s*[-+]?(\d|\.\d)")


def _check_value(component: str, v: Variable, value: Value) -> Value:
    where = dict(component=component, variable=v.name)
    bad = f"{component}.{v.name} is {v.type}; {value!r} ({type(value).__name__}) does not fit"
    if isinstance(value, str) and v.type == "Real" and _NUMBER_FIRST.match(value):
        from .scenario import QUANTITY_UNITS

        # a number with a unit the scenario does not read ('-50 degrees', '2.21 kg')
        bad = (f"{component}.{v.name} is {v.type}{f' in {v.unit}' if v.unit else ''}; {value!r} is not a number: "
               f"give it in SI, or as a number with one of the units {', '.join(QUANTITY_UNITS)} (as '1.5 deg')")
    unit = getattr(value, "unit", None)  # a scenario.Quantity: a number given with a unit
    if unit is not None:
        if v.type != "Real":
            raise UnknownVariableError(f"{component}.{v.name} is {v.type}; {value.text!r} is a quantity in {unit}, "
                                       "not a whole number", **where)
        if v.unit and v.unit != unit:
            raise ParameterValueError(f"{component}.{v.name} is in {v.unit}; {value.text!r} is in {unit}: give it "
                                      f"in {v.unit} (or with a unit of that kind)", **where)
    if v.type == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise UnknownVariableError(bad, **where)
        value = float(value)
        _check_range(component, v, value)
        return value
    if v.type in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            if isinstance(value, (float, np.floating)) and float(value).is_integer():
                value = int(value)
            else:
                raise UnknownVariableError(bad, **where)
        value = int(value)
        if not _INT32[0] <= value <= _INT32[1]:
            raise ParameterValueError(f"{component}.{v.name} = {value} does not fit an FMI {v.type} (32 bits: "
                                      f"{_INT32[0]} .. {_INT32[1]})", **where)
        _check_range(component, v, value)
        return value
    if v.type == "Boolean":
        if not isinstance(value, (bool, np.bool_)):
            raise UnknownVariableError(bad, **where)
        return bool(value)
    if v.type == "String":
        if not isinstance(value, str):
            raise UnknownVariableError(bad, **where)
        return value
    raise UnknownVariableError(f"{component}.{v.name} has type {v.type}, which cannot be set", **where)
