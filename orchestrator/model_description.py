"""What the master reads from an FMU's model description: variables and their dependencies.

:func:`load_fmu_info` turns a ``.fmu`` file into an :class:`FmuInfo`: model name, GUID,
identifier, default step and a :class:`Variable` per model variable. It also reads the
``ModelStructure``'s output dependencies, which tell the master which outputs must be
read again after inputs are set (direct feedthrough, docs/timing.md): fmpy's parser maps
an absent ``dependencies`` attribute and an empty one to the same empty list, but FMI 2.0
gives them opposite meanings ("depends on every input" and "on none"), so the
attribute is read from the XML here.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

from fmus.errors import is_path

from .errors import FmuLoadError, UnknownVariableError, suggest

__all__ = ["Variable", "FmuInfo", "load_fmu_info", "NUMERIC", "RECORDABLE"]

PathLike = Union[str, Path]
#: types read and written through a numeric buffer (Enumeration as Integer)
NUMERIC = ("Real", "Integer", "Boolean")
#: types that can be recorded and connected
RECORDABLE = ("Real", "Integer", "Boolean", "Enumeration", "String")


@dataclass(frozen=True)
class Variable:
    """One model variable, as the master needs it."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: Optional[str]
    start: Optional[str]
    description: Optional[str]
    min: Optional[str] = None
    max: Optional[str] = None

    @property
    def buffer_type(self) -> str:
        """The FMI call family that reads and writes it: Enumeration goes through fmi2Get/SetInteger."""
        return "Integer" if self.type == "Enumeration" else self.type


@dataclass(frozen=True)
class FmuInfo:
    """An FMU's model description, as read by :func:`load_fmu_info`.

    Attributes
    ----------
    depends_on : dict
        Output name -> tuple of the input names its value depends on, or ``None`` for
        "every input" (an output listed without ``dependencies``, or not listed).
    """

    path: Optional[Path]
    model_name: str
    fmi_version: str
    guid: str
    model_identifier: str
    variables: dict  # name -> Variable
    default_step: Optional[float]
    description: Any  # the fmpy ModelDescription
    depends_on: dict = field(default_factory=dict)
    default_experiment: dict = field(default_factory=dict)
    can_get_set_state: bool = False

    def variable(self, component: str, name: str) -> Variable:
        var = self.variables.get(name)
        if var is None:
            raise UnknownVariableError(
                f"component {component!r} ({self.model_name}) has no variable {name!r}"
                + suggest(name, self.variables), component=component, variable=name)
        return var

    def inputs_of(self, output: str) -> Optional[tuple]:
        """The inputs ``output`` depends on (``None``: every input)."""
        return self.depends_on.get(output, None)


_INFO_CACHE: dict = {}


def _dependencies(root, variables: list) -> dict:
    """Output name -> inputs it depends on (None = all), from the XML's ModelStructure/Outputs."""
    out: dict = {}
    node = root.find("ModelStructure/Outputs")
    if node is None:
        return out
    for unknown in node.findall("Unknown"):
        index = int(unknown.get("index")) - 1
        name = variables[index].name
        deps = unknown.get("dependencies")
        if deps is None:
            out[name] = None
        else:
            names = []
            for i in deps.split():
                v = variables[int(i) - 1]
                if v.causality == "input":
                    names.append(v.name)
            out[name] = tuple(names)
    return out


def load_fmu_info(path: PathLike, component: str = "?") -> FmuInfo:
    """Read and check an FMU's model description (cached by path, size and modification time).

    Raises
    ------
    FmuLoadError
        If the file is missing, not a zip, has no valid model description, or is not a
        co-simulation FMU of FMI 2.0.
    """
    from fmpy.model_description import read_model_description

    if not is_path(path):
        raise FmuLoadError(f"component {component!r}: the FMU's path must be a file name (str or Path), not "
                           f"{type(path).__name__}", component=component)
    path = Path(path).resolve()
    if not path.is_file():
        what = "is a folder, not an .fmu file" if path.is_dir() else "does not exist"
        raise FmuLoadError(f"component {component!r}: FMU file {path} {what}", component=component)
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key in _INFO_CACHE:
        return _INFO_CACHE[key]
    if not zipfile.is_zipfile(path):
        raise FmuLoadError(f"component {component!r}: {path} is not an FMU (not a zip archive)",
                           component=component)
    from .archives import ArchiveError, parse_xml, read_member

    try:
        xml = read_member(path, "modelDescription.xml")
        root = parse_xml(xml, f"the model description of {path}")  # refuses DTDs and entities
    except ArchiveError as exc:
        raise FmuLoadError(f"component {component!r}: {exc}", component=component) from None
    # what fmpy reads in ways that fail with its internals' messages: said here in the file's terms
    if root.tag != "fmiModelDescription":
        raise FmuLoadError(f"component {component!r}: the model description of {path} has the root element "
                           f"<{root.tag}>, not <fmiModelDescription>: not an FMU's", component=component)
    version = root.get("fmiVersion")
    if version is None:
        raise FmuLoadError(f"component {component!r}: the model description of {path} has no fmiVersion",
                           component=component)
    if not version.startswith("2."):
        raise FmuLoadError(f"component {component!r}: {path} is an FMI {version} FMU; this master runs FMI 2.0 "
                           "co-simulation FMUs", component=component)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for a bad model description
        raise FmuLoadError(f"component {component!r}: cannot read the model description of {path}: {exc}",
                           component=component) from exc
    if md.fmiVersion != "2.0":
        raise FmuLoadError(f"component {component!r}: {path} is an FMI {md.fmiVersion} FMU; "
                           "this master runs FMI 2.0 co-simulation FMUs", component=component)
    if md.coSimulation is None:
        raise FmuLoadError(f"component {component!r}: {path} has no co-simulation interface",
                           component=component)
    variables = {}
    ordered = []
    for v in md.modelVariables:
        unit = v.unit
        if unit is None and v.declaredType is not None:
            unit = getattr(v.declaredType, "unit", None)
        var = Variable(v.name, int(v.valueReference), v.type, v.causality, v.variability, unit, v.start,
                       v.description, getattr(v, "min", None), getattr(v, "max", None))
        variables[v.name] = var
        ordered.append(var)
    try:
        depends_on = _dependencies(root, ordered)
    except (ValueError, IndexError, TypeError) as exc:
        raise FmuLoadError(f"component {component!r}: the ModelStructure of {path} is malformed: {exc}",
                           component=component) from exc
    de = md.defaultExperiment
    experiment = {}
    if de is not None:
        for attr, key_ in (("startTime", "start_time"), ("stopTime", "stop_time"), ("stepSize", "step"),
                           ("tolerance", "tolerance")):
            value = getattr(de, attr, None)
            if value not in (None, ""):
                experiment[key_] = float(value)
    step = experiment.get("step")
    info = FmuInfo(path, md.modelName, md.fmiVersion, md.guid, md.coSimulation.modelIdentifier, variables,
                   step if step else None, md, depends_on, experiment,
                   bool(getattr(md.coSimulation, "canGetAndSetFMUstate", False)))
    _INFO_CACHE[key] = info
    return info
