"""What a scenario resolves to, and what an FMU declares: data for ``scenario show`` and ``info``.

Both return plain dicts (JSON-ready); the command line prints them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from .experiment import ResolvedSystem
from .model_description import load_fmu_info
from .scenario import Scenario

__all__ = ["scenario_report", "fmu_report", "typed_start"]


def typed_start(v):
    """A variable's start value as its type (the model description holds text), or None."""
    if v.start in (None, ""):
        return None
    try:
        if v.type == "Real":
            return float(v.start)
        if v.type in ("Integer", "Enumeration"):
            return int(v.start)
        if v.type == "Boolean":
            return v.start in ("true", "1")
    except ValueError:
        return v.start
    return v.start


def scenario_report(scenario: Scenario, resolved: ResolvedSystem) -> dict:
    """The resolved system of a scenario: components, every parameter with value and origin, connections,
    seeds, timing, algorithm and order.

    Parameters
    ----------
    scenario : Scenario
    resolved : ResolvedSystem
        From :func:`orchestrator.experiment.resolve_system`.
    """
    from .experiment import scenario_outputs
    from .ordering import check_order

    system, options = resolved.system, resolved.options
    # what the run would refuse before its first step, refused here too (OrderError, UnknownVariableError)
    if options.order:
        check_order(system, options.order)
    system.expand_outputs(scenario_outputs(scenario))
    components = {}
    for name, comp in system.components.items():
        info = system.info(name)
        params = {}
        for v in info.variables.values():
            if v.causality != "parameter":
                continue
            key = f"{name}.{v.name}"
            if v.name in comp.parameters:
                params[v.name] = {"value": comp.parameters[v.name], "origin": resolved.origins.get(key, "scenario"),
                                  "unit": v.unit or ""}
            else:
                params[v.name] = {"value": typed_start(v), "origin": "FMU default", "unit": v.unit or ""}
        components[name] = {"fmu": str(comp.path), "model": info.model_name,
                            "replaced": name in scenario.replace, "parameters": params}
    return {
        "scenario": scenario.name,
        "system": scenario.system,
        "start_time_s": options.start_time,
        "stop_time_s": options.stop_time,
        "step_s": options.step,
        "algorithm": options.algorithm,
        "order": list(options.order) if options.order else None,
        "seed": scenario.seed,
        "seeds": dict(resolved.seeds),
        "estimator_initial": resolved.estimator_initial,
        "steady_after_s": scenario.steady_after,
        "components": components,
        "connections": [str(c) for c in system.connections],
        "outputs": list(scenario.outputs),
    }


def fmu_report(path: Path, validate: bool = True) -> dict:
    """An FMU's FMI version, capabilities, every variable and the result of ``fmpy validate``.

    Raises
    ------
    FmuLoadError
        If the file is not an FMI 2.0 co-simulation FMU.
    """
    info = load_fmu_info(path, component=Path(path).name)
    md = info.description
    cs = md.coSimulation
    capabilities = {name: bool(getattr(cs, name, False)) for name in (
        "canHandleVariableCommunicationStepSize", "canInterpolateInputs", "canRunAsynchronuously",
        "canBeInstantiatedOnlyOncePerProcess", "canGetAndSetFMUstate", "canSerializeFMUstate",
        "providesDirectionalDerivative", "needsExecutionTool")}
    variables = []
    for v in info.variables.values():
        row = {"name": v.name, "causality": v.causality, "variability": v.variability, "type": v.type,
               "unit": v.unit or "", "start": typed_start(v), "description": v.description or ""}
        if v.causality == "output":
            deps = info.inputs_of(v.name)
            row["depends_on"] = "all inputs" if deps is None else list(deps)
        variables.append(row)
    problems: Optional[list] = None
    if validate:
        from fmpy.validation import validate_fmu

        problems = [str(p) for p in validate_fmu(str(path))]
    platforms = sorted({Path(n).parts[1] for n in _names(path) if n.startswith("binaries/") and len(Path(n).parts) > 2})
    return {"path": str(Path(path).resolve()), "model_name": info.model_name, "fmi_version": info.fmi_version,
            "guid": info.guid, "model_identifier": info.model_identifier, "generation_tool": md.generationTool,
            "description": md.description, "platforms": platforms, "default_experiment": info.default_experiment,
            "capabilities": capabilities, "variables": variables, "validation": problems}


def _names(path: Path) -> list[str]:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return z.namelist()
