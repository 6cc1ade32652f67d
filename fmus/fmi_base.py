"""The thin FMI layer shared by our three pythonfmu slaves.

A component's slave class derives from :class:`ComponentSlave`, declares its variables
with :meth:`ComponentSlave.add_input`, :meth:`add_output` and :meth:`add_parameter`
(every variable with a unit and a description), and implements
:meth:`initialize_component` (check parameters, build the numerical core) and
:meth:`step_component` (one communication step). Values live in attributes named as
the variables, which is how pythonfmu reads and writes them.

This base also mends what pythonfmu's model description lacks, so every FMU passes
``fmpy validate`` with no message: a ``UnitDefinitions`` element for the units used
(with ``deg`` and ``deg/s`` display units) and the ``InitialUnknowns`` of the
ModelStructure.

Errors: pythonfmu (0.7) turns any Python exception into ``fmi2Fatal`` and has no way
to return ``fmi2Error`` from Python. The base therefore logs the plain message first
(category ``logStatusError``, so the host shows one readable line naming the
parameter or the time) and then re-raises.
"""

from __future__ import annotations

import copy
import math
import operator
import pickle
import traceback
from typing import Optional, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

__all__ = ["ComponentSlave", "UNIT_DEFINITIONS", "FmiUsageError"]

# pythonfmu 0.7's handle_py_exception releases its references to the slave class, the
# instance and its log queue, and the instance's destructor releases them once more: one
# release too many per exception, which frees live objects and later crashes the host in
# the garbage collector. Under pythonfmu's binary (``runtime="pythonfmu"`` builds, kept for
# comparisons) each exception that leaves a slave therefore leaves one extra reference to
# each of the three here (a small, deliberate leak per failure). The project's own runtime
# (fmus/runtime) releases nothing twice and marks its instances (``_airbearing_runtime``):
# nothing is kept for them, so a host that sees many failures does not grow.
_RELEASED_BY_PYTHONFMU: list = []


class FmiUsageError(ValueError):
    """A call FMI 2.0 does not allow on a variable (an output set; a fixed parameter set after
    ``fmi2ExitInitializationMode``; a value reference of no variable): ``fmi2Error`` with this
    message, and the project's runtime leaves the instance in its state (``keeps_fmu_state``)."""

    keeps_fmu_state = True

_DEG = 180.0 / math.pi

#: name -> (BaseUnit attributes, display units {name: factor}); SI exponents, FMI 2.0 section 2.2.2
UNIT_DEFINITIONS: dict[str, tuple[dict[str, str], dict[str, float]]] = {
    "1": ({}, {}),
    "s": ({"s": "1"}, {}),
    "rad": ({"rad": "1"}, {"deg": _DEG}),
    "rad/s": ({"rad": "1", "s": "-1"}, {"deg/s": _DEG}),
    "rad/s/sqrt(s)": ({}, {}),  # bias random walk: the SI exponent -1.5 is not an integer
    "N.m": ({"kg": "1", "m": "2", "s": "-2"}, {}),
    "kg.m2": ({"kg": "1", "m": "2"}, {}),
    "g": ({"m": "1", "s": "-2", "factor": "9.80665"}, {}),
    "nT": ({"kg": "1", "s": "-2", "A": "-1", "factor": "1e-9"}, {}),
    # gas accounting and the laws' parameters (issue #20)
    "1/rad": ({"rad": "-1"}, {}),
    "kg": ({"kg": "1"}, {}),
    "kg/s": ({"kg": "1", "s": "-1"}, {}),
    "Pa": ({"kg": "1", "m": "-1", "s": "-2"}, {"bar": 1e-5}),
    "K": ({"K": "1"}, {}),
    "m": ({"m": "1"}, {}),
    "m3": ({"m": "3"}, {}),
}


class ComponentSlave(Fmi2Slave):
    """Base of the project's pythonfmu slaves (abstract: no ``do_step`` of its own)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._unit_of: dict[str, str] = {}  # variable name -> unit (pythonfmu 0.7 has no unit field)
        self._depends_on: dict[str, Optional[tuple]] = {}  # output name -> inputs it depends on (None: all)
        self.__dict__["_stepping"] = False  # after fmi2ExitInitializationMode (a saved FMU state holds it too)

    # -- declaration ---------------------------------------------------------------
    def _declare(self, var, unit: Optional[str]) -> None:
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit {unit!r} of {var.name} is not in UNIT_DEFINITIONS")
            self._unit_of[var.name] = unit
        self.register_variable(var)

    def add_input(self, name: str, start: float, unit: str, description: str) -> None:
        """Declare a continuous Real input with its start value."""
        setattr(self, name, float(start))
        self._declare(
            Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                 description=description, start=float(start)),
            unit,
        )

    def add_output(self, name: str, unit: str, description: str, start: float = 0.0,
                   kind: str = "Real", depends_on: Optional[Sequence[str]] = ()) -> None:
        """Declare an output (calculated at initialisation, so listed in InitialUnknowns).

        ``depends_on`` names the inputs the output's value at a communication point is
        computed from (direct feedthrough, docs/timing.md); ``()`` (the default) means
        none, ``None`` every input. It is written as the output's ``dependencies`` in the
        model description's ``ModelStructure``.
        """
        self._depends_on[name] = None if depends_on is None else tuple(depends_on)
        if kind == "Real":
            setattr(self, name, float(start))
            var = Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                       description=description)
        elif kind == "Integer":
            setattr(self, name, int(start))
            var = Integer(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                          description=description)
            unit = None
        else:
            raise ValueError(f"output kind {kind!r} is not Real or Integer")
        self._declare(var, unit)

    def add_parameter(self, name: str, start, unit: Optional[str], description: str,
                      kind: str = "Real") -> None:
        """Declare a fixed parameter (Real, Integer or String) with its start value."""
        common = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                      description=description, initial=Fmi2Initial.exact)
        if kind == "Real":
            setattr(self, name, float(start))
            var = Real(name, start=float(start), **common)
        elif kind == "Integer":
            setattr(self, name, int(start))
            var = Integer(name, start=int(start), **common)
            unit = None
        elif kind == "String":
            setattr(self, name, str(start))
            var = String(name, start=str(start), **common)
            unit = None
        else:
            raise ValueError(f"parameter kind {kind!r} is not Real, Integer or String")
        self._declare(var, unit)

    # -- life cycle ----------------------------------------------------------------
    def initialize_component(self) -> None:
        """Check the parameters and build the numerical core (override)."""

    def step_component(self, current_time: float, step_size: float) -> None:
        """Advance one communication step (override)."""
        raise NotImplementedError

    def exit_initialization_mode(self) -> None:
        try:
            self.initialize_component()
        except Exception as exc:
            self._report(exc, "initialisation")
            raise
        self._enter_phase(True)  # fixed parameters can no longer be set (_check_settable)

    def _enter_phase(self, stepping: bool) -> None:
        """Before (False) or after (True) initialisation: the Real setters, checked by :meth:`_check_settable`
        for the phase they were built in, are built again."""
        self.__dict__["_stepping"] = stepping
        tables = self.__dict__.get("_vr_tables")
        if tables is not None:
            tables[2].clear()

    def _check_settable(self, vrs, fn: str) -> None:
        """FMI 2.0 (section 2.2.7): an output is never set, a fixed parameter only before
        ``fmi2ExitInitializationMode`` (the core is built from it there; a later value would be
        read back but not used); a value reference must name a variable of this FMU."""
        stepping = self.__dict__.get("_stepping", False)
        model = type(self).__name__
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                raise FmiUsageError(f"{fn}: value reference {vr} is not a variable of {model}")
            if var.causality == Fmi2Causality.output:
                raise FmiUsageError(f"{fn}: {var.name} is an output of {model}; it cannot be set")
            if stepping and var.causality != Fmi2Causality.input and var.variability != Fmi2Variability.tunable:
                raise FmiUsageError(f"{fn}: {var.name} is a fixed parameter of {model}: set it before "
                                    "fmi2ExitInitializationMode (after fmi2Reset to change it for a new run)")

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            self.step_component(current_time, step_size)
        except Exception as exc:
            self._report(exc, f"the step at t = {current_time:.6g} s")
            raise
        return True

    # -- fast value access -----------------------------------------------------------
    # pythonfmu's get_real/set_real check each variable's type and call a closure per
    # value; with ~30 outputs read every step that is most of the FMI overhead. These
    # read and write the attributes by name through functions built once per tuple of
    # value references (a host asks for the same tuple at every step).
    def _tables(self) -> tuple[dict, dict, dict, dict, dict]:
        tables = self.__dict__.get("_vr_tables")
        if tables is None:
            real = {vr: v.name for vr, v in self.vars.items() if isinstance(v, Real)}
            integer = {vr: v.name for vr, v in self.vars.items() if isinstance(v, Integer)}
            tables = (real, {}, {}, integer, {})
            self.__dict__["_vr_tables"] = tables
        return tables

    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get(vrs, 0, float) or self._get_checked(vrs, super().get_real, "fmi2GetReal")  # (non-Real: raises)

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get(vrs, 3, int) or self._get_checked(vrs, super().get_integer, "fmi2GetInteger")

    def _get_checked(self, vrs, get, fn: str):
        unknown = [vr for vr in vrs if vr not in self.vars]
        if unknown:
            raise FmiUsageError(f"{fn}: value reference {unknown[0]} is not a variable of {type(self).__name__}")
        return get(vrs)

    def _get(self, vrs: list[int], table: int, cast) -> list | None:
        """The values through a getter cached per tuple of references; None if one is of another type."""
        tables = self.__dict__.get("_vr_tables") or self._tables()
        key = tuple(vrs)
        getters = tables[table + 1]
        getter = getters.get(key)
        if getter is None:
            names_by_vr = tables[table]
            try:
                names = tuple(names_by_vr[vr] for vr in key)
            except KeyError:
                return None
            getter = getters[key] = self._value_getter(names, cast)
        return getter(self)

    def _value_getter(self, names: tuple, cast):
        """``getter(slave) -> list`` of the values of the variables ``names``, each through ``cast``; built
        once per tuple of value references. This one reads the attributes; a slave whose outputs live in
        its core overrides it (the attributes stay what pythonfmu's own getters read)."""
        if len(names) == 1:
            return lambda obj, n=names[0]: [cast(getattr(obj, n))]
        if self._plain_attributes(names) and all(n in self.__dict__ for n in names):
            # plain instance attributes: read from the instance dictionary (no attribute lookup per name)
            pick = operator.itemgetter(*names)
            return lambda obj: list(map(cast, pick(obj.__dict__)))
        get = operator.attrgetter(*names)
        return lambda obj: list(map(cast, get(obj)))

    @classmethod
    def _plain_attributes(cls, names) -> bool:
        """Whether reading and writing ``names`` on an instance is a plain access to its ``__dict__``: no
        ``__getattribute__``/``__getattr__``/``__setattr__`` of the class's own, no property or other
        descriptor of those names."""
        return (cls.__getattribute__ is object.__getattribute__ and cls.__setattr__ is object.__setattr__
                and getattr(cls, "__getattr__", None) is None
                and not any(hasattr(type(getattr(cls, n, None)), "__get__") for n in names))

    @classmethod
    def _plain_stores(cls, names) -> bool:
        """Whether setting ``names`` on an instance is a plain store in its ``__dict__``: no ``__setattr__`` of
        the class's own, no property or other data descriptor of those names (a ``__getattr__`` plays no
        part: it is called by reads only)."""
        return cls.__setattr__ is object.__setattr__ and not any(hasattr(type(getattr(cls, n, None)), "__set__")
                                                                 for n in names)

    def inputs_set(self) -> None:
        """Called after every ``fmi2SetReal``/``fmi2SetInteger``: a slave whose outputs depend on
        its inputs (direct feedthrough, docs/timing.md) marks them out of date here (override)."""

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._check_settable(vrs, "fmi2SetInteger")
        super().set_integer(vrs, values)
        self.inputs_set()

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._check_settable(vrs, "fmi2SetBoolean")
        super().set_boolean(vrs, values)

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._check_settable(vrs, "fmi2SetString")
        super().set_string(vrs, values)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        tables = self.__dict__.get("_vr_tables") or self._tables()
        key = tuple(vrs)
        setters = tables[2]  # checked when built, for the phase (cleared by _enter_phase)
        setter = setters.get(key)
        if setter is None:
            self._check_settable(key, "fmi2SetReal")
            real = tables[0]
            names = [real.get(vr) for vr in key]
            if None in names:
                super().set_real(vrs, values)  # raises pythonfmu's TypeError for a non-Real reference
                self.inputs_set()
                return
            if type(self)._plain_stores(names):
                # no property, no __setattr__: setattr is a store in __dict__
                def setter(obj, values, names=tuple(names)):
                    obj.__dict__.update(zip(names, values))
            else:
                def setter(obj, values, names=tuple(names)):
                    for name, value in zip(names, values):
                        setattr(obj, name, value)
            setters[key] = setter
        setter(self, values)
        self.inputs_set()

    def _report(self, exc: Exception, where: str) -> None:
        """Log a failure as one readable line (and the traceback at debug level) before it is re-raised."""
        self.log(f"{self.instance_name}: {where} failed: {exc}", Fmi2Status.error)
        self.log(traceback.format_exc(), Fmi2Status.ok, category="logAll")
        self._keep_alive()

    # -- FMU state -----------------------------------------------------------------
    # pythonfmu saves only the registered variables; the cores hold more (covariance,
    # integrator state, the noise generator), so the whole instance dictionary is
    # saved, less pythonfmu's own bookkeeping (variable table with its closures, log).
    _NOT_STATE = ("vars", "log_queue", "_vr_tables")

    def _get_fmu_state(self) -> dict:
        try:
            state = {k: copy.deepcopy(v) for k, v in self.__dict__.items() if k not in self._NOT_STATE}
        except Exception:
            self._keep_alive()
            raise
        state["_owner"] = self  # for the static serialisers' error path; never saved
        state["_state_of"] = type(self).__name__  # a state is set into the FMU that saved it only
        return state

    def _set_fmu_state(self, state: dict) -> None:
        of = state.get("_state_of") if isinstance(state, dict) else None
        if of != type(self).__name__:
            raise FmiUsageError(f"fmi2SetFMUstate: the state is one of {of or 'another FMU'}, not of "
                                f"{type(self).__name__}: set a state into the FMU that saved it")
        try:
            for key, value in state.items():
                if key not in ("_owner", "_state_of"):
                    setattr(self, key, copy.deepcopy(value))
        except Exception:
            self._keep_alive()
            raise
        self._enter_phase(self.__dict__.get("_stepping", False))  # the saved state's phase

    @staticmethod
    def _fmu_state_to_bytes(state: dict) -> bytes:
        try:
            return pickle.dumps({k: v for k, v in state.items() if k != "_owner"},
                                protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:
            owner = state.get("_owner")
            if owner is not None:
                owner._keep_alive()
            raise

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict:
        return pickle.loads(state)

    def _keep_alive(self) -> None:
        """One more reference to what pythonfmu's binary releases once too often after an exception (none
        under the project's runtime, which marks its instances)."""
        if not self.__dict__.get("_airbearing_runtime", False):
            _RELEASED_BY_PYTHONFMU.append((type(self), self, self.log_queue))

    # -- model description ---------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] = None) -> Element:
        root = super().to_xml(model_options or {})
        cosim = root.find("CoSimulation")
        cosim.set("canGetAndSetFMUstate", "true")
        cosim.set("canSerializeFMUstate", "true")
        units = Element("UnitDefinitions")
        for name in dict.fromkeys(self._unit_of.values()):
            base, displays = UNIT_DEFINITIONS[name]
            unit = SubElement(units, "Unit", name=name)
            if base:
                SubElement(unit, "BaseUnit", base)
            for display, factor in displays.items():
                SubElement(unit, "DisplayUnit", name=display, factor=repr(factor))
        # FMI 2.0 order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, ...
        root.insert(1, units)
        for node in root.find("ModelVariables"):
            unit = self._unit_of.get(node.get("name"))
            if unit is not None:
                real = node.find("Real")
                real.set("unit", unit)
                if UNIT_DEFINITIONS[unit][1]:
                    real.set("displayUnit", next(iter(UNIT_DEFINITIONS[unit][1])))
        # ModelStructure: pythonfmu lists the outputs with no dependencies, which FMI 2.0
        # reads as "depends on every input"; ours state them (docs/timing.md)
        structure = root.find("ModelStructure")
        index_of = {v.name: i for i, v in enumerate(self.vars.values(), start=1)}
        inputs = [v.name for v in self.vars.values() if v.causality == Fmi2Causality.input]

        def dependencies(name: str) -> str:
            deps = self._depends_on.get(name, None)
            deps = inputs if deps is None else deps
            for dep in deps:
                if dep not in index_of or dep not in inputs:
                    raise KeyError(f"output {name} depends on {dep!r}, which is not an input")
            return " ".join(str(index_of[d]) for d in sorted(deps, key=index_of.get))

        outputs = structure.find("Outputs")
        if outputs is not None:
            by_index = {i: v for i, v in enumerate(self.vars.values(), start=1)}
            for node in outputs:
                node.set("dependencies", dependencies(by_index[int(node.get("index"))].name))
        initial = [(i, v) for i, v in enumerate(self.vars.values(), start=1)
                   if v.causality == Fmi2Causality.output and v.initial in (None, Fmi2Initial.calculated,
                                                                            Fmi2Initial.approx)]
        if initial:
            node = SubElement(structure, "InitialUnknowns")
            for index, v in initial:
                SubElement(node, "Unknown", index=str(index), dependencies=dependencies(v.name))
        return root
