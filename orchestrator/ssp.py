"""Read and write SSP 1.0 files (``.ssp``: a zip of ``SystemStructure.ssd`` and ``resources/``).

What is written, so the system opens in other SSP tools (libcosim, FMPy):

* ``ssd:SystemStructureDescription version="1.0"`` with one ``ssd:System``;
* per component an ``ssd:Component type="application/x-fmu-sharedlibrary"
  source="resources/<file>.fmu"`` listing its inputs, outputs and parameters as
  ``ssd:Connector`` elements (kind and type, with unit, from the FMU's model description);
* its start values as ``resources/<component>.ssv`` (``ssv:ParameterSet``) bound with
  ``ssd:ParameterBinding`` (or inline ``ssd:ParameterValues`` with ``inline=True``);
* ``ssd:Connections``; ``ssd:Units`` for every unit used;
* ``ssd:DefaultExperiment startTime stopTime`` with the step size in annotations: libcosim's
  ``com.opensimulationplatform`` ``osp:FixedStepAlgorithm baseStepSize`` and ours,
  ``org.airbearing.cosim`` (step, algorithm, order, feedback and conversion flags).

The reader accepts what the writer writes and plain SSP 1.0 files from other tools
(parameter bindings in ``.ssv`` files or inline; connections; default experiment).
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union
from xml.etree import ElementTree as ET

from .archives import ArchiveError, parse_xml, remove_folder, safe_extract, temporary_folder
from fmus.errors import is_path

from .errors import FmuLoadError, SspError, suggest
from .execution import OptionsError
from .master import SignalTable, SimulationOptions, System

__all__ = ["write_ssp", "read_ssp", "SspContent", "NS"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "cosim": "urn:airbearing:cosim",
}
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)

_OUR_ANNOTATION = "org.airbearing.cosim"
_OSP_ANNOTATION = "com.opensimulationplatform"


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _osp_step_literal(step: float) -> str:
    """``baseStepSize`` for libcosim: a double that libcosim turns into the intended nanoseconds.

    libcosim converts seconds to its integer-nanosecond ``duration`` with
    ``std::chrono::duration_cast``, which truncates: ``0.00013`` (a double just below
    130 us) would become 129999 ns. This returns the nearest double at or above ``step``
    whose truncated nanoseconds equal ``round(step * 1e9)``; for steps such as 0.05 that is
    ``repr(step)`` itself. Our own annotation keeps the exact step.
    """
    import math

    target = round(float(step) * 1e9)
    value = float(step)
    for _ in range(8):
        if int(value * 1e9) >= target:
            break
        value = math.nextafter(value, math.inf)
    return repr(value)


def _literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


@dataclass
class SspContent:
    """What :func:`read_ssp` returns.

    Attributes
    ----------
    system : System
        Components (FMUs extracted to ``folder``), parameters, connections.
    options : SimulationOptions or None
        From the default experiment and annotations (``None`` without a stop time).
    folder : Path
        Where the archive was extracted (kept; the FMU paths point into it).
    """

    system: System
    options: Optional[SimulationOptions]
    folder: Path


def write_ssp(system: System, path: Union[str, Path], options: Optional[SimulationOptions] = None,
              name: str = "system", inline: bool = False) -> Path:
    """Write a system (and its default experiment) as an ``.ssp`` file.

    Parameters
    ----------
    system : System
    path : path
        The ``.ssp`` to write.
    options : SimulationOptions, optional
        Written as the default experiment and annotations.
    name : str
        Name of the ``ssd:System``.
    inline : bool
        Write start values inline as ``ssd:ParameterValues`` instead of ``.ssv`` files.

    Returns
    -------
    Path
    """
    if not isinstance(system, System):
        raise TypeError(f"write_ssp needs a System, not {type(system).__name__}")
    if not is_path(path):
        raise SspError(f"write_ssp needs the SSP file's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    system.check()
    tables = [c.name for c in system.components.values() if isinstance(c, SignalTable)]
    if tables:
        raise SspError(f"component {tables[0]!r} is a signal table (data, not an FMU) and SSP holds FMUs: "
                       "use an FMU that plays the data (e.g. the RecordingPlayer) to exchange this system")
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name,
                                                                "generationTool": "airbearing orchestrator"})
    sysel = ET.SubElement(root, _q("ssd", "System"), {"name": name})
    elements = ET.SubElement(sysel, _q("ssd", "Elements"))
    files: dict[Path, str] = {}  # FMU file -> resources/name.fmu
    ssv_files: dict[str, bytes] = {}
    units: dict[str, object] = {}
    for comp in system.components.values():
        info = system.info(comp.name)
        if info.path not in files:
            stem, n = info.path.stem, 1
            while f"resources/{stem}.fmu" in files.values():
                n += 1
                stem = f"{info.path.stem}_{n}"
            files[info.path] = f"resources/{stem}.fmu"
        cel = ET.SubElement(elements, _q("ssd", "Component"), {
            "name": comp.name, "type": "application/x-fmu-sharedlibrary", "source": files[info.path]})
        conns = ET.SubElement(cel, _q("ssd", "Connectors"))
        for v in info.variables.values():
            if v.causality not in ("input", "output", "parameter") or v.type not in (
                    "Real", "Integer", "Boolean", "String"):
                continue
            cn = ET.SubElement(conns, _q("ssd", "Connector"), {"name": v.name, "kind": v.causality})
            attrs = {}
            if v.type == "Real" and v.unit:
                attrs["unit"] = v.unit
                for u in info.description.unitDefinitions:
                    if u.name == v.unit:
                        units.setdefault(v.unit, u)
                units.setdefault(v.unit, None)
            ET.SubElement(cn, _q("ssc", v.type), attrs)
        if comp.parameters:
            bindings = ET.SubElement(cel, _q("ssd", "ParameterBindings"))
            pset = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": comp.name})
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for var, value in comp.parameters.items():
                v = info.variables[var]
                if isinstance(value, float) and not math.isfinite(value):  # xs:double has no nan, libcosim reads none
                    raise SspError(f"{comp.name}.{var} = {value!r} cannot be written into an SSP file: its parameter "
                                   "values are finite numbers; give a finite value")
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": var})
                typ = "Integer" if v.type == "Enumeration" else v.type
                attrs = {"value": _literal(value)}
                if typ == "Real" and v.unit:
                    attrs["unit"] = v.unit
                ET.SubElement(p, _q("ssv", typ), attrs)
            if inline:
                binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
                ET.SubElement(ET.SubElement(binding, _q("ssd", "ParameterValues")), pset.tag, pset.attrib).extend(
                    list(pset))
            else:
                src = f"resources/{comp.name}.ssv"
                ET.SubElement(bindings, _q("ssd", "ParameterBinding"), {"source": src})
                ssv_files[src] = ET.tostring(pset, encoding="utf-8", xml_declaration=True)
    if system.connections:
        cs = ET.SubElement(sysel, _q("ssd", "Connections"))
        for c in system.connections:
            ET.SubElement(cs, _q("ssd", "Connection"), {
                "startElement": c.start_component, "startConnector": c.start_variable,
                "endElement": c.end_component, "endConnector": c.end_variable})
    # our annotation: what SSP has no element for
    ann = ET.SubElement(ET.SubElement(sysel, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": _OUR_ANNOTATION})
    master = ET.SubElement(ann, _q("cosim", "Master"))
    for c in system.connections:
        if c.feedback or c.convert:
            ET.SubElement(master, _q("cosim", "Connection"), {
                "start": c.start, "end": c.end, "feedback": _literal(c.feedback), "convert": _literal(c.convert)})
    if units:
        uel = ET.SubElement(root, _q("ssd", "Units"))
        for uname, u in units.items():
            ue = ET.SubElement(uel, _q("ssc", "Unit"), {"name": uname})
            base = {}
            if u is not None and u.baseUnit is not None:
                for key in ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset"):
                    val = getattr(u.baseUnit, key, None)
                    if val not in (None, 0, 0.0) and not (key == "factor" and float(val) == 1.0):
                        base[key] = _literal(val)
            ET.SubElement(ue, _q("ssc", "BaseUnit"), base)
    if options is not None:
        de = ET.SubElement(root, _q("ssd", "DefaultExperiment"), {
            "startTime": repr(float(options.start_time)), "stopTime": repr(float(options.stop_time))})
        anns = ET.SubElement(de, _q("ssd", "Annotations"))
        osp = ET.SubElement(anns, _q("ssc", "Annotation"), {"type": _OSP_ANNOTATION})
        alg = ET.SubElement(osp, _q("osp", "Algorithm"))
        ET.SubElement(alg, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": _osp_step_literal(options.step)})
        ours = ET.SubElement(anns, _q("ssc", "Annotation"), {"type": _OUR_ANNOTATION})
        attrs = {"step": repr(float(options.step)), "algorithm": options.algorithm}
        if options.order:
            attrs["order"] = " ".join(options.order)
        ET.SubElement(ours, _q("cosim", "Experiment"), attrs)
    ET.indent(root)
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ET.tostring(root, encoding="utf-8", xml_declaration=True))
        for fmu, arc in files.items():
            z.write(fmu, arc)
        for arc, data in ssv_files.items():
            z.writestr(arc, data)
    tmp.replace(path)
    return path


def _parse_value(typ: str, value: str, where: str):
    try:
        if typ == "Real":
            return float(value)
        if typ in ("Integer", "Enumeration"):
            return int(value)
        if typ == "Boolean":
            if value in ("true", "1"):
                return True
            if value in ("false", "0"):
                return False
            raise ValueError(value)
        return value
    except ValueError:
        raise SspError(f"{where}: {value!r} is not a {typ}") from None


def _parameters(pset: ET.Element, where: str) -> dict:
    out = {}
    for p in pset.iter(_q("ssv", "Parameter")):
        for typ in ("Real", "Integer", "Boolean", "String", "Enumeration"):
            node = p.find(_q("ssv", typ))
            if node is not None:
                out[p.get("name")] = _parse_value(typ, node.get("value"), f"{where}: parameter {p.get('name')}")
                break
    return out


def check_ssp_sources(path: Union[str, Path]) -> list[tuple[str, str]]:
    """The components of an ``.ssp`` archive as ``(name, source)``, each source checked to be a member of it.

    For a host that opens the SSP itself (libcosim): refuses absolute paths, ``..`` and
    sources the archive does not hold, as :func:`read_ssp` does.

    Raises
    ------
    SspError
    """
    from posixpath import normpath

    from .archives import check_archive, read_member

    path = Path(path)
    try:
        members = {i.filename for i in check_archive(path)}
        root = parse_xml(read_member(path, "SystemStructure.ssd"), f"{path}: SystemStructure.ssd")
    except ArchiveError as exc:
        raise SspError(str(exc)) from None
    sources = []
    for cel in root.iter(_q("ssd", "Component")):
        source = cel.get("source") or ""
        norm = normpath(source)
        if (not source or source.startswith("/") or norm.startswith("..") or "\\" in source
                or norm not in members):
            raise SspError(f"{path}: component {cel.get('name')!r} has source {source!r}, which is not a file inside "
                           "the SSP; only FMUs inside the archive are loaded")
        sources.append((cel.get("name") or "", norm))
    return sources


def read_ssp(path: Union[str, Path], folder: Optional[Union[str, Path]] = None,
             allow_external: bool = False) -> SspContent:
    """Read an ``.ssp`` file (or a folder holding ``SystemStructure.ssd``).

    Parameters
    ----------
    path : path
        The ``.ssp`` archive or an extracted folder.
    folder : path, optional
        Where to extract the archive (default a new temporary folder of this process,
        removed when it exits: orchestrator.archives).
    allow_external : bool
        Allow component sources outside the SSP (an absolute path or ``..``); refused by
        default, so an SSP cannot make the master load a file from elsewhere.

    Returns
    -------
    SspContent

    Raises
    ------
    SspError
        If the file is no SSP or refers to missing resources; the master's own errors
        (unknown variables, refused connections) pass through.
    """
    if not is_path(path):
        raise SspError(f"read_ssp needs an SSP file's or folder's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    if path.is_dir():
        base = path
    else:
        if not path.is_file():
            raise SspError(f"SSP file {path} does not exist")
        if not zipfile.is_zipfile(path):
            raise SspError(f"{path} is not an SSP file (not a zip archive)")
        made = folder is None
        base = Path(folder) if folder is not None else temporary_folder("ssp_")
        base.mkdir(parents=True, exist_ok=True)
        try:
            return _read_extracted(path, base, allow_external)
        except BaseException:
            if made:  # nothing of a refused SSP stays behind
                remove_folder(base)
            raise
    return _read_extracted(path, base, allow_external)


#: the SSP connector kinds that are FMI 2.0 causalities (checked against the FMU's)
_FMI_KINDS = {"input", "output", "parameter", "calculatedParameter"}
_SSC_TYPES = {"Real", "Integer", "Boolean", "String", "Enumeration"}


def _check_connectors(path: Path, cel, name: str, source: str, info) -> None:
    """A component's declared ``ssd:Connector`` elements agree with its FMU: the variable exists, with
    that causality and type (a declaration that contradicts the FMU is a mistake in the file, not a
    connector the master could honour)."""
    for cn in cel.iter(_q("ssd", "Connector")):
        cname, kind = cn.get("name"), cn.get("kind")
        v = info.variables.get(cname)
        if v is None:
            raise SspError(f"{path}: component {name!r} declares connector {cname!r}, which its FMU {source} does "
                           f"not have{suggest(cname, info.variables)}; correct the connector's name")
        if kind in _FMI_KINDS and kind != v.causality:
            raise SspError(f"{path}: component {name!r} declares connector {cname!r} as {kind}, but its FMU "
                           f"{source} has it as {v.causality}; correct the connector's kind")
        types = [tag for tag in (child.tag.split("}")[-1] for child in cn) if tag in _SSC_TYPES]
        if types and types[0] != v.type and (types[0], v.type) != ("Integer", "Enumeration"):
            raise SspError(f"{path}: component {name!r} declares connector {cname!r} as {types[0]}, but its FMU "
                           f"{source} has it as {v.type}; correct the connector's type")


def _read_extracted(path: Path, base: Path, allow_external: bool) -> SspContent:
    if path.is_file():
        try:
            safe_extract(path, base)
        except ArchiveError as exc:
            raise SspError(str(exc)) from None
    ssd = base / "SystemStructure.ssd"
    if not ssd.is_file():
        raise SspError(f"{path} has no SystemStructure.ssd")
    try:
        root = parse_xml(ssd, f"{path}: SystemStructure.ssd")
    except ArchiveError as exc:
        raise SspError(str(exc)) from None
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise SspError(f"{path}: the root element is {root.tag}, not ssd:SystemStructureDescription")
    sysel = root.find(_q("ssd", "System"))
    if sysel is None:
        raise SspError(f"{path}: no ssd:System")
    system = System()
    ours = sysel.find(f"{_q('ssd', 'Annotations')}/{_q('ssc', 'Annotation')}[@type='{_OUR_ANNOTATION}']")
    flags: dict[tuple[str, str], tuple[bool, bool]] = {}
    if ours is not None:
        # (files of earlier versions may also carry cosim:Component record modes: no longer used)
        for c in ours.iter(_q("cosim", "Connection")):
            flags[(c.get("start"), c.get("end"))] = (c.get("feedback") == "true", c.get("convert") == "true")
    elements = sysel.find(_q("ssd", "Elements"))
    for cel in (elements if elements is not None else []):
        if cel.tag != _q("ssd", "Component"):
            raise SspError(f"{path}: element {cel.get('name')!r} is a {cel.tag.split('}')[-1]}; only FMU "
                           "components are supported (no nested systems)")
        name, source = cel.get("name"), cel.get("source")
        if cel.get("type", "application/x-fmu-sharedlibrary") != "application/x-fmu-sharedlibrary":
            raise SspError(f"{path}: component {name!r} has type {cel.get('type')!r}, not an FMU")
        if not source:
            raise SspError(f"{path}: component {name!r} has no source")
        fmu = (base / source).resolve()
        inside = base.resolve()
        if not allow_external and inside not in fmu.parents:
            raise SspError(f"{path}: component {name!r} has source {source!r}, which is outside the SSP; only FMUs "
                           "inside the archive are loaded: put the FMU into the archive (resources/) and name it there")
        if not fmu.is_file():
            raise SspError(f"{path}: component {name!r} has source {source!r}, which is not in the "
                           f"{'archive' if path.is_file() else 'folder'}; add the FMU there or correct the source")
        params: dict = {}
        for binding in cel.iter(_q("ssd", "ParameterBinding")):
            src = binding.get("source")
            if src:
                ssv = base / src
                if not ssv.is_file():
                    raise SspError(f"{path}: parameter file {src} of component {name!r} is missing")
                if not allow_external and base.resolve() not in ssv.resolve().parents:
                    raise SspError(f"{path}: parameter file {src} of component {name!r} is outside the SSP")
                try:
                    params.update(_parameters(parse_xml(ssv, f"{path}: {src}"), src))
                except ArchiveError as exc:
                    raise SspError(str(exc)) from None
            values = binding.find(_q("ssd", "ParameterValues"))
            if values is not None:
                params.update(_parameters(values, f"component {name}"))
        try:
            system.add_component(name, fmu, parameters=params)
            info = system.info(name)
        except FmuLoadError as exc:  # named by its place in the SSP, not by the temporary folder it was unpacked to
            raise SspError(f"{path}: {str(exc).replace(str(fmu), source)}") from None
        _check_connectors(path, cel, name, source, info)
    connections = sysel.find(_q("ssd", "Connections"))
    for c in (connections if connections is not None else []):
        missing = [a for a in ("startElement", "startConnector", "endElement", "endConnector") if not c.get(a)]
        if missing:
            given = ", ".join(f"{k}={v!r}" for k, v in c.attrib.items()) or "no attributes"
            raise SspError(f"{path}: an ssd:Connection ({given}) has no {', '.join(missing)}; a connection names "
                           "the element and connector of both its ends")
        start = f"{c.get('startElement')}.{c.get('startConnector')}"
        end = f"{c.get('endElement')}.{c.get('endConnector')}"
        feedback, convert = flags.get((start, end), (False, False))
        system.connect(start, end, feedback=feedback, convert=convert)
    options = None
    de = root.find(_q("ssd", "DefaultExperiment"))
    if de is not None:
        def seconds(element, attribute: str, what: str) -> float:
            text = element.get(attribute)
            try:
                return float(text)
            except ValueError:
                raise SspError(f"{path}: SystemStructure.ssd: {what} {attribute} = {text!r} is not a number of "
                               "seconds; write a decimal number in s") from None

        system.default_experiment = {k: seconds(de, k, "DefaultExperiment") for k in ("startTime", "stopTime")
                                     if de.get(k) is not None}
        step, algorithm, order = 0.05, "gauss-seidel", None
        osp = de.find(f".//{_q('osp', 'FixedStepAlgorithm')}")
        if osp is not None and osp.get("baseStepSize"):
            step = seconds(osp, "baseStepSize", "osp:FixedStepAlgorithm")
        exp = de.find(f".//{_q('cosim', 'Experiment')}")
        if exp is not None:
            if exp.get("step") is not None:
                step = seconds(exp, "step", "cosim:Experiment")
            algorithm = exp.get("algorithm", algorithm)
            order = tuple(exp.get("order").split()) if exp.get("order") else None
        if de.get("stopTime") is not None:
            try:
                options = SimulationOptions(stop_time=system.default_experiment["stopTime"],
                                            start_time=system.default_experiment.get("startTime", 0.0), step=step,
                                            algorithm=algorithm, order=order)
            except OptionsError as exc:
                raise SspError(f"{path}: its DefaultExperiment: {exc}; correct it in SystemStructure.ssd") from None
    return SspContent(system, options, base)
